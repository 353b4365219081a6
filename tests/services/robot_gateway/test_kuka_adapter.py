"""The KUKA RSI adapter against the simulated controller, over real UDP and TCP sockets on 127.0.0.1."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable

import numpy as np
import pytest

from services.device_sim.kuka import KukaRsiController
from services.robot_gateway.adapters.base import Lifecycle, RobotInterface, Status
from services.robot_gateway.adapters.kuka import KukaRsiAdapter
from shared.errors import CommsTimeout, HardwareError, StateConflict
from shared.kinematics.robots import KUKA_KR6_2

Q0 = np.radians([10.0, -20.0, 30.0, 0.0, 45.0, 0.0])
V_MAX = np.radians([45.0, 45.0, 45.0, 90.0, 90.0, 120.0])
A_MAX = np.radians([200.0, 200.0, 200.0, 400.0, 400.0, 600.0])
# The wire carries 4 decimals of a degree: 5e-5 deg of rounding each way.
WIRE_TOL = np.radians(1e-4)


async def wait_until(predicate: Callable[[], bool], timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met before the deadline")
        await asyncio.sleep(0.002)


@pytest.fixture
async def controller() -> AsyncIterator[KukaRsiController]:
    # The adapter announces its address with SENSOR; a generous max_late keeps a loaded test host from stopping RSI.
    ctrl = KukaRsiController(
        "kuka_test", KUKA_KR6_2, V_MAX, A_MAX, sensor_host="127.0.0.1", sensor_port=0, q0=Q0, max_late=50
    )
    await ctrl.start()
    yield ctrl
    await ctrl.stop()


@pytest.fixture
async def adapter(controller: KukaRsiController) -> AsyncIterator[KukaRsiAdapter]:
    a = KukaRsiAdapter("kuka_test", program_port=controller.program_port, timeout=1.0)
    yield a
    await a.shutdown()


async def active(adapter: KukaRsiAdapter) -> None:
    await adapter.configure()
    await adapter.activate()


async def test_start_up_configures_activates_and_reports_the_axes(
    controller: KukaRsiController, adapter: KukaRsiAdapter
) -> None:
    assert isinstance(adapter, RobotInterface)
    assert adapter.sensor_address is None
    await adapter.configure()
    assert adapter.lifecycle is Lifecycle.INACTIVE
    assert adapter.sensor_address is not None and adapter.sensor_address[1] > 0
    assert controller.sensor_address == adapter.sensor_address
    reading = adapter.read(0.0, 0.003)
    assert reading.status is Status.NOT_ACTIVE
    assert np.allclose(reading.position, Q0, atol=WIRE_TOL)  # from STATE
    assert not controller.running
    await adapter.activate()
    assert adapter.lifecycle is Lifecycle.ACTIVE and controller.running
    await wait_until(lambda: adapter.read(0.0, 0.003).status is Status.OK)
    reading = adapter.read(0.0, 0.003)
    assert np.allclose(reading.position, Q0, atol=WIRE_TOL)
    assert reading.counter > 0 and reading.counter % 4 == 0
    # Holding still before the first write: zero corrections, nothing moves.
    await wait_until(lambda: controller.cycles >= 20)
    assert np.allclose(controller.q, Q0, atol=WIRE_TOL)


async def test_write_is_refused_unless_active_and_finite(
    controller: KukaRsiController, adapter: KukaRsiAdapter
) -> None:
    assert adapter.write(0.0, 0.003, Q0) is Status.NOT_ACTIVE
    await adapter.configure()
    assert adapter.write(0.0, 0.003, Q0) is Status.NOT_ACTIVE
    await adapter.activate()
    assert adapter.write(0.0, 0.003, np.zeros(5)) is Status.INVALID
    bad = Q0.copy()
    bad[2] = np.nan
    assert adapter.write(0.0, 0.003, bad) is Status.INVALID
    assert adapter.write(0.0, 0.003, np.full(6, np.inf)) is Status.INVALID
    await wait_until(lambda: controller.cycles >= 20)
    assert np.allclose(controller.q, Q0, atol=WIRE_TOL)


async def test_a_ramp_streamed_at_3_ms_is_followed_on_the_4_ms_cycle(
    controller: KukaRsiController, adapter: KukaRsiAdapter
) -> None:
    await active(adapter)
    rate = np.radians([10.0, 0.0, -8.0, 0.0, 0.0, 20.0])  # well below the axes' v_max
    duration = 0.4
    limits = KUKA_KR6_2.joint_limits
    seen: list[tuple[int, np.ndarray]] = []
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < duration:
        reading = adapter.read(t, 0.003)
        if reading.fresh:
            seen.append((reading.counter, reading.position.copy()))
        assert adapter.write(t, 0.003, Q0 + rate * t) is Status.OK
        await asyncio.sleep(0.003)
    final = Q0 + rate * duration
    assert adapter.write(duration, 0.003, final) is Status.OK
    await wait_until(lambda: bool(np.allclose(controller.q, final, atol=WIRE_TOL)))
    assert controller.running
    assert len(seen) >= 20
    positions = np.array([p for _, p in seen])
    assert np.all(positions >= limits[:, 0]) and np.all(positions <= limits[:, 1])
    # The joints move the way they were told and no faster than the servo allows.
    assert np.all(np.diff(positions[:, 0]) >= -WIRE_TOL) and np.all(np.diff(positions[:, 2]) <= WIRE_TOL)
    # IPOC is the controller's clock in ms: the speed between two readings, whatever was skipped between them.
    elapsed = np.diff([c for c, _ in seen]) / 1000.0
    assert np.all(elapsed > 0)
    steps = np.abs(np.diff(positions, axis=0))
    assert np.all(steps <= V_MAX * elapsed[:, None] + 2 * WIRE_TOL)
    # The adapter's own reading ends where the controller is.
    await wait_until(lambda: bool(np.allclose(adapter.read(0.0, 0.003).position, final, atol=WIRE_TOL)))


async def test_clean_shutdown_stops_rsi_and_finalizes(controller: KukaRsiController, adapter: KukaRsiAdapter) -> None:
    await active(adapter)
    await wait_until(lambda: controller.cycles >= 5)
    await adapter.deactivate()
    assert adapter.lifecycle is Lifecycle.INACTIVE
    assert not controller.running and controller.state == "idle"
    assert adapter.write(0.0, 0.003, Q0) is Status.NOT_ACTIVE
    await adapter.shutdown()
    assert adapter.lifecycle is Lifecycle.FINALIZED
    assert adapter.sensor_address is None
    assert adapter.read(0.0, 0.003).status is Status.NOT_ACTIVE
    with pytest.raises(StateConflict):
        await adapter.configure()
    assert controller.log.counts["reject"] == 0
    assert controller.log.counts["alarm"] == 0


async def test_dropped_state_datagrams_show_as_no_reply_then_recover(
    controller: KukaRsiController, adapter: KukaRsiAdapter
) -> None:
    await active(adapter)
    await wait_until(lambda: adapter.read(0.0, 0.003).status is Status.OK)
    missed_before = controller.missed
    controller.faults.drop_next = 10  # 40 ms without a state datagram
    statuses: set[Status] = set()

    def poll() -> bool:
        statuses.add(adapter.read(0.0, 0.003).status)
        # Each lost datagram is counted missed at the cycle after it.
        return controller.missed - missed_before >= 10 and Status.OK in statuses and Status.NO_REPLY in statuses

    await wait_until(poll)
    assert controller.faults.drop_next == 0
    assert controller.running
    target = Q0 + np.radians([0.0, 0.0, 0.0, 3.0, 0.0, 0.0])
    assert adapter.write(0.0, 0.003, target) is Status.OK
    await wait_until(lambda: bool(np.allclose(controller.q, target, atol=WIRE_TOL)))


async def test_controller_stop_is_a_fault_until_reset(controller: KukaRsiController, adapter: KukaRsiAdapter) -> None:
    await active(adapter)
    beyond = Q0.copy()
    beyond[1] = np.radians(40.0)  # A2 of the KR 6/2 ends at +35 deg
    assert adapter.write(0.0, 0.003, beyond) is Status.OK
    await wait_until(lambda: adapter.read(0.0, 0.003).status is Status.FAULT)
    reading = adapter.read(0.0, 0.003)
    assert reading.alarm is not None and "A2" in reading.alarm
    assert controller.state == "stopped"
    assert adapter.lifecycle is Lifecycle.INACTIVE
    assert adapter.write(0.0, 0.003, Q0) is Status.NOT_ACTIVE
    with pytest.raises(StateConflict):
        await adapter.activate()
    await adapter.reset_fault()
    assert controller.state == "idle"
    assert adapter.read(0.0, 0.003).status is Status.NOT_ACTIVE
    await adapter.activate()
    await wait_until(lambda: adapter.read(0.0, 0.003).status is Status.OK)
    assert np.allclose(controller.q, Q0, atol=WIRE_TOL)  # the limit stopped it before it moved


async def test_late_replies_stop_rsi_and_read_reports_fault(
    controller: KukaRsiController, adapter: KukaRsiAdapter
) -> None:
    await active(adapter)
    controller.faults.delay = 0.012  # state datagrams arrive three cycles late: every reply is late
    await wait_until(lambda: adapter.read(0.0, 0.003).status is Status.FAULT)
    alarm = adapter.read(0.0, 0.003).alarm
    assert alarm is not None and "late" in alarm
    assert controller.late > 0 and controller.missed >= controller.max_late


async def test_controller_restart_disconnects_then_configure_and_activate_recover(
    controller: KukaRsiController, adapter: KukaRsiAdapter
) -> None:
    await active(adapter)
    await wait_until(lambda: adapter.read(0.0, 0.003).status is Status.OK)
    await controller.restart()
    await wait_until(lambda: adapter.read(0.0, 0.003).status is Status.DISCONNECTED)
    assert adapter.lifecycle is Lifecycle.UNCONFIGURED
    assert adapter.write(0.0, 0.003, Q0) is Status.DISCONNECTED
    assert not controller.running
    await adapter.configure()
    await adapter.activate()
    await wait_until(lambda: adapter.read(0.0, 0.003).status is Status.OK)
    target = Q0 + np.radians([-2.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    assert adapter.write(0.0, 0.003, target) is Status.OK
    await wait_until(lambda: bool(np.allclose(controller.q, target, atol=WIRE_TOL)))


async def test_activate_times_out_when_no_state_datagram_comes(controller: KukaRsiController) -> None:
    adapter = KukaRsiAdapter("kuka_test", program_port=controller.program_port, timeout=0.2)
    try:
        await adapter.configure()
        controller.faults.silent = True
        with pytest.raises(CommsTimeout):
            await adapter.activate()
        assert adapter.lifecycle is Lifecycle.INACTIVE
        assert not controller.running  # the adapter switched RSI off again
    finally:
        await adapter.shutdown()


async def test_configure_without_a_controller_is_a_hardware_error() -> None:
    ctrl = KukaRsiController("gone", KUKA_KR6_2, V_MAX, A_MAX, sensor_host="127.0.0.1", sensor_port=0)
    await ctrl.start()
    port = ctrl.program_port
    await ctrl.stop()
    adapter = KukaRsiAdapter("kuka_test", program_port=port, timeout=0.5)
    try:
        with pytest.raises(HardwareError):
            await adapter.configure()
        assert adapter.lifecycle is Lifecycle.UNCONFIGURED
    finally:
        await adapter.shutdown()
