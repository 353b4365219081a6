"""One python-can bus per process on the asyncio event loop: the CAN node both sides of the bus open (thesis 2.3).

:class:`CanNode` is one device's view of a CAN bus opened from
:class:`shared.cell.CanBusConfig` (any python-can interface: ``socketcan`` in a
lab, ``udp_multicast`` in the simulated cell): its own handlers by frame id, its
own error-frame handlers and counters. The gateway's CAN adapters
(``services.robot_gateway.adapters.can_bus``) and the device simulators
(``services.device_sim.can_node``) both build on it, so neither imports the other.

One bus per process: all nodes of one event loop whose bus settings
(``CanBusConfig.bus_kwargs()``) are equal share one python-can bus and one
reader, as a gateway has one socket on ``can0`` and tells its devices apart by
id. The first :meth:`CanNode.open` creates the bus, the last
:meth:`CanNode.close` shuts it down. The reader takes each frame from the bus
once and hands it to every node that subscribes to its id (several may: a
simulator and an adapter in one process); error frames go to every node. On
``udp_multicast`` every socket receives every frame, so one socket per node
would decode each frame once per node (see
docs/decisions/0001-one-can-bus-per-process.md).

Reading: the bus's file descriptor is watched with ``loop.add_reader`` and every
wake-up drains the bus until it is empty. Not a bounded batch per wake-up: on
``udp_multicast`` a process also reads its own frames, so a bounded batch falls
behind when the loop's turns are long, and a backlog that grows delays a drive's
commands towards its 100 ms watchdog (same decision file). An interface
without a file descriptor is read by a thread that passes frames to the loop
with ``call_soon_threadsafe``. On ``udp_multicast`` the receive buffer of the socket
is raised to 4 MiB, so that a burst of the force amplifiers fits while the loop
is busy elsewhere.

``udp_multicast`` datagrams are read and written by :class:`_UdpMulticastWire`
on the bus's own socket, in python-can's format (a msgpack map of the message's
fields), instead of through ``Bus.recv`` and ``Bus.send``, whose per-frame
``select`` and checked ``Message`` cost more than the wire itself (see
docs/decisions/0002-udp-multicast-frames-on-the-bus-socket.md).
Other python-can tools on the group (``can.viewer``, ``can.logger``) read and
write the same datagrams. A bus with python-can's ``fd`` option stays on
python-can's path (a :class:`Frame` is a classic frame).

Frames a node sends reach the other nodes of its process, as on a real bus, by
one of two paths, so that each arrives once:

* ``udp_multicast`` loops multicast back to the sending socket (the kernel's
  ``IP_MULTICAST_LOOP``, on by default), so the shared socket hears its own
  frames and the reader delivers them like any other frame;
* every other interface: :meth:`CanNode.send` delivers the frame to the
  process's nodes itself, on the next turn of the loop (never from inside
  ``send``, so a handler that answers a frame does not re-enter the sender).
  An interface that also loops back (``receive_own_messages=True`` on socketcan
  or the virtual bus) marks the echo ``is_rx=False``; the reader drops those.

A node hears its own frames too; it only subscribes to ids that other nodes send
(an adapter to feedback, the drive to commands), so they meet no handler.

Stamps are ``time.monotonic()`` when the frame is taken from the bus, or when it
is sent for the local delivery.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any

import can
import msgpack

from shared.cell import CanBusConfig
from shared.errors import HardwareError
from shared.wire.can_frames import Frame

log = logging.getLogger("aramis.can")

Handler = Callable[[Frame, float], None]

RECEIVE_BUFFER = 4 << 20
MAX_DATAGRAM = 4096  # python-can's udp_multicast receive size; a classic frame packs to ~150 bytes

# Interfaces on which a bus receives the frames it sends, without marking them.
_LOOPS_BACK = frozenset({"udp_multicast"})

_BusKey = tuple[asyncio.AbstractEventLoop, tuple[tuple[str, object], ...]]


class BadDatagram(ValueError):
    """A ``udp_multicast`` datagram that is not a classic CAN frame in python-can's format."""


def _pack(value: object) -> bytes:
    packed: bytes = msgpack.packb(value, use_bin_type=True)
    return packed


