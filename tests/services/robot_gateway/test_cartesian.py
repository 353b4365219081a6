"""Tracked servo_jp, servo_cp / move_cp, the instrument drives, measured_cp / measured_cf, tare and NATS streams.

The gateway runs against the simulated ARAMIS cell in this process (controllers over
their real sockets, drives, amplifiers and foot switches over CAN). Expected values come
from the cell file (limits, tissue), the home posture's definition (a straight
instrument 7 cm past its port) and the physics of the tissue spring, never from the
gateway's own arithmetic.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from pydantic import ValidationError

from services.device_sim.host import SimulatedCell
from services.robot_gateway.arm import ArmRuntime, SetpointRejected
from services.robot_gateway.commands import stream_command_adapter
from services.robot_gateway.gateway import Gateway, stream_rejection
from services.robot_gateway.publisher import message
from services.robot_gateway.settings import GatewaySettings
from shared import topics
from shared.cell import arm_kinematics, load_cell
from shared.errors import InvalidInput, KinematicsError, StateConflict
from shared.kinematics.chain import arm_joints_from_instrument_pose, straight_instrument_pose
from shared.kinematics.wheels import instrument_joints_from_wheels
from shared.schemas.geometry import Pose
from shared.schemas.samples import ArmJointSample, ArmPoseSample, ForceSample
from shared.schemas.state import CommandRejection, OperatingState
from shared.wire.can_frames import DriveFault
from tests.services.robot_gateway.helpers import homed, served, tilted_about_port
from tests.waiting import wait_for

PERIOD = 0.003
#: The tare threshold of these tests, N: below the ~0.5 N the 4 mm press gives across the shaft.
TARE_MAX = 0.2


def settings(tmp_path: Path, **kw: Any) -> GatewaySettings:
    return GatewaySettings(data_dir=tmp_path, robot_gateway_tare_max_force=TARE_MAX, **kw)


@pytest.fixture
async def gateway(sim: SimulatedCell, tmp_path: Path) -> AsyncIterator[Gateway]:
    gw = Gateway(sim.cell, settings(tmp_path))
    await gw.start()
    try:
        yield gw
    finally:
        await gw.stop()


#: Stream timeout of the tests that follow a stream, s: a loaded test machine whose loop runs late must not
#: turn the stream stale (and its next target into a jump) between two sends; the default (50 ms) is for
#: the jump and stale tests.
TOLERANT_TIMEOUT = 0.3


@pytest.fixture
async def streaming(sim: SimulatedCell, tmp_path: Path) -> AsyncIterator[Gateway]:
    gw = Gateway(sim.cell, settings(tmp_path, robot_gateway_stream_timeout=TOLERANT_TIMEOUT))
    await gw.start()
    try:
        yield gw
    finally:
        await gw.stop()


async def ticks(rt: ArmRuntime, n: int) -> None:
    start = rt.ticks
    await wait_for(lambda: rt.ticks >= start + n, f"{n} control ticks")


def record_writes(rt: ArmRuntime) -> list[np.ndarray]:
    """Every joint setpoint the arm writes from now on, as written."""
    written: list[np.ndarray] = []
    write = rt.adapter.write

    def recording(t: float, dt: float, q: np.ndarray) -> Any:
        written.append(np.array(q, dtype=np.float64))
        return write(t, dt, q)

    rt.adapter.write = recording  # type: ignore[method-assign]
    return written


def assert_within_limits(written: list[np.ndarray], arm: str) -> None:
    """Discrete velocity and acceleration of the written setpoints within the cell file's limits."""
    cfg = load_cell("aramis").arm(arm)
    q = np.array(written)
    v = np.diff(q, axis=0) / PERIOD
    a = np.diff(v, axis=0) / PERIOD
    slack = 1 + 1e-6
    assert np.all(np.abs(v) <= np.asarray(cfg.max_joint_velocity) * slack)
    assert np.all(np.abs(a) <= np.asarray(cfg.max_joint_acceleration) * slack)
    lim = cfg.robot.joint_limits
    assert np.all((q >= lim[:, 0]) & (q <= lim[:, 1]))


