"""The world model: tissue contact, friction, gauge readings and the suture thread, against hand-derived physics.

Instrument tips are placed by the arm's inverse kinematics: a straight instrument (wrist and
yaw zero) from the port through the chosen tip point, whose forward chain puts the tip back
there (checked below), so the expected forces follow from the chosen points alone.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from services.device_sim.world import FINGER_RADIUS, FRICTION_SPEED, JAW_CLOSED, World
from shared.cell import CellConfig, arm_kinematics, home_postures, load_cell, parse_cell
from shared.errors import ConfigError, InvalidInput
from shared.kinematics.chain import (
    arm_joints_from_instrument_pose,
    flange_pose_from_arm_joints,
    instrument_pose_from_arm_joints,
)
from shared.kinematics.forces import basis_force_from_gauge
from shared.kinematics.robots import joints_from_pose
from shared.kinematics.transforms import transform_from
from shared.kinematics.trocar import tip_point_from_pose

K = 300.0  # default tissue stiffness, N/m
C = 3.0  # default tissue damping, N s/m
MU = 0.3  # default friction coefficient
SURFACE_Y = 0.90  # default tissue plane y = 0.90, normal +y
OPEN = 0.6  # rad, an open jaw
UP = np.array([0.0, 1.0, 0.0])


def _cell(world: dict[str, Any] | None = None, gauge_mount_angle: float | None = None) -> CellConfig:
    data = load_cell("aramis").model_dump()
    if world is not None:
        data["world"] = world
    if gauge_mount_angle is not None:
        data["arms"][0]["instrument"]["force_sensor"]["gauge_mount_angle"] = gauge_mount_angle
    return parse_cell(data)


ARAMIS = _cell()


def _joints(
    cell: CellConfig, arm: str, tip: Any, *, jaw: float = 0.0, roll: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(q, instrument joints) of a straight instrument from the port through ``tip``."""
    k = arm_kinematics(cell, arm)
    p = np.asarray(tip, dtype=np.float64)
    x = (p - k.port) / np.linalg.norm(p - k.port)
    y = np.cross([0.0, 0.0, 1.0], x)
    y /= np.linalg.norm(y)
    T_0_V = transform_from(np.stack([x, y, np.cross(x, y)], axis=1), p - k.instrument.jaw_length * x)
    sol = arm_joints_from_instrument_pose(k, T_0_V)
    inst = sol.instrument_joints.copy()
    inst[3] = jaw
    if roll is not None:
        inst[0] = roll  # a straight instrument's tip lies on the shaft axis: the roll does not move it
    return sol.q, inst


class _Driver:
    """Feeds one or two arms' tip targets into a world at a chosen time."""

    def __init__(self, cell: CellConfig = ARAMIS) -> None:
        self.cell = cell
        self.world = World(cell)

    def at(self, t: float, **tips: Any) -> None:
        aj, ij = {}, {}
        for arm, spec in tips.items():
            tip, jaw = spec if isinstance(spec, tuple) and len(spec) == 2 and np.ndim(spec[0]) == 1 else (spec, 0.0)
            aj[arm], ij[arm] = _joints(self.cell, arm, tip, jaw=jaw)
        self.world.update(t, aj, ij)


def test_forward_chain_puts_the_tip_where_the_ik_was_asked() -> None:
    target = np.array([0.05, 0.91, 0.04])
    q, inst = _joints(ARAMIS, "arm1", target)
    k = arm_kinematics(ARAMIS, "arm1")
    T = instrument_pose_from_arm_joints(k, q, inst[0], inst[1], inst[2])
    assert np.allclose(tip_point_from_pose(T, k.instrument), target, atol=1e-9)
    w = World(ARAMIS)
    w.update(0.0, {"arm1": q}, {"arm1": inst})
    assert np.allclose(w.state()["arms"]["arm1"]["tip"], target, atol=1e-9)


# ------------------------------------------------------------------ tissue


def test_tip_above_the_tissue_feels_nothing() -> None:
    d = _Driver()
    d.at(0.0, arm1=[0.05, SURFACE_Y + 0.01, 0.04])
    d.at(0.01, arm1=[0.05, SURFACE_Y + 0.005, 0.04])
    assert np.array_equal(d.world.forces()["arm1"], np.zeros(3))
    assert d.world.state()["arms"]["arm1"]["contact"] is False


def test_pressed_tip_feels_spring_force_along_the_normal() -> None:
    depth = 0.004
    d = _Driver()
    d.at(0.0, arm1=[0.05, SURFACE_Y - depth, 0.04])
    f = d.world.forces()["arm1"]
    assert np.allclose(f, K * depth * UP, atol=1e-9)  # 1.2 N straight up
    s = d.world.state()["arms"]["arm1"]
    assert s["contact"] is True and s["depth"] == pytest.approx(depth)


