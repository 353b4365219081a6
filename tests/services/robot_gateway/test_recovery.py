"""Faults that recover: every fault the simulated cell can inject, end to end, without restarting anything.

For each fault: enable and home an arm, inject the fault at the simulated
device, wait for FAULT with a reason that names the cause, clear the fault at
the device (release the button, plug the cable back in), reset, enable, home,
move, and check with the simulated controller's own joints that the arm
reached its target. Then the force limit: the tip pressed into the world
model's tissue until the measured force passes the cell file's limit.

One simulated cell and one gateway serve the whole module, in one event loop
(the cases run one after the other on the same processes, which is the point:
a fault must never need a restart). Each case begins from an enabled, homed
arm of its own making, so a case that fails leaves a FAULT to the next one
only if its recovery failed, which is then what the next case reports.

Expected values come from the cell file (home postures, the force limit),
the tissue's physics and the simulators' records (their joints, alarms,
logs and the world's gauge forces), never from the gateway's arithmetic.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import pytest_asyncio

from services.device_sim.host import SimulatedCell
from services.device_sim.melfa import MelfaController
from services.device_sim.settings import DeviceSimSettings
from services.robot_gateway.adapters.base import Status
from services.robot_gateway.arm import ArmRuntime
from services.robot_gateway.gateway import Gateway
from services.robot_gateway.settings import GatewaySettings
from shared.cell import CellConfig, arm_kinematics, home_postures, load_cell
from shared.errors import HardwareError, StateConflict
from shared.kinematics.chain import straight_instrument_pose
from shared.schemas.state import OperatingState
from tests.waiting import wait_for

pytestmark = pytest.mark.asyncio(loop_scope="module")

ARM = "arm1"
SILENT_CYCLES = 20
# The MXT wire carries single precision; the simulated servo approaches its command asymptotically.
SETTLED = 1e-5
#: The force limit of ARM in this module's cell, N: the tip passes it 1.7 cm into the tissue, where the
#: cell file's 6 N would need 5 cm (the gauges feel only the spring's part across the shaft).
FORCE_LIMIT = 2.0
#: N about the limit within which the gauges (0.02 N noise, the tare, the message's rounding) may read either side.
NOISE_MARGIN = 0.1
#: The move after each recovery, from home (small: the cases share the module's time).
# The roll about the shaft (J6): the inserted instrument stays on its port (shared.safety.port).
STEP = np.array([0.0, 0.0, 0.0, 0.0, 0.0, -0.3])


def module_cell() -> CellConfig:
    """The ARAMIS cell with ARM's force limit at ``FORCE_LIMIT`` and a tissue without friction.

    Without friction the force across the shaft of a tip pressed along it is the tissue spring's (and
    damper's) alone, so the test can say by the spring where the force passes the limit; with it, the
    friction of a tip sliding in takes most of that force away and gives it back when the tip stops.
    """
    data = load_cell("aramis").model_dump()
    for arm in data["arms"]:
        if arm["name"] == ARM:
            arm["instrument"]["force_sensor"]["max_force"] = FORCE_LIMIT
    data["world"]["tissue"]["friction"] = 0.0
    return CellConfig.model_validate(data)


@dataclass
class Rig:
    sim: SimulatedCell
    gateway: Gateway

    @property
    def rt(self) -> ArmRuntime:
        return self.gateway.arm(ARM)

    @property
    def ctl(self) -> MelfaController:
        ctl = self.sim.controllers[ARM]
        assert isinstance(ctl, MelfaController)
        return ctl


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def rig(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[Rig]:
    tmp: Path = tmp_path_factory.mktemp("recovery")
    sim = SimulatedCell(module_cell(), DeviceSimSettings(data_dir=tmp), ephemeral=True)
    await sim.start()
    try:
        gw = Gateway(sim.cell, GatewaySettings(data_dir=tmp, robot_gateway_silent_cycles=SILENT_CYCLES))
        await gw.start()
        try:
            yield Rig(sim, gw)
        finally:
            await gw.stop()
    finally:
        await sim.stop()


async def ticks(rt: ArmRuntime, n: int) -> None:
    start = rt.ticks
    # A loaded host runs the ticks late (the grid restarts after each): allow for it.
    await wait_for(lambda: rt.ticks >= start + n, f"{n} control ticks of {rt.name}", timeout=5.0 + 0.02 * n)


async def settled(ctl: MelfaController, q: np.ndarray, tol: float = SETTLED) -> np.ndarray:
    """Wait until the simulated controller's joints stand on ``q``; its joints."""
    await wait_for(lambda: bool(np.max(np.abs(ctl.q - q)) < tol), f"{ctl.name} on {q.round(4).tolist()}")
    return ctl.q.copy()


