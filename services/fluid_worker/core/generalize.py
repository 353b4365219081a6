"""Generalization of a 2-D movement primitive by a time-dependent fluid simulation (thesis 5.7.4 item 1, 5.8).

A demonstrated path (timestamps ``t`` and points ``xy`` in its plane) is
reproduced from a new start point, around obstacles, by stirring a fluid along
the demonstration and tracing a particle released at the start:

1. **Domain.** Without a mask: the bounding box of the demonstration, the start
   and the obstacles, widened by ``margin`` times its longer side on every
   side, cut into square cells, ``grid`` of them along the longer side (the
   thesis: "at least 50 x 50"). With an :class:`ObstacleMask` the simulation
   runs on the mask's own grid (the virtual obstacles of thesis 5.7.5 are
   computed for the simulation grid) and ``grid`` is not used. Circles and
   polygons are rasterized onto the grid (a cell is an obstacle when it touches
   the shape), and the obstacle set is grown until the NaSt2D boundary rules
   hold (:func:`shared.collision.virtual_obstacles.grow_to_nast2d`); the outer
   boundary is a no-slip wall (thesis: velocities at boundaries are zero).
2. **Units.** The solver runs in units of the domain's longer side ``L`` and the
   demonstration's mean speed ``U`` (time unit ``L / U``); ``reynolds`` is
   ``U L / nu`` in these units. The thesis fixes no value, only "low enough to
   suppress small vortices" (5.8). The default 60 makes the cell Reynolds
   number about 1 at the mean speed on a 50-cell grid (viscosity dominates at
   the scale of the stirring, no eddies form); values from 30 to 120 gave the
   same quality, and lower values only cost time steps (the viscous limit of
   the time step scales with the Reynolds number); see
   docs/decisions/0008-fluid-reynolds-number-60.md.
3. **Spline and arc length.** The demonstration is a cubic spline ``S(t)`` over
   its own timestamps, so ``S'(t)`` is the demonstrated velocity (the thesis
   stores the speed as a feature; the spline over time carries it). Arc length
   is tabulated on a fine parameter grid and inverted by interpolation, which
   replaces the thesis' step-halving search for ``S(x + dx)`` at distance ``d``
   (same result, no iteration, "binary search or better" as asked).
4. **Stirring (5.7.4, with the 5.8 fix).** Not one point but a group of
   ``group_size`` consecutive points at equal arc-length spacing ``d`` (one cell,
   as in the thesis) is stirred; the group rides along the path with the
   demonstration (its reference point is ``S(t)`` at simulation time ``t``, a
   fraction ``group_lead`` of the group ahead of it: mostly behind, where the
   wake of the moving group draws fluid in towards the path). Each point
   carries the demonstrated velocity at its arc length. The thesis projects a
   sampled point outside the grid or in an obstacle to the nearest valid
   point; for a path that crosses an obstacle through its middle that sends
   neighbouring points to opposite sides, and a particle stalls at the
   obstacle's front. So the stirring path instead detours: each part of the
   dense track that runs through obstacle cells (grown by ``clearance``
   cells) is replaced by the shortest 8-connected route through free cells
   between the two ends of that part (smoothed), traversed in the time the
   demonstration took for the part it replaces; only a track that starts or
   ends in an obstacle, or a part with no route around, is projected point by
   point as in the thesis. The velocities are
   preset on the faces around each point with bilinear hat weights of radius
   ``stir_radius`` cells (the thesis interpolates the four faces of the cell);
   a face takes the weighted mean of the points' velocities, blended with the
   simulated value by the total weight (at most 1), so the group moves without
   jumps. All other velocities come from the simulation. ``pull`` may add a
   preset velocity towards the path (per cell of distance); it is off by
   default because in tests it made offset starts worse: the fluid is
   incompressible, and the projection turns a converging preset into a jet
   that pushes fluid away elsewhere. With the group's sink (item 5) setting
   the timing, the choice of ``group_lead`` hardly matters; 0.2 stays (both:
   docs/decisions/0010-no-pull-and-group-lead-0-2.md).
5. **The group's sink.** An incompressible flow cannot converge onto a line,
   only towards a sink, so the stirred fluid alone carries a particle started
   off the path along beside it. The group therefore drains the fluid where it
   stirs: a sink of the same form as the end's outflow (below: ``sink_cells``
   wide, density by overlap, momentum removed with the fluid) rides at the
   demonstrated position ``S(t)``, of strength ``group_sink`` times the mean
   demonstrated speed across its block's perimeter, faded out with the stirring
   while the end's outflow is faded in, and balanced, like the outflow, by
   inflow through the walls. The particle falls into the moving sink and rides
   in it about a quarter of a cell behind its centre, so the sink also holds
   the particle to the demonstrated timing. Near obstacles the sink fades out,
   linearly from full strength ``group_sink_fade`` cells beyond
   ``clearance + 1`` cells from the nearest obstacle cell or wall to 0 at
   ``clearance + 1``: where a detour turns back round the tip of a thin wall
   the sink on the far side pulls the particle onto the wall, where the no-slip
   condition holds it for good (the mask case of the tests). The bench's
   numbers for each ``group_sink``, and the settings tried with the sink and
   not kept (``group_size``, ``stir_radius``, ``sink_cells``, ``arrive_tol``,
   scaled presets, finer grids), are in
   docs/decisions/0009-sink-riding-with-the-stirring-group.md. The sink's fast
   return onto the demonstrated path is what puts the primitive behind a DMP
   from where another demonstration of the shape started (a person keeps the
   start's displacement longer); carrying that displacement along the path
   wins there only by falling behind the DMP from the offset start, so it is
   not done
   (docs/decisions/0027-fluid-from-another-demonstrations-start.md).
6. **Outflow (5.8).** At the end point a block of about ``sink_cells x sink_cells``
   fluid cells is a mass sink (``div u = s < 0`` there); its strength is faded
   in by a sigmoid centred at ``outflow_centre`` times the demonstrated
   duration with width ``outflow_width`` times it, while the stirring is faded
   out by the complementary sigmoid. An incompressible fluid in a closed box
   cannot lose mass, so the sink (with the group's, item 5) is balanced by an
   equal inflow through the walls (uniform normal velocity on the wall faces
   next to fluid cells). The
   sink's strength is ``outflow_speed`` times the mean speed across the block's
   perimeter. Its density is spread over the cells by their overlap with a
   ``sink_cells``-wide square centred on the end point, so the fluid converges
   on the end point itself rather than on a cell corner, and the sink removes
   the fluid with its momentum (nast2d module docstring), without which the
   inflow overshoots the sink.
7. **Particle.** A particle released at the start is traced through the
   bilinearly interpolated staggered field with the classical Runge-Kutta
   method, the field linear in time between two solver steps. A step that
   would end in an obstacle cell is retried in four substeps, and otherwise
   not taken (no-slip makes the velocity vanish at walls, so this only guards
   against the interpolation's overshoot). The trace stops when the particle is
   within ``arrive_tol`` cells of the end point after the demonstrated duration,
   when it has stalled (moved less than 1/50 cell in a tenth of the duration
   once the outflow is fully on), or after ``max_time`` times the duration.
8. **Output.** The trace is resampled linearly at ``rate`` samples per second
   (default: the demonstration's mean rate), starting at the demonstration's
   first timestamp; the last sample is the trace's end.

Start points outside the grid or inside an obstacle are moved to the centre of
the nearest fluid cell, with a warning in :attr:`GeneralizedPath.warnings`.
"""

