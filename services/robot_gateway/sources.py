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
  :class:`~services.robot_gateway.core.p2p.RuckigMove` (from any state: a move
  planned while another motion runs takes over at a tick fixed in advance,
  :class:`Handover`), with the instrument's
  own JointMove sampled at the same time (:meth:`Motion.instrument_setpoint`);
  or, for a ``move_cp`` of an inserted instrument, a
  :class:`~services.robot_gateway.core.port_path.PortPath` about the port, which
  carries the instrument joints along the same profile.
* ``trajectory`` (``POST /api/trajectories``): one arm's samples of a planned
  multi-arm trajectory, a :class:`~services.robot_gateway.core.trajectory.TrajectoryPlayer`
  on the run's shared clock, the instrument joints sampled along
  (:mod:`services.robot_gateway.trajectory`). It ends at its last sample, or at
  rest after an abort or a failure braked its clock; a pause brakes it to rest
  and it stays the source. A refused setpoint stops it with a StopProfile like a move.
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
* **A move takes over at a write fixed in advance.** Planning and checking a
  move takes milliseconds while the arm goes on moving, so a move from a
  moving arm is planned from the state :meth:`Motion.ahead` predicts for a
  later write (a move's or a stop's profile sampled ahead, the stream's filter
  run ahead towards its newest target, a hold standing still), and
  :meth:`Motion.next` switches to it right after that write, only if the
  setpoint and velocity written there are those, bit for bit. Any other
  change of source first (a stop, a stream, the end of the running move, a
  fault) drops the handover; the command is told which.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from services.robot_gateway.core.motion import JointMove, StopProfile, SynchronizedTrackingFilter
from services.robot_gateway.core.p2p import RuckigMove
from services.robot_gateway.core.port_path import InstrumentAlong, PortPath
from services.robot_gateway.core.trajectory import TrajectoryPlayer
from shared.kinematics.transforms import FloatArray

#: A setpoint velocity below this (rad/s) counts as standing still.
AT_REST = 1e-9


class Source(StrEnum):
    HOLD = "hold"
    STREAM = "stream"
    MOVE = "move"
    TRAJECTORY = "trajectory"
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


@dataclass(frozen=True, slots=True)
class Ahead:
    """The state :meth:`Motion.ahead` predicts right after write number ``after``: the setpoint ``q`` and the
    velocity ``v_set`` the runtime will hold then (bit for bit), and the continuous velocity ``v`` and
    acceleration ``a`` a move taking over starts with."""

    after: int
    q: FloatArray
    v_set: FloatArray
    v: FloatArray
    a: FloatArray


