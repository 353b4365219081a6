"""The knot oracle on constructed curves whose knot types are known from knot tables (Rolfsen's: the trefoil
3_1 has Alexander polynomial 1 - t + t^2, the figure-eight 4_1 1 - 3t + t^2, and a connected sum the product of
its summands' polynomials)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from shared.errors import InvalidInput
from shared.knots import (
    UNKNOT,
    closed_through_tissue,
    crossings_of_projection,
    knot_invariant,
    linking_number,
    strand_twist,
    throws,
)
from tests.curves import open_trefoil, trefoil

TREFOIL = (1, -1, 1)
FIGURE_EIGHT = (1, -3, 1)
SQUARE = (1, -2, 3, -2, 1)  # (1 - t + t^2)^2, the square and the granny knot alike


def _t(n: int = 300) -> np.ndarray:
    return np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)


def figure_eight(t: np.ndarray) -> np.ndarray:
    """A Lissajous-type parametrization of the figure-eight knot."""
    return np.stack([(2 + np.cos(2 * t)) * np.cos(3 * t), (2 + np.cos(2 * t)) * np.sin(3 * t), np.sin(4 * t)], axis=1)


@pytest.mark.parametrize(
    ("curve", "alexander", "determinant"),
    [
        (np.stack([np.cos(_t()), np.sin(_t()), 0 * _t()], axis=1), UNKNOT, 1),
        (trefoil(_t()), TREFOIL, 3),
        (trefoil(_t()) * [1, 1, -1], TREFOIL, 3),  # the mirror trefoil: the same polynomial
        (figure_eight(_t(400)), FIGURE_EIGHT, 5),
    ],
    ids=["unknot", "trefoil", "mirror-trefoil", "figure-eight"],
)
def test_known_knots_get_their_alexander_polynomial_and_determinant(
    curve: np.ndarray, alexander: tuple[int, ...], determinant: int
) -> None:
    k = knot_invariant(curve)
    assert k.alexander == alexander and k.determinant == determinant
    assert k.knotted is (alexander != UNKNOT)


@pytest.mark.parametrize("seed", range(5))
def test_the_verdict_does_not_depend_on_the_pose_or_the_projection(seed: int) -> None:
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    curve = figure_eight(_t(400)) @ R.T * 0.01 + rng.normal(size=3)
    k = knot_invariant(curve, seed=seed)
    assert k.alexander == FIGURE_EIGHT
    # Every regular projection gives the same polynomial, whatever its crossing count.
    counts = set()
    for d in rng.normal(size=(6, 3)):
        cr = crossings_of_projection(curve, d)
        if cr is not None:
            counts.add(len(cr))
    assert min(counts) >= 4  # the figure-eight has no diagram of fewer than four crossings


def _square_knot(mirror: bool) -> np.ndarray:
    """The connected sum of two trefoils: each cut at its point nearest the other, joined by two parallel bridges."""
    eps = 0.05
    t = np.linspace(eps, 2 * np.pi - eps, 300)
    left = trefoil(t) + np.array([-4.0, 0.0, 0.0])  # its cut faces +x at (-1, 0, 0)
    right = trefoil(t) * [-1.0, -1.0, -1.0 if mirror else 1.0] + [4.0, 0.0, 0.0]  # turned to face -x at (1, 0, 0)
    # left ends at (-1, -6 eps, -3 eps)-ish, where right starts when mirrored; otherwise join the matching ends.
    if not mirror:
        right = right[::-1]
    return np.vstack([left, right])


@pytest.mark.parametrize("mirror", [True, False], ids=["square", "granny"])
def test_a_connected_sum_of_two_trefoils_has_the_product_polynomial(mirror: bool) -> None:
    curve = _square_knot(mirror)
    # The two bridges run from the left trefoil's ends straight to the right one's, without crossing anything.
    assert np.max(np.linalg.norm(np.diff(np.vstack([curve, curve[:1]]), axis=0), axis=1)) < 2.5
    k = knot_invariant(curve)
    assert k.alexander == SQUARE and k.determinant == 9


def test_a_curve_that_looks_like_a_trefoil_from_above_but_climbs_all_the_way_is_the_unknot() -> None:
    """The trefoil's diagram with heights that rise along the curve (then drop back at its end): every strand
    passes over those before it, an ascending diagram, which is always the unknot."""
    t = _t(600)
    xy = trefoil(t)[:, :2]
    s = np.linspace(0.0, 1.0, len(t))
    z = np.where(s < 0.95, s / 0.95, (1.0 - s) / 0.05)
    curve = np.column_stack([xy, z * 3.0])
    from_above = crossings_of_projection(curve, [0.01, 0.02, 1.0])
    assert from_above is not None and len(from_above) == 3  # knotted-looking from above
    assert knot_invariant(curve).alexander == UNKNOT


@pytest.mark.parametrize("scale", [1.0, 1e-3], ids=["loose", "pulled-tight"])
def test_an_overhand_knot_in_a_thread_closed_through_the_tissue_is_a_trefoil(scale: float) -> None:
    """A knot pulled tight: a 1 mm core on 50 mm tails (the strands come within microns of each other)."""
    rng = np.random.default_rng(7)
    thread = open_trefoil(scale, tail=50 * scale if scale == 1.0 else 0.05)
    thread = thread + rng.normal(scale=1e-3 * scale, size=thread.shape)
    lowest = float(thread[:, 2].min())
    closed = closed_through_tissue(thread, [0.0, 0.0, lowest - 0.1 * scale], [0.0, 0.0, 1.0])
    assert closed.shape == (len(thread) + 2, 3)
    k = knot_invariant(closed)
    assert k.alexander == TREFOIL, k


def _stitched_strands(half_twists: int) -> np.ndarray:
    """A stitch (5 mm wide, 2 mm deep in tissue z <= 0) and its two strands twisted about each other by
    ``half_twists`` half turns above it, then led out sideways to the needle end and the loose end."""
    h = np.linspace(0.0, 1.0, 200)
    phase = np.pi * half_twists * h
    r = 2.5e-3
    z = 2e-3 + 10e-3 * h
    a = np.column_stack([-r * np.cos(phase), -r * np.sin(phase), z])  # the needle strand, from the left exit
    b = np.column_stack([r * np.cos(phase), r * np.sin(phase), z])  # the loose end's strand, from the right exit
    # Each strand leaves on the side where the twist left it (an odd twist swaps the sides).
    out_a = np.linspace(a[-1], a[-1] + [40e-3 * np.sign(a[-1, 0]), 0.0, 5e-3], 30)[1:]
    out_b = np.linspace(b[-1], b[-1] + [40e-3 * np.sign(b[-1, 0]), 0.0, 5e-3], 30)[1:]
    stitch = np.array([[-r, 0.0, 0.0], [-r, 0.0, -2e-3], [r, 0.0, -2e-3], [r, 0.0, 0.0]])
    # from the needle end, down its strand, through the stitch, up the loose end's strand to the loose end
    return np.vstack([out_a[::-1], a[::-1], stitch, b, out_b])


@pytest.mark.parametrize("half_twists", [0, 1, 2, 3, 4])
def test_strands_only_twisted_about_each_other_above_a_stitch_are_not_a_knot(half_twists: int) -> None:
    """A throw that is only a twist (any number of half turns) comes undone once the ends are closed through
    the tissue: the oracle says so, however many crossings the twist shows."""
    thread = _stitched_strands(half_twists)
    closed = closed_through_tissue(thread, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    assert np.all(closed[-2:, 2] < thread[:, 2].min())  # the closure runs below the stitch
    from_above = crossings_of_projection(closed, [0.3, 0.2, 1.0])
    assert from_above is not None and len(from_above) >= half_twists
    assert knot_invariant(closed).alexander == UNKNOT


def test_bad_curves_are_refused_with_the_field_named() -> None:
    with pytest.raises(InvalidInput, match="shape") as e:
        knot_invariant(np.zeros((10, 2)))
    assert e.value.field == "closed"
    with pytest.raises(InvalidInput, match="non-finite"):
        knot_invariant(np.full((10, 3), np.nan))
    with pytest.raises(InvalidInput) as e:
        closed_through_tissue(trefoil(_t()), [0, 0, 0], [0, 0, 0])
    assert e.value.field == "normal"
    # A curve that retraces itself has no regular projection: two strands touch.
    back_and_forth = np.vstack([trefoil(_t()), trefoil(_t())[::-1]])
    with pytest.raises(InvalidInput, match="touch"):
        knot_invariant(back_and_forth)


def _circle(centre: list[float], u: list[float], v: list[float], n: int = 200) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.asarray(centre) + np.outer(np.cos(t), u) + np.outer(np.sin(t), v)


def test_the_hopf_link_links_once_its_mirror_the_other_way_and_circles_apart_not_at_all() -> None:
    a = _circle([0, 0, 0], [1, 0, 0], [0, 1, 0])
    b = _circle([1, 0, 0], [1, 0, 0], [0, 0, 1])
    assert abs(linking_number(a, b)) == 1
    assert linking_number(a, b) == -linking_number(a, b * [1, 1, -1])
    assert linking_number(a, b) == linking_number(b, a)
    assert linking_number(a, b + np.array([5.0, 0.0, 0.0])) == 0


def _exits(thread: np.ndarray) -> tuple[int, int]:
    """Where ``_stitched_strands``' thread leaves the tissue: either side of its two points in it."""
    deep = np.flatnonzero(np.isclose(thread[:, 2], -2e-3))
    return int(deep[0]) - 1, int(deep[-1]) + 1


