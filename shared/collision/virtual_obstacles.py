"""Virtual obstacles: grid cells the instrument cannot visit without a collision (thesis 5.7.5).

The 2-D primitives are generalized by a fluid simulation on a grid placed in
3-D space (thesis 5.7). A cell whose positions would make some part of the
cell collide, or which the instrument cannot reach at all, must be an obstacle
for the fluid ("virtual obstacle"). As the thesis does, each cell is divided
into ``s x s`` subcells (5 x 5 in the thesis), the instrument is put at the
3-D position of every subcell, the trocar kinematics and the robot's inverse
kinematics give the arm's joints, and the arm's boxes are checked against the
other arms (at their fixed postures), the scene and the arm itself (thesis 3.2).
A cell is an obstacle when any of its subcells collides or cannot be reached.

Choices
-------
* The point put on a subcell is the finger pivot V, the origin of the virtual
  instrument frame the trocar kinematics takes (thesis 3.3.4).
* The thesis sets only the 3-D position of each subcell. The orientation is by
  default the straight instrument along its shaft: ``R_0V = R_0I``, the initial
  shaft frame of thesis 3.3.4 (``x`` along ``P -> V``, ``y`` parallel to the
  xy0-plane), which gives wrist and yaw 0 and the roll that frame implies.
  ``orientation`` may instead fix one rotation ``(3, 3)`` for every subcell.
* Subcell centres: cell ``(i, j)``, subcell ``(a, b)`` lies at
  ``origin + ((i + (a + 1/2)/s) u + (j + (b + 1/2)/s) v) cell_size``; ``origin``
  is the outer corner of cell ``(0, 0)``, ``i`` runs along ``u``, ``j`` along ``v``.
* Reasons. Each subcell gets the first failure of the pipeline (trocar:
  INSERTION (also V too close to the port), INSTRUMENT_LIMIT; robot:
  UNREACHABLE, JOINT_LIMIT; then COLLISION), a cell the most important of its
  subcells' reasons in the order COLLISION, UNREACHABLE, JOINT_LIMIT,
  INSTRUMENT_LIMIT, INSERTION.
* Post-processing for the fluid solver. The thesis asks that "all obstacle
  cells need at least two direct neighbors". The scheme of Griebel, Dornseifer
  and Neunhoeffer (NaSt2D, *Numerical Simulation in Fluid Dynamics*, 1998),
  which the fluid worker follows, is stricter: an obstacle cell may have at
  most two fluid neighbours, and not two opposite ones (fluid to the north and
  the south, or to the east and the west), so single cells and walls one cell
  thick are not representable. Since at most two neighbours, not opposite,
  implies no opposite pair and every cell with three or four fluid neighbours
  has an opposite pair, the rule is "no obstacle cell between two fluid cells
  on one axis"; it implies the thesis' condition. :func:`grow_to_nast2d` fixes
  violations only by growing the obstacle, never by removing one: an obstacle
  cell with fluid on both sides in ``v`` turns its ``+v`` neighbour into an
  obstacle, one with fluid on both sides in ``u`` its ``+u`` neighbour, until
  nothing changes (obstacles only grow on a finite grid, so this terminates).
  A single cell becomes a 2 x 2 block, a one-cell wall a two-cell wall. The
  outer boundary of the grid counts as wall. Grown cells get the reason GROWN.
* Speed. The arm's boxes for all positions come from one batched chain; the
  other arms' boxes are computed once. The broad phase runs per position: the
  arm's AABB against each other arm's AABB and each scene object's, then each
  of the arm's boxes against the other arm's AABB and against its single
  boxes; only the surviving (position, box, box) triples reach the OBB test,
  one vectorized call per (other arm, arm part) and per self pair. Positions
  the kinematics rejected are not collision-checked. The collision stages run on
  blocks of positions (``_POSITION_BLOCK``) whose temporaries stay in cache, and
  the NumPy narrow phase reads the boxes' axes straight from the component rows
  of the frames (:func:`~shared.collision.models._narrow_arrays`); both give the
  same decisions as one pass through :func:`~shared.collision.obb.obb_overlap`. The CPU path is the
  product; there is no GPU path. The default poses are built on component rows
  and are rigid by construction, so the kinematics take them without checking
  them again and run the trocar, the flange transform and the robot IK block by
  block (``shared.kinematics.chain._arm_rows_from_rigid_poses``): the same joints
  and status as :func:`~shared.kinematics.chain.arm_joints_from_instrument_pose_batch`,
  which still takes a given ``orientation``.
* Backends. ``"numpy"`` is the reference above. ``"fast"`` (the default) runs
  the boxes, the broad phase and the narrow phase of each block as one compiled
  loop (:mod:`shared.collision._numba`) where numba is installed
  (a dependency of ``aramis``) and is ``"numpy"`` otherwise; it gives the same hits,
  position by position, as the reference (the same operations in the same
  order; tested on random input). Its stage times count the frames and boxes as
  "boxes", the fused broad and narrow phase as "broad", and only the NumPy test
  of spheres (not a box test, left to the reference) as "narrow". ``"fcl"`` runs
  the reference broad phase with python-fcl's narrow phase, for comparison.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.cell import CellConfig, arm_kinematics
from shared.collision import _numba
from shared.collision.models import (
    Backend,
    CellCollisionModel,
    _arm_aabbs,
    _box_arrays,
    _Boxes,
    _Chain,
    _check_backend,
    _fixed_box_arrays,
    _narrow,
    _narrow_arrays,
    _overlap,
    _Parts,
    _scene_aabb,
    _scene_narrow,
    _world_boxes,
)
from shared.collision.scene import Scene, SceneObject, Sphere, bounding_obb
from shared.errors import InvalidInput
from shared.kinematics.chain import (
    ArmBatch,
    ArmStatus,
    _arm_rows_from_rigid_poses,
    _ArmRows,
    arm_joints_from_instrument_pose_batch,
)
from shared.kinematics.transforms import FloatArray, as_rotation

__all__ = [
    "ObstacleBackend",
    "ObstacleReason",
    "SimulationGrid",
    "VirtualObstacleMap",
    "grow_to_nast2d",
    "nast2d_violations",
    "obstacle_backend",
    "virtual_obstacles",
]


class ObstacleReason(IntEnum):
    """Why a cell (or subcell) is an obstacle."""

    FREE = 0
    COLLISION = 1
    UNREACHABLE = 2
    JOINT_LIMIT = 3
    INSTRUMENT_LIMIT = 4
    INSERTION = 5
    GROWN = 6


_FROM_ARM = {
    ArmStatus.OK: ObstacleReason.FREE,
    ArmStatus.INVALID: ObstacleReason.UNREACHABLE,
    ArmStatus.TOO_CLOSE_TO_PORT: ObstacleReason.INSERTION,
    ArmStatus.INSERTION: ObstacleReason.INSERTION,
    ArmStatus.INSTRUMENT_LIMIT: ObstacleReason.INSTRUMENT_LIMIT,
    ArmStatus.UNREACHABLE: ObstacleReason.UNREACHABLE,
    ArmStatus.JOINT_LIMIT: ObstacleReason.JOINT_LIMIT,
}
#: Rank of each reason when a cell's subcells disagree (higher wins); index = reason code.
_RANK = np.array([0, 5, 4, 3, 2, 1, 0], dtype=np.int8)
_BY_RANK = np.array(
    [
        ObstacleReason.FREE,
        ObstacleReason.INSERTION,
        ObstacleReason.INSTRUMENT_LIMIT,
        ObstacleReason.JOINT_LIMIT,
        ObstacleReason.UNREACHABLE,
        ObstacleReason.COLLISION,
    ],
    dtype=np.int8,
)


# --------------------------------------------------------------------------- the grid


def _vector(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise InvalidInput(f"Expected {name} with shape (3,), got {arr.shape}", field=name)
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name} contains NaN or infinite values", field=name)
    return arr


def _count(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) < 1:
        raise InvalidInput(f"{name} must be an integer >= 1, got {value!r}", field=name)
    return int(value)


@dataclass(frozen=True)
class SimulationGrid:
    """A 2-D simulation grid placed in 3-D (thesis 5.7.5: "the grid is already transformed").

    origin    : (3,) outer corner of cell (0, 0) in frame 0, m
    axis_u    : (3,) unit vector along the cell index i
    axis_v    : (3,) unit vector along the cell index j, orthogonal to axis_u
    cell_size : edge of a cell, m
    nx, ny    : cells along u and v, >= 1
    subcells  : s, each cell has s x s subcells (thesis: 5)
    """

    origin: FloatArray
    axis_u: FloatArray
    axis_v: FloatArray
    cell_size: float
    nx: int
    ny: int
    subcells: int = 5

    def __post_init__(self) -> None:
        o = _vector(self.origin, "origin")
        u = _vector(self.axis_u, "axis_u")
        v = _vector(self.axis_v, "axis_v")
        for name, a in (("axis_u", u), ("axis_v", v)):
            if abs(float(np.linalg.norm(a)) - 1.0) > 1e-9:
                raise InvalidInput(f"{name} must be a unit vector, its length is {np.linalg.norm(a):.6g}", field=name)
        if abs(float(u @ v)) > 1e-9:
            raise InvalidInput(f"axis_v must be orthogonal to axis_u, their dot product is {u @ v:.3g}", field="axis_v")
        size = float(self.cell_size)
        if not np.isfinite(size) or size <= 0.0:
            raise InvalidInput(f"cell_size must be a positive length in m, got {self.cell_size!r}", field="cell_size")
        object.__setattr__(self, "origin", o)
        object.__setattr__(self, "axis_u", u)
        object.__setattr__(self, "axis_v", v)
        object.__setattr__(self, "cell_size", size)
        object.__setattr__(self, "nx", _count(self.nx, "nx"))
        object.__setattr__(self, "ny", _count(self.ny, "ny"))
        object.__setattr__(self, "subcells", _count(self.subcells, "subcells"))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.nx, self.ny)

    def subcell_centres(self) -> FloatArray:
        """Centres of all subcells in frame 0, shape ``(nx s, ny s, 3)`` (module docstring)."""
        s = self.subcells
        step = self.cell_size / s
        a = (np.arange(self.nx * s) + 0.5) * step
        b = (np.arange(self.ny * s) + 0.5) * step
        out: FloatArray = self.origin + a[:, None, None] * self.axis_u + b[None, :, None] * self.axis_v
        return out

    def cell_centres(self) -> FloatArray:
        """Centres of the cells in frame 0, shape ``(nx, ny, 3)``."""
        a = (np.arange(self.nx) + 0.5) * self.cell_size
        b = (np.arange(self.ny) + 0.5) * self.cell_size
        out: FloatArray = self.origin + a[:, None, None] * self.axis_u + b[None, :, None] * self.axis_v
        return out


# --------------------------------------------------------------------------- post-processing


def nast2d_violations(mask: ArrayLike) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Obstacle cells with fluid on both sides along v (first) and along u (second), each ``(nx, ny)``.

    mask : (nx, ny) bool, True = obstacle; the outside of the grid counts as wall.
    """
    obst = np.asarray(mask, dtype=bool)
    fluid = ~np.pad(obst, 1, constant_values=True)
    along_v = obst & fluid[1:-1, 2:] & fluid[1:-1, :-2]
    along_u = obst & fluid[2:, 1:-1] & fluid[:-2, 1:-1]
    return along_v, along_u


