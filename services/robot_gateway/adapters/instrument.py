"""The instrument's four drive wheels over CAN: the :class:`InstrumentInterface` port (thesis 2.6).

Lifecycle:

* ``configure`` opens the bus and waits for a feedback frame of the drive node
  (:class:`CommsTimeout` if none comes within ``reply_timeout``);
* ``activate`` sends ENABLE and waits for a status frame that says enabled
  (:class:`DeviceFault` if the drive reports a latched fault instead);
* ``deactivate`` sends DISABLE; ``shutdown`` deactivates and closes the bus.

Loop contract: ``write`` sends the command frame when it differs from the last
one sent, and an unchanged one again once ``keepalive`` (10 ms) has passed, so
the drive's 100 ms watchdog sees a holding gateway ten times over while a
holding instrument costs the bus 100 frames a second instead of 333 (what an
RPDO with an event timer does on a CANopen drive). The keepalive is short so
that a stalled gateway loop trips the drive's watchdog hardly sooner than
with a command every cycle (after 90 ms of stall instead of 97). It sends nothing at all if
the interface is not ACTIVE (``NOT_ACTIVE``), the wheels are not four finite
angles within the wire range (``INVALID``), the drive reports a fault
(``FAULT``) or the node is bus-off (``DISCONNECTED``). ``read`` returns the newest
feedback; its status is ``DISCONNECTED`` after the node's bus-off error frame
(until the node sends again), ``FAULT`` with the drive's text while a fault is
latched, else ``OK`` for fresh feedback and ``NO_REPLY`` for none.

A fault frame disables the drive, so the adapter drops to INACTIVE with it;
``reset_fault`` clears the fault and leaves the interface INACTIVE (activate
again), as the robot adapters do.
"""

from __future__ import annotations

import numpy as np

from services.robot_gateway.adapters.base import InstrumentReading, Lifecycle, Status
from services.robot_gateway.adapters.can_bus import CanAdapter
from shared.cell import CanBusConfig, InstrumentConfig
from shared.errors import CommsTimeout, DeviceFault, InvalidInput, StateConflict
from shared.kinematics.transforms import FloatArray
from shared.wire.can_bus import Handler
from shared.wire.can_frames import (
    FC_EMCY,
    FC_TPDO1,
    DriveControl,
    DriveStatus,
    Frame,
    cob_id,
    decode_drive_feedback,
    decode_drive_status,
    describe_drive_status,
    encode_drive_command,
    encode_drive_control,
)

#: An unchanged command is sent again after this long, s (module docstring).
KEEPALIVE = 0.01


