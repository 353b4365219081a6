"""Planned multi-arm trajectories: checked before anything moves, played at the control period (thesis 3.4.4, 3.4.1).

The key-frame planner (thesis 3.4.4) sends the joint samples of one or more arms at the gateway's control
period on a common clock (``POST /api/trajectories``, validated in the API process); :class:`Trajectories`
checks them here, in the control process, with the gateway's own objects, and starts them;
:class:`TrajectoryRun` is one run: its clock (:class:`~services.robot_gateway.core.trajectory.TrajectoryClock`),
one player per arm (the arm's source ``trajectory``, :mod:`services.robot_gateway.sources`), its state and
its record. The tick still judges every setpoint (the guard, the collision check, the port): the checks
before the start are the planner's promise kept, the tick's the independent check.

Choices, and why:

* **Everything is checked before anything moves** (thesis 3.4.1: offline, nothing moves until it is
  known to be safe), on the values the ticks will judge: each arm ENABLED, homed, not busy, at rest and
  within ``FIRST_SAMPLE_TOL`` of the first sample (a refusal is 409); the arm's
  :class:`~shared.safety.checks.SetpointGuard` on every step from the current setpoint into sample 1 (from
  its velocity, at rest), through the last sample and the hold after it, so a trajectory must start and
  end at rest; the instrument joints within their limits and the drives' wheel rate; the port constraint
  of an inserted instrument on the whole path (:meth:`~shared.safety.port.PortGuard.check_path`); with
  collision checking on, the whole cell at every sample with every arm of the run at its own sample of
  the same time and the other arms at their setpoints. A failure is 422 naming the arm, the sample, its
  time (``index * period``) and the check (``details``: ``arm``, ``index``, ``time``, ``check``). The
  guard runs vectorized (the same floating-point operations as the tick, the first failing step then
  judged by the guard itself for its words); the port and collision checks run in chunks of about a
  millisecond with a yield after each, so the ticks keep their deadlines. The arms' command locks are held
  throughout (no move starts between the check and the start), and an arm that moved meanwhile (a stream)
  is a 409.
* **One synchronous start.** Every arm's source becomes its player in the same turn of the event loop, so
  each arm plays sample 1 at its next tick: the arms start within one period of each other.
* **Any arm's trouble is the run's.** A refused tick setpoint (that arm stops under control, a
  StopProfile), a FAULT, a controlled stop for a fault (emergency stop, force limit) or a collision stop
  fails the run: the other arms brake along their paths at once (the clock), the reason names the arm and
  what happened. A CRTK ``pause`` of one of its arms pauses the run, ``hold`` (or ``stop``) aborts it;
  ``move_jp``, ``servo_jp``, ``move_cp``, ``home`` and ``jaw`` to one of its arms are 409 naming the run.
  The arms stay ENABLED: a paused run is the run's state, not the arms' (their ``resume`` is the run's
  ``POST .../resume``).
* **The record** (per arm, per tick: trajectory time, the setpoint written, the measured joints of the
  tick, the instrument joint setpoints) goes into NumPy arrays allocated at the start for the planned
  samples and a margin, doubled if pauses make the run longer; ``GET .../record`` copies what was played.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections import deque
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from services.robot_gateway.core.trajectory import (
    SampledTrajectory,
    TrajectoryClock,
    TrajectoryPlayer,
    landing_slope,
    ramp_slope,
)
from services.robot_gateway.sources import Source
from services.robot_gateway.status import TrajectoryStatus
from shared.errors import InvalidInput, NotFound, StateConflict
from shared.kinematics.transforms import FloatArray
from shared.kinematics.wheels import wheels_from_instrument_joints
from shared.safety.checks import Rejection, SetpointGuard

if TYPE_CHECKING:
    from services.robot_gateway.arm import ArmRuntime
    from shared.collision.checker import CellChecker

__all__ = ["KEEP", "Trajectories", "TrajectoryRejected", "TrajectoryRun"]

#: Runs the gateway keeps for the status and the record, newest first.
KEEP = 20
#: How far (rad) an arm's setpoint may stand from the trajectory's first sample: the tick writes sample 1
#: after the setpoint, so this is what the first step adds to the planned one.
FIRST_SAMPLE_TOL = 1e-6
#: How far (rad) the instrument joint setpoint may stand from the first instrument sample (the drives'
#: wheel setpoint goes through the wheel coupling and back).
INSTRUMENT_TOL = 1e-4
#: Time the port and collision checks run before they yield to the control ticks, s.
CHECK_SLICE = 0.001
#: Samples of a path judged against the port between two yields (as a move's).
PORT_CHUNK = 64
#: Ticks of margin the record holds beyond the planned samples (ramps of a pause or an abort).
RECORD_MARGIN = 2000


class TrajectoryRejected(InvalidInput):
    """A trajectory that failed a check before the start (422): the arm, the sample, its time, the check."""

    code = "trajectory_rejected"

    def __init__(self, arm: str, index: int, period: float, rejection: Rejection, *, what: str = "q") -> None:
        t = index * period
        super().__init__(
            f"{arm}: sample {index} (t = {t:.3f} s) fails the {rejection.code} check: {rejection.reason}",
            field=f"arms.{arm}.{what}",
            arm=arm,
            index=index,
            time=t,
            check=rejection.code,
            joint=rejection.joint,
        )
        self.rejection = rejection

    def to_dict(self) -> dict[str, Any]:
        body = super().to_dict()
        body["error"] = self.rejection.code
        body["rejection"] = self.rejection.to_dict()
        return body


class _Record:
    """One arm's record: per tick the trajectory time, the setpoint, the measured joints, the instrument's."""

    __slots__ = ("count", "instrument", "measured", "setpoint", "t")

    def __init__(self, capacity: int, n: int, instrument: bool) -> None:
        self.count = 0
        self.t: FloatArray = np.empty(capacity)
        self.setpoint: FloatArray = np.empty((capacity, n))
        self.measured: FloatArray = np.empty((capacity, n))
        self.instrument: FloatArray | None = np.empty((capacity, 4)) if instrument else None

    def add(self, t: float, setpoint: FloatArray, measured: FloatArray, instrument: FloatArray | None) -> None:
        k = self.count
        if k == self.t.shape[0]:
            self._grow()
        self.t[k] = t
        self.setpoint[k] = setpoint
        self.measured[k] = measured
        if self.instrument is not None and instrument is not None:
            self.instrument[k] = instrument
        self.count = k + 1

    def _grow(self) -> None:
        def bigger(a: FloatArray) -> FloatArray:
            out = np.empty((2 * a.shape[0], *a.shape[1:]))
            out[: a.shape[0]] = a
            return out

        self.t, self.setpoint, self.measured = bigger(self.t), bigger(self.setpoint), bigger(self.measured)
        if self.instrument is not None:
            self.instrument = bigger(self.instrument)

    def copy(self) -> dict[str, Any]:
        k = self.count
        return {
            "t": self.t[:k].copy(),
            "setpoint": self.setpoint[:k].copy(),
            "measured": self.measured[:k].copy(),
            "instrument": None if self.instrument is None else self.instrument[:k].copy(),
        }


class TrajectoryRun:
    """One played trajectory (module docstring): its clock, players, state and record."""

    def __init__(
        self,
        run_id: str,
        label: str,
        period: float,
        trajectories: dict[str, SampledTrajectory],
        a_max: dict[str, FloatArray],
        instrumented: set[str] | None = None,
    ) -> None:
        """``instrumented``: the arms that carry an instrument (their instrument joints are recorded, also
        where the trajectory has no instrument samples and the instrument holds)."""
        self.id = run_id
        self.label = label
        self.period = float(period)
        self.trajectories = trajectories
        self.a_max = a_max
        self.arms = list(trajectories)
        self.clock = TrajectoryClock()
        self.players = {name: TrajectoryPlayer(traj, self.clock) for name, traj in trajectories.items()}
        first = next(iter(trajectories.values()))
        self.duration = first.duration
        self.state = "running"
        self.reason: str | None = None
        self.started = time.time()
        self.ended: float | None = None
        self.active = set(self.arms)
        capacity = first.samples + RECORD_MARGIN
        self.records = {
            name: _Record(capacity, traj.q.shape[1], traj.instrument is not None or name in (instrumented or set()))
            for name, traj in trajectories.items()
        }

    @property
    def stopping(self) -> bool:
        """An abort or a failure brakes the clock: each arm's source ends at rest."""
        return self.clock.stopping

    @property
    def t(self) -> float:
        return max(p.t for p in self.players.values())

    def status(self) -> TrajectoryStatus:
        return TrajectoryStatus(
            id=self.id,
            label=self.label,
            state=self.state,
            t=self.t,
            duration=self.duration,
            period=self.period,
            arms=list(self.arms),
            reason=self.reason,
            started=self.started,
            ended=self.ended,
        )

    def record(self) -> dict[str, Any]:
        return {"id": self.id, "period": self.period, "arms": {n: r.copy() for n, r in self.records.items()}}

    def add(
        self, arm: str, t: float, setpoint: FloatArray, measured: FloatArray, instrument: FloatArray | None
    ) -> None:
        """The tick of ``arm`` wrote ``setpoint`` at trajectory time ``t`` (s)."""
        self.records[arm].add(t, setpoint, measured, instrument)

    # -- the clock ----------------------------------------------------------------------

    def _slope(self, rate_to: float) -> float:
        lead = self.clock.lead
        slopes = [
            ramp_slope(self.trajectories[name], self.a_max[name], lead.tau, lead.rate, rate_to)
            for name in self.arms
            if name in self.active
        ]
        return min(slopes, default=1.0)

    def _brake(self) -> None:
        self.clock.change(0.0, self._slope(0.0))

    def pause(self) -> None:
        """Brake every arm along its path to rest (``paused``); 409 unless running."""
        if self.state != "running" or self.stopping:
            raise StateConflict(f"trajectory {self.id} is {self.state}: only a running one pauses", field="state")
        self._brake()
        self.state = "paused"

    def resume(self) -> None:
        """Ramp the clock back up to real time along the same path, landing on a sample; 409 unless paused."""
        if self.state != "paused" or self.stopping:
            raise StateConflict(f"trajectory {self.id} is {self.state}: only a paused one resumes", field="state")
        lead = self.clock.lead
        rho = landing_slope(lead.tau, lead.rate, self._slope(1.0))
        self.clock.change(1.0, rho, land=True)
        self.state = "running"

    def abort(self, why: str) -> None:
        """Brake every arm along its path; ``stopped`` once all stand. A no-op once it ends or fails."""
        if self.stopping or self.ended is not None:
            return
        self.clock.stopping = True
        self.reason = why
        self._brake()

    def fail(self, arm: str, why: str) -> None:
        """``arm`` cannot go on (``why``): the others brake along their paths at once; ``failed``."""
        if self.state == "failed" or self.ended is not None:
            return
        self.state = "failed"
        self.reason = f"{arm}: {why}"
        self.clock.stopping = True
        self._brake()

    def left(self, arm: str, *, finished: bool, why: str | None = None) -> None:
        """``arm`` no longer plays: at its last sample, at rest after a brake, or for ``why``."""
        self.active.discard(arm)
        if not finished and why is not None:
            self.fail(arm, why)
        if self.active or self.ended is not None:
            return
        self.ended = time.time()
        if self.state == "failed":
            return
        if all(p.finished for p in self.players.values()):
            self.state = "done"
        else:
            self.state = "stopped"


