"""A C² joint path through waypoints and its time parameterization within per-joint limits (thesis 3.5).

A :class:`~services.robot_gateway.core.motion.JointMove` goes along the straight joint-space line; a path
that must keep a constraint along the way (the port, :mod:`~services.robot_gateway.core.port_path`) is
given as waypoints ``y_i`` at path parameters ``s_i`` (``0 = s_0 < ... < s_n = 1``) instead.
:class:`SplinePath` is the cubic spline through them, :class:`PathProfile` the motion along it from rest to
rest, sampled by the control thread every 3 ms like a JointMove (``duration``, ``sample(t) -> (q, v)``).

Choices, and why:

* **Not-a-knot cubic spline** (the third derivative continuous at the second and the last but one knot):
  C² everywhere, so the joint accelerations along the path are continuous in ``s``, and without the
  natural spline's ``y'' = 0`` at both ends, which would bend the path off the waypoints' curve near its
  ends by O(h²) instead of O(h⁴). Two waypoints give the straight line, three the parabola. Written out
  here (a dense solve of the slopes: tens of waypoints) so that the gateway's core stays NumPy only; the
  tests compare it with SciPy's ``CubicSpline``.
* **The profile in s** is the time-optimal one of the classic phase-plane method on a grid of ``s``
  (every spline segment cut into ``GRID_PER_SEGMENT`` parts, or more for ``GRID_MIN`` in all). With
  ``x = ṡ²`` and ``u = s̈``, each coordinate's velocity ``y' ṡ`` and acceleration ``y'' x + y' u`` must
  stay within its limits; ``x`` is the pointwise minimum of a forward pass (from rest at ``s = 0``, the
  largest ``u`` the limits allow at both ends of each grid interval) and a backward pass (to rest at
  ``s = 1``, the largest deceleration), under the velocity limit curve (``|y'| ṡ <= v_max`` and
  ``|y''| x <= a_max``, so that ``u = 0`` is always allowed). ``u`` is constant on each grid interval, so
  ``s(t)`` is piecewise quadratic, ``ṡ`` continuous, and the joints' accelerations bounded and piecewise
  continuous, like the trapezoids of a JointMove. Along a straight line it is the slowest joint's
  trapezoid; on the grid of 64 it comes out 1-2 % slower than the exact one (tested against JointMove).
* **A margin, then the ticks' own check.** Between the grid points the limits hold only up to the change
  of ``y'`` and ``y''`` over one grid interval, so the limits are planned ``PLAN_MARGIN`` (2 %) below
  the given ones, and the caller judges the samples the ticks will write (:func:`tick_times`); ``scale``
  lowers the limits for another try. On random curved paths (the tests', 40 seeds) the 2 % was always
  enough.
* **The stop along the path** (:meth:`PathProfile.stop`) brakes ``s`` from where the profile is, node by
  node, as hard as ``STOP_PART`` (90 %) of the planned limits allow at both ends of each interval, and
  never faster than the profile itself at the next node (which keeps the velocity limit curve and brakes
  in time for where it dips; a stop that only brakes lets the speed run into a bend, 1.6 times the
  acceleration limit in a test). It is not checked on the ticks' grid before it runs (a stop starts at
  any tick), hence the larger margin.
* Sampled every ``dt``, the discrete velocity ``(q_k - q_{k-1}) / dt`` is the mean of the continuous
  velocity over the cycle and the discrete acceleration a weighted mean of the continuous one over two
  cycles (see :mod:`~services.robot_gateway.core.motion`), so samples of a profile within the limits pass
  the :class:`~shared.safety.checks.SetpointGuard`, including the first step from rest and
  the hold after the last sample.
* **Exact endpoints**: ``sample(t)`` for ``t <= 0`` is the first waypoint, for ``t >= duration`` the
  last one, bit for bit; in between ``s`` is clipped to the profile's range.
* Cost: the passes are a Python loop over the grid points (~20 us each); :func:`plan_profile` yields
  every ``_PASS_CHUNK`` of them, so a caller between control ticks keeps its chunks near a millisecond.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Generator

import numpy as np

from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray

__all__ = [
    "GRID_MIN",
    "GRID_PER_SEGMENT",
    "PLAN_MARGIN",
    "STOP_PART",
    "PathProfile",
    "SplinePath",
    "plan_profile",
    "tick_times",
]

#: Grid intervals of the phase-plane profile per spline segment, and at least in all.
GRID_PER_SEGMENT = 4
GRID_MIN = 64
#: Fraction of every limit the profile is planned without (module docstring), so that the samples between
#: the grid points stay within the limits themselves.
PLAN_MARGIN = 0.02
#: The part of the (planned) acceleration limits a stop along the path brakes with: a stop starts at any
#: time and is not checked on the ticks' grid before it runs, so it keeps more margin than the plan.
STOP_PART = 0.9
#: Grid points of the profile's passes between two yields of :func:`plan_profile` (about a millisecond).
_PASS_CHUNK = 24
#: Below this ``|y'|`` (per unit of s) a coordinate does not limit the path speed.
_STILL = 1e-12
#: Path speed and acceleration of a path along which nothing moves, 1/s and 1/s²: finite numbers, so that
#: such a path still has a (short) duration.
_SD_CAP = 1e3
_SDD_CAP = 1e6


def _slopes(x: FloatArray, y: FloatArray) -> FloatArray:
    """First derivatives ``(n + 1, D)`` of the not-a-knot cubic spline through ``(x_i, y_i)`` at its knots."""
    n = x.shape[0] - 1
    h = np.diff(x)
    delta = np.diff(y, axis=0) / h[:, None]
    if n == 1:
        return np.vstack([delta, delta])
    if n == 2:
        # the parabola through the three points
        c = (delta[1] - delta[0]) / (x[2] - x[0])
        return np.vstack([delta[0] - c * h[0], delta[0] + c * h[0], delta[1] + c * h[1]])
    A = np.zeros((n + 1, n + 1))
    b = np.empty((n + 1, y.shape[1]))
    for i in range(1, n):
        A[i, i - 1] = h[i]
        A[i, i] = 2.0 * (h[i - 1] + h[i])
        A[i, i + 1] = h[i - 1]
        b[i] = 3.0 * (h[i] * delta[i - 1] + h[i - 1] * delta[i])
    d = x[2] - x[0]
    A[0, 0], A[0, 1] = h[1], d
    b[0] = ((h[0] + 2.0 * d) * h[1] * delta[0] + h[0] * h[0] * delta[1]) / d
    d = x[n] - x[n - 2]
    A[n, n - 1], A[n, n] = d, h[n - 2]
    b[n] = (h[n - 1] * h[n - 1] * delta[n - 2] + (2.0 * d + h[n - 1]) * h[n - 2] * delta[n - 1]) / d
    out: FloatArray = np.linalg.solve(A, b)
    return out


class SplinePath:
    """The not-a-knot cubic spline through waypoints ``Y`` (n + 1, D) at increasing knots ``s`` (n + 1,).

    On segment i, ``y(s) = c0 + c1 t + c2 t² + c3 t³`` with ``t = s - s_i``.
    """

    __slots__ = ("_coef", "_knots", "dims", "knots", "values")

    def __init__(self, s: FloatArray, Y: FloatArray) -> None:
        knots = np.asarray(s, dtype=np.float64)
        values = np.asarray(Y, dtype=np.float64)
        if knots.ndim != 1 or knots.shape[0] < 2 or values.ndim != 2 or values.shape[0] != knots.shape[0]:
            raise InvalidInput(
                f"Expected knots (n + 1,) and values (n + 1, D), n >= 1, got {knots.shape} and {values.shape}",
                field="s",
            )
        if not (np.all(np.isfinite(knots)) and np.all(np.isfinite(values))):
            raise InvalidInput("knots and values must be finite", field="s")
        if not np.all(np.diff(knots) > 0.0):
            raise InvalidInput(f"knots must increase, got {knots.tolist()}", field="s")
        m = _slopes(knots, values)
        h = np.diff(knots)[:, None]
        delta = np.diff(values, axis=0) / h
        self._coef: FloatArray = np.stack(
            [values[:-1], m[:-1], (3.0 * delta - 2.0 * m[:-1] - m[1:]) / h, (m[:-1] + m[1:] - 2.0 * delta) / (h * h)],
            axis=1,
        )  # (n, 4, D)
        self.knots: FloatArray = knots
        self.values: FloatArray = values
        self.dims = int(values.shape[1])
        self._knots: list[float] = knots.tolist()

    @property
    def segments(self) -> int:
        return int(self._coef.shape[0])

    def segment(self, s: float) -> int:
        """Index of the segment that holds ``s`` (clamped to the first and the last)."""
        return min(max(bisect.bisect_right(self._knots, s) - 1, 0), self.segments - 1)

    def at(self, s: float) -> tuple[FloatArray, FloatArray]:
        """``(y, dy/ds)`` at one ``s`` in ``[s_0, s_n]``, new arrays."""
        i = self.segment(s)
        c = self._coef[i]
        t = s - self._knots[i]
        y: FloatArray = c[0] + t * (c[1] + t * (c[2] + t * c[3]))
        dy: FloatArray = c[1] + t * (2.0 * c[2] + t * (3.0 * c[3]))
        return y, dy

    def derivatives(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(y, y', y'')``, each (N, D), at the parameters ``s`` (N,)."""
        idx = np.clip(np.searchsorted(self.knots, s, side="right") - 1, 0, self.segments - 1)
        c = self._coef[idx]  # (N, 4, D)
        t = (s - self.knots[idx])[:, None]
        y = c[:, 0] + t * (c[:, 1] + t * (c[:, 2] + t * c[:, 3]))
        dy = c[:, 1] + t * (2.0 * c[:, 2] + t * (3.0 * c[:, 3]))
        ddy = 2.0 * c[:, 2] + 6.0 * t * c[:, 3]
        return y, dy, ddy