async def enabled_and_homed(rig: Rig) -> ArmRuntime:
    """Enable ARM (if it is not) and home it; the simulated controller stands at the cell's home posture."""
    rt = rig.rt
    if rig.gateway.estop_pressed:
        await wait_for(lambda: not rig.gateway.estop_pressed, "the emergency stop released")
    await rt.enable()
    await rt.home()
    await wait_for(lambda: rt.sm.is_homed and not rt.sm.is_busy, f"{ARM} homed", timeout=10.0)
    home = home_postures(rig.sim.cell)[ARM][0]
    np.testing.assert_allclose(await settled(rig.ctl, home), home, atol=SETTLED)
    return rt


async def reset_enable_home_move(rig: Rig) -> None:
    """The recovery: reset, enable, home, move_jp; the simulated controller reaches the target."""
    rt, ctl = rig.rt, rig.ctl
    # A switch box heard again releases the emergency stop with its next frame.
    await wait_for(lambda: not rig.gateway.estop_pressed, "the emergency stop released")
    await rt.reset()
    assert rt.state is OperatingState.DISABLED and rt.sm.fault is None
    assert ctl.alarm is None, ctl.alarm
    await enabled_and_homed(rig)
    target = home_postures(rig.sim.cell)[ARM][0] + STEP
    await rt.move_jp(target)
    await wait_for(lambda: not rt.sm.is_busy, "the move after the recovery", timeout=10.0)
    np.testing.assert_allclose(await settled(ctl, target), target, atol=SETTLED)
    # Still enabled a while later: nothing left over from the fault trips it again.
    await ticks(rt, 60)
    assert rt.state is OperatingState.ENABLED, rt.sm.fault
    assert ctl.alarm is None and ctl.realtime and ctl.servo_on
    assert rt.channel is not None and rt.channel.drive_active
    np.testing.assert_allclose(ctl.q, target, atol=SETTLED)


# -- the faults --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Fault:
    """One fault: how to inject it at the device, how to clear it there, and what FAULT must say."""

    inject: Callable[[Rig], None]
    clear: Callable[[Rig], None]
    reason: str  # a regular expression the FAULT reason must match
    #: How long the fault may take to be seen, s.
    timeout: float = 5.0


def _silent(rig: Rig, on: bool) -> None:
    rig.ctl.faults.silent = on


def _drop_all(rig: Rig, on: bool) -> None:
    rig.ctl.faults.drop_rate = 1.0 if on else 0.0


def _drives_deaf(rig: Rig, on: bool) -> None:
    rig.sim.drives[ARM].faults.deaf = on


def _bus_off(rig: Rig) -> None:
    rig.sim.drives[ARM].bus_off()


def _recover(rig: Rig) -> None:
    rig.sim.drives[ARM].recover()


def _switch_box_silent(rig: Rig, on: bool) -> None:
    assert rig.sim.switches is not None
    rig.sim.switches.faults.silent = on


def _amplifier_silent(rig: Rig, on: bool) -> None:
    rig.sim.amplifiers[ARM].faults.silent = on


def _nothing(rig: Rig) -> None:
    """Nothing to clear at the device: a latched alarm is cleared by the reset (RSTALRM)."""


FAULTS = {
    "controller silent": Fault(
        lambda r: _silent(r, True), lambda r: _silent(r, False), rf"controller silent for {SILENT_CYCLES} cycles"
    ),
    "dropped replies": Fault(
        lambda r: _drop_all(r, True), lambda r: _drop_all(r, False), rf"controller silent for {SILENT_CYCLES} cycles"
    ),
    # The drives hear no command: their own 100 ms watchdog latches (the gateway still feeds them).
    "drive watchdog": Fault(
        lambda r: _drives_deaf(r, True), lambda r: _drives_deaf(r, False), r"instrument drive fault: command watchdog"
    ),
    "CAN bus-off": Fault(_bus_off, _recover, r"instrument drive disconnected \(CAN bus-off\)"),
    "controller e-stop": Fault(
        lambda r: r.ctl.emergency_stop(True),
        lambda r: r.ctl.emergency_stop(False),
        r"controller fault: \d{4}: Emergency stop",
    ),
    "joint-limit alarm": Fault(
        lambda r: r.ctl.joint_limit_alarm(3), _nothing, r"controller fault: \d{4}: Joint out of range: J3"
    ),
    # The force limit's watchdog: a force nobody measures is a force nobody limits.
    "amplifier silent": Fault(
        lambda r: _amplifier_silent(r, True),
        lambda r: _amplifier_silent(r, False),
        r"force sensor silent for \d+ ms; the force limit cannot be judged",
    ),
    # The switch box's fail-safe: its silence counts as the emergency stop pressed.
    "switch box silent": Fault(
        lambda r: _switch_box_silent(r, True),
        lambda r: _switch_box_silent(r, False),
        r"emergency stop \(the foot-switch box is silent\)",
    ),
}


