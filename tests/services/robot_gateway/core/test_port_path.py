"""move_cp about the port on the ARAMIS cell's real kinematics: the path the ticks will write keeps the port.

Judged as the ticks judge it: every 3 ms sample and the segments between them by PortGuard.check_path,
every sample by the SetpointGuard from rest into the hold, the end by the forward chain against the target
pose. Targets are built as the gateway tests build them (the straight home instrument turned about a
basis axis through the port); the joint move they are compared with is the gateway's JointMove.
"""

from __future__ import annotations

import re
from collections.abc import Generator

import numpy as np
import pytest

from services.robot_gateway.core import port_path as port_path_module
from services.robot_gateway.core.motion import JointMove, StopProfile
from services.robot_gateway.core.path_profile import tick_times
from services.robot_gateway.core.port_path import PortPath, plan_port_path, port_path_steps
from shared.cell import arm_kinematics, home_postures, load_cell
from shared.errors import JointLimitViolation, PlanningError, Unreachable
from shared.kinematics.chain import (
    ArmKinematics,
    arm_joints_from_instrument_pose,
    instrument_pose_from_arm_joints,
    straight_instrument_pose,
)
from shared.kinematics.transforms import matrix_from_axis_angle, transform_from
from shared.safety.checks import SetpointGuard
from shared.safety.port import PortGuard

CELL = load_cell("aramis")
DT = 0.003
#: the arm's instrument joint limits from the wheel velocity (services/robot_gateway/arm.py)
WHEEL = 6.0
INST_V = np.array([WHEEL, WHEEL, 0.5 * WHEEL, WHEEL])
INST_A = INST_V / 0.02


class Arm:
    """One arm of the cell: its chain, guards, limits and home."""

    def __init__(self, name: str) -> None:
        config = CELL.arm(name)
        self.kin: ArmKinematics = arm_kinematics(CELL, name)
        self.v_max = np.asarray(config.max_joint_velocity, dtype=np.float64)
        self.a_max = np.asarray(config.max_joint_acceleration, dtype=np.float64)
        self.guard = SetpointGuard(config.robot.joint_limits, self.v_max, self.a_max, DT)
        self.port = PortGuard(self.kin, config.port or "port")
        self.home, self.home_instrument = home_postures(CELL)[name]

    def pose(self, degrees: float, axis: str = "x", depth: float = 0.07) -> np.ndarray:
        """``T_0_V`` of the straight instrument turned ``degrees`` about the port (a basis ``axis``), the finger
        pivot ``depth`` m past the port."""
        T0 = straight_instrument_pose(self.kin)
        R = matrix_from_axis_angle(np.eye(3)["xyz".index(axis)], np.radians(degrees))
        return transform_from(R @ T0[:3, :3], self.kin.port + depth * (R @ T0[:3, 0]))

    def plan(self, T: np.ndarray, q0: np.ndarray | None = None, instrument0: np.ndarray | None = None) -> PortPath:
        return plan_port_path(
            self.kin,
            self.home if q0 is None else q0,
            self.home_instrument if instrument0 is None else instrument0,
            T,
            guard=self.guard,
            port=self.port,
            instrument_v_max=INST_V,
            instrument_a_max=INST_A,
        )


ARM1 = Arm("arm1")


