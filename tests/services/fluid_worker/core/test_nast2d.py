"""The NaSt2D solver: Ghia's cavity, walls, obstacle cells, inflow/outflow, and the compiled kernels against NumPy."""

from __future__ import annotations

import numpy as np
import pytest

from services.fluid_worker.core import _numba
from services.fluid_worker.core.nast2d import (
    BOUNDARY_TYPES,
    GHIA_RE100_U,
    GHIA_RE100_Y,
    Grid,
    NaSt2D,
    SolverSettings,
    Wall,
    Walls,
    _adap_uv_np,
    _comp_fg_np,
    _comp_rhs_np,
    _set_bc_np,
    _sor_np,
    _source_momentum_np,
    centreline_u,
    ghia_max_deviation,
    lid_driven_cavity,
)
from shared.collision.virtual_obstacles import grow_to_nast2d
from shared.errors import InvalidInput

needs_numba = pytest.mark.skipif(not _numba.AVAILABLE, reason="numba is not installed")


# --------------------------------------------------------------------------- Ghia


def test_ghia_table_is_the_published_re100_column() -> None:
    # spot checks against the printed table (J. Comput. Phys. 48 (1982), table I): the minimum and the lid rows
    assert GHIA_RE100_Y.shape == GHIA_RE100_U.shape == (17,)
    assert GHIA_RE100_U[np.argmin(GHIA_RE100_U)] == pytest.approx(-0.21090)
    assert GHIA_RE100_Y[np.argmin(GHIA_RE100_U)] == pytest.approx(0.4531)
    assert (GHIA_RE100_Y[0], GHIA_RE100_U[0], GHIA_RE100_Y[-1], GHIA_RE100_U[-1]) == (1.0, 1.0, 0.0, 0.0)
    assert np.all(np.diff(GHIA_RE100_Y) < 0)


def test_cavity_re100_matches_ghia_and_converges_at_first_order() -> None:
    # Donor-cell with gamma = 0.9 is first order: measured max deviations 0.046 (16^2), 0.021 (32^2), 0.0098 (64^2),
    # 0.0049 (128^2). The 32^2 grid runs in a fraction of a second; 0.03 leaves room for rounding and pressure
    # solver differences but fails for a wrong sign, a missing term or a wrong lid condition (those give > 0.05).
    coarse = ghia_max_deviation(lid_driven_cavity(16, 100.0, gamma=0.9))
    fine = lid_driven_cavity(32, 100.0, gamma=0.9)
    dev = ghia_max_deviation(fine)
    assert dev < 0.03
    assert 1.6 < coarse / dev < 3.0
    # the primary vortex: u minimum near y = 0.45 with about Ghia's value
    y, u = centreline_u(fine)
    assert y[np.argmin(u)] == pytest.approx(0.4531, abs=0.05)
    assert u.min() == pytest.approx(-0.2109, abs=0.03)
    assert u[-1] == pytest.approx(1.0) and u[0] == pytest.approx(0.0)


def test_cavity_sor_and_splu_agree() -> None:
    a = lid_driven_cavity(16, pressure="splu")
    b = lid_driven_cavity(16, pressure="sor", eps=1e-6, itermax=500)
    assert np.max(np.abs(a.u - b.u)) < 1e-3
    assert abs(ghia_max_deviation(a) - ghia_max_deviation(b)) < 1e-3


def test_cavity_reaches_steady_state_before_the_horizon() -> None:
    f = lid_driven_cavity(16, tol=1e-3)
    assert 2.0 < f.t < 100.0
    # a shorter horizon stops the run there
    g = lid_driven_cavity(16, t_end=1.0)
    assert g.t == pytest.approx(1.0)
    assert ghia_max_deviation(g) > ghia_max_deviation(f)


# --------------------------------------------------------------------------- grid, walls, obstacles


def test_grid_rejects_obstacle_cells_between_two_fluid_cells() -> None:
    mask = np.zeros((10, 10), dtype=bool)
    mask[5, 5] = True  # a single cell has fluid on all sides
    with pytest.raises(InvalidInput, match="opposite sides") as err:
        Grid(10, 10, 0.1, 0.1, mask)
    assert err.value.field == "obstacle"
    Grid(10, 10, 0.1, 0.1, grow_to_nast2d(mask))  # the grown 2 x 2 block is fine


def test_grid_classifies_boundary_cells() -> None:
    mask = np.zeros((8, 8), dtype=bool)
    mask[3:5, 3:5] = True
    g = Grid(8, 8, 1.0, 1.0, mask)
    types = {(int(i), int(j)): int(t) for i, j, t in g.bcells}
    # book cells are mask cells + 1; the block's corners are corner types
    assert types == {
        (4, 4): BOUNDARY_TYPES["B_SW"],
        (4, 5): BOUNDARY_TYPES["B_NW"],
        (5, 4): BOUNDARY_TYPES["B_SE"],
        (5, 5): BOUNDARY_TYPES["B_NE"],
    }