from __future__ import annotations

import bisect
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage
from scipy.interpolate import CubicSpline
from scipy.sparse.csgraph import dijkstra

from services.fluid_worker.core import _numba
from services.fluid_worker.core.nast2d import Backend, Grid, NaSt2D, PressureSolver, SolverSettings, Wall, Walls
from shared.collision.virtual_obstacles import grow_to_nast2d
from shared.errors import InvalidInput

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = [
    "Circle",
    "FluidSettings",
    "GeneralizedPath",
    "ObstacleMask",
    "Polygon",
    "generalize",
    "obstacle_from_spec",
]


# --------------------------------------------------------------------------- obstacles


@dataclass(frozen=True)
class Circle:
    """A disc in plane coordinates: centre (x, y), radius r (same length unit as the demonstration)."""

    x: float
    y: float
    r: float

    def __post_init__(self) -> None:
        vals = (self.x, self.y, self.r)
        if not all(math.isfinite(float(v)) for v in vals):
            raise InvalidInput(f"circle values must be finite, got {vals}", field="obstacle")
        if float(self.r) <= 0:
            raise InvalidInput(f"circle radius must be positive, got {self.r!r}", field="obstacle")


@dataclass(frozen=True)
class Polygon:
    """A simple polygon in plane coordinates, at least 3 vertices (closed implicitly)."""

    vertices: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2 or v.shape[0] < 3:
            raise InvalidInput(f"polygon needs at least 3 vertices (x, y), got shape {v.shape}", field="obstacle")
        if not np.all(np.isfinite(v)):
            raise InvalidInput("polygon vertices must be finite", field="obstacle")
        object.__setattr__(self, "vertices", tuple((float(a), float(b)) for a, b in v))


@dataclass(frozen=True)
class ObstacleMask:
    """Obstacle cells on a square grid, as ``shared.collision.virtual_obstacles`` produces them.

    origin    : (x, y) outer corner of cell (0, 0) in plane coordinates
    cell_size : edge of a cell
    cells     : (nx, ny) bool, True = obstacle; cell (i, j) covers origin + [i, i + 1) x [j, j + 1) * cell_size
    """

    origin: tuple[float, float]
    cell_size: float
    cells: BoolArray

    def __post_init__(self) -> None:
        o = np.asarray(self.origin, dtype=np.float64)
        if o.shape != (2,) or not np.all(np.isfinite(o)):
            raise InvalidInput(f"mask origin must be two finite numbers, got {self.origin!r}", field="mask")
        if not (math.isfinite(float(self.cell_size)) and float(self.cell_size) > 0):
            raise InvalidInput(f"mask cell_size must be positive, got {self.cell_size!r}", field="mask")
        c = np.asarray(self.cells)
        if c.ndim != 2 or min(c.shape) < 3:
            raise InvalidInput(f"mask cells must be a 2-D array of at least 3 x 3, got shape {c.shape}", field="mask")
        object.__setattr__(self, "origin", (float(o[0]), float(o[1])))
        object.__setattr__(self, "cell_size", float(self.cell_size))
        object.__setattr__(self, "cells", c.astype(bool))


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def obstacle_from_spec(text: str) -> Circle | Polygon:
    """Parse ``"circle:X,Y,R"`` or ``"polygon:X1,Y1;X2,Y2;X3,Y3..."`` (the CLI's ``--obstacle``)."""
    spec = text.strip()
    kind, sep, body = spec.partition(":")
    kind = kind.strip().lower()
    try:
        if not sep:
            raise ValueError("missing ':'")
        if kind == "circle":
            parts = [p.strip() for p in body.split(",")]
            if len(parts) != 3 or not all(re.fullmatch(_NUM, p) for p in parts):
                raise ValueError("expected three numbers X,Y,R")
            return Circle(float(parts[0]), float(parts[1]), float(parts[2]))
        if kind == "polygon":
            verts = []
            for pair in body.split(";"):
                xy = [p.strip() for p in pair.split(",")]
                if len(xy) != 2 or not all(re.fullmatch(_NUM, p) for p in xy):
                    raise ValueError(f"vertex {pair.strip()!r} is not X,Y")
                verts.append((float(xy[0]), float(xy[1])))
            return Polygon(tuple(verts))
        raise ValueError("the kind must be circle or polygon")
    except (ValueError, InvalidInput) as exc:
        why = exc.message if isinstance(exc, InvalidInput) else str(exc)
        raise InvalidInput(
            f"obstacle spec {text!r} is invalid ({why}); use circle:X,Y,R or polygon:X1,Y1;X2,Y2;X3,Y3",
            field="obstacle",
        ) from None


def _shape_bounds(shape: Circle | Polygon) -> FloatArray:
    if isinstance(shape, Circle):
        return np.array([[shape.x - shape.r, shape.y - shape.r], [shape.x + shape.r, shape.y + shape.r]])
    v = np.asarray(shape.vertices)
    return np.array([v.min(axis=0), v.max(axis=0)])


