"""The gateway's safety rules against the simulated cell, with faults injected from the simulators.

Over the controllers' real sockets (MELFA data link and MXT, KUKA RSI, the
foot switches on CAN) and, for the REST client, uvicorn and a real NATS
server. The rules test_gateway.py already covers (rejected setpoints, the
silent controller, the emergency stop) are not repeated; here: a collision
found while arms move stops every arm, lost replies against a silent
controller, a controller reboot, the MXT watchdog while holding, pause and
resume, shutting the service down, a REST client that vanishes mid-stream,
a KUKA arm, and simulation only.

Expected values come from the cell files (limits, home postures), from the
collision model evaluated by the test itself, and from the simulators' own
records (their joints, alarms and event logs), never from the gateway's
arithmetic.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.device_sim.host import SimulatedCell
from services.device_sim.kuka import KukaRsiController
from services.device_sim.melfa import MelfaController
from services.device_sim.settings import DeviceSimSettings
from services.robot_gateway.arm import ArmRuntime
from services.robot_gateway.gateway import Gateway
from services.robot_gateway.settings import GatewaySettings
from shared.cell import CellConfig, arm_kinematics, home_postures, load_cell
from shared.collision.models import CellCollisionModel
from shared.errors import StateConflict
from shared.kinematics.chain import arm_joints_from_instrument_pose, straight_instrument_pose
from shared.kinematics.transforms import transform_from
from shared.schemas.state import ArmState, CommandRejection, OperatingState
from tests.services.robot_gateway.helpers import homed, tilted_about_port
from tests.waiting import free_udp_port, wait_for

PERIOD = 0.003  # the gateway's default control period (thesis 3.5)
SILENT_CYCLES = 20
# The MXT wire carries single precision; the simulated servo approaches its command asymptotically.
SETTLED = 1e-5


def settings(tmp_path: Path, **overrides: Any) -> GatewaySettings:
    return GatewaySettings(data_dir=tmp_path, robot_gateway_silent_cycles=SILENT_CYCLES, **overrides)


async def stop_gateway(gw: Gateway) -> None:
    """``gw.stop()`` with a deadline, so that a shutdown that hangs fails this test, not the whole run.

    Seen on Python 3.11: ``MelfaAdapter._stop_poller`` awaits a STATE poller whose cancellation
    ``asyncio.wait_for`` swallowed (the reply completed in the same loop iteration), forever.
    """
    try:
        await asyncio.wait_for(gw.stop(), 20.0)
    except TimeoutError:
        pytest.fail("Gateway.stop() did not return within 20 s")


@pytest.fixture
async def gateway(sim: SimulatedCell, tmp_path: Path) -> AsyncIterator[Gateway]:
    gw = Gateway(sim.cell, settings(tmp_path))
    await gw.start()
    try:
        yield gw
    finally:
        await stop_gateway(gw)


def melfa(sim: SimulatedCell, name: str) -> MelfaController:
    ctl = sim.controllers[name]
    assert isinstance(ctl, MelfaController)
    return ctl


async def ticks(rt: ArmRuntime, n: int) -> None:
    start = rt.ticks
    # A loaded host runs the ticks late (the grid restarts after each): allow for it.
    await wait_for(lambda: rt.ticks >= start + n, f"{n} control ticks of {rt.name}", timeout=5.0 + 0.02 * n)


async def settled(ctl: MelfaController | KukaRsiController, q: np.ndarray, tol: float = SETTLED) -> np.ndarray:
    """Wait until the simulated controller's joints stand on ``q``; its joints."""
    await wait_for(lambda: bool(np.max(np.abs(ctl.q - q)) < tol), f"{ctl.name} on its setpoint")
    return ctl.q.copy()


async def standing(ctl: MelfaController, rt: ArmRuntime, cycles: int = 30) -> None:
    """The arm stands: its setpoint stays put over ``cycles`` ticks and the controller stays on it.

    The simulated servo approaches its command asymptotically (command filter) and the MXT
    wire is single precision, so "on it" is within 1e-6 rad.
    """
    held = rt.q_set.copy()
    await settled(ctl, held, 1e-6)
    await ticks(rt, cycles)
    np.testing.assert_array_equal(rt.q_set, held)
    np.testing.assert_allclose(ctl.q, held, atol=1e-6)


def realtime_left_by_end(ctl: MelfaController) -> bool:
    return any(e.message == "real-time mode left: END" for e in ctl.log.events("info"))


