"""Gateway adapter for a Mitsubishi MELFA controller: data link + MXT real time (thesis 3.1.2).

The lifecycle of :mod:`services.robot_gateway.adapters.base` on the MELFA's
two channels (TCP data link, :mod:`shared.wire.datalink`; UDP real time,
:mod:`shared.wire.mxt`):

* ``configure``: connect, ``CNTLON``, read ``STATE`` and the joints (``DSTATE``).
* ``activate``: refused with :class:`DeviceFault` while the controller has an
  alarm latched (``reset_fault`` sends ``RSTALRM``); ``SRVON``, the joints
  (``DSTATE``: where the arm stands now, which after a fault or a stop is
  not where the last MXT reply saw it), then ``RUN<program>;1`` starts the
  MXT program; the UDP socket is opened.
* ``write``: one MOVE/JOINT datagram, encoded into a buffer allocated once;
  from the second on only its joints and ``TCount`` are written again
  (:func:`shared.wire.mxt.update_command_into`: the same bytes). ``TCount``
  numbers the datagrams (the controller echoes it), so ``reply_lag`` tells how
  many datagrams the newest reply is behind.
* ``read``: the newest reply, its ``dat`` asked for as FB_JOINT (the encoder
  feedback; :func:`shared.wire.mxt.decode_joint_reply`, the checks of a whole
  decode); ``counter`` is the controller's ``CCount``.
* ``deactivate``: ``END`` datagram (its reply awaited briefly, so that it
  reaches the controller before the program is stopped), ``STOP``, ``SRVOFF``.
* ``shutdown``: ``CNTLOFF`` and close.

Choices:

* **Faults are seen through STATE polling.** An MXT reply carries no status,
  and a controller with an alarm stops its program and falls silent, so while
  ACTIVE a task asks ``STATE`` every ``state_period`` seconds; an alarm or the
  servo off makes ``read`` report ``FAULT`` with the ``ERRORMES`` text.
* **A lost data link is a lost controller.** EOF or a reset on the TCP
  connection (a controller reboot), or a data-link request unanswered within
  ``timeout`` (the request/reply pairing is then lost), close both sockets;
  ``read`` and ``write`` report ``DISCONNECTED`` and the lifecycle returns to
  UNCONFIGURED, so ``configure`` and ``activate`` bring the arm back.
* Data-link requests are serialized by a lock: one request, one reply.
  A request once written is always read to its reply, in a task of its
  own, even when its caller is cancelled while it waits (the STATE poller
  that ``deactivate`` stops, a command whose client went away): a reply left
  unread would answer the next request, and every later one would read the
  reply of the one before it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from typing import Any

import numpy as np

from services.robot_gateway.adapters.base import JointReading, Lifecycle, Status
from shared.cell import ArmConfig
from shared.errors import CommsTimeout, DeviceFault, HardwareError, InvalidInput, StateConflict
from shared.kinematics.transforms import FloatArray
from shared.wire import datalink, mxt

_log = logging.getLogger("aramis.gateway.melfa")

#: Replies whose latency is kept (about two minutes at the 7.11 ms cycle with two datagrams each).
LATENCY_WINDOW = 1 << 15


class _Link(Exception):
    """The data link is gone (EOF, reset or no reply)."""


class _RealtimeProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: MelfaAdapter) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.owner._on_reply(data)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the controller reboots: replies just stop.
        self.owner.udp_errors += 1


class MelfaAdapter:
    """:class:`~services.robot_gateway.adapters.base.RobotInterface` of one MELFA arm."""

    joint_names: tuple[str, ...] = ("j1", "j2", "j3", "j4", "j5", "j6")

    def __init__(
        self,
        name: str,
        host: str,
        port: int,
        realtime_port: int,
        *,
        robot_no: int = 1,
        slot: int = 1,
        program: str = "MXT",
        timeout: float = 1.0,
        state_period: float = 0.05,
    ) -> None:
        self.name = name
        self.host = host
        self.port = port
        self.realtime_port = realtime_port
        self.robot_no = robot_no
        self.slot = slot
        self.program = program
        self.timeout = timeout
        self.state_period = state_period
        self._lifecycle = Lifecycle.UNCONFIGURED
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._lock = asyncio.Lock()
        self._udp: asyncio.DatagramTransport | None = None
        self._poller: asyncio.Task[None] | None = None
        self._disconnected = False
        self._fault: str | None = None
        self.state: dict[str, str] = {}  # the newest STATE fields
        # Hot-loop buffers, allocated once.
        self._buf = bytearray(mxt.MXT_SIZE)
        self._cmd = np.zeros(8)
        self._packet = mxt.MxtPacket(
            command=mxt.MXT_CMD_MOVE,
            send_type=mxt.MXT_TYP_JOINT,
            recv_type=mxt.MXT_TYP_FB_JOINT,
            dat=mxt.MxtData(values=self._cmd),
        )
        self._reading = JointReading(position=np.zeros(6))
        self._primed = False  # _buf holds a MOVE of _packet: only the joints and TCount change
        self._new = False
        self._tcount = 0  # of the newest datagram sent
        self._echo = 0  # TCount of the newest reply
        self._end_seen: asyncio.Event | None = None
        self._end_tcount = -1
        # Send time of each TCount and the newest reply latencies (send to reply), for the
        # gateway's statistics and ``aramis bench sim``.
        self._sent_at = np.zeros(0x10000)
        self._latency = np.zeros(LATENCY_WINDOW)
        self._latency_n = 0
        self.sent = 0
        self.replies = 0
        self.bad_replies = 0
        self.udp_errors = 0

    @classmethod
    def from_arm(cls, arm: ArmConfig, **overrides: Any) -> MelfaAdapter:
        if arm.controller.protocol != "melfa-mxt" or arm.controller.realtime_port is None:
            raise InvalidInput(f"arm {arm.name!r} has no MELFA MXT controller", field="controller")
        kwargs: dict[str, Any] = {
            "host": arm.controller.host,
            "port": arm.controller.port,
            "realtime_port": arm.controller.realtime_port,
        }
        kwargs.update(overrides)
        return cls(arm.name, **kwargs)

    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    @property
    def reply_lag(self) -> int:
        """Datagrams sent after the one the newest reply answers (TCount, mod 2^16)."""
        return (self._tcount - self._echo) & 0xFFFF

    # -- data link -------------------------------------------------------

    async def _request(self, command: str, args: str = "") -> datalink.Reply:
        exchange = asyncio.ensure_future(self._exchange(command, args))
        try:
            line = await asyncio.shield(exchange)
        except asyncio.CancelledError:
            # The exchange goes on to its reply without the caller (module docstring).
            exchange.add_done_callback(self._orphaned)
            raise
        try:
            return datalink.parse_reply(line)
        except InvalidInput as exc:
            raise _Link(f"garbled reply to {command}: {exc.message}") from exc

    def _orphaned(self, exchange: asyncio.Future[bytes]) -> None:
        """An exchange whose caller was cancelled has ended: a lost link is still a lost link."""
        if not exchange.cancelled() and isinstance(exchange.exception(), _Link):
            self._drop_connection(str(exchange.exception()))

    async def _exchange(self, command: str, args: str) -> bytes:
        """Write one request and read its reply line, under the lock."""
        async with self._lock:
            # Checked under the lock: a request queued behind one that lost the
            # connection must not write to the closed link.
            if self._writer is None or self._reader is None:
                raise _Link("not connected")
            try:
                self._writer.write(datalink.format_request(self.robot_no, self.slot, command, args))
                await self._writer.drain()
                async with asyncio.timeout(self.timeout):
                    line = await self._reader.readuntil(datalink.TERMINATOR)
            except TimeoutError as exc:
                raise _Link(f"no reply to {command} within {self.timeout} s") from exc
            except (asyncio.IncompleteReadError, ConnectionError, OSError) as exc:
                raise _Link(f"connection lost during {command}: {exc!r}") from exc
        return line

    async def _error_text(self, number: int | None) -> str:
        if number is None:
            return "unknown error"
        try:
            reply = await self._request("ERRORMES", str(number))
        except _Link as exc:
            self._drop_connection(str(exc))  # the request/reply pairing is lost with it (module docstring)
            return f"error {number}"
        if not reply.ok:
            return f"error {number}"
        _, _, text = reply.data.partition(";")
        return f"{number}: {text or reply.data}"

    async def _checked(self, command: str, args: str = "", *, error: type[HardwareError] = HardwareError) -> str:
        """Send a command; a QeR becomes ``error`` with the controller's message, a lost link CommsTimeout."""
        try:
            reply = await self._request(command, args)
        except _Link as exc:
            self._drop_connection(str(exc))
            raise CommsTimeout(f"{self.name}: {exc}") from exc
        if not reply.ok:
            text = await self._error_text(reply.error)
            raise error(f"{self.name}: {command} refused: {text}", error_number=reply.error)
        return reply.data

    async def _read_state(self) -> dict[str, str]:
        data = await self._checked("STATE")
        try:
            self.state = datalink.parse_fields(data)
        except InvalidInput as exc:
            raise HardwareError(f"{self.name}: unreadable STATE {data!r}: {exc.message}") from exc
        return self.state

    async def _read_joints(self) -> FloatArray:
        data = await self._checked("DSTATE")
        try:
            return datalink.parse_joints(data)
        except InvalidInput as exc:
            raise HardwareError(f"{self.name}: unreadable DSTATE {data!r}: {exc.message}") from exc

    # -- lifecycle -------------------------------------------------------

    async def configure(self) -> None:
        if self._lifecycle is not Lifecycle.UNCONFIGURED:
            raise StateConflict(f"{self.name}: configure needs UNCONFIGURED, is {self._lifecycle}")
        try:
            async with asyncio.timeout(self.timeout):
                self._reader, self._writer = await asyncio.open_connection(self.host, self.port)
        except (TimeoutError, OSError) as exc:
            raise CommsTimeout(f"{self.name}: controller {self.host}:{self.port} not reachable: {exc!r}") from exc
        self._disconnected = False
        self._fault = None
        try:
            await self._checked("CNTLON")
            await self._read_state()
            q = await self._read_joints()
        except HardwareError:
            self._close_link()
            raise
        self._reading.position[:] = q
        self._reading.status = Status.NOT_ACTIVE
        self._lifecycle = Lifecycle.INACTIVE
        _log.info("%s: configured, joints %s rad", self.name, q.round(4).tolist())

    async def activate(self) -> None:
        if self._lifecycle is not Lifecycle.INACTIVE:
            raise StateConflict(f"{self.name}: activate needs INACTIVE, is {self._lifecycle}")
        state = await self._read_state()
        if state.get("ALM") == "1":
            text = await self._error_text(int(state.get("ERR", "0") or 0))
            raise DeviceFault(f"{self.name}: alarm latched: {text} (reset_fault first)")
        await self._checked("SRVON", error=DeviceFault)
        loop = asyncio.get_running_loop()
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _RealtimeProtocol(self), remote_addr=(self.host, self.realtime_port)
            )
        except OSError as exc:
            raise CommsTimeout(f"{self.name}: real-time socket: {exc!r}") from exc
        self._udp = transport
        try:
            # The arm's first setpoint is where it stands (module docstring).
            q = await self._read_joints()
            await self._checked("RUN", f"{self.program};1", error=DeviceFault)
        except HardwareError:
            self._close_udp()
            raise
        self._reading.position[:] = q
        self._new = False
        self._fault = None
        self._reading.fresh = False
        self._reading.missed = 0
        self._reading.status = Status.NO_REPLY
        self._reading.alarm = None
        self._lifecycle = Lifecycle.ACTIVE
        self._poller = loop.create_task(self._poll_state(), name=f"melfa-{self.name}-state")
        _log.info("%s: active", self.name)

    async def deactivate(self) -> None:
        if self._lifecycle is not Lifecycle.ACTIVE:
            raise StateConflict(f"{self.name}: deactivate needs ACTIVE, is {self._lifecycle}")
        await self._leave_realtime(send_end=True)
        await self._checked("STOP")
        await self._checked("SRVOFF")
        self._lifecycle = Lifecycle.INACTIVE

    async def shutdown(self) -> None:
        if self._lifecycle is Lifecycle.ACTIVE:
            await self.deactivate()
        if self._lifecycle is Lifecycle.INACTIVE:
            with contextlib.suppress(HardwareError):
                await self._checked("CNTLOFF")
        self._close_link()
        self._close_udp()
        self._lifecycle = Lifecycle.FINALIZED

    async def reset_fault(self) -> None:
        if self._lifecycle is Lifecycle.ACTIVE:
            # The alarm already stopped the controller's program; END would only be rejected.
            await self._leave_realtime(send_end=False)
            self._lifecycle = Lifecycle.INACTIVE
        if self._lifecycle is not Lifecycle.INACTIVE:
            raise StateConflict(f"{self.name}: reset_fault needs a configured interface, is {self._lifecycle}")
        await self._checked("RSTALRM", error=DeviceFault)
        self._fault = None
        await self._read_state()

    async def _leave_realtime(self, *, send_end: bool) -> None:
        await self._stop_poller()
        if send_end and self._udp is not None:
            self._end_seen = asyncio.Event()
            self._packet.command = mxt.MXT_CMD_END
            self._send()
            self._end_tcount = self._tcount
            self._packet.command = mxt.MXT_CMD_MOVE
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(min(self.timeout, 0.5)):
                    await self._end_seen.wait()
            self._end_seen = None
        self._close_udp()

    async def _stop_poller(self) -> None:
        task, self._poller = self._poller, None
        if task is not None and task is not asyncio.current_task():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    async def _poll_state(self) -> None:
        # Python 3.11's wait_for could swallow a cancel that met a finished reply, and the
        # poller then ran on while _stop_poller waited for it: the loop also ends once
        # _stop_poller has let go of it, and the waits use asyncio.timeout.
        while self._poller is asyncio.current_task():
            await asyncio.sleep(self.state_period)
            try:
                reply = await self._request("STATE")
                fields = datalink.parse_fields(reply.data) if reply.ok else {}
            except (_Link, InvalidInput) as exc:
                self._poller = None  # this task ends here; nobody must cancel it
                self._drop_connection(str(exc))
                return
            self.state = fields
            if fields.get("ALM") == "1" or fields.get("SRV") != "1" or fields.get("RT") != "1":
                if self._fault is None:
                    number = int(fields.get("ERR", "0") or 0)
                    if fields.get("ALM") == "1":
                        self._fault = await self._error_text(number)
                    elif fields.get("SRV") != "1":
                        self._fault = "servo off"
                    else:
                        self._fault = "real-time program not running"
                    _log.warning("%s: fault: %s", self.name, self._fault)

    def _drop_connection(self, why: str) -> None:
        if self._disconnected:
            return
        _log.warning("%s: disconnected: %s", self.name, why)
        self._disconnected = True
        if self._poller is not None and self._poller is not asyncio.current_task():
            self._poller.cancel()
        self._poller = None
        self._close_link()
        self._close_udp()
        if self._lifecycle is not Lifecycle.FINALIZED:
            self._lifecycle = Lifecycle.UNCONFIGURED
        self._reading.status = Status.DISCONNECTED
        self._reading.fresh = False

    def _close_link(self) -> None:
        if self._writer is not None:
            self._writer.close()
        self._writer = None
        self._reader = None

    def _close_udp(self) -> None:
        if self._udp is not None:
            self._udp.close()
        self._udp = None

    # -- real-time loop --------------------------------------------------

    def _send(self) -> None:
        self._tcount = (self._tcount + 1) & 0xFFFF
        self._packet.tcount = self._tcount
        if self._primed and self._packet.command == mxt.MXT_CMD_MOVE:
            mxt.update_command_into(self._buf, self._cmd, self._tcount)
        else:
            mxt.encode_into(self._buf, self._packet)
            self._primed = self._packet.command == mxt.MXT_CMD_MOVE
        assert self._udp is not None
        self._sent_at[self._tcount] = time.perf_counter()
        self._udp.sendto(self._buf)
        self.sent += 1

    def write(self, t: float, dt: float, q: FloatArray) -> Status:
        """Send the joint command ``q`` (6,) rad for this cycle; never blocks."""
        if self._disconnected:
            return Status.DISCONNECTED
        if self._lifecycle is not Lifecycle.ACTIVE or self._udp is None:
            return Status.NOT_ACTIVE
        if getattr(q, "shape", None) != (6,) or not np.isfinite(q).all():
            return Status.INVALID
        self._cmd[:6] = q
        self._send()
        return Status.OK

    def _on_reply(self, data: bytes) -> None:
        try:
            reply = mxt.decode_joint_reply(data)
        except InvalidInput:
            self.bad_replies += 1
            return
        if reply is None:  # a reply without joints in dat
            self.bad_replies += 1
            return
        tcount, ccount, values = reply
        joints = values[:6]
        if not all(map(math.isfinite, joints)):
            # binary floats can carry NaN or infinity, which no check downstream expects in feedback: a
            # corrupt reply counts as none, and a controller that sends only those goes silent and faults
            self.bad_replies += 1
            return
        self.replies += 1
        self._latency[self._latency_n % LATENCY_WINDOW] = time.perf_counter() - self._sent_at[tcount & 0xFFFF]
        self._latency_n += 1
        if self._end_seen is not None and tcount == self._end_tcount:
            self._end_seen.set()
        self._reading.position[:] = joints
        self._reading.stamp = time.monotonic()
        self._reading.counter = ccount
        self._echo = tcount
        self._new = True

    def reply_latencies(self) -> FloatArray:
        """Send-to-reply times of the newest replies (up to ``LATENCY_WINDOW``), s, oldest first."""
        n = min(self._latency_n, LATENCY_WINDOW)
        start = self._latency_n - n
        idx = (np.arange(start, start + n)) % LATENCY_WINDOW
        return self._latency[idx].copy()

    def read(self, t: float, dt: float) -> JointReading:
        """The newest feedback (the returned object is reused: copy ``position`` to keep it)."""
        r = self._reading
        if self._disconnected:
            r.status = Status.DISCONNECTED
            r.fresh = False
            return r
        if self._lifecycle is not Lifecycle.ACTIVE:
            r.status = Status.NOT_ACTIVE
            r.fresh = False
            return r
        if self._new:
            r.fresh = True
            r.missed = 0
            self._new = False
        else:
            r.fresh = False
            r.missed += 1
        if self._fault is not None:
            r.status = Status.FAULT
            r.alarm = self._fault
        else:
            r.status = Status.OK if r.fresh else Status.NO_REPLY
            r.alarm = None
        return r