class CanInstrumentAdapter(CanAdapter):
    """Drive wheels of one instrument on the CAN bus."""

    def __init__(self, name: str, bus: CanBusConfig, node: int, *, reply_timeout: float = 1.0) -> None:
        super().__init__(name, bus, node, reply_timeout=reply_timeout)
        self._feedback_id = cob_id(FC_TPDO1, node)
        self._status_id = cob_id(FC_EMCY, node)
        self._reading = InstrumentReading(wheels=np.zeros(4))
        self._latest = np.zeros(4)
        self._latest_stamp = 0.0
        self._fresh = False
        self._drive: DriveStatus | None = None
        self.fault: str | None = None
        self.keepalive = KEEPALIVE
        self._sent: Frame | None = None  # the last command frame on the bus, and when (the tick's time)
        self._sent_at = 0.0
        self._sent_wheels: list[float] = []  # the wheels of the command on the bus, as Python floats
        self.frames_sent = 0
        self.rejected = 0

    @classmethod
    def from_instrument(cls, name: str, instrument: InstrumentConfig, bus: CanBusConfig) -> CanInstrumentAdapter:
        if instrument.drive_node is None:
            raise InvalidInput("the instrument has no drive_node", field="drive_node")
        return cls(name, bus, instrument.drive_node)

    def _handlers(self) -> dict[int, Handler]:
        return {self._feedback_id: self._on_feedback, self._status_id: self._on_status}

    def _on_feedback(self, frame: Frame, stamp: float) -> None:
        try:
            self._latest[:] = decode_drive_feedback(frame, self.node_id)
        except InvalidInput:
            self.rejected += 1
            return
        self._latest_stamp = stamp
        self._fresh = True

    def _on_status(self, frame: Frame, stamp: float) -> None:
        try:
            status = decode_drive_status(frame, self.node_id)
        except InvalidInput:
            self.rejected += 1
            return
        self._drive = status
        if status.faulted:
            self.fault = describe_drive_status(status)
            if self._lifecycle == Lifecycle.ACTIVE:
                self._lifecycle = Lifecycle.INACTIVE

    async def configure(self) -> None:
        await self._configure(lambda: self._request(None, self._feedback_id, lambda f: True, "drive feedback"))

    async def activate(self) -> None:
        if self._lifecycle == Lifecycle.ACTIVE:
            return
        if self._lifecycle != Lifecycle.INACTIVE:
            raise StateConflict(f"{self.name}: activate from {self._lifecycle}")
        if self.fault is not None:
            raise DeviceFault(f"{self.name}: drive fault latched: {self.fault}; reset it first")
        reply = await self._request(
            encode_drive_control(self.node_id, DriveControl.ENABLE),
            self._status_id,
            lambda f: self._answers_enable(f),
            "enabled status",
        )
        status = decode_drive_status(reply, self.node_id)
        if status.faulted:
            raise DeviceFault(f"{self.name}: drive refused enable: {describe_drive_status(status)}")
        self._sent = None  # the first command after enable goes out whatever it holds
        # The drive answered ENABLE, so it is not silent: the reads without feedback counted while
        # the arm stood faulted must not fault it again before the drive's next feedback frame
        # (4 ms) reaches this side.
        self._reading.missed = 0
        self._lifecycle = Lifecycle.ACTIVE

    def _answers_enable(self, frame: Frame) -> bool:
        try:
            status = decode_drive_status(frame, self.node_id)
        except InvalidInput:
            return False
        return status.enabled or status.faulted

    async def deactivate(self) -> None:
        if self._lifecycle != Lifecycle.ACTIVE:
            return
        self._lifecycle = Lifecycle.INACTIVE
        try:
            await self._request(
                encode_drive_control(self.node_id, DriveControl.DISABLE),
                self._status_id,
                lambda f: not decode_drive_status(f, self.node_id).enabled,
                "disabled status",
            )
        except CommsTimeout:
            pass  # the drive's watchdog stops it anyway once the commands stop

    async def shutdown(self) -> None:
        if self._lifecycle == Lifecycle.FINALIZED:
            return
        await self.deactivate()
        await self._close()
        self._lifecycle = Lifecycle.FINALIZED

    async def reset_fault(self) -> None:
        if self._lifecycle not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            raise StateConflict(f"{self.name}: reset_fault from {self._lifecycle}")
        self._lifecycle = Lifecycle.INACTIVE
        await self._request(
            encode_drive_control(self.node_id, DriveControl.RESET_FAULT),
            self._status_id,
            lambda f: not decode_drive_status(f, self.node_id).faulted,
            "fault-free status",
        )
        self.fault = None

    def write(self, t: float, dt: float, wheels: FloatArray) -> Status:
        if self.disconnected:
            return Status.DISCONNECTED
        if self.fault is not None:
            return Status.FAULT
        if self._lifecycle != Lifecycle.ACTIVE:
            return Status.NOT_ACTIVE
        w = np.asarray(wheels, dtype=np.float64)
        if w.shape != (4,):
            return Status.INVALID
        values = w.tolist()
        if self._sent is not None and t - self._sent_at < self.keepalive and values == self._sent_wheels:
            return Status.OK  # the command on the bus already (checked when it was encoded)
        try:
            frame = encode_drive_command(self.node_id, values)
        except InvalidInput:
            return Status.INVALID
        if frame == self._sent and t - self._sent_at < self.keepalive:
            return Status.OK
        if not self._send(frame):
            return Status.DISCONNECTED
        self._sent, self._sent_at = frame, t
        self._sent_wheels = values
        self.frames_sent += 1
        return Status.OK

    def read(self, t: float, dt: float) -> InstrumentReading:
        r = self._reading
        r.wheels[:] = self._latest
        r.stamp = self._latest_stamp
        r.fresh = self._fresh
        r.missed = 0 if self._fresh else r.missed + 1
        self._fresh = False
        r.fault = self.fault
        if self._lifecycle in (Lifecycle.UNCONFIGURED, Lifecycle.FINALIZED):
            r.status = Status.NOT_ACTIVE
        elif self.disconnected:
            r.status = Status.DISCONNECTED
        elif self.fault is not None:
            r.status = Status.FAULT
        else:
            r.status = Status.OK if r.fresh else Status.NO_REPLY
        return r
