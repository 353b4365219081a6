"""The CRTK operating state of one arm (thesis 3.1, 3.5; CRTK vocabulary in docs/conventions.md).

Each manipulator the gateway drives has one :class:`ArmStateMachine`. It knows
the operating state (:class:`~shared.schemas.state.OperatingState`: DISABLED,
ENABLED, PAUSED, FAULT) and two flags, ``is_homed`` and ``is_busy``, and it
answers whether a motion command may start (:meth:`ArmStateMachine.motion_refusal`).
Commands that are not allowed in the current state raise
:class:`~shared.errors.StateConflict`, whose message names the arm, the command
and the state.

::

    DISABLED --enable--> ENABLED --pause--> PAUSED
       ^  ^                 |  ^              |
       |  +----disable------+  +----resume----+
       |  +-------------------disable---------+
       +--reset-- FAULT <--to_fault-- (any state)

Choices made here, and why:

* A fault is latched: ``to_fault`` on an arm already in FAULT keeps the first
  reason (the cause, not its consequences), and only ``reset`` leaves FAULT.
  ``reset`` goes to DISABLED, never to ENABLED, so that a reset can never
  restart motion; the operator enables again on purpose.
* ``disable`` in FAULT is allowed and changes nothing: powering down a faulted
  arm must always be possible, and it must not clear the fault.
* ``pause`` keeps ``is_busy``: CRTK's pause suspends the current motion and
  ``resume`` continues it, so the arm is still busy with it. ``disable`` and a
  fault end the motion and clear ``is_busy``.
* ``set_busy(True)`` is refused in DISABLED and FAULT: a busy flag set by the
  control thread just after another thread faulted the arm would otherwise
  report a motion that cannot happen.
* Homing is kept through disable, pause and fault (the joint positions come
  from absolute encoders); the runtime clears it with ``set_homed(False)`` when
  it loses the position.
* The machine is shared by the control thread of the arm and the threads that
  serve commands, so every transition holds a lock; reading one attribute needs
  none.
"""

from __future__ import annotations

import math
import threading

from shared.errors import InvalidInput, StateConflict
from shared.safety.checks import Rejection
from shared.schemas.state import ArmState, OperatingState

__all__ = ["ArmStateMachine"]


class ArmStateMachine:
    """The CRTK operating state of the arm ``arm``; starts DISABLED, not homed, not busy."""

    __slots__ = ("_lock", "arm", "fault", "is_busy", "is_homed", "state")

    def __init__(self, arm: str) -> None:
        if not isinstance(arm, str) or not arm:
            raise InvalidInput(f"arm must be a non-empty name, got {arm!r}", field="arm")
        self.arm: str = arm
        self.state: OperatingState = OperatingState.DISABLED
        self.is_homed: bool = False
        self.is_busy: bool = False
        self.fault: str | None = None
        self._lock = threading.RLock()

    def _conflict(self, command: str, hint: str) -> StateConflict:
        message = f"arm {self.arm}: cannot {command} in state {self.state.value}"
        if self.state is OperatingState.FAULT and self.fault:
            message += f" ({self.fault})"
        return StateConflict(f"{message}; {hint}", field="state", arm=self.arm, command=command, state=self.state.value)

    def enable(self) -> None:
        """DISABLED -> ENABLED; no-op when ENABLED; StateConflict from PAUSED and FAULT."""
        with self._lock:
            if self.state is OperatingState.ENABLED:
                return
            if self.state is OperatingState.FAULT:
                raise self._conflict("enable", "reset first")
            if self.state is OperatingState.PAUSED:
                raise self._conflict("enable", "resume or disable first")
            self.state = OperatingState.ENABLED

    def disable(self) -> None:
        """ENABLED or PAUSED -> DISABLED and not busy; no-op when DISABLED; FAULT stays FAULT (latched)."""
        with self._lock:
            self.is_busy = False
            if self.state is OperatingState.FAULT:
                return
            self.state = OperatingState.DISABLED

    def pause(self) -> None:
        """ENABLED -> PAUSED; StateConflict otherwise."""
        with self._lock:
            if self.state is not OperatingState.ENABLED:
                raise self._conflict("pause", "only an ENABLED arm can be paused")
            self.state = OperatingState.PAUSED

    def resume(self) -> None:
        """PAUSED -> ENABLED; StateConflict otherwise."""
        with self._lock:
            if self.state is not OperatingState.PAUSED:
                raise self._conflict("resume", "only a PAUSED arm can be resumed")
            self.state = OperatingState.ENABLED

    def set_busy(self, busy: bool) -> None:
        """Mark a motion as running (True) or finished (False); True is refused in DISABLED and FAULT."""
        with self._lock:
            if busy and self.state in (OperatingState.DISABLED, OperatingState.FAULT):
                raise self._conflict("start a motion", "enable the arm first")
            self.is_busy = bool(busy)

    def set_homed(self, homed: bool) -> None:
        """Record whether the arm knows its joint positions (homing done)."""
        with self._lock:
            self.is_homed = bool(homed)

    def to_fault(self, reason: str) -> None:
        """Any state -> FAULT, latched; an arm already in FAULT keeps its first reason. Ends any motion."""
        with self._lock:
            self.is_busy = False
            if self.state is OperatingState.FAULT:
                return
            self.state = OperatingState.FAULT
            self.fault = str(reason) or "unspecified fault"

    def reset(self) -> None:
        """FAULT -> DISABLED, clearing the fault (never to ENABLED); StateConflict otherwise."""
        with self._lock:
            if self.state is not OperatingState.FAULT:
                raise self._conflict("reset", "only an arm in FAULT can be reset")
            self.state = OperatingState.DISABLED
            self.fault = None

    def motion_refusal(self) -> Rejection | None:
        """``None`` if a motion command may start (ENABLED and homed), else why not."""
        with self._lock:
            state = self.state
            if state is OperatingState.ENABLED:
                if self.is_homed:
                    return None
                return Rejection("state", f"arm {self.arm} is not homed; home it before moving", field="state")
            if state is OperatingState.FAULT:
                return Rejection(
                    "state", f"arm {self.arm} is in FAULT ({self.fault}); reset and enable it first", field="state"
                )
            return Rejection("state", f"arm {self.arm} is {state.value}; motion needs state ENABLED", field="state")

    def snapshot(self, stamp: float) -> ArmState:
        """The published state of the arm at ``stamp`` (seconds, >= 0)."""
        if not (isinstance(stamp, (int, float)) and math.isfinite(stamp) and stamp >= 0.0):
            raise InvalidInput(f"stamp must be a finite time >= 0 s, got {stamp!r}", field="stamp")
        with self._lock:
            return ArmState(
                arm=self.arm,
                state=self.state,
                is_homed=self.is_homed,
                is_busy=self.is_busy,
                fault=self.fault,
                stamp=float(stamp),
            )
