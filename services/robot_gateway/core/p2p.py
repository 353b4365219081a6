"""Point-to-point moves from any state: time-optimal, jerk-limited, with ruckig (thesis 3.1, 3.5).

:class:`RuckigMove` goes from ``q0`` moving at ``v0`` with acceleration ``a0``
to rest at ``q1``, every joint within its velocity, acceleration and jerk limit
and every joint arriving together. It has the interface of
:class:`~services.robot_gateway.core.motion.JointMove` that the control tick
samples (``sample(t) -> (q, v)``, ``duration``, ``q0``, ``q1``), so a
``move_jp`` can take over from a running move, a controlled stop or a stream at
the tick it starts. The profile is computed by the community version of ruckig
(state to state, offline; intermediate waypoints would need its cloud service).

Choices, and why:

* **Phase synchronization** (ruckig's ``Synchronization.Phase``), not time
  synchronization. Both make every joint arrive together; phase
  synchronization also gives every joint the same profile shape scaled to its
  distance, so a move from rest runs on the straight joint-space line from
  ``q0`` to ``q1``: the path the collision check samples and the port judges
  is the line, as for a JointMove from rest (whose joints, each on its own
  least-acceleration profile, are close to it). From a moving state the line
  is not possible in general (the velocity points elsewhere); ruckig then
  falls back to time synchronization (measured: from any start with an
  acceleration, even one along the line), and the curved path is what gets
  checked, sample by sample.
* **Planned a margin below the limits**: at ``(1 - PLAN_MARGIN)`` times the
  velocity, acceleration and jerk limits. The discrete velocity of a 3 ms step
  is the mean of the continuous one over the step and the guard's discrete
  acceleration a weighted mean of the continuous acceleration over two steps
  (:mod:`~services.robot_gateway.core.motion`), so a profile within its limits
  passes the :class:`~shared.safety.checks.SetpointGuard` up to rounding. The
  margin covers ruckig's own rounding and the step onto the move from
  another source. Measured over 20,000 random state-to-state moves on arm1's
  limits (start and target uniform in the joint ranges, a quarter from rest,
  the others from a velocity and an acceleration uniform within the limits,
  each step judged after a predecessor at that acceleration;
  ``tests/services/robot_gateway/core/test_p2p.py`` repeats a smaller set):
  planned at the limits themselves, the largest 3 ms discrete velocity was
  1 + 2.2e-13 of its limit and the largest discrete acceleration 1 + 1.5e-11
  of it, inside the guard's relative tolerance of 1e-6 (no setpoint refused);
  the discrete jerk stayed within ``j_max``. ``PLAN_MARGIN = 1e-4`` keeps that
  rounding four orders of magnitude clear of the tolerance, at 0.01 % of the
  duration.
* **The start acceleration is continued only as far as the limits allow.** A
  jerk-limited profile moving at ``v0`` with ``a0`` gains ``a0² / 2 j_max``
  more speed before its acceleration can reach zero; from a profile whose
  acceleration jumps (a JointMove or StopProfile at full acceleration, the
  stream's filter) that would cross ``v_max`` (by 0.13 rad/s at the cell's
  300 deg/s² and the default jerk), which ruckig allows (its brake
  pre-trajectory) and the guard does not. So ``a0`` is reduced towards zero
  to the largest value from which every joint's speed stays within the
  planned limit, by one factor for all joints (a start on a joint-space line
  keeps its direction, and with it the phase synchronization of the move
  back or on along that line). The guard does not judge jerk: an acceleration that jumps at
  the take-over passes it as the sources it takes over from do (their own
  accelerations jump).
* **Exact endpoints.** ``sample(t <= 0)`` is ``(q0, v0)`` and ``sample(t >=
  duration)`` is ``(q1, 0)`` bit for bit; a sample is clipped to the joint
  limits, where given, so that rounding never passes a limit a target lies on
  (the guard's joint limits are hard). A profile whose extreme positions
  leave the joint limits (a fast start away from a target near a limit) is
  refused as :class:`~shared.errors.JointLimitViolation`, naming the joint.
* **A bad input is InvalidInput naming the field**, before ruckig sees it
  (shapes, finite numbers, ``|v0| <= v_max``, ``|a0| <= a_max`` up to a
  relative rounding of ``LIMIT_TOLERANCE``, positive limits); a ruckig error result or exception is InvalidInput naming
  ``target`` with ruckig's words. Never a move.
* **The jerk limit** is the arm's ``max_joint_jerk`` (:class:`shared.cell.ArmConfig`),
  by default ``a_max / DEFAULT_JERK_TIME`` (``DEFAULT_JERK_TIME = 0.05`` s:
  the acceleration takes 50 ms to build up). Measured by ``python -m bench.p2p``
  (10,000 random state-to-state moves on arm1's limits, targets and starts
  across the joint ranges, from rest to full speed): the jerk-limited duration
  is on average 1.019 times the acceleration-limited (infinite-jerk) one from
  the same state (p50 1.015, p99 1.074, 1.160 at worst: the shorter moves,
  where the ramps are a larger share); the jerk never exceeds ``j_max``.
"""

