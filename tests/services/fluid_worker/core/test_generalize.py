"""Generalization of 2-D primitives by the fluid (thesis 5.7.4, 5.8): following, pulling back, obstacles, loops."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from services.fluid_worker.core import _numba
from services.fluid_worker.core.generalize import (
    Circle,
    FluidSettings,
    GeneralizedPath,
    ObstacleMask,
    Polygon,
    _interp_np,
    _preset_np,
    _rk4_np,
    generalize,
    obstacle_from_spec,
    rasterize,
)
from services.fluid_worker.core.nast2d import Grid
from shared.errors import InvalidInput

needs_numba = pytest.mark.skipif(not _numba.AVAILABLE, reason="numba is not installed")


def half_circle(n: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """A half circle of radius 0.1 m in 2 s, starting and stopping at rest."""
    t = np.linspace(0.0, 2.0, n)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    return t, 0.1 * np.column_stack([np.cos(np.pi * s), np.sin(np.pi * s)])


def loop(n: int = 150) -> tuple[np.ndarray, np.ndarray]:
    """A prolate cycloid arc with one self-crossing (at theta = +-1.895), 3 s."""
    th = np.linspace(-3.0, 3.0, n)
    return np.linspace(0.0, 3.0, n), 0.03 * np.column_stack([th - 2.0 * np.sin(th), 1.0 - 2.0 * np.cos(th)])


def dtw_per_point(a: np.ndarray, b: np.ndarray) -> float:
    """Dynamic time warping distance divided by the longer length (the bench's measure)."""
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    D = np.full((len(a) + 1, len(b) + 1), np.inf)
    D[0, 0] = 0.0
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            D[i, j] = d[i - 1, j - 1] + min(D[i - 1, j], D[i, j - 1], D[i - 1, j - 1])
    return float(D[-1, -1]) / max(len(a), len(b))


def distance_to_polyline(p: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each point p (K, 2) to the polyline (M, 2)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    w = np.clip(np.einsum("kmi,mi->km", p[:, None, :] - a[None], ab) / np.einsum("mi,mi->m", ab, ab), 0.0, 1.0)
    q = a[None] + w[..., None] * ab[None]
    out: np.ndarray = np.min(np.linalg.norm(p[:, None, :] - q, axis=2), axis=1)
    return out


def _orient(p1: np.ndarray, p2: np.ndarray, p3: np.ndarray) -> np.ndarray:
    u, v = p2 - p1, p3 - p1
    cross = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    out: np.ndarray = np.sign(cross)
    return out


def self_crosses(p: np.ndarray) -> bool:
    """Whether two non-adjacent segments of the polyline intersect properly."""
    a, b = p[:-1], p[1:]
    for i in range(len(a) - 2):
        c, d = a[i + 2 :], b[i + 2 :]
        o1, o2 = _orient(a[i], b[i], c), _orient(a[i], b[i], d)
        o3, o4 = _orient(c, d, a[i]), _orient(c, d, b[i])
        if np.any((o1 * o2 < 0) & (o3 * o4 < 0)):
            return True
    return False


# --------------------------------------------------------------------------- behaviour


def test_follows_the_demonstration_from_its_own_start() -> None:
    t, xy = half_circle()
    r = generalize(t, xy, xy[0])
    cell = r.cell_size  # 0.24 m / 50
    assert r.warnings == ()
    assert dtw_per_point(r.xy, xy) < 0.5 * cell
    assert np.max(distance_to_polyline(r.xy, xy)) < 1.5 * cell
    assert np.linalg.norm(r.xy[-1] - xy[-1]) < 0.5 * cell
    # timed like the demonstration: the default rate is the demonstration's, it starts at t[0] and takes about as long
    assert r.t[0] == t[0]
    assert np.allclose(np.diff(r.t)[:-1], t[1] - t[0])
    assert 0.9 * t[-1] < r.t[-1] < 1.3 * t[-1]
    # halfway through the time the particle is halfway along the arc (at the top): the group's sink holds it at the
    # demonstrated position (measured 0.03 cells; 2 cells without that sink)
    mid = r.xy[np.searchsorted(r.t, 1.0)]
    assert np.linalg.norm(mid - [0.0, 0.1]) < 0.5 * cell


def test_pulls_back_from_an_offset_start() -> None:
    t, xy = loop()
    offset = np.array([0.01, 0.01])  # 2.9 cells off the path
    r = generalize(t, xy, xy[0] + offset)
    assert np.allclose(r.xy[0], xy[0] + offset)
    d = distance_to_polyline(r.xy, xy)
    # measured 0.005 with the group's sink, 0.35 without it; without any pull back it stays near 1
    assert np.mean(d[len(d) // 2 :]) < 0.05 * d[0]
    # and it is back on the path within the first half
    assert np.mean(d[len(d) // 4 : len(d) // 2]) < 0.1 * d[0]
    assert np.linalg.norm(r.xy[-1] - xy[-1]) < 0.5 * r.cell_size
    # a start off a convex arc still ends at the end point
    t2, arc = half_circle()
    r2 = generalize(t2, arc, arc[0] + [0.0, 0.02])
    assert np.linalg.norm(r2.xy[-1] - arc[-1]) < 0.5 * r2.cell_size


def test_avoids_a_circle_on_the_path() -> None:
    t, xy = half_circle()
    disc = Circle(0.0, 0.1, 0.02)  # centred on the path
    r = generalize(t, xy, xy[0], obstacles=[disc])
    dist = np.hypot(r.xy[:, 0] - disc.x, r.xy[:, 1] - disc.y)
    assert np.all(dist > disc.r)
    assert np.linalg.norm(r.xy[-1] - xy[-1]) < 0.5 * r.cell_size
    assert any("detour" in w for w in r.warnings)
    # it went around, not stopped in front of it: it passed x = 0 beside the disc
    assert np.any(np.abs(r.xy[:, 0]) < r.cell_size)


def test_avoids_a_polygon_and_mask_cells() -> None:
    t, xy = half_circle()
    square = Polygon(((0.06, 0.06), (0.09, 0.06), (0.09, 0.09), (0.06, 0.09)))
    r = generalize(t, xy, xy[0], obstacles=[square])
    inside = (r.xy[:, 0] > 0.06) & (r.xy[:, 0] < 0.09) & (r.xy[:, 1] > 0.06) & (r.xy[:, 1] < 0.09)
    assert not inside.any()
    assert np.linalg.norm(r.xy[-1] - xy[-1]) < 0.5 * r.cell_size
    # a virtual-obstacle mask: a wall from the left across the arc's left half, so that the stirring path turns back
    # around the wall's tip (without the group's sink fading near obstacles the particle stalls on the wall there)
    cells = np.zeros((60, 40), dtype=bool)
    cells[:25, 27:29] = True  # x in [-0.12, -0.02), y in [0.078, 0.086)
    mask = ObstacleMask(origin=(-0.12, -0.03), cell_size=0.004, cells=cells)
    r2 = generalize(t, xy, xy[0], mask=mask)
    ij = np.floor((r2.xy - [-0.12, -0.03]) / 0.004).astype(int)
    assert not cells[ij[:, 0], ij[:, 1]].any()
    assert r2.cell_size == 0.004 and r2.obstacle is not None and r2.obstacle.shape == (60, 40)
    assert np.linalg.norm(r2.xy[-1] - xy[-1]) < 0.5 * r2.cell_size


def test_self_crossing_loop() -> None:
    t, xy = loop()
    r = generalize(t, xy, xy[0])
    assert self_crosses(xy)
    assert self_crosses(r.xy)
    assert dtw_per_point(r.xy, xy) < 0.5 * r.cell_size
    # it went round the loop: through the bottom point, at about the demonstrated time (the middle)
    bottom = np.argmin(np.linalg.norm(r.xy - [0.0, -0.03], axis=1))
    assert np.linalg.norm(r.xy[bottom] - [0.0, -0.03]) < 1.0 * r.cell_size
    assert r.t[bottom] == pytest.approx(1.5, abs=0.3)
    assert np.linalg.norm(r.xy[-1] - xy[-1]) < 0.5 * r.cell_size


def test_start_in_an_obstacle_or_outside_the_grid_is_projected_with_a_warning() -> None:
    t, xy = half_circle()
    disc = Circle(0.1, 0.0, 0.015)  # covers the demonstrated start
    r = generalize(t, xy, xy[0], obstacles=[disc])
    assert any("inside an obstacle" in w for w in r.warnings)
    assert np.hypot(*(r.xy[0] - [disc.x, disc.y])) > disc.r
    assert np.hypot(*(r.xy[0] - xy[0])) < disc.r + 2 * r.cell_size
    assert np.all(np.hypot(r.xy[:, 0] - disc.x, r.xy[:, 1] - disc.y) > disc.r)
    # a mask's grid need not contain the start
    mask = ObstacleMask(origin=(-0.12, -0.02), cell_size=0.005, cells=np.zeros((50, 30), dtype=bool))
    r2 = generalize(t, xy, [0.3, 0.05], mask=mask)
    assert any("outside the grid" in w for w in r2.warnings)
    assert -0.12 < r2.xy[0, 0] < 0.13 and -0.02 < r2.xy[0, 1] < 0.13
    assert np.linalg.norm(r2.xy[-1] - xy[-1]) < r2.cell_size


def test_progress_is_monotone_and_reaches_one() -> None:
    t, xy = half_circle()
    seen: list[float] = []
    generalize(t, xy, xy[0], progress=seen.append)
    assert len(seen) > 5
    assert all(0.0 <= v <= 1.0 for v in seen)
    assert all(b >= a for a, b in itertools.pairwise(seen))
    assert seen[-1] == 1.0


def test_rate_and_json() -> None:
    t, xy = half_circle()
    r = generalize(t, xy, xy[0], rate=10.0)
    assert np.allclose(np.diff(r.t)[:-1], 0.1)
    body = json.loads(json.dumps(r.to_json()))
    assert set(body) == {"t", "xy", "warnings"}
    assert len(body["t"]) == len(body["xy"]) == len(r.t)
    assert body["xy"][0] == pytest.approx(list(r.xy[0]))


def test_a_larger_grid_gives_finer_cells() -> None:
    t, xy = half_circle(60)
    r = generalize(t, xy, xy[0], grid=64)
    assert r.cell_size == pytest.approx(0.24 / 64)
    assert np.linalg.norm(r.xy[-1] - xy[-1]) < 0.5 * r.cell_size


# --------------------------------------------------------------------------- rejected input


@pytest.mark.parametrize(
    ("case", "field"),
    [
        ("two points", "xy"),
        ("zero length", "xy"),
        ("nan xy", "xy"),
        ("inf xy", "xy"),
        ("nan t", "t"),
        ("equal t", "t"),
        ("decreasing t", "t"),
        ("shape", "xy"),
        ("nan start", "start"),
        ("small grid", "grid"),
        ("bad rate", "rate"),
    ],
)
def test_degenerate_input_is_rejected(case: str, field: str) -> None:
    t, xy = half_circle(20)
    start = xy[0].copy()
    kw: dict[str, object] = {}
    if case == "two points":
        t, xy = t[:2], xy[:2]
    elif case == "zero length":
        xy = np.tile([0.3, 0.4], (20, 1))
    elif case == "nan xy":
        xy[5, 1] = np.nan
    elif case == "inf xy":
        xy[3, 0] = np.inf
    elif case == "nan t":
        t[4] = np.nan
    elif case == "equal t":
        t[7] = t[6]
    elif case == "decreasing t":
        t = t[::-1].copy()
    elif case == "shape":
        xy = np.column_stack([xy, xy[:, :1]])
    elif case == "nan start":
        start[0] = np.nan
    elif case == "small grid":
        kw["grid"] = 20
    elif case == "bad rate":
        kw["rate"] = 0.0
    with pytest.raises(InvalidInput) as err:
        generalize(t, xy, start, **kw)  # type: ignore[arg-type]
    assert err.value.field == field
    assert field in str(err.value) or (field == "xy" and "points" in str(err.value)) or field == "grid"


def test_settings_are_checked() -> None:
    with pytest.raises(InvalidInput) as err:
        FluidSettings(group_lead=1.5)
    assert err.value.field == "group_lead"
    with pytest.raises(InvalidInput) as err:
        FluidSettings(grid=49)
    assert err.value.field == "grid"
    for name in ("group_sink", "group_sink_fade"):
        with pytest.raises(InvalidInput) as err:
            FluidSettings(**{name: -1.0})  # type: ignore[arg-type]
        assert err.value.field == name


# --------------------------------------------------------------------------- obstacle specs and rasterization


def test_obstacle_specs() -> None:
    assert obstacle_from_spec("circle:0.1,-2e-2,0.5") == Circle(0.1, -0.02, 0.5)
    assert obstacle_from_spec(" polygon:0,0; 1,0; 1,1 ") == Polygon(((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)))
    for bad in ("circle:1,2", "circle:1,2,-1", "circle:a,b,c", "polygon:0,0;1,1", "square:1,2,3", "circle", ""):
        with pytest.raises(InvalidInput) as err:
            obstacle_from_spec(bad)
        assert err.value.field == "obstacle"
        assert repr(bad) in str(err.value)


def test_rasterize_marks_every_cell_the_shape_touches() -> None:
    origin = np.array([0.0, 0.0])
    disc = rasterize(Circle(0.5, 0.5, 0.12), origin, 0.1, 10, 10)
    # the disc touches the four cells around (0.5, 0.5) and their edge neighbours, nothing at a distance
    assert disc[4, 4] and disc[5, 5] and disc[4, 5] and disc[5, 4] and disc[3, 4] and disc[6, 5]
    assert not disc[3, 3] and not disc[6, 6] and disc.sum() == 12
    tri = rasterize(Polygon(((0.05, 0.05), (0.95, 0.05), (0.05, 0.95))), origin, 0.1, 10, 10)
    assert tri[0, 0] and tri[8, 0] and tri[0, 8] and tri[4, 4] and not tri[9, 9] and not tri[6, 6]


# --------------------------------------------------------------------------- kernels against NumPy


@needs_numba
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tracer_and_preset_kernels_agree_with_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    g = Grid(17, 13, 0.05, 0.05)
    U0, V0, U1, V1 = (rng.normal(size=g.shape) for _ in range(4))
    xs = rng.uniform(-0.02, 17 * 0.05 + 0.02, 50)
    ys = rng.uniform(-0.02, 13 * 0.05 + 0.02, 50)
    ref_u = _interp_np(U0, xs, ys, 0.05, 0.05, True)
    ref_v = _interp_np(V0, xs, ys, 0.05, 0.05, False)
    for k in range(50):
        assert _numba.interp_u(U0, xs[k], ys[k], 0.05, 0.05) == pytest.approx(ref_u[k], rel=1e-12, abs=1e-12)
        assert _numba.interp_v(V0, xs[k], ys[k], 0.05, 0.05) == pytest.approx(ref_v[k], rel=1e-12, abs=1e-12)
        a = _rk4_np(U0, V0, U1, V1, xs[k], ys[k], 0.004, 0.05, 0.05)
        b = _numba.rk4(U0, V0, U1, V1, xs[k], ys[k], 0.004, 0.05, 0.05)
        assert np.allclose(a, b, rtol=1e-12, atol=1e-14)
    # interpolation reproduces the staggered values at their own positions
    assert _numba.interp_u(U0, 3 * 0.05, (4 - 0.5) * 0.05, 0.05, 0.05) == pytest.approx(U0[3, 4])
    assert _numba.interp_v(V0, (5 - 0.5) * 0.05, 2 * 0.05, 0.05, 0.05) == pytest.approx(V0[5, 2])
    pts = np.column_stack([rng.uniform(0, 0.85, 9), rng.uniform(0, 0.65, 9)])
    vel = rng.normal(size=(9, 2))
    tan = vel / np.linalg.norm(vel, axis=1)[:, None]
    tan[3] = 0.0  # a point at rest pulls with its whole offset
    A = [U0.copy(), V0.copy(), U0.copy(), V0.copy()]
    _preset_np(A[0], A[1], g.uface, g.vface, pts, vel, tan, 2.5, 0.7, 0.3, 0.05, 0.05)
    _numba.preset(A[2], A[3], g.uface, g.vface, pts, vel, tan, 2.5, 0.7, 0.3, 0.05, 0.05)
    np.testing.assert_allclose(A[0], A[2], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(A[1], A[3], rtol=1e-12, atol=1e-12)
    assert not np.allclose(A[0], U0)  # it did change something


@needs_numba
def test_generalize_backends_agree() -> None:
    t, xy = half_circle(40)
    disc = Circle(0.0, 0.1, 0.02)
    a = generalize(t, xy, xy[0] + [0.0, 0.01], obstacles=[disc], settings=FluidSettings(backend="numpy"))
    b = generalize(t, xy, xy[0] + [0.0, 0.01], obstacles=[disc], settings=FluidSettings(backend="fast"))
    assert isinstance(a, GeneralizedPath)
    assert a.t.shape == b.t.shape
    np.testing.assert_allclose(a.xy, b.xy, atol=1e-7)
