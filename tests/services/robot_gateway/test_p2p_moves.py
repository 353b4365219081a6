"""move_jp and home from a moving arm: the take-over at a write fixed in advance, against the simulated cell.

The gateway runs in the test's loop in front of the simulated ARAMIS cell, over the controllers' real sockets.
Every setpoint the gateway wrote to arm1's controller is recorded at the adapter and judged again by a
SetpointGuard of the cell's limits; the simulated controller shows where the arm went. The moves that are
taken over run with arm1's instrument drawn out above its port (the finger pivot 4 cm above it, tilted
about it), where the port constrains nothing: a move taken over at speed bends off the joint-space line, and
an inserted instrument would leave its port by about 2 mm on the way (its tolerance), which the path check
refuses (tested here too: the running move goes on).
The first tests drive :class:`~services.robot_gateway.sources.Motion` alone: its prediction and handover.
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from services.device_sim.host import SimulatedCell
from services.robot_gateway import arm as arm_module
from services.robot_gateway.arm import TAKE_OVER_TICKS, ArmRuntime, SetpointRejected
from services.robot_gateway.core.motion import JointMove
from services.robot_gateway.core.p2p import RuckigMove
from services.robot_gateway.core.port_path import PortPath
from services.robot_gateway.gateway import Gateway
from services.robot_gateway.settings import GatewaySettings
from services.robot_gateway.sources import Ahead, Handover, Motion, Source
from shared.cell import arm_kinematics, home_postures, load_cell
from shared.errors import StateConflict
from shared.kinematics.chain import straight_instrument_pose
from shared.kinematics.robots import joints_from_pose, pose_from_joints
from shared.kinematics.transforms import FloatArray, matrix_from_axis_angle, transform_from
from shared.safety.checks import SetpointGuard
from tests.services.robot_gateway.helpers import homed, served, tilted_about_port
from tests.waiting import wait_for

CELL = load_cell("aramis")
CONFIG = CELL.arm("arm1")
V = np.asarray(CONFIG.max_joint_velocity, dtype=np.float64)
A = np.asarray(CONFIG.max_joint_acceleration, dtype=np.float64)
J = np.asarray(CONFIG.max_joint_jerk, dtype=np.float64)
DT = 0.003
HOME = home_postures(CELL)["arm1"][0]
SHAFT = straight_instrument_pose(arm_kinematics(CELL, "arm1"))[:3, 0]  # into the body, frame 0


def above(degrees: float, axis: str = "x", depth: float = -0.04) -> FloatArray:
    """arm1's joints with its straight instrument tilted about its port as at 7 cm deep, then drawn out along
    its shaft until the finger pivot is ``-depth`` m above the port (robot IK of the shifted flange)."""
    kin = arm_kinematics(CELL, "arm1")
    q = tilted_about_port("arm1", degrees, axis=axis)
    T_0_F = kin.T_0_R @ pose_from_joints(kin.robot, q)
    shaft = matrix_from_axis_angle(np.eye(3)["xyz".index(axis)], np.radians(degrees)) @ SHAFT
    T_0_F[:3, 3] -= (0.07 - depth) * shaft
    return np.asarray(joints_from_pose(kin.robot, np.linalg.inv(kin.T_0_R) @ T_0_F, q_ref=q))


#: The depths the instrument is drawn out through, m (the last one: 4 cm above the port).
DRAWN_OUT = (0.04, 0.0, -0.04)


async def drawn_out(sim: SimulatedCell, gateway: Gateway) -> ArmRuntime:
    """arm1 homed, then standing with its instrument drawn out of the port (``above(0)``)."""
    rt = await homed(gateway)
    for depth in DRAWN_OUT:  # in steps: a joint-space line bends off the shaft's way out, the more the longer
        await rt.move_jp(above(0.0, depth=depth))
        await arrives(sim, rt, above(0.0, depth=depth))
    assert not rt.port.state(rt.q_set).inserted if rt.port is not None else True
    return rt


# --- Motion alone: the prediction and the handover --------------------------------------------------------------


def run(motion: Motion, q: FloatArray, v: FloatArray, n: int, now: float = 0.0) -> tuple[FloatArray, FloatArray]:
    """``n`` ticks of the runtime's arithmetic: next, write, v = (q_next - q) / dt."""
    for _ in range(n):
        q_next, done = motion.next(now, q, v)
        motion.wrote()
        v, q = (q_next - q) / DT, q_next
        if done:
            motion.finish()
    return q, v