def pose_body(T: np.ndarray, jaw: float | None = None) -> dict[str, Any]:
    body: dict[str, Any] = {"pose": Pose.from_matrix(T, frame="0").model_dump()}
    if jaw is not None:
        body["jaw"] = jaw
    return body


def pressing_pose(cell_depth: float) -> np.ndarray:
    """arm1's straight instrument with its tip (V plus the jaw along the shaft) ``cell_depth`` m inside the tissue."""
    cell = load_cell("aramis")
    kin = arm_kinematics(cell, "arm1")
    tissue_y = cell.world.tissue.point[1]  # type: ignore[union-attr]
    T = straight_instrument_pose(kin)
    shaft = T[:3, 0]
    tip_y = T[1, 3] + cell.arm("arm1").instrument.jaw_length * shaft[1]  # type: ignore[union-attr]
    return straight_instrument_pose(kin, depth=0.07 + (tissue_y - cell_depth - tip_y) / shaft[1])


# -- servo_jp tracking ------------------------------------------------------------------------------


async def test_a_coarse_servo_jp_stream_is_tracked_within_the_limits(sim: SimulatedCell, streaming: Gateway) -> None:
    rt = await homed(streaming)
    written = record_writes(rt)
    start = rt.q_set.copy()
    # A teleoperation-like stream: a new target every ~15 ms, the instrument turned 0.1 deg further about
    # its port each time (so the inserted shaft stays on it), many times the step a 3 ms cycle from rest allows.
    target = start.copy()
    for k in range(40):
        target = tilted_about_port("arm1", 0.1 * (k + 1), axis="z")
        await rt.servo_jp(target)
        await ticks(rt, 5)
    assert np.max(np.abs(target - start)) > 20 * math.radians(300) * PERIOD**2
    # Keep the last target alive until the filter stands on it, then stop sending.
    for _ in range(200):
        if np.array_equal(rt.q_set, target) and not rt.moving:
            break
        await rt.servo_jp(target)
        await ticks(rt, 3)
    np.testing.assert_array_equal(rt.q_set, target)
    await wait_for(lambda: rt.source == "hold", "the stale stream to hold")
    assert rt.last_rejection is None and rt.state is OperatingState.ENABLED
    ctl = sim.controllers["arm1"]
    await wait_for(lambda: bool(np.max(np.abs(ctl.q - target)) < 1e-5), "the controller on the target")
    assert len(written) > 100
    assert_within_limits(written, "arm1")


async def test_random_servo_jp_targets_never_leave_the_limits(streaming: Gateway) -> None:
    rt = await homed(streaming)
    streaming.collision_enabled = False  # random targets near home; this test is about the per-cycle limits
    written = record_writes(rt)
    rng = np.random.default_rng(7)
    home = rt.q_set.copy()
    reach = np.asarray(rt.config.max_joint_velocity) * 0.05  # well within the stream's reach
    for _ in range(60):
        # Anything within a stream's reach of the current setpoint, around home, on J6: the one joint
        # that turns the inserted shaft about its own axis, so that the port (test_port.py) never
        # refuses a step (a tracked random walk of the other joints levers the shaft off its port).
        target = home.copy()
        target[5] = np.clip(rt.q_set[5] + rng.uniform(-0.9, 0.9) * reach[5], home[5] - 0.1, home[5] + 0.1)
        await rt.servo_jp(target)
        await ticks(rt, int(rng.integers(1, 8)))
    await wait_for(lambda: rt.source == "hold" and not rt.moving, "the controlled stop")
    assert rt.last_rejection is None and rt.state is OperatingState.ENABLED
    assert_within_limits(written, "arm1")


# -- servo_cp / move_cp ------------------------------------------------------------------------------