def grow_to_nast2d(mask: ArrayLike) -> NDArray[np.bool_]:
    """A growth of ``mask`` (by the rule of the module docstring) that NaSt2D accepts; it never removes an obstacle.

    mask : (nx, ny) bool, True = obstacle; returns a new (nx, ny) bool array that contains ``mask``.
    """
    obst = np.array(mask, dtype=bool)
    if obst.ndim != 2:
        raise InvalidInput(f"Expected mask with shape (nx, ny), got {obst.shape}", field="mask")
    while True:
        along_v, along_u = nast2d_violations(obst)
        if not (along_v.any() or along_u.any()):
            return obst
        # both neighbours are fluid and inside the grid (the outside is wall), so the shifts stay in range
        obst[:, 1:] |= along_v[:, :-1]
        obst[1:, :] |= along_u[:-1, :]


# --------------------------------------------------------------------------- the map


@dataclass(frozen=True)
class VirtualObstacleMap:
    """Virtual obstacles of one grid (thesis 5.7.5), for the fluid solver and for display.

    mask           : (nx, ny) bool, True = obstacle (after post-processing)
    reason         : (nx, ny) int8 :class:`ObstacleReason` per cell (GROWN for cells added by post-processing)
    subcell_reason : (nx s, ny s) int8 reason per subcell, before post-processing
    grown          : (nx, ny) bool, cells added by post-processing
    hit            : (i, j) -> names of what the arm's parts hit in that cell ("arm2/link3", "scene/liver")
    pairs          : (i, j) -> the colliding pairs (arm part, other part)
    counts         : reason name -> number of cells
    timings        : stage -> seconds (poses, kinematics, boxes, broad, narrow, post)
    """

    mask: NDArray[np.bool_]
    reason: NDArray[np.int8]
    subcell_reason: NDArray[np.int8]
    grown: NDArray[np.bool_]
    hit: dict[tuple[int, int], tuple[str, ...]]
    pairs: dict[tuple[int, int], tuple[tuple[str, str], ...]]
    counts: dict[str, int]
    timings: dict[str, float] = field(default_factory=dict)