@dataclass(frozen=True, slots=True)
class Handover:
    """A planned move that takes over from the running source right after write ``ahead.after``.

    started : called at the take-over, in the tick (the runtime sets busy); returns the instrument's move
    outcome : "started", "missed" (the state was not the predicted one, or the running move ended: plan
              again) or "cancelled" (a stop, a stream or a fault came first)
    """

    move: RuckigMove
    target: FloatArray
    homing: bool
    ahead: Ahead
    started: Callable[[], JointMove | None]
    outcome: asyncio.Future[str]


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
        self._scout = SynchronizedTrackingFilter(np.zeros(n), v_max, a_max, self.period)  # runs the stream ahead
        self.stream_target: FloatArray | None = None
        self.stream_stamp = 0.0
        self.profile: JointMove | RuckigMove | StopProfile | PortPath | None = None
        self.profile_t = 0.0
        self._written_t = 0.0  # the profile's clock at the newest written sample
        self.move_target: FloatArray | None = None
        self.move_pose: FloatArray | None = None  # a PortPath's target pose, and its jaw
        self.move_jaw: float | None = None
        self.player: TrajectoryPlayer | None = None  # the trajectory's part of this arm (source TRAJECTORY)
        self._instrument_sample: FloatArray | None = None  # the player's newest instrument joints
        self.instrument_move: JointMove | InstrumentAlong | None = None  # the instrument's part of the move
        self.homing = False  # the running move is the homing move
        self.suspended: Suspended | None = None
        self.written = 0  # setpoints written (:meth:`wrote`)
        self.handover: Handover | None = None
        self.planning = False  # a move that will take over is being planned: the stream takes no new targets

    @property
    def moving_source(self) -> bool:
        """A move, a trajectory or a stop runs (the setpoint changes whatever the clients send)."""
        return self.source in (Source.MOVE, Source.TRAJECTORY, Source.STOP)

    def next(self, now: float, q_set: FloatArray, v_set: FloatArray) -> tuple[FloatArray, bool]:
        """The setpoint after ``q_set`` (written last, moving at ``v_set``), and whether the source ends with it."""
        if self.handover is not None:
            self._take_over(q_set, v_set)
        src = self.source
        if src is Source.STREAM:
            if self.stream_target is None or now - self.stream_stamp > self.stream_timeout:
                self.stop(q_set, v_set)
                return self.next(now, q_set, v_set)
            self._tracker.q = q_set
            self._tracker.v = v_set
            q, _ = self._tracker.advance(self.stream_target)  # checked when it was accepted
            return q, False
        if src is Source.TRAJECTORY:
            player = self.player
            assert player is not None
            q, self._instrument_sample = player.next()
            return q, player.finished or (player.clock.stopping and player.at_rest)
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
        if self.source is Source.TRAJECTORY:
            return self._instrument_sample
        move = self.instrument_move
        if self.source is not Source.MOVE or move is None:
            return None
        q, _ = move.sample(min(self.profile_t, move.duration))
        return np.asarray(q, dtype=np.float64)

    def ahead(self, k: int, q_set: FloatArray, v_set: FloatArray, now: float) -> Ahead | None:
        """The state right after ``k`` more writes if no command changes the source (module docstring); None
        where that is not known: the running move or stop ends before, the stream may go stale before, or the
        source is a move about the port (which a move_jp does not take over)."""
        dt, after = self.period, self.written + k
        src, profile = self.source, self.profile
        if src is Source.HOLD:
            if np.any(np.abs(v_set) > AT_REST):
                return None  # the last step of a profile: the next hold tick zeroes it (or stops)
            zeros = np.zeros_like(q_set)
            return Ahead(after, q_set.copy(), zeros, zeros.copy(), zeros.copy())
        if src is Source.STREAM:
            target = self.stream_target
            if target is None or now + (k + 2) * dt - self.stream_stamp > self.stream_timeout:
                return None
            q, v, v_prev = q_set, v_set, v_set
            for _ in range(k):
                self._scout.q, self._scout.v = q, v
                q_next, _ = self._scout.advance(target)
                v_prev, v = v, (q_next - q) / dt
                q = q_next
            return Ahead(after, q, v, v.copy(), (v - v_prev) / dt)
        if profile is None or isinstance(profile, PortPath):
            return None
        t = self.profile_t
        q = q_set
        for _ in range(k):
            t += dt
            if t >= profile.duration:
                return None  # it ends first: plan from its end, at rest
            q_next = np.asarray(profile.sample(t)[0], dtype=np.float64)
            v_set, q = (q_next - q) / dt, q_next
        if isinstance(profile, RuckigMove):
            _, v, a = profile.state(t)
        else:  # piecewise constant acceleration: its mean over the last cycle
            v = profile.sample(t)[1]
            a = (v - profile.sample(t - dt)[1]) / dt
        return Ahead(after, q, v_set, v, a)

    def _take_over(self, q_set: FloatArray, v_set: FloatArray) -> None:
        h = self.handover
        assert h is not None
        if self.written < h.ahead.after:
            return
        self.handover = None
        if (
            self.written == h.ahead.after
            and np.array_equal(q_set, h.ahead.q)
            and np.array_equal(v_set, h.ahead.v_set)
            and not h.outcome.done()
        ):
            instrument_move = h.started()
            self.start_move(h.move, h.target, homing=h.homing, instrument_move=instrument_move)
            h.outcome.set_result("started")
        elif not h.outcome.done():
            h.outcome.set_result("missed")

    def drop_handover(self, outcome: str) -> None:
        """Forget the planned take-over, telling its command ``outcome`` (see :class:`Handover`)."""
        h, self.handover = self.handover, None
        if h is not None and not h.outcome.done():
            h.outcome.set_result(outcome)

    def start_stream(self, target: FloatArray, stamp: float) -> None:
        """Make ``target`` the stream's newest (checked) target, accepted at ``stamp`` (``time.monotonic()``)."""
        self.drop_handover("cancelled")
        self.homing = False
        self.stream_target = target
        self.stream_stamp = stamp
        self._set(Source.STREAM)

    def start_move(
        self,
        move: JointMove | RuckigMove | PortPath,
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

    def start_trajectory(self, player: TrajectoryPlayer) -> None:
        """Play ``player`` from the next tick (its first sample is where the arm stands)."""
        self.player = player
        self._instrument_sample = None
        self.homing = False
        self.stream_target = None
        self.profile = None
        self._set(Source.TRAJECTORY)

    def wrote(self) -> None:
        """The sample :meth:`next` gave last was written (a stop along a PortPath starts there)."""
        self._written_t = self.profile_t
        self.written += 1

    def stop(self, q_set: FloatArray, v_set: FloatArray) -> Ended:
        """Replace the source by a stop from ``q_set`` at ``v_set`` (a hold when at rest); what it replaced."""
        self.drop_handover("cancelled")
        ended = Ended(self.source, self.homing, None, self.instrument_move is not None)
        self.player = None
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
        self.drop_handover("missed")
        was = self.source
        move = self.instrument_move
        ended = Ended(was, self.homing, move.q1 if was is Source.MOVE and move is not None else None, move is not None)
        self.homing = False
        self.profile = None
        self.player = None
        self._set(Source.HOLD)
        return ended

    def suspend(self) -> Suspended | None:
        """The running move as a pause leaves it, to resume later (None unless a move runs)."""
        if self.source is not Source.MOVE or self.move_target is None:
            return None
        if not isinstance(self.profile, (JointMove, RuckigMove, PortPath)):
            return None
        instrument = None if self.instrument_move is None else self.instrument_move.q1.copy()
        return Suspended(self.move_target, instrument, self.homing, self.move_pose, self.move_jaw)

    def clear(self) -> None:
        """Drop everything, hold (a fault: nothing is written any more)."""
        self.drop_handover("cancelled")
        self.suspended = None
        self.homing = False
        self.stream_target = None
        self.profile = None
        self.player = None
        self._set(Source.HOLD)

    def _set(self, source: Source) -> None:
        self.source = source
        if source is not Source.MOVE:
            self.instrument_move = None
        if source is Source.HOLD:
            self.idle.set()
        else:
            self.idle.clear()
