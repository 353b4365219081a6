"""One python-can bus on the asyncio event loop, and the lifecycle the CAN adapters share (thesis 2.3).

:class:`CanNode` opens a bus from :class:`shared.cell.CanBusConfig` (any python-can
interface: ``socketcan`` in a lab, ``udp_multicast`` in the simulated cell),
reads it on the event loop and hands each frame to the handler registered for
its id. The device simulators use it too (``services.device_sim.can_node``), so
the adapter side imports nothing from them.

Reading: the bus's file descriptor is watched with ``loop.add_reader`` and every
wake-up drains the bus with ``recv(timeout=0)`` until it is empty. An interface
without a file descriptor is read by a thread that passes frames to the loop
with ``call_soon_threadsafe``. On ``udp_multicast`` the receive buffer of the
socket is raised to 4 MiB: the default holds only about 256 frames, less than a
burst of the force amplifier while the loop is busy elsewhere.

Own frames: on ``udp_multicast`` a bus also receives what it sends. A node only
subscribes to ids that other nodes send (an adapter to feedback, the drive to
commands), so the echo meets no handler and is dropped.

Stamps are ``time.monotonic()`` when the frame is taken from the bus.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import threading
import time
from collections.abc import Callable

import can

from services.robot_gateway.adapters.base import Lifecycle
from shared.cell import CanBusConfig
from shared.errors import CommsTimeout, HardwareError, InvalidInput, StateConflict
from shared.wire.can_frames import Frame, decode_bus_off

log = logging.getLogger("aramis.gateway.can")

Handler = Callable[[Frame, float], None]

RECEIVE_BUFFER = 4 << 20


class CanNode:
    """A python-can bus read on the event loop, with a dispatcher by frame id."""

    def __init__(self, config: CanBusConfig, name: str, *, receive_buffer: int = RECEIVE_BUFFER) -> None:
        self.config = config
        self.name = name
        self.receive_buffer = receive_buffer
        self._bus: can.BusABC | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._handlers: dict[int, Handler] = {}
        self._error_handlers: list[Handler] = []
        self._fd = -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.received = 0
        self.sent = 0
        self.unhandled = 0
        self.handler_errors = 0

    @property
    def is_open(self) -> bool:
        return self._bus is not None

    def subscribe(self, can_id: int, handler: Handler) -> None:
        """Call ``handler(frame, stamp)`` for every data frame with ``can_id`` (one handler per id)."""
        self._handlers[can_id] = handler

    def on_error_frame(self, handler: Handler) -> None:
        self._error_handlers.append(handler)

    async def open(self) -> None:
        if self._bus is not None:
            return
        self._loop = asyncio.get_running_loop()
        try:
            bus = can.Bus(**self.config.bus_kwargs())
        except (can.CanError, OSError, ValueError) as exc:
            raise HardwareError(f"{self.name}: cannot open CAN bus {self.config.bus_kwargs()}: {exc}") from exc
        self._bus = bus
        try:
            fd = bus.fileno()
        except NotImplementedError:
            fd = -1
        if fd >= 0 and self.config.interface == "udp_multicast":
            self._enlarge_receive_buffer(fd)
        if fd >= 0:
            try:
                self._loop.add_reader(fd, self._drain)
                self._fd = fd
            except (NotImplementedError, ValueError, OSError):
                fd = -1
        if fd < 0:
            self._stop.clear()
            self._thread = threading.Thread(target=self._read_thread, name=f"can-{self.name}", daemon=True)
            self._thread.start()

    def _enlarge_receive_buffer(self, fd: int) -> None:
        sock = socket.fromfd(fd, socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.receive_buffer)
        except OSError as exc:
            log.warning("%s: cannot enlarge the receive buffer: %s", self.name, exc)
        finally:
            sock.close()  # the duplicate only; the bus keeps its own descriptor

    async def close(self) -> None:
        bus, self._bus = self._bus, None
        if bus is None:
            return
        if self._fd >= 0 and self._loop is not None:
            self._loop.remove_reader(self._fd)
            self._fd = -1
        if self._thread is not None:
            self._stop.set()
            await asyncio.to_thread(self._thread.join, 1.0)
            self._thread = None
        bus.shutdown()

    def send(self, frame: Frame) -> None:
        """Put ``frame`` on the bus; :class:`HardwareError` if the bus refuses it or is closed."""
        if self._bus is None:
            raise HardwareError(f"{self.name}: CAN bus is not open")
        msg = can.Message(
            arbitration_id=frame.can_id,
            data=frame.data,
            is_extended_id=False,
            is_error_frame=frame.error,
        )
        try:
            self._bus.send(msg)
        except can.CanError as exc:
            raise HardwareError(f"{self.name}: CAN send failed: {exc}") from exc
        self.sent += 1

    def _drain(self) -> None:
        bus = self._bus
        while bus is not None:
            try:
                msg = bus.recv(timeout=0)
            except can.CanError as exc:
                log.warning("%s: CAN receive failed: %s", self.name, exc)
                return
            if msg is None:
                return
            self._dispatch(msg, time.monotonic())
            bus = self._bus  # a handler may have closed the node

    def _read_thread(self) -> None:
        while not self._stop.is_set():
            bus, loop = self._bus, self._loop
            if bus is None or loop is None:
                return
            try:
                msg = bus.recv(timeout=0.05)
            except can.CanError as exc:
                log.warning("%s: CAN receive failed: %s", self.name, exc)
                continue
            if msg is not None:
                with contextlib.suppress(RuntimeError):  # the loop closed under us
                    loop.call_soon_threadsafe(self._dispatch, msg, time.monotonic())

    def _dispatch(self, msg: can.Message, stamp: float) -> None:
        self.received += 1
        frame = Frame(msg.arbitration_id, bytes(msg.data), bool(msg.is_error_frame))
        if frame.error:
            handlers = list(self._error_handlers)
        else:
            handler = self._handlers.get(frame.can_id)
            if handler is None:
                self.unhandled += 1
                return
            handlers = [handler]
        for h in handlers:
            try:
                h(frame, stamp)
            except Exception:
                self.handler_errors += 1
                log.exception("%s: handler of id 0x%03X failed", self.name, frame.can_id)


class CanAdapter:
    """Lifecycle, bus-off tracking and request/reply shared by the CAN adapters.

    Bus-off: an error frame of class CAN_ERR_BUSOFF that names this adapter's node
    (or no node: the local controller) marks the adapter disconnected; the next
    frame from the node marks it connected again, since a node that sends has
    recovered.
    """

    def __init__(self, name: str, bus: CanBusConfig, node: int, *, reply_timeout: float) -> None:
        if not 1 <= node <= 127:
            raise InvalidInput(f"CAN node id must be in 1..127, got {node}", field="node")
        if reply_timeout <= 0:
            raise InvalidInput("reply_timeout must be positive", field="reply_timeout")
        self.name = name
        self.node_id = node
        self.bus_config = bus
        self.reply_timeout = reply_timeout
        self._lifecycle = Lifecycle.UNCONFIGURED
        self._node: CanNode | None = None
        self.disconnected = False
        self._waiters: list[tuple[int, Callable[[Frame], bool], asyncio.Future[Frame]]] = []

    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    def _handlers(self) -> dict[int, Handler]:
        """The frames this adapter reads: id -> handler."""
        raise NotImplementedError

    async def _open(self) -> None:
        if self._lifecycle == Lifecycle.FINALIZED:
            raise StateConflict(f"{self.name}: shut down; create a new adapter")
        if self._node is not None:
            return
        node = CanNode(self.bus_config, self.name)
        for can_id, handler in self._handlers().items():
            node.subscribe(can_id, self._wrap(handler))
        node.on_error_frame(self._on_error_frame)
        await node.open()
        self._node = node

    async def _close(self) -> None:
        node, self._node = self._node, None
        for _, _, fut in self._waiters:
            if not fut.done():
                fut.cancel()
        self._waiters.clear()
        if node is not None:
            await node.close()

    def _wrap(self, handler: Handler) -> Handler:
        def on_frame(frame: Frame, stamp: float) -> None:
            self.disconnected = False
            handler(frame, stamp)
            for entry in list(self._waiters):
                can_id, predicate, fut = entry
                if can_id == frame.can_id and not fut.done() and predicate(frame):
                    fut.set_result(frame)
                    self._waiters.remove(entry)

        return on_frame

    def _on_error_frame(self, frame: Frame, stamp: float) -> None:
        try:
            node = decode_bus_off(frame)
        except InvalidInput:
            return
        if node is None or node == self.node_id:
            if not self.disconnected:
                log.warning("%s: node %d went bus-off", self.name, self.node_id)
            self.disconnected = True

    def _send(self, frame: Frame) -> bool:
        """Send without raising (the hot path); False if the bus refused the frame."""
        if self._node is None:
            return False
        try:
            self._node.send(frame)
        except HardwareError as exc:
            log.warning("%s: %s", self.name, exc.message)
            return False
        return True

    async def _request(
        self,
        frame: Frame | None,
        reply_id: int,
        predicate: Callable[[Frame], bool],
        what: str,
        timeout: float | None = None,
    ) -> Frame:
        """Send ``frame`` (if any) and wait for a reply with ``reply_id`` that satisfies ``predicate``."""
        if self._node is None:
            raise StateConflict(f"{self.name}: not configured")
        fut: asyncio.Future[Frame] = asyncio.get_running_loop().create_future()
        entry = (reply_id, predicate, fut)
        self._waiters.append(entry)
        try:
            if frame is not None:
                self._node.send(frame)
            wait = self.reply_timeout if timeout is None else timeout
            try:
                return await asyncio.wait_for(fut, wait)
            except TimeoutError:
                raise CommsTimeout(
                    f"{self.name}: no {what} from CAN node {self.node_id} within {wait:g} s",
                    node=self.node_id,
                ) from None
        finally:
            if entry in self._waiters:
                self._waiters.remove(entry)