def _centre_components(grid: SimulationGrid) -> FloatArray:
    """:meth:`SimulationGrid.subcell_centres` as component rows ``(3, M)``, M = nx s * ny s in its order.

    The same operations per component, so the same values as ``subcell_centres().reshape(-1, 3).T``.
    """
    s = grid.subcells
    step = grid.cell_size / s
    a = (np.arange(grid.nx * s) + 0.5) * step
    b = (np.arange(grid.ny * s) + 0.5) * step
    out = np.empty((3, a.size, b.size))
    for c in range(3):
        np.add(grid.origin[c] + a[:, None] * grid.axis_u[c], b[None, :] * grid.axis_v[c], out=out[c])
    return out.reshape(3, -1)


#: Poses per block when moving the 16 entries from component rows to ``(M, 4, 4)``: a plain transposed
#: copy of a large batch reads with a large stride and is several times slower than blocks in cache.
_TRANSPOSE_BLOCK = 1024


def _orientations(Xc: FloatArray, port: FloatArray, orientation: ArrayLike | None) -> FloatArray:
    """Virtual instrument poses ``(M, 4, 4)`` at the subcell centres ``Xc`` (3, M) (module docstring)."""
    M = Xc.shape[1]
    if orientation is not None:
        T = np.zeros((M, 4, 4))
        T[:, 3, 3] = 1.0
        T[:, :3, 3] = Xc.T
        T[:, :3, :3] = as_rotation(orientation, "orientation").reshape(3, 3)
        return T
    d = Xc - port[:, None]  # (3, M): component rows
    # thesis 3.3.4 fig. 3.13: R_0I = Rz(theta) Ry(-phi), theta = atan2(dy, dx), phi = atan2(dz, dxy),
    # written out on its columns: x = d/|d|, y = (-s_theta, c_theta, 0), z = x cross y
    dxy = np.hypot(d[0], d[1])
    n = np.hypot(dxy, d[2])
    flat = dxy > 0.0  # atan2(0, 0) = 0: theta = 0 straight above or below the port
    ct = np.where(flat, d[0] / np.where(flat, dxy, 1.0), 1.0)
    st = np.where(flat, d[1] / np.where(flat, dxy, 1.0), 0.0)
    n_safe = np.where(n > 0.0, n, 1.0)  # V on the port: rejected by the trocar kinematics anyway
    cp, sp = np.where(n > 0.0, dxy / n_safe, 1.0), d[2] / n_safe
    # the 16 entries as rows, then a transposed copy in blocks: writing a column of (M, 4, 4) per entry is slower
    C = np.empty((16, M))
    np.multiply(ct, cp, out=C[0])
    np.multiply(st, cp, out=C[4])
    C[8] = sp
    np.negative(st, out=C[1])
    C[5] = ct
    np.multiply(ct, sp, out=C[2])
    np.negative(C[2], out=C[2])
    np.multiply(st, sp, out=C[6])
    np.negative(C[6], out=C[6])
    C[10] = cp
    C[3], C[7], C[11] = Xc
    C[9] = C[12] = C[13] = C[14] = 0.0
    C[15] = 1.0
    out = np.empty((M, 16))
    for s0 in range(0, M, _TRANSPOSE_BLOCK):
        out[s0 : s0 + _TRANSPOSE_BLOCK] = C[:, s0 : s0 + _TRANSPOSE_BLOCK].T
    return out.reshape(M, 4, 4)