def _points_in_polygon(px: FloatArray, py: FloatArray, verts: FloatArray) -> BoolArray:
    """Even-odd rule for many points."""
    inside = np.zeros(px.shape, dtype=bool)
    n = len(verts)
    for k in range(n):
        x1, y1 = verts[k]
        x2, y2 = verts[(k + 1) % n]
        crosses = (y1 > py) != (y2 > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            xint = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (px < xint)
    return inside


def rasterize(shape: Circle | Polygon, origin: FloatArray, cell: float, nx: int, ny: int) -> BoolArray:
    """Cells (nx, ny) that touch the shape: cell (i, j) covers origin + [i, i + 1) x [j, j + 1) * cell."""
    x0 = origin[0] + np.arange(nx) * cell
    y0 = origin[1] + np.arange(ny) * cell
    if isinstance(shape, Circle):
        # distance from the centre to the nearest point of each cell
        cx = np.clip(shape.x, x0, x0 + cell)
        cy = np.clip(shape.y, y0, y0 + cell)
        d2 = (cx - shape.x)[:, None] ** 2 + (cy - shape.y)[None, :] ** 2
        out: BoolArray = d2 < shape.r * shape.r
        return out
    v = np.asarray(shape.vertices)
    s = 4  # subsamples per cell edge: a cell is hit when a subsample is inside or an edge passes through it
    a = origin[0] + (np.arange(nx * s) + 0.5) * cell / s
    b = origin[1] + (np.arange(ny * s) + 0.5) * cell / s
    X, Y = np.meshgrid(a, b, indexing="ij")
    hit: BoolArray = np.asarray(_points_in_polygon(X, Y, v).reshape(nx, s, ny, s).any(axis=(1, 3)), dtype=bool)
    for k in range(len(v)):
        p, q = v[k], v[(k + 1) % len(v)]
        m = int(np.ceil(np.linalg.norm(q - p) / (cell / s))) + 2
        e = p + np.linspace(0.0, 1.0, m)[:, None] * (q - p)
        i = np.floor((e[:, 0] - origin[0]) / cell).astype(np.int64)
        j = np.floor((e[:, 1] - origin[1]) / cell).astype(np.int64)
        ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        hit[i[ok], j[ok]] = True
    return hit


# --------------------------------------------------------------------------- settings and result


@dataclass(frozen=True)
class FluidSettings:
    """Parameters of the generalization (module docstring for the meaning of each step).

    grid           : cells along the longer side of the domain, >= 50 (thesis 5.7.4); unused with a mask
    reynolds       : Reynolds number U L / nu in the solver's units (L: longer side, U: mean demonstrated speed)
    group_size     : stirring points in the group (thesis 5.8: a path of stirring, not a point)
    group_lead     : fraction of the group ahead of the demonstrated position, in [0, 1]
    stir_radius    : reach of a stirring point onto the faces around it, cells (1 = the faces of its cell)
    pull           : preset speed towards the stirring path per cell of distance from it, / mean demonstrated speed
    group_sink     : strength of the sink that rides with the group at the demonstrated position: mean inflow speed
                     across its block's perimeter / mean demonstrated speed (0 = off)
    group_sink_fade: the group's sink grows linearly from 0 at clearance + 1 cells from the nearest obstacle or
                     wall to full strength this many cells further out (0 = full strength everywhere)
    outflow_speed  : sink strength: mean inflow speed across the sink block's perimeter / mean demonstrated speed
    outflow_centre : centre of the outflow's sigmoid, fraction of the demonstrated duration (thesis 5.8)
    outflow_width  : width of that sigmoid, fraction of the demonstrated duration
    sink_cells     : the sink is a block of sink_cells x sink_cells fluid cells at the end point
    clearance      : the stirring path keeps this many cells away from obstacles (detours, module docstring)
    margin         : free border around the bounding box on every side, fraction of its longer side
    max_time       : the trace stops after this many demonstrated durations at the latest
    arrive_tol     : the trace stops once the particle is this many cells from the end point (after the duration)
    gamma, tau     : donor-cell weight and time-step safety factor of the solver
    pressure       : "splu" or "sor" (see nast2d)
    backend        : "fast" or "numpy"
    """

    grid: int = 50
    reynolds: float = 60.0
    group_size: int = 8
    group_lead: float = 0.2
    stir_radius: float = 3.0
    pull: float = 0.0
    group_sink: float = 2.0
    group_sink_fade: float = 3.0
    outflow_speed: float = 5.0
    outflow_centre: float = 0.95
    outflow_width: float = 0.03
    sink_cells: int = 2
    clearance: int = 1
    margin: float = 0.1
    max_time: float = 2.0
    arrive_tol: float = 0.25
    gamma: float = 0.5
    tau: float = 0.5
    pressure: PressureSolver = "splu"
    backend: Backend = "fast"

    def __post_init__(self) -> None:
        def need(ok: bool, name: str, what: str) -> None:
            if not ok:
                raise InvalidInput(f"{name} must be {what}, got {getattr(self, name)!r}", field=name)

        def integer(name: str, low: int) -> None:
            v = getattr(self, name)
            need(
                not isinstance(v, bool) and isinstance(v, (int, np.integer)) and bool(v >= low),
                name,
                f"an integer >= {low}",
            )

        def positive(name: str) -> None:
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0, name, "a positive finite number")

        integer("grid", 50)
        integer("group_size", 1)
        integer("sink_cells", 1)
        integer("clearance", 0)
        for name in ("reynolds", "stir_radius", "outflow_width", "max_time", "arrive_tol"):
            positive(name)
        need(0.0 <= self.group_lead <= 1.0, "group_lead", "in [0, 1]")
        need(math.isfinite(self.outflow_speed) and self.outflow_speed >= 0, "outflow_speed", ">= 0")
        need(math.isfinite(self.group_sink) and self.group_sink >= 0, "group_sink", ">= 0")
        need(math.isfinite(self.group_sink_fade) and self.group_sink_fade >= 0, "group_sink_fade", ">= 0")
        need(math.isfinite(self.outflow_centre), "outflow_centre", "finite")
        need(math.isfinite(self.margin) and self.margin >= 0, "margin", ">= 0")
        need(self.max_time >= 1.0, "max_time", ">= 1")
        # the solver checks gamma, tau, pressure and backend
        self.solver_settings()

    def solver_settings(self) -> SolverSettings:
        return SolverSettings(
            re=float(self.reynolds), gamma=self.gamma, tau=self.tau, pressure=self.pressure, backend=self.backend
        )