def _channel_with_block(pressure: str) -> NaSt2D:
    mask = np.zeros((30, 10), dtype=bool)
    mask[10:14, 3:7] = True
    g = Grid(30, 10, 0.1, 0.1, mask)
    walls = Walls(west=Wall(inflow=1.0), east=Wall(kind="outflow"))
    solver = NaSt2D(g, SolverSettings(re=20.0, pressure=pressure, eps=1e-8, itermax=2000), walls)  # type: ignore[arg-type]
    for _ in range(300):
        solver.step()
    solver.set_boundary()
    return solver


@pytest.mark.parametrize("pressure", ["splu", "sor"])
def test_channel_with_obstacle_is_divergence_free_no_slip_and_conserves_mass(pressure: str) -> None:
    s = _channel_with_block(pressure)
    g, U, V = s.grid, s.U, s.V
    div = (U[1:-1, 1:-1] - U[:-2, 1:-1]) / g.delx + (V[1:-1, 1:-1] - V[1:-1, :-2]) / g.dely
    # the book's outflow condition copies U onto the outlet face, so the last column is not divergence-free
    assert np.max(np.abs(div[:-1][g.fluid[1:-2, 1:-1]])) < 1e-5
    # no-slip on the block: normal velocities on its faces vanish, tangential ones are mirrored (zero on the wall)
    assert np.all(U[10, 4:8] == 0.0) and np.all(U[14, 4:8] == 0.0)
    assert np.all(V[11:15, 3] == 0.0) and np.all(V[11:15, 7] == 0.0)
    assert np.allclose(U[11:14, 7] + U[11:14, 8], 0.0, atol=1e-12)  # mirrored across the block's top face
    # what comes in at the west leaves at the east, and the fluid flows faster beside the block
    inflow = U[0, 1:-1].sum() * g.dely
    outflow = U[g.imax, 1:-1].sum() * g.dely
    assert inflow == pytest.approx(1.0)
    assert outflow == pytest.approx(inflow, rel=0.02)
    assert U[12, 1:4].mean() > 1.2


def test_poiseuille_profile_in_a_long_channel() -> None:
    # inflow 1 over the height 1, Re = 10: the developed profile is parabolic with its maximum 1.5 in the middle
    g = Grid(60, 16, 6.0 / 60, 1.0 / 16)
    s = NaSt2D(g, SolverSettings(re=10.0), Walls(west=Wall(inflow=1.0), east=Wall(kind="outflow")))
    while s.t < 8.0:
        s.step()
    u = s.U[45, 1:-1]
    y = (np.arange(16) + 0.5) / 16
    assert u.max() == pytest.approx(1.5, rel=0.03)
    assert np.allclose(u, 6.0 * y * (1.0 - y), atol=0.04)


def test_walls_keep_their_kinds_per_step() -> None:
    s = NaSt2D(Grid(8, 8, 0.1, 0.1), SolverSettings(re=10.0))
    s.step(walls=Walls(north=Wall(tangential=2.0)))  # velocities may change
    with pytest.raises(InvalidInput) as err:
        s.step(walls=Walls(east=Wall(kind="outflow")))
    assert err.value.field == "walls"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"re": 0.0}, "re"), ({"re": 1.0, "gamma": 1.5}, "gamma"), ({"re": 1.0, "tau": 0.0}, "tau"),
     ({"re": 1.0, "omega": 2.0}, "omega"), ({"re": 1.0, "itermax": 0}, "itermax"),
     ({"re": 1.0, "pressure": "lu"}, "pressure")],
)  # fmt: skip
def test_settings_are_checked(kwargs: dict[str, object], field: str) -> None:
    with pytest.raises(InvalidInput) as err:
        SolverSettings(**kwargs)  # type: ignore[arg-type]
    assert err.value.field == field


def test_mass_source_needs_and_gets_its_balance() -> None:
    # a sink in the middle, balanced by inflow through all walls: the discrete divergence equals the source
    g = Grid(20, 20, 0.05, 0.05)
    src = np.zeros(g.shape)
    src[10:12, 10:12] = -1.0 / (4 * 0.05 * 0.05)  # total -1 per unit time
    inflow = 1.0 / (4 * 20 * 0.05)
    s = NaSt2D(g, SolverSettings(re=10.0), Walls(*(Wall(inflow=inflow),) * 4), source=src)
    for _ in range(50):
        s.step()
    s.set_boundary()
    div = (s.U[1:-1, 1:-1] - s.U[:-2, 1:-1]) / g.delx + (s.V[1:-1, 1:-1] - s.V[1:-1, :-2]) / g.dely
    assert np.allclose(div, src[1:-1, 1:-1], atol=1e-6)
    # the flow converges on the sink from both sides
    assert s.U[5, 10] > 0 and s.U[15, 10] < 0 and s.V[10, 5] > 0 and s.V[10, 15] < 0