def test_tilted_tissue_pushes_along_its_own_normal() -> None:
    a = math.radians(20.0)
    n = np.array([0.0, math.cos(a), math.sin(a)])
    point = np.array([0.05, 0.90, 0.04])
    cell = _cell({"tissue": {"point": list(point), "normal": list(2.0 * n), "stiffness": 500.0}, "thread": None})
    d = _Driver(cell)
    d.at(0.0, arm1=point - 0.003 * n)
    assert np.allclose(d.world.forces()["arm1"], 500.0 * 0.003 * n, atol=1e-9)


@pytest.mark.parametrize(
    ("d0", "d1", "dt", "expected"),
    [
        (0.003, 0.004, 0.01, K * 0.004 + C * 0.1),  # going in at 0.1 m/s: the damper adds
        (0.004, 0.003, 0.01, K * 0.003 - C * 0.1),  # coming out at 0.1 m/s: it subtracts
        (0.004, 0.001, 0.001, 0.0),  # coming out at 3 m/s: 0.3 N - 9 N, but tissue never pulls
    ],
)
def test_damping_acts_on_the_depth_rate(d0: float, d1: float, dt: float, expected: float) -> None:
    d = _Driver()
    d.at(0.0, arm1=[0.05, SURFACE_Y - d0, 0.04])
    d.at(dt, arm1=[0.05, SURFACE_Y - d1, 0.04])
    assert np.allclose(d.world.forces()["arm1"], expected * UP, atol=1e-6)


def test_friction_opposes_sliding_and_is_bounded_by_coulomb() -> None:
    depth, dt = 0.004, 0.01
    normal = K * depth
    for speed in (0.05, 0.5 * FRICTION_SPEED, 0.1 * FRICTION_SPEED):
        d = _Driver()
        d.at(0.0, arm1=[0.05, SURFACE_Y - depth, 0.04])
        d.at(dt, arm1=[0.05 + speed * dt, SURFACE_Y - depth, 0.04])  # sliding along +x at constant depth
        f = d.world.forces()["arm1"]
        assert f[1] == pytest.approx(normal, abs=1e-6)  # no normal motion: no damping
        assert f[0] < 0.0  # against the motion
        assert abs(f[0]) <= MU * normal
        assert f[2] == pytest.approx(0.0, abs=1e-9)
        if speed > 10 * FRICTION_SPEED:
            assert abs(f[0]) > 0.99 * MU * normal
        if speed < FRICTION_SPEED:
            # regularised: the force fades continuously to zero with the speed, no jump to mu N
            assert abs(f[0]) < (speed / FRICTION_SPEED) * MU * normal


def test_friction_opposes_any_tangential_direction() -> None:
    depth, dt = 0.002, 0.01
    d = _Driver()
    d.at(0.0, arm1=[0.05, SURFACE_Y - depth, 0.04])
    step = np.array([-0.3e-3, 0.0, 0.4e-3])  # 0.05 m/s along (-0.6, 0, 0.8)
    d.at(dt, arm1=np.array([0.05, SURFACE_Y - depth, 0.04]) + step)
    f = d.world.forces()["arm1"]
    tangential = f - f[1] * UP
    assert np.allclose(tangential / np.linalg.norm(tangential), -step / np.linalg.norm(step), atol=1e-6)


# ------------------------------------------------------------------ gauges


def _sliding_contact(cell: CellConfig, roll: float) -> tuple[World, np.ndarray, np.ndarray]:
    """arm1 pressed 4 mm in and sliding along +z: a force with both lateral and axial parts."""
    w = World(cell)
    q0, i0 = _joints(cell, "arm1", [0.05, SURFACE_Y - 0.004, 0.04], roll=roll)
    q1, i1 = _joints(cell, "arm1", [0.05, SURFACE_Y - 0.004, 0.0405], roll=roll)
    w.update(0.0, {"arm1": q0}, {"arm1": i0})
    w.update(0.01, {"arm1": q1}, {"arm1": i1})
    T_0_F = flange_pose_from_arm_joints(arm_kinematics(cell, "arm1"), q1)
    return w, w.forces()["arm1"], T_0_F


def test_gauges_at_zero_roll_read_the_flange_lateral_components() -> None:
    w, f, T_0_F = _sliding_contact(ARAMIS, roll=0.0)
    f_F = T_0_F[:3, :3].T @ f
    assert abs(f_F[0]) > 0.05 and abs(f_F[1]) > 0.05  # a real lateral force, not a trivial zero
    assert np.allclose(w.gauge_forces()["arm1"], f_F[:2], atol=1e-12)