def tick_times(duration: float, period: float) -> FloatArray:
    """The times at which the control thread samples a profile of ``duration``: ``t += period`` from 0 until
    ``t >= duration``, summed as the tick sums them (so the same floats), (N,); the tick samples
    ``min(t, duration)``."""
    out: list[float] = []
    t = 0.0
    while True:
        t += period
        out.append(t)
        if t >= duration:
            return np.array(out)


class _Bounds:
    """The acceleration limits at one point of the path as bounds of ``s̈`` for a given ``x = ṡ²``: every
    coordinate j that moves keeps ``|y''_j x + y'_j u| <= a_j``, that is ``-P_j - Q_j x <= u <= P_j - Q_j x``
    with ``P = a / |y'|`` and ``Q = y'' / y'``; one that does not move bounds nothing."""

    __slots__ = ("P", "Q")

    def __init__(self, P: FloatArray, Q: FloatArray) -> None:
        self.P, self.Q = P, Q

    def upper(self, x: float, part: float = 1.0) -> float:
        """The largest ``s̈`` at ``x`` within ``part`` of the acceleration limits."""
        return min(float(np.min(part * self.P - self.Q * x)), _SDD_CAP)

    def lower(self, x: float, part: float = 1.0) -> float:
        """The smallest ``s̈`` at ``x`` within ``part`` of the acceleration limits."""
        return max(float(np.max(-part * self.P - self.Q * x)), -_SDD_CAP)

    def braking(self, x: float) -> float:
        """The deceleration of a stop at ``x``: the smallest ``s̈`` within ``STOP_PART`` of the limits, or,
        where the path's curvature at this speed leaves no braking within that part, within the limits."""
        u = self.lower(x, STOP_PART)
        if u > 0.0 or u > self.upper(x, STOP_PART):
            u = self.lower(x)
        return min(u, 0.0)