@pytest.mark.parametrize("ends", ["as laid", "apart", "crossed"])
@pytest.mark.parametrize("half_twists", [0, 1, 2, 3, 4, 5])
def test_a_throw_is_a_full_wrap_of_the_strands_whichever_way_their_ends_lie(half_twists: int, ends: str) -> None:
    """Strands twisted by h half turns wrap h / 2 turns, and a full wrap is a throw: a half turn only swaps them.
    The whole thread closed through the tissue stays unknotted all the while (the strands untwist through the
    stitch), which is why a throw needs an invariant of its own."""
    thread = _stitched_strands(half_twists)
    shift = {"as laid": 0.0, "apart": 3e-3, "crossed": -3e-3}[ends]
    thread[0, 1] += shift  # the needle's end and the loose end moved apart, or past each other, across the twist
    thread[-1, 1] -= shift
    exits = _exits(thread)
    assert abs(strand_twist(thread, exits)) == pytest.approx(half_twists / 2, abs=0.2)
    assert throws(thread, exits) == half_twists // 2
    assert knot_invariant(closed_through_tissue(thread, [0.0, 0.0, 0.0], [0.0, 0.0, 1.0])).alexander == UNKNOT


def test_the_twist_turns_with_the_wrap_and_bad_exits_are_refused() -> None:
    twist = strand_twist(_stitched_strands(4), _exits(_stitched_strands(4)))
    mirrored = _stitched_strands(4) * [1.0, -1.0, 1.0]
    assert strand_twist(mirrored, _exits(mirrored)) == pytest.approx(-twist, abs=1e-9)
    with pytest.raises(InvalidInput) as e:
        strand_twist(_stitched_strands(2), (1, 5))
    assert e.value.field == "exits"


def test_curves_that_touch_have_no_linking_number() -> None:
    a = _circle([0, 0, 0], [1, 0, 0], [0, 1, 0])
    with pytest.raises(InvalidInput):
        linking_number(a, a)
