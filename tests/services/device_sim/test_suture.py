"""The suture's particle chain: it keeps its length, cannot pass through itself, an instrument or the tissue,
follows its jaws, breaks at its strength, and an overhand knot pulled tight stays a knot (judged by the oracle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.device_sim.suture import Suture, SutureParams
from shared.errors import InvalidInput
from shared.knots import UNKNOT, closed_through_tissue, knot_invariant
from tests.curves import open_trefoil

TREFOIL = (1, -1, 1)
NO_GRAVITY = (0.0, 0.0, 0.0)
DT = 1e-3


def _tails(s: Suture) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions along which each end of the thread leads away (out of its last segment)."""
    ua = s.x[0] - s.x[1]
    ub = s.x[-1] - s.x[-2]
    return ua / np.linalg.norm(ua), ub / np.linalg.norm(ub)


def _pull_apart(s: Suture, speed: float, force: float, *, limit: float = 4.0) -> float:
    """Both ends in jaws, drawn apart along their tails at ``speed`` until the pull reaches ``force``, then held
    for 0.1 s; returns the largest pull seen. The thread settles for 0.05 s before the pull."""
    a, b = 0, len(s.x) - 1
    s.grasp(a)
    s.grasp(b)
    ua, ub = _tails(s)
    pa, pb = s.x[a].copy(), s.x[b].copy()
    pulling, held, top = True, 0, 0.0
    for k in range(round(limit / DT)):
        if k >= 50 and pulling:
            pa, pb = pa + ua * speed * DT, pb + ub * speed * DT
        s.step(DT, grasped={a: pa, b: pb})
        pull = s.pull_tension()
        if k >= 50:
            top = max(top, pull)
        if pulling and k >= 50 and pull >= force:
            pulling = False
        if not pulling:
            held += 1
            if held >= 100:
                return top
    raise AssertionError(f"the pull never reached {force} N in {limit} s (largest {top:.3f} N)")


def _knot_of(s: Suture) -> tuple[int, ...]:
    lowest = float(s.x[:, 2].min())
    return knot_invariant(closed_through_tissue(s.x, [0.0, 0.0, lowest - 1e-3], [0.0, 0.0, 1.0])).alexander


def _overhand(**params: object) -> Suture:
    """An overhand knot, 15 mm across, on 15 mm tails: about 120 particles of 1 mm."""
    return Suture(open_trefoil(2.5e-3, 15e-3), SutureParams(gravity=NO_GRAVITY, **params))  # type: ignore[arg-type]


def test_an_overhand_knot_pulled_tight_stays_a_trefoil_and_no_strand_passes_another() -> None:
    s = _overhand()
    assert _knot_of(s) == TREFOIL
    top = _pull_apart(s, speed=0.1, force=2.0)
    assert 2.0 <= top < s.params.breaking_force
    assert not s.broken
    # tight: of the thread's 118 mm, the knot keeps under 10 mm between the ends
    assert s.length - float(np.linalg.norm(s.x[0] - s.x[-1])) < 10e-3
    assert s.min_self_distance() > 0.9 * 2 * s.params.radius
    assert _knot_of(s) == TREFOIL


def test_without_self_contact_the_same_pull_unties_the_knot() -> None:
    """What keeps the knot is self-contact: a thread that may pass through itself comes out straight."""
    s = _overhand(self_contact=False)
    _pull_apart(s, speed=0.1, force=2.0)
    assert s.length - float(np.linalg.norm(s.x[0] - s.x[-1])) < 1e-3
    assert _knot_of(s) == UNKNOT


def _straight(length: float = 0.05, **params: object) -> Suture:
    x = np.linspace(0.0, length, 51)
    return Suture(np.column_stack([x, 0 * x, 0 * x]), SutureParams(gravity=NO_GRAVITY, **params))  # type: ignore[arg-type]