# -- a collision found while the arms move stops every arm -------------------------------


def _towards(cell: CellConfig, arm: str, other: str) -> Callable[[float], np.ndarray]:
    """``arm``'s joints at ``s`` of the way from home towards ``other``'s finger pivot at home: a straight
    instrument from ``arm``'s port through the point ``s`` along the line between the two pivots (trocar
    and robot IK), so that the inserted shaft stays on its port all the way."""
    homes = home_postures(cell)
    k, k_other = arm_kinematics(cell, arm), arm_kinematics(cell, other)
    v0, v1 = straight_instrument_pose(k)[:3, 3], straight_instrument_pose(k_other)[:3, 3]

    def q(s: float) -> np.ndarray:
        v = v0 + s * (v1 - v0)
        x = (v - k.port) / np.linalg.norm(v - k.port)
        y = np.cross([0.0, 1.0, 0.0], x)
        y /= np.linalg.norm(y)
        T = transform_from(np.stack([x, y, np.cross(x, y)], axis=1), v)
        return np.asarray(arm_joints_from_instrument_pose(k, T, q_ref=homes[arm][0]).q)

    return q


class ApproachPlan:
    """arm1 and arm2 from home towards each other's finger pivot about their ports, ``s`` along both.

    ``s_star`` is where the two first collide when both are at the same ``s``
    (bisection on the test's own collision model). The stream's last step
    ``s[-1]`` lies just beyond it and every earlier step before it, so the pair
    of final setpoints collides while each final setpoint against the other
    arm's previous one does not: only the control tick, which sees both new
    setpoints, can find this collision, not the servo_jp call.
    """

    def __init__(self, cell: CellConfig, steps: int) -> None:
        self.cell = cell
        self.homes = home_postures(cell)
        self.model = CellCollisionModel.from_cell(cell)
        self.q1 = _towards(cell, "arm1", "arm2")
        self.q2 = _towards(cell, "arm2", "arm1")
        grid = np.linspace(0.0, 1.0, 81)
        # Steps a stream may take from rest and end at rest within the acceleration limit
        # (cell file): |dq| <= a_max dt^2, with a fifth to spare, at the steepest dq/ds on the way
        # (finite differences over the grid, and a half more to spare for the curvature between).
        a1 = np.asarray(cell.arm("arm1").max_joint_acceleration)
        a2 = np.asarray(cell.arm("arm2").max_joint_acceleration)
        slope1 = np.max(np.abs(np.diff([self.q1(x) for x in grid], axis=0)), axis=0) / (grid[1] - grid[0])
        slope2 = np.max(np.abs(np.diff([self.q2(x) for x in grid], axis=0)), axis=0) / (grid[1] - grid[0])
        self.ds = 0.5 * float(min(np.min(0.8 * a1 * PERIOD**2 / slope1), np.min(0.8 * a2 * PERIOD**2 / slope2)))
        first = next(i for i, s in enumerate(grid) if self.collides(s, s))
        lo, hi = float(grid[first - 1]), float(grid[first])
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if self.collides(mid, mid) else (mid, hi)
        self.s_star = hi
        end = self.s_star + 0.05 * self.ds
        self.s = end - self.ds * np.arange(steps, -1, -1)

    def collides(self, s1: float, s2: float) -> bool:
        return self.model.check(
            {**self.homes, "arm1": (self.q1(s1), self.homes["arm1"][1]), "arm2": (self.q2(s2), self.homes["arm2"][1])}
        ).collides