def handover(motion: Motion, q: FloatArray, v: FloatArray, k: int, target: FloatArray) -> Handover:
    ahead = motion.ahead(k, q, v, 0.0)
    assert ahead is not None
    move = RuckigMove(ahead.q, target, V, A, J, v0=ahead.v, a0=ahead.a)
    future: asyncio.Future[str] = asyncio.get_running_loop().create_future()
    h = Handover(move, target, False, ahead, lambda: None, future)
    motion.handover = h
    return h


@pytest.mark.parametrize("source", ["move", "stream", "stop"])
async def test_the_prediction_is_the_state_written_bit_for_bit(source: str) -> None:
    motion = Motion(6, V, A, DT, 1.0)
    q, v = HOME.copy(), np.zeros(6)
    target = HOME + np.array([0.3, -0.2, 0.1, 0.4, -0.3, 0.5])
    if source == "stream":
        motion.start_stream(target, 0.0)
    else:
        motion.start_move(RuckigMove(q, target, V, A, J), target, homing=False, instrument_move=None)
    q, v = run(motion, q, v, 40)
    if source == "stop":
        motion.stop(q, v)
    ahead = motion.ahead(12, q, v, 0.0)
    assert ahead is not None and ahead.after == motion.written + 12
    q, v = run(motion, q, v, 12)
    assert np.array_equal(q, ahead.q) and np.array_equal(v, ahead.v_set)
    assert np.any(np.abs(v) > 0.1)


async def test_the_handover_switches_right_after_its_write_and_the_guard_passes_every_step() -> None:
    guard = SetpointGuard(CONFIG.robot.joint_limits, V, A, DT)
    motion = Motion(6, V, A, DT, 1.0)
    q, v = HOME.copy(), np.zeros(6)
    first = HOME + np.array([0.4, 0.2, -0.2, 0.3, 0.3, -0.6])
    second = HOME + np.array([-0.2, 0.1, 0.2, -0.3, 0.1, 0.2])
    # a JointMove (piecewise constant acceleration) taken over at full speed
    motion.start_move(JointMove(q, first, V, A), first, homing=False, instrument_move=None)
    q, v = run(motion, q, v, 60)
    h = handover(motion, q, v, 10, second)
    for i in range(400):
        q_next, done = motion.next(0.0, q, v)
        assert guard.check(q_next, q, v) is None, i
        motion.wrote()
        v, q = (q_next - q) / DT, q_next
        if done:
            motion.finish()
            break
    assert h.outcome.result() == "started"
    assert np.array_equal(q, second)


async def test_a_handover_whose_state_was_not_met_misses_and_a_stop_cancels_it() -> None:
    motion = Motion(6, V, A, DT, 1.0)
    q, v = HOME.copy(), np.zeros(6)
    target = HOME + 0.3
    motion.start_move(RuckigMove(q, target, V, A, J), target, homing=False, instrument_move=None)
    q, v = run(motion, q, v, 30)
    h = handover(motion, q, v, 5, HOME)
    q, v = run(motion, q, v, 5)
    motion.next(0.0, q + 1e-12, v)  # the fifth write was not the predicted one
    assert h.outcome.result() == "missed" and motion.profile is not h.move
    h = handover(motion, q, v, 5, HOME)
    motion.stop(q, v)
    assert h.outcome.result() == "cancelled" and motion.source is Source.STOP


# --- against the simulated cell -----------------------------------------------------------------------------------


@pytest.fixture
def gateway(tolerant_gateway: Gateway) -> Gateway:
    return tolerant_gateway


def record(rt: ArmRuntime) -> list[FloatArray]:
    """Every setpoint the gateway writes to ``rt``'s controller from now on."""
    written: list[FloatArray] = []
    write = rt.adapter.write

    def recording(now: float, period: float, q: FloatArray) -> Any:
        written.append(np.array(q, dtype=np.float64))
        return write(now, period, q)

    rt.adapter.write = recording  # type: ignore[method-assign]
    return written


def judged(written: list[FloatArray], start: FloatArray) -> None:
    """Every recorded setpoint passes a guard of the cell's limits, from rest at ``start``."""
    guard = SetpointGuard(CONFIG.robot.joint_limits, V, A, DT)
    q_prev, v_prev = start, np.zeros(6)
    for i, q in enumerate(written):
        rejection = guard.check(q, q_prev, v_prev)
        assert rejection is None, (i, rejection)
        v_prev, q_prev = (q - q_prev) / DT, q


async def ticks(rt: ArmRuntime, n: int) -> None:
    start = rt.ticks
    await wait_for(lambda: rt.ticks >= start + n, f"{n} control ticks")