# --------------------------------------------------------------------------- kernels against NumPy


def _random_state(seed: int) -> tuple[Grid, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    mask = grow_to_nast2d(rng.random((23, 17)) < 0.08)
    g = Grid(23, 17, 0.07, 0.05, mask)
    U = rng.normal(size=g.shape)
    V = rng.normal(size=g.shape)
    P = rng.normal(size=g.shape)
    src = rng.normal(size=g.shape)
    return g, U, V, P, src


@needs_numba
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernels_agree_with_numpy(seed: int) -> None:
    g, U, V, P, src = _random_state(seed)
    st = SolverSettings(re=37.0, gamma=0.7, gx=0.3, gy=-0.2)
    kind, tang, inflow = Walls(Wall(inflow=0.4), Wall("outflow"), Wall("freeslip"), Wall(tangential=1.3)).arrays()
    U1, V1, U2, V2 = U.copy(), V.copy(), U.copy(), V.copy()
    _set_bc_np(U1, V1, g, kind, tang, inflow)
    _numba.set_bc(U2, V2, g.fluid, g.bcells, kind, tang, inflow)
    np.testing.assert_array_equal(U1, U2)
    np.testing.assert_array_equal(V1, V2)
    F1, G1, F2, G2 = (np.zeros(g.shape) for _ in range(4))
    _comp_fg_np(U1, V1, F1, G1, g, 0.01, st)
    _numba.comp_fg(U2, V2, F2, G2, g.uface, g.vface, 0.01, g.delx, g.dely, st.re, st.gamma, st.gx, st.gy)
    np.testing.assert_allclose(F1, F2, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(G1, G2, rtol=1e-13, atol=1e-13)
    _source_momentum_np(F1, G1, U1, V1, g, src, 0.6, 0.01)
    _numba.source_momentum(F2, G2, U2, V2, g.uface, g.vface, src, 0.6, 0.01)
    np.testing.assert_allclose(F1, F2, rtol=1e-13, atol=1e-13)
    R1, R2 = np.zeros(g.shape), np.zeros(g.shape)
    _comp_rhs_np(F1, G1, R1, g, 0.01, src, 0.6)
    _numba.comp_rhs(F2, G2, R2, g.fluid, src, True, 0.6, 0.01, g.delx, g.dely)
    np.testing.assert_allclose(R1, R2, rtol=1e-12, atol=1e-9)
    solver = NaSt2D(g, SolverSettings(re=1.0, pressure="sor"), Walls(east=Wall("outflow")))
    P1, P2 = P.copy(), P.copy()
    it1, res1 = _sor_np(P1, R1, solver._coef, solver._red, solver._black, 1.7, 1e-9, 7)
    it2, res2 = _numba.sor(P2, R1, solver._coef, 1.7, 1e-9, 7)
    assert it1 == it2 == 7
    assert res1 == pytest.approx(res2, rel=1e-9)
    np.testing.assert_allclose(P1, P2, rtol=1e-11, atol=1e-11)
    _adap_uv_np(U1, V1, F1, G1, P1, g, 0.01)
    _numba.adap_uv(U2, V2, F1, G1, P1, g.uface, g.vface, 0.01, g.delx, g.dely)
    np.testing.assert_allclose(U1, U2, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(V1, V2, rtol=1e-13, atol=1e-13)


@needs_numba
@pytest.mark.parametrize("pressure", ["splu", "sor"])
def test_backends_agree_over_many_steps(pressure: str) -> None:
    rng = np.random.default_rng(5)
    mask = grow_to_nast2d(rng.random((20, 14)) < 0.05)
    g = Grid(20, 14, 0.05, 0.05, mask)
    src = np.zeros(g.shape)
    src[6, 7] = -2.0
    walls = Walls(Wall(inflow=0.3), Wall("outflow"), Wall(), Wall(tangential=1.0))
    out = []
    for backend in ("numpy", "fast"):
        st = SolverSettings(re=50.0, pressure=pressure, backend=backend, eps=1e-10, itermax=300)  # type: ignore[arg-type]
        s = NaSt2D(g, st, walls, source=src)
        for _ in range(40):
            s.step(source_scale=0.5)
        out.append(s.field)
    assert out[1].t == pytest.approx(out[0].t, rel=1e-12)
    np.testing.assert_allclose(out[0].u, out[1].u, atol=1e-9)
    np.testing.assert_allclose(out[0].v, out[1].v, atol=1e-9)
