"""Online control: start and stop a program's arms, recording with "Write Data" (thesis 3.4.1).

The online GUI of the thesis (fig. 3.19) selects a program (which arms, which
master drives which arm), options, and with the check box *Write Data* and a
name, a data set that records "all parameters of the system (postures,
forces, switch states etc.)" while online control runs. Pressing *Start*
starts the real-time interface of the program's robots and moves them "into
the situs"; the foot switch then connects the masters (the haptics service).

Here :class:`OnlineControl` is that start and stop on the gateway:

* **start** (``POST /api/online/start``, :class:`OnlineStart`): every arm
  of the program must be DISABLED or ENABLED (a FAULT is reset first, by the
  operator: 409 naming ``arms``). With ``write_data`` the recorder
  (``services.skill_learning``) is asked first, over ``topics.RECORDING_START``,
  so that the data set holds the start itself; a refusal (the name is taken, a
  recording runs) or no recorder on the bus is the error of the start, and no
  arm moves. Then each arm is enabled and homed (the home posture is the
  instruments' initial posture in the situs, thesis 3.4.1 step 2), and the
  start answers once every arm stands homed. If an arm fails on the way (its
  command is refused, or it goes to FAULT while it homes), the arms already
  started are stopped under control and the recording is stopped: a start is
  all or nothing, and its error (503) names each arm that failed and why in
  ``details.arms``. (A state refusal of one arm's command is reported this way
  too: it is that arm that did not start.)
* **While it runs**, ``GET /api/online`` shows each arm's state (``arm_states``)
  and ``ok`` is false once one of them is in FAULT: online control does not
  claim to run an arm that stopped.
* **stop** (``POST /api/online/stop``): a controlled stop of the program's
  arms (they stay ENABLED and hold; disable is the arms' own command), then
  the recording is stopped, waiting until the recorder has stored every
  sample (``RecordingStop.wait``).
* Stopping the gateway with online control running stops its recording too.

The data set's ``program`` is the program's name and its ``notes`` list the
arms, so a replay knows what was connected.
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from services.robot_gateway.client import ControlClient
from shared import topics
from shared.bus import Bus
from shared.errors import AramisError, HardwareError, InvalidInput, StateConflict
from shared.schemas.samples import RecordingStart, RecordingStatus, RecordingStop

log = logging.getLogger("aramis.gateway.online")

#: Seconds the recorder has to answer a start (it opens a data set in the store).
START_TIMEOUT = 5.0
#: Seconds the program's arms have to stand homed after the start (the longest homing move of the cells
#: is ~10 s at their joint velocity limits).
HOME_TIMEOUT = 60.0
#: How often the arms' states are looked at while they home, s.
POLL = 0.02


class OnlineStart(BaseModel):
    """The online GUI's settings when *Start* is pressed (thesis 3.4.1, fig. 3.19)."""

    model_config = ConfigDict(extra="forbid")

    program: str = Field(default="", max_length=200, description="program name, e.g. '2 arms: manual'")
    arms: list[str] | None = Field(default=None, description="arms the program starts; default: every arm")
    write_data: bool = Field(default=False, description="record everything into a new data set")
    dataset: str | None = Field(default=None, max_length=200, description="name of the data set (with write_data)")
    operator: str = Field(default="", max_length=200)
    notes: str = Field(default="")


class OnlineStop(RecordingStop):
    """The body of ``POST /api/online/stop``: the recorder's own stop request, passed on as it is."""


class OnlineArm(BaseModel):
    state: str
    is_homed: bool
    fault: str | None = None


class OnlinePublic(BaseModel):
    """Whether online control runs, with what, and its recording."""

    running: bool
    ok: bool = Field(default=True, description="false while an arm of the running program is in FAULT")
    program: str | None = None
    arms: list[str] = Field(default_factory=list)
    arm_states: dict[str, OnlineArm] = Field(default_factory=dict, description="each arm of the program now")
    started: float | None = Field(default=None, description="Unix time of the start")
    recording: RecordingStatus | None = Field(default=None, description="the recorder's answer, with write_data")