async def test_a_collision_found_while_two_arms_approach_stops_every_arm(
    sim: SimulatedCell, gateway: Gateway, monkeypatch: pytest.MonkeyPatch
) -> None:
    plan = ApproachPlan(sim.cell, steps=20)
    s = plan.s
    # The test's own premises, on the collision model: the pre-positioning moves are clear, every
    # stream step but the last is clear, and the last pair collides only with both arms on it.
    assert not any(plan.collides(x, 0.0) for x in np.linspace(0.0, s[0], 30))
    assert not any(plan.collides(s[0], x) for x in np.linspace(0.0, s[0], 30))
    assert not any(plan.collides(x, x) for x in s[:-1])
    assert plan.collides(s[-1], s[-1])
    assert not plan.collides(s[-1], s[-2]) and not plan.collides(s[-2], s[-1])

    arm1 = await homed(gateway, "arm1")
    arm2 = await homed(gateway, "arm2")
    arm3 = await homed(gateway, "arm3")
    # In pieces of a few degrees about the port: one joint move there would lever the shafts off their ports.
    for x in np.linspace(0.0, s[0], 9)[1:]:
        await arm1.move_jp(plan.q1(float(x)))
        await wait_for(lambda: not arm1.sm.is_busy, "arm1 pre-positioned")
        await arm2.move_jp(plan.q2(float(x)))
        await wait_for(lambda: not arm2.sm.is_busy, "arm2 pre-positioned")
    # arm3 turns its wrist far meanwhile: a long move that the stop must cut short.
    target3 = arm3.q_set.copy()
    target3[5] = math.radians(300.0)
    await arm3.move_jp(target3)
    stops: list[str] = []
    stop_all = gateway.stop_all

    def record(reason: str, *, fault: bool = False) -> None:
        stops.append(reason)
        stop_all(reason, fault=fault)

    monkeypatch.setattr(gateway, "stop_all", record)
    published: list[CommandRejection] = []
    monkeypatch.setattr(gateway, "emit_rejection", published.append)

    for k in range(1, len(s)):
        q1, q2 = plan.q1(s[k]), plan.q2(s[k])
        # No await between the two calls: both new setpoints reach the arms before either tick.
        await arm1.servo_jp(q1)
        await arm2.servo_jp(q2)
        if stops:
            break
        await wait_for(
            lambda q1=q1, q2=q2: (
                bool(stops) or (np.max(np.abs(arm1.q_set - q1)) < 1e-9 and np.max(np.abs(arm2.q_set - q2)) < 1e-9)
            ),
            f"stream step {k} written",
        )
        if stops:
            break
        await ticks(arm1, 1)  # the stream repeats the step once: both arms at rest before the next
    assert k == len(s) - 1, f"the gateway stopped the arms at step {k}, before they could collide"
    await wait_for(lambda: stops, "the collision stop")
    assert len(stops) == 1 and "would hit" in stops[0]
    assert "arm1/" in stops[0] and "arm2/" in stops[0]
    # The refused setpoint is published: nobody else hears of a tick's rejection.
    assert [(r.source, r.code) for r in published] == [("tick", "collision")]
    assert published[0].arm in ("arm1", "arm2") and published[0].reason in stops[0]

    await wait_for(lambda: all(rt.source == "hold" for rt in (arm1, arm2, arm3)), "every arm holding")
    assert not arm3.sm.is_busy and abs(arm3.q_set[5] - target3[5]) > 0.5  # stopped on its way
    assert all(rt.state is OperatingState.ENABLED for rt in (arm1, arm2, arm3))  # a stop, not a fault
    for rt in (arm1, arm2, arm3):
        await standing(melfa(sim, rt.name), rt)
    final = {name: (melfa(sim, name).q, plan.homes[name][1]) for name in plan.homes}
    assert not plan.model.check(final).collides
    assert not plan.model.check({n: (gateway.arm(n).q_set, plan.homes[n][1]) for n in plan.homes}).collides


# -- lost replies and silence ----------------------------------------------------------------


