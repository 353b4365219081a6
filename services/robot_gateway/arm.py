"""One manipulator at run time: its control task, setpoint sources and CRTK commands (thesis 3.1.2, 3.5).

"Every robot is controlled by a dedicated thread" that sends new joint angles
every 3 ms (thesis 3.1.2, 3.5). Here the thread is an asyncio task per arm,
:meth:`ArmRuntime.run`, ticking on absolute deadlines of ``time.monotonic()``
(the adapters' clock). Each tick reads the newest controller feedback from the adapter, takes
the next setpoint from the current *source*, passes it through the
:class:`~shared.safety.checks.SetpointGuard` (finite, joint
limits, per-cycle velocity and acceleration) and, when collision checking is
on, the whole-cell collision check, and writes it.

The runtime is split by responsibility: :class:`~services.robot_gateway.sources.Motion`
(where the next setpoint comes from: hold, stream, move, stop),
:class:`~services.robot_gateway.timing.TickTiming` (lateness and latency rings),
:class:`~services.robot_gateway.outputs.ArmOutputs` (joints, poses, forces and state
changes for the bus), the :mod:`~services.robot_gateway.status` models (what the
API shows, built here). What stays here is the tick (feedback, source, checks,
write) and the CRTK commands, which both decide the arm's state.

Choices the thesis leaves open, and why:

* **After a stall the grid restarts.** A tick more than one period late counts
  in ``late_ticks`` and the next deadline is one period after it, so a stall
  never causes a burst of catch-up writes.
* **Dropping a source is a controlled stop.** A rejected setpoint is not
  written; the source is replaced by a StopProfile from the previous setpoint
  and its velocity, which at rest is a plain hold. Holding a moving arm by
  repeating the setpoint would itself break the acceleration limit the guard
  enforces. A stop profile is not collision checked: it is already the
  fastest stop the limits allow, there is nothing safer to command.
* **Collisions are judged against the other arms' newest setpoints** (what
  the other controllers are about to do), so two arms moving towards each
  other see each other one cycle ahead, with each arm's instrument joint
  setpoint.
* **servo_jp is tracked.** A client streams at its own rate (a teleoperation
  loop, a NATS stream), far coarser than the 3 ms cycle, so a setpoint is not
  written as it is: it becomes the *target* of a
  :class:`~services.robot_gateway.core.motion.TrackingFilter`, which follows it
  within the velocity and acceleration limits and brakes onto it in time; each
  of its samples still goes through the guard and the collision check. A
  target is checked statically (shape, finite, limits), against the
  collision model, and refused if a joint is farther from the current
  setpoint than ``v_max * stream_timeout``: that is a jump (``move_jp``), not
  a stream. The stream preempts a running move; a stale stream (no target for
  ``stream_timeout``) is a controlled stop, wherever the filter was heading.
* **servo_cp / move_cp** take the pose of the virtual instrument point V in
  frame 0, solve trocar and IK nearest the current setpoint (and the current
  roll) and go the servo_jp / move_jp way with the robot joints. For
  servo_cp the instrument joints become the target of the wheels (see
  :mod:`services.robot_gateway.instrument`). move_cp (and home) moves them
  in step with the arm: a JointMove of the four instrument joints (limits
  from the wheel velocity, :data:`shared.safety.instrument.INSTRUMENT_RAMP` to reach it) and the arm's
  JointMove stretched to at least its duration (``min_duration``), sampled
  at the same time every tick, so the tip goes where both take it together.
  A stop or pause stops the instrument too; resume continues both. A pose the chain cannot take is
  422 naming ``pose`` (``jaw`` for a jaw outside its limits); an arm without an
  instrument is 409. The solve (~0.9 ms on the development machine) runs on
  the event loop in the command: a third of a control period, once per
  streamed pose; a stream far above 100 Hz would want it in a worker.
* **move_cp of an inserted instrument goes about the port.** A joint-space
  line between two poses about the port bends off it (0.6 mm at 5 deg, 8 mm at
  15 deg, 41 mm at 30 deg), so the move_jp way would be refused for any real
  reorientation. While the instrument is inserted, move_cp plans a
  :class:`~services.robot_gateway.core.port_path.PortPath` instead: the shaft
  axis turned about the port point, solved at waypoints close enough that the
  port's own segment bound holds between them, a C2 spline through them and a
  time-optimal profile within every joint's limits, checked on the tick's
  3 ms grid (:mod:`services.robot_gateway.core.port_path` has the numbers: a
  30 deg tilt, 60 solves, ~60 ms of planning, nanometres off the port). The
  planner yields to the ticks after every solve; the path is then collision
  checked as a move_jp's. The instrument joints follow the same profile, a
  pause stops along the path and resume plans about the port again from where
  the arm stopped. Not inserted (set-up, the tip above its port), move_cp is
  the move_jp way.
* **The instrument drives are fed whenever they are enabled**, also while the
  arm does not write (during ``enable`` before the controller's real-time mode
  runs, during ``disable`` until they are switched off): their watchdog
  (100 ms) would otherwise latch a fault while the controller is being
  switched. They then hold their setpoint.
* **An instrument fault is a controlled stop, then FAULT.** The robot and its
  controller are fine: stopping the arm under control and leaving the
  real-time mode in order leaves the controller without an alarm of its own
  (stopping the writes at once, as for a controller fault, would make the
  controller's watchdog raise one).
* **A force above the limit is a controlled stop, then FAULT**, like an
  instrument fault, and the instrument holds too (a closing jaw may be what
  presses); so is a silent amplifier while the limit is on (the limit could
  not be judged). The readings of a tick are judged after its write, so the stop
  starts with the next setpoint (see :mod:`services.robot_gateway.instrument`
  for the limit after an enable).
* **Poses every 2nd tick, forces every tick** (:mod:`services.robot_gateway.outputs`).
* **move_jp from any state.** A move_jp (home, resume, move_cp's move_jp
  way) is a :class:`~services.robot_gateway.core.p2p.RuckigMove`: time-optimal
  and jerk-limited (the arm's ``max_joint_jerk``), from the position, velocity
  and acceleration the arm has when it starts. At rest it starts at once, as
  the JointMove did. While a move_jp or home, a stop without a fault or a
  stream moves the arm, it is planned from the state :meth:`Motion.ahead
  <services.robot_gateway.sources.Motion.ahead>` predicts ``TAKE_OVER_TICKS``
  writes ahead (the running motion's future is known: a profile's samples,
  the stream's filter towards its newest target, which takes no new target
  meanwhile: a servo_jp then is 409), checked, and handed to the tick, which
  switches only if that write wrote exactly the predicted state; if the write
  has passed (the checks took longer), it is planned again further ahead, up
  to ``TAKE_OVER_TRIES`` times, then 409. A refused move leaves the running
  motion as it is; a stop or a stream that comes first is 409 for the move.
  A move about the port (a PortPath, or its stop) is not taken over (409, as
  before), nor a stop for a fault. Before the move starts, its target and its path sampled every
  ~20 ms are checked against the other arms' current setpoints. That check
  runs on the event loop in chunks of about a millisecond with a yield after
  each, so the ticks of every arm keep their deadlines (a worker thread would
  hold the GIL for the interpreter's 5 ms switch interval at a time).
* **pause / resume.** Pause stops the arm (controlled stop) and keeps
  ``is_busy`` (CRTK: the motion is suspended); resume plans a new move from
  where the arm stopped to the suspended move's target, with the same checks
  as move_jp, then continues it. A stream is not resumed: its client sends
  again.
* **A planned trajectory** (:mod:`services.robot_gateway.trajectory`) is the
  source ``trajectory``: its samples go through the same guard, collision and
  port checks every tick. While the arm plays one, every motion command is 409
  naming it (:meth:`ArmRuntime._motion_refusal`); ``pause`` pauses the run,
  ``hold`` / ``stop`` abort it and a stop for a fault fails it, all braking
  along the path on the run's clock; a refused setpoint stops this arm with a
  StopProfile and fails the run, and so does a FAULT. The run's state is the
  run's: the arm stays ENABLED and busy while it plays.
* **Faults.** While ENABLED or PAUSED a reading that reports FAULT,
  DISCONNECTED or NOT_ACTIVE, or ``silent_cycles`` reads in a row without a
  fresh reply, faults the arm: it stops writing at once (the controller then
  stops on its own watchdog) and leaves the real-time mode in a task of its
  own. ``reset`` clears the controller's alarm (configuring the interface
  again if the connection was lost) and goes to DISABLED; it never moves.
* **The setpoint of a DISABLED or FAULT arm is its measured position**, so the
  collision checks of the other arms see where it stands, and ``enable``
  starts holding exactly there.
* **The port** (thesis 3.3.4; :mod:`shared.safety.port`). An arm
  with an instrument has a :class:`~shared.safety.port.PortGuard`.
  Every step a STREAM or MOVE source is about to write is judged on the whole
  joint-space segment from the previous setpoint (code ``port``); a stream's
  step also by where the controlled stop after it would end. A step that fails
  is not written and the arm stops under control, as for the guard. The stop
  itself is not checked (as for collisions): it keeps the joint velocity
  ratios, so it continues the last written step's direction for ``T = max |v| /
  a_max`` (up to 0.2 s at the cell's limits) and ends at ``q + v T / 2``; for a
  stream that end was judged the tick before (the braking look-ahead), and a
  move's stops (pause, a collision, the emergency stop) leave a path that was
  checked sample by sample along its tangent, off it only to second order.
  Before a move starts (``move_jp``, ``move_cp``, ``home``, ``resume``) its
  JointMove is sampled on the tick's own 3 ms grid and every segment judged; a
  path that leaves the port is 422 naming the time along the move and the
  distance, and nothing moves. Where a setpoint both collides and leaves the
  port, the collision is named (it stops every arm). A ``servo_jp`` target is judged where it is
  (422 likewise); the path to it is the ticks'. The status shows ``port``:
  inserted or not (from the joints: the tip below the port, no flag), the
  distance of the shaft axis from the port point (measured joints) and the
  tolerance.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from services.robot_gateway.adapters.base import Lifecycle, RobotInterface, Status
from services.robot_gateway.core.motion import JointMove
from services.robot_gateway.core.p2p import RuckigMove
from services.robot_gateway.core.port_path import PortPath, port_path_steps
from services.robot_gateway.core.states import ArmStateMachine
from services.robot_gateway.core.trajectory import PlayedRun, TrajectoryPlayer
from services.robot_gateway.instrument import InstrumentChannel
from services.robot_gateway.outputs import ArmOutputs, CellLink, arm_poses
from services.robot_gateway.sources import AT_REST, Ahead, Handover, Motion, Source
from services.robot_gateway.status import (
    ArmCounters,
    ArmStatus,
    MeasuredCf,
    MeasuredCp,
    PortStatus,
    RejectionStatus,
)
from services.robot_gateway.timing import TickTiming
from shared.cell import ArmConfig
from shared.errors import AramisError, DeviceFault, HardwareError, InvalidInput, JointLimitViolation, StateConflict
from shared.kinematics.transforms import FloatArray
from shared.safety.checks import Rejection, SetpointGuard
from shared.safety.instrument import instrument_speed_limits
from shared.safety.port import PortGuard
from shared.schemas.state import OperatingState

log = logging.getLogger("aramis.gateway.arm")

#: Spacing of the path samples a move_jp is collision checked at, s.
PATH_CHECK_SPACING = 0.02
#: A move from a moving arm is first planned from the state this many writes ahead (30 ms: the checks of a
#: move take a few ms), and further ahead on each of up to ``TAKE_OVER_TRIES`` tries when the write has passed.
TAKE_OVER_TICKS = 10
TAKE_OVER_TRIES = 4
#: Samples of a move's path judged against the port between two yields to the control ticks (~1 ms).
PORT_CHECK_CHUNK = 64

#: How long an enable waits for the force amplifier's first values, s (it sends 1220 a second once configured).
AMPLIFIER_WAIT = 0.5

_WRITING = (OperatingState.ENABLED, OperatingState.PAUSED)

__all__ = ["ArmRuntime", "CellLink", "SetpointRejected", "Source", "arm_poses", "refusal_error"]


class SetpointRejected(InvalidInput):
    """A command whose setpoint failed a check (422); the body carries the :class:`Rejection`."""

    code = "setpoint_rejected"

    def __init__(self, rejection: Rejection) -> None:
        super().__init__(rejection.reason, field=rejection.field, joint=rejection.joint, reason=rejection.code)
        self.rejection = rejection

    def to_dict(self) -> dict[str, Any]:
        body = super().to_dict()
        # The rejection's own code (joint_limit, velocity, collision ...) is what a client acts on.
        body["error"] = self.rejection.code
        body["joint"] = self.rejection.joint
        body["rejection"] = self.rejection.to_dict()
        return body


def refusal_error(rejection: Rejection) -> AramisError:
    """The exception a command raises for ``rejection``: a state refusal is 409, a bad setpoint 422."""
    if rejection.code == "state":
        return StateConflict(rejection.reason, field=rejection.field)
    return SetpointRejected(rejection)


class ArmRuntime:
    """The control task and commands of one arm (see the module docstring)."""

    def __init__(
        self,
        config: ArmConfig,
        adapter: RobotInterface,
        link: CellLink,
        *,
        period: float,
        stream_timeout: float,
        silent_cycles: int,
        home: FloatArray | None,
        instrument_joints: FloatArray | None,
        channel: InstrumentChannel | None = None,
    ) -> None:
        self.name = config.name
        self.config = config
        self.adapter = adapter
        self.link = link
        self.period = float(period)
        self.stream_timeout = float(stream_timeout)
        self.silent_cycles = int(silent_cycles)
        self.home_target = None if home is None else np.asarray(home, dtype=np.float64).copy()
        self.instrument_joints = None if instrument_joints is None else np.asarray(instrument_joints, dtype=np.float64)
        self.home_instrument = None if self.instrument_joints is None else self.instrument_joints.copy()
        self.v_max = np.asarray(config.max_joint_velocity, dtype=np.float64)
        self.a_max = np.asarray(config.max_joint_acceleration, dtype=np.float64)
        self.guard = SetpointGuard(config.robot.joint_limits, self.v_max, self.a_max, self.period)
        self.sm = ArmStateMachine(self.name)
        self.channel = channel
        self.port: PortGuard | None = None if channel is None else PortGuard(channel.kin, config.port or "port")
        if channel is not None:
            # instrument joint limits that keep every wheel within its velocity (the planner's too)
            self._inst_v, self._inst_a = instrument_speed_limits(channel.config)
        n = self.guard.n
        self.motion = Motion(n, self.v_max, self.a_max, self.period, self.stream_timeout)
        self.timing = TickTiming(self.period)
        self.outputs = ArmOutputs(self.name, link, channel)
        self.stream_rejections = 0
        self.last_stream_rejection: str | None = None
        self.measured: FloatArray = np.zeros(n)
        self.q_set: FloatArray = np.zeros(n)
        self.v_set: FloatArray = np.zeros(n)
        self.last_rejection: Rejection | None = None
        self.rejection_stamp = 0.0
        self.reading_status = Status.NO_REPLY
        self.reading_missed = 0  # consecutive reads without a fresh reply
        self.writes = 0
        self.write_errors = 0
        self._fault_after_stop: str | None = None
        self._leaving: asyncio.Task[None] | None = None
        self._task: asyncio.Task[None] | None = None
        self._command_lock = asyncio.Lock()
        self._accepted_at: float | None = None  # when the stream's newest target was accepted (monotonic)
        self.trajectory: PlayedRun | None = None  # the run this arm plays (its source is its player)
        self._played: tuple[PlayedRun, float] | None = None  # this tick's sample of it, to record

    # -- state ---------------------------------------------------------------------------

    @property
    def state(self) -> OperatingState:
        return self.sm.state

    @property
    def source(self) -> Source:
        return self.motion.source

    @property
    def moving(self) -> bool:
        return bool(np.any(np.abs(self.v_set) > AT_REST)) or self.motion.moving_source

    @property
    def ticks(self) -> int:
        return self.timing.ticks

    @property
    def late_ticks(self) -> int:
        return self.timing.late_ticks

    @property
    def T_0_F(self) -> FloatArray | None:
        return self.outputs.T_0_F

    @property
    def T_0_V(self) -> FloatArray | None:
        return self.outputs.T_0_V

    def status(self) -> ArmStatus:
        """Everything the API shows about the arm (the API's own model, :mod:`services.robot_gateway.status`)."""
        sm = self.sm
        ch = self.channel
        return ArmStatus(
            arm=self.name,
            state=sm.state.value,
            is_homed=sm.is_homed,
            is_busy=sm.is_busy,
            fault=sm.fault,
            source=self.motion.source.value,
            joint_names=list(self.adapter.joint_names),
            measured_js=self.measured.tolist(),
            setpoint_js=self.q_set.tolist(),
            lifecycle=self.adapter.lifecycle.value,
            reading_status=self.reading_status.name,
            last_rejection=None
            if self.last_rejection is None
            else RejectionStatus.model_validate(self.last_rejection.to_dict()),
            counters=ArmCounters(
                ticks=self.timing.ticks,
                late_ticks=self.timing.late_ticks,
                writes=self.writes,
                write_errors=self.write_errors,
                stream_rejections=self.stream_rejections,
            ),
            last_stream_rejection=self.last_stream_rejection,
            instrument=None if ch is None else ch.status_model(),
            measured_cp=self._measured_cp(),
            measured_cf=self._measured_cf(),
            port=self._port_status(),
            trajectory=None if self.trajectory is None else self.trajectory.id,
        )

    def _port_status(self) -> PortStatus | None:
        if self.port is None:
            return None
        state = self.port.state(self.measured)
        return PortStatus(
            port=self.port.name,
            inserted=state.inserted,
            distance=state.distance,
            depth=state.depth,
            tolerance=self.port.tolerance,
        )

    def _measured_cp(self) -> MeasuredCp | None:
        T_0_V, T_0_F = self.outputs.T_0_V, self.outputs.T_0_F
        if T_0_V is None or T_0_F is None:
            return None
        tip, flange = arm_poses(self.name, T_0_V, T_0_F)
        return MeasuredCp(tip=tip, flange=flange)

    def _measured_cf(self) -> MeasuredCf | None:
        ch = self.channel
        if ch is None or ch.force_newest is None:
            return None
        return MeasuredCf(
            force=ch.force_newest.tolist(),
            frame="0",
            age=max(time.monotonic() - ch.force_stamp, 0.0),
            saturated=ch.saturated,
            tare=ch.tare.tolist(),
        )

    # -- lifecycle -----------------------------------------------------------------------

    async def configure(self) -> None:
        """Connect to the controller (the arm stays DISABLED); a failure faults the arm, ``reset`` retries."""
        try:
            await self.adapter.configure()
        except HardwareError as exc:
            log.warning("%s: configure failed: %s", self.name, exc)
            self.sm.to_fault(f"controller not reachable: {exc.message}")
            return
        self._track_measured()
        if self.channel is not None:
            try:
                await self.channel.configure()
            except HardwareError as exc:
                log.warning("%s: instrument configure failed: %s", self.name, exc)
                self.sm.to_fault(f"instrument not reachable: {exc.message}")

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self.run(), name=f"arm-{self.name}")

    async def close(self) -> None:
        """Controlled stop, leave the real-time mode, stop the task and shut the interface down."""
        with contextlib.suppress(AramisError):
            await self.disable()
        if self._leaving is not None:
            with contextlib.suppress(asyncio.CancelledError):
                await self._leaving
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        try:
            await self.adapter.shutdown()
        except AramisError as exc:
            log.warning("%s: shutdown: %s", self.name, exc)
        if self.channel is not None:
            await self.channel.shutdown()

    # -- the control task ----------------------------------------------------------------

    async def run(self) -> None:
        # On time.monotonic(), the clock of the adapters' reply stamps, read when the tick starts: the
        # event loop's own clock is that clock in asyncio's loop (the service's), but uvloop's counts whole
        # milliseconds and is read once per turn of the loop, which would round every lateness to a
        # millisecond and date the later ticks of a turn to its start, for an app run under uvloop.
        deadline = time.monotonic()
        while True:
            deadline += self.period
            await asyncio.sleep(max(deadline - time.monotonic(), 0.0))
            now = time.monotonic()
            if self.timing.tick(now - deadline):
                deadline = now
            try:
                self.tick(now)
            except Exception as exc:  # a bug must stop this arm, never the other arms' tasks
                log.exception("%s: control tick failed", self.name)
                self._fault(f"internal error in the control tick: {exc!r}")

    def tick(self, now: float) -> None:
        """One control cycle at ``now`` (``time.monotonic()``; see the module docstring)."""
        reading = self.adapter.read(now, self.period)
        self.reading_status = reading.status
        self.reading_missed = reading.missed
        self.measured = reading.position.copy()
        ch = self.channel
        writing = self.sm.state in _WRITING
        if writing:
            why = self._feedback_fault(reading.status, reading.missed, reading.alarm)
            if why is not None:
                self._fault(why)
                if ch is not None:
                    ch.read(now, writing=False)
            elif ch is not None:
                why = ch.read(now, writing=True)
                if why is not None and self._fault_after_stop is None:
                    log.error("%s: %s: controlled stop, then FAULT", self.name, why)
                    self.stop(fault=why)
        elif ch is not None:
            ch.read(now, writing=False)
        stamp = time.time()
        if self.sm.state in _WRITING:
            self._step(now)
            if ch is not None:
                ch.step(now)
                self.instrument_joints = ch.joints_set
        else:
            self._track_measured()
            if ch is not None and ch.drive_active:
                ch.step(now)  # feed the drives' watchdog with the held setpoint
        if self._played is not None:
            run, t = self._played
            self._played = None
            run.add(self.name, t, self.q_set, self.measured, None if ch is None else ch.joints_set)
        if ch is not None:
            forces = self.outputs.poses_and_forces(self.timing.ticks, now, stamp, self.measured)
            if self.sm.state in _WRITING and self._fault_after_stop is None:
                why = ch.force_limit() if forces else ch.force_silence(now)
                if why is not None:
                    log.error("%s: %s: controlled stop, then FAULT", self.name, why)
                    self.stop(fault=why)
                    ch.hold()
        self.outputs.joints(stamp, self.q_set, self.measured, self.timing.ticks)
        self.outputs.state(self.sm)

    def _feedback_fault(self, status: Status, missed: int, alarm: str | None) -> str | None:
        if status is Status.FAULT:
            return f"controller fault: {alarm or 'alarm'}"
        if status is Status.DISCONNECTED:
            return "controller disconnected"
        if status is Status.NOT_ACTIVE:
            return "controller interface left the real-time mode"
        if missed >= self.silent_cycles:
            return f"controller silent for {missed} cycles"
        return None

    def _next(self, now: float) -> tuple[FloatArray, bool]:
        q, done = self.motion.next(now, self.q_set, self.v_set)
        target = self.motion.instrument_setpoint()
        if target is not None and self.channel is not None:
            self.channel.target = target
        return q, done

    def _step(self, now: float) -> None:
        motion = self.motion
        player = motion.player if motion.source is Source.TRAJECTORY else None
        q_next, done = self._next(now)
        judged = motion.source in (Source.STREAM, Source.MOVE, Source.TRAJECTORY)
        rejection = self.guard.check(q_next, self.q_set, self.v_set)
        collided = False
        if rejection is None and judged and self.link.collision_enabled:
            if not np.array_equal(q_next, self.q_set):
                rejection = self.link.collides(self.name, q_next)
                if rejection is not None:
                    collided = True
                    self._reject(rejection, publish=True)
                    if player is not None:
                        # this arm stops where it is; the run's other arms brake along their paths
                        self._controlled_stop(f"setpoint refused (collision): {rejection.reason}")
                    self.link.stop_all(f"{self.name}: {rejection.reason}")
        if rejection is None and self.port is not None and judged:
            rejection = self._port_step(self.port, q_next)
        if rejection is not None and not collided:
            self._reject(rejection, publish=True)
            self._controlled_stop(f"setpoint refused ({rejection.code}): {rejection.reason}")
        if rejection is None and player is not None and self.trajectory is not None:
            self._played = (self.trajectory, player.t)
        if rejection is not None:
            q_next, done = self._next(now)
            if self.guard.check(q_next, self.q_set, self.v_set) is not None:
                log.error("%s: the stop profile failed the guard; holding", self.name)
                q_next, done = self.q_set, True
        status = self.adapter.write(now, self.period, q_next)
        motion.wrote()
        if self._accepted_at is not None and motion.source is Source.STREAM:
            self.timing.setpoint(time.monotonic() - self._accepted_at)
            self._accepted_at = None
        if status is Status.OK:
            self.writes += 1
        else:
            self.write_errors += 1
        self.v_set = (q_next - self.q_set) / self.period
        self.q_set = q_next
        if done:
            self._finish_source()

    def _port_step(self, port: PortGuard, q_next: FloatArray) -> Rejection | None:
        """The port's judgement of the step to ``q_next`` (and, streaming, of the stop after it)."""
        rejection = port.check_step(self.q_set, q_next)
        if rejection is None and self.motion.source is Source.STREAM:
            # the StopProfile a refusal in the next tick would start: from q_next with this step's velocity
            v = (q_next - self.q_set) / self.period
            T = float(np.max(np.abs(v) / self.a_max))
            if T > 0.0:
                rejection = port.check_stop(self.q_set, q_next, q_next + (0.5 * T) * v)
        return rejection

    def _finish_source(self) -> None:
        player = self.motion.player if self.motion.source is Source.TRAJECTORY else None
        ended = self.motion.finish()
        if ended.instrument is not None and self.channel is not None:
            # ends together with the arm unless a jaw command moved it during the checks: then the rest
            # of its way goes at the wheels' rate limit
            self.channel.target = ended.instrument.copy()
        if ended.source is Source.MOVE:
            if ended.homing:
                self.sm.set_homed(True)
            self.sm.set_busy(False)
        elif ended.source is Source.TRAJECTORY:
            # at its last sample, or at rest after the run's clock braked for an abort or a failure
            self.sm.set_busy(False)
            self._leave_trajectory(finished=player is not None and player.finished)
            if self._fault_after_stop is not None:
                self._fault(self._fault_after_stop)
        elif ended.source is Source.STOP and self._fault_after_stop is not None:
            self._fault(self._fault_after_stop)

    def _controlled_stop(self, why: str | None = None) -> None:
        """Replace the source by a stop from the current setpoint and velocity (a hold when at rest).

        A trajectory's source stopped this way (a refused setpoint, ``why``) fails its run.
        """
        ended = self.motion.stop(self.q_set, self.v_set)
        if ended.source in (Source.MOVE, Source.TRAJECTORY):
            if self.sm.state is OperatingState.ENABLED:
                self.sm.set_busy(False)
            if ended.had_instrument and self.channel is not None:
                self.channel.hold()  # the instrument stops with the arm (its drives brake in ~10 ms)
        if ended.source is Source.TRAJECTORY:
            if self.channel is not None:
                self.channel.hold()
            self._leave_trajectory(finished=False, why=why or "stopped under control")

    def _leave_trajectory(self, *, finished: bool, why: str | None = None) -> None:
        """This arm no longer plays its run (at its end, at rest after a brake, or for ``why``)."""
        run, self.trajectory = self.trajectory, None
        if run is not None:
            run.left(self.name, finished=finished, why=why)

    def start_trajectory(self, run: PlayedRun, player: TrajectoryPlayer) -> None:
        """Play ``player`` of ``run`` from the next tick (checked by the caller: :mod:`.trajectory`)."""
        self.trajectory = run
        self.motion.start_trajectory(player)
        self.sm.set_busy(True)

    @property
    def command_lock(self) -> asyncio.Lock:
        """Held by a command while it checks and starts a motion (a trajectory's start holds every arm's)."""
        return self._command_lock

    def motion_refusal(self) -> Rejection | None:
        """Why a motion command may not start now (None if it may)."""
        return self._motion_refusal()

    def stop(self, *, fault: str | None = None, why: str | None = None) -> None:
        """Controlled stop of whatever runs; with ``fault``, the arm goes to FAULT once it stands still.

        A DISABLED or FAULT arm writes nothing and is left as it is. A trajectory the arm plays brakes along
        its path: a stop for a fault or for a reason (``why``: a collision, a stop of every arm) fails its
        run, a plain stop (``hold``) aborts it.
        """
        if self.motion.suspended is not None:
            self.motion.suspended = None
            self.sm.set_busy(False)
        if self.sm.state not in _WRITING:
            return
        run = self.trajectory
        if run is not None and self.motion.source is Source.TRAJECTORY:
            # along the path: the run's clock brakes every arm of it
            if fault is not None:
                self._fault_after_stop = fault
                run.fail(self.name, f"stopped for {fault}")
            elif why is not None:
                run.fail(self.name, f"stopped: {why}")
            else:
                run.abort(f"{self.name}: held")
            return
        if fault is not None:
            self._fault_after_stop = fault
        if self.motion.source is not Source.STOP:
            self._controlled_stop()
        if fault is not None and self.motion.source is Source.HOLD:
            self._fault(fault)

    def _require_motion_allowed(self) -> None:
        """Raise the refusal of :meth:`_motion_refusal`, if there is one."""
        refusal = self._motion_refusal()
        if refusal is not None:
            raise refusal_error(refusal)

    def _motion_refusal(self) -> Rejection | None:
        """Why a motion command may not start now (None if it may).

        The state machine's answer, and two more: a stop that ends in FAULT (the
        emergency stop) is not preempted by a command that arrives while it runs,
        and nothing starts while the emergency stop is pressed.
        """
        refusal = self.sm.motion_refusal()
        if refusal is not None:
            return refusal
        if self.trajectory is not None:
            tid = self.trajectory.id
            return Rejection(
                "state",
                f"arm {self.name} plays trajectory {tid}; pause, resume or abort it at /api/trajectories/{tid}",
                field="state",
            )
        if self._fault_after_stop is not None:
            return Rejection(
                "state",
                f"arm {self.name} is stopping for a fault ({self._fault_after_stop}); reset it once it stands",
                field="state",
            )
        if self.link.estop_pressed:
            return Rejection("state", f"arm {self.name}: the emergency stop is pressed", field="state")
        return None

    def _reject(self, rejection: Rejection, *, publish: bool = False) -> None:
        """Keep ``rejection`` for the status; ``publish`` it (a tick's, which no caller hears of)."""
        self.last_rejection = rejection
        self.rejection_stamp = time.time()
        log.warning("%s: setpoint rejected (%s): %s", self.name, rejection.code, rejection.reason)
        if publish:
            self.outputs.rejection(rejection, self.rejection_stamp)

    def _fault(self, reason: str) -> None:
        """FAULT now: stop writing, leave the real-time mode in a task of its own."""
        log.error("%s: FAULT: %s", self.name, reason)
        self.sm.to_fault(reason)
        self._fault_after_stop = None
        self.motion.clear()
        self._played = None
        if self.trajectory is not None:
            self.sm.set_busy(False)
            self._leave_trajectory(finished=False, why=f"FAULT: {reason}")
        self._track_measured()
        drives_on = self.channel is not None and self.channel.drive_active
        leave = self.adapter.lifecycle is Lifecycle.ACTIVE or drives_on
        if leave and (self._leaving is None or self._leaving.done()):
            self._leaving = asyncio.get_running_loop().create_task(self._leave(), name=f"arm-{self.name}-leave")

    async def _leave(self) -> None:
        try:
            if self.adapter.lifecycle is Lifecycle.ACTIVE:
                await self.adapter.deactivate()
        except AramisError as exc:
            log.warning("%s: leaving the real-time mode after the fault: %s", self.name, exc)
        if self.channel is not None:
            try:
                await self.channel.deactivate()
            except AramisError as exc:
                log.warning("%s: disabling the instrument drives after the fault: %s", self.name, exc)

    def _track_measured(self) -> None:
        self.q_set = self.measured.copy()
        self.v_set = np.zeros_like(self.q_set)
        if self.channel is not None:
            if self.channel.drive_active:
                self.channel.hold()
            else:
                self.channel.track_measured()
            self.instrument_joints = self.channel.joints_set

    # -- commands ------------------------------------------------------------------------

    async def enable(self) -> None:
        """Enter the real-time mode and hold the measured position (DISABLED -> ENABLED)."""
        async with self._command_lock:
            if self.sm.state is OperatingState.ENABLED:
                return
            if self.sm.state is not OperatingState.DISABLED:
                self.sm.enable()  # raises the StateConflict naming the state
            if self.link.estop_pressed:
                raise StateConflict(f"arm {self.name}: the emergency stop is pressed", field="state")
            if self.adapter.lifecycle is Lifecycle.UNCONFIGURED:
                await self.adapter.configure()
            if self.channel is not None:
                await self._amplifier_heard(self.channel)
                # First: the drives are fed from the moment they are enabled (see the tick), while the
                # controller's real-time mode starts writing only once the arm is ENABLED.
                try:
                    await self.channel.activate()
                except DeviceFault as exc:
                    # A fault the drives latched while nobody fed them (the control process was gone):
                    # FAULT, so that reset, which clears it at the drives, is the way on.
                    self.sm.to_fault(f"instrument: {exc.message}")
                    raise
            try:
                if self.adapter.lifecycle is not Lifecycle.ACTIVE:
                    await self.adapter.activate()
            except AramisError:
                if self.channel is not None:
                    await self.channel.deactivate()
                raise
            reading = self.adapter.read(time.monotonic(), self.period)
            self.measured = reading.position.copy()
            self._track_measured()
            self._fault_after_stop = None
            self.motion.clear()
            self.sm.enable()

    async def _amplifier_heard(self, ch: InstrumentChannel) -> None:
        """Wait up to ``AMPLIFIER_WAIT`` for the amplifier's values (just configured, it starts sending);
        HardwareError naming ``force_sensor`` if it stays silent: the force limit could not be judged."""
        deadline = time.monotonic() + AMPLIFIER_WAIT
        while (silent := ch.force_silence(time.monotonic())) is not None:
            if time.monotonic() > deadline:
                raise HardwareError(f"arm {self.name}: {silent}", field="force_sensor")
            await asyncio.sleep(self.period)

    async def disable(self) -> None:
        """Controlled stop, then leave the real-time mode (-> DISABLED; FAULT stays FAULT)."""
        async with self._command_lock:
            self.motion.suspended = None
            if self.sm.state in _WRITING:
                self.stop()
                await self._wait_idle()
            self.sm.disable()
            if self.adapter.lifecycle is Lifecycle.ACTIVE:
                await self.adapter.deactivate()
            if self.channel is not None:
                await self.channel.deactivate()

    async def pause(self) -> None:
        """ENABLED -> PAUSED: controlled stop; a running move is suspended (``is_busy`` stays).

        An arm that plays a trajectory pauses the whole run instead (it stays ENABLED and busy).
        """
        run = self.trajectory
        if run is not None and self.motion.source is Source.TRAJECTORY:
            if run.state == "running" and not run.stopping:
                run.pause()
            return
        async with self._command_lock:
            self.sm.pause()
            suspended = self.motion.suspend()
            busy = self.sm.is_busy
            self._controlled_stop()
            if suspended is not None and busy:
                self.sm.set_busy(True)
            else:
                suspended = None
            self.motion.suspended = suspended

    async def resume(self) -> None:
        """PAUSED -> ENABLED; a suspended move is planned again from where the arm stopped and continues."""
        async with self._command_lock:
            if self.sm.state is not OperatingState.PAUSED:
                self.sm.resume()  # raises
            suspended = self.motion.suspended
            if suspended is None:
                self.sm.resume()
                return
            await self._wait_idle()
            path: PortPath | None = None
            move: RuckigMove | None = None
            if suspended.pose is not None and self.port is not None and self.channel is not None:
                jaw = suspended.jaw if suspended.jaw is not None else float(self.channel.target[3])
                path = await self._plan_about_port(self.port, self.channel, suspended.pose, jaw)
            else:
                move = await self._plan_move(suspended.target, suspended.instrument)
            if self.sm.state is not OperatingState.PAUSED:
                raise StateConflict(f"arm {self.name}: the state changed during the check", field="state")
            self.motion.suspended = None
            self.sm.resume()
            if path is not None:
                assert suspended.pose is not None and suspended.jaw is not None
                self._start_path(path, suspended.pose, suspended.jaw, homing=suspended.homing)
            else:
                assert move is not None
                self._start_move(move, suspended.target, homing=suspended.homing, instrument=suspended.instrument)

    async def home(self) -> None:
        """Move to the home posture (needs ENABLED, not homed); sets ``is_homed`` when it arrives."""
        async with self._command_lock:
            if self.sm.state is not OperatingState.ENABLED:
                raise StateConflict(
                    f"arm {self.name}: cannot home in state {self.sm.state.value}; enable it first", field="state"
                )
            if self._fault_after_stop is not None or self.link.estop_pressed:
                refusal = self._motion_refusal()
                assert refusal is not None
                raise refusal_error(refusal)
            target = self.home_target if self.home_target is not None else self.measured.copy()
            rejection = self.guard.check_static(target)
            if rejection is not None:
                raise refusal_error(rejection)
            await self._move_to(target, self.home_instrument, homing=True)

    async def reset(self) -> None:
        """Clear the controller's alarm and the latched FAULT (-> DISABLED); never moves."""
        async with self._command_lock:
            if self.sm.state is not OperatingState.FAULT:
                self.sm.reset()  # raises the StateConflict
            if self.link.estop_pressed:
                raise StateConflict(f"arm {self.name}: release the emergency stop first", field="state")
            if self._leaving is not None:
                with contextlib.suppress(asyncio.CancelledError):
                    await self._leaving
            if self.adapter.lifecycle is Lifecycle.UNCONFIGURED:
                await self.adapter.configure()
            await self.adapter.reset_fault()
            if self.channel is not None:
                await self.channel.reset()
            self.sm.reset()

    async def hold(self) -> None:
        """Stop whatever runs (controlled stop) and hold; a no-op when nothing moves or the arm is off."""
        self.stop()

    async def servo_jp(self, q: ArrayLike, *, instrument: FloatArray | None = None) -> None:
        """Make ``q`` the newest target of the tracked stream (see the module docstring).

        instrument : (4,) roll, wrist, yaw, jaw the instrument heads for with it (servo_cp), rad
        """
        self._require_motion_allowed()
        if self.motion.planning:
            raise StateConflict(
                f"arm {self.name}: a move is being planned from the stream's motion; stream again once it runs",
                field="state",
            )
        rejection = self.guard.check_stream(q, self.q_set, self.stream_timeout)
        if rejection is None and self.link.collision_enabled:
            rejection = self.link.collides(self.name, np.asarray(q, dtype=np.float64))
        if rejection is None and self.port is not None:
            rejection = self.port.check_target(self.q_set, np.asarray(q, dtype=np.float64))
        if rejection is not None:
            self._reject(rejection)
            raise refusal_error(rejection)
        if self.motion.source is Source.MOVE:
            self.sm.set_busy(False)
        self._accepted_at = time.monotonic()
        self.motion.start_stream(np.array(q, dtype=np.float64), self._accepted_at)
        if instrument is not None and self.channel is not None:
            self.channel.target = np.array(instrument, dtype=np.float64)

    def _instrument(self, command: str) -> InstrumentChannel:
        if self.channel is None:
            raise StateConflict(f"arm {self.name} carries no instrument: {command} needs one", field="arm")
        return self.channel

    async def servo_cp(self, T_0_V: FloatArray, *, jaw: float | None = None) -> None:
        """servo_jp towards the joints that put the virtual instrument at ``T_0_V`` (4, 4), frame 0."""
        ch = self._instrument("servo_cp")
        self._require_motion_allowed()
        sol = ch.solve(T_0_V, self.q_set, jaw)
        await self.servo_jp(sol.q, instrument=sol.instrument_joints)

    async def move_cp(self, T_0_V: FloatArray, *, jaw: float | None = None) -> None:
        """Move the virtual instrument to ``T_0_V`` (4, 4), frame 0: about the port while the instrument is
        inserted (a :class:`~services.robot_gateway.core.port_path.PortPath`), else move_jp to its joints."""
        ch = self._instrument("move_cp")
        self._require_motion_allowed()
        if self.port is None or not self.port.state(self.q_set).inserted:
            sol = ch.solve(T_0_V, self.q_set, jaw)
            await self.move_jp(sol.q, instrument=sol.instrument_joints)
            return
        async with self._command_lock:
            self._require_motion_allowed()
            await self._refuse_if_moving()
            jaw = float(ch.target[3]) if jaw is None else float(jaw)
            path = await self._plan_about_port(self.port, ch, np.array(T_0_V, dtype=np.float64), jaw)
            self._require_motion_allowed()
            self._start_path(path, np.array(T_0_V, dtype=np.float64), jaw)

    async def jaw(self, *, angle: float | None = None, open: bool | None = None) -> None:
        """Set the jaw target: ``angle`` (rad) or ``open`` (to the upper / lower jaw limit)."""
        ch = self._instrument("a jaw command")
        self._require_motion_allowed()
        target = ch.jaw_target(angle, open)
        ch.target = ch.target.copy()
        ch.target[3] = target

    async def move_jp(self, q: ArrayLike, *, instrument: FloatArray | None = None) -> None:
        """Move to the joint target ``q`` from whatever state the arm is in (module docstring, "move_jp from any
        state"); ``is_busy`` until it arrives.

        instrument : (4,) roll, wrist, yaw, jaw the instrument moves to in the same time (move_cp), rad
        """
        async with self._command_lock:
            self._require_motion_allowed()
            rejection = self.guard.check_static(q)
            if rejection is not None:
                self._reject(rejection)
                raise refusal_error(rejection)
            target = np.array(q, dtype=np.float64)
            inst = None if instrument is None else np.array(instrument, dtype=np.float64)
            await self._move_to(target, inst, homing=False)

    async def _move_to(self, target: FloatArray, instrument: FloatArray | None, *, homing: bool) -> None:
        """Plan, check and start the move to ``target``: at once from rest, else as a take-over of the running
        motion at a write fixed in advance (module docstring); 409 if none of the tries met its write."""

        def allowed() -> None:  # still, after the checks (home needs ENABLED, not homed)
            if not homing:
                self._require_motion_allowed()
            elif self.sm.state is not OperatingState.ENABLED:
                raise StateConflict(f"arm {self.name}: the state changed during the check", field="state")
            elif self._fault_after_stop is not None or self.link.estop_pressed:
                refusal = self._motion_refusal()
                assert refusal is not None
                raise refusal_error(refusal)

        if not await self._refuse_if_moving(take_over=True):
            move = await self._plan_move(target, instrument)
            allowed()
            self._start_move(move, target, homing=homing, instrument=instrument)
            return
        k = TAKE_OVER_TICKS
        self.motion.planning = True
        try:
            for _ in range(TAKE_OVER_TRIES):
                allowed()
                began = time.monotonic()
                ahead = self.motion.ahead(k, self.q_set, self.v_set, began)
                for _ in range(4 * k):  # the running motion ends (or the stream may go stale) first: wait it out
                    if ahead is not None:
                        break
                    await asyncio.sleep(self.period)
                    allowed()
                    if not self.moving:
                        move = await self._plan_move(target, instrument)
                        allowed()
                        self._start_move(move, target, homing=homing, instrument=instrument)
                        return
                    began = time.monotonic()
                    ahead = self.motion.ahead(k, self.q_set, self.v_set, began)
                if ahead is None:
                    continue
                move = await self._plan_move(target, instrument, start=ahead)
                allowed()
                outcome = await self._start_move(move, target, homing=homing, instrument=instrument, ahead=ahead)
                if outcome == "started":
                    return
                if outcome == "cancelled":
                    raise StateConflict(
                        f"arm {self.name}: another command changed the motion while the move was planned", field="state"
                    )
                took = time.monotonic() - began
                k = max(2 * k, int(np.ceil(2.0 * took / self.period)) + 2)
                log.info(
                    "%s: the move missed its take-over (%.1f ms of checks); planning %d writes ahead",
                    self.name,
                    1e3 * took,
                    k,
                )
        finally:
            self.motion.planning = False
        raise StateConflict(
            f"arm {self.name}: the move could not be planned ahead of the running motion in {TAKE_OVER_TRIES} tries; "
            "try again or hold first",
            field="state",
        )

    async def _plan_about_port(self, port: PortGuard, ch: InstrumentChannel, T_0_V: FloatArray, jaw: float) -> PortPath:
        """The move about the port from the current setpoint to ``T_0_V``, planned between the ticks (it yields
        after every solve) and collision checked like a move_jp's path (module docstring)."""
        if not ch.limits[3, 0] <= jaw <= ch.limits[3, 1]:
            raise InvalidInput(
                f"jaw = {jaw:.6g} rad is outside its limits [{ch.limits[3, 0]:g}, {ch.limits[3, 1]:g}] rad",
                field="jaw",
            )
        q0 = self.q_set.copy()
        steps = port_path_steps(
            ch.kin,
            q0,
            ch.joints_set.copy(),
            T_0_V,
            guard=self.guard,
            port=port,
            jaw=jaw,
            instrument_v_max=self._inst_v,
            instrument_a_max=self._inst_a,
        )
        while True:
            try:
                next(steps)
            except StopIteration as done:
                path: PortPath = done.value
                break
            await asyncio.sleep(0)
        if self.link.collision_enabled:
            rejection = self.link.collides(self.name, path.q1)
            if rejection is None:
                times = np.arange(PATH_CHECK_SPACING, path.duration, PATH_CHECK_SPACING)
                rejection = await self.link.path_collides(self.name, list(path.sample_batch(times)[0]))
            if rejection is not None:
                self._reject(rejection)
                raise refusal_error(rejection)
        if not np.array_equal(q0, self.q_set) or self.moving:
            raise StateConflict(f"arm {self.name}: the arm moved during the check; try again", field="state")
        return path

    def _start_path(self, path: PortPath, pose: FloatArray, jaw: float, *, homing: bool = False) -> None:
        self.motion.start_move(path, path.q1, homing=homing, instrument_move=path.instrument, pose=pose, jaw=jaw)
        self.sm.set_busy(True)

    async def _refuse_if_moving(self, *, take_over: bool = False) -> bool:
        """Whether the arm moves (waiting out a last step); StateConflict while a move or a stop runs or a stream
        moves the arm, unless ``take_over`` and a move_jp can take over from it (module docstring: not from a
        move about the port or its stop)."""
        for _ in range(10):
            if self.motion.moving_source:
                break
            if not np.any(np.abs(self.v_set) > AT_REST):
                return False
            if self.motion.source is Source.STREAM:
                break
            # A profile's last step leaves a velocity that the next hold tick zeroes.
            await asyncio.sleep(self.period)
        if take_over and not isinstance(self.motion.profile, PortPath):
            return True
        raise StateConflict(
            f"arm {self.name}: a motion is running ({self.motion.source.value}); hold first", field="state"
        )

    def _instrument_move(self, instrument: FloatArray | None, min_duration: float = 0.0) -> JointMove | None:
        """The instrument's move from its setpoint to ``instrument`` (None without one)."""
        if instrument is None or self.channel is None:
            return None
        return JointMove(self.channel.joints_set, instrument, self._inst_v, self._inst_a, min_duration=min_duration)

    async def _plan_move(
        self, target: FloatArray, instrument: FloatArray | None = None, *, start: Ahead | None = None
    ) -> RuckigMove:
        """The move from the current setpoint at rest (or from the predicted state ``start``) to ``target``, its
        target and path collision checked and its path judged against the port.

        With ``instrument`` the move lasts at least as long as the instrument's to it, so both end together.
        """
        q0 = self.q_set.copy() if start is None else start.q
        inst_move = self._instrument_move(instrument)
        stretch = 0.0 if inst_move is None else inst_move.duration
        assert self.config.max_joint_jerk is not None  # the cell fills in its default
        try:
            move = RuckigMove(
                q0,
                target,
                self.v_max,
                self.a_max,
                np.asarray(self.config.max_joint_jerk, dtype=np.float64),
                v0=None if start is None else start.v,
                a0=None if start is None else start.a,
                min_duration=stretch,
                limits=self.guard.limits,
            )
        except JointLimitViolation as exc:
            refused = Rejection("joint_limit", exc.message, field="position", joint=exc.details.get("joint"))
            self._reject(refused)
            raise refusal_error(refused) from exc
        if self.link.collision_enabled:
            rejection = self.link.collides(self.name, target)
            if rejection is None:
                times = np.arange(PATH_CHECK_SPACING, move.duration, PATH_CHECK_SPACING)
                path = [np.asarray(move.sample(float(t))[0], dtype=np.float64) for t in times]
                rejection = await self.link.path_collides(self.name, path)
            if rejection is not None:
                self._reject(rejection)
                raise refusal_error(rejection)
        if self.port is not None:
            rejection = await self._port_path(self.port, move)
            if rejection is not None:
                self._reject(rejection)
                raise refusal_error(rejection)
        # a take-over is judged by the tick, which switches only at the predicted state
        if start is None and (not np.array_equal(q0, self.q_set) or self.moving):
            raise StateConflict(f"arm {self.name}: the arm moved during the check; try again", field="state")
        return move

    async def _port_path(self, port: PortGuard, move: JointMove | RuckigMove) -> Rejection | None:
        """The port's judgement of ``move`` on the grid the ticks will write it on (module docstring).

        The tick advances a move's clock by ``t += period`` and writes ``sample(min(t, duration))``
        until ``t >= duration``; the same sums give the same samples. The path goes in chunks of
        about a millisecond with a yield after each, as the collision check does.
        """
        times: list[float] = []
        t = 0.0
        while True:
            t += self.period
            times.append(t)
            if t >= move.duration:
                break
        prev_q, prev_t = move.q0, 0.0
        for start in range(0, len(times), PORT_CHECK_CHUNK):
            ts = times[start : start + PORT_CHECK_CHUNK]
            Q = np.empty((len(ts) + 1, move.q0.shape[0]))
            Q[0] = prev_q
            for i, ti in enumerate(ts):
                Q[i + 1] = move.sample(min(ti, move.duration))[0]
            violation = port.check_path(Q, np.array([prev_t, *ts]), move.duration)
            if violation is not None:
                return violation.rejection
            prev_q, prev_t = Q[-1], ts[-1]
            await asyncio.sleep(0)
        return None

    def _start_move(
        self,
        move: RuckigMove,
        target: FloatArray,
        *,
        homing: bool,
        instrument: FloatArray | None = None,
        ahead: Ahead | None = None,
    ) -> asyncio.Future[str]:
        """Start ``move`` now, or with ``ahead`` hand it to the tick that takes over right after ``ahead.after``;
        the future's outcome is that of the :class:`~services.robot_gateway.sources.Handover`."""

        def started() -> JointMove | None:
            self.sm.set_busy(True)
            # from where the instrument is now (a jaw command may have moved it during the checks)
            return self._instrument_move(instrument, move.duration)

        outcome: asyncio.Future[str] = asyncio.get_running_loop().create_future()
        if ahead is None:
            self.motion.start_move(move, target, homing=homing, instrument_move=started())
            outcome.set_result("started")
            return outcome
        self.motion.handover = Handover(move, target, homing, ahead, started, outcome)
        # the tick answers within the writes to ``after``; a margin for late ticks, then it is dropped
        wait = (ahead.after - self.motion.written + 20) * self.period + 0.5
        handle = asyncio.get_running_loop().call_later(wait, self.motion.drop_handover, "missed")
        outcome.add_done_callback(lambda _: handle.cancel())
        return outcome

    async def _wait_idle(self) -> None:
        """Until the source is HOLD (the stop ended), or the arm left the writing states."""
        deadline = time.monotonic() + 30.0
        while self.motion.source is not Source.HOLD and self.sm.state in _WRITING:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise HardwareError(f"arm {self.name}: the controlled stop did not end", field="state")
            with contextlib.suppress(TimeoutError):  # asyncio.timeout keeps a cancel (wait_for may not)
                async with asyncio.timeout(min(remaining, 0.1)):
                    await self.motion.idle.wait()
