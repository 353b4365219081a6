"""Collision models of the arms (thesis 3.2): boxes follow the FK, names, the whole-cell check."""

from __future__ import annotations

import copy
import tomllib
from typing import Any

import numpy as np
import pytest

from shared.cell import CELLS_DIR, CellConfig, arm_kinematics, home_postures, load_cell, parse_cell
from shared.collision.models import CellCollisionModel, CollisionReport
from shared.collision.obb import CORNER_SIGNS
from shared.collision.scene import Box, Scene
from shared.errors import CollisionDetected, ConfigError, InvalidInput, NotFound
from shared.kinematics.chain import (
    flange_pose_from_arm_joints,
)
from shared.kinematics.robots import link_poses_from_joints
from shared.kinematics.transforms import transform_from

LINKS = ("base", "link1", "link2", "link3", "link4", "link5")


def _model_boxes(model: str) -> dict[str, Any]:
    with open(CELLS_DIR / "models" / f"{model}.toml", "rb") as f:
        return tomllib.load(f)["parts"]  # type: ignore[no-any-return]


def _random_postures(cell: CellConfig, rng: np.random.Generator) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {a.name: (rng.uniform(*a.robot.joint_limits.T), rng.uniform(-1.5, 1.5, size=4)) for a in cell.arms}


@pytest.fixture(scope="module")
def aramis() -> CellConfig:
    return load_cell("aramis")


@pytest.fixture(scope="module")
def model(aramis: CellConfig) -> CellCollisionModel:
    return CellCollisionModel.from_cell(aramis)


def test_names_flange_dropped_and_instrument_added(model: CellCollisionModel) -> None:
    want = [f"arm1/{p}" for p in (*LINKS, "adapter", "shaft", "wrist")]
    assert list(model.arm("arm1").part_names) == want
    assert not any(n.endswith("/link6") for n in model.names)
    assert len(model.names) == 4 * 9
    # self pairs never join neighbours in the chain
    for a, b in model.self_pairs():
        assert a.split("/")[0] == b.split("/")[0]
        pa, pb = a.split("/")[1], b.split("/")[1]
        assert {pa, pb} not in ({"link4", "link5"}, {"link5", "adapter"}, {"adapter", "shaft"}, {"shaft", "wrist"})


def test_wrist_box_grows_by_the_margin_and_covers_the_flange(aramis: CellConfig) -> None:
    data = aramis.model_dump()
    data["arms"][0]["collision"] = {"safety_margin": 0.03}
    m = CellCollisionModel.from_cell(parse_cell(data))
    boxes = _model_boxes("melfa_rv6sl")
    wrist = next(p for p in m.arm("arm1").parts if p.name == "link5")
    np.testing.assert_allclose(wrist.lo, np.array(boxes["link5"]["lo"]) - 0.03)
    np.testing.assert_allclose(wrist.hi, np.array(boxes["link5"]["hi"]) + 0.03)
    other = next(p for p in m.arm("arm2").parts if p.name == "link5")
    np.testing.assert_allclose(other.hi, np.array(boxes["link5"]["hi"]) + 0.01)  # the default margin
    # thesis 3.2: the omitted flange box lies inside the wrist box at every J6 angle, even without a margin
    k = arm_kinematics(aramis, "arm1")
    rng = np.random.default_rng(3)
    q = rng.uniform(*k.robot.joint_limits.T, size=(200, 6))
    T = link_poses_from_joints(k.robot, q)
    lo6, hi6 = np.array(boxes["link6"]["lo"]), np.array(boxes["link6"]["hi"])
    corners6 = 0.5 * (lo6 + hi6) + CORNER_SIGNS * 0.5 * (hi6 - lo6)  # (8, 3) in frame 6
    T_56 = np.linalg.inv(T[:, 5]) @ T[:, 6]
    in5 = np.einsum("nij,kj->nki", T_56[:, :3, :3], corners6) + T_56[:, None, :3, 3]
    assert np.all(in5 >= np.array(boxes["link5"]["lo"]) - 1e-12)
    assert np.all(in5 <= np.array(boxes["link5"]["hi"]) + 1e-12)