def test_gauges_turn_with_the_roll_and_mount_angle_and_map_back() -> None:
    mount, roll = 0.3, 0.7
    cell = _cell(gauge_mount_angle=mount)
    w, f, T_0_F = _sliding_contact(cell, roll=roll)
    f_F = T_0_F[:3, :3].T @ f
    a = mount + roll  # the gauge frame is turned by a about z_F: components turn by -a
    expected = [math.cos(a) * f_F[0] + math.sin(a) * f_F[1], -math.sin(a) * f_F[0] + math.cos(a) * f_F[1]]
    g = w.gauge_forces()["arm1"]
    assert np.allclose(g, expected, atol=1e-12)
    z_F = T_0_F[:3, 2]
    lateral = f - (f @ z_F) * z_F
    assert np.allclose(basis_force_from_gauge(g, T_0_F, shaft_roll=roll, gauge_mount_angle=mount), lateral, atol=1e-12)


def test_gauges_only_for_arms_with_a_force_sensor() -> None:
    w = World(ARAMIS)
    assert set(w.gauge_forces()) == {"arm1", "arm2", "arm3"}  # the endoscope arm has none
    assert set(w.forces()) == {"arm1", "arm2", "arm3", "arm4"}


# ------------------------------------------------------------------ thread

FREE_END = np.array([0.02, 0.90, 0.0])  # default rest position
ANCHOR = np.array([0.0, 0.90, 0.0])


def _state(w: World) -> dict[str, Any]:
    s = w.state()
    json.dumps(s)  # JSON-able throughout
    return s


def test_closing_within_the_capture_radius_grasps_the_free_end() -> None:
    d = _Driver()
    near = FREE_END + 0.002 * UP  # 2 mm < 4 mm capture radius
    d.at(0.0, arm1=(near, OPEN))
    assert _state(d.world)["thread"]["holders"]["free"] is None  # open: not yet
    d.at(0.01, arm1=(near, 0.0))
    s = _state(d.world)
    assert s["thread"]["holders"]["free"] == "arm1"
    assert s["arms"]["arm1"]["holding"] == "free" and s["arms"]["arm1"]["gripper"] == "closed"
    lifted = np.array([0.05, 0.91, 0.04])
    d.at(0.02, arm1=(lifted, 0.0))
    assert np.allclose(_state(d.world)["thread"]["ends"]["free"], lifted, atol=1e-9)  # the end follows the tip


def test_closing_outside_the_capture_radius_does_not_grasp() -> None:
    d = _Driver()
    far = FREE_END + 0.006 * UP  # 6 mm > 4 mm
    d.at(0.0, arm1=(far, OPEN))
    d.at(0.01, arm1=(far, 0.0))
    s = _state(d.world)
    assert s["thread"]["holders"] == {"anchor": None, "free": None}
    assert np.allclose(s["thread"]["ends"]["free"], FREE_END)


def test_a_gripper_that_is_already_closed_does_not_grasp() -> None:
    d = _Driver()
    d.at(0.0, arm1=(FREE_END + 0.01 * UP, 0.0))
    d.at(0.01, arm1=(FREE_END + 0.002 * UP, 0.0))
    d.at(0.02, arm1=(FREE_END + 0.002 * UP, 0.5 * JAW_CLOSED))  # closing further, still closed
    assert _state(d.world)["thread"]["holders"]["free"] is None


def test_taut_thread_pulls_the_holder_towards_the_anchor() -> None:
    anchor = np.array([-0.10, 0.90, 0.0])
    length, stiffness = 0.13, 400.0
    cell = _cell({"thread": {"anchor": list(anchor), "free_end": list(FREE_END), "length": length}})
    d = _Driver(cell)
    grasp = FREE_END + 0.002 * UP
    d.at(0.0, arm1=(grasp, OPEN))
    d.at(0.01, arm1=(grasp, 0.0))
    assert np.allclose(d.world.forces()["arm1"], 0.0)  # 0.12 m of 0.13 m: slack
    pull = np.array([0.05, 0.91, 0.04])
    d.at(0.02, arm1=(pull, 0.0))
    r = anchor - pull
    dist = np.linalg.norm(r)  # 0.1556 m
    expected = stiffness * (dist - length) * r / dist  # 10.2 N towards the anchor
    assert np.allclose(d.world.forces()["arm1"], expected, atol=1e-6)
    s = _state(d.world)
    assert s["thread"]["taut"] is True
    assert s["thread"]["tension"] == pytest.approx(stiffness * (dist - length), abs=1e-6)