@dataclass(frozen=True)
class GeneralizedPath:
    """The generated path: t (M,) seconds, xy (M, 2) plane coordinates, warnings about adjusted input.

    grid_origin, cell_size and obstacle describe the simulation grid (for display and tests).
    """

    t: FloatArray
    xy: FloatArray
    warnings: tuple[str, ...] = ()
    grid_origin: tuple[float, float] = (0.0, 0.0)
    cell_size: float = 0.0
    obstacle: BoolArray | None = field(default=None, repr=False)
    steps: int = 0

    def to_json(self) -> dict[str, Any]:
        """``{"t": [...], "xy": [[x, y], ...], "warnings": [...]}``."""
        return {
            "t": [float(v) for v in self.t],
            "xy": [[float(a), float(b)] for a, b in self.xy],
            "warnings": list(self.warnings),
        }


# --------------------------------------------------------------------------- input checks


def _check_path(t: ArrayLike, xy: ArrayLike) -> tuple[FloatArray, FloatArray]:
    try:
        ta = np.asarray(t, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInput("t must be an array of numbers", field="t") from None
    try:
        pa = np.asarray(xy, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInput("xy must be an array of (x, y) numbers", field="xy") from None
    if ta.ndim != 1:
        raise InvalidInput(f"Expected t with shape (M,), got {ta.shape}", field="t")
    if pa.ndim != 2 or pa.shape[1] != 2:
        raise InvalidInput(f"Expected xy with shape (M, 2), got {pa.shape}", field="xy")
    if pa.shape[0] != ta.shape[0]:
        raise InvalidInput(f"t has {ta.shape[0]} samples but xy has {pa.shape[0]}", field="xy")
    if ta.shape[0] < 3:
        raise InvalidInput(f"the demonstration needs at least 3 points, got {ta.shape[0]}", field="xy")
    if not np.all(np.isfinite(ta)):
        raise InvalidInput("t contains NaN or infinite values", field="t")
    if not np.all(np.isfinite(pa)):
        raise InvalidInput("xy contains NaN or infinite values", field="xy")
    if np.any(np.diff(ta) <= 0):
        k = int(np.argmax(np.diff(ta) <= 0))
        raise InvalidInput(f"t must increase strictly, but t[{k + 1}] = {ta[k + 1]!r} <= t[{k}] = {ta[k]!r}", field="t")
    extent = float(np.max(np.ptp(pa, axis=0)))
    scale = max(float(np.max(np.abs(pa))), 1e-300)
    if extent <= 1e-12 * scale or extent == 0.0:
        raise InvalidInput("the demonstration has zero length (all points coincide)", field="xy")
    return ta, pa


def _check_point(p: ArrayLike, name: str) -> FloatArray:
    try:
        a = np.asarray(p, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} must be two numbers (x, y)", field=name) from None
    if a.shape != (2,):
        raise InvalidInput(f"Expected {name} with shape (2,), got {a.shape}", field=name)
    if not np.all(np.isfinite(a)):
        raise InvalidInput(f"{name} contains NaN or infinite values", field=name)
    return a


# --------------------------------------------------------------------------- NumPy reference of the kernels


def _interp_np(A: FloatArray, x: FloatArray, y: FloatArray, dx: float, dy: float, staggered_x: bool) -> FloatArray:
    """Bilinear interpolation of U (staggered_x) or V at solver coordinates; the same clamps as the kernel."""
    ni, nj = A.shape
    if staggered_x:
        a, b = x / dx, y / dy + 0.5
        i = np.clip(np.floor(a).astype(np.int64), 0, ni - 3)
        j = np.clip(np.floor(b).astype(np.int64), 0, nj - 2)
    else:
        a, b = x / dx + 0.5, y / dy
        i = np.clip(np.floor(a).astype(np.int64), 0, ni - 2)
        j = np.clip(np.floor(b).astype(np.int64), 0, nj - 3)
    wa = np.clip(a - i, 0.0, 1.0)
    wb = np.clip(b - j, 0.0, 1.0)
    out: FloatArray = (
        (1.0 - wa) * (1.0 - wb) * A[i, j]
        + wa * (1.0 - wb) * A[i + 1, j]
        + (1.0 - wa) * wb * A[i, j + 1]
        + wa * wb * A[i + 1, j + 1]
    )
    return out


def _rk4_np(
    U0: FloatArray, V0: FloatArray, U1: FloatArray, V1: FloatArray, x: float, y: float, dt: float, dx: float, dy: float
) -> tuple[float, float]:
    """Classical Runge-Kutta step with the field linear in time between the two states (kernel: ``_numba.rk4``)."""

    def vel(px: float, py: float, w: float) -> tuple[float, float]:
        X, Y = np.array([px]), np.array([py])
        u = (1.0 - w) * _interp_np(U0, X, Y, dx, dy, True)[0] + w * _interp_np(U1, X, Y, dx, dy, True)[0]
        v = (1.0 - w) * _interp_np(V0, X, Y, dx, dy, False)[0] + w * _interp_np(V1, X, Y, dx, dy, False)[0]
        return float(u), float(v)

    k1 = vel(x, y, 0.0)
    k2 = vel(x + 0.5 * dt * k1[0], y + 0.5 * dt * k1[1], 0.5)
    k3 = vel(x + 0.5 * dt * k2[0], y + 0.5 * dt * k2[1], 0.5)
    k4 = vel(x + dt * k3[0], y + dt * k3[1], 1.0)
    nx = x + dt / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    ny = y + dt / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    return nx, ny


def _preset_np(
    U: FloatArray,
    V: FloatArray,
    uface: BoolArray,
    vface: BoolArray,
    pts: FloatArray,
    vel: FloatArray,
    tan: FloatArray,
    radius: float,
    strength: float,
    pull: float,
    dx: float,
    dy: float,
) -> None:
    """Blend the stirring points' velocities into the faces around them (module docstring, item 4), in place.

    The reference of ``_numba.preset``, whose docstring gives the rule.
    """
    ni, nj = U.shape
    reach = math.ceil(radius) + 1
    offs = np.arange(-reach, reach + 1)
    for A, face, comp, sx, sy in ((U, uface, 0, 0.0, 0.5), (V, vface, 1, 0.5, 0.0)):
        a = pts[:, 0] / dx + sx  # face index coordinates: U faces at i = x/dx, j = y/dy + 1/2
        b = pts[:, 1] / dy + sy
        ci = np.floor(a).astype(np.int64)
        cj = np.floor(b).astype(np.int64)
        I = ci[:, None, None] + offs[None, :, None]
        J = cj[:, None, None] + offs[None, None, :]
        I, J = np.broadcast_arrays(I, J)
        d0 = a[:, None, None] - I
        d1 = b[:, None, None] - J
        wa = 1.0 - np.abs(d0) / radius
        wb = 1.0 - np.abs(d1) / radius
        ilim = ni - 2 if comp == 0 else ni - 1
        jlim = nj - 1 if comp == 0 else nj - 2
        ok = (I >= 0) & (I <= ilim) & (J >= 0) & (J <= jlim) & (wa > 0) & (wb > 0)
        ok[ok] = face[I[ok], J[ok]]
        along = d0 * tan[:, 0, None, None] + d1 * tan[:, 1, None, None]
        dn = (d0 - along * tan[:, 0, None, None]) if comp == 0 else (d1 - along * tan[:, 1, None, None])
        val = vel[:, comp, None, None] + pull * dn
        W = np.zeros((ni, nj))
        S = np.zeros((ni, nj))
        np.add.at(W, (I[ok], J[ok]), (wa * wb)[ok])
        np.add.at(S, (I[ok], J[ok]), (wa * wb * val)[ok])
        m = W > 0
        alpha = strength * np.minimum(1.0, W[m])
        A[m] = (1.0 - alpha) * A[m] + alpha * (S[m] / W[m])


# --------------------------------------------------------------------------- generalization


@dataclass
class _Domain:
    origin: FloatArray  # outer corner of cell (0, 0), plane coordinates
    cell: float
    nx: int
    ny: int
    obstacle: BoolArray  # (nx, ny)
    fluid: BoolArray = field(init=False)  # ~obstacle, read at every step (the group's sink, the particle)

    def __post_init__(self) -> None:
        self.fluid = ~self.obstacle


def _domain(
    xy: FloatArray, start: FloatArray, shapes: Sequence[Circle | Polygon], mask: ObstacleMask | None, s: FluidSettings
) -> _Domain:
    if mask is not None:
        nx, ny = mask.cells.shape
        origin = np.array(mask.origin)
        cell = mask.cell_size
        obst = mask.cells.copy()
    else:
        pts = [xy, start[None, :]] + [_shape_bounds(o) for o in shapes]
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        side = float(np.max(hi - lo))
        lo = lo - s.margin * side
        hi = hi + s.margin * side
        size = hi - lo
        longer = float(np.max(size))
        cell = longer / s.grid
        nxy = np.maximum(np.ceil(size / cell - 1e-9).astype(np.int64), 8)
        nx, ny = int(nxy[0]), int(nxy[1])
        # centre the box on the shorter side(s), where the cell count was rounded up
        origin = lo - 0.5 * (nxy * cell - size)
        obst = np.zeros((nx, ny), dtype=bool)
    for o in shapes:
        obst |= rasterize(o, origin, cell, nx, ny)
    return _Domain(origin, cell, nx, ny, grow_to_nast2d(obst))


def _nearest_fluid(obst: BoolArray) -> NDArray[np.int64]:
    """For every cell the (i, j) of the nearest fluid cell, shape (2, nx, ny)."""
    _, idx = ndimage.distance_transform_edt(obst, return_indices=True)
    return np.asarray(idx, dtype=np.int64)


def _project(p: FloatArray, dom: _Domain, nearest: NDArray[np.int64]) -> tuple[FloatArray, bool, str]:
    """p moved into a fluid cell: (point, moved, why)."""
    rel = (p - dom.origin) / dom.cell
    ij = np.floor(rel).astype(np.int64)
    outside = bool(ij[0] < 0 or ij[0] >= dom.nx or ij[1] < 0 or ij[1] >= dom.ny)
    ij = np.clip(ij, 0, [dom.nx - 1, dom.ny - 1])
    if not outside and not dom.obstacle[ij[0], ij[1]]:
        return p, False, ""
    if outside:
        # the nearest fluid cell to a point outside: search all fluid cells
        centres = np.argwhere(~dom.obstacle)
        c = dom.origin + (centres + 0.5) * dom.cell
        k = int(np.argmin(np.sum((c - p) ** 2, axis=1)))
        return c[k], True, "outside the grid"
    fi, fj = nearest[0, ij[0], ij[1]], nearest[1, ij[0], ij[1]]
    return dom.origin + (np.array([fi, fj]) + 0.5) * dom.cell, True, "inside an obstacle"


def _sigmoid(x: float) -> float:
    if x >= 0:
        return 1.0 / (1.0 + math.exp(-x))
    e = math.exp(x)
    return e / (1.0 + e)


def generalize(
    t: ArrayLike,
    xy: ArrayLike,
    start: ArrayLike,
    *,
    obstacles: Sequence[Circle | Polygon] = (),
    mask: ObstacleMask | None = None,
    grid: int = FluidSettings.grid,
    rate: float | None = None,
    settings: FluidSettings | None = None,
    progress: Callable[[float], None] | None = None,
) -> GeneralizedPath:
    """Reproduce the demonstration (t, xy) from ``start`` by fluid simulation (thesis 5.7.4, 5.8; module docstring).

    t         : (M,) strictly increasing timestamps, s, M >= 3
    xy        : (M, 2) demonstrated points in the plane (any consistent length unit)
    start     : (2,) new start point
    obstacles : circles and polygons in plane coordinates
    mask      : obstacle cells; the simulation then runs on the mask's grid
    grid      : cells along the longer side (>= 50); a value other than the default 50 overrides ``settings.grid``
    rate      : output samples per second; None = the demonstration's mean rate
    settings  : :class:`FluidSettings`
    progress  : called with the fraction of simulated time done (non-decreasing, last call 1.0)
    """
    ta, pa = _check_path(t, xy)
    p0 = _check_point(start, "start")
    s = settings if settings is not None else FluidSettings()
    if isinstance(grid, bool) or not isinstance(grid, (int, np.integer)) or grid < 50:
        raise InvalidInput(f"grid must be an integer >= 50, got {grid!r}", field="grid")
    if grid != FluidSettings.grid and grid != s.grid:
        s = replace(s, grid=int(grid))
    duration = float(ta[-1] - ta[0])
    if rate is None:
        rate = (len(ta) - 1) / duration
    elif isinstance(rate, bool) or not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
        raise InvalidInput(f"rate must be a positive number of samples per second, got {rate!r}", field="rate")
    shapes = tuple(obstacles)
    for o in shapes:
        if not isinstance(o, (Circle, Polygon)):
            raise InvalidInput(f"obstacles must be Circle or Polygon, got {type(o).__name__}", field="obstacles")
    warnings: list[str] = []

    dom = _domain(pa, p0, shapes, mask, s)
    if not (~dom.obstacle).any():
        raise InvalidInput("the obstacles cover the whole grid", field="obstacles")
    nearest = _nearest_fluid(dom.obstacle)
    start_p, moved, why = _project(p0, dom, nearest)
    if moved:
        warnings.append(
            f"start ({p0[0]:.6g}, {p0[1]:.6g}) lies {why}; moved to ({start_p[0]:.6g}, {start_p[1]:.6g}), "
            "the centre of the nearest fluid cell"
        )
    end_p, moved_end, why_end = _project(pa[-1], dom, nearest)
    if moved_end:
        warnings.append(
            f"the demonstration's end point lies {why_end}; the outflow is placed at the nearest fluid cell"
        )

    # --- the stirring track: spline, detours around obstacles, arc length (module docstring, items 3-4)
    track = _track(ta, pa, dom, s.clearance)
    if track.detoured:
        warnings.append(
            f"the demonstration crosses obstacles; the stirring path detours around them ({track.detoured}x)"
        )
    total = float(track.arc[-1])
    u_ref = track.length / duration  # the demonstration's mean speed
    if not (u_ref > 0.0):
        raise InvalidInput("the demonstration has zero length", field="xy")
    L = dom.cell * max(dom.nx, dom.ny)  # solver length unit
    time_unit = L / u_ref
    dx = dom.cell / L

    # --- solver, walls and sink (items 5-6)
    g = Grid(dom.nx, dom.ny, dx, dx, dom.obstacle)
    weights = _sink_weights(end_p, dom, s.sink_cells)
    q_total = s.outflow_speed * 4.0 * s.sink_cells * dx  # volume per unit time (solver units) at full strength
    source = np.zeros(g.shape)
    end_density = -q_total * weights / (dx * dx)
    source[1:-1, 1:-1] = end_density
    q_group = s.group_sink * 4.0 * s.sink_cells * dx  # the group's sink at full strength, likewise
    # distance (cells) of each cell centre from the nearest obstacle cell or wall (item 5: the group's sink fades there)
    clear_map = ndimage.distance_transform_edt(np.pad(~dom.obstacle, 1, constant_values=False))[1:-1, 1:-1]
    fl = g.fluid
    open_len = dx * float(fl[1, 1:-1].sum() + fl[-2, 1:-1].sum() + fl[1:-1, 1].sum() + fl[1:-1, -2].sum())
    labels, _ = ndimage.label(fl)
    end_label = labels[1:-1, 1:-1][np.unravel_index(int(np.argmax(weights)), weights.shape)]
    wall_labels = set(np.unique(np.concatenate([labels[1, :], labels[-2, :], labels[:, 1], labels[:, -2]]))) - {0}
    if end_label not in wall_labels:
        # a sink in a region cut off from the walls would make the pressure equation unsolvable
        warnings.append("the end point lies in a fluid region enclosed by obstacles; the outflow is off")
        source[:] = 0.0
        end_density[:] = 0.0
        q_total = 0.0
    start_cell = np.floor((start_p - dom.origin) / dom.cell).astype(np.int64)
    if labels[start_cell[0] + 1, start_cell[1] + 1] != end_label:
        warnings.append("obstacles separate the start from the end point; the path cannot reach the end")
    solver = NaSt2D(g, s.solver_settings(), source=source)
    source = solver.source if solver.source is not None else source  # rewritten every step: the group's sink moves
    fast = solver.fast

    # --- time loop
    T = duration / time_unit  # demonstrated duration, solver units
    t_max = s.max_time * T
    centre, width = s.outflow_centre * T, max(s.outflow_width * T, 1e-12)
    k = np.arange(s.group_size, dtype=np.float64)
    offsets = (k - (s.group_size - 1) * (1.0 - s.group_lead)) * dom.cell  # thesis: equidistant with length d
    pos = (start_p - dom.origin) / L  # particle, solver coordinates
    end_s = (end_p - dom.origin) / L
    tol = s.arrive_tol * dx
    trace_t = [0.0]
    trace_p = [pos.copy()]
    U_old = np.empty_like(solver.U)
    V_old = np.empty_like(solver.V)
    fluid_cells = dom.fluid
    preset_fn = _numba.preset if fast else _preset_np
    rk4_fn = _numba.rk4 if fast else _rk4_np
    last_report = -1.0
    stall_window = 0.1 * T
    stall_from = max(T, centre + 5.0 * width) + stall_window

    by_time = np.column_stack([track.arc, track.xy])
    by_arc = np.column_stack([track.xy, track.vel])

    def in_fluid(p: FloatArray) -> bool:
        i, j = math.floor(p[0] / dx), math.floor(p[1] / dx)
        return 0 <= i < dom.nx and 0 <= j < dom.ny and bool(fluid_cells[i, j])

    while solver.t < t_max:
        tau = solver.t
        fade = _sigmoid((tau - centre) / width)
        stir = 1.0 - fade
        # the group's reference point: the demonstrated position at this time (item 4)
        t_phys = min(ta[0] + tau * time_unit, ta[-1])
        at_t = _lerp(np.array([t_phys]), track.t, by_time)[0]  # arc length, x, y of the demonstrated position
        s_k = at_t[0] + offsets
        s_k = s_k[(s_k >= 0.0) & (s_k <= total)]
        if len(s_k) and stir > 1e-6:
            at_s = _lerp(s_k, track.arc, by_arc)
            pts = (at_s[:, :2] - dom.origin) / L
            vel = at_s[:, 2:] / u_ref
            speed = np.hypot(vel[:, 0], vel[:, 1])
            tan = np.where(speed[:, None] > 1e-9, vel / np.maximum(speed, 1e-300)[:, None], 0.0)
        else:
            pts = np.empty((0, 2))
            vel = np.empty((0, 2))
            tan = vel
        # this step's sinks (items 5-6): the end's faded in, the group's faded out with the stirring
        source[1:-1, 1:-1] = fade * end_density
        q_in = q_total * fade
        if q_group > 0.0 and stir > 1e-6:
            ref = at_t[1:]
            rc = np.clip(np.floor((ref - dom.origin) / dom.cell).astype(np.int64), 0, [dom.nx - 1, dom.ny - 1])
            room = float(clear_map[rc[0], rc[1]]) - (s.clearance + 1.0)
            near = min(max(room / s.group_sink_fade, 0.0), 1.0) if s.group_sink_fade > 0 else 1.0
            wg = _sink_weights(ref, dom, s.sink_cells)
            ref_label = labels[1:-1, 1:-1][np.unravel_index(int(np.argmax(wg)), wg.shape)]
            if near > 0.0 and ref_label in wall_labels:
                q_ref = stir * q_group * near
                source[1:-1, 1:-1] -= (q_ref / (dx * dx)) * wg
                q_in += q_ref
        walls = Walls(*(Wall(inflow=q_in / open_len if open_len > 0 else 0.0),) * 4)
        U_old[:] = solver.U
        V_old[:] = solver.V

        def apply(
            U: FloatArray,
            V: FloatArray,
            pts: FloatArray = pts,
            vel: FloatArray = vel,
            tan: FloatArray = tan,
            a: float = stir,
        ) -> None:
            if len(pts):
                preset_fn(U, V, g.uface, g.vface, pts, vel, tan, s.stir_radius, a, s.pull * a, dx, dx)

        dt = solver.step(walls=walls, source_scale=1.0, preset=apply)
        # ghost values consistent with the new interior, for the interpolation near walls
        solver.set_boundary(walls)
        # the particle (item 7)
        new = np.array(rk4_fn(U_old, V_old, solver.U, solver.V, pos[0], pos[1], dt, dx, dx))
        if not in_fluid(new):
            new = pos.copy()
            for m in range(4):
                w0, w1 = m / 4.0, (m + 1) / 4.0
                cand = np.array(
                    rk4_fn(
                        (1 - w0) * U_old + w0 * solver.U,
                        (1 - w0) * V_old + w0 * solver.V,
                        (1 - w1) * U_old + w1 * solver.U,
                        (1 - w1) * V_old + w1 * solver.V,
                        new[0],
                        new[1],
                        dt / 4.0,
                        dx,
                        dx,
                    )
                )
                if not in_fluid(cand):
                    break
                new = cand
        pos = new
        trace_t.append(solver.t)
        trace_p.append(pos.copy())
        if progress is not None:
            frac = min(solver.t / t_max, 1.0)
            if frac - last_report >= 0.01:
                progress(frac)
                last_report = frac
        if solver.t >= T and float(np.hypot(*(pos - end_s))) < tol:
            break
        if solver.t >= stall_from:
            # stalled with the outflow fully on: it moved less than 1/50 cell over the last 10 % of the duration
            back = bisect.bisect_left(trace_t, solver.t - stall_window)  # a sorted list: no array per step
            if trace_t[back] >= stall_from - stall_window and float(np.hypot(*(pos - trace_p[back]))) < 0.02 * dx:
                break
    if progress is not None:
        progress(1.0)

    tt = np.array(trace_t) * time_unit
    pp = np.array(trace_p) * L + dom.origin
    t_end = float(tt[-1])
    n_out = math.floor(t_end * rate + 1e-9) + 1
    t_out = np.arange(n_out) / rate
    if t_end - t_out[-1] > 1e-9 * max(t_end, 1.0):
        t_out = np.append(t_out, t_end)
    xy_out = np.column_stack([np.interp(t_out, tt, pp[:, 0]), np.interp(t_out, tt, pp[:, 1])])
    miss = float(np.hypot(*(pp[-1] - end_p)))
    if miss > 2.0 * dom.cell:
        warnings.append(f"the particle stopped {miss:.4g} from the end point (more than two cells)")
    return GeneralizedPath(
        t=t_out + ta[0],
        xy=xy_out,
        warnings=tuple(warnings),
        grid_origin=(float(dom.origin[0]), float(dom.origin[1])),
        cell_size=float(dom.cell),
        obstacle=dom.obstacle.copy(),
        steps=solver.steps,
    )


def _lerp(x: FloatArray, xp: FloatArray, table: FloatArray) -> FloatArray:
    """Rows of ``table`` (K, C) interpolated linearly at ``x`` over the non-decreasing ``xp`` (K,), clamped at the
    ends (``np.interp`` per column, one search for all columns)."""
    i = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, len(xp) - 2)
    span = xp[i + 1] - xp[i]
    w = np.clip((x - xp[i]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
    out: FloatArray = table[i] + w[:, None] * (table[i + 1] - table[i])
    return out


def _sink_weights(end_p: FloatArray, dom: _Domain, k: int) -> FloatArray:
    """Share of the sink per cell (nx, ny), summing to 1: the overlap of each fluid cell with a square of k x k cells
    centred on the end point, so that the sink's centroid is the end point wherever it lies in its cell."""
    lo = (end_p - dom.origin) / dom.cell - 0.5 * k
    hi = lo + k
    ix = np.arange(dom.nx)
    iy = np.arange(dom.ny)
    ox = np.clip(np.minimum(ix + 1, hi[0]) - np.maximum(ix, lo[0]), 0.0, None)
    oy = np.clip(np.minimum(iy + 1, hi[1]) - np.maximum(iy, lo[1]), 0.0, None)
    w = ox[:, None] * oy[None, :] * dom.fluid
    if w.sum() <= 0.0:
        c = np.clip(np.floor((end_p - dom.origin) / dom.cell).astype(np.int64), 0, [dom.nx - 1, dom.ny - 1])
        w = np.zeros((dom.nx, dom.ny))
        w[c[0], c[1]] = 1.0
    out: FloatArray = w / w.sum()
    return out


@dataclass
class _Track:
    t: FloatArray  # (K,) times of the track's samples, s
    xy: FloatArray  # (K, 2) positions
    vel: FloatArray  # (K, 2) velocities
    arc: FloatArray  # (K,) arc length
    length: float  # arc length of the demonstration itself (before detours)
    detoured: int


def _track(ta: FloatArray, pa: FloatArray, dom: _Domain, clearance: int) -> _Track:
    """Dense samples of the spline over time (velocity = S'(t)); parts that pass through obstacles (grown by
    ``clearance`` cells) are replaced by the shortest way around them through free cells, timed so that the detour
    takes the time the demonstration spent between its ends (module docstring, item 4)."""
    spline = CubicSpline(ta, pa)
    n = int(min(max(20 * len(ta), 2000), 20000))
    tf = np.linspace(ta[0], ta[-1], n)
    P = spline(tf)
    Vel = spline.derivative()(tf)
    length = float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))
    blocked = ndimage.binary_dilation(dom.obstacle, iterations=clearance) if clearance > 0 else dom.obstacle
    if dom.obstacle.any():
        blocked |= dom.obstacle
    cells = np.floor((P - dom.origin) / dom.cell).astype(np.int64)
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < dom.nx) & (cells[:, 1] >= 0) & (cells[:, 1] < dom.ny)
    cc = np.clip(cells, 0, [dom.nx - 1, dom.ny - 1])
    bad = ~inside | blocked[cc[:, 0], cc[:, 1]]
    detoured = 0
    if bad.any():
        free = ~blocked
        pieces_t: list[FloatArray] = []
        pieces_p: list[FloatArray] = []
        k = 0
        graph = None
        while k < n:
            if not bad[k]:
                e = k
                while e < n and not bad[e]:
                    e += 1
                pieces_t.append(tf[k:e])
                pieces_p.append(P[k:e])
                k = e
                continue
            e = k
            while e < n and bad[e]:
                e += 1
            # samples k..e-1 are blocked: detour from sample k-1 to sample e
            if k == 0 or e == n:
                # the path starts or ends in an obstacle: those samples go to the nearest free cell centre
                _, idx = ndimage.distance_transform_edt(blocked, return_indices=True)
                q = idx[:, cc[k:e, 0], cc[k:e, 1]].T
                pieces_t.append(tf[k:e])
                pieces_p.append(dom.origin + (q + 0.5) * dom.cell)
                k = e
                continue
            if graph is None:
                graph = _free_graph(free)
            route = _route(graph, free, cc[k - 1], cc[e])
            if route is None:
                pieces_t.append(tf[k:e])
                pieces_p.append(P[k:e])
                k = e
                continue
            detoured += 1
            pts = np.vstack([P[k - 1], dom.origin + (route[1:-1] + 0.5) * dom.cell, P[e]])
            pts = _smooth(pts, free, dom)
            seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
            a = np.concatenate([[0.0], np.cumsum(seg)])
            m = max(int(np.ceil(a[-1] / (dom.cell / 8.0))), 2)
            sa = np.linspace(0.0, a[-1], m + 1)[1:-1]
            dense = np.column_stack([np.interp(sa, a, pts[:, c]) for c in range(2)])
            pieces_t.append(tf[k - 1] + (tf[e] - tf[k - 1]) * sa / max(a[-1], 1e-300))
            pieces_p.append(dense)
            k = e
        tt = np.concatenate(pieces_t)
        P = np.concatenate(pieces_p)
        keep = np.concatenate([[True], np.diff(tt) > 0])
        tt, P = tt[keep], P[keep]
        Vel = np.column_stack([np.gradient(P[:, c], tt) for c in range(2)])
    else:
        tt = tf
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    return _Track(tt, P, Vel, arc, length, detoured)