class _Limits:
    """The scaled limits ``v``, ``a`` (D,) and, on the profile's grid of ``s``, the :class:`_Bounds` and the
    velocity limit curve ``X``: ``|y'| ṡ <= v`` and ``|y''| x <= a`` (so that ``u = 0`` is always allowed)."""

    __slots__ = ("P", "Q", "X", "a", "grid", "grid_list", "v")

    def __init__(self, path: SplinePath, grid: FloatArray, v: FloatArray, a: FloatArray) -> None:
        self.v, self.a = v, a
        self.grid = grid
        self.grid_list: list[float] = grid.tolist()
        _, D1, D2 = path.derivatives(grid)
        self.P, self.Q, self.X = self._curves(D1, D2)

    def _curves(self, D1: FloatArray, D2: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        moving = np.abs(D1) > _STILL
        bent = np.abs(D2) > _STILL
        d1 = np.where(moving, np.abs(D1), 1.0)
        d2 = np.where(bent, np.abs(D2), 1.0)
        P = np.where(moving, self.a / d1, np.inf)
        Q = np.where(moving, D2 / np.where(moving, D1, 1.0), 0.0)
        x_v = np.min(np.where(moving, (self.v / d1) ** 2, np.inf), axis=-1)
        x_a = np.min(np.where(bent, self.a / d2, np.inf), axis=-1)
        X = np.minimum(np.minimum(x_v, x_a), _SD_CAP * _SD_CAP)
        return P, Q, X

    def bounds(self, k: int) -> _Bounds:
        """The bounds at grid point ``k``."""
        return _Bounds(self.P[k], self.Q[k])

    def bounds_off_grid(self, path: SplinePath, s: float) -> _Bounds:
        """The bounds at any ``s`` of the path."""
        _, D1, D2 = path.derivatives(np.array([s]))
        P, Q, _ = self._curves(D1[0], D2[0])
        return _Bounds(P, Q)


class PathProfile:
    """Motion along a :class:`SplinePath`, ``s(t)`` piecewise quadratic (module docstring): from rest to rest
    (:func:`plan_profile`), or a stop along the path (:meth:`stop`).

    ``sample(t) -> (y, v)`` for all D coordinates; ``duration`` s; ``y0`` and ``y1`` where it starts and ends.
    """

    __slots__ = ("_limits", "_s", "_sd", "_t", "_tl", "_u", "duration", "path", "y0", "y1")

    def __init__(
        self,
        path: SplinePath,
        s: FloatArray,
        x: FloatArray,
        limits: _Limits,
        y0: FloatArray,
        y1: FloatArray,
    ) -> None:
        """The profile through the nodes ``s`` (m + 1,) of the path parameter with ``ṡ² = x`` there and ``s̈``
        constant in between; ``y0`` and ``y1`` (D,) the path at the first and the last node."""
        ds = np.diff(s)
        sd = np.sqrt(x)
        span = sd[:-1] + sd[1:]
        self._u: FloatArray = np.where(ds > 0.0, (x[1:] - x[:-1]) / (2.0 * np.where(ds > 0.0, ds, 1.0)), 0.0)
        dt = np.where(span > 0.0, 2.0 * ds / np.where(span > 0.0, span, 1.0), 0.0)
        self._t: FloatArray = np.concatenate([[0.0], np.cumsum(dt)])
        self.path = path
        self._s, self._sd = s, sd
        self._tl: list[float] = self._t.tolist()
        self._limits = limits
        self.duration = float(self._t[-1])
        self.y0: FloatArray = np.array(y0, dtype=np.float64)
        self.y1: FloatArray = np.array(y1, dtype=np.float64)
        for arr in (self.y0, self.y1):
            arr.setflags(write=False)

    def parameter(self, t: float) -> tuple[float, float]:
        """``(s, ṡ)`` at time ``t`` (clamped to the profile)."""
        if t <= 0.0:
            return float(self._s[0]), float(self._sd[0])
        if t >= self.duration:
            return float(self._s[-1]), 0.0
        k = min(max(bisect.bisect_right(self._tl, t) - 1, 0), self._u.shape[0] - 1)
        tau = t - self._tl[k]
        sd0, u = float(self._sd[k]), float(self._u[k])
        s = float(self._s[k]) + tau * (sd0 + 0.5 * u * tau)
        return min(max(s, float(self._s[0])), float(self._s[-1])), max(sd0 + u * tau, 0.0)

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """``(y, v)`` (D,) each at ``t`` seconds from the start, clamped to ``[0, duration]``; new arrays."""
        t = float(t)
        if math.isnan(t):
            raise InvalidInput("t must be a number of seconds, got nan", field="t")
        if t >= self.duration:
            return self.y1.copy(), np.zeros_like(self.y1)
        s, sd = self.parameter(t)
        if t <= 0.0:
            return self.y0.copy(), self.path.at(s)[1] * sd
        y, dy = self.path.at(s)
        return y, dy * sd

    def sample_batch(self, times: FloatArray) -> FloatArray:
        """Positions (N, D) at ``times`` (N,), each clamped as :meth:`sample` does."""
        t = np.asarray(times, dtype=np.float64)
        k = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, self._u.shape[0] - 1)
        tau = t - self._t[k]
        s = np.clip(self._s[k] + tau * (self._sd[k] + 0.5 * self._u[k] * tau), self._s[0], self._s[-1])
        Y, _, _ = self.path.derivatives(s)
        Y[t >= self.duration] = self.y1
        Y[t <= 0.0] = self.y0
        return Y

    def stop(self, t: float) -> PathProfile:
        """The fastest stop along the path from where the profile is at ``t`` (its ``s`` and ``ṡ``).

        Node by node of this profile, ``s̈`` is the largest deceleration that ``STOP_PART`` of the limits
        allows at both ends of the interval, and ``ṡ`` never exceeds this profile's own at the node (which
        keeps the velocity limit curve, and brakes in time for where it dips). It follows the path, so what
        the path keeps (the port), the stop keeps. From rest, or at the end, it is a profile of duration 0
        where the profile stands.
        """
        t = float(t)
        s0, sd0 = self.parameter(t)
        y_start = self.y1 if t >= self.duration else (self.y0 if t <= 0.0 else self.path.at(s0)[0])
        lim = self._limits
        on_grid = self._s.shape[0] == lim.grid.shape[0] and bool(np.array_equal(self._s, lim.grid))
        caps = (self._sd * self._sd).tolist()
        nodes_all = self._s.tolist()
        nodes, xs = [s0], [sd0 * sd0]
        x, s_k = sd0 * sd0, s0
        b_k = lim.bounds_off_grid(self.path, s0)
        k = bisect.bisect_right(nodes_all, s0)  # the next node
        while x > 0.0 and k < len(nodes_all):
            s_next = nodes_all[k]
            b_next = lim.bounds(k) if on_grid else lim.bounds_off_grid(self.path, s_next)
            ds = s_next - s_k
            u = b_k.braking(x)
            u = max(u, b_next.braking(max(x + 2.0 * u * ds, 0.0)))
            free = x + 2.0 * u * ds
            if free <= 0.0 or caps[k] <= 0.0:
                # at rest within the interval, or where the profile itself comes to rest
                nodes.append(s_k + x / (-2.0 * u) if free <= 0.0 else s_next)
                xs.append(0.0)
                break
            x_next = min(free, caps[k])
            nodes.append(s_next)
            xs.append(x_next)
            x, s_k, b_k = x_next, s_next, b_next
            k += 1
        # the profile ends at rest, so a stop that rides it to its end does too
        xs[-1] = 0.0
        S = np.array(nodes)
        if S.shape[0] < 2:
            S = np.array([s0, s0])
            xs = [0.0, 0.0]
        end = self.y1 if S[-1] >= self._s[-1] else self.path.at(float(S[-1]))[0]
        return PathProfile(self.path, S, np.array(xs), lim, y_start, end)