def test_a_thread_stretched_between_its_ends_pulls_with_its_axial_stiffness() -> None:
    s = _straight()
    s.pin(0)
    s.grasp(50)
    end = s.x[50].copy()
    stretch = 1e-3  # 2 % of 50 mm: EA * 0.02 = 2 N
    for k in range(300):
        s.step(DT, grasped={50: end + np.array([stretch * min(1.0, k / 100), 0.0, 0.0])})
    expected = s.params.axial_stiffness * stretch / s.length
    assert s.pull_tension() == pytest.approx(expected, rel=0.05)
    assert s.end_tension(0) == pytest.approx(expected, rel=0.05)
    assert not s.broken


def test_pulled_beyond_its_strength_the_thread_breaks_and_goes_slack() -> None:
    s = _straight(breaking_force=3.0)
    s.pin(0)
    s.grasp(50)
    end = s.x[50].copy()
    broke_at = None
    for k in range(400):
        s.step(DT, grasped={50: end + np.array([1e-5 * k, 0.0, 0.0])})  # 10 mm/s: 3 N after about 75 ms
        if s.broken and broke_at is None:
            broke_at = k
    assert broke_at is not None
    assert int((~s.alive).sum()) == 1
    # both pieces relax (3 % strain before the break; the pull is 0 by construction once a segment is gone)
    assert float(np.abs(s.strain[s.alive]).max()) < 2e-3
    # what was pulled past the strength: the stretch when it broke, at EA = 100 N over 50 mm, was about 1.5 mm
    assert 1.2e-3 < 1e-5 * broke_at < 2.0e-3


def test_a_grasped_particle_follows_its_jaw_and_falls_once_released() -> None:
    s = Suture(np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0]]))  # with gravity
    s.pin(0)
    s.grasp(30)
    jaw = np.array([0.02, 0.01, 0.005])
    s.step(DT, grasped={30: jaw})
    np.testing.assert_allclose(s.x[30], jaw, atol=1e-12)
    assert s.grasped == [30]
    for _ in range(200):
        s.step(DT, grasped={30: jaw})
    np.testing.assert_allclose(s.x[30], jaw, atol=1e-12)
    np.testing.assert_allclose(s.x[0], [0.0, 0.0, 0.0], atol=1e-12)
    s.release(30)
    for _ in range(200):
        s.step(DT)
    assert s.x[30, 2] < jaw[2] - 5e-3  # hanging from the tissue now


def test_a_thread_laid_over_a_shaft_wraps_it_and_never_enters_it() -> None:
    """Held below the shaft on one side, laid over it and let fall on the other: it hangs over the shaft."""
    up = np.linspace([6e-3, 0.0, -10e-3], [6e-3, 0.0, 3e-3], 14)
    over = np.linspace([6e-3, 0.0, 3e-3], [-20e-3, 0.0, 3e-3], 27)[1:]
    s = Suture(np.vstack([up, over]))
    s.pin(0)
    shaft = ([0.0, -0.05, 0.0], [0.0, 0.05, 0.0], 2.5e-3)  # along y, under the thread
    for _ in range(600):
        s.step(DT, capsules=[shaft])
        axis_dist = np.hypot(s.x[:, 0], s.x[:, 2])
        assert axis_dist.min() > 2.5e-3 + s.params.radius - 2e-5
    free = s.x[-1]
    assert free[2] < -10e-3 and free[0] < 0.0  # fell on the far side, below the axis
    top = s.x[np.argmax(s.x[:, 2])]
    assert abs(top[0]) < 2e-3 and top[2] == pytest.approx(2.5e-3 + s.params.radius, abs=1e-4)  # on the shaft


def test_a_thread_falls_onto_the_tissue_and_lies_on_it() -> None:
    x = np.linspace(0.0, 0.03, 31)
    s = Suture(np.column_stack([x, 0 * x, 0 * x + 0.01 + 0.2 * x]))  # tilted, 10-16 mm above
    normal = np.array([0.0, 0.0, 1.0])
    for _ in range(800):
        s.step(DT, tissue=([0.0, 0.0, 0.0], normal))
    heights = s.x @ normal
    assert heights.min() > s.params.radius - 1e-6
    assert heights.max() < s.params.radius + 1e-4  # lying flat