def test_thread_held_at_both_ends_pulls_the_grippers_together() -> None:
    length, stiffness = 0.05, 400.0
    cell = _cell({"thread": {"length": length}})
    d = _Driver(cell)
    a_grip, f_grip = ANCHOR + 0.002 * UP, FREE_END + 0.002 * UP
    d.at(0.0, arm1=(f_grip, OPEN), arm2=(a_grip, OPEN))
    d.at(0.01, arm1=(f_grip, 0.0), arm2=(a_grip, 0.0))
    assert _state(d.world)["thread"]["holders"] == {"anchor": "arm2", "free": "arm1"}
    p1 = np.array([0.05, 0.91, 0.04])
    d.at(0.02, arm1=(p1, 0.0), arm2=(a_grip, 0.0))
    r = a_grip - p1
    dist = np.linalg.norm(r)
    pull = stiffness * (dist - length) * r / dist
    f = d.world.forces()
    assert np.allclose(f["arm1"], pull, atol=1e-6)
    assert np.allclose(f["arm2"], -pull, atol=1e-6)


def test_release_leaves_the_end_on_the_tissue_below_the_tip() -> None:
    d = _Driver()
    grasp, lifted = FREE_END + 0.002 * UP, np.array([0.05, 0.91, 0.04])
    d.at(0.0, arm1=(grasp, OPEN))
    d.at(0.01, arm1=(grasp, 0.0))
    d.at(0.02, arm1=(lifted, 0.0))
    d.at(0.03, arm1=(lifted, OPEN))
    s = _state(d.world)
    below = np.array([0.05, SURFACE_Y, 0.04])
    assert s["thread"]["holders"]["free"] is None and s["arms"]["arm1"]["holding"] is None
    assert np.allclose(s["thread"]["ends"]["free"], below, atol=1e-9)
    d.at(0.04, arm1=(grasp, OPEN))  # the open gripper moves away: the end stays
    assert np.allclose(_state(d.world)["thread"]["ends"]["free"], below, atol=1e-9)
    assert np.allclose(d.world.forces()["arm1"], 0.0)


def test_release_of_a_stretched_thread_lets_it_recoil_to_its_length() -> None:
    anchor = np.array([-0.10, 0.90, 0.0])
    length = 0.13
    cell = _cell({"thread": {"anchor": list(anchor), "free_end": list(FREE_END), "length": length}})
    d = _Driver(cell)
    grasp, pull = FREE_END + 0.002 * UP, np.array([0.05, 0.91, 0.04])
    d.at(0.0, arm1=(grasp, OPEN))
    d.at(0.01, arm1=(grasp, 0.0))
    d.at(0.02, arm1=(pull, 0.0))
    d.at(0.03, arm1=(pull, OPEN))
    below = np.array([0.05, SURFACE_Y, 0.04])  # 0.155 m from the anchor, longer than the thread
    expected = anchor + length * (below - anchor) / np.linalg.norm(below - anchor)
    s = _state(d.world)
    assert np.allclose(s["thread"]["ends"]["free"], expected, atol=1e-9)
    assert s["thread"]["tension"] == pytest.approx(0.0, abs=1e-6)


def test_handover_passes_the_end_to_the_closing_gripper() -> None:
    d = _Driver()
    grasp = FREE_END + 0.002 * UP
    other = FREE_END + 0.004 * UP  # 2 mm from arm1's tip
    d.at(0.0, arm1=(grasp, OPEN), arm2=(other, OPEN))
    d.at(0.01, arm1=(grasp, 0.0), arm2=(other, OPEN))
    d.at(0.02, arm1=(grasp, 0.0), arm2=(other, 0.0))
    s = _state(d.world)
    assert s["thread"]["holders"]["free"] == "arm2"
    assert s["arms"]["arm1"]["holding"] is None and s["arms"]["arm1"]["gripper"] == "closed"


# ------------------------------------------------------------------ inputs and state


def test_no_tissue_and_no_thread() -> None:
    d = _Driver(_cell({"tissue": None, "thread": None}))
    d.at(0.0, arm1=[0.05, SURFACE_Y - 0.004, 0.04])
    assert np.allclose(d.world.forces()["arm1"], 0.0)
    s = _state(d.world)
    assert s["thread"] is None and s["tissue"] is None


def test_state_before_any_update_and_the_endoscope() -> None:
    s = _state(World(ARAMIS))
    assert s["t"] is None
    assert s["arms"]["arm1"]["posed"] is False and s["arms"]["arm1"]["tip"] is None
    assert s["arms"]["arm4"]["gripper"] is None  # a rigid endoscope grasps nothing
    assert np.allclose(s["thread"]["ends"]["anchor"], ANCHOR) and np.allclose(s["thread"]["ends"]["free"], FREE_END)