def _guard_violation(
    guard: SetpointGuard, q_start: FloatArray, v_start: FloatArray, Q: FloatArray
) -> tuple[int, Rejection] | None:
    """The first step the tick would refuse: from ``q_start`` (moving at ``v_start``) into ``Q[1]``, on to the
    last sample and the hold after it; its sample index (N for the hold) and the guard's rejection."""
    dt = guard.dt
    P = np.vstack([q_start, Q[1:], Q[-1:]])
    V = (P[1:] - P[:-1]) / dt
    V_prev = np.vstack([v_start, V[:-1]])
    A = (V - V_prev) / dt
    lo, hi = guard.limits[:, 0], guard.limits[:, 1]
    ok = (P[1:] >= lo) & (P[1:] <= hi)
    ok &= np.abs(V) <= guard.v_max * (1.0 + guard.tolerance)
    ok &= np.abs(A) <= guard.a_max * (1.0 + guard.tolerance)
    for k in np.flatnonzero(~ok.all(axis=1)).tolist():
        rejection = guard.check(P[k + 1], P[k], V_prev[k])
        if rejection is not None:
            return k + 1, rejection
    return None


class TrajectoryCell(Protocol):
    """What the runs need of the gateway (:class:`services.robot_gateway.gateway.Gateway`, which holds them)."""

    period: float
    arms: dict[str, ArmRuntime]
    checker: CellChecker
    collision_enabled: bool


