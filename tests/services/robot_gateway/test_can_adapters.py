"""The CAN adapters against the simulated drives, amplifier and foot switches on a udp_multicast bus.

And the one python-can bus per process that their nodes share (``udp_multicast`` and python-can's
``virtual`` bus, which has no file descriptor and is read by a thread).
"""

from __future__ import annotations

import asyncio
import math
import os
import socket
import time
import uuid
from collections.abc import AsyncIterator, Callable

import can
import numpy as np
import pytest

from services.device_sim.amplifier import ForceAmplifier
from services.device_sim.drives import InstrumentDrives
from services.device_sim.switches import FootSwitchBox
from services.robot_gateway.adapters.base import (
    ForceSensorInterface,
    InstrumentInterface,
    Lifecycle,
    Status,
    SwitchInterface,
)
from services.robot_gateway.adapters.force import CanForceAdapter
from services.robot_gateway.adapters.instrument import CanInstrumentAdapter
from services.robot_gateway.adapters.switches import CanSwitchAdapter
from shared.cell import CanBusConfig
from shared.errors import CommsTimeout, HardwareError, InvalidInput
from shared.wire.can_bus import BadDatagram, CanNode, pack_datagram, unpack_datagram
from shared.wire.can_frames import Frame, decode_bus_off, encode_bus_off
from tests.waiting import free_udp_port, wait_for

DRIVE, AMP, BOX = 0x11, 0x21, 0x40
LIMITS = np.array([[-4.5, 4.5], [-1.5, 1.5], [-1.0, 1.0], [-1.0, 1.0]])
GAIN = 2.5e-4


# --- instrument drives -----------------------------------------------------------------


@pytest.fixture
async def drives(bus: CanBusConfig) -> AsyncIterator[InstrumentDrives]:
    d = InstrumentDrives(DRIVE, LIMITS, 3.0, bus)
    await d.start()
    yield d
    await d.stop()


@pytest.fixture
async def instrument(bus: CanBusConfig, drives: InstrumentDrives) -> AsyncIterator[CanInstrumentAdapter]:
    a = CanInstrumentAdapter("inst", bus, DRIVE)
    await a.configure()
    yield a
    await a.shutdown()


async def drive_until(a: CanInstrumentAdapter, wheels: list[float], done: Callable[[], bool], what: str) -> None:
    """The control loop: write every 5 ms (well inside the 100 ms watchdog) until ``done``."""
    deadline = time.monotonic() + 5.0
    while not done():
        assert a.write(time.monotonic(), 0.005, np.array(wheels)) == Status.OK
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.005)


async def test_instrument_startup_streaming_and_shutdown(bus: CanBusConfig, drives: InstrumentDrives) -> None:
    a = CanInstrumentAdapter("inst", bus, DRIVE)
    assert isinstance(a, InstrumentInterface)
    assert a.read(0, 0).status == Status.NOT_ACTIVE
    await a.configure()
    assert a.lifecycle == Lifecycle.INACTIVE
    assert a.write(0, 0, np.zeros(4)) == Status.NOT_ACTIVE
    await a.activate()
    assert drives.enabled and a.lifecycle == Lifecycle.ACTIVE
    commands = drives.commands
    assert a.write(0, 0, np.zeros(3)) == Status.INVALID
    assert a.write(0, 0, np.array([np.nan, 0, 0, 0])) == Status.INVALID
    assert a.write(0, 0, np.array([9.0, 0, 0, 0])) == Status.INVALID  # beyond the wire range
    await asyncio.sleep(0)
    assert drives.commands == commands  # nothing was sent for the invalid writes
    target = [0.5, -0.2, 0.3, 0.1]
    await drive_until(a, target, lambda: abs(a.read(0, 0).wheels[0] - 0.5) < 1e-3, "roll at target")
    r = a.read(0, 0)
    np.testing.assert_allclose(r.wheels, target, atol=1e-3)
    await wait_for(lambda: a.read(0, 0).fresh, "fresh feedback")
    assert a.read(0, 0).status in (Status.OK, Status.NO_REPLY)
    assert drives.commands > commands
    await a.shutdown()
    assert a.lifecycle == Lifecycle.FINALIZED
    assert not drives.enabled  # shutdown disabled the drive