async def test_dropped_replies_do_not_fault_the_arm(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await homed(gateway)
    adapter: Any = rt.adapter
    ctl = melfa(sim, "arm1")
    ctl.faults.drop_rate = 0.3
    sent, replies = adapter.sent, adapter.replies
    step = 0.4 * math.radians(300) * PERIOD**2  # from rest and back within a_max (cell file)
    q = rt.q_set.copy()
    for _ in range(150):  # a slow stream, then a hold: ~1 s under the drops
        q[5] += step  # J6: the inserted shaft turns on its port
        await rt.servo_jp(q)
        await ticks(rt, 1)
    await ticks(rt, 150)
    lost = (adapter.sent - sent) - (adapter.replies - replies)
    assert lost > 0.15 * (adapter.sent - sent), "the fault injection lost too few replies to mean anything"
    assert rt.state is OperatingState.ENABLED and rt.sm.fault is None
    assert ctl.alarm is None and ctl.realtime
    ctl.faults.drop_rate = 0.0
    await standing(ctl, rt)


async def test_a_silent_controller_faults_the_arm_after_the_configured_cycles(
    sim: SimulatedCell, gateway: Gateway, monkeypatch: pytest.MonkeyPatch
) -> None:
    rt = await homed(gateway)
    fault_ticks: list[int] = []
    emit = gateway.emit_state

    def record(state: ArmState) -> None:
        if state.arm == "arm1" and state.state is OperatingState.FAULT:
            fault_ticks.append(rt.ticks)
        emit(state)

    monkeypatch.setattr(gateway, "emit_state", record)
    await ticks(rt, 5)
    silenced_at = rt.ticks
    # On a loaded machine the reply of the last tick may still be overdue here;
    # those reads already count as silent ones.
    overdue = rt.reading_missed
    melfa(sim, "arm1").faults.silent = True
    await wait_for(lambda: rt.state is OperatingState.FAULT, "FAULT")
    assert fault_ticks, "the FAULT state was not published"
    # At most one reply was on its way when the controller fell silent.
    assert SILENT_CYCLES - overdue <= fault_ticks[0] - silenced_at <= SILENT_CYCLES + 2
    assert "silent" in (rt.sm.fault or "")


# -- a controller reboot ----------------------------------------------------------------------


async def test_a_controller_restart_faults_the_arm_until_reset_and_enable(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await homed(gateway)
    ctl = melfa(sim, "arm1")
    await ctl.restart()
    await wait_for(lambda: rt.state is OperatingState.FAULT, "FAULT after the reboot")
    assert not ctl.realtime and not ctl.servo_on
    with pytest.raises(StateConflict):
        await rt.servo_jp(rt.q_set)
    with pytest.raises(StateConflict):
        await rt.move_jp(rt.q_set)
    with pytest.raises(StateConflict):
        await rt.enable()
    await rt.reset()
    assert rt.state is OperatingState.DISABLED
    await rt.enable()
    assert rt.state is OperatingState.ENABLED and ctl.realtime and ctl.servo_on
    # Homing survives the reboot (absolute encoders): the arm moves again.
    target = tilted_about_port("arm1", 3.0, axis="z")  # the inserted shaft stays on its port
    await rt.move_jp(target)
    await wait_for(lambda: not rt.sm.is_busy, "the move after the reboot")
    np.testing.assert_allclose(await settled(ctl, target), target, atol=SETTLED)
    assert rt.state is OperatingState.ENABLED


# -- the MXT watchdog while holding -----------------------------------------------------------


async def test_the_mxt_watchdog_never_trips_while_an_enabled_arm_waits_for_commands(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    rt = gateway.arm("arm1")
    ctl = melfa(sim, "arm1")
    await rt.enable()
    cycles = ctl.cycles
    await ticks(rt, 600)  # about two seconds at 3 ms
    # The watchdog was armed (the gateway's MOVEs reached it) and ran through the wait.
    assert ctl.cycles - cycles > 10 * ctl.watchdog_cycles
    assert ctl.alarm is None and ctl.realtime and ctl.servo_on
    assert not ctl.log.events("alarm")
    assert rt.state is OperatingState.ENABLED


# -- pause and resume -------------------------------------------------------------------------


async def test_pause_stops_a_running_move_and_resume_reaches_its_target(sim: SimulatedCell, gateway: Gateway) -> None:
    rt = await homed(gateway)
    ctl = melfa(sim, "arm1")
    target = rt.q_set + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.5])  # J6: the shaft turns on its port
    await rt.move_jp(target)
    await ticks(rt, 40)
    await rt.pause()
    assert rt.state is OperatingState.PAUSED and rt.sm.is_busy
    await wait_for(lambda: rt.source == "hold", "the paused arm standing")
    await standing(ctl, rt)
    assert abs(ctl.q[5] - target[5]) > 0.1  # it stopped on the way
    await rt.resume()
    assert rt.state is OperatingState.ENABLED
    await wait_for(lambda: not rt.sm.is_busy, "the resumed move to end", timeout=10.0)
    np.testing.assert_allclose(await settled(ctl, target), target, atol=SETTLED)


# -- shutting the service down -----------------------------------------------------------------


async def test_stopping_the_gateway_stops_every_arm_and_leaves_the_realtime_modes(
    sim: SimulatedCell, tmp_path: Path
) -> None:
    gw = Gateway(sim.cell, settings(tmp_path))
    await gw.start()
    try:
        arm1 = await homed(gw, "arm1")
        arm2 = await homed(gw, "arm2")
        await gw.arm("arm3").enable()
        await gw.arm("arm4").enable()
        target = arm1.q_set + np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1.5])  # J6: on the port
        await arm1.move_jp(target)
        q = arm2.q_set.copy()
        for _ in range(20):  # arm2 streaming when the service goes down
            q[5] += 0.8 * math.radians(600) * PERIOD**2
            await arm2.servo_jp(q)
            await ticks(arm2, 1)
        assert arm1.sm.is_busy and arm2.source == "stream"
    finally:
        await stop_gateway(gw)
    for name in ("arm1", "arm2", "arm3", "arm4"):
        ctl = melfa(sim, name)
        status = ctl.status()
        assert not status["servo_on"] and not status["realtime"], name
        assert status["alarm"] is None, f"{name}: {status['alarm']}"  # no watchdog: the mode was left on purpose
        assert realtime_left_by_end(ctl), name
        q = ctl.q
        cycles = ctl.ccount
        await wait_for(lambda ctl=ctl, cycles=cycles: ctl.ccount >= cycles + 10, f"{name} controller cycles")
        np.testing.assert_array_equal(ctl.q, q)
    assert abs(melfa(sim, "arm1").q[5] - target[5]) > 0.1  # arm1 was stopped, not driven to the end