def plan_profile(
    path: SplinePath, v_max: FloatArray, a_max: FloatArray, *, scale: float = 1.0
) -> Generator[None, None, PathProfile]:
    """The phase-plane profile of ``path`` within ``scale * (1 - PLAN_MARGIN)`` of ``v_max``, ``a_max`` (D,),
    from rest at its first knot to rest at its last (module docstring).

    A generator that yields every ``_PASS_CHUNK`` grid points (about a millisecond) and returns the
    :class:`PathProfile`; drive it with ``yield from`` or to its end.
    """
    f = scale * (1.0 - PLAN_MARGIN)
    v = np.asarray(v_max, dtype=np.float64) * f
    a = np.asarray(a_max, dtype=np.float64) * f
    if v.shape != (path.dims,) or a.shape != (path.dims,) or not (np.all(v > 0.0) and np.all(a > 0.0)):
        raise InvalidInput(f"v_max and a_max must be {path.dims} positive numbers each", field="v_max")
    knots = path.knots
    per = max(GRID_PER_SEGMENT, -(-GRID_MIN // path.segments))
    grid = np.concatenate(
        [np.linspace(knots[i], knots[i + 1], per, endpoint=False) for i in range(path.segments)] + [knots[-1:]]
    )
    lim = _Limits(path, grid, v, a)
    yield
    M = grid.shape[0] - 1
    ds = np.diff(grid).tolist()
    X = lim.X.tolist()
    bounds = [lim.bounds(k) for k in range(M + 1)]
    x = [0.0] * (M + 1)
    # forward from rest: the largest s̈ allowed at both ends of each interval (at the speed it ends with)
    for k in range(M):
        u = bounds[k].upper(x[k])
        u = min(u, bounds[k + 1].upper(min(max(x[k] + 2.0 * u * ds[k], 0.0), X[k + 1])))
        x[k + 1] = min(max(x[k] + 2.0 * u * ds[k], 0.0), X[k + 1])
        if k % _PASS_CHUNK == _PASS_CHUNK - 1:
            yield
    # backward to rest at the end: the largest deceleration allowed at both ends
    x[M] = 0.0
    for k in range(M - 1, -1, -1):
        u = bounds[k + 1].lower(x[k + 1])
        u = max(u, bounds[k].lower(min(x[k + 1] - 2.0 * u * ds[k], x[k])))
        x[k] = min(x[k], x[k + 1] - 2.0 * u * ds[k])
        if k % _PASS_CHUNK == 0:
            yield
    return PathProfile(path, grid, np.array(x), lim, path.values[0], path.values[-1])
