"""Compiled loops of the NaSt2D solver and the particle tracer (thesis 5.7.4), behind an import fallback.

The NumPy functions in :mod:`services.fluid_worker.core.nast2d` and
:mod:`services.fluid_worker.core.generalize` are the reference. The loops here
do the same arithmetic cell by cell and are compiled with numba when it is
installed (``pip install aramis[fast]``); :data:`AVAILABLE` says whether it is.
Without numba the callers use the NumPy path, and these functions stay plain
(slow) Python, which keeps them importable and testable.

The kernels are compiled without ``fastmath``; sums over cells (the SOR
residual) run in another order than NumPy's pairwise sum, so results agree to
rounding, not bit for bit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from shared.jit import AVAILABLE as AVAILABLE  # whether the "fast" backend runs the compiled kernels
from shared.jit import njit

_N, _S, _W, _E = 1, 2, 4, 8


def _set_bc_py(U: Any, V: Any, fluid: Any, bcells: Any, kind: Any, tang: Any, inflow: Any) -> None:
    im = U.shape[0] - 2
    jm = U.shape[1] - 2
    for j in range(1, jm + 1):
        if kind[0] == 2:
            U[0, j] = U[1, j]
            V[0, j] = V[1, j]
        else:
            U[0, j] = inflow[0] * fluid[1, j]
            V[0, j] = 2.0 * tang[0] - V[1, j] if kind[0] == 0 else V[1, j]
        if kind[1] == 2:
            U[im, j] = U[im - 1, j]
            V[im + 1, j] = V[im, j]
        else:
            U[im, j] = -inflow[1] * fluid[im, j]
            V[im + 1, j] = 2.0 * tang[1] - V[im, j] if kind[1] == 0 else V[im, j]
    for i in range(1, im + 1):
        if kind[2] == 2:
            V[i, 0] = V[i, 1]
            U[i, 0] = U[i, 1]
        else:
            V[i, 0] = inflow[2] * fluid[i, 1]
            U[i, 0] = 2.0 * tang[2] - U[i, 1] if kind[2] == 0 else U[i, 1]
        if kind[3] == 2:
            V[i, jm] = V[i, jm - 1]
            U[i, jm + 1] = U[i, jm]
        else:
            V[i, jm] = -inflow[3] * fluid[i, jm]
            U[i, jm + 1] = 2.0 * tang[3] - U[i, jm] if kind[3] == 0 else U[i, jm]
    # book 3.1.4: normal velocities first, then the mirrors (the NumPy reference explains why in two passes)
    for k in range(bcells.shape[0]):
        i = bcells[k, 0]
        j = bcells[k, 1]
        t = bcells[k, 2]
        if t & _N:
            V[i, j] = 0.0
        if t & _S:
            V[i, j - 1] = 0.0
        if t & _E:
            U[i, j] = 0.0
        if t & _W:
            U[i - 1, j] = 0.0
    for k in range(bcells.shape[0]):
        i = bcells[k, 0]
        j = bcells[k, 1]
        t = bcells[k, 2]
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
        else:
            U[i, j] = -U[i, j - 1]
            V[i, j] = -V[i - 1, j]


def _comp_fg_py(
    U: Any,
    V: Any,
    F: Any,
    G: Any,
    uface: Any,
    vface: Any,
    dt: float,
    dx: float,
    dy: float,
    re: float,
    g: float,
    gx: float,
    gy: float,
) -> None:
    im = U.shape[0] - 2
    jm = U.shape[1] - 2
    F[:, :] = U
    G[:, :] = V
    for i in range(1, im):
        for j in range(1, jm + 1):
            if not uface[i, j]:
                continue
            uc = U[i, j]
            ue = U[i + 1, j]
            uw = U[i - 1, j]
            un = U[i, j + 1]
            us = U[i, j - 1]
            vc = V[i, j]
            ve = V[i + 1, j]
            vs = V[i, j - 1]
            vse = V[i + 1, j - 1]
            lap = (ue - 2.0 * uc + uw) / (dx * dx) + (un - 2.0 * uc + us) / (dy * dy)
            du2dx = (
                (uc + ue) * (uc + ue)
                - (uw + uc) * (uw + uc)
                + g * (abs(uc + ue) * (uc - ue) - abs(uw + uc) * (uw - uc))
            ) / (4.0 * dx)
            duvdy = (
                (vc + ve) * (uc + un)
                - (vs + vse) * (us + uc)
                + g * (abs(vc + ve) * (uc - un) - abs(vs + vse) * (us - uc))
            ) / (4.0 * dy)
            F[i, j] = uc + dt * (lap / re - du2dx - duvdy + gx)
    for i in range(1, im + 1):
        for j in range(1, jm):
            if not vface[i, j]:
                continue
            vc = V[i, j]
            vn = V[i, j + 1]
            vs = V[i, j - 1]
            ve = V[i + 1, j]
            vw = V[i - 1, j]
            uc = U[i, j]
            un = U[i, j + 1]
            uw = U[i - 1, j]
            unw = U[i - 1, j + 1]
            lap = (ve - 2.0 * vc + vw) / (dx * dx) + (vn - 2.0 * vc + vs) / (dy * dy)
            duvdx = (
                (uc + un) * (vc + ve)
                - (uw + unw) * (vw + vc)
                + g * (abs(uc + un) * (vc - ve) - abs(uw + unw) * (vw - vc))
            ) / (4.0 * dx)
            dv2dy = (
                (vc + vn) * (vc + vn)
                - (vs + vc) * (vs + vc)
                + g * (abs(vc + vn) * (vc - vn) - abs(vs + vc) * (vs - vc))
            ) / (4.0 * dy)
            G[i, j] = vc + dt * (lap / re - duvdx - dv2dy + gy)


def _comp_rhs_py(
    F: Any, G: Any, RHS: Any, fluid: Any, source: Any, has_source: bool, scale: float, dt: float, dx: float, dy: float
) -> None:
    im = F.shape[0] - 2
    jm = F.shape[1] - 2
    RHS[:, :] = 0.0
    for i in range(1, im + 1):
        for j in range(1, jm + 1):
            if not fluid[i, j]:
                continue
            d = (F[i, j] - F[i - 1, j]) / dx + (G[i, j] - G[i, j - 1]) / dy
            if has_source:
                d = d - scale * source[i, j]
            RHS[i, j] = d / dt


def _source_momentum_py(
    F: Any, G: Any, U: Any, V: Any, uface: Any, vface: Any, source: Any, scale: float, dt: float
) -> None:
    ni = U.shape[0]
    nj = U.shape[1]
    for i in range(ni - 1):
        for j in range(nj):
            if uface[i, j]:
                F[i, j] = F[i, j] + dt * (scale * 0.5 * (source[i, j] + source[i + 1, j])) * U[i, j]
    for i in range(ni):
        for j in range(nj - 1):
            if vface[i, j]:
                G[i, j] = G[i, j] + dt * (scale * 0.5 * (source[i, j] + source[i, j + 1])) * V[i, j]


def _sor_py(P: Any, RHS: Any, coef: Any, omega: float, eps: float, itermax: int) -> tuple[int, float]:
    im = P.shape[0] - 2
    jm = P.shape[1] - 2
    n = 0
    for i in range(1, im + 1):
        for j in range(1, jm + 1):
            if coef[4, i, j] > 0:
                n += 1
    n = max(n, 1)
    res = math.inf
    it = 0
    while it < itermax:
        for colour in range(2):
            for i in range(1, im + 1):
                for j in range(1, jm + 1):
                    d = coef[4, i, j]
                    if d <= 0 or (i + j) % 2 != colour:
                        continue
                    nb = coef[0, i, j] * P[i + 1, j] + coef[1, i, j] * P[i - 1, j]
                    nb = nb + coef[2, i, j] * P[i, j + 1] + coef[3, i, j] * P[i, j - 1]
                    P[i, j] = (1.0 - omega) * P[i, j] + omega * (nb - RHS[i, j]) / d
        it += 1
        acc = 0.0
        for i in range(1, im + 1):
            for j in range(1, jm + 1):
                d = coef[4, i, j]
                if d <= 0:
                    continue
                nb = coef[0, i, j] * P[i + 1, j] + coef[1, i, j] * P[i - 1, j]
                nb = nb + coef[2, i, j] * P[i, j + 1] + coef[3, i, j] * P[i, j - 1]
                r = nb - d * P[i, j] - RHS[i, j]
                acc += r * r
        res = math.sqrt(acc / n)
        if res < eps:
            break
    return it, res


def _adap_uv_py(
    U: Any, V: Any, F: Any, G: Any, P: Any, uface: Any, vface: Any, dt: float, dx: float, dy: float
) -> None:
    ni = U.shape[0]
    nj = U.shape[1]
    for i in range(ni - 1):
        for j in range(nj):
            if uface[i, j]:
                U[i, j] = F[i, j] - dt / dx * (P[i + 1, j] - P[i, j])
    for i in range(ni):
        for j in range(nj - 1):
            if vface[i, j]:
                V[i, j] = G[i, j] - dt / dy * (P[i, j + 1] - P[i, j])


def _max_abs_py(U: Any, V: Any) -> tuple[float, float]:
    ni = U.shape[0]
    nj = U.shape[1]
    um = 0.0
    vm = 0.0
    for i in range(ni - 1):
        for j in range(1, nj - 1):
            um = max(um, abs(U[i, j]))
    for i in range(1, ni - 1):
        for j in range(nj - 1):
            vm = max(vm, abs(V[i, j]))
    return um, vm


# --------------------------------------------------------------------------- particle tracing


def _interp_u_py(U: Any, x: float, y: float, dx: float, dy: float) -> float:
    """Bilinear U at solver coordinates (x, y) (origin: corner of cell (1, 1)); U[i, j] sits at (i dx, (j - 1/2) dy)."""
    ni = U.shape[0]
    nj = U.shape[1]
    a = x / dx
    b = y / dy + 0.5
    i = min(max(math.floor(a), 0), ni - 3)
    j = min(max(math.floor(b), 0), nj - 2)
    wa = min(max(a - i, 0.0), 1.0)
    wb = min(max(b - j, 0.0), 1.0)
    return float(
        (1.0 - wa) * (1.0 - wb) * U[i, j]
        + wa * (1.0 - wb) * U[i + 1, j]
        + (1.0 - wa) * wb * U[i, j + 1]
        + wa * wb * U[i + 1, j + 1]
    )


def _interp_v_py(V: Any, x: float, y: float, dx: float, dy: float) -> float:
    """Bilinear V at (x, y); V[i, j] at ((i - 1/2) dx, j dy)."""
    ni = V.shape[0]
    nj = V.shape[1]
    a = x / dx + 0.5
    b = y / dy
    i = min(max(math.floor(a), 0), ni - 2)
    j = min(max(math.floor(b), 0), nj - 3)
    wa = min(max(a - i, 0.0), 1.0)
    wb = min(max(b - j, 0.0), 1.0)
    return float(
        (1.0 - wa) * (1.0 - wb) * V[i, j]
        + wa * (1.0 - wb) * V[i + 1, j]
        + (1.0 - wa) * wb * V[i, j + 1]
        + wa * wb * V[i + 1, j + 1]
    )


def _rk4_py(
    U0: Any, V0: Any, U1: Any, V1: Any, x: float, y: float, dt: float, dx: float, dy: float
) -> tuple[float, float]:
    """One classical Runge-Kutta step of a particle over dt, the field linear in time from (U0, V0) to (U1, V1)."""
    kx = np.empty(4)
    ky = np.empty(4)
    px = x
    py = y
    for s in range(4):
        w = 0.0 if s == 0 else (0.5 if s < 3 else 1.0)
        if s == 1 or s == 2:
            px = x + 0.5 * dt * kx[s - 1]
            py = y + 0.5 * dt * ky[s - 1]
        elif s == 3:
            px = x + dt * kx[2]
            py = y + dt * ky[2]
        kx[s] = (1.0 - w) * _interp_u(U0, px, py, dx, dy) + w * _interp_u(U1, px, py, dx, dy)
        ky[s] = (1.0 - w) * _interp_v(V0, px, py, dx, dy) + w * _interp_v(V1, px, py, dx, dy)
    nx = x + dt / 6.0 * (kx[0] + 2.0 * kx[1] + 2.0 * kx[2] + kx[3])
    ny = y + dt / 6.0 * (ky[0] + 2.0 * ky[1] + 2.0 * ky[2] + ky[3])
    return nx, ny


def _preset_py(
    U: Any,
    V: Any,
    uface: Any,
    vface: Any,
    pts: Any,
    vel: Any,
    tan: Any,
    radius: float,
    strength: float,
    pull: float,
    dx: float,
    dy: float,
) -> None:
    """Blend the velocities of the stirring points into the faces around them (generalize module docstring).

    Each point spreads weight ``max(0, 1 - |dx_face| / r) * max(0, 1 - |dy_face| / r)`` (r = radius, distances in
    cells) onto the faces between fluid cells, with the value ``vel + pull * d_n``: its velocity plus ``pull`` times
    the face's offset ``d_n`` (in cells) from the point across the unit tangent ``tan`` (all of the offset where
    ``tan`` is 0). A face takes the weighted mean of the values, blended with its own value by
    ``strength * min(1, total weight)``.
    """
    ni = U.shape[0]
    nj = U.shape[1]
    wu = np.zeros((ni, nj))
    su = np.zeros((ni, nj))
    wv = np.zeros((ni, nj))
    sv = np.zeros((ni, nj))
    reach = math.ceil(radius) + 1
    for k in range(pts.shape[0]):
        tx = tan[k, 0]
        ty = tan[k, 1]
        for comp in range(2):
            # face index coordinates: U[i, j] sits at (i dx, (j - 1/2) dy), V[i, j] at ((i - 1/2) dx, j dy)
            a = pts[k, 0] / dx + (0.0 if comp == 0 else 0.5)
            b = pts[k, 1] / dy + (0.5 if comp == 0 else 0.0)
            ci = math.floor(a)
            cj = math.floor(b)
            ilim = ni - 2 if comp == 0 else ni - 1
            jlim = nj - 1 if comp == 0 else nj - 2
            for i in range(ci - reach, ci + reach + 1):
                if i < 0 or i > ilim:
                    continue
                wa = 1.0 - abs(a - i) / radius
                if wa <= 0.0:
                    continue
                for j in range(cj - reach, cj + reach + 1):
                    if j < 0 or j > jlim:
                        continue
                    if comp == 0 and not uface[i, j]:
                        continue
                    if comp == 1 and not vface[i, j]:
                        continue
                    wb = 1.0 - abs(b - j) / radius
                    if wb <= 0.0:
                        continue
                    d0 = a - i
                    d1 = b - j
                    along = d0 * tx + d1 * ty
                    w = wa * wb
                    if comp == 0:
                        wu[i, j] += w
                        su[i, j] += w * (vel[k, 0] + pull * (d0 - along * tx))
                    else:
                        wv[i, j] += w
                        sv[i, j] += w * (vel[k, 1] + pull * (d1 - along * ty))
    for i in range(ni):
        for j in range(nj):
            if wu[i, j] > 0.0:
                c = strength * min(1.0, wu[i, j])
                U[i, j] = (1.0 - c) * U[i, j] + c * (su[i, j] / wu[i, j])
            if wv[i, j] > 0.0:
                c = strength * min(1.0, wv[i, j])
                V[i, j] = (1.0 - c) * V[i, j] + c * (sv[i, j] / wv[i, j])


set_bc: Any = njit(_set_bc_py)
comp_fg: Any = njit(_comp_fg_py)
comp_rhs: Any = njit(_comp_rhs_py)
source_momentum: Any = njit(_source_momentum_py)
sor: Any = njit(_sor_py)
adap_uv: Any = njit(_adap_uv_py)
max_abs: Any = njit(_max_abs_py)
_interp_u: Any = njit(_interp_u_py)
_interp_v: Any = njit(_interp_v_py)
rk4: Any = njit(_rk4_py)
preset: Any = njit(_preset_py)
interp_u = _interp_u
interp_v = _interp_v