@dataclass
class _Hits:
    pos: list[NDArray[np.intp]] = field(default_factory=list)  # row into the valid positions
    part: list[NDArray[np.intp]] = field(default_factory=list)  # global part index of the arm's part
    other: list[NDArray[np.intp]] = field(default_factory=list)  # index into the other names

    def add(self, pos: NDArray[np.intp], part: NDArray[np.intp], other: NDArray[np.intp]) -> None:
        if pos.size:
            self.pos.append(pos)
            self.part.append(part)
            self.other.append(other)

    def arrays(self) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        if not self.pos:
            e = np.zeros(0, dtype=np.intp)
            return e, e, e
        return np.concatenate(self.pos), np.concatenate(self.part), np.concatenate(self.other)


def virtual_obstacles(
    cell: CellConfig,
    arm: str,
    grid: SimulationGrid,
    postures: Mapping[str, tuple[ArrayLike, ArrayLike | None]],
    scene: Scene | None = None,
    *,
    model: CellCollisionModel | None = None,
    orientation: ArrayLike | None = None,
    backend: ObstacleBackend = "fast",
) -> VirtualObstacleMap:
    """Virtual obstacles for the instrument of ``arm`` moving on ``grid`` (thesis 5.7.5).

    cell        : the cell (the arm's robot, base, instrument and port)
    arm         : name of the arm whose instrument moves on the grid
    grid        : the grid in frame 0
    postures    : the other arms' fixed postures, name -> (q (6,), instrument joints (3,)/(4,) or None);
                  arms left out are not checked
    scene       : objects in the cell ("scene/<name>")
    model       : the cell's collision model (built from ``cell`` when None)
    orientation : (3, 3) fixed instrument rotation ``R_0V`` for every subcell; default: straight along the shaft
    backend     : "fast" (the compiled kernel of :mod:`shared.collision._numba` where numba is installed, else
                  "numpy"), "numpy" (the reference) or "fcl" (python-fcl for the narrow phase)
    """
    be = _check_obstacle_backend(backend)
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    if model is None:
        model = CellCollisionModel.from_cell(cell)
    k = model._arm_index(arm, field="arm")
    if arm in postures:
        raise InvalidInput(
            f"postures: {arm!r} is the arm on the grid; give only the other arms", field=f"postures[{arm}]"
        )
    kin = arm_kinematics(cell, arm)
    s, nx, ny = grid.subcells, grid.nx, grid.ny
    Xc = _centre_components(grid)  # (3, M)
    T_0_V = _orientations(Xc, kin.port, orientation)
    t1 = time.perf_counter()
    times["poses"] = t1 - t0

    # the default poses are rigid by construction wherever the subcell centres are finite
    if orientation is None and np.all(np.isfinite(Xc)):
        sol: _ArmRows | ArmBatch = _arm_rows_from_rigid_poses(kin, T_0_V)
    else:
        sol = arm_joints_from_instrument_pose_batch(kin, T_0_V)
    sub = np.zeros(Xc.shape[1], dtype=np.int8)
    for status, code in _FROM_ARM.items():
        sub[sol.status == status] = code
    valid = np.flatnonzero(sol.valid)
    t2 = time.perf_counter()
    times["kinematics"] = t2 - t1

    # the other arms' boxes once; the arm's at every reachable position, block by block
    arm_parts = _Parts.of([model.arms[k]])
    chain = _Chain.of([model.arms[k]])
    fixed, given = model._cell_boxes(postures)  # (P, 3)
    flo, fhi = _arm_aabbs(fixed, model._parts)  # (A, 3)
    other_names: list[str] = list(model._parts.names)
    scene_boxes: list[tuple[SceneObject, FloatArray, FloatArray]] = []
    if scene is not None:
        for obj in scene.objects:
            other_names.append(f"scene/{obj.name}")
            slo, shi = (v[:, None] for v in _scene_aabb(obj))
            scene_boxes.append((obj, slo, shi))
    hits = _Hits()
    stage = {"boxes": time.perf_counter() - t2, "broad": 0.0, "narrow": 0.0}
    kernel = _KernelData.of(model, k, fixed, given, flo, fhi, scene) if be == "fast" else None
    be_ref: Backend = "numpy" if be == "fast" else be
    for s0 in range(0, valid.size, _POSITION_BLOCK):
        rows = valid[s0 : s0 + _POSITION_BLOCK]
        if kernel is not None:
            _fast_block_hits(kernel, chain, arm_parts, sol.q[rows], sol.instrument[rows], s0, hits, stage)
            continue
        _block_hits(
            model,
            k,
            chain,
            arm_parts,
            sol.q[rows],
            sol.instrument[rows],
            fixed,
            given,
            flo,
            fhi,
            scene_boxes,
            be_ref,
            s0,
            hits,
            stage,
        )
    times["boxes"] = stage["boxes"]
    times["broad"] = stage["broad"]
    times["narrow"] = stage["narrow"]
    t4 = time.perf_counter()

    names = model._parts.names
    hit_pos, hit_part, hit_other = hits.arrays()
    flat = valid[hit_pos]  # subcell index
    sub[flat] = ObstacleReason.COLLISION
    sub2 = sub.reshape(nx * s, ny * s)
    ranks = _RANK[sub2].reshape(nx, s, ny, s).max(axis=(1, 3))
    reason = _BY_RANK[ranks]
    raw = reason != ObstacleReason.FREE
    mask = grow_to_nast2d(raw)
    grown = mask & ~raw
    reason = np.where(grown, np.int8(ObstacleReason.GROWN), reason).astype(np.int8)
    hit_map, pair_map = _hit_tables(flat, hit_part, hit_other, ny, s, names, other_names)
    counts = {code.name: int(np.count_nonzero(reason == code)) for code in ObstacleReason}
    times["post"] = time.perf_counter() - t4
    return VirtualObstacleMap(
        mask=mask,
        reason=reason,
        subcell_reason=sub2,
        grown=grown,
        hit=hit_map,
        pairs=pair_map,
        counts=counts,
        timings=times,
    )