def test_bad_input_is_refused() -> None:
    w = World(ARAMIS)
    q, inst = _joints(ARAMIS, "arm1", [0.05, 0.91, 0.04])
    with pytest.raises(InvalidInput) as exc:
        w.update(0.0, {"nope": q}, {})
    assert exc.value.field == "arm_joints"
    with pytest.raises(InvalidInput):
        w.update(0.0, {"arm1": q[:5]}, {"arm1": inst})
    with pytest.raises(InvalidInput):
        w.update(0.0, {"arm1": q}, {"arm1": [0.0, 0.0, math.nan, 0.0]})
    w.update(1.0, {"arm1": q}, {"arm1": inst})
    with pytest.raises(InvalidInput) as exc:
        w.update(0.5, {"arm1": q}, {"arm1": inst})
    assert exc.value.field == "t"


def test_per_arm_accessors_match_the_dicts() -> None:
    w, f, _ = _sliding_contact(ARAMIS, roll=0.4)
    assert np.array_equal(w.force("arm1"), f)
    assert np.array_equal(w.gauge_force("arm1"), w.gauge_forces()["arm1"])
    with pytest.raises(InvalidInput):
        w.gauge_force("arm4")  # the endoscope carries no gauges
    with pytest.raises(InvalidInput):
        w.force("nope")


def test_an_endoscope_without_drives_is_posed_by_its_arm_joints_alone() -> None:
    q, _ = home_postures(ARAMIS)["arm4"]
    w = World(ARAMIS)
    w.update(0.0, {"arm4": q}, {})
    k = arm_kinematics(ARAMIS, "arm4")
    T = instrument_pose_from_arm_joints(k, q, 0.0, 0.0, 0.0)
    assert np.allclose(w.state()["arms"]["arm4"]["tip"], tip_point_from_pose(T, k.instrument), atol=1e-12)


# ------------------------------------------------------------------ port (body wall)

PORT_K = 1000.0  # the cell file's default world.port_stiffness, N/m


def _flange_joints(arm: str, *, lateral: float = 0.0, back: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Joints of ``arm``'s home flange pose moved ``lateral`` m across the shaft (along a unit vector ``u``
    perpendicular to it) and ``back`` m out along it; and ``u``. The shaft axis then passes ``lateral`` m
    from the port, whatever the robot's IK, since the home shaft goes through the port point."""
    k = arm_kinematics(ARAMIS, arm)
    q0 = home_postures(ARAMIS)[arm][0]
    T = flange_pose_from_arm_joints(k, q0)
    z = T[:3, 2]
    u = np.cross(z, UP)
    u /= np.linalg.norm(u)
    T = T.copy()
    T[:3, 3] += lateral * u - back * z
    q = joints_from_pose(k.robot, k.T_R_0 @ T, q_ref=q0)
    return q, u


def test_a_shaft_through_its_port_feels_no_wall() -> None:
    q, inst = home_postures(ARAMIS)["arm3"]
    w = World(ARAMIS)
    w.update(0.0, {"arm3": q}, {"arm3": inst})
    assert w.port_inserted("arm3")
    assert w.port_distance("arm3") < 1e-12
    assert np.allclose(w.port_force("arm3"), 0.0, atol=1e-9)


@pytest.mark.parametrize("lateral", [0.001, 0.004, 0.03])
def test_a_shaft_off_its_port_is_pushed_back_by_the_wall(lateral: float) -> None:
    q, u = _flange_joints("arm3", lateral=lateral)
    w = World(ARAMIS)
    w.update(0.0, {"arm3": q}, {"arm3": np.zeros(4)})
    assert w.port_inserted("arm3")
    assert w.port_distance("arm3") == pytest.approx(lateral, abs=1e-9)
    # the wall pushes the shaft back towards the port: against the offset, k times its length
    assert np.allclose(w.port_force("arm3"), -PORT_K * lateral * u, atol=1e-6)
    assert np.allclose(w.force("arm3"), 0.0)  # proximal of the gauges: not in the tip force
    port = _state(w)["arms"]["arm3"]["port"]
    assert port["inserted"] and port["distance"] == pytest.approx(lateral, abs=1e-9)


def test_a_tip_above_its_port_is_out_of_the_wall() -> None:
    cfg = ARAMIS.arm("arm3").instrument
    assert cfg is not None
    # home: V 7 cm past the port; the tip (jaw) another jaw_length: back by more than that, the tip is above it
    q, _ = _flange_joints("arm3", lateral=0.01, back=0.07 + cfg.jaw_length + 0.01)
    w = World(ARAMIS)
    w.update(0.0, {"arm3": q}, {"arm3": np.zeros(4)})
    assert not w.port_inserted("arm3")
    assert w.port_distance("arm3") == pytest.approx(0.01, abs=1e-9)
    assert np.allclose(w.port_force("arm3"), 0.0)
    assert w.port_max_distance("arm3") == 0.0  # out of the wall: not a distance the wall saw