@pytest.mark.parametrize("name", list(FAULTS))
async def test_a_fault_is_reported_cleared_at_the_device_reset_and_the_arm_moves_again(rig: Rig, name: str) -> None:
    fault = FAULTS[name]
    rt = await enabled_and_homed(rig)
    fault.inject(rig)
    try:
        await wait_for(lambda: rt.state is OperatingState.FAULT, f"FAULT after {name}", timeout=fault.timeout)
        assert re.search(fault.reason, rt.sm.fault or ""), rt.sm.fault
        if name == "switch box silent":
            # the gateway knows why its emergency stop is pressed: the box's frames stopped
            assert rig.gateway.switch_status is Status.NO_REPLY
    finally:
        fault.clear(rig)
    await reset_enable_home_move(rig)


async def test_an_arm_whose_amplifier_is_silent_is_not_enabled_and_is_once_it_sends_again(rig: Rig) -> None:
    rt = await enabled_and_homed(rig)
    _amplifier_silent(rig, True)
    try:
        await wait_for(lambda: rt.state is OperatingState.FAULT, "FAULT for the silent amplifier")
        # stopped where it stood: nothing was moving, and nothing moves after
        await rt.reset()
        with pytest.raises(HardwareError) as refused:
            await rt.enable()
        assert refused.value.field == "force_sensor" and "force sensor silent" in refused.value.message
        assert rt.state is OperatingState.DISABLED and not rig.ctl.realtime
        assert rt.channel is not None and not rt.channel.drive_active
    finally:
        _amplifier_silent(rig, False)
    await wait_for(lambda: rt.channel is not None and rt.channel.force_silence(time.monotonic()) is None, "values")
    await enabled_and_homed(rig)
    target = home_postures(rig.sim.cell)[ARM][0] + STEP
    await rt.move_jp(target)
    await wait_for(lambda: not rt.sm.is_busy, "the move after the recovery", timeout=10.0)
    np.testing.assert_allclose(await settled(rig.ctl, target), target, atol=SETTLED)
    assert rt.state is OperatingState.ENABLED, rt.sm.fault


# -- the force limit ---------------------------------------------------------------------------------


def pressing_pose(cell: CellConfig, depth: float) -> np.ndarray:
    """ARM's straight instrument with its tip (V plus the jaw along the shaft) ``depth`` m inside the tissue."""
    kin = arm_kinematics(cell, ARM)
    assert cell.world.tissue is not None
    tissue_y = cell.world.tissue.point[1]
    T = straight_instrument_pose(kin)
    shaft = T[:3, 0]
    inst = cell.arm(ARM).instrument
    assert inst is not None
    tip_y = T[1, 3] + inst.jaw_length * shaft[1]
    # home_postures puts V 0.07 m past the port (its default depth)
    return straight_instrument_pose(kin, depth=0.07 + (tissue_y - depth - tip_y) / shaft[1])


def lateral_force_at(cell: CellConfig, rt: ArmRuntime, depth: float) -> float:
    """The tissue spring's force across the shaft with the tip ``depth`` m in, N (the gauges see only that part)."""
    tissue = cell.world.tissue
    assert tissue is not None and rt.T_0_F is not None
    f = tissue.stiffness * depth * np.asarray(tissue.normal)
    z_F = rt.T_0_F[:3, 2]
    return float(np.linalg.norm(f - (f @ z_F) * z_F))


async def standing(ctl: MelfaController, cycles: int = 30) -> np.ndarray:
    """The simulated controller's joints stay put over ``cycles`` of its own cycles; they."""
    q = ctl.q
    start = ctl.ccount
    await wait_for(lambda: ctl.ccount >= start + cycles, f"{cycles} cycles of {ctl.name}")
    np.testing.assert_array_equal(ctl.q, q)
    return q


def _force_in(reason: str) -> tuple[float, float]:
    """The force and the limit a force-limit FAULT names, N."""
    m = re.fullmatch(r"force limit: \|F\| = (\d+\.\d\d) N > (\d+\.\d\d) N.*", reason)
    assert m, reason
    return float(m.group(1)), float(m.group(2))


def tip_depth(sim: SimulatedCell) -> float:
    return float(sim.world.state()["arms"][ARM]["depth"])