def written(path: PortPath | JointMove | StopProfile, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What the tick writes: the samples at ``min(t, duration)`` on its grid, after ``q0``; and their times."""
    times = tick_times(path.duration, DT)
    Q = np.array([path.sample(min(float(t), path.duration))[0] for t in times])
    return np.vstack([q0, Q]), np.concatenate([[0.0], times])


def assert_guard_passes(arm: Arm, Q: np.ndarray, v0: np.ndarray | None = None) -> None:
    """Every setpoint after ``Q[0]`` (moving at ``v0``, default at rest), and one hold after the last."""
    q_prev, v_prev = Q[0], np.zeros(6) if v0 is None else v0
    for k, q in enumerate([*Q[1:], Q[-1]], start=1):
        rejection = arm.guard.check(q, q_prev, v_prev)
        assert rejection is None, (k, rejection)
        v_prev, q_prev = (q - q_prev) / DT, q


def assert_ends_at(arm: Arm, path: PortPath, T: np.ndarray) -> None:
    roll, wrist, yaw, _ = path.instrument1
    reached = instrument_pose_from_arm_joints(arm.kin, path.q1, roll, wrist, yaw)
    np.testing.assert_allclose(reached, T, atol=1e-9)


MOTIONS = [
    pytest.param(5.0, "x", 0.07, id="tilt-5"),
    pytest.param(15.0, "x", 0.07, id="tilt-15"),
    pytest.param(30.0, "x", 0.07, id="tilt-30"),
    pytest.param(15.0, "z", 0.07, id="tilt-15-z"),
    pytest.param(0.0, "x", 0.11, id="deeper-4cm"),
    pytest.param(0.0, "x", 0.04, id="shallower-3cm"),
    pytest.param(20.0, "x", 0.10, id="tilt-20-deeper-3cm"),
]


@pytest.mark.parametrize(("degrees", "axis", "depth"), MOTIONS)
def test_the_written_path_keeps_the_port_passes_the_guard_and_ends_at_the_target(
    degrees: float, axis: str, depth: float
) -> None:
    arm = ARM1
    T = arm.pose(degrees, axis, depth)
    path = arm.plan(T)
    Q, times = written(path, arm.home)
    assert arm.port.check_path(Q, times, path.duration) is None
    d, _ = arm.port.shaft_batch(Q)
    assert d.max() < 0.01 * arm.port.tolerance  # on the port, not just within its tolerance
    assert_guard_passes(arm, Q)
    assert_ends_at(arm, path, T)
    np.testing.assert_array_equal(path.sample(0.0)[0], arm.home)
    np.testing.assert_array_equal(path.sample(path.duration)[0], path.q1)
    np.testing.assert_array_equal(path.sample(path.duration + 1.0)[1], np.zeros(6))
    np.testing.assert_array_equal(path.instrument.sample(0.0)[0], arm.home_instrument)
    t_mid = 0.5 * path.duration
    q_mid, inst_mid = path.sample_joints(t_mid)
    np.testing.assert_array_equal(q_mid, path.sample(t_mid)[0])
    np.testing.assert_array_equal(inst_mid, path.sample_instrument(t_mid)[0])
    # the tip on the way: robot and instrument joints of the same tick put V on the instrument's path
    # about the port, its distance from the port between the start's and the target's
    reach = [float(np.linalg.norm(T[:3, 3] - arm.kin.port)), 0.07]
    for t in times[1 :: max(1, times.shape[0] // 25)]:
        q, _ = path.sample(float(t))
        roll, wrist, yaw, _ = path.sample_instrument(float(t))[0]
        V = instrument_pose_from_arm_joints(arm.kin, q, roll, wrist, yaw)[:3, 3]
        assert min(reach) - 1e-6 <= np.linalg.norm(V - arm.kin.port) <= max(reach) + 1e-6
    # the instrument joints within the wheels' limits, per cycle
    inst = np.array([path.sample_instrument(min(float(t), path.duration))[0] for t in times])
    v = np.diff(inst, axis=0) / DT
    assert np.all(np.abs(v) <= INST_V * (1 + 1e-6))
    assert np.all(np.abs(np.diff(v, axis=0)) / DT <= INST_A * (1 + 1e-6))


def test_a_30_degree_tilt_the_joint_move_cannot_do_is_planned() -> None:
    arm = ARM1
    T = arm.pose(30.0)
    q1 = arm_joints_from_instrument_pose(arm.kin, T, q_ref=arm.home).q
    move = JointMove(arm.home, q1, arm.v_max, arm.a_max)
    Q, times = written(move, arm.home)
    assert arm.port.check_path(Q, times, move.duration) is not None
    assert arm.port.shaft_batch(Q)[0].max() > 10 * arm.port.tolerance  # centimetres off
    path = arm.plan(T)
    Q, times = written(path, arm.home)
    assert arm.port.check_path(Q, times, path.duration) is None
    np.testing.assert_allclose(path.q1, q1, atol=1e-9)  # the same solution the joint move would go to
    # about as fast as the joint move along the straight line (the planning margin and the curve)
    assert move.duration <= path.duration <= 1.1 * move.duration
    # planning cost: solves per degree of the turn (a regression bound, the docstring has the numbers)
    assert path.stats.solves <= 100


def test_other_arms_and_a_start_off_home() -> None:
    arm = Arm("arm3")
    T = arm.pose(-20.0, "z", 0.09)
    path = arm.plan(T)
    Q, times = written(path, arm.home)
    assert arm.port.check_path(Q, times, path.duration) is None
    assert_guard_passes(arm, Q)
    assert_ends_at(arm, path, T)
    # from where that move ended, back through home to the other side: a start that is not home
    back = arm.plan(arm.pose(10.0, "x", 0.05), q0=path.q1, instrument0=path.instrument1)
    Q, times = written(back, path.q1)
    assert arm.port.check_path(Q, times, back.duration) is None
    assert_guard_passes(arm, Q)
    assert_ends_at(arm, back, arm.pose(10.0, "x", 0.05))


def test_a_turn_about_the_shaft_and_a_bent_wrist_reach_the_target() -> None:
    """V turned about its own axes (wrist, yaw, roll of the instrument) while the shaft tilts."""
    arm = ARM1
    T = arm.pose(10.0, "x", 0.08)
    T[:3, :3] = T[:3, :3] @ matrix_from_axis_angle(np.array([0.3, 0.5, 0.8]), 0.6)
    path = arm.plan(T)
    Q, times = written(path, arm.home)
    assert arm.port.check_path(Q, times, path.duration) is None
    assert_guard_passes(arm, Q)
    assert_ends_at(arm, path, T)
    assert np.abs(path.instrument1[1:3]).max() > 0.1  # the wrist did bend


def test_a_stop_on_the_way_follows_the_path_where_a_straight_stop_leaves_the_port() -> None:
    arm = ARM1
    path = arm.plan(arm.pose(15.0))
    times = tick_times(path.duration, DT)
    worst_straight = 0.0
    for k in range(2, times.shape[0] - 1, 9):
        t, t_prev = float(times[k]), float(times[k - 1])
        q, q_prev = path.sample(t)[0], path.sample(t_prev)[0]
        v = (q - q_prev) / DT  # the velocity the tick knows
        stop = path.stop(t)
        np.testing.assert_array_equal(stop.q0, q)
        S, s_times = written(stop, q)
        assert arm.port.check_path(S, s_times, stop.duration) is None
        d, _ = arm.port.shaft_batch(S)
        assert d.max() < 0.01 * arm.port.tolerance
        assert_guard_passes(arm, np.vstack([q_prev, S]), v0=(q_prev - path.sample(float(times[k - 2]))[0]) / DT)
        assert np.all(stop.sample(stop.duration + 1.0)[0] == stop.q_final)
        # the category 2 stop of a joint move goes straight on in joint space
        straight = StopProfile(q, v, arm.a_max)
        S, _ = written(straight, q)
        worst_straight = max(worst_straight, float(arm.port.shaft_batch(S)[0].max()))
    assert worst_straight > arm.port.tolerance


def test_a_path_through_a_joint_limit_is_refused_naming_where() -> None:
    """30 degrees about z: the target itself is reachable (in another configuration of the arm), but on
    the way j5 reaches its limit."""
    arm = ARM1
    T = arm.pose(30.0, "z")
    arm_joints_from_instrument_pose(arm.kin, T, q_ref=arm.home)  # the target alone is fine
    with pytest.raises(JointLimitViolation) as info:
        arm.plan(T)
    err = info.value
    assert err.field == "pose" and err.details["joint"] == 4
    assert re.search(r"at \d+% of the way \(V at \[.*\] m, the shaft turned [0-9.]+ deg", err.message), err.message
    assert "j5" in err.message
    assert 0.3 < err.details["fraction"] < 1.0


def test_a_target_the_chain_cannot_take_is_refused_naming_the_pose() -> None:
    arm = ARM1
    with pytest.raises(Unreachable) as info:
        arm.plan(arm.pose(0.0, depth=0.005))  # V within the wrist's length of the port
    assert info.value.field == "pose" and info.value.message.startswith("pose: ")


def test_a_start_off_its_port_is_refused() -> None:
    arm = ARM1
    q0 = arm.home.copy()
    q0[0] += 0.01  # J1 swings the shaft sideways through the incision
    assert arm.port.state(q0).distance > arm.port.tolerance
    with pytest.raises(PlanningError) as info:
        arm.plan(arm.pose(5.0), q0=q0)
    assert info.value.field == "q0"


def test_the_plan_yields_after_every_solve(monkeypatch: pytest.MonkeyPatch) -> None:
    """Split into chunks for the control process: never two IK solves without a yield between them."""
    arm = ARM1
    solves = 0
    real = arm_joints_from_instrument_pose

    def counted(*args: object, **kwargs: object) -> object:
        nonlocal solves
        solves += 1
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(port_path_module, "arm_joints_from_instrument_pose", counted, raising=True)
    steps: Generator[None, None, PortPath] = port_path_steps(
        arm.kin, arm.home, arm.home_instrument, arm.pose(20.0), guard=arm.guard, port=arm.port
    )
    chunks = 0
    while True:
        before = solves
        try:
            next(steps)
        except StopIteration as done:
            path = done.value
            break
        chunks += 1
        assert solves - before <= 1
    assert solves == path.stats.solves and chunks > solves


def test_waypoints_too_far_apart_are_repaired_by_the_check_on_the_ticks_grid(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the segment bound let go, the first step goes to the target: the spline through the two ends is
    the joint move's straight line, which leaves the port (the test above); the check on the 3 ms grid adds
    waypoints where the samples leave it, until they pass."""
    arm = ARM1
    monkeypatch.setattr(port_path_module, "SEGMENT_FRACTION", 1e6)
    T = arm.pose(30.0)
    path = arm.plan(T)
    assert path.stats.rounds > 1 and path.stats.waypoints < 10
    Q, times = written(path, arm.home)
    assert arm.port.check_path(Q, times, path.duration) is None
    assert_guard_passes(arm, Q)
    assert_ends_at(arm, path, T)


def test_a_turn_about_the_shaft_alone_moves_the_wheel_within_its_limits_and_not_the_arm() -> None:
    """The flange does none of the roll (``flange_roll_share = 0``): the robot stands, the roll wheel turns
    half a turn, as fast as its own limits allow and no faster."""
    arm = ARM1
    assert arm.kin.instrument.flange_roll_share == 0.0
    T0 = arm.pose(0.0)
    T = T0.copy()
    T[:3, :3] = T0[:3, :3] @ matrix_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi / 2)  # about x_V, the shaft
    path = arm.plan(T)
    assert path.stats.solves <= 3
    np.testing.assert_allclose(path.q1, arm.home, atol=1e-9)
    assert path.instrument1[0] - arm.home_instrument[0] == pytest.approx(np.pi / 2, abs=1e-9)
    roll = JointMove(arm.home_instrument[:1], path.instrument1[:1], INST_V[:1], INST_A[:1]).duration
    assert roll <= path.duration <= roll / 0.98 + 2 * DT
    Q, _ = written(path, arm.home)
    np.testing.assert_allclose(Q, np.tile(arm.home, (Q.shape[0], 1)), atol=1e-9)
    assert_ends_at(arm, path, T)


def test_a_move_to_where_the_arm_stands_is_at_once_over() -> None:
    arm = ARM1
    T = instrument_pose_from_arm_joints(arm.kin, arm.home, *arm.home_instrument[:3])
    path = arm.plan(T)
    assert path.stats.solves == 2 and path.duration < 0.01
    np.testing.assert_allclose(path.q1, arm.home, atol=1e-12)
