"""A planned joint trajectory played sample by sample, and its clock, which can brake and ramp along it (thesis 3.4.4).

The key-frame planner (thesis 3.4.4) interpolates its key-frames into joint samples at the gateway's own
control period, for one or more arms on a common clock, and checks them; the gateway then plays them:
:class:`SampledTrajectory` holds one arm's samples (robot joints, and the instrument's if it drives them),
:class:`TrajectoryClock` the trajectory time of every tick, shared by every arm of the run, and
:class:`TrajectoryPlayer` one arm's source of setpoints (``next()`` once per tick, like a profile).

Choices, and why:

* **Sample k at tick k, by the tick index.** The clock counts in samples, not seconds: at full speed it
  adds ``1.0`` per tick, so its value is an exact integer and the tick writes the planned sample itself,
  bit for bit (a sum of ``0.003`` s would drift off the grid and interpolate). A trajectory of N samples
  lasts ``(N - 1) * period``; its first sample is where the arm stands, its last is written at tick N - 1.
* **Pause, abort and a failure brake along the path** by time scaling: the clock's rate (samples per tick,
  1 at full speed) goes down by ``rho`` per tick to 0, so every arm stays on its planned path (and on its
  port: a StopProfile keeps the joint velocity ratios and leaves a curved path). Between two samples the
  path is the straight joint-space segment, the segment the controllers interpolate anyway. Resume ramps
  the rate back up to 1 along the same path.
* **The ramp's slope from the path and the limits** (:func:`ramp_slope`). Played at rate ``r`` changing
  by ``rho`` per tick, a joint's per-cycle acceleration is at most ``r |q''| + rho |q'| / dt`` (``q'``,
  ``q''`` the planned per-cycle velocity and acceleration; the curvature term is linear in ``r`` because
  of the straight segments between the samples). ``rho`` keeps that within ``RAMP_PART`` (80 %) of
  ``a_max`` over the stretch of the path the ramp covers (taken twice as long as it is, for the landing
  below), and never slower than ``RAMP_LONGEST``. A trajectory planned at its acceleration limits leaves
  no room to brake along its path where it is at them: there the floor applies and the ticks' guard, the
  independent check, decides (a refused step is a controlled stop of that arm and the run fails).
* **A resume lands on the grid.** After a pause the clock stands between two samples. The ramp up is
  chosen (its slope lowered, by bisection, at most until the ramp lags one sample more) so that it reaches
  rate 1 exactly on a sample: the remaining samples then play exactly as planned, shifted in time by a
  whole number of ticks (the clock is rounded there, by less than 1e-9 of a sample).
* **One schedule for every arm.** The clock is a list of segments (from tick n on: head for rate 0 or 1
  with slope ``rho``); each arm's player steps its own copy of the rate and the time through it, with the
  same floating-point operations in the same order, so every arm has the same trajectory time at the same
  tick index. A change starts at the tick after the most advanced player's newest, so no player has
  already played a tick the change concerns. The arms' ticks are separate tasks a fraction of a period
  apart, as the collision checks of the other arms' setpoints already assume.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray

__all__ = [
    "LAND_EPS",
    "RAMP_LONGEST",
    "RAMP_PART",
    "PlayedRun",
    "SampledTrajectory",
    "TrajectoryClock",
    "TrajectoryPlayer",
    "landing_slope",
    "ramp_slope",
]

#: The part of each joint's acceleration limit a ramp of the clock may use (module docstring).
RAMP_PART = 0.8
#: The longest ramp of the clock from full speed to rest or back, s: a floor of its slope.
RAMP_LONGEST = 2.0
#: A clock that ends its ramp up this close to a sample (in samples) is put on it.
LAND_EPS = 1e-6


class SampledTrajectory:
    """One arm's samples at the control period: robot joints ``q`` (N, n), instrument joints (N, 4) or None.

    ``sample(t)`` and ``duration`` as a profile's (``t`` in s); :meth:`at` by the clock's sample index,
    exact at an integer, on the straight segment between two samples otherwise.
    """

    __slots__ = ("_di", "_dq", "duration", "instrument", "last", "period", "q")

    def __init__(self, q: FloatArray, period: float, instrument: FloatArray | None = None) -> None:
        Q = np.array(q, dtype=np.float64)
        if Q.ndim != 2 or Q.shape[0] < 2:
            raise InvalidInput(f"Expected q with shape (N >= 2, n), got {Q.shape}", field="q")
        if not np.all(np.isfinite(Q)):
            raise InvalidInput("q must be finite", field="q")
        inst = None if instrument is None else np.array(instrument, dtype=np.float64)
        if inst is not None and (inst.shape != (Q.shape[0], 4) or not np.all(np.isfinite(inst))):
            raise InvalidInput(
                f"Expected instrument with shape ({Q.shape[0]}, 4), finite, got {inst.shape}", field="instrument"
            )
        if not (math.isfinite(period) and period > 0.0):
            raise InvalidInput(f"period must be a positive number of seconds, got {period!r}", field="period")
        for arr in (Q, inst):
            if arr is not None:
                arr.setflags(write=False)
        self.q: FloatArray = Q
        self.instrument: FloatArray | None = inst
        self.period = float(period)
        self.last: int = int(Q.shape[0]) - 1
        self.duration = self.last * self.period
        self._dq: FloatArray = np.diff(Q, axis=0)
        self._di: FloatArray | None = None if inst is None else np.diff(inst, axis=0)

    @property
    def samples(self) -> int:
        return self.last + 1

    def at(self, tau: float) -> tuple[FloatArray, FloatArray | None]:
        """Robot and instrument joints at the clock value ``tau`` (samples, clamped to ``[0, N - 1]``)."""
        if tau >= self.last:
            k, f = self.last, 0.0
        elif tau <= 0.0:
            k, f = 0, 0.0
        else:
            k = int(tau)
            f = tau - k
        inst = self.instrument
        if f == 0.0:
            return self.q[k].copy(), None if inst is None else inst[k].copy()
        q = self.q[k] + f * self._dq[k]
        if inst is None or self._di is None:
            return q, None
        return q, inst[k] + f * self._di[k]

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """``(q, v)`` at ``t`` s (the sample ``t / period``, as a profile is sampled); ``v`` of its segment."""
        tau = float(t) / self.period
        q, _ = self.at(tau)
        k = min(max(int(tau), 0), self.last - 1)
        v = np.zeros_like(q) if tau >= self.last or tau <= 0.0 else self._dq[k] / self.period
        return q, v

    def window(self, lo: float, hi: float) -> tuple[FloatArray, FloatArray]:
        """The largest per-cycle speed ``|q'|`` (n,) and acceleration ``|q''|`` (n,) of the samples between the
        clock values ``lo`` and ``hi`` (a sample more on each side), rad/s and rad/s²."""
        dt = self.period
        k0 = max(math.floor(lo) - 1, 0)
        k1 = min(math.ceil(hi) + 1, self.last)
        seg = self._dq[k0:k1]
        n = self.q.shape[1]
        if seg.shape[0] == 0:
            return np.zeros(n), np.zeros(n)
        v = np.max(np.abs(seg), axis=0) / dt
        if seg.shape[0] < 2:
            return v, np.zeros(n)
        a = np.max(np.abs(np.diff(seg, axis=0)), axis=0) / (dt * dt)
        return v, a


def ramp_slope(
    trajectory: SampledTrajectory,
    a_max: FloatArray,
    tau: float,
    rate_from: float,
    rate_to: float,
) -> float:
    """The clock's rate change per tick for a ramp from ``rate_from`` to ``rate_to`` at ``tau`` (module
    docstring): the largest that keeps ``r |q''| + rho |q'| / dt`` within ``RAMP_PART * a_max`` over the
    path the ramp covers (twice its length), at least ``dt / RAMP_LONGEST``, at most 1."""
    dt = trajectory.period
    floor = min(dt / RAMP_LONGEST, 1.0)
    span = abs(rate_to - rate_from)
    if span <= 0.0:
        return 1.0
    r_top = max(rate_from, rate_to)
    budget_floor = 0.1 * RAMP_PART * a_max
    rho = 1.0
    for _ in range(12):
        # the clock advances at most r_top per tick for span / rho + 1 ticks, twice that for the landing
        reach = 2.0 * r_top * (span / rho + 1.0)
        v, a = trajectory.window(tau, tau + reach)
        budget = np.maximum(RAMP_PART * a_max - r_top * a, budget_floor)
        moving = v > 0.0
        bound = float(np.min(budget[moving] * dt / v[moving])) if np.any(moving) else 1.0
        new = min(max(bound, floor), 1.0)
        if new >= rho:
            break
        rho = new
    return rho


def ramp_lag(rate: float, rho: float) -> float:
    """Samples a ramp from ``rate`` up to 1 by ``rho`` per tick falls behind a clock at full speed."""
    gap = 1.0 - rate
    if gap <= 0.0:
        return 0.0
    m = math.ceil(gap / rho) - 1  # ticks of the ramp below full speed
    return m * gap - rho * m * (m + 1) / 2.0


def landing_slope(tau: float, rate: float, rho_max: float) -> float:
    """The slope (<= ``rho_max``) of a ramp from ``rate`` at clock ``tau`` up to 1 that reaches full speed
    exactly on a sample (module docstring): ``tau - lag`` an integer."""
    if rate >= 1.0:
        return rho_max
    lag0 = ramp_lag(rate, rho_max)
    want = lag0 + ((tau - lag0) % 1.0)
    if want - lag0 < 1e-12 or want - lag0 > 1.0 - 1e-12:
        return rho_max
    lo = rho_max
    while ramp_lag(rate, lo) < want:
        lo *= 0.5
    hi = rho_max  # lag(hi) < want <= lag(lo); the lag falls continuously as the slope grows
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if ramp_lag(rate, mid) >= want:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-16 * hi:
            break
    return lo


class PlayedRun(Protocol):
    """What an arm that plays a run asks of it (:class:`services.robot_gateway.trajectory.TrajectoryRun`)."""

    id: str
    state: str

    @property
    def stopping(self) -> bool: ...

    def add(
        self, arm: str, t: float, setpoint: FloatArray, measured: FloatArray, instrument: FloatArray | None
    ) -> None: ...

    def left(self, arm: str, *, finished: bool, why: str | None = None) -> None: ...

    def pause(self) -> None: ...

    def abort(self, why: str) -> None: ...

    def fail(self, arm: str, why: str) -> None: ...


@dataclass(frozen=True, slots=True)
class _Segment:
    """From tick ``start`` on, the rate heads for ``target`` by ``rho`` per tick; ``land``: round the clock to
    the sample where it reaches full speed."""

    start: int
    target: float
    rho: float
    land: bool = False


class TrajectoryClock:
    """The trajectory time (in samples) of every tick of a run, for all of its arms (module docstring)."""

    def __init__(self) -> None:
        self.segments: list[_Segment] = [_Segment(1, 1.0, 1.0)]
        self.players: list[TrajectoryPlayer] = []
        self.stopping = False  # braking to an end (an abort, a failure), not to a pause

    @property
    def lead(self) -> TrajectoryPlayer:
        """The player that played the newest tick."""
        return max(self.players, key=lambda p: p.n)

    def change(self, target: float, rho: float, *, land: bool = False) -> int:
        """Head for ``target`` (0 or 1) by ``rho`` per tick from the tick after the newest played; that tick."""
        start = self.lead.n + 1
        self.segments = [s for s in self.segments if s.start < start]
        self.segments.append(_Segment(start, float(target), float(rho), land))
        return start


class TrajectoryPlayer:
    """One arm's source of setpoints along its :class:`SampledTrajectory` on the shared clock."""

    __slots__ = ("_seg", "clock", "n", "rate", "tau", "trajectory")

    def __init__(self, trajectory: SampledTrajectory, clock: TrajectoryClock) -> None:
        self.trajectory = trajectory
        self.clock = clock
        self.n = 0  # ticks played
        self.tau = 0.0  # the clock at the newest tick, samples
        self.rate = 0.0  # samples per tick at the newest tick
        self._seg = 0
        clock.players.append(self)

    @property
    def t(self) -> float:
        """The trajectory time of the newest tick, s."""
        return self.tau * self.trajectory.period

    @property
    def finished(self) -> bool:
        """The last sample was played."""
        return self.tau >= self.trajectory.last

    @property
    def at_rest(self) -> bool:
        return self.rate == 0.0

    def advance(self) -> float:
        """The clock of the next tick (and step to it)."""
        segs = self.clock.segments
        self.n += 1
        while self._seg + 1 < len(segs) and segs[self._seg + 1].start <= self.n:
            self._seg += 1
        if self._seg >= len(segs):
            self._seg = len(segs) - 1
        seg = segs[self._seg]
        r = self.rate
        if r < seg.target:
            r = min(r + seg.rho, seg.target)
        elif r > seg.target:
            r = max(r - seg.rho, seg.target)
        tau = self.tau + r
        if seg.land and r == 1.0 and self.rate < 1.0:
            near = round(tau)
            if abs(tau - near) < LAND_EPS:
                tau = float(near)
        self.rate = r
        self.tau = min(tau, float(self.trajectory.last))
        return self.tau

    def next(self) -> tuple[FloatArray, FloatArray | None]:
        """The robot and instrument joints of the next tick."""
        return self.trajectory.at(self.advance())