async def press(rig: Rig, start: float, until: float) -> list[float]:
    """Stream ARM's tip into the tissue from ``start`` m deep at 2 cm/s, a surgeon's pace, until the arm refuses.

    Returns the world's gauge force |F| (N) at each of its updates meanwhile.
    """
    rt, sim = rig.rt, rig.sim
    gauge: list[float] = []
    update = sim.world.update

    def recorded(*args: Any) -> None:
        update(*args)
        gauge.append(math.hypot(*sim.world.gauge_force(ARM)))

    sim.world.update = recorded  # type: ignore[method-assign]
    try:
        depth = start
        while depth < until:
            depth += 2e-4
            try:
                await rt.servo_cp(pressing_pose(sim.cell, depth))
            except StateConflict:
                break  # stopping for the fault: the stream is refused
            await ticks(rt, 3)
        await wait_for(lambda: rt.state is OperatingState.FAULT, "the force fault")
    finally:
        sim.world.update = update  # type: ignore[method-assign]
    return gauge


async def test_a_force_above_the_limit_stops_the_arm_and_reset_and_enable_recover(rig: Rig) -> None:
    cell, sim = rig.sim.cell, rig.sim
    sensor = cell.arm(ARM).instrument.force_sensor  # type: ignore[union-attr]
    assert sensor is not None and sensor.max_force == FORCE_LIMIT
    rt = await enabled_and_homed(rig)
    # Just above the tissue, where nothing touches the instrument yet: the force offset is taken there.
    await rt.move_cp(pressing_pose(cell, -0.002))
    await wait_for(lambda: not rt.sm.is_busy, "the move done")
    # the simulated servo follows the setpoint with its lag (a loaded machine lengthens it): the tip settles
    # above the tissue, where nothing touches the instrument
    await wait_for(lambda: tip_depth(sim) == 0.0, "the tip above the tissue")
    await wait_for(lambda: rt.channel is not None and rt.channel.force_newest is not None, "forces")
    rig.gateway.tare(ARM)
    # By the tissue's own spring the force across the shaft passes the limit ``at_limit`` deep.
    at_limit = FORCE_LIMIT / lateral_force_at(cell, rt, 1.0)
    seen = await press(rig, -0.002, 3.0 * at_limit)
    measured, limit = _force_in(rt.sm.fault or "")
    assert limit == FORCE_LIMIT and measured >= FORCE_LIMIT  # rounded in the message
    # A force the gauges carried (to the noise, the tare and the message's rounding): no more than the
    # largest the world produced.
    assert measured <= max(seen) + 0.1
    # Stopped under control: the controller was left in order (no alarm of its own), its joints stand,
    # with the tip at the depth where the spring passes the limit (to what the arm travels in the
    # gateway's reaction and its stop: a few ticks at 2 cm/s; the gauges lag the world a little).
    await wait_for(lambda: not rig.ctl.servo_on, "the controller's servo off")
    q = await standing(rig.ctl)
    assert rig.ctl.alarm is None and not rig.ctl.realtime
    stopped_at = tip_depth(sim)
    assert 0.9 * at_limit < stopped_at < at_limit + 0.004, (stopped_at, at_limit)

    # Reset and enable with the tip still pressed: the arm holds where it stands, and the force may only fall
    # from there. The arm stops where the spring alone is at the limit, to a few hundredths of a newton (2.009 N
    # measured here), so the gauges (0.02 N noise) may read the resting force on either side of it: a force
    # fault again on the enable is right within that noise of the limit, and with a stop that came late (a
    # stalled tick on a loaded machine) beyond it; under it, the enable must hold.
    at_rest = math.hypot(*sim.world.gauge_force(ARM))
    await rt.reset()
    await rt.enable()
    await ticks(rt, 30)
    if at_rest > FORCE_LIMIT + NOISE_MARGIN or (
        at_rest >= FORCE_LIMIT - NOISE_MARGIN and rt.state is OperatingState.FAULT
    ):
        assert rt.state is OperatingState.FAULT and (rt.sm.fault or "").startswith("force limit"), rt.sm.fault
        return
    assert rt.state is OperatingState.ENABLED, (rt.sm.fault, at_rest)
    np.testing.assert_allclose(rig.ctl.q, q, atol=SETTLED)
    # Pressing on from there is stopped again, within a few millimetres.
    await press(rig, stopped_at, stopped_at + 0.02)
    assert (rt.sm.fault or "").startswith("force limit: |F| = "), rt.sm.fault
    await wait_for(lambda: not rig.ctl.servo_on, "the controller's servo off")
    assert tip_depth(sim) < stopped_at + 0.004
    # Withdrawing is allowed: reset, enable, home lifts the tip off the tissue.
    await rt.reset()
    await enabled_and_homed(rig)
    assert tip_depth(sim) == 0.0
    await ticks(rt, 30)
    assert rt.state is OperatingState.ENABLED, rt.sm.fault
