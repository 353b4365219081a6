"""``aramis bench collision``: virtual obstacles, OBB agreement with fcl, and the per-tick cell check.

Prints (read by a program, keep the format; the last three lines)::

    virtual_obstacles: 62500 positions <ms> ms vs fcl <ms> ms = <ratio>x
    agreement: <n> pairs <k> disagreements
    cell_check: p50 <us> us p99 <us> us

* virtual_obstacles (thesis 5.7.5): the ARAMIS cell, arm1's instrument on a
  50 x 50 grid of 5 x 5 subcells (62,500 positions) across its shaft 7 cm below
  its port, the other three arms at their home postures (straight instrument
  7 cm inside each port). Both timings run the whole map: poses, trocar
  kinematics and robot IK, the boxes, the broad phase, the narrow phase and the
  post-processing. Ours is the default backend ("fast": the compiled kernel
  where numba is installed, else NumPy; a line names the one that ran, and a
  warm-up run first keeps numba's compile or cache load out of the timing), the
  best of ``--repeats`` runs; the fcl
  time (the same pipeline with python-fcl doing the narrow phase) one run, or
  a run on ``--fcl-rows`` rows of the grid scaled to the whole grid. The lines
  before the result name the stages and where the time goes.
* agreement: random box pairs (random sizes, orientations and offsets) and
  grazing pairs (a pair moved along a random direction to the contact
  distance found by bisection, then scaled by ``1 -/+ 1e-4``: just inside and
  just outside contact), NumPy ``obb_overlap`` against fcl.
* cell_check: :meth:`CellCollisionModel.check` of the whole ARAMIS cell (four
  arms with instruments) for random postures within the joint limits, one
  posture per call as the gateway does every 3 ms.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

from shared.cell import CellConfig, arm_kinematics, home_postures, load_cell
from shared.collision.fcl_backend import fcl_obb_overlap
from shared.collision.models import CellCollisionModel
from shared.collision.obb import OBBs, obb_overlap
from shared.collision.virtual_obstacles import (
    SimulationGrid,
    VirtualObstacleMap,
    obstacle_backend,
    virtual_obstacles,
)
from shared.kinematics.chain import nominal_shaft_direction
from shared.kinematics.transforms import matrix_from_quaternion

GRID = 50
SUBCELLS = 5


def port_grid(cell: CellConfig, arm: str, size: float, rows: int = GRID) -> SimulationGrid:
    """A ``GRID`` x ``GRID`` grid of edge ``size`` across the arm's shaft, 7 cm below its port (first ``rows``)."""
    k = arm_kinematics(cell, arm)
    x = nominal_shaft_direction(k)
    u = np.cross(x, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(x, u)
    origin = k.port + 0.07 * x - 0.5 * size * (u + v)
    return SimulationGrid(origin, u, v, size / GRID, rows, GRID, SUBCELLS)


def _stages(m: VirtualObstacleMap) -> str:
    return ", ".join(f"{k} {v * 1e3:.1f}" for k, v in m.timings.items())


def bench_virtual_obstacles(
    cell: CellConfig, model: CellCollisionModel, repeats: int, fcl_rows: int, size: float
) -> tuple[float, float, VirtualObstacleMap, VirtualObstacleMap, bool]:
    postures = {n: p for n, p in home_postures(cell).items() if n != "arm1"}
    grid = port_grid(cell, "arm1", size)
    # warm-up: numba compiles (or loads its cache) on the first call
    virtual_obstacles(cell, "arm1", port_grid(cell, "arm1", size, rows=2), postures, model=model)
    best = np.inf
    ours = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        run = virtual_obstacles(cell, "arm1", grid, postures, model=model)
        elapsed = time.perf_counter() - t0
        if elapsed < best:
            best, ours = elapsed, run
    assert ours is not None
    if obstacle_backend() == "fast":
        # The pure NumPy path for reference, on the same grid.
        numpy_best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            plain = virtual_obstacles(cell, "arm1", grid, postures, model=model, backend="numpy")
            numpy_best = min(numpy_best, time.perf_counter() - t0)
        same_numpy = bool(np.array_equal(plain.mask, ours.mask) and np.array_equal(plain.reason, ours.reason))
        print(
            f"virtual_obstacles: pure NumPy backend {numpy_best * 1e3:.0f} ms on the same grid, "
            f"maps {'identical' if same_numpy else 'DIFFER'}"
        )
    rows = min(fcl_rows, GRID)
    fgrid = port_grid(cell, "arm1", size, rows=rows)
    t0 = time.perf_counter()
    ref = virtual_obstacles(cell, "arm1", fgrid, postures, model=model, backend="fcl")
    fcl_s = (time.perf_counter() - t0) * GRID / rows
    same = bool(np.array_equal(ref.mask, ours.mask[:rows]) if rows == GRID else True)
    return best * 1e3, fcl_s * 1e3, ours, ref, same


def _random_boxes(n: int, rng: np.random.Generator) -> OBBs:
    q = rng.normal(size=(n, 4))
    R = matrix_from_quaternion(q / np.linalg.norm(q, axis=1, keepdims=True))
    # sizes from thin plates and rods to cubes, 2 mm to 20 cm
    half = np.exp(rng.uniform(np.log(0.001), np.log(0.1), size=(n, 3)))
    return OBBs(rng.uniform(-0.15, 0.15, size=(n, 3)), R, half)


def agreement_pairs(n: int, rng: np.random.Generator) -> tuple[OBBs, OBBs]:
    """``n`` random pairs: half of them anywhere, a quarter just inside contact, a quarter just outside."""
    n_rand = n // 2
    n_graze = (n - n_rand) // 2
    a, b = _random_boxes(n_rand, rng), _random_boxes(n_rand, rng)
    a2, b2 = _random_boxes(n_graze, rng), _random_boxes(n_graze, rng)
    d = rng.normal(size=(n_graze, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lo = np.zeros(n_graze)  # same centre: overlapping
    hi = np.linalg.norm(a2.half, axis=1) + np.linalg.norm(b2.half, axis=1) + 1e-3  # spheres apart: separated
    # along a ray the offsets where two convex bodies overlap form one interval from 0: bisect its end
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        hit = obb_overlap(a2, OBBs(a2.centre + mid[:, None] * d, b2.R, b2.half))
        lo = np.where(hit, mid, lo)
        hi = np.where(hit, hi, mid)
    t = 0.5 * (lo + hi)
    inside = OBBs(a2.centre + (t * (1 - 1e-4))[:, None] * d, b2.R, b2.half)
    outside = OBBs(a2.centre + (t * (1 + 1e-4))[:, None] * d, b2.R, b2.half)
    A = OBBs(
        np.concatenate([a.centre, a2.centre, a2.centre]),
        np.concatenate([a.R, a2.R, a2.R]),
        np.concatenate([a.half, a2.half, a2.half]),
    )
    B = OBBs(
        np.concatenate([b.centre, inside.centre, outside.centre]),
        np.concatenate([b.R, inside.R, outside.R]),
        np.concatenate([b.half, inside.half, outside.half]),
    )
    return A, B


def bench_cell_check(cell: CellConfig, model: CellCollisionModel, n: int, rng: np.random.Generator) -> np.ndarray:
    lims = {a.name: a.robot.joint_limits for a in cell.arms}
    postures = [
        {name: (rng.uniform(*lim.T), rng.uniform(-1.0, 1.0, size=4)) for name, lim in lims.items()} for _ in range(n)
    ]
    for p in postures[:50]:  # warm-up
        model.check(p)
    times = np.empty(n)
    collides = 0
    for i, p in enumerate(postures):
        t0 = time.perf_counter()
        r = model.check(p)
        times[i] = time.perf_counter() - t0
        collides += r.collides
    print(f"cell_check: {n} random postures of {len(cell.arms)} arms, {len(model.names)} boxes, {collides} colliding")
    return times


def main(argv: Sequence[str] = ()) -> int:
    parser = argparse.ArgumentParser(prog="aramis bench collision")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--fcl-rows", type=int, default=GRID, help="grid rows the fcl run covers (scaled to 50)")
    parser.add_argument("--grid-size", type=float, default=0.1, help="edge of the grid, m")
    parser.add_argument("--pairs", type=int, default=100_000)
    parser.add_argument("--postures", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args(list(argv))
    rng = np.random.default_rng(args.seed)
    cell = load_cell("aramis")
    model = CellCollisionModel.from_cell(cell)

    ours_ms, fcl_ms, ours, ref, same = bench_virtual_obstacles(cell, model, args.repeats, args.fcl_rows, args.grid_size)
    print(
        f"virtual_obstacles: ARAMIS arm1, {GRID}x{GRID} cells x {SUBCELLS}x{SUBCELLS} subcells, "
        f"{args.grid_size * 100:.0f} cm square 7 cm below the port, arms 2-4 at home; IK included in both"
    )
    backend = obstacle_backend()
    if backend == "fast":
        import numba

        print(f"virtual_obstacles: backend fast (numba {numba.__version__} kernel for boxes, broad and narrow phase)")
    else:
        print("virtual_obstacles: backend numpy (numba is not installed)")
    print(f"virtual_obstacles: {backend} stages of the best run (ms): {_stages(ours)}")
    print(f"virtual_obstacles: fcl stages (ms): {_stages(ref)}")
    print(f"virtual_obstacles: cells {ours.counts}")
    if args.fcl_rows < GRID:
        print(f"virtual_obstacles: fcl timed on {args.fcl_rows} of {GRID} grid rows and scaled to the whole grid")
    else:
        print(f"virtual_obstacles: {backend} and fcl masks {'agree' if same else 'DIFFER'}")

    A, B = agreement_pairs(args.pairs, rng)
    ours_hit = obb_overlap(A, B)
    t0 = time.perf_counter()
    ref_hit = fcl_obb_overlap(A, B)
    fcl_pairs_s = time.perf_counter() - t0
    bad = int(np.count_nonzero(ours_hit != ref_hit))
    print(
        f"agreement: {args.pairs} pairs, half random, a quarter each 1e-4 inside and outside contact; "
        f"{int(ours_hit.sum())} overlapping; fcl {fcl_pairs_s * 1e3:.0f} ms"
    )

    times = bench_cell_check(cell, model, args.postures, rng)
    p50, p99 = np.percentile(times, [50, 99]) * 1e6

    n_pos = GRID * GRID * SUBCELLS * SUBCELLS
    print(f"virtual_obstacles: {n_pos} positions {ours_ms:.0f} ms vs fcl {fcl_ms:.0f} ms = {fcl_ms / ours_ms:.1f}x")
    print(f"agreement: {A.shape[0]} pairs {bad} disagreements")
    print(f"cell_check: p50 {p50:.0f} us p99 {p99:.0f} us")
    return 0