def test_boxes_follow_the_forward_kinematics(aramis: CellConfig, model: CellCollisionModel) -> None:
    rng = np.random.default_rng(7)
    k = arm_kinematics(aramis, "arm3")
    q = rng.uniform(*k.robot.joint_limits.T, size=(50, 6))
    inst = rng.uniform(-1.0, 1.0, size=(50, 3))
    obbs = model.arm_boxes("arm3", q, inst)
    assert obbs.shape == (50, 9)
    boxes = _model_boxes("melfa_rv6sl")
    T = k.T_0_R @ link_poses_from_joints(k.robot, q)  # (50, 7, 4, 4), independent FK
    for n, part in enumerate(LINKS):
        lo, hi = np.array(boxes[part]["lo"]), np.array(boxes[part]["hi"])
        if part == "link5":
            lo, hi = lo - 0.01, hi + 0.01
        local = np.array([lo, hi])[(CORNER_SIGNS > 0).astype(int), [0, 1, 2]]  # (8, 3), corner k as CORNER_SIGNS
        want = np.einsum("nij,kj->nki", T[:, n, :3, :3], local) + T[:, n, None, :3, 3]
        np.testing.assert_allclose(obbs.corners()[:, n], want, atol=1e-12)
    # the shaft box runs from the flange along z_F for the shaft length; the wrist box holds V
    F = flange_pose_from_arm_joints(k, q)
    shaft = obbs[:, 7]
    axis = shaft.R @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.abs(np.sum(axis * F[:, :3, 2], axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(shaft.centre, F[:, :3, 3] + 0.5 * k.instrument.shaft_length * F[:, :3, 2], atol=1e-12)
    np.testing.assert_allclose(np.sort(shaft.half, axis=1), [[0.004, 0.004, 0.225]] * 50, atol=1e-12)
    from shared.kinematics.chain import instrument_pose_from_arm_joints

    V = instrument_pose_from_arm_joints(k, q, inst[:, 0], inst[:, 1], inst[:, 2])[:, :3, 3]
    wrist = obbs[:, 8]
    local = np.einsum("nji,nj->ni", wrist.R, V - wrist.centre)
    assert np.all(np.abs(local) <= wrist.half + 1e-12)


def test_home_postures_of_the_aramis_cell_are_free(aramis: CellConfig, model: CellCollisionModel) -> None:
    report = model.check(home_postures(aramis))
    assert report == CollisionReport(collides=False, pairs=())
    report.raise_if_collides()  # no error


def _facing_pair() -> CellConfig:
    """Two floor MELFAs 0.9 m apart, facing each other, no instruments."""
    base = {
        "model": "melfa_rv6sl",
        "max_joint_velocity": [1.0] * 6,
        "max_joint_acceleration": [5.0] * 6,
        "controller": {"protocol": "melfa-mxt", "port": 10001},
    }
    a1 = {**base, "name": "left", "mount": {"position": [0.0, 0.0, 0.0]}}
    a2 = {**copy.deepcopy(base), "name": "right", "mount": {"position": [0.0, 0.0, 0.0], "euler_zyx_deg": [0, 180, 0]}}
    a2["controller"]["port"] = 10011  # type: ignore[index]
    cell = parse_cell({"name": "pair", "arms": [a1, a2]})
    x = cell.arms[0].T_0_R[:3, 0]
    np.testing.assert_allclose(cell.arms[1].T_0_R[:3, 0], -x, atol=1e-12)
    a2["mount"]["position"] = (0.9 * x).tolist()  # type: ignore[index]
    return parse_cell({"name": "pair", "arms": [a1, a2]})


def test_arms_driven_into_each_other_are_named() -> None:
    cell = _facing_pair()
    m = CellCollisionModel.from_cell(cell)
    # Upper arm vertical, forearm horizontal, both at one height: the wrist centre lies a1 + d4 = 0.51 m in
    # front of each base. Along that line the forearm box (z4 in [-0.30, 0.05]) spans [0.21, 0.56] m, the
    # wrist box (y5 in [-0.04, 0.085] plus the 0.01 margin) [0.46, 0.605] m; mirrored for the arm 0.9 m
    # away: [0.34, 0.69] and [0.295, 0.44] m. So the forearms meet each other and the other's wrist, the
    # wrists miss each other by 2 cm, and the elbows ([0.015, 0.215] m) are clear.
    reach = np.radians([0.0, 0.0, 90.0, 0.0, 0.0, 0.0])
    report = m.check({"left": (reach, None), "right": (reach, None)})
    assert report.collides
    assert report.pairs == (("left/link4", "right/link4"), ("left/link4", "right/link5"), ("left/link5", "right/link4"))
    assert all(a.startswith("left/") and b.startswith("right/") for a, b in report.pairs)
    with pytest.raises(CollisionDetected, match=r"left/\w+ hits right/\w+") as exc:
        report.raise_if_collides(field="setpoint")
    assert exc.value.field == "setpoint"
    assert ["left/link5", "right/link4"] in exc.value.details["pairs"]
    # turned away from each other they are free; one arm alone is never checked against the absent other
    away = reach.copy()
    away[0] = np.pi / 2
    assert not m.check({"left": (away, None), "right": (-away, None)}).collides
    assert not m.check({"left": (reach, None)}).collides
    # ignoring a pair or an arm removes it
    rest = m.check({"left": (reach, None), "right": (reach, None)}, ignore=[("right/link4", "left/link4")])
    assert rest.pairs == (("left/link4", "right/link5"), ("left/link5", "right/link4"))
    assert not m.check({"left": (reach, None), "right": (reach, None)}, ignore=["right"]).collides


def test_instrument_shaft_against_a_scene_box(aramis: CellConfig, model: CellCollisionModel) -> None:
    home = home_postures(aramis)
    k = arm_kinematics(aramis, "arm1")
    F = flange_pose_from_arm_joints(k, home["arm1"][0])
    on_shaft = F[:3, 3] + 0.2 * F[:3, 2]
    probe = Scene((Box("probe", transform_from(np.eye(3), on_shaft), np.full(3, 0.01)),))
    report = model.check(home, probe)
    assert report.pairs == (("arm1/shaft", "scene/probe"),)
    assert model.check(home, probe, backend="fcl") == report
    beside = Scene((Box("probe", transform_from(np.eye(3), on_shaft + 0.03 * F[:3, 0]), np.full(3, 0.01)),))
    assert not model.check(home, beside).collides
    assert not model.check(home, probe, ignore=["scene/probe"]).collides


def test_numpy_and_fcl_backends_report_the_same_pairs(aramis: CellConfig, model: CellCollisionModel) -> None:
    rng = np.random.default_rng(11)
    scene = Scene(
        (
            Box("table", transform_from(np.eye(3), [0.0, 0.9, 0.0]), np.array([0.6, 0.1, 1.8])),
            Box("lamp", transform_from(np.eye(3), [0.0, 1.6, 0.0]), np.array([0.3, 0.3, 0.3])),
        )
    )
    colliding = 0
    for n in range(2000):
        postures = _random_postures(aramis, rng)
        sc = scene if n % 2 else None
        a = model.check(postures, sc)
        b = model.check(postures, sc, backend="fcl")
        assert a == b, postures
        colliding += a.collides
    # the sample is not trivial either way
    assert 200 < colliding < 1900


def test_bad_postures_name_the_input(model: CellCollisionModel, aramis: CellConfig) -> None:
    home = home_postures(aramis)
    with pytest.raises(NotFound) as nf:
        model.check({"arm9": home["arm1"]})
    assert nf.value.field == "postures"
    bad = dict(home)
    bad["arm2"] = (np.full(6, np.nan), home["arm2"][1])
    with pytest.raises(InvalidInput) as exc:
        model.check(bad)
    assert exc.value.field == "postures[arm2].q"
    with pytest.raises(InvalidInput, match="instrument"):
        model.check({"arm1": (home["arm1"][0], None)})
    with pytest.raises(InvalidInput, match="backend"):
        model.check(home, backend="gpu")  # type: ignore[arg-type]
    with pytest.raises(InvalidInput, match="ignore"):
        model.check(home, ignore=["arm7"])


@pytest.mark.parametrize(
    ("collision", "field"),
    [
        ({"safety_margin": -0.01}, "arms[0].collision.safety_margin"),
        ({"links": {"link9": {"lo": [0, 0, 0], "hi": [1, 1, 1]}}}, "arms[0].collision.links.link9"),
        ({"links": {"link2": {"lo": [0, 0, 0], "hi": [1, 0, 1]}}}, "arms[0].collision.links.link2"),
        ({"shaft_diameter": 0.0}, "arms[0].collision.shaft_diameter"),
        ({"adapter_size": [0.1, -0.1, 0.1]}, "arms[0].collision.adapter_size"),
    ],
)
def test_bad_collision_tables_name_the_field(aramis: CellConfig, collision: dict[str, Any], field: str) -> None:
    data = aramis.model_dump()
    data["arms"][0]["collision"] = collision
    with pytest.raises(ConfigError) as exc:
        parse_cell(data)
    assert exc.value.field is not None and exc.value.field.startswith(field)


def test_link_override_reaches_the_model(aramis: CellConfig) -> None:
    data = aramis.model_dump()
    data["arms"][1]["collision"] = {"links": {"link2": {"lo": [-0.1, -0.1, -0.1], "hi": [0.5, 0.1, 0.1]}}}
    m = CellCollisionModel.from_cell(parse_cell(data))
    link2 = next(p for p in m.arm("arm2").parts if p.name == "link2")
    np.testing.assert_allclose(link2.hi, [0.5, 0.1, 0.1])


@pytest.mark.parametrize("name", ["endopar"])
def test_other_models_load(name: str) -> None:
    cell = load_cell(name)
    m = CellCollisionModel.from_cell(cell)
    assert {n.split("/")[0] for n in m.names} == {a.name for a in cell.arms}
    assert not m.check(home_postures(cell)).collides


def test_component_narrow_phase_equals_obb_overlap(aramis: CellConfig, model: CellCollisionModel) -> None:
    """The narrow phase on component rows (virtual obstacles) decides every pair as obb_overlap does."""
    from shared.collision.models import _box_arrays, _Chain, _fixed_box_arrays, _narrow_arrays, _Parts, _world_boxes
    from shared.collision.obb import obb_overlap

    rng = np.random.default_rng(17)
    arm = model.arms[0]
    lim = arm.robot.joint_limits
    n = 4000
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(n, 6))
    inst = rng.uniform(-1.0, 1.0, size=(n, 2))
    moving = _world_boxes(_Chain.of([arm]).frames(q[:, None], inst[:, None, 0], inst[:, None, 1]), _Parts.of([arm]))
    fixed, _ = model._cell_boxes(_random_postures(aramis, rng))
    P = len(model.names)
    for i0 in range(len(arm.parts)):
        pos = rng.integers(0, n, size=3000)
        j = rng.integers(0, P, size=pos.size)
        got = _narrow_arrays(_box_arrays(moving, i0, pos), _fixed_box_arrays(fixed, j))
        want = obb_overlap(moving.take(np.full(pos.size, i0), pos), fixed.take(j))
        assert np.array_equal(got, want)
        j0 = (i0 + 3) % len(arm.parts)
        got = _narrow_arrays(_box_arrays(moving, i0, pos), _box_arrays(moving, j0, pos))
        want = obb_overlap(moving.take(np.full(pos.size, i0), pos), moving.take(np.full(pos.size, j0), pos))
        assert np.array_equal(got, want)


def test_aabb_overlap_per_coordinate_equals_the_reduction() -> None:
    from shared.collision.models import _overlap

    rng = np.random.default_rng(5)
    lo1 = rng.uniform(-1, 1, size=(4, 3, 500))
    hi1 = lo1 + rng.uniform(0, 1, size=lo1.shape)
    lo2 = rng.uniform(-1, 1, size=(4, 3, 1))
    hi2 = lo2 + rng.uniform(0, 1, size=lo2.shape)
    hi2[0, 0, 0] = lo1[0, 0, 0]  # touching counts
    want = np.all((lo1 <= hi2) & (lo2 <= hi1), axis=1)
    assert np.array_equal(_overlap(lo1, hi1, lo2, hi2, axis=1), want)
    assert np.array_equal(_overlap(lo1, hi1, lo2, hi2, axis=-2), want)
    a, b = np.moveaxis(lo1, 1, -1), np.moveaxis(hi1, 1, -1)
    assert np.array_equal(_overlap(a, b, a[0, 0], b[0, 0]), np.all((a <= b[0, 0]) & (a[0, 0] <= b), axis=-1))