#: Positions per block of the collision stages: the temporaries of a block stay in cache.
_POSITION_BLOCK = 8192

#: Backends of :func:`virtual_obstacles`: those of the cell check and "fast" (module docstring).
ObstacleBackend = Literal["fast", "numpy", "fcl"]


def _check_obstacle_backend(backend: str) -> Backend | Literal["fast"]:
    if backend == "fast":
        return "fast" if _numba.AVAILABLE else "numpy"
    if backend not in ("numpy", "fcl"):
        raise InvalidInput(f"Unknown collision backend {backend!r}; expected 'fast', 'numpy' or 'fcl'", field="backend")
    return _check_backend(backend)


def obstacle_backend(backend: str = "fast") -> str:
    """The backend :func:`virtual_obstacles` runs for ``backend``: "fast" falls back to "numpy" without numba."""
    return _check_obstacle_backend(backend)


@dataclass(frozen=True)
class _KernelData:
    """What the compiled kernel compares the arm with, for every position (:func:`collision_hits`'s arguments).

    Boxes come in groups: each other arm given a posture (the arm's AABB, then its part boxes, codes = their
    global part index) and each scene object tested by its bounding box (one box, code = its index into the
    other names). Spheres are left to the NumPy path.
    """

    base: int
    self_pairs: tuple[NDArray[np.intp], NDArray[np.intp]]
    groups: tuple[FloatArray, FloatArray, NDArray[np.intp], NDArray[np.bool_]]
    others: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.intp]]
    spheres: tuple[tuple[SceneObject, FloatArray, FloatArray, int], ...]

    @staticmethod
    def of(
        model: CellCollisionModel,
        k: int,
        fixed: _Boxes,
        given: NDArray[np.bool_],
        flo: FloatArray,
        fhi: FloatArray,
        scene: Scene | None,
    ) -> _KernelData:
        base = int(model._parts.starts[k])
        table = model._pairs
        sel = table.self_pair & (table.arm_i == k)
        g_lo: list[FloatArray] = []
        g_hi: list[FloatArray] = []
        start = [0]
        swap: list[bool] = []
        codes: list[int] = []
        axes: list[FloatArray] = []
        centre: list[FloatArray] = []
        half: list[FloatArray] = []
        b_lo: list[FloatArray] = []
        b_hi: list[FloatArray] = []
        for b, other in enumerate(model.arms):
            if b == k or not given[b]:
                continue
            ob = int(model._parts.starts[b])
            idx = np.arange(ob, ob + len(other.parts))
            g_lo.append(flo[b])
            g_hi.append(fhi[b])
            start.append(start[-1] + idx.size)
            swap.append(False)
            codes.extend(idx.tolist())
            axes.extend(fixed.frames[fixed.frame[idx], :3, :, fixed.arm[idx]])  # (3 axes, 3 components) each
            centre.extend(fixed.centre[idx])
            half.extend(fixed.half[idx])
            b_lo.extend(fixed.lo[idx])
            b_hi.extend(fixed.hi[idx])
        spheres: list[tuple[SceneObject, FloatArray, FloatArray, int]] = []
        n_names = len(model._parts.names)
        for s, obj in enumerate(scene.objects if scene is not None else ()):
            slo, shi = _scene_aabb(obj)
            if isinstance(obj, Sphere):
                spheres.append((obj, slo[:, None], shi[:, None], n_names + s))
                continue
            box = bounding_obb(obj)
            g_lo.append(slo)
            g_hi.append(shi)
            start.append(start[-1] + 1)
            swap.append(True)
            codes.append(n_names + s)
            axes.append(np.asarray(box.R, dtype=np.float64).reshape(3, 3).T)
            centre.append(np.asarray(box.centre, dtype=np.float64).reshape(3))
            half.append(np.asarray(box.half, dtype=np.float64).reshape(3))
            b_lo.append(slo)
            b_hi.append(shi)

        def rows(v: list[FloatArray], shape: tuple[int, ...]) -> FloatArray:
            return np.array(v, dtype=np.float64).reshape(-1, *shape)

        return _KernelData(
            base=base,
            self_pairs=(table.i[sel] - base, table.j[sel] - base),
            groups=(rows(g_lo, (3,)), rows(g_hi, (3,)), np.array(start, dtype=np.intp), np.array(swap, dtype=bool)),
            others=(
                rows(b_lo, (3,)),
                rows(b_hi, (3,)),
                rows(axes, (3, 3)),
                rows(centre, (3,)),
                rows(half, (3,)),
                np.array(codes, dtype=np.intp),
            ),
            spheres=tuple(spheres),
        )


