"""Virtual obstacles (thesis 5.7.5): collisions and reach on a grid, and the NaSt2D post-processing."""

from __future__ import annotations

import numpy as np
import pytest

from shared.cell import CellConfig, arm_kinematics, load_cell
from shared.collision.models import CellCollisionModel
from shared.collision.scene import Box, Scene
from shared.collision.virtual_obstacles import (
    ObstacleReason,
    SimulationGrid,
    grow_to_nast2d,
    virtual_obstacles,
)
from shared.errors import InvalidInput, NotFound
from shared.kinematics.chain import arm_joints_from_instrument_pose, nominal_shaft_direction
from shared.kinematics.transforms import matrix_from_euler_zyx, transform_from


def nast2d_ok(mask: np.ndarray) -> bool:
    """Independent check of the NaSt2D rule: every obstacle cell has at most two fluid neighbours, not opposite.

    The outside of the grid is wall.
    """
    nx, ny = mask.shape

    def fluid(i: int, j: int) -> bool:
        return 0 <= i < nx and 0 <= j < ny and not mask[i, j]

    for i in range(nx):
        for j in range(ny):
            if not mask[i, j]:
                continue
            e, w, n, s = fluid(i + 1, j), fluid(i - 1, j), fluid(i, j + 1), fluid(i, j - 1)
            if e + w + n + s > 2 or (e and w) or (n and s):
                return False
            # the thesis' condition follows: at least two direct neighbours that are not fluid
            if 4 - (e + w + n + s) < 2:
                return False
    return True


@pytest.fixture(scope="module")
def aramis() -> CellConfig:
    return load_cell("aramis")


@pytest.fixture(scope="module")
def model(aramis: CellConfig) -> CellCollisionModel:
    return CellCollisionModel.from_cell(aramis)