def test_the_largest_port_distance_is_kept_until_reset() -> None:
    w = World(ARAMIS)
    for t, lateral in enumerate((0.001, 0.005, 0.002)):
        q, _ = _flange_joints("arm1", lateral=lateral)
        w.update(float(t), {"arm1": q}, {"arm1": np.zeros(4)})
    assert w.port_max_distance("arm1") == pytest.approx(0.005, abs=1e-9)
    assert w.port_distance("arm1") == pytest.approx(0.002, abs=1e-9)
    w.reset_port_max("arm1")
    assert w.port_max_distance("arm1") == pytest.approx(0.002, abs=1e-9)
    q, _ = _flange_joints("arm1", lateral=0.0015)
    w.update(3.0, {"arm1": q}, {"arm1": np.zeros(4)})
    assert w.port_max_distance("arm1") == pytest.approx(0.002, abs=1e-9)
    with pytest.raises(InvalidInput):
        w.reset_port_max("nope")


def test_the_port_stiffness_comes_from_the_cell_file() -> None:
    cell = _cell({"port_stiffness": 250.0})
    q, u = _flange_joints("arm3", lateral=0.004)
    w = World(cell)
    w.update(0.0, {"arm3": q}, {"arm3": np.zeros(4)})
    assert np.allclose(w.port_force("arm3"), -250.0 * 0.004 * u, atol=1e-6)


# -- the thread as a rope (ThreadConfig.model = "rope": services.device_sim.suture) ---------------------------------


def _rope_cell(**thread: Any) -> CellConfig:
    return _cell({"thread": {"model": "rope", "tension_resolution": 0.05, **thread}})


def _move(d: _Driver, t0: float, steps: int, dt: float = 0.005, **paths: Any) -> float:
    """Each arm's tip (and jaw) from a function of the fraction 0..1 through ``steps`` updates; the end time."""
    t = t0
    for k in range(1, steps + 1):
        t = t0 + k * dt
        d.at(t, **{arm: path(k / steps) for arm, path in paths.items()})
    return t


def test_a_rope_lies_on_the_tissue_from_its_stitch_and_is_grasped_where_the_jaw_closes() -> None:
    d = _Driver(_rope_cell())
    rope = d.world.rope
    assert rope is not None
    assert rope.length == pytest.approx(0.12, rel=1e-9)
    np.testing.assert_allclose(rope.x[0], ANCHOR + rope.params.radius * UP, atol=1e-12)  # the stitch
    np.testing.assert_allclose(rope.x[-1], FREE_END + rope.params.radius * UP, atol=1e-12)
    middle = rope.x[60].copy()  # the U's far side, 50 mm from the ends' line
    grasp = middle + 0.002 * UP
    d.at(0.0, arm2=(grasp, OPEN))
    d.at(0.01, arm2=(grasp, 0.0))
    s = _state(d.world)
    assert s["arms"]["arm2"]["holding"] == "thread" and s["thread"]["held"] == {"arm2": 60}
    assert s["thread"]["model"] == "rope" and len(s["thread"]["points"]) == len(rope.x)
    lifted = middle + 0.03 * UP
    _move(d, 0.01, 20, arm2=lambda f: (grasp + f * (lifted - grasp), 0.0))
    np.testing.assert_allclose(rope.x[60], lifted, atol=1e-9)  # it follows the jaw
    np.testing.assert_allclose(rope.x[0], ANCHOR + rope.params.radius * UP, atol=1e-12)  # the stitch holds
    # slack: what it pulls is the solver's residual and the thread's weight (2 mg), under 10 mN
    assert rope.pull_tension() < 0.01 and np.linalg.norm(d.world.forces()["arm2"]) < 0.01