def _fast_block_hits(
    kernel: _KernelData,
    chain: _Chain,
    arm_parts: _Parts,
    q: FloatArray,
    inst: FloatArray,
    offset: int,
    hits: _Hits,
    stage: dict[str, float],
) -> None:
    """:func:`_block_hits` through the compiled kernel: the same hits, the broad and narrow phase in one pass.

    The kernel's time counts as "broad"; "narrow" holds only the spheres' NumPy test.
    """
    t0 = time.perf_counter()
    frames = chain.frames(q[:, None, :], inst[:, None, 0], inst[:, None, 1])
    F = frames.reshape(frames.shape[:4])  # (8, 4, 3, n): one arm
    centre, lo, hi = _numba.part_boxes(F, arm_parts.frame, arm_parts.centre, arm_parts.half)
    t1 = time.perf_counter()
    stage["boxes"] += t1 - t0
    base = kernel.base
    pos, part, other = _numba.collision_hits(
        F, arm_parts.frame, arm_parts.half, (centre, lo, hi), kernel.self_pairs, kernel.groups, kernel.others
    )
    # self pairs come back as -1 - j for the arm's own part j
    other = np.where(other < 0, base - 1 - other, other)
    hits.add(pos + offset, part + base, other)
    t2 = time.perf_counter()
    stage["broad"] += t2 - t1
    if kernel.spheres:
        moving = _Boxes(
            frames=frames,
            arm=arm_parts.arm,
            frame=arm_parts.frame,
            centre=centre,
            half=arm_parts.half,
            lo=lo,
            hi=hi,
        )
        mlo, mhi = lo.min(axis=0), hi.max(axis=0)
        for obj, slo, shi, code in kernel.spheres:
            _scene_block_hits(moving, mlo, mhi, obj, slo, shi, code, "numpy", base, offset, hits)
        stage["narrow"] += time.perf_counter() - t2