def test_a_fast_jaw_cannot_drag_a_strand_through_another() -> None:
    """A U of thread whose one arm a jaw sweeps across the other at 0.5 m/s: the strands meet and the swept one
    drags the other along instead of passing it (substeps follow the motion: module docstring)."""
    t = np.linspace(0.0, math.pi, 40)
    bend = np.column_stack([2e-3 * np.sin(t), 2e-3 * np.cos(t), 0 * t])
    arm_a = np.column_stack([np.linspace(-0.02, 0.0, 20, endpoint=False), 0 * t[:20] + 2e-3, 0 * t[:20]])
    arm_b = np.column_stack([np.linspace(0.0, -0.02, 20), 0 * t[:20] - 2e-3, 0 * t[:20]])
    s = Suture(np.vstack([arm_a, bend, arm_b]), SutureParams(gravity=NO_GRAVITY))
    end = len(s.x) - 1
    s.grasp(end)
    jaw = s.x[end].copy()
    for _ in range(40):  # 20 mm in +y through the other arm's 4 mm away
        jaw = jaw + np.array([0.0, 0.5 * DT, 0.0])
        s.step(DT, grasped={end: jaw})
        assert s.min_self_distance() > 0.9 * 2 * s.params.radius
    assert s.x[0, 1] > 2e-3  # the other arm's free end was pushed ahead


def test_substeps_for_the_particles_speed_stop_at_their_cap_and_every_capped_step_is_counted() -> None:
    """Particles at 100 m/s (a thread gone unstable ran away like this) would need 1334 substeps of a 1 ms step to
    move at most half the thickness in each; with a cap of 16 the step is counted as capped, a calm one is not,
    and a jaw's travel still gets its substeps."""
    s = _straight(max_substeps=16)
    s.pin(0)
    s.grasp(50)
    jaw = s.x[50].copy()
    s.step(DT, grasped={50: jaw + np.array([0.0, 1e-3, 0.0])})  # 1 mm of travel: 2000 substeps, not capped
    assert s.capped_steps == 0
    s.v[1:50] = [100.0, 0.0, 0.0]
    s.step(DT, grasped={50: jaw + np.array([0.0, 1e-3, 0.0])})
    assert s.capped_steps == 1


def test_bad_input_is_refused_with_its_field() -> None:
    with pytest.raises(InvalidInput) as e:
        SutureParams(radius=0.6e-3)
    assert e.value.field == "radius"
    with pytest.raises(InvalidInput) as e:
        SutureParams(breaking_force=0.0)
    assert e.value.field == "breaking_force"
    with pytest.raises(InvalidInput) as e:
        SutureParams(substeps=8, max_substeps=4)
    assert e.value.field == "max_substeps"
    with pytest.raises(InvalidInput) as e:
        Suture(np.zeros((1, 3)))
    assert e.value.field == "points"
    s = _straight()
    with pytest.raises(InvalidInput) as e:
        s.grasp(51)
    assert e.value.field == "particle"
    s.pin(0)
    with pytest.raises(InvalidInput, match="pinned") as e:
        s.grasp(0)  # the tissue holds it
    assert e.value.field == "particle"
    with pytest.raises(InvalidInput) as e:
        s.step(DT, grasped={3: [0.0, 0.0, 0.0]})  # not grasped
    assert e.value.field == "grasped"
    with pytest.raises(InvalidInput) as e:
        s.step(-1.0)
    assert e.value.field == "dt"
    before = s.points
    with pytest.raises(InvalidInput) as e:
        s.step(DT, tissue=([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]))
    assert e.value.field == "tissue"
    np.testing.assert_array_equal(s.points, before)  # a refused step changes nothing