async def test_instrument_commands_go_out_on_change_and_as_keepalive(
    instrument: CanInstrumentAdapter, drives: InstrumentDrives
) -> None:
    """On the adapter's own clock (the t of write): a changed command at once, the same one each keepalive."""
    a = instrument
    await a.activate()
    sent0, received0 = a.frames_sent, drives.commands
    hold = np.array([0.1, 0.0, 0.0, 0.0])
    # 100 ms of holding at 3 ms: the first write and then one every keepalive
    for k in range(34):
        assert a.write(1.0 + 0.003 * k, 0.003, hold) == Status.OK
    held = a.frames_sent - sent0
    # sent again on the first 3 ms write at least one keepalive after the previous send
    assert held == 1 + 33 // math.ceil(a.keepalive / 0.003)
    # every write that changes the command goes out
    for k in range(10):
        assert a.write(1.2 + 0.003 * k, 0.003, hold + 0.001 * (k + 1)) == Status.OK
    assert a.frames_sent - sent0 == held + 10
    await wait_for(lambda: drives.commands - received0 == held + 10, "the frames at the drive")
    # after a new enable the first command goes out whatever it holds
    await a.deactivate()
    await a.activate()
    last = hold + 0.01
    before = a.frames_sent
    assert a.write(1.23, 0.003, last) == Status.OK
    assert a.frames_sent == before + 1


async def test_a_holding_adapter_keeps_the_drive_watchdog_fed(
    instrument: CanInstrumentAdapter, drives: InstrumentDrives
) -> None:
    """A constant command written every 3 ms for 0.5 s (5 watchdog periods) on the loop's clock."""
    a = instrument
    await a.activate()
    loop = asyncio.get_running_loop()
    end = loop.time() + 0.5
    while loop.time() < end:
        assert a.write(loop.time(), 0.003, np.zeros(4)) == Status.OK
        await asyncio.sleep(0.003)
    assert drives.enabled and a.fault is None
    assert a.read(0, 0).status is not Status.FAULT


async def test_instrument_configure_without_drive_times_out(bus: CanBusConfig) -> None:
    a = CanInstrumentAdapter("inst", bus, DRIVE, reply_timeout=0.2)
    with pytest.raises(CommsTimeout, match="drive feedback"):
        await a.configure()
    assert a.lifecycle == Lifecycle.UNCONFIGURED


async def test_instrument_fault_frame_on_limit(instrument: CanInstrumentAdapter, drives: InstrumentDrives) -> None:
    a = instrument
    await a.activate()
    assert a.write(0, 0, np.array([0.0, 0.0, 1.2, 0.0])) == Status.OK  # finger 1 limit is 1.0
    await wait_for(lambda: a.read(0, 0).status == Status.FAULT, "FAULT")
    r = a.read(0, 0)
    assert r.fault is not None and "limit" in r.fault and "wheel 2" in r.fault
    assert a.write(0, 0, np.zeros(4)) == Status.FAULT
    assert a.lifecycle == Lifecycle.INACTIVE
    await a.reset_fault()
    assert a.lifecycle == Lifecycle.INACTIVE and drives.fault.name == "NONE"
    await a.activate()
    assert a.write(0, 0, np.zeros(4)) == Status.OK


async def test_instrument_dropped_feedback(instrument: CanInstrumentAdapter, drives: InstrumentDrives) -> None:
    a = instrument
    await wait_for(lambda: a.read(0, 0).fresh, "feedback")
    drives.faults.update(silent=True)
    await wait_for(lambda: a.read(0, 0).missed >= 5, "missed reads")
    assert a.read(0, 0).status == Status.NO_REPLY
    drives.faults.update(silent=False)
    await wait_for(lambda: a.read(0, 0).status == Status.OK, "feedback again")
    assert a.read(0, 0).missed <= 1