def test_a_rope_pulled_taut_from_its_stitch_pulls_the_jaw_back_and_breaks_at_its_strength() -> None:
    # The stitch 50 mm ahead of the free end, away from arm1's port: the thread leaves the jaw the way it
    # points, clear of the instrument (a thread bent round the wrist would be longer than the straight line).
    ahead = FREE_END - arm_kinematics(ARAMIS, "arm1").port
    ahead -= (ahead @ UP) * UP
    ahead /= np.linalg.norm(ahead)
    anchor = FREE_END + 0.05 * ahead
    d = _Driver(_rope_cell(length=0.05, anchor=list(anchor), free_end=list(FREE_END), breaking_force=3.0))
    rope = d.world.rope
    assert rope is not None
    stitch = rope.x[0].copy()
    grasp = FREE_END + 0.002 * UP
    d.at(0.0, arm1=(grasp, OPEN))
    d.at(0.01, arm1=(grasp, 0.0))
    assert _state(d.world)["arms"]["arm1"]["holding"] == "free"
    # straight from the stitch, then 1 mm longer than the thread (2 %: EA 100 N * 0.02 = 2 N)
    u = (grasp - stitch) / np.linalg.norm(grasp - stitch)
    taut = stitch + 0.051 * u
    t = _move(d, 0.01, 60, arm1=lambda f: (grasp + f * (taut - grasp), 0.0))
    t = _move(d, t, 20, arm1=lambda f: (taut, 0.0))
    expected = rope.params.axial_stiffness * (np.linalg.norm(taut - stitch) - rope.length) / rope.length
    s = _state(d.world)
    assert s["thread"]["tension"] == pytest.approx(expected, rel=0.05) and s["thread"]["taut"] is True
    f = d.world.forces()["arm1"]
    assert np.linalg.norm(f) == pytest.approx(expected, rel=0.05)
    assert float(f @ -u) / np.linalg.norm(f) > math.cos(math.radians(3))  # towards the stitch
    # on to 2 mm longer: 4 N against a 3 N strength
    far = stitch + 0.052 * u
    _move(d, t, 40, arm1=lambda f: (taut + f * (far - taut), 0.0))
    s = _state(d.world)
    assert s["thread"]["broken"] is True
    assert float(np.abs(rope.strain[rope.alive]).max()) < 1e-2  # the pieces relaxed (4 % strain before)
    assert np.allclose(d.world.forces()["arm1"], 0.0, atol=1e-9)


def test_a_closed_jaw_pressed_onto_the_rope_pushes_it_aside_and_an_open_one_lets_go() -> None:
    d = _Driver(_rope_cell())
    rope = d.world.rope
    assert rope is not None
    spot = rope.x[30].copy()  # on the U's first leg
    above = spot + 0.02 * UP
    down = spot + 0.0005 * UP
    t = _move(d, 0.0, 40, arm1=lambda f: (above + f * (down - above), 0.0))  # closed from the start: no grasp
    assert _state(d.world)["arms"]["arm1"]["holding"] is None
    arm = d.world._arms["arm1"]
    V, tip = arm.T_0_V[:3, 3], arm.tip
    axis = (tip - V) / np.linalg.norm(tip - V)
    rel = rope.x - V
    along = np.clip(rel @ axis, 0.0, np.linalg.norm(tip - V))
    dist = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    assert dist.min() > arm.shaft_radius + rope.params.radius - 1e-4  # out of the jaw, however it was pressed
    assert np.linalg.norm(rope.x[30] - spot) > 2e-3  # pushed aside
    # the jaw opens above the rope, closes on it, lifts it and opens again: the rope falls back to the tissue
    t = _move(d, t, 40, arm1=lambda f: (down + f * (above - down), 0.0))  # up again, away from it
    grip = rope.x[45] + 0.002 * UP
    t = _move(d, t, 40, arm1=lambda f: (above + f * (grip + 0.02 * UP - above), 0.0))
    t = _move(d, t, 20, arm1=lambda f: (grip + 0.02 * UP * (1 - f), OPEN))
    d.at(t + 0.005, arm1=(grip, 0.0))
    held = d.world.state()["thread"]["held"]
    assert set(held) == {"arm1"} and abs(held["arm1"] - 45) <= 1  # where the jaw closed (the rope settles)
    i = held["arm1"]
    t = _move(d, t + 0.005, 20, arm1=lambda f: (grip + 0.02 * f * UP, 0.0))
    d.at(t + 0.005, arm1=(grip + 0.02 * UP, OPEN))
    assert d.world.state()["thread"]["held"] == {}
    _move(d, t + 0.005, 100, dt=0.01, arm1=lambda f: (grip + 0.02 * UP, OPEN))
    # fell back from 22 mm onto the tissue, or onto a strand lying on it (the press laid them side by side)
    assert float(rope.x[i] @ UP) < SURFACE_Y + 4 * rope.params.radius


def test_an_open_jaws_finger_pressed_onto_the_rope_pushes_it_aside() -> None:
    """An open jaw is two fingers to the rope (not empty space): the middle of one finger lowered onto the thread
    leaves it outside that finger."""
    d = _Driver(_rope_cell())
    rope = d.world.rope
    assert rope is not None
    spot = rope.x[30].copy()
    d.at(0.0, arm1=(spot + 0.02 * UP, OPEN))
    arm = d.world._arms["arm1"]
    middle = 0.5 * (arm.T_0_V[:3, 3] + arm.jaw_tips[0])  # the finger's middle, relative to the tip below
    reach = middle - arm.tip
    above, down = spot + 0.02 * UP - reach, spot - reach  # the finger's middle onto the thread
    _move(d, 0.0, 40, arm1=lambda f: (above + f * (down - above), OPEN))
    V, end = arm.T_0_V[:3, 3], arm.jaw_tips[0]
    axis = (end - V) / np.linalg.norm(end - V)
    rel = rope.x - V
    along = np.clip(rel @ axis, 0.0, np.linalg.norm(end - V))
    dist = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    assert dist.min() > FINGER_RADIUS + rope.params.radius - 1e-4  # outside the finger
    assert np.linalg.norm(rope.x[30] - spot) > 0.5e-3  # pushed aside
    assert _state(d.world)["arms"]["arm1"]["holding"] is None  # an open jaw holds nothing


