"""Incompressible 2-D Navier-Stokes solver of the NaSt2D scheme (thesis 5.7.4, eqs. 5.23-5.25).

The thesis evaluates eqs. 5.23-5.25 by finite differences on a staggered grid and
refers to Griebel, Dornseifer and Neunhoeffer, *Numerical Simulation in Fluid
Dynamics: A Practical Introduction* (SIAM, 1998) for the method ([96] in the
thesis). This module follows that book's algorithm, in its notation:

* Staggered grid of ``imax x jmax`` cells of size ``delx x dely`` with one layer
  of ghost cells: arrays ``U``, ``V``, ``P`` have shape ``(imax + 2, jmax + 2)``.
  ``P[i, j]`` lives at the centre of cell ``(i, j)``, i.e. at
  ``((i - 1/2) delx, (j - 1/2) dely)``; ``U[i, j]`` at the centre of its east
  edge ``(i delx, (j - 1/2) dely)``; ``V[i, j]`` at the centre of its north edge
  ``((i - 1/2) delx, j dely)``. Cells ``1..imax, 1..jmax`` are the domain.
* Each time step: the adaptive step size (book eq. 3.50: ``tau`` times the
  minimum of the viscous limit ``Re/2 (1/delx^2 + 1/dely^2)^-1`` and the CFL
  limits ``delx/|u|max``, ``dely/|v|max``), the boundary values (walls, then
  obstacle cells), ``F`` and ``G`` with donor-cell upwinding weighted by
  ``gamma`` (book eqs. 3.19-3.20, 3.36-3.37), the right-hand side of the pressure
  Poisson equation, its solution and the velocity update (book eqs. 3.41-3.45).
* Walls (book 3.1.3): no-slip (with an optional tangential wall velocity, e.g.
  the moving lid, and an optional inflow velocity normal to the wall), free-slip
  and outflow. An outflow wall holds the pressure at 0 (a Dirichlet condition:
  ghost ``P = -P`` of the neighbour) so that fluid may leave there; elsewhere the
  pressure condition is the homogeneous Neumann condition of the book.
* Obstacle cells (book 3.1.4): a cell flag per cell; an obstacle cell with fluid
  neighbours is a boundary cell of type ``B_N, B_S, B_W, B_E, B_NE, B_NW, B_SE,
  B_SW`` and its ghost velocities are set by the book's no-slip rules for that
  type. As in the book an obstacle cell must not have fluid on two opposite
  sides (``shared.collision.virtual_obstacles.grow_to_nast2d`` grows a mask
  until it holds); :class:`Grid` rejects a mask that breaks this.
* Mass sources: the continuity equation may carry a source density
  ``div u = s`` (``s < 0`` is a sink), which enters the right-hand side of the
  Poisson equation as ``(div F - s)/dt``. The book's convective terms are in
  conservative form, ``d(u^2)/dx + d(uv)/dy = (u . grad) u + u div u``; with a
  sink the second part would accelerate the fluid that the sink swallows, so
  ``F`` gets ``+ dt s u`` (``s`` averaged onto the face), which leaves the
  advective form: the sink removes fluid with its momentum. The generalization uses this for the
  outflow at the end of the stirring path (thesis 5.8) and for the sink that rides with the stirring group,
  rewriting :attr:`NaSt2D.source` in place between steps; the total must be
  balanced by the inflow through the walls, or the Neumann problem has no solution.

Pressure solvers (``SolverSettings.pressure``):

* ``"sor"``: the book's successive over-relaxation with ``omega``, in red-black
  order (so the vectorized NumPy reference and the compiled kernel do the same
  arithmetic), warm-started from the previous step's pressure, until the RMS
  residual is below ``eps`` (absolute, as in the book) or ``itermax`` sweeps.
* ``"splu"``: the same five-point operator assembled once as a sparse matrix and
  factorized with SuperLU (``scipy.sparse.linalg.splu``); each step is then one
  pair of triangular solves. The obstacle set is fixed for the lifetime of a
  :class:`NaSt2D`, so the factorization is reused for every step. Each connected
  fluid region with only Neumann walls has a pressure defined up to a constant;
  one cell per such region is pinned to 0 (its equation follows from the others
  when the right-hand side is consistent).

``"splu"`` is the default: the factorization is built once per obstacle set, while SOR, even warm-started, runs
into ``itermax`` on every step of the generalization without reaching its absolute ``eps``, so it is both slower
and less accurate there (the timings: docs/decisions/0007-splu-pressure-solver.md).

Backends: ``"numpy"`` is the vectorized reference; ``"fast"`` runs the same
steps as compiled loops (:mod:`services.fluid_worker.core._numba`) when numba is
installed and is ``"numpy"`` otherwise. Both agree to rounding (tested).

Validation: the lid-driven cavity at Re = 100 against the centreline u-velocity
of Ghia, Ghia and Shin, "High-Re solutions for incompressible flow using the
Navier-Stokes equations and a multigrid method", J. Comput. Phys. 48 (1982)
387-411, table I (:data:`GHIA_RE100_Y`, :data:`GHIA_RE100_U`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy import ndimage
from scipy.sparse.linalg import splu

from services.fluid_worker.core import _numba
from shared.errors import InvalidInput

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

__all__ = [
    "GHIA_RE100_U",
    "GHIA_RE100_Y",
    "FlowField",
    "Grid",
    "NaSt2D",
    "SolverSettings",
    "Wall",
    "Walls",
    "centreline_u",
    "ghia_max_deviation",
    "lid_driven_cavity",
]

#: Ghia, Ghia & Shin (1982), table I: y on the vertical centreline x = 0.5 of the unit cavity (129 x 129 grid).
GHIA_RE100_Y: FloatArray = np.array(
    [1.0000, 0.9766, 0.9688, 0.9609, 0.9531, 0.8516, 0.7344, 0.6172, 0.5000,
     0.4531, 0.2813, 0.1719, 0.1016, 0.0703, 0.0625, 0.0547, 0.0000]
)  # fmt: skip
#: Ghia, Ghia & Shin (1982), table I, Re = 100 column: u / u_lid at :data:`GHIA_RE100_Y`.
GHIA_RE100_U: FloatArray = np.array(
    [1.00000, 0.84123, 0.78871, 0.73722, 0.68717, 0.23151, 0.00332, -0.13641, -0.20581,
     -0.21090, -0.15662, -0.10150, -0.06434, -0.04775, -0.04192, -0.03717, 0.00000]
)  # fmt: skip

Backend = Literal["numpy", "fast"]
PressureSolver = Literal["splu", "sor"]
WallKind = Literal["noslip", "freeslip", "outflow"]
_WALL_CODE = {"noslip": 0, "freeslip": 1, "outflow": 2}

# Fluid-neighbour bits of an obstacle cell; the book's boundary-cell types are their allowed combinations.
_N, _S, _W, _E = 1, 2, 4, 8
#: The book's boundary-cell types by their fluid-neighbour bits (B_N, B_S, ...); other combinations are invalid.
BOUNDARY_TYPES = {
    "B_N": _N,
    "B_S": _S,
    "B_W": _W,
    "B_E": _E,
    "B_NE": _N | _E,
    "B_NW": _N | _W,
    "B_SE": _S | _E,
    "B_SW": _S | _W,
}
_TYPE_ORDER = tuple(BOUNDARY_TYPES.values())


# --------------------------------------------------------------------------- settings and grid


@dataclass(frozen=True)
class SolverSettings:
    """Parameters of the NaSt2D scheme (book 3.2; defaults are the book's for the cavity).

    re       : Reynolds number (the viscosity is 1/re in the solver's units)
    gamma    : donor-cell weight in [0, 1] (0 = central differences, 1 = pure upwind)
    tau      : safety factor in (0, 1] of the adaptive time step
    omega    : SOR relaxation in (0, 2)
    eps      : SOR stops when the RMS residual of the Poisson equation is below this
    itermax  : SOR stops after this many sweeps
    pressure : "splu" (factorization reused across steps) or "sor"
    backend  : "fast" (compiled loops where numba is installed) or "numpy" (reference)
    gx, gy   : body force per unit mass (thesis eq. 5.23-5.24: f)
    dt_max   : upper bound of the time step
    """

    re: float
    gamma: float = 0.9
    tau: float = 0.5
    omega: float = 1.7
    eps: float = 1e-3
    itermax: int = 100
    pressure: PressureSolver = "splu"
    backend: Backend = "fast"
    gx: float = 0.0
    gy: float = 0.0
    dt_max: float = float("inf")

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> InvalidInput:
            return InvalidInput(f"{name} {why}, got {getattr(self, name)!r}", field=name)

        if not (np.isfinite(self.re) and self.re > 0):
            raise bad("re", "must be a positive finite number")
        if not 0.0 <= self.gamma <= 1.0:
            raise bad("gamma", "must lie in [0, 1]")
        if not 0.0 < self.tau <= 1.0:
            raise bad("tau", "must lie in (0, 1]")
        if not 0.0 < self.omega < 2.0:
            raise bad("omega", "must lie in (0, 2)")
        if not (np.isfinite(self.eps) and self.eps > 0):
            raise bad("eps", "must be a positive finite number")
        if isinstance(self.itermax, bool) or not isinstance(self.itermax, int) or self.itermax < 1:
            raise bad("itermax", "must be an integer >= 1")
        if self.pressure not in ("splu", "sor"):
            raise bad("pressure", "must be 'splu' or 'sor'")
        if self.backend not in ("numpy", "fast"):
            raise bad("backend", "must be 'numpy' or 'fast'")
        if not (self.dt_max > 0):
            raise bad("dt_max", "must be positive")


@dataclass(frozen=True)
class Wall:
    """One side of the rectangle (book 3.1.3).

    kind       : "noslip", "freeslip" or "outflow"
    tangential : wall velocity along the wall (+x on south/north, +y on west/east), no-slip only (the moving lid)
    inflow     : velocity into the domain normal to the wall (no-slip and free-slip walls; 0 = closed wall);
                 faces next to obstacle cells stay closed
    """

    kind: WallKind = "noslip"
    tangential: float = 0.0
    inflow: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in _WALL_CODE:
            raise InvalidInput(f"kind must be noslip, freeslip or outflow, got {self.kind!r}", field="kind")
        for name in ("tangential", "inflow"):
            if not np.isfinite(getattr(self, name)):
                raise InvalidInput(f"{name} must be finite, got {getattr(self, name)!r}", field=name)


@dataclass(frozen=True)
class Walls:
    """The four sides of the domain: west (x = 0), east, south (y = 0), north."""

    west: Wall = Wall()
    east: Wall = Wall()
    south: Wall = Wall()
    north: Wall = Wall()

    def arrays(self) -> tuple[IntArray, FloatArray, FloatArray]:
        sides = (self.west, self.east, self.south, self.north)
        kind = np.array([_WALL_CODE[w.kind] for w in sides], dtype=np.int64)
        return kind, np.array([w.tangential for w in sides]), np.array([w.inflow for w in sides])


@dataclass(frozen=True)
class Grid:
    """The staggered grid with its cell flags (book 3.1, 3.1.4).

    imax, jmax : cells along x and y
    delx, dely : cell size along x and y (solver units)
    obstacle   : (imax, jmax) bool, True = obstacle cell, cell (i, j) here is book cell (i + 1, j + 1);
                 None = no obstacles

    Derived (ghost layer included, shape (imax + 2, jmax + 2)): ``fluid``; ``uface`` (U[i, j] lies between two
    fluid cells), ``vface``; ``bcells`` (nb, 3) rows (i, j, fluid-neighbour bits) of the obstacle boundary cells
    in the order of their types.
    """

    imax: int
    jmax: int
    delx: float
    dely: float
    obstacle: BoolArray | None = None
    fluid: BoolArray = field(init=False, repr=False)
    uface: BoolArray = field(init=False, repr=False)
    vface: BoolArray = field(init=False, repr=False)
    bcells: IntArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("imax", "jmax"):
            n = getattr(self, name)
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
                raise InvalidInput(f"{name} must be an integer >= 2, got {n!r}", field=name)
        for name in ("delx", "dely"):
            h = float(getattr(self, name))
            if not (np.isfinite(h) and h > 0):
                raise InvalidInput(f"{name} must be a positive finite length, got {h!r}", field=name)
            object.__setattr__(self, name, h)
        imax, jmax = int(self.imax), int(self.jmax)
        if self.obstacle is None:
            obst = np.zeros((imax, jmax), dtype=bool)
        else:
            obst = np.array(self.obstacle, dtype=bool)
            if obst.shape != (imax, jmax):
                raise InvalidInput(f"Expected obstacle with shape ({imax}, {jmax}), got {obst.shape}", field="obstacle")
        fluid = np.zeros((imax + 2, jmax + 2), dtype=bool)
        fluid[1:-1, 1:-1] = ~obst
        if not fluid.any():
            raise InvalidInput("obstacle covers every cell; there is no fluid", field="obstacle")
        bits = np.zeros((imax + 2, jmax + 2), dtype=np.int64)
        inner = np.zeros_like(fluid)
        inner[1:-1, 1:-1] = obst
        bits[1:-1, 1:-1] = (
            _N * fluid[1:-1, 2:] + _S * fluid[1:-1, :-2] + _W * fluid[:-2, 1:-1] + _E * fluid[2:, 1:-1]
        ) * obst
        bad = inner & (((bits & (_N | _S)) == (_N | _S)) | ((bits & (_W | _E)) == (_W | _E)))
        if bad.any():
            i, j = np.argwhere(bad)[0] - 1
            raise InvalidInput(
                f"obstacle cell ({i}, {j}) has fluid on two opposite sides, which the NaSt2D boundary rules do not "
                f"allow ({int(bad.sum())} such cells; grow the mask with grow_to_nast2d)",
                field="obstacle",
            )
        rows = [np.argwhere(inner & (bits == t)) for t in _TYPE_ORDER]
        bcells = np.concatenate(
            [np.column_stack([r, np.full(len(r), t, dtype=np.int64)]) for r, t in zip(rows, _TYPE_ORDER, strict=True)]
        ).astype(np.int64)
        uface = np.zeros_like(fluid)
        uface[:-1, :] = fluid[:-1, :] & fluid[1:, :]
        vface = np.zeros_like(fluid)
        vface[:, :-1] = fluid[:, :-1] & fluid[:, 1:]
        object.__setattr__(self, "imax", imax)
        object.__setattr__(self, "jmax", jmax)
        object.__setattr__(self, "obstacle", obst)
        object.__setattr__(self, "fluid", fluid)
        object.__setattr__(self, "uface", uface)
        object.__setattr__(self, "vface", vface)
        object.__setattr__(self, "bcells", np.ascontiguousarray(bcells))

    @property
    def shape(self) -> tuple[int, int]:
        """Array shape with the ghost layer, (imax + 2, jmax + 2)."""
        return (self.imax + 2, self.jmax + 2)


@dataclass
class FlowField:
    """Velocities and pressure on a :class:`Grid` at time ``t`` (arrays (imax + 2, jmax + 2), module docstring).

    steps : time steps taken; iterations : SOR sweeps of the last step (0 for splu)
    """

    grid: Grid
    u: FloatArray
    v: FloatArray
    p: FloatArray
    t: float = 0.0
    steps: int = 0
    iterations: int = 0


# --------------------------------------------------------------------------- NumPy reference of the steps


def _set_bc_np(U: FloatArray, V: FloatArray, grid: Grid, kind: IntArray, tang: FloatArray, inflow: FloatArray) -> None:
    """Walls (book 3.1.3), then obstacle boundary cells (book 3.1.4), in place."""
    im, jm = grid.imax, grid.jmax
    fl = grid.fluid
    # west, i = 0
    if kind[0] == 2:
        U[0, 1:-1] = U[1, 1:-1]
        V[0, 1:-1] = V[1, 1:-1]
    else:
        U[0, 1:-1] = inflow[0] * fl[1, 1:-1]
        V[0, 1:-1] = (2.0 * tang[0] - V[1, 1:-1]) if kind[0] == 0 else V[1, 1:-1]
    # east, i = imax
    if kind[1] == 2:
        U[im, 1:-1] = U[im - 1, 1:-1]
        V[im + 1, 1:-1] = V[im, 1:-1]
    else:
        U[im, 1:-1] = -inflow[1] * fl[im, 1:-1]
        V[im + 1, 1:-1] = (2.0 * tang[1] - V[im, 1:-1]) if kind[1] == 0 else V[im, 1:-1]
    # south, j = 0
    if kind[2] == 2:
        V[1:-1, 0] = V[1:-1, 1]
        U[1:-1, 0] = U[1:-1, 1]
    else:
        V[1:-1, 0] = inflow[2] * fl[1:-1, 1]
        U[1:-1, 0] = (2.0 * tang[2] - U[1:-1, 1]) if kind[2] == 0 else U[1:-1, 1]
    # north, j = jmax
    if kind[3] == 2:
        V[1:-1, jm] = V[1:-1, jm - 1]
        U[1:-1, jm + 1] = U[1:-1, jm]
    else:
        V[1:-1, jm] = -inflow[3] * fl[1:-1, jm]
        U[1:-1, jm + 1] = (2.0 * tang[3] - U[1:-1, jm]) if kind[3] == 0 else U[1:-1, jm]
    # Two passes: first the normal velocities on the obstacle's faces (0), then the mirrored tangential ones. A
    # mirror reads a face of a fluid cell, which is either a fluid face or a zero set in the first pass, and writes a
    # face between two obstacle cells, which no mirror reads; so the result does not depend on the cells' order.
    bc = grid.bcells
    for t in _TYPE_ORDER:
        sel = bc[bc[:, 2] == t]
        i, j = sel[:, 0], sel[:, 1]
        if t & _N:
            V[i, j] = 0.0
        if t & _S:
            V[i, j - 1] = 0.0
        if t & _E:
            U[i, j] = 0.0
        if t & _W:
            U[i - 1, j] = 0.0
    for t in _TYPE_ORDER:
        sel = bc[bc[:, 2] == t]
        i, j = sel[:, 0], sel[:, 1]
        if t == _N:
            U[i, j] = -U[i, j + 1]
            U[i - 1, j] = -U[i - 1, j + 1]
        elif t == _S:
            U[i, j] = -U[i, j - 1]
            U[i - 1, j] = -U[i - 1, j - 1]
        elif t == _W:
            V[i, j] = -V[i - 1, j]
            V[i, j - 1] = -V[i - 1, j - 1]
        elif t == _E:
            V[i, j] = -V[i + 1, j]
            V[i, j - 1] = -V[i + 1, j - 1]
        elif t == _N | _E:
            U[i - 1, j] = -U[i - 1, j + 1]
            V[i, j - 1] = -V[i + 1, j - 1]
        elif t == _N | _W:
            U[i, j] = -U[i, j + 1]
            V[i, j - 1] = -V[i - 1, j - 1]
        elif t == _S | _E:
            U[i - 1, j] = -U[i - 1, j - 1]
            V[i, j] = -V[i + 1, j]
        else:  # _S | _W
            U[i, j] = -U[i, j - 1]
            V[i, j] = -V[i - 1, j]


def _comp_fg_np(
    U: FloatArray, V: FloatArray, F: FloatArray, G: FloatArray, grid: Grid, dt: float, st: SolverSettings
) -> None:
    """F and G (book eqs. 3.36-3.37 with the donor-cell terms 3.19-3.20); F = U, G = V on non-fluid faces."""
    dx, dy, g, re = grid.delx, grid.dely, st.gamma, st.re
    F[:] = U
    G[:] = V
    uc, ue, uw, un, us = U[1:-2, 1:-1], U[2:-1, 1:-1], U[:-3, 1:-1], U[1:-2, 2:], U[1:-2, :-2]
    vc, ve, vs, vse = V[1:-2, 1:-1], V[2:-1, 1:-1], V[1:-2, :-2], V[2:-1, :-2]
    lap = (ue - 2.0 * uc + uw) / (dx * dx) + (un - 2.0 * uc + us) / (dy * dy)
    du2dx = (
        (uc + ue) * (uc + ue) - (uw + uc) * (uw + uc) + g * (np.abs(uc + ue) * (uc - ue) - np.abs(uw + uc) * (uw - uc))
    ) / (4.0 * dx)
    duvdy = (
        (vc + ve) * (uc + un)
        - (vs + vse) * (us + uc)
        + g * (np.abs(vc + ve) * (uc - un) - np.abs(vs + vse) * (us - uc))
    ) / (4.0 * dy)
    Fi = uc + dt * (lap / re - du2dx - duvdy + st.gx)
    F[1:-2, 1:-1] = np.where(grid.uface[1:-2, 1:-1], Fi, uc)
    vc, vn, vs, ve, vw = V[1:-1, 1:-2], V[1:-1, 2:-1], V[1:-1, :-3], V[2:, 1:-2], V[:-2, 1:-2]
    uc, un, uw, unw = U[1:-1, 1:-2], U[1:-1, 2:-1], U[:-2, 1:-2], U[:-2, 2:-1]
    lap = (ve - 2.0 * vc + vw) / (dx * dx) + (vn - 2.0 * vc + vs) / (dy * dy)
    duvdx = (
        (uc + un) * (vc + ve)
        - (uw + unw) * (vw + vc)
        + g * (np.abs(uc + un) * (vc - ve) - np.abs(uw + unw) * (vw - vc))
    ) / (4.0 * dx)
    dv2dy = (
        (vc + vn) * (vc + vn) - (vs + vc) * (vs + vc) + g * (np.abs(vc + vn) * (vc - vn) - np.abs(vs + vc) * (vs - vc))
    ) / (4.0 * dy)
    Gi = vc + dt * (lap / re - duvdx - dv2dy + st.gy)
    G[1:-1, 1:-2] = np.where(grid.vface[1:-1, 1:-2], Gi, vc)


def _source_momentum_np(
    F: FloatArray, G: FloatArray, U: FloatArray, V: FloatArray, grid: Grid, source: FloatArray, scale: float, dt: float
) -> None:
    """Cancel the ``u div u`` part of the conservative convection where ``div u = s`` (module docstring)."""
    su = scale * 0.5 * (source[:-1, :] + source[1:, :])
    F[:-1, :] = np.where(grid.uface[:-1, :], F[:-1, :] + dt * su * U[:-1, :], F[:-1, :])
    sv = scale * 0.5 * (source[:, :-1] + source[:, 1:])
    G[:, :-1] = np.where(grid.vface[:, :-1], G[:, :-1] + dt * sv * V[:, :-1], G[:, :-1])


def _comp_rhs_np(
    F: FloatArray, G: FloatArray, RHS: FloatArray, grid: Grid, dt: float, source: FloatArray | None, scale: float
) -> None:
    """Right-hand side of the pressure equation (book eq. 3.38), with the mass source ``scale * source``."""
    div = (F[1:-1, 1:-1] - F[:-2, 1:-1]) / grid.delx + (G[1:-1, 1:-1] - G[1:-1, :-2]) / grid.dely
    if source is not None:
        div = div - scale * source[1:-1, 1:-1]
    RHS[:] = 0.0
    RHS[1:-1, 1:-1] = np.where(grid.fluid[1:-1, 1:-1], div / dt, 0.0)


def _adap_uv_np(
    U: FloatArray, V: FloatArray, F: FloatArray, G: FloatArray, P: FloatArray, grid: Grid, dt: float
) -> None:
    """New velocities (book eqs. 3.34-3.35) on the faces between two fluid cells."""
    U[:-1, :] = np.where(grid.uface[:-1, :], F[:-1, :] - dt / grid.delx * (P[1:, :] - P[:-1, :]), U[:-1, :])
    V[:, :-1] = np.where(grid.vface[:, :-1], G[:, :-1] - dt / grid.dely * (P[:, 1:] - P[:, :-1]), V[:, :-1])


def _sor_np(
    P: FloatArray,
    RHS: FloatArray,
    coef: FloatArray,
    red: BoolArray,
    black: BoolArray,
    omega: float,
    eps: float,
    itermax: int,
) -> tuple[int, float]:
    """Red-black SOR (book 3.2.5) on the fluid cells; coef = (cE, cW, cN, cS, diag) each (imax + 2, jmax + 2)."""
    cE, cW, cN, cS, diag = coef
    n = max(int(np.count_nonzero(diag)), 1)
    safe = np.where(diag > 0, diag, 1.0)
    res = np.inf
    it = 0
    while it < itermax:
        for colour in (red, black):
            nb = cE[1:-1, 1:-1] * P[2:, 1:-1] + cW[1:-1, 1:-1] * P[:-2, 1:-1]
            nb = nb + cN[1:-1, 1:-1] * P[1:-1, 2:] + cS[1:-1, 1:-1] * P[1:-1, :-2]
            new = (1.0 - omega) * P[1:-1, 1:-1] + omega * (nb - RHS[1:-1, 1:-1]) / safe[1:-1, 1:-1]
            P[1:-1, 1:-1] = np.where(colour[1:-1, 1:-1], new, P[1:-1, 1:-1])
        it += 1
        r = _residual_np(P, RHS, coef)
        res = float(np.sqrt(np.sum(r * r) / n))
        if res < eps:
            break
    return it, res


def _residual_np(P: FloatArray, RHS: FloatArray, coef: FloatArray) -> FloatArray:
    cE, cW, cN, cS, diag = coef
    nb = cE[1:-1, 1:-1] * P[2:, 1:-1] + cW[1:-1, 1:-1] * P[:-2, 1:-1]
    nb = nb + cN[1:-1, 1:-1] * P[1:-1, 2:] + cS[1:-1, 1:-1] * P[1:-1, :-2]
    r: FloatArray = np.where(diag[1:-1, 1:-1] > 0, nb - diag[1:-1, 1:-1] * P[1:-1, 1:-1] - RHS[1:-1, 1:-1], 0.0)
    return r


def _max_abs_np(U: FloatArray, V: FloatArray) -> tuple[float, float]:
    return float(np.max(np.abs(U[:-1, 1:-1]))), float(np.max(np.abs(V[1:-1, :-1])))


# --------------------------------------------------------------------------- the solver


class NaSt2D:
    """Time stepping of one flow on a fixed :class:`Grid` (module docstring).

    grid     : the cells and obstacle flags (fixed: the pressure factorization depends on them)
    settings : :class:`SolverSettings`
    walls    : :class:`Walls` (default: four no-slip walls); :meth:`step` may override them per step
    source   : (imax + 2, jmax + 2) mass source density ``div u = s`` or None; :meth:`step` scales it, and the
               array (``self.source``) may be rewritten in place between steps (a moving sink)
    """

    def __init__(
        self, grid: Grid, settings: SolverSettings, walls: Walls | None = None, *, source: FloatArray | None = None
    ) -> None:
        self.grid = grid
        self.settings = settings
        self.walls = walls if walls is not None else Walls()
        shape = grid.shape
        if source is not None:
            source = np.ascontiguousarray(source, dtype=np.float64)
            if source.shape != shape:
                raise InvalidInput(f"Expected source with shape {shape}, got {source.shape}", field="source")
            if not np.all(np.isfinite(source)):
                raise InvalidInput("source contains NaN or infinite values", field="source")
        self.source = source
        self.fast = settings.backend == "fast" and _numba.AVAILABLE
        self.U = np.zeros(shape)
        self.V = np.zeros(shape)
        self.P = np.zeros(shape)
        self.F = np.zeros(shape)
        self.G = np.zeros(shape)
        self.RHS = np.zeros(shape)
        self.t = 0.0
        self.steps = 0
        self.iterations = 0
        self._coef_walls: tuple[int, ...] | None = None
        self._build_pressure()

    # ---- pressure operator

    def _build_pressure(self) -> None:
        g = self.grid
        fl = g.fluid
        kind, _, _ = self.walls.arrays()
        ix2, iy2 = 1.0 / (g.delx * g.delx), 1.0 / (g.dely * g.dely)
        cE = np.zeros(g.shape)
        cW = np.zeros(g.shape)
        cN = np.zeros(g.shape)
        cS = np.zeros(g.shape)
        inner = fl[1:-1, 1:-1]
        cE[1:-1, 1:-1] = inner * fl[2:, 1:-1] * ix2
        cW[1:-1, 1:-1] = inner * fl[:-2, 1:-1] * ix2
        cN[1:-1, 1:-1] = inner * fl[1:-1, 2:] * iy2
        cS[1:-1, 1:-1] = inner * fl[1:-1, :-2] * iy2
        dirichlet = np.zeros(g.shape)
        # outflow walls hold p = 0 on the wall: ghost P = -P adds 2/h^2 to the diagonal
        if kind[0] == 2:
            dirichlet[1, 1:-1] += 2.0 * ix2 * fl[1, 1:-1]
        if kind[1] == 2:
            dirichlet[g.imax, 1:-1] += 2.0 * ix2 * fl[g.imax, 1:-1]
        if kind[2] == 2:
            dirichlet[1:-1, 1] += 2.0 * iy2 * fl[1:-1, 1]
        if kind[3] == 2:
            dirichlet[1:-1, g.jmax] += 2.0 * iy2 * fl[1:-1, g.jmax]
        diag = cE + cW + cN + cS + dirichlet
        self._coef = np.ascontiguousarray(np.stack([cE, cW, cN, cS, diag]))
        ii, jj = np.indices(g.shape)
        self._red = fl & ((ii + jj) % 2 == 0)
        self._black = fl & ((ii + jj) % 2 == 1)
        self._coef_walls = tuple(int(k) for k in kind)
        self._lu = None
        if self.settings.pressure == "splu":
            self._factorize(dirichlet)

    def _factorize(self, dirichlet: FloatArray) -> None:
        g = self.grid
        cE, cW, cN, cS, diag = self._coef
        cells = np.argwhere(g.fluid)
        n = len(cells)
        index = -np.ones(g.shape, dtype=np.int64)
        index[cells[:, 0], cells[:, 1]] = np.arange(n)
        i, j = cells[:, 0], cells[:, 1]
        rows = [np.arange(n)]
        cols = [np.arange(n)]
        vals = [-diag[i, j]]
        for c, di, dj in ((cE, 1, 0), (cW, -1, 0), (cN, 0, 1), (cS, 0, -1)):
            w = c[i, j]
            m = w > 0
            rows.append(np.arange(n)[m])
            cols.append(index[i[m] + di, j[m] + dj])
            vals.append(w[m])
        r = np.concatenate(rows)
        cc = np.concatenate(cols)
        v = np.concatenate(vals)
        # one pinned cell per connected fluid region that touches no Dirichlet (outflow) wall
        labels, count = ndimage.label(g.fluid)
        pinned = []
        for lab in range(1, count + 1):
            region = labels == lab
            if not np.any(dirichlet[region] > 0):
                first = np.argwhere(region)[0]
                pinned.append(index[first[0], first[1]])
        pin = np.array(pinned, dtype=np.int64)
        keep = ~np.isin(r, pin)
        r = np.concatenate([r[keep], pin])
        cc = np.concatenate([cc[keep], pin])
        v = np.concatenate([v[keep], np.ones(len(pin))])
        A = sp.csc_matrix((v, (r, cc)), shape=(n, n))
        self._lu = splu(A)
        self._cells_i = np.ascontiguousarray(i)
        self._cells_j = np.ascontiguousarray(j)
        self._pin = pin

    def _solve_pressure(self) -> None:
        st = self.settings
        if self._lu is not None:
            b = self.RHS[self._cells_i, self._cells_j]
            b[self._pin] = 0.0
            self.P[self._cells_i, self._cells_j] = self._lu.solve(b)
            self.iterations = 0
        elif self.fast:
            it, _ = _numba.sor(self.P, self.RHS, self._coef, st.omega, st.eps, st.itermax)
            self.iterations = int(it)
        else:
            it, _ = _sor_np(self.P, self.RHS, self._coef, self._red, self._black, st.omega, st.eps, st.itermax)
            self.iterations = it

    # ---- stepping

    def delt(self) -> float:
        """Adaptive time step (book eq. 3.50) from the current velocities."""
        g, st = self.grid, self.settings
        if self.fast:
            umax, vmax = _numba.max_abs(self.U, self.V)
        else:
            umax, vmax = _max_abs_np(self.U, self.V)
        dt = st.re / 2.0 / (1.0 / (g.delx * g.delx) + 1.0 / (g.dely * g.dely))
        if umax > 1e-300:
            dt = min(dt, g.delx / umax)
        if vmax > 1e-300:
            dt = min(dt, g.dely / vmax)
        return min(st.tau * dt, st.dt_max)

    def set_boundary(self, walls: Walls | None = None) -> None:
        """Boundary values of U and V (walls, then obstacle cells), in place."""
        w = walls if walls is not None else self.walls
        kind, tang, inflow = w.arrays()
        if self._coef_walls != tuple(int(k) for k in kind):
            raise InvalidInput("walls may change their velocities per step, not their kinds", field="walls")
        if self.fast:
            _numba.set_bc(self.U, self.V, self.grid.fluid, self.grid.bcells, kind, tang, inflow)
        else:
            _set_bc_np(self.U, self.V, self.grid, kind, tang, inflow)

    def step(
        self,
        dt: float | None = None,
        *,
        walls: Walls | None = None,
        source_scale: float = 1.0,
        preset: Callable[[FloatArray, FloatArray], None] | None = None,
    ) -> float:
        """One time step; returns the step size used.

        dt           : step size; None = :meth:`delt` (evaluated after the boundary values and presets)
        walls        : this step's walls (same kinds as at construction), None = the solver's
        source_scale : factor on the mass source of this step
        preset       : called with (U, V) after the boundary values, before F and G, to impose velocities
                       in the interior (the stirring of the generalization)
        """
        self.set_boundary(walls)
        if preset is not None:
            preset(self.U, self.V)
        if dt is None:
            dt = self.delt()
        g, st = self.grid, self.settings
        if self.fast:
            _numba.comp_fg(
                self.U, self.V, self.F, self.G, g.uface, g.vface, dt, g.delx, g.dely, st.re, st.gamma, st.gx, st.gy
            )
            src = self.source if self.source is not None else np.zeros((1, 1))
            if self.source is not None:
                _numba.source_momentum(self.F, self.G, self.U, self.V, g.uface, g.vface, src, source_scale, dt)
            _numba.comp_rhs(
                self.F, self.G, self.RHS, g.fluid, src, self.source is not None, source_scale, dt, g.delx, g.dely
            )
        else:
            _comp_fg_np(self.U, self.V, self.F, self.G, g, dt, st)
            if self.source is not None:
                _source_momentum_np(self.F, self.G, self.U, self.V, g, self.source, source_scale, dt)
            _comp_rhs_np(self.F, self.G, self.RHS, g, dt, self.source, source_scale)
        self._solve_pressure()
        if self.fast:
            _numba.adap_uv(self.U, self.V, self.F, self.G, self.P, g.uface, g.vface, dt, g.delx, g.dely)
        else:
            _adap_uv_np(self.U, self.V, self.F, self.G, self.P, g, dt)
        self.t += dt
        self.steps += 1
        return dt

    @property
    def field(self) -> FlowField:
        """A copy of the current state."""
        return FlowField(self.grid, self.U.copy(), self.V.copy(), self.P.copy(), self.t, self.steps, self.iterations)


# --------------------------------------------------------------------------- the cavity


def lid_driven_cavity(
    n: int,
    re: float = 100.0,
    *,
    gamma: float = 0.9,
    t_end: float | None = None,
    tol: float = 1e-4,
    tau: float = 0.5,
    pressure: PressureSolver = "splu",
    backend: Backend = "fast",
    eps: float = 1e-3,
    itermax: int = 100,
) -> FlowField:
    """The lid-driven unit cavity (book 4.1 "driven cavity") on ``n x n`` cells, lid speed 1, run to steady state.

    Stops when ``max |U_new - U_old| / dt < tol`` (steady state) or at ``t_end`` (default 100 time units).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 4:
        raise InvalidInput(f"n must be an integer >= 4, got {n!r}", field="n")
    if not (np.isfinite(tol) and tol > 0):
        raise InvalidInput(f"tol must be positive, got {tol!r}", field="tol")
    horizon = 100.0 if t_end is None else float(t_end)
    if not (np.isfinite(horizon) and horizon > 0):
        raise InvalidInput(f"t_end must be positive, got {t_end!r}", field="t_end")
    st = SolverSettings(re=re, gamma=gamma, tau=tau, pressure=pressure, backend=backend, eps=eps, itermax=itermax)
    grid = Grid(int(n), int(n), 1.0 / n, 1.0 / n)
    solver = NaSt2D(grid, st, Walls(north=Wall(tangential=1.0)))
    old = solver.U.copy()
    while solver.t < horizon:
        old[:] = solver.U
        dt = solver.step(min(solver_dt(solver), horizon - solver.t))
        change = float(np.max(np.abs(solver.U - old))) / dt
        if solver.steps > 10 and change < tol:
            break
    solver.set_boundary()
    return solver.field


def solver_dt(solver: NaSt2D) -> float:
    """:meth:`NaSt2D.delt` after setting the boundary values (the lid enters the CFL limit)."""
    solver.set_boundary()
    return solver.delt()


def centreline_u(field: FlowField) -> tuple[FloatArray, FloatArray]:
    """(y, u) along the vertical centreline x = 0.5 of the unit cavity, walls included (y = 0: u = 0, y = 1: lid).

    u is interpolated linearly in x between the two U columns that straddle x = 0.5; y runs over the cell
    centres, from bottom to top.
    """
    g = field.grid
    x = 0.5 * g.imax * g.delx
    a = x / g.delx
    i0 = min(int(np.floor(a)), g.imax - 1)
    w = a - i0
    U = field.u
    u_mid = (1.0 - w) * U[i0, 1:-1] + w * U[i0 + 1, 1:-1]
    y = (np.arange(1, g.jmax + 1) - 0.5) * g.dely
    # the wall values are the averages of the ghost and first cells (book: no-slip by reflection)
    lo = 0.5 * ((1.0 - w) * (U[i0, 0] + U[i0, 1]) + w * (U[i0 + 1, 0] + U[i0 + 1, 1]))
    hi = 0.5 * ((1.0 - w) * (U[i0, -1] + U[i0, -2]) + w * (U[i0 + 1, -1] + U[i0 + 1, -2]))
    ys = np.concatenate([[0.0], y, [g.jmax * g.dely]])
    us = np.concatenate([[lo], u_mid, [hi]])
    return ys, us


def ghia_max_deviation(field: FlowField) -> float:
    """max |u - u_Ghia| at the 17 points of :data:`GHIA_RE100_Y`; u from :func:`centreline_u`, linear in y."""
    y, u = centreline_u(field)
    return float(np.max(np.abs(np.interp(GHIA_RE100_Y, y, u) - GHIA_RE100_U)))