async def test_move_cp_reaches_the_pose_and_measured_cp_reports_it(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await homed(gateway)
    kin = arm_kinematics(sim.cell, "arm1")
    home_tip = straight_instrument_pose(kin)
    await wait_for(lambda: rt.T_0_V is not None, "a measured pose")
    cp = rt.status().measured_cp
    np.testing.assert_allclose(cp.tip.position, home_tip[:3, 3], atol=1e-4)
    assert cp.tip.frame == cp.flange.frame == "0"
    # 2 cm deeper along the shaft, the same orientation, the jaw half open.
    target = straight_instrument_pose(kin, depth=0.09)
    await rt.move_cp(target, jaw=0.7)
    await wait_for(lambda: not rt.sm.is_busy, "the move")
    ctl = sim.controllers["arm1"]
    await wait_for(lambda: bool(np.max(np.abs(ctl.q - rt.q_set)) < 1e-5), "the controller on the target")
    await wait_for(lambda: abs(rt.channel.measured[3] - 0.7) < 1e-3, "the jaw at 0.7 rad")  # type: ignore[union-attr]
    tip = np.asarray(rt.status().measured_cp.tip.position)
    np.testing.assert_allclose(tip, target[:3, 3], atol=1e-4)
    # The flange lies on the shaft line through the port, a shaft length (0.45 m) before the wrist joint.
    flange = np.asarray(rt.status().measured_cp.flange.position)
    shaft = target[:3, 0]
    wrist = target[:3, 3] - 0.009 * shaft
    np.testing.assert_allclose(flange, wrist - 0.45 * shaft, atol=1e-4)
    jaw = instrument_joints_from_wheels(sim.drives["arm1"].wheels)[3]
    assert abs(jaw - 0.7) < 1e-3


async def test_move_cp_moves_the_instrument_joints_in_step_with_the_arm(sim: SimulatedCell, gateway: Gateway) -> None:
    """5 mm deeper and the shaft rolled by 3 rad: the roll alone needs 0.5 s at the wheels' 6 rad/s."""
    rt = await homed(gateway)
    ch = rt.channel
    assert ch is not None
    kin = arm_kinematics(sim.cell, "arm1")
    target = straight_instrument_pose(kin, depth=0.075)
    c, s_ = np.cos(-3.0), np.sin(-3.0)
    target[:3, :3] = target[:3, :3] @ np.array([[1.0, 0.0, 0.0], [0.0, c, -s_], [0.0, s_, c]])
    # the test's own solve: the roll lands on the instrument, the robot joints move for the depth
    sol = arm_joints_from_instrument_pose(kin, target, q_ref=rt.q_set, roll_hint=float(ch.joints_set[0]))
    inst_target = np.array([*sol.instrument_joints[:3], ch.target[3]])
    q_target = sol.q
    start_inst = ch.joints_set.copy()
    wheel_v = sim.cell.arm("arm1").instrument.max_wheel_velocity  # type: ignore[union-attr]
    trace: list[tuple[np.ndarray, np.ndarray]] = []
    step = ch.step

    def recording(now: float) -> Any:
        out = step(now)
        trace.append((rt.q_set.copy(), ch.joints_set.copy()))
        return out

    ch.step = recording  # type: ignore[method-assign]
    await rt.move_cp(target)
    await wait_for(lambda: not rt.sm.is_busy, "the move")
    await wait_for(lambda: bool(np.allclose(ch.joints_set, inst_target, atol=1e-6)), "the instrument on its target")
    await ticks(rt, 3)
    q = np.array([t[0] for t in trace])
    inst = np.array([t[1] for t in trace])
    moving_q = np.flatnonzero(np.any(np.abs(np.diff(q, axis=0)) > 0, axis=1))
    moving_i = np.flatnonzero(np.any(np.abs(np.diff(inst, axis=0)) > 0, axis=1))
    assert moving_q.size and moving_i.size
    # both start and end within a control cycle of each other
    assert abs(int(moving_q[0]) - int(moving_i[0])) <= 1
    assert abs(int(moving_q[-1]) - int(moving_i[-1])) <= 1
    np.testing.assert_allclose(q[-1], q_target, atol=1e-6)
    np.testing.assert_allclose(inst[-1], inst_target, atol=1e-6)
    # the robot's part was stretched to the instrument's time: the roll never ran at the wheels' limit
    roll_rate = np.abs(np.diff(inst[:, 0])) / PERIOD
    assert np.max(roll_rate) <= wheel_v * (1 + 1e-9)
    duration = (moving_i[-1] - moving_i[0] + 1) * PERIOD
    assert duration >= abs(inst_target[0] - start_inst[0]) / wheel_v


async def test_servo_cp_streams_small_pose_steps(sim: SimulatedCell, streaming: Gateway) -> None:
    rt = await homed(streaming)
    kin = arm_kinematics(sim.cell, "arm1")
    T = straight_instrument_pose(kin)
    for k in range(30):
        T = straight_instrument_pose(kin, depth=0.07 + 0.0005 * (k + 1))
        await rt.servo_cp(T)
        await ticks(rt, 4)
    for _ in range(200):
        if not rt.moving and rt.source == "stream":
            break
        await rt.servo_cp(T)
        await ticks(rt, 3)
    await wait_for(lambda: rt.source == "hold", "the stale stream to hold")
    ctl = sim.controllers["arm1"]
    await wait_for(lambda: bool(np.max(np.abs(ctl.q - rt.q_set)) < 1e-5), "the controller on the setpoint")
    await ticks(rt, 2)
    np.testing.assert_allclose(rt.status().measured_cp.tip.position, T[:3, 3], atol=1e-4)


async def test_cartesian_commands_that_cannot_be_done_name_the_field(gateway: Gateway) -> None:
    rt = gateway.arm("arm1")
    kin = arm_kinematics(gateway.cell, "arm1")
    with pytest.raises(StateConflict):
        await rt.servo_cp(straight_instrument_pose(kin))  # DISABLED
    rt = await homed(gateway)
    far = straight_instrument_pose(kin)
    far[:3, 3] += np.array([0.0, -2.0, 0.0])  # two metres down through the table
    with pytest.raises(KinematicsError) as info:
        await rt.move_cp(far)
    assert info.value.field == "pose"
    with pytest.raises(InvalidInput) as bad_jaw:
        await rt.servo_cp(straight_instrument_pose(kin), jaw=3.0)
    assert bad_jaw.value.field == "jaw"
    # A pose far from the current one is a jump for a stream.
    with pytest.raises(SetpointRejected) as jump:
        await rt.servo_cp(straight_instrument_pose(kin, depth=0.15))
    assert jump.value.rejection.code == "velocity"
    assert rt.source == "hold"


# -- instrument drives ----------------------------------------------------------------------------------


async def test_jaw_open_and_close_reach_the_drives(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await homed(gateway)
    lo, hi = load_cell("aramis").arm("arm1").instrument.jaw_limits  # type: ignore[union-attr]
    drives = sim.drives["arm1"]
    await rt.jaw(open=True)
    await wait_for(lambda: abs(instrument_joints_from_wheels(drives.wheels)[3] - hi) < 1e-3, "the jaw open")
    await wait_for(lambda: abs(rt.status().instrument.measured_js[3] - hi) < 1e-3, "measured jaw open")
    await rt.jaw(angle=0.5)
    await wait_for(lambda: abs(instrument_joints_from_wheels(drives.wheels)[3] - 0.5) < 1e-3, "the jaw at 0.5")
    await rt.jaw(open=False)
    await wait_for(lambda: abs(instrument_joints_from_wheels(drives.wheels)[3] - lo) < 1e-3, "the jaw closed")
    with pytest.raises(InvalidInput):
        await rt.jaw(angle=hi + 0.1)
    assert rt.state is OperatingState.ENABLED


async def test_a_silent_instrument_drive_faults_the_arm(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await homed(gateway)
    sim.drives["arm1"].faults.silent = True
    await wait_for(lambda: rt.state is OperatingState.FAULT, "FAULT")
    assert "instrument" in (rt.sm.fault or "")
    sim.drives["arm1"].faults.silent = False
    # While it was mute the drive may have latched its own fault (its watchdog, when the faulted arm
    # stopped feeding it); let that reach the gateway before the reset, as an operator would see it.
    drive_adapter = rt.channel.drive  # type: ignore[union-attr]
    await wait_for(
        lambda: sim.drives["arm1"].fault == DriveFault.NONE or drive_adapter.fault is not None,  # type: ignore[union-attr]
        "the drive's latched fault at the gateway",
    )
    await rt.reset()
    await rt.enable()
    await ticks(rt, 30)
    assert rt.state is OperatingState.ENABLED


async def test_simulation_only_instrument_joints_follow_the_setpoint(tmp_path: Path) -> None:
    gw = Gateway(load_cell("aramis"), settings(tmp_path, robot_gateway_simulation_only=True))
    await gw.start()
    try:
        rt = await homed(gw)
        assert rt.channel is not None and rt.channel.drive is None and rt.channel.force is None
        hi = load_cell("aramis").arm("arm1").instrument.jaw_limits[1]  # type: ignore[union-attr]
        await rt.jaw(open=True)
        await wait_for(lambda: abs(rt.channel.measured[3] - hi) < 1e-9, "the jaw open")  # type: ignore[union-attr]
        assert rt.status().measured_cf is None
    finally:
        await gw.stop()


# -- forces and tare ------------------------------------------------------------------------------------


async def mean_force(rt: ArmRuntime, n: int = 40) -> np.ndarray:
    """Mean of the newest basis-frame force over ``n`` ticks."""
    values = []
    for _ in range(n):
        await ticks(rt, 1)
        assert rt.channel is not None and rt.channel.force_newest is not None
        values.append(rt.channel.force_newest.copy())
    out: np.ndarray = np.mean(values, axis=0)
    return out


async def test_pressing_into_the_tissue_is_measured_and_tare_is_refused_while_pressed(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    rt = await homed(gateway)
    await wait_for(lambda: rt.status().measured_cf is not None, "forces")
    gateway.tare("arm1")  # nothing touches the instrument at home
    home_pose = straight_instrument_pose(arm_kinematics(sim.cell, "arm1"))
    await rt.move_cp(pressing_pose(0.004))
    await wait_for(lambda: not rt.sm.is_busy, "the move")
    ctl = sim.controllers["arm1"]
    await wait_for(lambda: bool(np.max(np.abs(ctl.q - rt.q_set)) < 1e-6), "the controller on the target")
    await wait_for(lambda: sim.world.state()["arms"]["arm1"]["contact"], "contact")
    await ticks(rt, 20)
    f_0 = await mean_force(rt)
    # Physics: a spring of stiffness k pressed 4 mm pushes back along the tissue normal; the gauges see
    # its part across the shaft (z_F, the flange's z axis, of the measured pose).
    tissue = sim.cell.world.tissue
    assert tissue is not None
    f_true = tissue.stiffness * 0.004 * np.asarray(tissue.normal)
    assert rt.T_0_F is not None
    z_F = rt.T_0_F[:3, 2]
    f_lateral = f_true - (f_true @ z_F) * z_F
    np.testing.assert_allclose(f_0, f_lateral, atol=0.05)
    assert np.linalg.norm(f_lateral) > 2 * TARE_MAX
    shown = np.asarray(rt.status().measured_cf.force)
    np.testing.assert_allclose(shown, f_lateral, atol=0.08)
    with pytest.raises(StateConflict) as refused:
        gateway.tare("arm1")
    assert refused.value.details["force"] > TARE_MAX
    # Lifted off again, the tare is accepted and the force reads about zero.
    await rt.move_cp(home_pose)
    await wait_for(lambda: not rt.sm.is_busy, "the move back")
    await wait_for(lambda: not sim.world.state()["arms"]["arm1"]["contact"], "no contact")
    await ticks(rt, 30)
    gateway.tare("arm1")
    assert np.linalg.norm(await mean_force(rt)) < 0.02


async def test_the_tare_foot_switch_resets_every_offset(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = gateway.arm("arm2")
    await wait_for(lambda: rt.status().measured_cf is not None, "forces")
    assert sim.switches is not None
    await wait_for(lambda: not gateway.estop_pressed or gateway.switch_status.name == "OK", "the switch box")
    before = gateway.last_tare
    sim.switches.set("tare", True)
    await wait_for(lambda: gateway.last_tare != before, "the tare")
    assert gateway.last_tare is not None and gateway.last_tare.startswith("ok")
    assert set(gateway.last_tare[4:].split(", ")) == {"arm1", "arm2", "arm3"}
    sim.switches.set("tare", False)


# -- REST -----------------------------------------------------------------------------------------------


@pytest.fixture
async def client(sim: SimulatedCell, tmp_path: Path, nats_url: str) -> AsyncIterator[httpx.AsyncClient]:
    cfg = settings(tmp_path, nats_url=nats_url, robot_gateway_port=0)
    async with served(cfg, sim.cell) as url, httpx.AsyncClient(base_url=url, timeout=10.0) as c:
        yield c


async def test_rest_cartesian_jaw_and_tare(client: httpx.AsyncClient) -> None:
    kin = arm_kinematics(load_cell("aramis"), "arm1")
    r = await client.post("/api/arms/arm1/servo_cp", json=pose_body(straight_instrument_pose(kin)))
    assert r.status_code == 409
    assert (await client.post("/api/arms/arm1/enable")).status_code == 200
    assert (await client.post("/api/arms/arm1/home")).status_code == 200
    for _ in range(500):
        body = (await client.get("/api/arms/arm1")).json()
        if body["is_homed"] and not body["is_busy"]:
            break
        await asyncio.sleep(0.01)
    assert body["measured_cp"]["tip"]["frame"] == "0" and len(body["instrument"]["measured_js"]) == 4
    r = await client.post("/api/arms/arm1/move_cp", json=pose_body(straight_instrument_pose(kin, depth=0.08)))
    assert r.status_code == 200, r.text
    bad = pose_body(straight_instrument_pose(kin))
    bad["pose"]["frame"] = "world"
    r = await client.post("/api/arms/arm1/servo_cp", json=bad)
    assert r.status_code == 422 and r.json()["field"] == "pose.frame"
    far = straight_instrument_pose(kin)
    far[1, 3] -= 2.0
    r = await client.post("/api/arms/arm1/servo_cp", json=pose_body(far))
    assert r.status_code == 422 and r.json()["field"] == "pose"
    r = await client.post("/api/arms/arm1/jaw", json={"open": True})
    assert r.status_code == 200
    r = await client.post("/api/arms/arm1/jaw", json={"angle": 9.0})
    assert r.status_code == 422 and r.json()["field"] == "angle"
    r = await client.post("/api/arms/arm1/jaw", json={})
    assert r.status_code == 422
    r = await client.post("/api/forces/tare", json={"arm": "arm2"})
    assert r.status_code == 200, r.text
    assert r.json()["count"] == 1 and r.json()["data"][0]["arm"] == "arm2"
    r = await client.post("/api/forces/tare", json={})
    assert r.status_code == 200 and r.json()["count"] == 3
    r = await client.post("/api/forces/tare", json={"arm": "arm4"})  # the endoscope has no gauges
    assert r.status_code == 422 and r.json()["field"] == "arm"
    paths = (await client.get("/openapi.json")).json()["paths"]
    assert {"/api/arms/{arm}/servo_cp", "/api/arms/{arm}/move_cp", "/api/arms/{arm}/jaw", "/api/forces/tare"} <= set(
        paths
    )


# -- NATS -----------------------------------------------------------------------------------------------


async def test_a_servo_jp_stream_is_followed_then_holds_and_its_samples_become_messages(
    sim: SimulatedCell, tmp_path: Path
) -> None:
    """The gateway's side of a streamed servo_jp (its messages parsed as the API process does, then applied),
    and the messages its samples make (as the API process's publisher builds them)."""
    gw = Gateway(sim.cell, settings(tmp_path, robot_gateway_stream_timeout=TOLERANT_TIMEOUT))
    await gw.start()

    async def send(data: bytes) -> None:
        # what services.robot_gateway.main does with a message of topics.arm_command("arm1")
        try:
            command = stream_command_adapter.validate_json(data)
        except ValidationError as exc:
            gw.stream_refused("arm1", stream_rejection("arm1", exc))
            return
        await gw.apply_stream("arm1", command)

    try:
        rt = await homed(gw)
        start = rt.q_set.copy()
        target = start.copy()
        # 3 mrad every 3 control cycles (0.33 rad/s): paced by the ticks, so a loaded test machine
        # whose loop runs late does not turn the stream into jumps.
        for _ in range(40):
            target = target + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.003])  # J6: on the port
            await send(json.dumps({"command": "servo_jp", "position": target.tolist()}).encode())
            await ticks(rt, 3)
        for _ in range(300):
            if np.array_equal(rt.q_set, target) and not rt.moving:
                break
            await send(json.dumps({"command": "servo_jp", "position": target.tolist()}).encode())
            await ticks(rt, 3)
        np.testing.assert_array_equal(rt.q_set, target)
        # Stop sending: the stream goes stale and the arm holds where it is.
        await wait_for(lambda: rt.source == "hold", "the hold")
        ctl = sim.controllers["arm1"]
        await wait_for(lambda: bool(np.max(np.abs(ctl.q - target)) < 1e-5), "the controller on the target")
        assert rt.stream_rejections == 0
        gw.take_samples()
        # A bad message is counted and published, not answered.
        beyond = target.copy()
        beyond[0] = sim.cell.arm("arm1").robot.joint_limits[0, 1] + 0.01
        await send(b'{"command": "servo_jp", "position": [1, 2]}')
        await send(b"not json")
        await send(json.dumps({"command": "servo_jp", "position": beyond.tolist()}).encode())
        assert rt.stream_rejections == 3 and rt.status().counters.stream_rejections == 3
        np.testing.assert_array_equal(rt.q_set, target)  # nothing moved on them
        await ticks(rt, 20)
        built = [message(kind, args) for kind, args in gw.take_samples()]
    finally:
        await gw.stop()
    by_subject: dict[str, list[Any]] = {}
    for subject, model in built:
        by_subject.setdefault(subject, []).append(model)
    rejections = by_subject[topics.arm_rejection("arm1")]
    assert len(rejections) == 3 and all(isinstance(r, CommandRejection) for r in rejections)
    assert all(r.arm == "arm1" and r.source == "stream" for r in rejections)
    assert rejections[1].code == "invalid"
    assert (rejections[2].code, rejections[2].joint, rejections[2].field) == ("joint_limit", 0, "position")
    poses = by_subject[topics.arm_measured_cp("arm1")]
    forces = by_subject[topics.arm_measured_cf("arm1")]
    joints = by_subject[topics.arm_measured_js("arm1")]
    assert len(poses) >= 5 and len(forces) >= 5 and len(joints) >= 10
    assert all(isinstance(p, ArmPoseSample) for p in poses) and poses[-1].tip.frame == "0"
    assert all(isinstance(f, ForceSample) and len(f.stamps) == len(f.force) >= 1 for f in forces)
    assert isinstance(joints[-1], ArmJointSample) and len(joints[-1].instrument) == 3
    np.testing.assert_allclose(joints[-1].measured, ctl.q, atol=1e-3)


def _append(into: list):  # type: ignore[no-untyped-def, type-arg]
    async def handler(model):  # type: ignore[no-untyped-def]
        into.append(model)

    return handler