# python-can packs a can.Message as a msgpack map of its fields: timestamp, arbitration_id, is_extended_id,
# is_remote_frame, is_error_frame, channel, dlc, data, is_fd, bitrate_switch, error_state_indicator (in that
# order). A msgpack map is its header and then each key and value packed on their own, so a datagram is the
# packed pieces of that map put together. Only the timestamp and the data change from one frame of a node to the
# next: the pieces around them are packed once per (id, error flag, length), by msgpack itself.
_HEAD = bytes([0x80 | 11]) + _pack("timestamp") + b"\xcb"  # fixmap of 11 entries; a float is a float 64
_STAMP = struct.Struct(">d")
_TAIL = b"".join(_pack(k) + _pack(False) for k in ("is_fd", "bitrate_switch", "error_state_indicator"))
_MIDDLES: dict[tuple[int, bool, int], bytes] = {}


def _middle(can_id: int, error: bool, n: int) -> bytes:
    middle = b"".join(
        _pack(k) + _pack(v)
        for k, v in (
            ("arbitration_id", can_id),
            ("is_extended_id", False),
            ("is_remote_frame", False),
            ("is_error_frame", error),
            ("channel", None),
            ("dlc", n),
        )
    )
    middle += _pack("data") + _pack(bytes(n))[: -n or None]  # the bin header of n bytes, without them
    if len(_MIDDLES) < 8192:  # 2048 ids x 9 lengths of data frames at most, and the error frames
        _MIDDLES[can_id, error, n] = middle
    return middle


def pack_datagram(frame: Frame, timestamp: float) -> bytes:
    """``frame`` as python-can's ``udp_multicast`` packs a ``can.Message``, byte for byte, from pieces packed
    once (the simulated cell sends ~6000 frames a second; tests/services/robot_gateway/test_can_adapters.py
    holds the datagrams to python-can's ``pack_message``)."""
    n = len(frame.data)
    middle = _MIDDLES.get((frame.can_id, frame.error, n))
    if middle is None:
        middle = _middle(frame.can_id, frame.error, n)
    return b"".join((_HEAD, _STAMP.pack(timestamp), middle, frame.data, _TAIL))


_BODY = len(_HEAD) + _STAMP.size  # where the middle piece of a datagram starts
#: The middle piece of every (id, error flag, length) decoded so far, and what it stands for.
_FRAMES: dict[bytes, tuple[int, bool, int]] = {}
#: Data lengths in the order they are tried: the cell's most frequent frames first (amplifier values, drive
#: feedback and commands, switch box, drive status).
_LENGTHS = (6, 8, 2, 4, 0, 1, 3, 5, 7)


def unpack_datagram(data: bytes) -> Frame | None:
    """The frame in a python-can ``udp_multicast`` datagram; None for a CAN FD frame (python-can drops those too
    on a classic bus). :class:`BadDatagram` for anything else than a classic frame with an id and at most 8 bytes,
    the checks python-can's ``Message(check=True)`` makes on what a :class:`Frame` carries.

    A datagram that is byte for byte what :func:`pack_datagram` makes of a frame whose id, error flag and
    length were decoded before (python-can's own senders write the same bytes) is that frame without a
    msgpack decode: its head, the middle piece of that (id, error flag, length), the data and the tail, the
    timestamp aside (~1.5 us against ~3 us; the gateway reads ~5000 datagrams a second). Whatever else
    arrives is decoded; nothing is guessed from a part of the bytes.
    """
    if data.startswith(_HEAD) and data.endswith(_TAIL):
        end = len(data) - len(_TAIL)
        for n in _LENGTHS:
            at = end - n  # where n data bytes would start, after the bin header (0xC4, n) that ends the middle
            if at - 2 >= _BODY and data[at - 1] == n and data[at - 2] == 0xC4:
                known = _FRAMES.get(data[_BODY:at])
                if known is not None and known[2] == n:
                    return Frame(known[0], data[at:end], known[1])
    frame = _decode_datagram(data)
    if frame is not None and frame.can_id <= 0x7FF and len(_FRAMES) < 8192:
        n = len(frame.data)
        middle = _MIDDLES.get((frame.can_id, frame.error, n)) or _middle(frame.can_id, frame.error, n)
        _FRAMES[middle] = (frame.can_id, frame.error, n)
    return frame