class OnlineControl:
    """Start and stop of online control on one gateway (module docstring)."""

    def __init__(self, control: ControlClient, bus: Bus | None) -> None:
        self.control = control
        self.bus = bus
        self.running = False
        self.program: str | None = None
        self.arms: list[str] = []
        self.started: float | None = None
        self.recording: RecordingStatus | None = None
        self._lock = asyncio.Lock()

    def public(self) -> dict[str, Any]:
        states: dict[str, OnlineArm] = {}
        if self.running and self.control.alive:
            for name in self.arms:
                a = self.control.arm(name)
                states[name] = OnlineArm(state=a.state, is_homed=a.is_homed, fault=a.fault)
        ok = not self.running or (self.control.alive and all(s.state != "FAULT" for s in states.values()))
        return OnlinePublic(
            running=self.running,
            ok=ok,
            program=self.program,
            arms=self.arms,
            arm_states=states,
            started=self.started,
            recording=self.recording,
        ).model_dump()

    async def start(self, req: OnlineStart) -> dict[str, Any]:
        async with self._lock:
            return await self._start(req)

    async def _start(self, req: OnlineStart) -> dict[str, Any]:
        ctl = self.control
        if self.running:
            raise StateConflict(f"online control runs already (program {self.program!r})", field="program")
        names = ctl.arm_names if req.arms is None else list(dict.fromkeys(req.arms))
        if not names:
            raise InvalidInput("a program needs at least one arm", field="arms")
        for name in names:
            state = ctl.arm(name).state  # NotFound naming the arm
            if state not in ("DISABLED", "ENABLED"):
                raise StateConflict(f"arm {name} is {state}: reset it before starting online control", field="arms")
        if req.write_data and not (req.dataset or "").strip():
            raise InvalidInput("write_data needs the name of the data set", field="dataset")
        recording: RecordingStatus | None = None
        if req.write_data:
            recording = await self._start_recording(req, names)
        try:
            for name in names:
                try:
                    a = ctl.arm(name)
                    if a.state == "DISABLED":
                        a = await ctl.arm_command(name, "enable")
                    if not a.is_homed and not a.is_busy:
                        await ctl.arm_command(name, "home")
                except AramisError as exc:
                    raise HardwareError(
                        f"online control did not start: {name}: {exc.message}", field="arms", arms={name: exc.message}
                    ) from exc
            await self._homed(names)
        except AramisError as exc:
            log.warning("online control did not start: %s", exc.message)
            for name in names:
                try:
                    await ctl.arm_command(name, "hold")
                except AramisError as stop_exc:
                    log.warning("online control: %s did not stop: %s", name, stop_exc.message)
            if recording is not None:
                await self._stop_recording(RecordingStop())
            raise
        self.running = True
        self.program = req.program
        self.arms = names
        self.started = time.time()
        self.recording = recording
        log.info(
            "online control started: %r, arms %s, data set %r",
            req.program,
            names,
            req.dataset if recording is not None else None,
        )
        return self.public()

    async def _homed(self, names: list[str]) -> None:
        """Until every arm of ``names`` stands homed; HardwareError naming each arm that failed instead."""
        deadline = time.monotonic() + HOME_TIMEOUT
        while True:
            failed: dict[str, str] = {}
            waiting = []
            for name in names:
                a = self.control.arm(name)
                if a.state == "FAULT":
                    failed[name] = f"FAULT: {a.fault}"
                elif a.state != "ENABLED":
                    failed[name] = f"{a.state}"
                elif not a.is_homed:
                    if not a.is_busy:
                        failed[name] = "stopped before it was homed"
                    else:
                        waiting.append(name)
            if failed:
                text = "; ".join(f"{n}: {why}" for n, why in failed.items())
                raise HardwareError(f"online control did not start: {text}", field="arms", arms=failed)
            if not waiting:
                return
            if time.monotonic() > deadline:
                raise HardwareError(
                    f"online control did not start: {', '.join(waiting)} not homed within {HOME_TIMEOUT:.0f} s",
                    field="arms",
                    arms=dict.fromkeys(waiting, "not homed in time"),
                )
            await asyncio.sleep(POLL)

    async def stop(self, req: OnlineStop) -> dict[str, Any]:
        async with self._lock:
            if not self.running:
                raise StateConflict("online control is not running", field="program")
            for name in self.arms:
                try:
                    await self.control.arm_command(name, "hold")
                except AramisError as exc:
                    log.warning("online control: %s did not stop: %s", name, exc.message)
            if self.recording is not None:
                self.recording = await self._stop_recording(req)
            self.running = False
            log.info("online control stopped: %r", self.program)
            return self.public()

    async def shutdown(self) -> None:
        """The gateway stops: end the recording of a running online control (best effort)."""
        if self.running and self.recording is not None:
            try:
                self.recording = await self._stop_recording(OnlineStop(wait=5.0))
            except AramisError as exc:
                log.warning("online control: the recording did not stop cleanly: %s", exc.message)
        self.running = False

    async def _start_recording(self, req: OnlineStart, names: list[str]) -> RecordingStatus:
        bus = self.bus
        if bus is None:
            raise StateConflict("write_data needs the bus: this gateway runs without NATS", field="write_data")
        notes = f"arms: {', '.join(names)}" + (f"\n{req.notes}" if req.notes else "")
        body = RecordingStart(name=(req.dataset or "").strip(), program=req.program, operator=req.operator, notes=notes)
        reply = await bus.request_model(topics.RECORDING_START, body, RecordingStatus, START_TIMEOUT)
        if not reply.ok:
            raise StateConflict(f"the recorder refused the data set: {reply.error}", field="dataset")
        return reply

    async def _stop_recording(self, req: RecordingStop) -> RecordingStatus:
        bus = self.bus
        assert bus is not None  # a recording was started through it
        reply = await bus.request_model(topics.RECORDING_STOP, req, RecordingStatus, req.wait + START_TIMEOUT)
        if not reply.ok:
            log.warning("the recorder refused the stop: %s", reply.error)
        return reply