from __future__ import annotations

import math

import numpy as np
import ruckig
from numpy.typing import ArrayLike

from shared.cell import DEFAULT_JERK_TIME
from shared.errors import InvalidInput, JointLimitViolation
from shared.kinematics.transforms import FloatArray

__all__ = ["DEFAULT_JERK_TIME", "PLAN_MARGIN", "RuckigMove", "default_jerk"]

#: The profiles are planned at ``(1 - PLAN_MARGIN)`` times every limit (module docstring: the measured need).
PLAN_MARGIN = 1e-4
#: A start velocity or acceleration this far (relative) over its limit is rounding, taken as on the limit.
LIMIT_TOLERANCE = 1e-6


def default_jerk(a_max: ArrayLike) -> FloatArray:
    """The jerk limit of joints with acceleration limits ``a_max``: ``a_max / DEFAULT_JERK_TIME``."""
    return np.asarray(a_max, dtype=np.float64) / DEFAULT_JERK_TIME


def _vector(x: ArrayLike | None, name: str, n: int | None = None) -> FloatArray:
    try:
        arr = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be an array of numbers, got {x!r}", field=name) from exc
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        expected = "(n,)" if n is None else f"({n},)"
        raise InvalidInput(f"Expected {name} with shape {expected}, got {arr.shape}", field=name)
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name} must be finite, got {arr.tolist()}", field=name)
    return arr


def _positive(x: ArrayLike, name: str, n: int) -> FloatArray:
    arr = _vector(x, name, n)
    if not np.all(arr > 0.0):
        raise InvalidInput(f"{name} must be positive, got {arr.tolist()}", field=name)
    return arr


def _within(x: FloatArray, limit: FloatArray, name: str, unit: str) -> FloatArray:
    """``x`` within ``limit`` up to the guard's rounding tolerance (a state from finite differences, such as the
    stream's, lands on a limit with a rounding error), clipped onto it; else InvalidInput naming ``name``."""
    over = ~(np.abs(x) <= limit * (1.0 + LIMIT_TOLERANCE))
    if over.any():
        j = int(np.argmax(over))
        raise InvalidInput(
            f"{name}: j{j + 1} = {x[j]:.6g} {unit} is beyond its limit {limit[j]:.6g} {unit}", field=name, joint=j
        )
    return np.clip(x, -limit, limit)


def continuable(v0: FloatArray, a0: FloatArray, v_lim: FloatArray, a_lim: FloatArray, j: FloatArray) -> FloatArray:
    """``a0`` scaled down, by one factor for all joints (so that it keeps its direction, and a start on a
    joint-space line stays phase synchronized), to within ``a_lim`` and to the largest value from which a
    profile of jerk ``j`` brings each joint's acceleration to zero with its speed still within ``v_lim``
    (module docstring)."""
    # speeding up (a and v of one sign, or a from rest): the speed grows by a² / 2j before a is 0. Kept a
    # millionth inside that bound: exactly on it ruckig can settle on a degenerate profile (measured: 6.7 s
    # for a joint whose time-optimal profile takes 3.5 s)
    room_up = (1.0 - 1e-6) * np.sqrt(2.0 * j * np.maximum(v_lim - v0, 0.0))
    room_down = (1.0 - 1e-6) * np.sqrt(2.0 * j * np.maximum(v_lim + v0, 0.0))
    allowed = np.minimum(np.where(a0 > 0.0, room_up, room_down), a_lim)
    big = np.abs(a0) > allowed
    if not big.any():
        return np.asarray(a0, dtype=np.float64).copy()
    factor = float(np.min(allowed[big] / np.abs(a0[big])))
    return np.asarray(a0, dtype=np.float64) * factor