def _decode_datagram(data: bytes) -> Frame | None:
    """:func:`unpack_datagram` by msgpack, for any datagram."""
    try:
        m: Any = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types for bad input
        raise BadDatagram(f"not msgpack: {exc}") from None
    if not isinstance(m, dict):
        raise BadDatagram(f"not a map but {type(m).__name__}")
    if m.get("is_fd"):
        return None
    can_id, payload = m.get("arbitration_id"), m.get("data", b"")
    if isinstance(payload, list):  # a sender that packed the data as a list of ints
        try:
            payload = bytes(payload)
        except (TypeError, ValueError):
            raise BadDatagram("data is not bytes") from None
    if type(can_id) is not int or not 0 <= can_id <= (0x1FFFFFFF if m.get("is_extended_id", True) else 0x7FF):
        raise BadDatagram(f"arbitration_id {can_id!r} is not a CAN id")
    if not isinstance(payload, bytes) or len(payload) > 8:
        raise BadDatagram("data is not at most 8 bytes")
    return Frame(can_id, payload, bool(m.get("is_error_frame", False)))


class _UdpMulticastWire:
    """Datagrams of a python-can ``udp_multicast`` bus, read and written on a duplicate of its socket.

    The duplicate shares the socket (group membership, loop-back, receive buffer) and closes only itself.
    Reads do not block (``MSG_DONTWAIT``); the socket's own mode is left to python-can.
    """

    def __init__(self, fd: int, group: str, port: int) -> None:
        self.sock = socket.socket(fileno=os.dup(fd))
        self.destination = (group, port)
        self.bad = 0

    def recv(self) -> bytes | None:
        try:
            return self.sock.recv(MAX_DATAGRAM, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return None

    def send(self, frame: Frame) -> None:
        self.sock.sendto(pack_datagram(frame, time.time()), self.destination)

    def close(self) -> None:
        self.sock.close()


class _SharedBus:
    """One python-can bus and its reader, shared by the nodes of one loop with the same settings."""

    def __init__(self, key: _BusKey, bus: can.BusABC, loop: asyncio.AbstractEventLoop, interface: str) -> None:
        self.key = key
        self.bus: can.BusABC | None = bus
        self.loop = loop
        self.local_delivery = interface not in _LOOPS_BACK
        self.nodes: list[CanNode] = []
        # tuples, replaced on every change: a handler may open or close a node of this bus while the
        # reader delivers a frame, and the frame goes to the nodes subscribed when it arrived
        self.routes: dict[int, tuple[CanNode, ...]] = {}
        self.received = 0
        self.unhandled = 0
        self._fd = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.wire: _UdpMulticastWire | None = None

    def start(self, name: str, receive_buffer: int, config: CanBusConfig) -> None:
        bus = self.bus
        assert bus is not None
        try:
            fd = bus.fileno()
        except NotImplementedError:
            fd = -1
        # a CAN FD bus (option ``fd``) stays with python-can: the wire carries classic frames only
        multicast = config.interface == "udp_multicast" and fd >= 0 and not config.options.get("fd")
        if multicast:
            _enlarge_receive_buffer(fd, receive_buffer, name)
            self.wire = _UdpMulticastWire(fd, config.channel, config.port)
        if fd >= 0:
            try:
                self.loop.add_reader(fd, self._drain_wire if multicast else self._drain)
                self._fd = fd
            except (NotImplementedError, ValueError, OSError):
                fd = -1
        if fd < 0:
            self._thread = threading.Thread(target=self._read_thread, name=f"can-{name}", daemon=True)
            self._thread.start()

    async def stop(self) -> None:
        bus, self.bus = self.bus, None
        if bus is None:
            return
        if self._fd >= 0:
            self.loop.remove_reader(self._fd)
            self._fd = -1
        if self.wire is not None:
            self.wire.close()
            self.wire = None
        if self._thread is not None:
            self._stop.set()
            await asyncio.to_thread(self._thread.join, 1.0)
            self._thread = None
        bus.shutdown()

    def attach(self, node: CanNode) -> None:
        self.nodes.append(node)
        for can_id in node._handlers:
            self.route(node, can_id)

    def detach(self, node: CanNode) -> None:
        self.nodes.remove(node)
        for can_id in list(self.routes):
            subscribers = self.routes[can_id]
            if node in subscribers:
                rest = tuple(n for n in subscribers if n is not node)
                if rest:
                    self.routes[can_id] = rest
                else:
                    del self.routes[can_id]

    def route(self, node: CanNode, can_id: int) -> None:
        subscribers = self.routes.get(can_id, ())
        if node not in subscribers:
            self.routes[can_id] = (*subscribers, node)

    def deliver(self, frame: Frame, stamp: float) -> None:
        self.received += 1
        if frame.error:
            nodes: tuple[CanNode, ...] | list[CanNode] = list(self.nodes)  # a copy (see routes)
        else:
            subscribers = self.routes.get(frame.can_id)
            if subscribers is None:
                self.unhandled += 1
                return
            nodes = subscribers
        for node in nodes:
            node._dispatch(frame, stamp)

    def _frame(self, msg: can.Message) -> Frame | None:
        if self.local_delivery and not msg.is_rx:
            return None  # the echo of a frame of this process, already delivered by send
        return Frame(msg.arbitration_id, bytes(msg.data), bool(msg.is_error_frame))

    def _drain(self) -> None:
        bus = self.bus
        while bus is not None:
            try:
                msg = bus.recv(timeout=0)
            except can.CanError as exc:
                log.warning("CAN receive failed: %s", exc)
                return
            if msg is None:
                return
            frame = self._frame(msg)
            if frame is not None:
                self.deliver(frame, time.monotonic())
            bus = self.bus  # a handler may have closed the last node

    def _drain_wire(self) -> None:
        while True:
            wire = self.wire  # a handler may have closed the last node
            if wire is None:
                return
            try:
                data = wire.recv()
            except OSError as exc:
                log.warning("CAN receive failed: %s", exc)
                return
            if data is None:
                return
            try:
                frame = unpack_datagram(data)
            except BadDatagram as exc:
                wire.bad += 1
                if wire.bad & (wire.bad - 1) == 0:  # the 1st, 2nd, 4th, 8th ...: a flood does not fill the log
                    log.warning("CAN: dropped a datagram that is no CAN frame (%d so far): %s", wire.bad, exc)
                continue
            if frame is not None:
                self.deliver(frame, time.monotonic())

    def _read_thread(self) -> None:
        while not self._stop.is_set():
            bus = self.bus
            if bus is None:
                return
            try:
                msg = bus.recv(timeout=0.05)
            except can.CanError as exc:
                log.warning("CAN receive failed: %s", exc)
                continue
            frame = None if msg is None else self._frame(msg)
            if frame is not None:
                with contextlib.suppress(RuntimeError):  # the loop closed under us
                    self.loop.call_soon_threadsafe(self._deliver_if_open, frame, time.monotonic())

    def _deliver_if_open(self, frame: Frame, stamp: float) -> None:
        if self.bus is not None:
            self.deliver(frame, stamp)


def _enlarge_receive_buffer(fd: int, size: int, name: str) -> None:
    sock = socket.fromfd(fd, socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    except OSError as exc:
        log.warning("%s: cannot enlarge the receive buffer: %s", name, exc)
    finally:
        sock.close()  # the duplicate only; the bus keeps its own descriptor


# The open buses of this process, by event loop and bus settings.
_BUSES: dict[_BusKey, _SharedBus] = {}


def _bus_key(loop: asyncio.AbstractEventLoop, config: CanBusConfig) -> _BusKey:
    return loop, tuple(sorted(config.bus_kwargs().items()))


class CanNode:
    """One device's view of the process's python-can bus: a dispatcher by frame id, read on the event loop.

    ``received`` counts the frames handed to this node (its ids and error
    frames), ``unhandled`` the frames on the bus, while this node was open, that
    no node of the process subscribes to.
    """

    def __init__(self, config: CanBusConfig, name: str, *, receive_buffer: int = RECEIVE_BUFFER) -> None:
        self.config = config
        self.name = name
        self.receive_buffer = receive_buffer
        self._shared: _SharedBus | None = None
        self._handlers: dict[int, Handler] = {}
        self._error_handlers: list[Handler] = []
        self._unhandled_base = 0
        self._unhandled_closed = 0
        self.received = 0
        self.sent = 0
        self.handler_errors = 0

    @property
    def is_open(self) -> bool:
        return self._shared is not None

    @property
    def bus(self) -> can.BusABC | None:
        """The python-can bus this node shares with the nodes of its process on the same settings (None if closed)."""
        return None if self._shared is None else self._shared.bus

    @property
    def unhandled(self) -> int:
        shared = self._shared
        if shared is None:
            return self._unhandled_closed
        return self._unhandled_closed + shared.unhandled - self._unhandled_base

    def subscribe(self, can_id: int, handler: Handler) -> None:
        """Call ``handler(frame, stamp)`` for every data frame with ``can_id`` (one handler per id and node)."""
        self._handlers[can_id] = handler
        if self._shared is not None:
            self._shared.route(self, can_id)

    def on_error_frame(self, handler: Handler) -> None:
        self._error_handlers.append(handler)

    async def open(self) -> None:
        if self._shared is not None:
            return
        loop = asyncio.get_running_loop()
        key = _bus_key(loop, self.config)
        shared = _BUSES.get(key)
        if shared is None:
            kwargs = self.config.bus_kwargs()
            try:
                bus = can.Bus(**kwargs)
            except (can.CanError, OSError, ValueError) as exc:
                raise HardwareError(f"{self.name}: cannot open CAN bus {kwargs}: {exc}") from exc
            shared = _SharedBus(key, bus, loop, self.config.interface)
            try:
                shared.start(self.name, self.receive_buffer, self.config)
            except BaseException:
                bus.shutdown()
                raise
            _BUSES[key] = shared
        shared.attach(self)
        self._shared = shared
        self._unhandled_base = shared.unhandled

    async def close(self) -> None:
        shared, self._shared = self._shared, None
        if shared is None:
            return
        self._unhandled_closed += shared.unhandled - self._unhandled_base
        shared.detach(self)
        if not shared.nodes:
            # out of the registry before the await, so that an open meanwhile makes a fresh bus
            if _BUSES.get(shared.key) is shared:
                del _BUSES[shared.key]
            await shared.stop()

    def send(self, frame: Frame) -> None:
        """Put ``frame`` on the bus; :class:`HardwareError` if the bus refuses it or is closed."""
        shared = self._shared
        bus = None if shared is None else shared.bus
        if shared is None or bus is None:
            raise HardwareError(f"{self.name}: CAN bus is not open")
        wire = shared.wire
        if wire is not None:
            try:
                wire.send(frame)
            except OSError as exc:
                raise HardwareError(f"{self.name}: CAN send failed: {exc}") from exc
            self.sent += 1
            return  # the kernel loops multicast back: the reader delivers it to this process's nodes
        msg = can.Message(
            arbitration_id=frame.can_id,
            data=frame.data,
            is_extended_id=False,
            is_error_frame=frame.error,
        )
        try:
            bus.send(msg)
        except can.CanError as exc:
            raise HardwareError(f"{self.name}: CAN send failed: {exc}") from exc
        self.sent += 1
        if shared.local_delivery:
            shared.loop.call_soon(shared._deliver_if_open, frame, time.monotonic())

    def _dispatch(self, frame: Frame, stamp: float) -> None:
        self.received += 1
        if frame.error:
            for h in list(self._error_handlers):
                self._call(h, frame, stamp)
            return
        handler = self._handlers.get(frame.can_id)
        if handler is None:
            return
        try:
            handler(frame, stamp)
        except Exception:
            self.handler_errors += 1
            log.exception("%s: handler of id 0x%03X failed", self.name, frame.can_id)

    def _call(self, handler: Handler, frame: Frame, stamp: float) -> None:
        try:
            handler(frame, stamp)
        except Exception:
            self.handler_errors += 1
            log.exception("%s: handler of id 0x%03X failed", self.name, frame.can_id)


__all__ = ["MAX_DATAGRAM", "RECEIVE_BUFFER", "BadDatagram", "CanNode", "Handler", "pack_datagram", "unpack_datagram"]
