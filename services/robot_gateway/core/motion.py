"""Joint-space motion profiles of the gateway: ``move_jp``, stream tracking, the controlled stop (thesis 3.1, 3.5).

The control thread of a manipulator samples one of these profiles every cycle
(3 ms, thesis 3.5) and sends the sample through the
:class:`~shared.safety.checks.SetpointGuard`.

:class:`JointMove` goes from rest at ``q0`` to rest at ``q1`` in the least time
the per-joint limits allow, every joint starting and ending together.
:class:`StopProfile` brings a moving arm to rest with power on (a category 2
stop, IEC 60204-1), every joint ending together.

Choices the thesis leaves open, and why:

* Duration of a move. Each joint alone needs the time-optimal trapezoid (or
  triangle) time ``T_i = D/v + v/a`` if ``D >= v²/a``, else ``2 sqrt(D/a)``,
  for its distance ``D``. The move lasts ``T = max T_i``: the slowest joint
  moves time-optimally, and nothing shorter satisfies its limits.
* How the other joints are scaled. Each runs the profile of duration ``T`` with
  the *least acceleration* its velocity limit allows: a triangle with peak
  velocity ``2D/T`` if that is within ``v_max``, else a trapezoid cruising at
  ``v_max``. Of the many profiles that fit in ``T``, this one loads the
  mechanism least; for the slowest joint it is its time-optimal profile.
* Controlled stop. All joints keep their velocity ratios and decelerate
  uniformly, ``v_i(t) = v_i (1 - t/T)`` with ``T = max |v_i| / a_i``: the joint
  that needs the longest braking time brakes at its ``a_max``, the others
  less. Keeping the ratios keeps the arm moving along the direction it had
  (a path-maintaining stop), so an instrument in a trocar is not swung
  sideways while it stops. The price: a joint other than the limiting one
  travels ``|v_i| T / 2``, more than its own shortest braking distance
  ``v_i² / (2 a_i)``; the limiting joint travels exactly its shortest one.
  The profile knows no joint limits: the caller checks ``q_final``.
* No planning margin on ``v_max`` or ``a_max``. Sampled every ``dt``, the
  discrete velocity ``(q_k - q_{k-1}) / dt`` is the mean of the continuous
  velocity over the cycle, and the discrete acceleration
  ``(q_k - 2 q_{k-1} + q_{k-2}) / dt²`` is a weighted mean (triangular weights
  of sum 1) of the continuous acceleration over two cycles. Both profiles have
  a continuous velocity and a piecewise constant acceleration, so both discrete
  values stay within the continuous bounds, including the first step from rest
  and the last into rest (where the discrete acceleration is half the
  continuous one), whatever the phase of the samples. The same holds for
  ``((q_k - q_{k-1}) / dt - v(t_{k-1})) / dt`` with the profile's own velocity
  ``v``. The samples therefore pass the guard with only floating-point slack.
* Tracking a stream (``servo_jp``). :class:`TrackingFilter` follows a target
  that a client moves at its own rate: each cycle every joint heads for the
  target with the fastest velocity from which it can still brake onto it in
  whole cycles (:func:`braking_speed`: the discrete braking speed
  ``a dt (sqrt(2|e| / (a dt²) + 1/4) - 1/2)`` where that is exact, slightly
  less between, so that the last braking step never passes the target),
  capped at ``v_max``, and
  changes its velocity by at most ``a_max dt``; when one cycle can land on the
  target within the acceleration limit on both sides (arrive now, stand still
  next) it lands exactly. The velocity it reports is the discrete one,
  ``(q_k - q_{k-1}) / dt``, so its samples pass the guard's velocity and
  acceleration checks by construction. A target that moves back towards the
  joint faster than it can brake is overshot (then approached again); the
  filter knows no joint limits, the guard judges the sample.
* Synchronized tracking (:class:`SynchronizedTrackingFilter`). Joint by joint,
  each joint lags its target by its own ``v² / 2a``, so during a stream the
  joints are at different fractions of their way and the arm leaves the path
  the targets lie on: for an instrument in its port, a ``servo_cp`` stream
  turning the shaft about the port takes it off the port. The synchronized
  filter moves all joints along the straight line to the target together: the
  rate along the line is ``kappa = min_j min(|e_j| / dt, v_brake_j, v_max_j) /
  |e_j|`` (each joint's speed of the per-joint rule over its distance ``e_j``;
  :func:`braking_speed` is homogeneous in distance and ``a dt``, so the joint
  with the largest ``|e_j| / a_j`` binds, as for a 1-D filter along the line),
  the wanted velocity ``kappa e``, and the change of velocity towards it is
  scaled by one factor ``mu = min(1, min_j a_j dt / |dv_j|)`` for all joints, so
  that it keeps its direction. A velocity along the line stays along it, and on
  the line the filter is the per-joint one of the binding joint: from rest (or
  moving towards the target along the line) it reaches a fixed target on the
  straight segment, exactly, without overshoot, in the binding joint's time.
  ``|v| <= v_max`` (a mix of two velocities within it), ``|dv| <= a_max dt`` and
  the discrete velocity hold per joint as before. The price: a velocity off the
  line (the target turned) is turned onto it at the rate of the joint with the
  least room, and the other joints brake no harder than that, so a target that
  reverses while the arm moves fast is overshot by a little more than joint by
  joint, then approached again. It lands only when every joint can land in the
  same cycle. Its step is a compiled loop with a NumPy reference, like the
  per-joint one. Measured on the ARAMIS cell's arm1 (its limits, 3 ms ticks,
  the filter continuing from the written setpoint towards the newest target),
  a stream of the home instrument turning 15 deg about its port from rest,
  each pose solved nearest the previous one and sent at 50 or 100 Hz: the
  largest distance of a written setpoint's shaft axis from the port, about a
  basis x / z axis (the two rates alike within 10 %)::

      rate        7 deg/s      14 deg/s     20 deg/s     30 deg/s     40 deg/s
      per joint   0.55/0.63    1.8/2.1      3.3/4.2      7.0/9.5      11/17 mm
      together    0.002/0.001  0.034/0.012  0.13/0.05    0.56/0.21    1.5/0.59 mm

  Joint by joint the tick refuses the stream from about 12 deg/s on (its braking
  look-ahead first; tolerance 2 mm); synchronized, no step or look-ahead up to
  40 deg/s. At 50 deg/s about x the joints reach their velocity limits, the
  target runs away from the arm and the line to it leaves the port (2.7 mm).
* Exact endpoints. ``sample(0)`` returns ``q0`` and ``sample(duration)`` and
  later return ``q1`` bit for bit; the deceleration phase is computed from
  ``q1`` so that the last samples approach it without a rounding step, and
  every sample is clipped to the segment between ``q0`` and ``q1`` so that
  rounding never pushes a joint past a target that lies on its limit.
* The stream's step, every cycle of every streaming arm, is one compiled loop
  over the joints (:func:`_advance_kernel`, numba where it imports): the same
  operations in the same order as the NumPy expressions of
  :meth:`TrackingFilter.advance_reference`, so the same numbers bit for bit
  (tested), at a tenth of the time of the dozen NumPy calls on six elements.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.errors import InvalidInput
from shared.jit import AVAILABLE, njit
from shared.kinematics.transforms import FloatArray

__all__ = ["JointMove", "StopProfile", "SynchronizedTrackingFilter", "TrackingFilter", "braking_speed"]


def _vector(x: ArrayLike, name: str, n: int | None = None) -> FloatArray:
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


def _time(t: float) -> float:
    value = float(t)
    if math.isnan(value):
        raise InvalidInput("t must be a number of seconds, got nan", field="t")
    return value


class JointMove:
    """Time-optimal synchronized trapezoidal move from rest at ``q0`` to rest at ``q1``.

    q0, q1 : array, shape (n,)   start and target positions, rad
    v_max  : array, shape (n,)   velocity limit per joint, rad/s, > 0
    a_max  : array, shape (n,)   acceleration limit per joint, rad/s², > 0

    Every joint starts and ends together (the slowest joint sets the duration;
    the others are scaled, see the module docstring). ``duration`` is 0 for a
    move of zero length; ``min_duration`` (s) stretches a shorter move, so that
    it ends together with another one (the instrument's, in ``move_cp``).
    """

    __slots__ = ("_acc", "_lo", "_sign", "_t_acc", "_up", "_v_peak", "duration", "q0", "q1")

    def __init__(
        self, q0: ArrayLike, q1: ArrayLike, v_max: ArrayLike, a_max: ArrayLike, *, min_duration: float = 0.0
    ) -> None:
        start = _vector(q0, "q0")
        n = start.shape[0]
        target = _vector(q1, "q1", n)
        v = _positive(v_max, "v_max", n)
        a = _positive(a_max, "a_max", n)
        delta = target - start
        dist = np.abs(delta)
        # per joint alone: triangle if it never reaches v_max (D <= v²/a), else trapezoid
        t_joint = np.where(dist <= v * v / a, 2.0 * np.sqrt(dist / a), dist / v + v / a)
        # a longer move than the slowest joint needs (to end together with another move) keeps every
        # joint within its limits: the triangle's 4D/T² and the trapezoid's v/(T - D/v) only fall with T
        stretch = float(min_duration)
        if not (math.isfinite(stretch) and stretch >= 0.0):
            raise InvalidInput(
                f"min_duration must be a finite number of seconds >= 0, got {stretch}", field="min_duration"
            )
        T = max(float(np.max(t_joint)), stretch)
        self.q0: FloatArray = start
        self.q1: FloatArray = target
        self.duration: float = T
        self._sign: FloatArray = np.sign(delta)
        self._lo: FloatArray = np.minimum(start, target)
        self._up: FloatArray = np.maximum(start, target)
        if T > 0.0:
            v_tri = 2.0 * dist / T
            triangle = v_tri <= v
            v_peak = np.where(triangle, v_tri, v)
            # trapezoid at v_max lasting T: D = v (T - t_acc)
            t_acc = np.where(triangle, 0.5 * T, T - dist / v)
            acc = np.where(t_acc > 0.0, v_peak / np.where(t_acc > 0.0, t_acc, 1.0), 0.0)
        else:
            v_peak = t_acc = acc = np.zeros(n)
        self._v_peak: FloatArray = v_peak
        self._t_acc: FloatArray = t_acc
        self._acc: FloatArray = acc
        for arr in (self.q0, self.q1):
            arr.setflags(write=False)

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """``(q, v)`` at ``t`` seconds from the start, ``t`` clamped to ``[0, duration]``; new arrays."""
        T = self.duration
        t = _time(t)
        if t <= 0.0 or T <= 0.0:
            if T <= 0.0:
                return self.q1.copy(), np.zeros_like(self.q1)
            return self.q0.copy(), np.zeros_like(self.q0)
        if t >= T:
            return self.q1.copy(), np.zeros_like(self.q1)
        a, ta, vp, sign = self._acc, self._t_acc, self._v_peak, self._sign
        rest = T - t
        accelerating = t < ta
        decelerating = rest < ta
        s_cruise = 0.5 * a * ta * ta + vp * (t - ta)
        q = np.where(
            decelerating,
            self.q1 - sign * (0.5 * a * rest * rest),
            self.q0 + sign * np.where(accelerating, 0.5 * a * t * t, s_cruise),
        )
        v = sign * np.where(accelerating, a * t, np.where(decelerating, a * rest, vp))
        return np.clip(q, self._lo, self._up), v


class StopProfile:
    """Controlled stop (category 2) from ``(q, v)``: every joint decelerates to rest, all ending together.

    q     : array, shape (n,)   position when the stop begins, rad
    v     : array, shape (n,)   velocity when the stop begins, rad/s
    a_max : array, shape (n,)   acceleration limit per joint, rad/s², > 0

    ``duration = max |v_i| / a_max_i``: the joint that needs longest brakes at
    its ``a_max``, the others with the deceleration that ends them at the same
    time (velocity ratios kept, see the module docstring).
    ``q_final = q + v * duration / 2`` is where the arm comes to rest.
    """

    __slots__ = ("_v0", "duration", "q0", "q_final")

    def __init__(self, q: ArrayLike, v: ArrayLike, a_max: ArrayLike) -> None:
        start = _vector(q, "q")
        n = start.shape[0]
        vel = _vector(v, "v", n)
        a = _positive(a_max, "a_max", n)
        T = float(np.max(np.abs(vel) / a))
        self.q0: FloatArray = start
        self._v0: FloatArray = vel
        self.duration: float = T
        self.q_final: FloatArray = start + 0.5 * T * vel
        for arr in (self.q0, self._v0, self.q_final):
            arr.setflags(write=False)

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """``(q, v)`` at ``t`` seconds into the stop, ``t`` clamped to ``[0, duration]``; new arrays."""
        T = self.duration
        t = _time(t)
        if T <= 0.0 or t >= T:
            return self.q_final.copy(), np.zeros_like(self.q_final)
        if t <= 0.0:
            return self.q0.copy(), self._v0.copy()
        rest = T - t
        # from the end, so the last samples reach q_final without a rounding step
        q = self.q_final - self._v0 * (0.5 * rest * rest / T)
        v = self._v0 * (rest / T)
        return q, v


def braking_speed(dist: FloatArray, adt: FloatArray, dt: float) -> FloatArray:
    """Fastest speed from which a joint stops exactly ``dist`` ahead, slowing by ``adt`` per cycle of ``dt``.

    With ``u = dist / (adt dt)`` and ``N = floor((sqrt(8u + 1) - 1) / 2)`` the stop takes ``N + 1`` cycles at
    ``v, v - adt, ..., v - N adt``, whose sum ``dt ((N + 1) v - adt N (N + 1) / 2)`` is ``dist``. At
    ``u = m (m + 1) / 2`` for a whole ``m`` this is ``m adt``, the textbook discrete form
    ``adt (sqrt(2 u + 1/4) - 1/2)``; between those points the textbook form is a little faster and ends
    with a last step past the target (up to ``adt dt``), which on a target at a joint limit is a limit
    violation. This form never passes it.
    """
    u = dist / (adt * dt)
    n = np.floor((np.sqrt(8.0 * u + 1.0) - 1.0) * 0.5)
    v: FloatArray = adt * (u + 0.5 * n * (n + 1.0)) / (n + 1.0)
    return v


class TrackingFilter:
    """Velocity- and acceleration-limited tracking of a moving joint target, one cycle of ``dt`` per step.

    q0    : array, shape (n,)   start position (at rest), rad
    v_max : array, shape (n,)   velocity limit per joint, rad/s, > 0
    a_max : array, shape (n,)   acceleration limit per joint, rad/s², > 0
    dt    : float               cycle, s, > 0

    ``step(target)`` returns the next ``(q, v)`` with ``|v| <= v_max`` and
    ``|v - v_prev| <= a_max dt`` per joint, ``v = (q - q_prev) / dt`` (see the
    module docstring); ``reset(q, v)`` takes over from another source.
    """

    __slots__ = ("_adt", "a_max", "dt", "q", "v", "v_max")

    def __init__(self, q0: ArrayLike, v_max: ArrayLike, a_max: ArrayLike, dt: float) -> None:
        start = _vector(q0, "q0")
        n = start.shape[0]
        self.v_max: FloatArray = _positive(v_max, "v_max", n)
        self.a_max: FloatArray = _positive(a_max, "a_max", n)
        period = float(dt)
        if not (math.isfinite(period) and period > 0.0):
            raise InvalidInput(f"dt must be a positive number of seconds, got {dt!r}", field="dt")
        self.dt: float = period
        self._adt: FloatArray = self.a_max * period
        self.q: FloatArray = start.copy()
        self.v: FloatArray = np.zeros(n)

    def reset(self, q: ArrayLike, v: ArrayLike | None = None) -> None:
        """Continue from position ``q`` moving at ``v`` (default: at rest)."""
        pos = _vector(q, "q", self.q.shape[0])
        vel = np.zeros_like(pos) if v is None else _vector(v, "v", pos.shape[0])
        self.q = pos.copy()
        self.v = vel.copy()

    def step(self, target: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """One cycle towards ``target`` (shape (n,), finite): the new ``(q, v)``, new arrays."""
        q_new, v_new = self.advance(_vector(target, "target", self.q.shape[0]))
        return q_new.copy(), v_new.copy()

    def advance(self, goal: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`step` for a caller that checked ``goal`` already (the gateway's stream, every cycle): no
        validation, and the returned arrays are the filter's new state itself, which the next step replaces
        rather than changes. ``goal`` must be a float64 array of shape (n,)."""
        if not COMPILED:
            return self.advance_reference(goal)
        q_new = np.empty_like(self.q)
        v_new = np.empty_like(self.q)
        _advance_kernel(goal, self.q, self.v, self._adt, self.v_max, self.dt, q_new, v_new)
        self.q = q_new
        self.v = v_new
        return q_new, v_new

    def advance_reference(self, goal: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`advance` in NumPy: the reference of the compiled kernel, and the path without numba."""
        dt, adt = self.dt, self._adt
        e = goal - self.q
        dist = np.abs(e)
        v_brake = braking_speed(dist, adt, dt)
        v_want = np.sign(e) * np.minimum(np.minimum(dist / dt, v_brake), self.v_max)
        v_new = self.v + np.clip(v_want - self.v, -adt, adt)
        v_land = e / dt
        land = (np.abs(v_land) <= np.minimum(adt, self.v_max)) & (np.abs(v_land - self.v) <= adt)
        return self._take(goal, e, v_new, land)

    def _take(
        self, goal: FloatArray, e: FloatArray, v_new: FloatArray, land: NDArray[np.bool_] | bool
    ) -> tuple[FloatArray, FloatArray]:
        """The references' last step: move at ``v_new``, or land on ``goal`` where ``land``; the new state."""
        dt = self.dt
        q_new = self.q + v_new * dt
        # A braking step lands on the target in exact arithmetic; rounding may put it a few ulps past,
        # which on a target at a joint limit is a limit violation: snap those onto the target.
        past = (np.sign(goal - q_new) == -np.sign(e)) & (np.abs(goal - q_new) <= 1e-12 * (1.0 + np.abs(goal)))
        q_new = np.where(land | past, goal, q_new)
        # The velocity the drives see is the discrete one (what the guard checks).
        v_new = (q_new - self.q) / dt
        self.q = q_new
        self.v = v_new
        return q_new, v_new


def _advance_kernel_py(
    goal: FloatArray,
    q: FloatArray,
    v: FloatArray,
    adt: FloatArray,
    v_max: FloatArray,
    dt: float,
    q_out: FloatArray,
    v_out: FloatArray,
) -> None:
    """:meth:`TrackingFilter.advance_reference` joint by joint, each operation as there (the reference's
    ``np.clip(x, lo, hi)`` is ``min(max(x, lo), hi)``); writes ``q_out`` and ``v_out``."""
    for i in range(q.shape[0]):
        e = goal[i] - q[i]
        dist = abs(e)
        u = dist / (adt[i] * dt)
        m = np.floor((np.sqrt(8.0 * u + 1.0) - 1.0) * 0.5)
        v_brake = adt[i] * (u + 0.5 * m * (m + 1.0)) / (m + 1.0)
        s = np.sign(e)
        v_want = s * min(min(dist / dt, v_brake), v_max[i])
        v_new = v[i] + min(max(v_want - v[i], -adt[i]), adt[i])
        v_land = e / dt
        land = abs(v_land) <= min(adt[i], v_max[i]) and abs(v_land - v[i]) <= adt[i]
        q_new = q[i] + v_new * dt
        r = goal[i] - q_new
        past = np.sign(r) == -s and abs(r) <= 1e-12 * (1.0 + abs(goal[i]))
        if land or past:
            q_new = goal[i]
        q_out[i] = q_new
        v_out[i] = (q_new - q[i]) / dt


class SynchronizedTrackingFilter(TrackingFilter):
    """:class:`TrackingFilter` whose joints move together along the straight line to the target.

    Same arguments and interface (``step``, ``advance``, ``reset``, ``q``, ``v``) and the same per-joint
    guarantees, ``|v| <= v_max``, ``|v - v_prev| <= a_max dt``, ``v = (q - q_prev) / dt`` (module docstring,
    "Synchronized tracking"); only the way to the target differs.
    """

    __slots__ = ()

    def __init__(self, q0: ArrayLike, v_max: ArrayLike, a_max: ArrayLike, dt: float) -> None:
        super().__init__(q0, v_max, a_max, dt)
        if COMPILED:  # compile (or load) the kernel now, not in the first tick of a stream
            n = self.q.shape[0]
            _sync_kernel(self.q, self.q, self.v, self._adt, self.v_max, self.dt, np.empty(n), np.empty(n))

    def advance(self, goal: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`TrackingFilter.advance`, synchronized: the compiled kernel, or its NumPy reference."""
        if not COMPILED:
            return self.advance_reference(goal)
        q_new = np.empty_like(self.q)
        v_new = np.empty_like(self.q)
        _sync_kernel(goal, self.q, self.v, self._adt, self.v_max, self.dt, q_new, v_new)
        self.q = q_new
        self.v = v_new
        return q_new, v_new

    def advance_reference(self, goal: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`advance` in NumPy: the reference of the compiled kernel, and the path without numba."""
        dt, adt = self.dt, self._adt
        e = goal - self.q
        dist = np.abs(e)
        v_brake = braking_speed(dist, adt, dt)
        moving = dist > 0.0
        # each joint's fastest speed towards its target over its distance: the rate (1/s) of the whole line
        speed = np.minimum(np.minimum(dist / dt, v_brake), self.v_max)
        rates = np.where(moving, speed / np.where(moving, dist, 1.0), np.inf)
        kappa = float(np.min(rates)) if moving.any() else 0.0
        dv = kappa * e - self.v
        big = np.abs(dv) > adt
        mu = float(np.min(np.where(big, adt / np.where(big, np.abs(dv), 1.0), 1.0)))
        v_new = self.v + mu * dv
        v_land = e / dt
        land = bool(np.all((np.abs(v_land) <= np.minimum(adt, self.v_max)) & (np.abs(v_land - self.v) <= adt)))
        return self._take(goal, e, v_new, land)


def _sync_kernel_py(
    goal: FloatArray,
    q: FloatArray,
    v: FloatArray,
    adt: FloatArray,
    v_max: FloatArray,
    dt: float,
    q_out: FloatArray,
    v_out: FloatArray,
) -> None:
    """:meth:`SynchronizedTrackingFilter.advance_reference` joint by joint, each operation as there (a
    minimum is exact whatever its order); writes ``q_out`` and ``v_out``."""
    n = q.shape[0]
    kappa = np.inf
    moving = False
    for i in range(n):
        e = goal[i] - q[i]
        dist = abs(e)
        if dist > 0.0:
            u = dist / (adt[i] * dt)
            m = np.floor((np.sqrt(8.0 * u + 1.0) - 1.0) * 0.5)
            v_brake = adt[i] * (u + 0.5 * m * (m + 1.0)) / (m + 1.0)
            rate = min(min(dist / dt, v_brake), v_max[i]) / dist
            kappa = min(kappa, rate)
            moving = True
    if not moving:
        kappa = 0.0
    mu = 1.0
    for i in range(n):
        dv = kappa * (goal[i] - q[i]) - v[i]
        if abs(dv) > adt[i]:
            mu = min(mu, adt[i] / abs(dv))
    land = True
    for i in range(n):
        v_land = (goal[i] - q[i]) / dt
        if not (abs(v_land) <= min(adt[i], v_max[i]) and abs(v_land - v[i]) <= adt[i]):
            land = False
    for i in range(n):
        e = goal[i] - q[i]
        v_new = v[i] + mu * (kappa * e - v[i])
        q_new = q[i] + v_new * dt
        r = goal[i] - q_new
        past = np.sign(r) == -np.sign(e) and abs(r) <= 1e-12 * (1.0 + abs(goal[i]))
        if land or past:
            q_new = goal[i]
        q_out[i] = q_new
        v_out[i] = (q_new - q[i]) / dt


#: Whether :meth:`TrackingFilter.advance` runs the compiled kernel (numba imported).
COMPILED = AVAILABLE
_advance_kernel = njit(_advance_kernel_py)
_sync_kernel = njit(_sync_kernel_py)
