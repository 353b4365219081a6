"""The lifecycle, bus-off tracking and request/reply the gateway's CAN adapters share (thesis 2.3).

Each adapter opens one :class:`shared.wire.can_bus.CanNode` (one python-can bus
per process, shared with every other node of the event loop; see that module
and docs/decisions/0001-one-can-bus-per-process.md) and subscribes to the
frames its device sends.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable

from services.robot_gateway.adapters.base import Lifecycle
from shared.cell import CanBusConfig
from shared.errors import CommsTimeout, HardwareError, InvalidInput, StateConflict
from shared.wire.can_bus import CanNode, Handler
from shared.wire.can_frames import Frame, decode_bus_off

log = logging.getLogger("aramis.gateway.can")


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

    async def _configure(self, probe: Callable[[], Awaitable[object]]) -> None:
        """UNCONFIGURED -> INACTIVE: open the bus and ``probe`` the node; a silent node closes it again."""
        if self._lifecycle != Lifecycle.UNCONFIGURED:
            raise StateConflict(f"{self.name}: configure from {self._lifecycle}")
        await self._open()
        try:
            await probe()
        except CommsTimeout:
            await self._close()
            raise
        self._lifecycle = Lifecycle.INACTIVE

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
            if not self._waiters:
                return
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
                async with asyncio.timeout(wait):
                    return await fut
            except TimeoutError:
                raise CommsTimeout(
                    f"{self.name}: no {what} from CAN node {self.node_id} within {wait:g} s",
                    node=self.node_id,
                ) from None
        finally:
            if entry in self._waiters:
                self._waiters.remove(entry)