class Trajectories:
    """The runs of one gateway: the checks and the start (module docstring), the newest ``KEEP`` runs."""

    def __init__(self, gateway: TrajectoryCell) -> None:
        self.gw = gateway
        self.runs: deque[TrajectoryRun] = deque(maxlen=KEEP)
        self._count = 0

    def get(self, run_id: str) -> TrajectoryRun:
        for run in self.runs:
            if run.id == run_id:
                return run
        raise NotFound(f"no trajectory {run_id!r} (the gateway keeps the newest {KEEP})", field="id")

    def list(self) -> list[TrajectoryStatus]:
        return [run.status() for run in self.runs]

    # -- the start ----------------------------------------------------------------------

    def _shapes(
        self, period: float, arms: dict[str, tuple[Any, Any]]
    ) -> dict[str, tuple[FloatArray, FloatArray | None]]:
        gw = self.gw
        if not math.isclose(float(period), gw.period, rel_tol=1e-9, abs_tol=0.0):
            raise InvalidInput(
                f"period = {period!r} s is not the gateway's control period {gw.period!r} s", field="period"
            )
        if not arms:
            raise InvalidInput("a trajectory needs at least one arm", field="arms")
        samples: int | None = None
        out: dict[str, tuple[FloatArray, FloatArray | None]] = {}
        for name in arms:
            if name not in gw.arms:
                raise NotFound(f"no arm {name!r} (arms: {', '.join(gw.arms)})", field=f"arms.{name}")
        for name in [n for n in gw.arms if n in arms]:  # the cell's order
            rt = gw.arms[name]
            q_raw, inst_raw = arms[name]
            Q = np.asarray(q_raw, dtype=np.float64)
            if Q.ndim != 2 or Q.shape[1] != rt.guard.n or Q.shape[0] < 2:
                raise InvalidInput(
                    f"{name}: q must be N >= 2 samples of {rt.guard.n} joints, got shape {Q.shape}",
                    field=f"arms.{name}.q",
                )
            if samples is None:
                samples = Q.shape[0]
            elif Q.shape[0] != samples:
                raise InvalidInput(
                    f"{name}: {Q.shape[0]} samples, where the other arms have {samples}", field=f"arms.{name}.q"
                )
            if not np.all(np.isfinite(Q)):
                raise InvalidInput(f"{name}: q must be finite", field=f"arms.{name}.q")
            inst = None
            if inst_raw is not None:
                if rt.channel is None:
                    raise InvalidInput(f"{name} carries no instrument", field=f"arms.{name}.instrument")
                inst = np.asarray(inst_raw, dtype=np.float64)
                if inst.shape != (samples, 4) or not np.all(np.isfinite(inst)):
                    raise InvalidInput(
                        f"{name}: instrument must be {samples} finite samples of 4 joints, got shape {inst.shape}",
                        field=f"arms.{name}.instrument",
                    )
            out[name] = (Q, inst)
        return out

    def _ready(self, rt: ArmRuntime, Q: FloatArray, inst: FloatArray | None) -> None:
        """The arm may start the trajectory now (409 naming why)."""
        name = rt.name
        refusal = rt.motion_refusal()
        if refusal is not None:
            raise StateConflict(f"{name}: {refusal.reason}", field=f"arms.{name}", arm=name)
        if rt.sm.is_busy or rt.moving:
            raise StateConflict(
                f"{name}: a motion is running ({rt.motion.source.value}); hold first", field=f"arms.{name}", arm=name
            )
        gap = float(np.max(np.abs(rt.q_set - Q[0])))
        if not gap <= FIRST_SAMPLE_TOL:
            raise StateConflict(
                f"{name} stands {gap:.4g} rad from the trajectory's first sample; move there first",
                field=f"arms.{name}.q",
                arm=name,
                distance=gap,
            )
        if inst is not None:
            assert rt.channel is not None
            gap = float(np.max(np.abs(rt.channel.joints_set - inst[0])))
            if not gap <= INSTRUMENT_TOL:
                raise StateConflict(
                    f"{name}'s instrument stands {gap:.4g} rad from the trajectory's first instrument sample; "
                    "move it there first",
                    field=f"arms.{name}.instrument",
                    arm=name,
                    distance=gap,
                )

    def _check_instrument(self, rt: ArmRuntime, inst: FloatArray) -> None:
        ch = rt.channel
        assert ch is not None
        name, period = rt.name, self.gw.period
        lo, hi = ch.limits[:, 0], ch.limits[:, 1]
        bad = ~((inst >= lo) & (inst <= hi)).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            j = int(np.argmax(~((inst[k] >= lo) & (inst[k] <= hi))))
            rejection = Rejection(
                "joint_limit",
                f"instrument joint {j + 1} = {inst[k, j]:.6g} rad is outside its limits [{lo[j]:g}, {hi[j]:g}] rad",
                field=f"arms.{name}.instrument",
                joint=j,
            )
            raise TrajectoryRejected(name, k, period, rejection, what="instrument")
        W = wheels_from_instrument_joints(np.vstack([ch.joints_set, inst[1:]]))
        step = np.max(np.abs(np.diff(W, axis=0)), axis=1)
        limit = ch.wheel_step * (1.0 + 1e-9)
        bad = step > limit
        if bad.any():
            k = int(np.argmax(bad))
            rejection = Rejection(
                "velocity",
                f"a drive wheel would turn {step[k] / period:.4g} rad/s, above its limit "
                f"{ch.wheel_step / period:.4g} rad/s",
                field=f"arms.{name}.instrument",
            )
            raise TrajectoryRejected(name, k + 1, period, rejection, what="instrument")

    async def _check_port(self, rt: ArmRuntime, Q: FloatArray) -> None:
        port = rt.port
        assert port is not None
        period, N = self.gw.period, Q.shape[0]
        prev = rt.q_set.copy()
        for start in range(1, N, PORT_CHUNK):
            stop = min(start + PORT_CHUNK, N)
            P = np.vstack([prev, Q[start:stop]])
            times = np.arange(start - 1, stop, dtype=np.float64) * period
            violation = port.check_path(P, times, (N - 1) * period)
            if violation is not None:
                k = start - 1 + violation.index
                reason = (
                    f"the path would take the shaft axis {violation.distance * 1e3:.3g} mm from the port "
                    f"{port.name!r}, more than its tolerance of {port.tolerance * 1e3:.3g} mm"
                )
                raise TrajectoryRejected(rt.name, k, period, Rejection("port", reason, field=f"arms.{rt.name}.q"))
            prev = Q[stop - 1]
            await asyncio.sleep(0)

    async def _check_collisions(self, plans: dict[str, tuple[FloatArray, FloatArray | None]]) -> None:
        gw = self.gw
        checker = gw.checker
        names = checker.arm_names
        Qc = np.zeros((len(names), 6))
        Ic = np.zeros((len(names), 2))
        for i, name in enumerate(names):
            rt = gw.arms[name]
            Qc[i] = rt.q_set
            if rt.instrument_joints is not None:
                Ic[i] = rt.instrument_joints[:2]
        rows = [(names.index(name), Q, inst) for name, (Q, inst) in plans.items()]
        only = rows[0][0] if len(rows) == 1 else None
        prefixes = tuple(f"{name}/" for name in plans)
        N = rows[0][1].shape[0]
        slice_start = time.perf_counter()
        for k in range(1, N):
            for i, Q, inst in rows:
                Qc[i] = Q[k]
                if inst is not None:
                    Ic[i] = inst[k, :2]
            pairs = [p for p in checker.check(Qc, Ic, only) if p[0].startswith(prefixes) or p[1].startswith(prefixes)]
            if pairs:
                a, b = pairs[0]
                arm = next(name for name in plans if a.startswith(f"{name}/") or b.startswith(f"{name}/"))
                more = f" (and {len(pairs) - 1} more pairs)" if len(pairs) > 1 else ""
                rejection = Rejection("collision", f"{a} would hit {b}{more}", field=f"arms.{arm}.q")
                raise TrajectoryRejected(arm, k, gw.period, rejection)
            if time.perf_counter() - slice_start > CHECK_SLICE:
                await asyncio.sleep(0)
                slice_start = time.perf_counter()

    async def start(self, label: str, period: float, arms: dict[str, tuple[Any, Any]]) -> TrajectoryStatus:
        """Check the trajectory (module docstring) and start it on every arm at once; its status."""
        gw = self.gw
        plans = self._shapes(period, arms)
        runtimes = [gw.arms[name] for name in plans]
        async with contextlib.AsyncExitStack() as stack:
            for rt in runtimes:
                await stack.enter_async_context(rt.command_lock)
            for rt in runtimes:
                # a move's last step leaves a velocity that the next hold tick zeroes
                for _ in range(10):
                    if rt.motion.source is not Source.HOLD or not rt.moving:
                        break
                    await asyncio.sleep(gw.period)
                self._ready(rt, *plans[rt.name])
            q0 = {rt.name: rt.q_set.copy() for rt in runtimes}
            for rt in runtimes:
                Q, inst = plans[rt.name]
                violation = _guard_violation(rt.guard, rt.q_set, rt.v_set, Q)
                if violation is not None:
                    index, rejection = violation
                    raise TrajectoryRejected(rt.name, index, gw.period, rejection)
                if inst is not None:
                    self._check_instrument(rt, inst)
                await asyncio.sleep(0)  # ~1 ms an arm of 10 s
            # the collision first: where a sample both collides and leaves the port, the collision is named
            if gw.collision_enabled:
                await self._check_collisions(plans)
            for rt in runtimes:
                if rt.port is not None:
                    await self._check_port(rt, plans[rt.name][0])
            run = TrajectoryRun(
                f"t{self._count + 1}",
                label,
                gw.period,
                {name: SampledTrajectory(Q, gw.period, inst) for name, (Q, inst) in plans.items()},
                {rt.name: rt.a_max for rt in runtimes},
                {rt.name for rt in runtimes if rt.channel is not None},
            )
            await asyncio.sleep(0)
            for rt in runtimes:
                if not np.array_equal(rt.q_set, q0[rt.name]) or rt.moving or rt.sm.is_busy:
                    raise StateConflict(
                        f"{rt.name}: the arm moved during the check; try again", field=f"arms.{rt.name}", arm=rt.name
                    )
                refusal = rt.motion_refusal()
                if refusal is not None:
                    raise StateConflict(f"{rt.name}: {refusal.reason}", field=f"arms.{rt.name}", arm=rt.name)
            self._count += 1
            # one synchronous step: every arm plays sample 1 at its next tick
            for rt in runtimes:
                rt.start_trajectory(run, run.players[rt.name])
        self.runs.appendleft(run)
        return run.status()

    # -- commands of a run ----------------------------------------------------------------

    def pause(self, run_id: str) -> TrajectoryStatus:
        run = self.get(run_id)
        run.pause()
        return run.status()

    def resume(self, run_id: str) -> TrajectoryStatus:
        run = self.get(run_id)
        run.resume()
        return run.status()

    def abort(self, run_id: str) -> TrajectoryStatus:
        run = self.get(run_id)
        if run.ended is None:
            run.abort("aborted")
        return run.status()