async def test_silence_counted_before_an_enable_does_not_fault_the_enabled_drive(
    instrument: CanInstrumentAdapter, drives: InstrumentDrives, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A drive that answers ENABLE is not silent: the arm's silence watchdog starts again from zero.

    The feedback frames go to another node id here (the drive's status frames still arrive), so no
    fresh feedback can reset the count on its own while the adapter is enabled."""
    import services.device_sim.drives as sim_drives

    a = instrument
    feedback = sim_drives.encode_drive_feedback
    monkeypatch.setattr(sim_drives, "encode_drive_feedback", lambda node, wheels: feedback(node + 1, wheels))
    await asyncio.sleep(0.02)  # the frames on their way already arrive
    for _ in range(50):  # reads of a faulted arm: no feedback among them
        a.read(0, 0)
    assert a.read(0, 0).missed > 40
    await a.activate()
    assert a.read(0, 0).missed == 1


async def test_instrument_bus_off(instrument: CanInstrumentAdapter, drives: InstrumentDrives) -> None:
    a = instrument
    await a.activate()
    drives.bus_off()
    await wait_for(lambda: a.read(0, 0).status == Status.DISCONNECTED, "DISCONNECTED")
    assert a.write(0, 0, np.zeros(4)) == Status.DISCONNECTED
    drives.recover()
    # the drive missed its commands while bus-off: its watchdog fault is the next thing it says
    await wait_for(lambda: a.read(0, 0).status == Status.FAULT, "watchdog fault after recovery")
    assert "watchdog" in (a.read(0, 0).fault or "")


# --- force amplifier -------------------------------------------------------------------


class World:
    force = (0.5, -0.25)  # N


@pytest.fixture
async def amp_rig(bus: CanBusConfig) -> AsyncIterator[tuple[ForceAmplifier, CanForceAdapter, World]]:
    world = World()
    amp = ForceAmplifier(AMP, bus, lambda: world.force, gain=(GAIN, GAIN), seed=1)
    await amp.start()
    a = CanForceAdapter("force", bus, AMP)
    await a.configure()
    yield amp, a, world
    await a.shutdown()
    await amp.stop()


def collect(a: CanForceAdapter, out: list[np.ndarray]) -> int:
    r = a.read(0, 0)
    if len(r.counts):
        out.append(r.counts.copy())
    return sum(len(c) for c in out)


async def test_force_streaming_and_shutdown(amp_rig: tuple[ForceAmplifier, CanForceAdapter, World]) -> None:
    amp, a, _ = amp_rig
    assert isinstance(a, ForceSensorInterface)
    assert not amp.transmitting and a.read(0, 0).status == Status.NOT_ACTIVE
    await a.activate()
    assert amp.transmitting
    got: list[np.ndarray] = []
    await wait_for(lambda: collect(a, got) >= 300, "300 values")
    counts = np.concatenate(got)
    assert counts.shape[1] == 2 and counts.dtype == np.int32
    # 0.5 N / 2.5e-4 N per count = 2000; -0.25 N -> -1000
    assert abs(counts[:, 0].mean() - 2000) < 10 and abs(counts[:, 1].mean() + 1000) < 10
    assert a.lost == 0
    r = a.read(0, 0)
    assert len(r.stamps) == len(r.counts) and not r.saturated
    await a.shutdown()
    assert not amp.transmitting and a.lifecycle == Lifecycle.FINALIZED


async def test_force_configure_without_amplifier_times_out(bus: CanBusConfig) -> None:
    a = CanForceAdapter("force", bus, AMP, reply_timeout=0.2)
    with pytest.raises(CommsTimeout):
        await a.configure()


async def test_force_saturation(amp_rig: tuple[ForceAmplifier, CanForceAdapter, World]) -> None:
    _, a, world = amp_rig
    world.force = (1e5, 0.0)
    await a.activate()
    got: list[np.ndarray] = []
    saturated = []

    def take() -> int:
        r = a.read(0, 0)
        if len(r.counts):
            got.append(r.counts.copy())
            saturated.append(r.saturated)
        return sum(len(c) for c in got)

    await wait_for(lambda: take() >= 50, "values")
    counts = np.concatenate(got)
    assert np.all(counts[:, 0] == 32767) and all(saturated)
    assert np.all(np.abs(counts[:, 1]) < 50)


async def test_force_zero_and_set_rate(amp_rig: tuple[ForceAmplifier, CanForceAdapter, World]) -> None:
    amp, a, _ = amp_rig
    await a.activate()
    await a.zero()
    assert amp.zero == pytest.approx([2000, -1000], abs=20)
    a.read(0, 0)
    got: list[np.ndarray] = []
    await wait_for(lambda: collect(a, got) >= 200, "values after zero")
    assert np.all(np.abs(np.concatenate(got).mean(axis=0)) < 10)
    with pytest.raises(HardwareError, match="refused"):
        await a.set_rate(2000)
    with pytest.raises(InvalidInput):
        await a.zero(2)
    # rate ratio: the interval in which 1220 values/s deliver 300 values holds far fewer at 200 values/s
    await a.set_rate(1220)
    a.read(0, 0)
    got = []
    t0 = time.monotonic()
    await wait_for(lambda: collect(a, got) >= 300, "300 values at 1220/s")
    interval = time.monotonic() - t0
    fast = collect(a, got)
    await a.set_rate(200)
    assert amp.rate == 200
    a.read(0, 0)
    await asyncio.sleep(interval)
    slow = len(a.read(0, 0).counts)
    assert slow < 0.5 * fast


async def test_force_dropped_frames_and_bus_off(amp_rig: tuple[ForceAmplifier, CanForceAdapter, World]) -> None:
    amp, a, _ = amp_rig
    await a.activate()
    got: list[np.ndarray] = []
    await wait_for(lambda: collect(a, got) >= 10, "first values")  # a gap shows only after a first value
    amp.faults.update(drop_next=10)
    await wait_for(lambda: collect(a, got) >= 100 and amp.faults.drop_next == 0, "values after the drops")
    await wait_for(lambda: a.lost >= 10, "sequence gap")
    assert a.lost == 10
    amp.bus_off()
    await wait_for(lambda: a.read(0, 0).status == Status.DISCONNECTED, "DISCONNECTED")
    amp.recover()
    await wait_for(lambda: a.read(0, 0).status == Status.OK, "values after recovery")


# --- foot switches ---------------------------------------------------------------------


@pytest.fixture
async def switch_rig(bus: CanBusConfig) -> AsyncIterator[tuple[FootSwitchBox, CanSwitchAdapter]]:
    box = FootSwitchBox(BOX, bus, period=0.02)
    await box.start()
    a = CanSwitchAdapter("switches", bus, BOX, timeout=0.1)
    await a.configure()
    await a.activate()
    yield box, a
    await a.shutdown()
    await box.stop()


async def test_switch_press_release(switch_rig: tuple[FootSwitchBox, CanSwitchAdapter]) -> None:
    box, a = switch_rig
    assert isinstance(a, SwitchInterface)
    r = a.read(0, 0)
    assert r.status == Status.OK and not any(r.states.values())
    box.press("clutch")
    await wait_for(lambda: a.read(0, 0).states["clutch"], "clutch pressed")
    box.press("tare")
    box.release("clutch")
    await wait_for(lambda: not a.read(0, 0).states["clutch"] and a.read(0, 0).states["tare"], "tare only")
    assert not a.read(0, 0).states["emergency_stop"]


async def test_switch_fail_safe_timeout(switch_rig: tuple[FootSwitchBox, CanSwitchAdapter]) -> None:
    box, a = switch_rig
    box.press("start_stop")
    await wait_for(lambda: a.read(0, 0).states["start_stop"], "start_stop pressed")
    box.faults.update(silent=True)
    await wait_for(lambda: a.read(0, 0).status == Status.NO_REPLY, "NO_REPLY")
    r = a.read(0, 0)
    assert r.states["emergency_stop"] and r.states["start_stop"]
    box.faults.update(silent=False)
    await wait_for(lambda: a.read(0, 0).status == Status.OK, "box back")
    assert not a.read(0, 0).states["emergency_stop"]
    box.bus_off()
    await wait_for(lambda: a.read(0, 0).status == Status.DISCONNECTED, "DISCONNECTED")
    assert a.read(0, 0).states["emergency_stop"]


async def test_switch_configure_without_box_times_out(bus: CanBusConfig) -> None:
    a = CanSwitchAdapter("switches", bus, BOX, reply_timeout=0.2)
    with pytest.raises(CommsTimeout):
        await a.configure()
    assert a.read(0, 0).states["emergency_stop"]


async def test_bus_off_of_another_node_leaves_adapter_connected(bus: CanBusConfig) -> None:
    box = FootSwitchBox(BOX, bus, period=0.02)
    amp = ForceAmplifier(AMP, bus, lambda: (0.0, 0.0))
    await box.start()
    await amp.start()
    a = CanSwitchAdapter("switches", bus, BOX)
    f = CanForceAdapter("force", bus, AMP, reply_timeout=0.2)
    try:
        await a.configure()
        await f.configure()
        await f.activate()
        amp.bus_off()
        await wait_for(lambda: f.read(0, 0).status == Status.DISCONNECTED, "amplifier DISCONNECTED")
        assert a.read(0, 0).status == Status.OK
    finally:
        await f.shutdown()
        await a.shutdown()
        await amp.stop()
        await box.stop()


# --- one bus per process ---------------------------------------------------------------

X, SENTINEL = 0x181, 0x7E5


class Ear:
    """Records the ids of the data frames a node hands to its handlers."""

    def __init__(self, node: CanNode, *ids: int) -> None:
        self.ids: list[int] = []
        for can_id in ids:
            node.subscribe(can_id, lambda frame, stamp: self.ids.append(frame.can_id))


def virtual(**options: str | int | float | bool) -> CanBusConfig:
    return CanBusConfig(interface="virtual", channel=f"test-{uuid.uuid4().hex}", options=options)


def external(config: CanBusConfig) -> can.BusABC:
    """A bus instance of its own on the same settings: another station on the wire."""
    return can.Bus(**config.bus_kwargs())


def put(bus: can.BusABC, can_id: int) -> None:
    bus.send(can.Message(arbitration_id=can_id, data=b"\x01\x02", is_extended_id=False))


SETTINGS = {"udp_multicast": lambda: CanBusConfig(port=free_udp_port()), "virtual": virtual}


@pytest.mark.parametrize("kind", SETTINGS)
async def test_nodes_on_the_same_settings_share_one_bus(kind: str, monkeypatch: pytest.MonkeyPatch) -> None:
    config = SETTINGS[kind]()
    a, b = CanNode(config, "a"), CanNode(config, "b")
    ear_a, ear_b = Ear(a, X, SENTINEL), Ear(b, X, SENTINEL)
    other = external(config)
    try:
        await a.open()
        await b.open()
        assert a.bus is not None and a.bus is b.bus
        shared = a.bus
        shutdowns: list[int] = []
        shutdown = shared.shutdown

        def counting_shutdown() -> None:
            shutdowns.append(1)
            shutdown()

        monkeypatch.setattr(shared, "shutdown", counting_shutdown)
        put(other, X)
        # the sentinel follows X through the one reader: once it is in, a second copy of X would be too
        put(other, SENTINEL)
        await wait_for(lambda: SENTINEL in ear_a.ids and SENTINEL in ear_b.ids, "sentinel on both nodes")
        assert ear_a.ids == [X, SENTINEL] and ear_b.ids == [X, SENTINEL]

        await a.close()
        assert not a.is_open and b.bus is shared and not shutdowns
        put(other, X)
        put(other, SENTINEL)
        await wait_for(lambda: ear_b.ids.count(SENTINEL) == 2, "sentinel after one node closed")
        assert ear_b.ids == [X, SENTINEL, X, SENTINEL]
        assert ear_a.ids == [X, SENTINEL]  # a closed node hears nothing

        await b.close()
        assert shutdowns == [1] and b.bus is None
        c = CanNode(config, "c")
        await c.open()
        assert c.bus is not None and c.bus is not shared  # the last close shut the bus: a new one is made
        await c.close()
    finally:
        await a.close()
        await b.close()
        other.shutdown()


async def test_different_settings_get_different_buses() -> None:
    a, b = CanNode(CanBusConfig(port=free_udp_port()), "a"), CanNode(CanBusConfig(port=free_udp_port()), "b")
    await a.open()
    await b.open()
    try:
        assert a.bus is not None and b.bus is not None and a.bus is not b.bus
    finally:
        await a.close()
        await b.close()


@pytest.mark.parametrize(
    "config",
    [
        pytest.param(lambda: CanBusConfig(port=free_udp_port()), id="udp_multicast-loops-back"),
        pytest.param(virtual, id="virtual-local-delivery"),
        pytest.param(lambda: virtual(receive_own_messages=True), id="virtual-echo-dropped"),
    ],
)
async def test_a_frame_sent_reaches_the_other_nodes_of_the_process_once(config: Callable[[], CanBusConfig]) -> None:
    settings = config()
    sender, listener, also = CanNode(settings, "sender"), CanNode(settings, "listener"), CanNode(settings, "also")
    ear, ear_also = Ear(listener, X, SENTINEL), Ear(also, X)
    other = external(settings)
    ear_other: list[int] = []
    try:
        for node in (sender, listener, also):
            await node.open()
        sender.send(Frame(X, b"\x01"))
        sender.send(Frame(SENTINEL, b""))
        await wait_for(lambda: SENTINEL in ear.ids, "sentinel on the listener")
        assert ear.ids == [X, SENTINEL] and ear_also.ids == [X]
        # and the frames went out on the wire as well
        deadline = time.monotonic() + 5.0
        while SENTINEL not in ear_other and time.monotonic() < deadline:
            msg = await asyncio.to_thread(other.recv, 0.05)
            if msg is not None:
                ear_other.append(msg.arbitration_id)
        assert ear_other == [X, SENTINEL]
    finally:
        for node in (sender, listener, also):
            await node.close()
        other.shutdown()


async def test_error_frames_reach_every_node_of_the_process() -> None:
    config = CanBusConfig(port=free_udp_port())
    a, b = CanNode(config, "a"), CanNode(config, "b")
    errors_a: list[Frame] = []
    errors_b: list[Frame] = []
    a.on_error_frame(lambda frame, stamp: errors_a.append(frame))
    b.on_error_frame(lambda frame, stamp: errors_b.append(frame))
    await a.open()
    await b.open()
    try:
        a.send(encode_bus_off(AMP))
        await wait_for(lambda: bool(errors_a) and bool(errors_b), "bus-off on both nodes")
        assert decode_bus_off(errors_a[0]) == AMP and decode_bus_off(errors_b[0]) == AMP
    finally:
        await a.close()
        await b.close()


# --- the udp_multicast wire -------------------------------------------------------------


@pytest.mark.parametrize(
    "frame", [Frame(0x181, b"\x01\x02\x03"), Frame(0x7FF, b""), Frame(0x080, bytes(8), error=True)]
)
def test_datagrams_are_python_can_udp_multicast_messages_both_ways(frame: Frame) -> None:
    from can.interfaces.udp_multicast.utils import pack_message, unpack_message

    msg = unpack_message(pack_datagram(frame, 12.5), check=True)
    assert (msg.arbitration_id, bytes(msg.data), msg.is_error_frame) == (frame.can_id, frame.data, frame.error)
    assert (msg.dlc, msg.is_extended_id, msg.is_fd, msg.timestamp) == (len(frame.data), False, False, 12.5)
    sent = can.Message(arbitration_id=frame.can_id, data=frame.data, is_extended_id=False, is_error_frame=frame.error)
    assert unpack_datagram(pack_message(sent)) == frame


def test_datagrams_are_the_bytes_python_can_packs() -> None:
    from can.interfaces.udp_multicast.utils import pack_message

    rng = np.random.default_rng(7)
    ids = [0, 1, 0x7F, 0x80, 0xFF, 0x100, 0x181, 0x7FF, *rng.integers(0, 0x800, 20).tolist()]
    for can_id in ids:
        for n in range(9):
            for error in (False, True):
                data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
                stamp = float(rng.uniform(0.0, 2e9))
                sent = can.Message(
                    timestamp=stamp, arbitration_id=can_id, data=data, is_extended_id=False, is_error_frame=error
                )
                assert pack_datagram(Frame(can_id, data, error), stamp) == pack_message(sent), (can_id, n, error)


def test_bad_datagrams_are_refused_with_the_reason() -> None:
    import msgpack

    base = {"arbitration_id": 0x181, "is_extended_id": False, "data": b"\x01", "is_error_frame": False}
    cases = {
        b"\xc1 not msgpack": "not msgpack",
        msgpack.packb([1, 2, 3]): "not a map",
        msgpack.packb({**base, "arbitration_id": 0x800}): "arbitration_id",
        msgpack.packb({**base, "arbitration_id": -1}): "arbitration_id",
        msgpack.packb({**base, "arbitration_id": "0x181"}): "arbitration_id",
        msgpack.packb({**base, "data": bytes(9)}, use_bin_type=True): "at most 8 bytes",
        msgpack.packb({**base, "data": "text"}, use_bin_type=True): "at most 8 bytes",
    }
    for data, reason in cases.items():
        with pytest.raises(BadDatagram, match=reason):
            unpack_datagram(data)
    # an extended id is a CAN id; a CAN FD frame is not for this bus and is skipped, not an error
    extended = msgpack.packb({**base, "arbitration_id": 0x1ABCDEF, "is_extended_id": True}, use_bin_type=True)
    assert unpack_datagram(extended) == Frame(0x1ABCDEF, b"\x01")
    assert unpack_datagram(msgpack.packb({**base, "is_fd": True}, use_bin_type=True)) is None


async def test_a_bad_datagram_on_the_group_is_dropped_and_the_next_frame_arrives() -> None:
    config = CanBusConfig(port=free_udp_port())
    node = CanNode(config, "listener")
    ear = Ear(node, X, SENTINEL)
    other = external(config)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        await node.open()
        raw.sendto(b"\x00garbage", (config.channel, config.port))
        raw.sendto(b"\xc1", (config.channel, config.port))
        put(other, X)
        put(other, SENTINEL)
        await wait_for(lambda: SENTINEL in ear.ids, "the frame after the bad datagrams")
        assert ear.ids == [X, SENTINEL]
        shared = node._shared
        assert shared is not None and shared.wire is not None and shared.wire.bad == 2
    finally:
        raw.close()
        await node.close()
        other.shutdown()


async def test_the_simulated_cells_frames_stay_on_this_machine() -> None:
    """The multicast TTL of the udp_multicast bus is 0 (shared.cell.CanBusConfig): the kernel loops the
    frames back to this machine's sockets and sends none out of a network interface."""
    config = CanBusConfig(port=free_udp_port())
    sender, listener = CanNode(config, "sender"), CanNode(config, "listener")
    ear = Ear(listener, X)
    try:
        await sender.open()
        await listener.open()
        bus = sender.bus
        assert bus is not None
        probe = socket.socket(fileno=os.dup(bus.fileno()))
        try:
            assert probe.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
            assert probe.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP) == 1
        finally:
            probe.close()
        sender.send(Frame(X, b"\x01"))
        await wait_for(lambda: ear.ids == [X], "the frame on this machine")
    finally:
        await sender.close()
        await listener.close()


def test_a_datagram_read_again_is_the_frame_a_decode_gives() -> None:
    # the second datagram of an (id, error flag, length) is recognised by its bytes: the same frames as the
    # msgpack decode of every datagram, python-can's and this project's, including look-alike data bytes
    from can.interfaces.udp_multicast.utils import pack_message

    from shared.wire.can_bus import _decode_datagram

    rng = np.random.default_rng(9)
    ids = [0, 1, 0x7F, 0x80, 0xC4, 0xFF, 0x100, 0x181, 0x7FF, *rng.integers(0, 0x800, 20).tolist()]
    for _ in range(3):
        for can_id in ids:
            for n in range(9):
                for error in (False, True):
                    data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
                    if n >= 2 and rng.random() < 0.3:
                        data = data[:-2] + bytes([0xC4, n - 2])  # data that ends like a bin header
                    stamp = float(rng.uniform(0.0, 2e9))
                    sent = can.Message(
                        timestamp=stamp, arbitration_id=can_id, data=data, is_extended_id=False, is_error_frame=error
                    )
                    for datagram in (pack_datagram(Frame(can_id, data, error), stamp), pack_message(sent)):
                        assert unpack_datagram(datagram) == _decode_datagram(datagram) == Frame(can_id, data, error)
    # an extended id goes through the decoder (a Frame carries no extended flag)
    extended = can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=True)
    assert unpack_datagram(pack_message(extended)) == Frame(0x181, b"\x01")
