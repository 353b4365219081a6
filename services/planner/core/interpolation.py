"""Key-frame interpolation in a vector space: sigmoid stops at every key-frame, or Hermite/TCB non-stop (thesis 3.4.4).

Both modes meet every key-frame at its time exactly, start at rest at the first and end at rest at the last. They
work on any vector of coordinates (robot joints, a tip position, a jaw angle); orientations go through
:mod:`services.planner.core.orientation` with the same timing.

**Stop at each key-frame** (eq. 3.8): each segment is the straight line between its key-frames, travelled with the
sigmoid speed profiles

    va(t) = vc / (1 + exp(n (1 - 2 t / ta)))      (accelerating over ta)
    vd(t) = vc / (1 + exp(-n (1 - 2 t / td)))     (decelerating over td)

and the cruise speed vc between them. The thesis' property holds: the path under va over [0, ta] is ta vc / 2
(the logistic is point-symmetric about ta / 2), so the segment's length L and time T give
``vc = L / (T - (ta + td) / 2)``. Choices, and why:

* **The sigmoids are normalized to start and end at zero speed.** As printed, va(0) = vc / (1 + e^n) is not zero
  (vc / 404 for n = 6), so "stopping" at a key-frame would keep a small speed and jump it at the next segment's
  start. ``(σ(t) - σ(0)) / (1 - 2 σ(0))`` starts at exactly 0, reaches exactly vc at ta and keeps the area
  ta vc / 2 (σ(ta) = 1 - σ(0)), so the formula for vc is unchanged. The tests integrate the profile numerically.
* The position along the segment is the closed-form integral (``ta / 2n · log(1 + e^{n(2t/ta - 1)})``, through
  ``logaddexp``), so the key-frame at the segment's end is met exactly, not up to a quadrature error.
* The peak acceleration of a segment is ``vc n / (2 ta (1 - 2σ(0)))`` per unit of the segment's direction;
  the planner's checks judge the sampled joints, so no separate bound is enforced here.

**Non-stop through all key-frames** (eqs. 3.9-3.18): on the segment from key-frame a at ``t_a`` to b at ``t_b``
(``Δ = t_b - t_a``, ``s = (t - t_a) / Δ``), the cubic Hermite curve

    p(s) = h1(s) a + h2(s) b + h3(s) Δ a' + h4(s) Δ b'

with h1 = 2s³ - 3s² + 1, h2 = -2s³ + 3s², h3 = s³ - 2s² + s, h4 = s³ - s² and, differentiated (eqs. 3.14-3.18),
the velocity ``v = (ḣ1 a + ḣ2 b + ḣ3 Δ a' + ḣ4 Δ b') / Δ``. The tangents a', b' are velocities (per second):
Kochanek-Bartels (TCB) tangents [thesis ref. 125] for non-uniform key-frame times, each key-frame with its own
tension, continuity and bias; an interior key-frame has an incoming and an outgoing tangent

    incoming = ((1-T)(1-C)(1+B) Δ₀ v₋ + (1-T)(1+C)(1-B) Δ₋ v₀) / (Δ₋ + Δ₀)
    outgoing = ((1-T)(1+C)(1+B) Δ₀ v₋ + (1-T)(1-C)(1-B) Δ₋ v₀) / (Δ₋ + Δ₀)

with ``v₋``, ``v₀`` the chord velocities of the segments before and after it and ``Δ₋``, ``Δ₀`` their durations.
Choices, and why:

* **Tangents scaled by the segment's duration** (``Δ a'``): the thesis writes eq. 3.9 on the unit interval; with
  tangents as velocities, scaling by Δ is what makes the speed continuous across a key-frame whose neighbouring
  segments differ in duration (TCB = 0 is then the non-uniform Catmull-Rom spline). The tests compare positions
  with the ``splines`` package's ``KochanekBartels`` (same weights, its ``grid`` the key-frame times) to 1e-12.
* **Zero tangents at the first and the last key-frame** ("clamped" end conditions): the trajectory starts and ends
  at rest, as the thesis requires of every robot motion (and as the gateway's guard checks the step from rest).
* Continuity C ≠ 0 makes the incoming and outgoing tangents differ: the velocity jumps at that key-frame, which
  the gateway's per-cycle acceleration check will refuse unless the jump is small. That is the user's choice to
  make and the planner's checks to report.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray

__all__ = [
    "DEFAULT_STEEPNESS",
    "HermiteSegments",
    "sigmoid_fraction",
    "stop_and_go",
    "tcb_hermite",
    "tcb_tangents",
]

#: The sigmoids' steepness n of eq. 3.8 unless a key-frame sets its own (fig. 3.23 shows n around 6).
DEFAULT_STEEPNESS = 6.0


def _times(times: ArrayLike) -> FloatArray:
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 2:
        raise InvalidInput("a trajectory needs at least two key-frames", field="keyframes")
    if not np.all(np.isfinite(t)):
        raise InvalidInput("key-frame times must be finite", field="keyframes.time")
    d = np.diff(t)
    if np.any(d <= 0.0):
        i = int(np.argmax(d <= 0.0))
        raise InvalidInput(
            f"key-frame {i + 1} at t = {t[i + 1]:g} s is not after key-frame {i} at t = {t[i]:g} s",
            field=f"keyframes.{i + 1}.time",
        )
    return t


def tcb_tangents(times: ArrayLike, points: ArrayLike, tcb: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """Incoming and outgoing TCB tangents (velocities) of every key-frame; zero at both ends (at rest).

    times  : (K,) key-frame times, increasing, s
    points : (K, d) key-frame coordinates
    tcb    : (K, 3) tension, continuity, bias per key-frame (the ends' are not used); None: all zero
    """
    t = _times(times)
    P = np.asarray(points, dtype=np.float64).reshape(t.shape[0], -1)
    k = t.shape[0]
    p = np.zeros((k, 3)) if tcb is None else np.asarray(tcb, dtype=np.float64).reshape(k, 3)
    incoming = np.zeros_like(P)
    outgoing = np.zeros_like(P)
    if k > 2:
        d_prev = (t[1:-1] - t[:-2])[:, None]
        d_next = (t[2:] - t[1:-1])[:, None]
        v_prev = (P[1:-1] - P[:-2]) / d_prev
        v_next = (P[2:] - P[1:-1]) / d_next
        T, C, B = (p[1:-1, j][:, None] for j in range(3))
        a = (1 - T) * (1 + C) * (1 + B)
        b = (1 - T) * (1 - C) * (1 - B)
        c = (1 - T) * (1 - C) * (1 + B)
        d = (1 - T) * (1 + C) * (1 - B)
        total = d_prev + d_next
        incoming[1:-1] = (c * d_next * v_prev + d * d_prev * v_next) / total
        outgoing[1:-1] = (a * d_next * v_prev + b * d_prev * v_next) / total
    return incoming, outgoing


@dataclass(frozen=True)
class HermiteSegments:
    """Piecewise cubic Hermite curve through key-frames with given tangents (eqs. 3.9-3.18).

    times    : (K,) key-frame times, s
    points   : (K, d)
    outgoing : (K, d) tangent leaving each key-frame (the last one's unused), per second
    incoming : (K, d) tangent arriving at each key-frame (the first one's unused), per second
    """

    times: FloatArray
    points: FloatArray
    outgoing: FloatArray
    incoming: FloatArray

    def evaluate(self, t: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity and acceleration at the times ``t`` (N,), each (N, d); clamped outside the key-frames."""
        times = self.times
        tt = np.clip(np.asarray(t, dtype=np.float64), times[0], times[-1])
        i = np.clip(np.searchsorted(times, tt, side="right") - 1, 0, times.shape[0] - 2)
        dt = (times[i + 1] - times[i])[:, None]
        s = ((tt - times[i])[:, None]) / dt
        a, b = self.points[i], self.points[i + 1]
        da, db = dt * self.outgoing[i], dt * self.incoming[i + 1]
        s2, s3 = s * s, s * s * s
        h1, h2 = 2 * s3 - 3 * s2 + 1, -2 * s3 + 3 * s2
        h3, h4 = s3 - 2 * s2 + s, s3 - s2
        pos = h1 * a + h2 * b + h3 * da + h4 * db
        # eqs. 3.15-3.18, divided by dt for d/dt
        g1, g3, g4 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, 3 * s2 - 2 * s
        vel = (g1 * (a - b) + g3 * da + g4 * db) / dt
        f1, f3, f4 = 12 * s - 6, 6 * s - 4, 6 * s - 2
        acc = (f1 * (a - b) + f3 * da + f4 * db) / (dt * dt)
        # at a key-frame's time exactly (s = 0 or 1), its own coordinates bit for bit
        exact = tt == times[i + 1]
        pos[exact] = b[exact]
        return pos, vel, acc


def tcb_hermite(times: ArrayLike, points: ArrayLike, tcb: ArrayLike | None = None) -> HermiteSegments:
    """The non-stop TCB curve through the key-frames, at rest at both ends (module docstring)."""
    t = _times(times)
    P = np.asarray(points, dtype=np.float64).reshape(t.shape[0], -1)
    incoming, outgoing = tcb_tangents(t, P, tcb)
    return HermiteSegments(t, P, outgoing, incoming)


def _softplus(x: FloatArray) -> FloatArray:
    return np.logaddexp(0.0, x)


def _ease_in(t: FloatArray, ta: float, n: float) -> tuple[FloatArray, FloatArray]:
    """Normalized path and speed of the accelerating sigmoid over [0, ta] at unit cruise speed (vc = 1)."""
    sigma0 = 1.0 / (1.0 + np.exp(n))
    scale = 1.0 - 2.0 * sigma0
    x = n * (2.0 * t / ta - 1.0)
    # ∫0^t σ = ta / (2n) (log(1 + e^x) - log(1 + e^-n))
    integral = ta / (2.0 * n) * (_softplus(x) - _softplus(np.full_like(x, -n)))
    dist = (integral - sigma0 * t) / scale
    speed = (1.0 / (1.0 + np.exp(-x)) - sigma0) / scale
    return dist, speed


def sigmoid_fraction(
    t: ArrayLike, duration: float, ease_in: float, ease_out: float, steepness: float = DEFAULT_STEEPNESS
) -> tuple[FloatArray, FloatArray]:
    """Fraction of a segment travelled at ``t`` (0 at 0, 1 at ``duration``) and its rate (1/s), eq. 3.8.

    ease_in, ease_out : ta and td of eq. 3.8, s (> 0, ta + td <= duration)
    steepness         : n of eq. 3.8
    """
    T, ta, td, n = float(duration), float(ease_in), float(ease_out), float(steepness)
    if not (T > 0.0 and ta > 0.0 and td > 0.0 and ta + td <= T * (1.0 + 1e-12) and n > 0.0):
        raise InvalidInput(
            f"sigmoid segment needs ease_in > 0, ease_out > 0, ease_in + ease_out <= duration and steepness > 0 "
            f"(got ta = {ta:g} s, td = {td:g} s, T = {T:g} s, n = {n:g})",
            field="ease_in",
        )
    tt = np.clip(np.asarray(t, dtype=np.float64), 0.0, T)
    vc = 1.0 / (T - 0.5 * (ta + td))  # unit length travelled in T
    dist = np.empty_like(tt)
    rate = np.empty_like(tt)
    a = tt <= ta
    d = tt >= T - td
    c = ~(a | d)
    dist[a], rate[a] = _ease_in(tt[a], ta, n)
    dist[c] = 0.5 * ta + (tt[c] - ta)
    rate[c] = 1.0
    rem, r = _ease_in(T - tt[d], td, n)  # the deceleration is the acceleration mirrored in time
    dist[d] = 1.0 / vc - rem
    rate[d] = r
    frac, speed = dist * vc, rate * vc
    frac[tt >= T] = 1.0
    frac[tt <= 0.0] = 0.0
    return frac, speed


def stop_and_go(
    times: ArrayLike,
    points: ArrayLike,
    t: ArrayLike,
    ease_in: ArrayLike,
    ease_out: ArrayLike,
    steepness: ArrayLike,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Straight segments between key-frames with a stop at each, eq. 3.8: position, velocity (N, d) and the
    segment index and fraction (N,) at the times ``t`` (the fraction carries orientations along).

    ease_in, ease_out, steepness : (K - 1,) per segment
    """
    tk = _times(times)
    P = np.asarray(points, dtype=np.float64).reshape(tk.shape[0], -1)
    tt = np.clip(np.asarray(t, dtype=np.float64), tk[0], tk[-1])
    seg = np.clip(np.searchsorted(tk, tt, side="right") - 1, 0, tk.shape[0] - 2)
    frac = np.empty_like(tt)
    rate = np.empty_like(tt)
    ta, td, n = (
        np.broadcast_to(np.asarray(x, dtype=np.float64), (tk.shape[0] - 1,)) for x in (ease_in, ease_out, steepness)
    )
    for i in np.unique(seg):
        m = seg == i
        frac[m], rate[m] = sigmoid_fraction(tt[m] - tk[i], tk[i + 1] - tk[i], ta[i], td[i], n[i])
    delta = P[seg + 1] - P[seg]
    pos = P[seg] + frac[:, None] * delta
    exact = tt == tk[seg + 1]
    pos[exact] = P[seg + 1][exact]
    vel = rate[:, None] * delta
    return pos, vel, np.stack([seg.astype(np.float64), frac], axis=-1)