async def arrives(sim: SimulatedCell, rt: ArmRuntime, target: FloatArray) -> None:
    await wait_for(lambda: not rt.sm.is_busy, "the move done", timeout=10.0)
    np.testing.assert_array_equal(rt.q_set, target)
    ctl = sim.controllers[rt.name]
    await wait_for(lambda: bool(np.max(np.abs(ctl.q - target)) < 1e-5), "the controller on the target")


def speeds(written: list[FloatArray], start: FloatArray) -> FloatArray:
    """The largest joint speed (rad/s) of each recorded step."""
    Q = np.vstack([start, *written])
    return np.max(np.abs(np.diff(Q, axis=0)), axis=1) / DT


async def test_move_jp_while_a_move_jp_runs_goes_on_to_the_new_target(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await drawn_out(sim, gateway)
    start = rt.q_set.copy()
    written = record(rt)
    first = above(12.0)
    second = above(8.0, "y")
    await rt.move_jp(first)
    await ticks(rt, 40)
    assert rt.source == "move" and rt.moving
    await rt.move_jp(second)
    assert rt.sm.is_busy
    await arrives(sim, rt, second)
    assert rt.last_rejection is None and rt.state.value == "ENABLED"
    judged(written, start)
    # it never stood still between the start and the second target: taken over while moving
    moving = speeds(written, start)
    begun = int(np.argmax(moving > 0.0))
    arrived = len(moving) - int(np.argmax(moving[::-1] > 0.0))
    assert np.all(moving[begun:arrived] > 0.0)
    assert not np.array_equal(rt.q_set, first)


async def test_home_while_a_move_jp_runs(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await drawn_out(sim, gateway)
    # the home posture drawn out too: from above the port, the way back into it at speed would bend off it
    rt.home_target = above(0.0, depth=-0.02)
    start = rt.q_set.copy()
    written = record(rt)
    await rt.move_jp(above(-10.0, "y", depth=-0.03))
    await ticks(rt, 50)
    assert rt.moving
    await rt.home()
    assert rt.motion.homing and rt.source == "move"
    await arrives(sim, rt, rt.home_target)
    assert rt.sm.is_homed and rt.last_rejection is None
    judged(written, start)


async def test_move_jp_from_a_stream_and_from_a_hold(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await drawn_out(sim, gateway)
    start = rt.q_set.copy()
    written = record(rt)
    # a stream turning the instrument about its own shaft (j6), a new target every tick
    step = 0.8 * A[5] * DT * DT
    for i in range(60):
        await ticks(rt, 1)
        q = rt.q_set.copy()
        q[5] += step * (i + 1)
        await rt.servo_jp(q)
    assert rt.source == "stream" and rt.moving
    target = above(10.0)
    await rt.move_jp(target)
    assert rt.sm.is_busy
    await ticks(rt, 30)
    assert rt.source == "move"
    # a hold: the controlled stop runs, and a move_jp takes over from it
    await rt.hold()
    assert rt.source == "stop"
    await rt.move_jp(target)
    await arrives(sim, rt, target)
    assert rt.last_rejection is None
    judged(written, start)


async def test_the_stream_takes_no_target_while_a_move_is_planned_from_it(gateway: Gateway) -> None:
    rt = await homed(gateway)
    rt.motion.planning = True
    try:
        with pytest.raises(StateConflict, match="being planned"):
            await rt.servo_jp(rt.q_set)
    finally:
        rt.motion.planning = False
    await rt.servo_jp(rt.q_set)
    assert rt.source == "stream"


async def test_a_refused_move_leaves_the_running_move_as_it_is(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await homed(gateway)  # the instrument inserted: the port judges the paths
    start = rt.q_set.copy()
    written = record(rt)
    first = tilted_about_port("arm1", 4.0, depth=0.08)
    await rt.move_jp(first)
    await ticks(rt, 30)
    profile = rt.motion.profile
    beyond = first.copy()
    beyond[1] = CONFIG.robot.joint_limits[1, 1] + 0.01
    with pytest.raises(SetpointRejected) as info:
        await rt.move_jp(beyond)
    assert info.value.rejection.code == "joint_limit"
    # far off the port: the path check refuses it, the running move goes on
    with pytest.raises(SetpointRejected) as info:
        await rt.move_jp(HOME + np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert info.value.rejection.code in ("port", "collision")
    assert rt.motion.profile is profile and rt.source == "move"
    await arrives(sim, rt, first)
    judged(written, start)


async def test_a_take_over_that_never_meets_its_write_is_409_and_the_move_goes_on(
    sim: SimulatedCell, gateway: Gateway, monkeypatch: pytest.MonkeyPatch
) -> None:
    rt = await drawn_out(sim, gateway)
    first = above(12.0)
    await rt.move_jp(first)
    await ticks(rt, 20)
    profile = rt.motion.profile
    predict = rt.motion.ahead
    tries = []

    def wrong(k: int, q: FloatArray, v: FloatArray, now: float) -> Ahead | None:
        # a prediction off by a nanoradian: the tick never sees that state and lets each handover miss
        ahead = predict(k, q, v, now)
        tries.append(k)
        return None if ahead is None else Ahead(ahead.after, ahead.q + 1e-9, ahead.v_set, ahead.v, ahead.a)

    monkeypatch.setattr(rt.motion, "ahead", wrong)
    # two tries, both well within the running move (with more, the horizon grows past its end: it is then
    # waited out and the new move starts from rest)
    monkeypatch.setattr(arm_module, "TAKE_OVER_TRIES", 2)
    with pytest.raises(StateConflict, match="could not be planned ahead"):
        await rt.move_jp(above(8.0, "y"))
    assert len(tries) == 2 and tries[0] == TAKE_OVER_TICKS < tries[1]
    assert rt.motion.profile is profile and rt.motion.handover is None and not rt.motion.planning
    await arrives(sim, rt, first)


async def test_a_move_about_the_port_is_not_taken_over(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await homed(gateway)
    kin = arm_kinematics(CELL, "arm1")
    T0 = straight_instrument_pose(kin)
    R = matrix_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(20.0))
    await rt.move_cp(transform_from(R @ T0[:3, :3], kin.port + 0.07 * (R @ T0[:3, 0])))
    assert isinstance(rt.motion.profile, PortPath)
    with pytest.raises(StateConflict, match="hold first"):
        await rt.move_jp(HOME)
    assert isinstance(rt.motion.profile, PortPath) and rt.source == "move"


async def test_random_take_overs_never_make_the_guard_refuse(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await drawn_out(sim, gateway)
    start = rt.q_set.copy()
    written = record(rt)
    rng = np.random.default_rng(7)
    target = start
    for _ in range(6):
        axis = str(rng.choice(["x", "y"]))
        low = -6.0 if axis == "x" else -12.0  # further about -x the IK takes another branch
        target = above(float(rng.uniform(low, 12.0)), axis, depth=float(rng.uniform(-0.06, -0.03)))
        await rt.move_jp(target)
        await ticks(rt, int(rng.integers(5, 60)))
    await arrives(sim, rt, target)
    assert rt.last_rejection is None and rt.state.value == "ENABLED"
    judged(written, start)


async def test_move_jp_while_a_move_jp_runs_over_http(sim: SimulatedCell, tmp_path: Path, nats_url: str) -> None:
    settings = GatewaySettings(data_dir=tmp_path, nats_url=nats_url, robot_gateway_port=0)
    first = above(12.0)
    second = above(8.0, "y")
    async with served(settings, sim.cell) as url, httpx.AsyncClient(base_url=url, timeout=10.0) as client:
        assert (await client.post("/api/arms/arm1/enable")).status_code == 200
        assert (await client.post("/api/arms/arm1/home")).status_code == 200

        async def state() -> dict[str, Any]:
            r = await client.get("/api/arms/arm1")
            assert r.status_code == 200, r.text
            body: dict[str, Any] = r.json()
            return body

        async def until(pred: Any, what: str) -> dict[str, Any]:
            for _ in range(1000):
                s = await state()
                if pred(s):
                    return s
                await asyncio.sleep(0.01)
            raise AssertionError(what)

        await until(lambda s: s["is_homed"] and not s["is_busy"], "homed")
        for depth in DRAWN_OUT:
            r = await client.post("/api/arms/arm1/move_jp", json={"position": above(0.0, depth=depth).tolist()})
            assert r.status_code == 200, r.text
            await until(lambda s: not s["is_busy"], "drawn out")
        r = await client.post("/api/arms/arm1/move_jp", json={"position": first.tolist()})
        assert r.status_code == 200, r.text
        await until(
            lambda s: s["source"] == "move" and np.max(np.abs(np.subtract(s["setpoint_js"], above(0.0)))) > 0.01,
            "moving",
        )
        r = await client.post("/api/arms/arm1/move_jp", json={"position": second.tolist()})
        assert r.status_code == 200, r.text
        s = await until(lambda s: not s["is_busy"], "the second move done")
        assert s["setpoint_js"] == second.tolist() and s["last_rejection"] is None
        assert s["counters"]["write_errors"] == 0