def _block_hits(
    model: CellCollisionModel,
    k: int,
    chain: _Chain,
    arm_parts: _Parts,
    q: FloatArray,
    inst: FloatArray,
    fixed: _Boxes,
    given: NDArray[np.bool_],
    flo: FloatArray,
    fhi: FloatArray,
    scene_boxes: list[tuple[SceneObject, FloatArray, FloatArray]],
    be: Backend,
    offset: int,
    hits: _Hits,
    stage: dict[str, float],
) -> None:
    """Collisions of arm ``k`` at one block of positions (joints ``q`` (n, 6), ``inst`` (n, 4)).

    Adds to ``hits`` with rows counted from ``offset`` and the stage times to ``stage`` (module docstring).
    """
    t0 = time.perf_counter()
    frames = chain.frames(q[:, None, :], inst[:, None, 0], inst[:, None, 1])
    moving = _world_boxes(frames, arm_parts)  # (Pa, 3, n)
    mlo, mhi = (m[0] for m in _arm_aabbs(moving, arm_parts))  # (3, n)
    t1 = time.perf_counter()
    stage["boxes"] += t1 - t0
    base = int(model._parts.starts[k])
    narrow = 0.0
    table = model._pairs
    for b, other in enumerate(model.arms):
        if b == k:
            sel = table.self_pair & (table.arm_i == k)
            for i0, j0 in zip((table.i[sel] - base).tolist(), (table.j[sel] - base).tolist(), strict=True):
                pos = np.flatnonzero(_overlap(moving.lo[i0], moving.hi[i0], moving.lo[j0], moving.hi[j0], axis=0))
                if pos.size == 0:
                    continue
                tn = time.perf_counter()
                i, j = np.full(pos.size, i0), np.full(pos.size, j0)
                if be == "numpy":
                    hit = _narrow_arrays(_box_arrays(moving, i0, pos), _box_arrays(moving, j0, pos))
                else:
                    hit = _narrow(moving.take(i, pos), moving.take(j, pos), be)
                hits.add(pos[hit] + offset, i[hit] + base, j[hit] + base)
                narrow += time.perf_counter() - tn
            continue
        if not given[b]:
            continue
        # thesis 3.2: the robots' AABBs first
        near = np.flatnonzero(_overlap(mlo, mhi, flo[b][:, None], fhi[b][:, None], axis=0))
        if near.size == 0:
            continue
        ob = int(model._parts.starts[b])
        nb = len(other.parts)
        olo, ohi = fixed.lo[ob : ob + nb, :, None], fixed.hi[ob : ob + nb, :, None]  # (nb, 3, 1)
        # each arm box against the other arm's AABB, then against each of its boxes
        m_ok = _overlap(moving.lo[:, :, near], moving.hi[:, :, near], flo[b][:, None], fhi[b][:, None], axis=1)
        for i0 in range(len(arm_parts.names)):
            pos = near[m_ok[i0]]
            if pos.size == 0:
                continue
            lo_i, hi_i = moving.lo[i0][:, pos], moving.hi[i0][:, pos]
            j, r = np.nonzero(_overlap(lo_i[None], hi_i[None], olo, ohi, axis=1))  # (nb, n)
            if r.size == 0:
                continue
            tn = time.perf_counter()
            i, p_ = np.full(r.size, i0), pos[r]
            if be == "numpy":
                hit = _narrow_arrays(_box_arrays(moving, i0, p_), _fixed_box_arrays(fixed, j + ob))
            else:
                hit = _narrow(moving.take(i, p_), fixed.take(j + ob), be)
            hits.add(p_[hit] + offset, i[hit] + base, j[hit] + ob)
            narrow += time.perf_counter() - tn
    n_names = len(model._parts.names)
    for s, (obj, slo, shi) in enumerate(scene_boxes):
        narrow += _scene_block_hits(moving, mlo, mhi, obj, slo, shi, n_names + s, be, base, offset, hits)
    stage["broad"] += time.perf_counter() - t1 - narrow
    stage["narrow"] += narrow


