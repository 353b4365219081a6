"""Where an arm's next setpoint comes from: hold, a tracked stream, a move, a controlled stop (thesis 3.1.2, 3.5).

:class:`Motion` is the setpoint source of one
:class:`~services.robot_gateway.arm.ArmRuntime`. It knows nothing of the
controller, the checks or the state machine: each tick the runtime asks it for
the next setpoint (:meth:`Motion.next`, from the setpoint and velocity written
last), judges that setpoint, writes it, and tells it when a source ends
(:meth:`Motion.finish`). What a change of source means for the CRTK state (busy,
homed, a fault after a stop) is the runtime's, from what these methods return.

Sources:

* ``hold``: the previous setpoint again.
* ``stream`` (``servo_jp``): the newest target a client sent, followed by a
  :class:`~services.robot_gateway.core.motion.TrackingFilter` within the velocity
  and acceleration limits; older than ``stream_timeout`` it is stale and the arm
  stops under control, wherever the filter was heading.
* ``move`` (``move_jp``, ``move_cp``, ``home``, ``resume``): a
  :class:`~services.robot_gateway.core.motion.JointMove`, with the instrument's
  own JointMove sampled at the same time (:meth:`Motion.instrument_setpoint`);
  or, for a ``move_cp`` of an inserted instrument, a
  :class:`~services.robot_gateway.core.port_path.PortPath` about the port, which
  carries the instrument joints along the same profile.
* ``stop``: a :class:`~services.robot_gateway.core.motion.StopProfile` from the
  current setpoint and velocity (a controlled stop), then ``hold``; a PortPath
  stops along its own path (:meth:`PortPath.stop`), from its last written sample.

Choices, and why:

* **Profiles advance one period per tick, not by wall time.** A move's clock is
  ``ticks since the start * period``. After a stalled loop the motion resumes
  where it was, later, instead of jumping ahead by the stall, so every written
  step still passes the per-cycle velocity and acceleration checks.
* **A hold that would brake too hard is a stop.** Repeating the setpoint of a
  moving arm would decelerate it beyond the limit in one cycle, so ``hold`` with
  a velocity above ``a_max * period`` becomes a StopProfile.
* **The tracking filter continues from what was written**, whatever happened
  since its last step (a refused step, a stop), so the stream never jumps.
* **A stream is tracked synchronized**
  (:class:`~services.robot_gateway.core.motion.SynchronizedTrackingFilter`): all
  joints move together along the line to the target, so a stream of targets
  about the port stays on it (a 30 deg/s servo_cp tilt at 50-100 Hz within
  0.6 mm, where joint-by-joint tracking left it by 7-9.5 mm and was refused from
  ~12 deg/s; the numbers are in :mod:`~services.robot_gateway.core.motion`).
* **A move about the port stops on its path.** A StopProfile keeps the joint
  velocity ratios and so leaves the curved joint path of a PortPath: 3.7 mm off
  the port from a 15 deg tilt at speed, 4.3 mm from 30 deg. The PortPath's own
  stop brakes along the path (nanometres off the port, within the limits), from
  the sample written last (:meth:`Motion.wrote`), ~1 ms to build.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from services.robot_gateway.core.motion import JointMove, StopProfile, SynchronizedTrackingFilter
from services.robot_gateway.core.port_path import InstrumentAlong, PortPath
from shared.kinematics.transforms import FloatArray

#: A setpoint velocity below this (rad/s) counts as standing still.
AT_REST = 1e-9


class Source(StrEnum):
    HOLD = "hold"
    STREAM = "stream"
    MOVE = "move"
    STOP = "stop"


@dataclass(frozen=True, slots=True)
class Suspended:
    """A move that a pause stopped: where it was going, to be planned again from where the arm stands."""

    target: FloatArray
    instrument: FloatArray | None
    homing: bool
    pose: FloatArray | None = None  # a move about the port: its target pose, planned about the port again
    jaw: float | None = None


@dataclass(frozen=True, slots=True)
class Ended:
    """What :meth:`Motion.finish` or :meth:`Motion.stop` replaced."""

    source: Source
    homing: bool  # the move was the homing move
    instrument: FloatArray | None  # where the instrument part of a finished move ends; None otherwise
    had_instrument: bool  # the replaced move moved the instrument too


class Motion:
    """The setpoint source of one arm (see the module docstring).

    n              : robot joints
    v_max, a_max   : (n,) joint velocity and acceleration limits, rad/s, rad/s²
    period         : control period, s
    stream_timeout : a stream without a new target for this long is stale, s
    """

    def __init__(self, n: int, v_max: FloatArray, a_max: FloatArray, period: float, stream_timeout: float) -> None:
        self.a_max = a_max
        self.period = float(period)
        self.stream_timeout = float(stream_timeout)
        self.source = Source.HOLD
        self.idle = asyncio.Event()  # set while the source is HOLD
        self.idle.set()
        self._tracker = SynchronizedTrackingFilter(np.zeros(n), v_max, a_max, self.period)
        self.stream_target: FloatArray | None = None
        self.stream_stamp = 0.0
        self.profile: JointMove | StopProfile | PortPath | None = None
        self.profile_t = 0.0
        self._written_t = 0.0  # the profile's clock at the newest written sample
        self.move_target: FloatArray | None = None
        self.move_pose: FloatArray | None = None  # a PortPath's target pose, and its jaw
        self.move_jaw: float | None = None
        self.instrument_move: JointMove | InstrumentAlong | None = None  # the instrument's part of the move
        self.homing = False  # the running move is the homing move
        self.suspended: Suspended | None = None

    @property
    def moving_source(self) -> bool:
        """A move or a stop runs (the setpoint changes whatever the clients send)."""
        return self.source in (Source.MOVE, Source.STOP)

    def next(self, now: float, q_set: FloatArray, v_set: FloatArray) -> tuple[FloatArray, bool]:
        """The setpoint after ``q_set`` (written last, moving at ``v_set``), and whether the source ends with it."""
        src = self.source
        if src is Source.STREAM:
            if self.stream_target is None or now - self.stream_stamp > self.stream_timeout:
                self.stop(q_set, v_set)
                return self.next(now, q_set, v_set)
            self._tracker.q = q_set
            self._tracker.v = v_set
            q, _ = self._tracker.advance(self.stream_target)  # checked when it was accepted
            return q, False
        if src is Source.MOVE or src is Source.STOP:
            profile = self.profile
            assert profile is not None
            self.profile_t += self.period
            q, _ = profile.sample(min(self.profile_t, profile.duration))
            return np.asarray(q, dtype=np.float64), self.profile_t >= profile.duration
        if np.any(np.abs(v_set) > self.a_max * self.period):
            self.stop(q_set, v_set)
            return self.next(now, q_set, v_set)
        return q_set, False

    def instrument_setpoint(self) -> FloatArray | None:
        """Where the running move takes the instrument joints at its clock; None without a move of them."""
        move = self.instrument_move
        if self.source is not Source.MOVE or move is None:
            return None
        q, _ = move.sample(min(self.profile_t, move.duration))
        return np.asarray(q, dtype=np.float64)

    def start_stream(self, target: FloatArray, stamp: float) -> None:
        """Make ``target`` the stream's newest (checked) target, accepted at ``stamp`` (``time.monotonic()``)."""
        self.homing = False
        self.stream_target = target
        self.stream_stamp = stamp
        self._set(Source.STREAM)

    def start_move(
        self,
        move: JointMove | PortPath,
        target: FloatArray,
        *,
        homing: bool,
        instrument_move: JointMove | InstrumentAlong | None,
        pose: FloatArray | None = None,
        jaw: float | None = None,
    ) -> None:
        self.profile = move
        self.profile_t = self._written_t = 0.0
        self.move_pose, self.move_jaw = pose, jaw
        self.move_target = target
        self.homing = homing
        self.stream_target = None
        self._set(Source.MOVE)
        # after _set, which drops the instrument part of anything but a move
        self.instrument_move = instrument_move

    def wrote(self) -> None:
        """The sample :meth:`next` gave last was written (a stop along a PortPath starts there)."""
        self._written_t = self.profile_t

    def stop(self, q_set: FloatArray, v_set: FloatArray) -> Ended:
        """Replace the source by a stop from ``q_set`` at ``v_set`` (a hold when at rest); what it replaced."""
        ended = Ended(self.source, self.homing, None, self.instrument_move is not None)
        path = self.profile if self.source is Source.MOVE and isinstance(self.profile, PortPath) else None
        self.homing = False
        self.instrument_move = None
        self.stream_target = None
        if path is not None and np.any(np.abs(v_set) > AT_REST):
            # along the path, from the sample written last (= q_set): the shaft stays on its port
            self.profile = path.stop(min(self._written_t, path.duration))
            self.profile_t = self._written_t = 0.0
            self._set(Source.STOP)
        elif np.any(np.abs(v_set) > AT_REST):
            self.profile = StopProfile(q_set, v_set, self.a_max)
            self.profile_t = self._written_t = 0.0
            self._set(Source.STOP)
        else:
            self.profile = None
            self._set(Source.HOLD)
        return ended

    def finish(self) -> Ended:
        """The source ended with the setpoint just written: hold; what ended."""
        was = self.source
        move = self.instrument_move
        ended = Ended(was, self.homing, move.q1 if was is Source.MOVE and move is not None else None, move is not None)
        self.homing = False
        self.profile = None
        self._set(Source.HOLD)
        return ended

    def suspend(self) -> Suspended | None:
        """The running move as a pause leaves it, to resume later (None unless a move runs)."""
        if self.source is not Source.MOVE or self.move_target is None:
            return None
        if not isinstance(self.profile, (JointMove, PortPath)):
            return None
        instrument = None if self.instrument_move is None else self.instrument_move.q1.copy()
        return Suspended(self.move_target, instrument, self.homing, self.move_pose, self.move_jaw)

    def clear(self) -> None:
        """Drop everything, hold (a fault: nothing is written any more)."""
        self.suspended = None
        self.homing = False
        self.stream_target = None
        self.profile = None
        self._set(Source.HOLD)

    def _set(self, source: Source) -> None:
        self.source = source
        if source is not Source.MOVE:
            self.instrument_move = None
        if source is Source.HOLD:
            self.idle.set()
        else:
            self.idle.clear()