# -- a KUKA arm (EndoPAR cell) ------------------------------------------------------------------


async def test_a_kuka_arm_enables_moves_and_disables_through_the_gateway(tmp_path: Path) -> None:
    # The whole cell shares this test's event loop, whose round trip for the RSI datagrams can
    # exceed the 4 ms cycle on a loaded host (every CAN node hears every amplifier frame): a
    # slower RSI cycle and a generous max_late keep RSI running; the protocol is the same.
    sim_settings = DeviceSimSettings(data_dir=tmp_path, device_sim_rsi_cycle=0.012, device_sim_rsi_max_late=50)
    sim = SimulatedCell(load_cell("endopar"), sim_settings, ephemeral=True)
    await sim.start()
    try:
        data = sim.cell.model_dump()
        for arm in data["arms"]:
            if arm["controller"]["protocol"] == "kuka-rsi":
                # The adapter binds the sensor port and tells the controller (SENSOR): a free one here.
                arm["controller"]["port"] = free_udp_port()
        gw = Gateway(CellConfig.model_validate(data), settings(tmp_path))
        await gw.start()
        try:
            ctl = sim.controllers["kuka_right"]
            assert isinstance(ctl, KukaRsiController)
            rt = await homed(gw, "kuka_right")
            assert ctl.state == "running"
            home = home_postures(sim.cell)["kuka_right"][0]
            # The wire carries 4 decimals of a degree.
            np.testing.assert_allclose(await settled(ctl, home, 1e-4), home, atol=1e-4)
            target = tilted_about_port("kuka_right", 3.0, axis="z", cell="endopar")  # on its port
            await rt.move_jp(target)
            await wait_for(lambda: not rt.sm.is_busy, "the KUKA move")
            np.testing.assert_allclose(await settled(ctl, target, 1e-4), target, atol=1e-4)
            await rt.disable()
            assert rt.state is OperatingState.DISABLED
            assert ctl.state == "idle" and ctl.alarm is None
            q = ctl.q
            cycles = rt.ticks
            await ticks(rt, 20)
            assert rt.ticks > cycles
            np.testing.assert_array_equal(ctl.q, q)
        finally:
            await stop_gateway(gw)
    finally:
        await sim.stop()


# -- simulation only ---------------------------------------------------------------------------


async def test_simulation_only_moves_nothing_in_the_simulator(sim: SimulatedCell, tmp_path: Path) -> None:
    before = {name: c.q for name, c in sim.controllers.items()}
    gw = Gateway(sim.cell, settings(tmp_path, robot_gateway_simulation_only=True))
    await gw.start()
    try:
        rt = await homed(gw, "arm1")
        target = tilted_about_port("arm1", 3.0, axis="z")  # the inserted shaft stays on its port
        await rt.move_jp(target)
        await wait_for(lambda: not rt.sm.is_busy, "the simulated move")
        await ticks(rt, 2)
        np.testing.assert_array_equal(rt.measured, target)  # the gateway's own picture moved
        q = rt.q_set.copy()
        for _ in range(20):
            q[5] += 0.8 * math.radians(300) * PERIOD**2
            await rt.servo_jp(q)
            await ticks(rt, 1)
    finally:
        await stop_gateway(gw)
    for name, ctl in sim.controllers.items():
        assert isinstance(ctl, MelfaController)
        np.testing.assert_array_equal(ctl.q, before[name])
        status = ctl.status()
        assert status["cycles"] == 0 and not status["realtime"] and not status["servo_on"], name
        assert not status["operation_rights"], name
        assert not ctl.log.events("reject"), name  # nothing was even sent to it