def test_a_rope_thicker_than_its_segments_is_refused_in_the_cell_file() -> None:
    with pytest.raises(ConfigError) as e:
        _rope_cell(radius=0.6e-3)
    assert "radius" in str(e.value)


def test_a_rope_with_the_needles_strand_runs_from_the_needle_through_the_stitch_to_the_free_end() -> None:
    needle = np.array([-0.03, 0.92, 0.0])
    d = _Driver(_rope_cell(needle_end=list(needle), needle_length=0.06))
    rope = d.world.rope
    assert rope is not None
    r = rope.params.radius
    a, b = d.world.stitch
    np.testing.assert_allclose(rope.x[0], needle + r * UP, atol=1e-12)
    np.testing.assert_allclose(rope.x[-1], FREE_END + r * UP, atol=1e-12)
    # out of the tissue 2.5 mm either side of the anchor, 2 mm under it between, all of that held
    np.testing.assert_allclose(rope.x[a], ANCHOR + np.array([-2.5e-3, r, 0.0]), atol=6e-4)
    np.testing.assert_allclose(rope.x[b], ANCHOR + np.array([2.5e-3, r, 0.0]), atol=6e-4)
    assert float(rope.x[a : b + 1, 1].min()) == pytest.approx(SURFACE_Y - 2e-3, abs=1e-4)
    assert np.all(rope.w[a : b + 1] == 0.0) and np.all(rope.w[:a] > 0.0) and np.all(rope.w[b + 1 :] > 0.0)
    assert float(rope.rest[:a].sum()) == pytest.approx(0.06, abs=1e-3)  # the needle's strand, along the thread
    # a jaw closing at the needle holds it; one closing over the stitch takes the thread beside it, never the
    # stitch the tissue holds
    at_needle = rope.x[0].copy()  # where a gripper holds the needle
    d.at(0.0, arm1=(at_needle, OPEN), arm2=(ANCHOR + 0.001 * UP, OPEN))
    d.at(0.01, arm1=(at_needle, 0.0), arm2=(ANCHOR + 0.001 * UP, 0.0))
    s = _state(d.world)
    assert s["arms"]["arm1"]["holding"] == "needle" and s["thread"]["needle"]["holder"] == "arm1"
    assert s["thread"]["held"]["arm1"] == 0 and s["thread"]["stitch"] == [a, b]
    assert "arm2" in s["thread"]["held"] and not a <= s["thread"]["held"]["arm2"] <= b


def test_a_handover_of_the_rope_leaves_it_whole_and_a_grasp_near_the_end_holds_the_end() -> None:
    """The jaw that handed the thread over stays closed and empty at the particle the other one now holds: it must
    not push that particle's neighbours a jaw's radius away."""
    d = _Driver(_rope_cell())
    rope = d.world.rope
    assert rope is not None
    near_end = rope.x[-3] + 0.001 * UP  # 2 mm from the free end: the nearest particle is not the last
    d.at(0.0, arm1=(near_end, OPEN))
    d.at(0.01, arm1=(near_end, 0.0))
    s = _state(d.world)
    assert s["thread"]["held"]["arm1"] == len(rope.x) - 3
    assert s["arms"]["arm1"]["holding"] == "free" and s["thread"]["holders"]["free"] == "arm1"
    # arm2 closes on the same particle: it takes it over; arm1 stays closed, empty, where it was
    d.at(0.02, arm1=(near_end, 0.0), arm2=(near_end, OPEN))
    d.at(0.03, arm1=(near_end, 0.0), arm2=(near_end, 0.0))
    assert _state(d.world)["thread"]["held"] == {"arm2": len(rope.x) - 3}
    _move(d, 0.03, 40, arm1=lambda f: (near_end, 0.0), arm2=lambda f: (near_end, 0.0))
    assert not rope.broken
    # no segment pushed out of the old jaw (which stretched the held particle's neighbours 300 %); what is left
    # is the end beyond the grasp, bent against the tissue (8 %, outside every span: it pulls on nothing)
    assert float(np.abs(rope.strain).max()) < 0.15
    assert rope.pull_tension() < 0.5  # what a resting rope reads here; several newtons with the old jaw pushing