def _free_graph(free: BoolArray) -> Any:
    """8-connected graph of the free cells (a diagonal step needs both cells beside it free), edge length in cells."""
    nx, ny = free.shape
    ii, jj = np.nonzero(free)
    rows, cols, vals = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        i2, j2 = ii + di, jj + dj
        ok = (i2 < nx) & (j2 >= 0) & (j2 < ny)
        ok &= free[np.minimum(i2, nx - 1), np.clip(j2, 0, ny - 1)]
        if di and dj:
            ok &= free[np.minimum(i2, nx - 1), jj] & free[ii, np.clip(j2, 0, ny - 1)]
        rows.append(ii[ok] * ny + jj[ok])
        cols.append(i2[ok] * ny + j2[ok])
        vals.append(np.full(int(ok.sum()), math.hypot(di, dj)))
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    v = np.concatenate(vals)
    return sp.csr_matrix(
        (np.concatenate([v, v]), (np.concatenate([r, c]), np.concatenate([c, r]))), shape=(nx * ny,) * 2
    )


def _route(graph: Any, free: BoolArray, a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.int64] | None:
    """Cells (K, 2) of the shortest free route from cell a to cell b, or None."""
    _nx, ny = free.shape
    ia, ib = int(a[0] * ny + a[1]), int(b[0] * ny + b[1])
    if not (free[a[0], a[1]] and free[b[0], b[1]]):
        return None
    dist, pred = dijkstra(graph, indices=ia, return_predecessors=True)
    if not np.isfinite(dist[ib]):
        return None
    out = [ib]
    while out[-1] != ia:
        out.append(int(pred[out[-1]]))
    cells = np.array(out[::-1], dtype=np.int64)
    return np.column_stack([cells // ny, cells % ny])


def _smooth(pts: FloatArray, free: BoolArray, dom: _Domain) -> FloatArray:
    """Three passes of a [1 2 1] / 4 filter on a route's inner points; a point that would leave the free cells stays."""
    out = pts.copy()
    for _ in range(3):
        cand = out.copy()
        cand[1:-1] = 0.25 * out[:-2] + 0.5 * out[1:-1] + 0.25 * out[2:]
        c = np.floor((cand - dom.origin) / dom.cell).astype(np.int64)
        c = np.clip(c, 0, [dom.nx - 1, dom.ny - 1])
        ok = free[c[:, 0], c[:, 1]]
        out[ok] = cand[ok]
    return out