def _frame_at_port(cell: CellConfig, arm: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Port, shaft direction x and two directions u, v across it."""
    k = arm_kinematics(cell, arm)
    x = nominal_shaft_direction(k)
    u = np.cross(x, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    return k.port, x, u, np.cross(x, u)


def _straight(cell: CellConfig, arm: str, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joints of ``arm`` with its straight instrument's pivot at ``V``."""
    k = arm_kinematics(cell, arm)
    d = V - k.port
    R = matrix_from_euler_zyx(np.arctan2(d[1], d[0]), -np.arctan2(d[2], np.hypot(d[0], d[1])), 0.0)
    sol = arm_joints_from_instrument_pose(k, transform_from(R, V))
    return sol.q, sol.instrument_joints


def _grid_in_front(cell: CellConfig, n: int, size: float, depth: float, s: int = 2) -> SimulationGrid:
    port, x, u, v = _frame_at_port(cell, "arm1")
    centre = port + depth * x
    return SimulationGrid(centre - 0.5 * size * (u + v), u, v, size / n, n, n, s)


def test_an_intruding_arm_makes_collision_cells(aramis: CellConfig, model: CellCollisionModel) -> None:
    grid = _grid_in_front(aramis, 10, 0.05, 0.07)
    centres = grid.cell_centres()
    # arm2's instrument pivot in cell (7, 5), its shaft coming in through its own port
    intruder = _straight(aramis, "arm2", centres[7, 5])
    free = virtual_obstacles(aramis, "arm1", grid, {}, model=model)
    busy = virtual_obstacles(aramis, "arm1", grid, {"arm2": intruder}, model=model)
    assert free.reason[7, 5] == ObstacleReason.FREE and not free.hit
    assert busy.reason[7, 5] == ObstacleReason.COLLISION
    assert any(name.startswith("arm2/") for name in busy.hit[(7, 5)])
    assert all(p[0].startswith("arm1/") for p in busy.pairs[(7, 5)])
    assert busy.counts["COLLISION"] >= 1 and busy.counts["COLLISION"] < 100
    # every named cell is a collision cell, and every collision cell names what it hit
    coll = busy.reason == ObstacleReason.COLLISION
    assert set(busy.hit) == {tuple(c) for c in np.argwhere(coll)}
    # the intruder only adds obstacles, and nothing but collisions (and their growth)
    assert np.all(busy.mask >= free.mask)
    added = busy.mask & ~free.mask
    assert set(busy.reason[added].tolist()) <= {ObstacleReason.COLLISION, ObstacleReason.GROWN}
    assert nast2d_ok(busy.mask)
    assert busy.subcell_reason.shape == (20, 20)


def test_cells_out_of_the_instruments_reach(aramis: CellConfig, model: CellCollisionModel) -> None:
    port, x, u, _ = _frame_at_port(aramis, "arm1")
    k = arm_kinematics(aramis, "arm1")
    # a grid in the plane of the shaft: from 6 cm above the port to 54 cm below it, 12 cm wide
    grid = SimulationGrid(port - 0.06 * x - 0.06 * u, x, u, 0.02, 30, 6, 2)
    out = virtual_obstacles(aramis, "arm1", grid, {}, model=model)
    d = grid.subcell_centres() - port  # per subcell, (60, 12, 3)
    depth, dist = d @ x, np.linalg.norm(d, axis=-1)
    g = k.instrument
    sub = out.subcell_reason
    # V above the port: the straight instrument would point up out of the body, its flange under the port
    above = depth < 0.0
    # V below the port, but the wrist joint L (w before V on the shaft line P -> V) not min_insertion deep,
    # or L beyond the shaft length
    shallow = (depth > 0.0) & (dist - g.wrist_length < g.min_insertion - 1e-6)
    deep = dist - g.wrist_length > g.shaft_length + 1e-6
    assert above.sum() == 72 and shallow.sum() >= 10 and deep.sum() >= 10
    assert np.all(np.isin(sub[above], [ObstacleReason.UNREACHABLE, ObstacleReason.INSERTION]))
    assert np.all(sub[shallow] == ObstacleReason.INSERTION)
    assert np.all(sub[deep] == ObstacleReason.INSERTION)
    # cells (3, 2) and (3, 3) straddle the shaft line, 5 to 15 mm below the port: too shallow
    assert np.all(out.reason[3, 2:4] == ObstacleReason.INSERTION)
    assert np.all(out.mask[:4]) and np.all(out.mask[-2:])
    assert np.any(out.reason == ObstacleReason.FREE)


def test_single_cells_and_thin_walls_are_grown() -> None:
    single = np.zeros((6, 6), dtype=bool)
    single[2, 3] = True
    grown = grow_to_nast2d(single)
    block = np.zeros((6, 6), dtype=bool)
    block[2:4, 3:5] = True
    np.testing.assert_array_equal(grown, block)

    wall = np.zeros((8, 7), dtype=bool)
    wall[1:7, 3] = True  # one cell thick, along u
    grown = grow_to_nast2d(wall)
    thick = wall.copy()
    thick[1:7, 4] = True
    np.testing.assert_array_equal(grown, thick)

    # touching the boundary (which is wall) a one-cell-thick row is fine
    edge = np.zeros((5, 5), dtype=bool)
    edge[:, 0] = True
    np.testing.assert_array_equal(grow_to_nast2d(edge), edge)
    assert not nast2d_ok(single) and not nast2d_ok(wall) and nast2d_ok(edge)


def test_growth_reaches_a_valid_fixed_point_and_never_removes() -> None:
    rng = np.random.default_rng(5)
    for density in (0.05, 0.2, 0.4):
        masks = rng.random((40, 15, 12)) < density
        for mask in masks:
            grown = grow_to_nast2d(mask)
            assert np.all(grown >= mask)
            assert nast2d_ok(grown)
            np.testing.assert_array_equal(grow_to_nast2d(grown), grown)
            if nast2d_ok(mask):
                np.testing.assert_array_equal(grown, mask)


def test_grown_cells_are_recorded(aramis: CellConfig, model: CellCollisionModel) -> None:
    grid = _grid_in_front(aramis, 10, 0.05, 0.07)
    intruder = _straight(aramis, "arm2", grid.cell_centres()[7, 5])
    out = virtual_obstacles(aramis, "arm1", grid, {"arm2": intruder}, model=model)
    raw = (out.reason != ObstacleReason.FREE) & (out.reason != ObstacleReason.GROWN)
    np.testing.assert_array_equal(out.mask, grow_to_nast2d(raw))
    np.testing.assert_array_equal(out.grown, out.mask & ~raw)
    assert out.counts["GROWN"] == int(out.grown.sum())


def test_numpy_and_fcl_backends_give_the_same_mask(aramis: CellConfig, model: CellCollisionModel) -> None:
    grid = _grid_in_front(aramis, 6, 0.05, 0.07)
    port, x, _, v = _frame_at_port(aramis, "arm1")
    intruder = _straight(aramis, "arm2", grid.cell_centres()[4, 2])
    scene = Scene((Box("liver", transform_from(np.eye(3), port + 0.09 * x + 0.02 * v), np.array([0.03, 0.03, 0.03])),))
    a = virtual_obstacles(aramis, "arm1", grid, {"arm2": intruder}, scene, model=model)
    b = virtual_obstacles(aramis, "arm1", grid, {"arm2": intruder}, scene, model=model, backend="fcl")
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_array_equal(a.reason, b.reason)
    assert a.hit == b.hit
    assert any("scene/liver" in names for names in a.hit.values())


def test_a_fixed_orientation_is_used(aramis: CellConfig, model: CellCollisionModel) -> None:
    grid = _grid_in_front(aramis, 4, 0.04, 0.07, s=1)
    # straight down the arm's nominal shaft direction for every subcell: as reachable as the default nearby
    _, x, u, _ = _frame_at_port(aramis, "arm1")
    R = np.stack([x, u, np.cross(x, u)], axis=1)
    out = virtual_obstacles(aramis, "arm1", grid, {}, model=model, orientation=R)
    assert out.mask.shape == (4, 4)
    with pytest.raises(InvalidInput) as exc:
        virtual_obstacles(aramis, "arm1", grid, {}, model=model, orientation=2.0 * R)
    assert exc.value.field == "orientation"


def test_bad_input_names_the_field(aramis: CellConfig, model: CellCollisionModel) -> None:
    e = np.eye(3)
    with pytest.raises(InvalidInput) as exc:
        SimulationGrid(np.zeros(3), e[0], e[1], 0.01, 0, 5)
    assert exc.value.field == "nx"
    with pytest.raises(InvalidInput) as exc:
        SimulationGrid(np.zeros(3), e[0], e[1], 0.01, 5, 5, subcells=0)
    assert exc.value.field == "subcells"
    with pytest.raises(InvalidInput) as exc:
        SimulationGrid(np.zeros(3), e[0], (e[0] + e[1]) / np.sqrt(2), 0.01, 5, 5)
    assert exc.value.field == "axis_v"
    with pytest.raises(InvalidInput) as exc:
        SimulationGrid(np.zeros(3), 2 * e[0], e[1], 0.01, 5, 5)
    assert exc.value.field == "axis_u"
    with pytest.raises(InvalidInput) as exc:
        SimulationGrid(np.array([0.0, np.nan, 0.0]), e[0], e[1], 0.01, 5, 5)
    assert exc.value.field == "origin"
    with pytest.raises(InvalidInput) as exc:
        SimulationGrid(np.zeros(3), e[0], e[1], -0.01, 5, 5)
    assert exc.value.field == "cell_size"
    grid = _grid_in_front(aramis, 2, 0.02, 0.07, s=1)
    with pytest.raises(NotFound) as nf:
        virtual_obstacles(aramis, "arm9", grid, {}, model=model)
    assert nf.value.field == "arm"
    home = _straight(aramis, "arm2", grid.cell_centres()[0, 0])
    with pytest.raises(InvalidInput) as exc:
        virtual_obstacles(aramis, "arm1", grid, {"arm2": (np.full(6, np.nan), home[1])}, model=model)
    assert exc.value.field == "postures[arm2].q"
    with pytest.raises(InvalidInput) as exc:
        virtual_obstacles(aramis, "arm1", grid, {"arm1": home}, model=model)
    assert exc.value.field == "postures[arm1]"


def test_position_blocks_do_not_change_the_map(
    aramis: CellConfig, model: CellCollisionModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shared.collision.virtual_obstacles as vo

    grid = _grid_in_front(aramis, 10, 0.05, 0.07)
    intruder = _straight(aramis, "arm2", grid.cell_centres()[7, 5])
    scene = Scene(
        (Box("plate", transform_from(np.eye(3), grid.cell_centres()[2, 2]), np.array([0.004, 0.004, 0.004])),)
    )
    whole = virtual_obstacles(aramis, "arm1", grid, {"arm2": intruder}, scene, model=model)
    monkeypatch.setattr(vo, "_POSITION_BLOCK", 37)
    blocks = virtual_obstacles(aramis, "arm1", grid, {"arm2": intruder}, scene, model=model)
    assert whole.counts["COLLISION"] > 1
    assert any("scene/plate" in h for h in whole.hit.values())
    assert np.array_equal(whole.subcell_reason, blocks.subcell_reason)
    assert np.array_equal(whole.mask, blocks.mask)
    assert whole.hit == blocks.hit and whole.pairs == blocks.pairs


def test_default_poses_stand_on_the_subcell_centres_along_the_shaft(aramis: CellConfig) -> None:
    import shared.collision.virtual_obstacles as vo

    k = arm_kinematics(aramis, "arm1")
    grid = _grid_in_front(aramis, 6, 0.05, 0.07, s=3)
    X = grid.subcell_centres().reshape(-1, 3)
    T = vo._orientations(vo._centre_components(grid), k.port, None)
    np.testing.assert_array_equal(T[:, :3, 3], X)
    np.testing.assert_array_equal(T[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (X.shape[0], 1)))
    d = X - k.port
    R = matrix_from_euler_zyx(np.arctan2(d[:, 1], d[:, 0]), -np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])), 0.0)
    np.testing.assert_allclose(T[:, :3, :3], R, atol=1e-14)


def test_the_trusted_kinematics_do_not_change_the_map(
    aramis: CellConfig, model: CellCollisionModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shared.collision.virtual_obstacles as vo
    from shared.kinematics.chain import arm_joints_from_instrument_pose_batch

    port, x, u, _ = _frame_at_port(aramis, "arm1")
    # from above the port to beyond the shaft: every kinematic reason, subcells within a wrist length of the port
    grid = SimulationGrid(port - 0.06 * x - 0.05 * u, x, u, 0.02, 30, 6, 5)
    intruder = _straight(aramis, "arm2", port + 0.1 * x)
    fast = virtual_obstacles(aramis, "arm1", grid, {"arm2": intruder}, model=model)
    monkeypatch.setattr(vo, "_arm_rows_from_rigid_poses", arm_joints_from_instrument_pose_batch)
    ref = virtual_obstacles(aramis, "arm1", grid, {"arm2": intruder}, model=model)
    assert len(set(ref.subcell_reason.ravel().tolist())) >= 4
    assert np.array_equal(fast.subcell_reason, ref.subcell_reason) and np.array_equal(fast.mask, ref.mask)
    assert fast.hit == ref.hit and fast.pairs == ref.pairs