class RuckigMove:
    """Time-optimal, jerk-limited, synchronized move from ``(q0, v0, a0)`` to rest at ``q1`` (ruckig).

    q0, q1 : array, shape (n,)   start and target positions, rad
    v_max, a_max, j_max : (n,)   velocity, acceleration and jerk limits per joint, > 0
    v0, a0 : (n,)                velocity and acceleration at the start (default 0), within v_max, a_max
    min_duration : s             the move lasts at least this long (to end with the instrument's move)
    limits : (n, 2)              joint limits the whole profile must stay within (and samples are clipped to)

    The profile is planned at ``(1 - PLAN_MARGIN)`` times each limit, ``a0`` continued only as far as the
    velocity limit allows (module docstring). ``duration`` is 0 for a move from rest of zero length.
    """

    __slots__ = ("_hi", "_lo", "_traj", "a0", "duration", "q0", "q1", "v0")

    def __init__(
        self,
        q0: ArrayLike,
        q1: ArrayLike,
        v_max: ArrayLike,
        a_max: ArrayLike,
        j_max: ArrayLike,
        *,
        v0: ArrayLike | None = None,
        a0: ArrayLike | None = None,
        min_duration: float = 0.0,
        limits: ArrayLike | None = None,
    ) -> None:
        start = _vector(q0, "q0")
        n = start.shape[0]
        target = _vector(q1, "q1", n)
        v = _positive(v_max, "v_max", n)
        a = _positive(a_max, "a_max", n)
        j = _positive(j_max, "j_max", n)
        vel = np.zeros(n) if v0 is None else _vector(v0, "v0", n)
        acc = np.zeros(n) if a0 is None else _vector(a0, "a0", n)
        vel = _within(vel, v, "v0", "rad/s")
        acc = _within(acc, a, "a0", "rad/s²")
        stretch = float(min_duration)
        if not (math.isfinite(stretch) and stretch >= 0.0):
            raise InvalidInput(
                f"min_duration must be a finite number of seconds >= 0, got {stretch}", field="min_duration"
            )
        scale = 1.0 - PLAN_MARGIN
        v_lim, a_lim, j_lim = v * scale, a * scale, j * scale
        acc = continuable(vel, acc, v_lim, a_lim, j_lim)
        inp = ruckig.InputParameter(n)
        inp.current_position = start.tolist()
        inp.current_velocity = vel.tolist()
        inp.current_acceleration = acc.tolist()
        inp.target_position = target.tolist()
        inp.target_velocity = [0.0] * n
        inp.target_acceleration = [0.0] * n
        inp.max_velocity = v_lim.tolist()
        inp.max_acceleration = a_lim.tolist()
        inp.max_jerk = j_lim.tolist()
        inp.synchronization = ruckig.Synchronization.Phase
        if stretch > 0.0:
            inp.minimum_duration = stretch
        traj = ruckig.Trajectory(n)
        try:
            result = ruckig.Ruckig(n).calculate(inp, traj)
        except ruckig.RuckigError as exc:  # its first line: what failed (the rest repeats the input)
            words = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InvalidInput(f"no point-to-point profile to q1: {words}", field="target") from exc
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise InvalidInput(f"no point-to-point profile to q1: ruckig answered {result.name}", field="target")
        self.q0: FloatArray = start
        self.q1: FloatArray = target
        self.v0: FloatArray = vel
        self.a0: FloatArray = acc  # as continued (module docstring)
        self.duration: float = float(traj.duration)
        self._traj = traj
        if limits is None:
            self._lo = np.full(n, -np.inf)
            self._hi = np.full(n, np.inf)
        else:
            lim = np.asarray(limits, dtype=np.float64)
            if lim.shape != (n, 2):
                raise InvalidInput(f"Expected limits with shape ({n}, 2), got {lim.shape}", field="limits")
            self._lo, self._hi = lim[:, 0].copy(), lim[:, 1].copy()
            for k, ext in enumerate(traj.position_extrema):
                if ext.min < self._lo[k] or ext.max > self._hi[k]:
                    below = ext.min < self._lo[k]
                    value, limit = (ext.min, self._lo[k]) if below else (ext.max, self._hi[k])
                    raise JointLimitViolation(
                        f"the move from the current motion passes j{k + 1} = {value:.6g} rad, "
                        f"{'below its lower' if below else 'above its upper'} limit {limit:.6g} rad",
                        field="position",
                        joint=k,
                    )
        for arr in (self.q0, self.q1, self.v0, self.a0):
            arr.setflags(write=False)

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """``(q, v)`` at ``t`` seconds from the start, ``t`` clamped to ``[0, duration]``; new arrays."""
        q, v, _ = self.state(t)
        return q, v

    def state(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(q, v, a)`` at ``t`` seconds from the start, ``t`` clamped to ``[0, duration]``; new arrays."""
        t = float(t)
        if math.isnan(t):
            raise InvalidInput("t must be a number of seconds, got nan", field="t")
        if t >= self.duration:
            zeros = np.zeros_like(self.q1)
            return self.q1.copy(), zeros, zeros.copy()
        if t <= 0.0:
            return self.q0.copy(), self.v0.copy(), self.a0.copy()
        pos, vel, acc = self._traj.at_time(t)
        return np.clip(np.array(pos), self._lo, self._hi), np.array(vel), np.array(acc)

    def max_jerk(self) -> FloatArray:
        """The largest jerk of each joint's profile (ruckig's analytic phases, the brake phase included)."""
        out = np.zeros(self.q0.shape[0])
        for section in self._traj.profiles:
            for k, prof in enumerate(section):
                phases = [*prof.j, *prof.brake.j]
                out[k] = max(out[k], max(abs(x) for x in phases))
        return out