def _scene_block_hits(
    moving: _Boxes,
    mlo: FloatArray,
    mhi: FloatArray,
    obj: SceneObject,
    slo: FloatArray,
    shi: FloatArray,
    code: int,
    be: Backend,
    base: int,
    offset: int,
    hits: _Hits,
) -> float:
    """The arm's boxes at one block against one scene object (``code``: its index into the other names).

    Adds to ``hits`` and returns the seconds spent in the narrow phase.
    """
    near = np.flatnonzero(_overlap(mlo, mhi, slo, shi, axis=0))
    i, r = np.nonzero(_overlap(moving.lo[:, :, near], moving.hi[:, :, near], slo, shi, axis=1))
    pos = near[r]
    tn = time.perf_counter()
    if pos.size:
        hit = _scene_narrow(obj, moving.take(i, pos), be)
        hits.add(pos[hit] + offset, i[hit] + base, np.full(int(hit.sum()), code, dtype=np.intp))
    return time.perf_counter() - tn


def _hit_tables(
    flat: NDArray[np.intp],
    part: NDArray[np.intp],
    other: NDArray[np.intp],
    ny: int,
    s: int,
    names: tuple[str, ...],
    other_names: list[str],
) -> tuple[dict[tuple[int, int], tuple[str, ...]], dict[tuple[int, int], tuple[tuple[str, str], ...]]]:
    """Per cell: the names the arm hit, and the colliding pairs."""
    if flat.size == 0:
        return {}, {}
    ci = (flat // (ny * s)) // s
    cj = (flat % (ny * s)) // s
    cell_id = ci * ny + cj
    # one row per distinct (cell, part, other): a few per colliding cell
    n_other = len(other_names)
    n_part = len(names)
    key = np.unique((cell_id * n_part + part) * n_other + other)
    c_all, rest = np.divmod(key, n_part * n_other)
    p_all, o_all = np.divmod(rest, n_other)
    pairs: dict[tuple[int, int], set[tuple[str, str]]] = {}
    for c, p, o in zip(c_all.tolist(), p_all.tolist(), o_all.tolist(), strict=True):
        pairs.setdefault(divmod(c, ny), set()).add((names[p], other_names[o]))
    pair_map = {c: tuple(sorted(v)) for c, v in pairs.items()}
    hit_map = {c: tuple(sorted({o for _, o in v})) for c, v in pairs.items()}
    return hit_map, pair_map
