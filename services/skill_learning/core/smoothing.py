"""Smoothing and resampling, step 2 of the demonstration pipeline (thesis 5.7.1, "Spline approximation").

The thesis smooths the demonstrated trajectory by a spline approximation in
which "all points featuring a certain event have to be preserved, and
therefore, the corresponding points have to be included as intermediate
points of the spline", because a plain low-pass (a Gaussian filter) would
round off the edges that matter, such as the corner where the thread is
picked up. Resampling is the spline's second use, "only for primitives
constituting a 2D motion or synced motion".

How it is done here (the thesis names the method, not its parameters):

* :func:`smooth_track` is a cubic smoothing spline through all samples
  (scipy's ``make_smoothing_spline``: minimise Σ (x_i - f(t_i))² + λ ∫ f''²,
  per coordinate) plus a local correction that pins it to the event points:
  each knot's residual r_k = x_k - f(t_k) is added with a bump that is 1 at
  the knot, falls to 0 by a quintic smoothstep within ``pin_width`` s, and
  never reaches a neighbouring knot (its half-widths are capped by the
  distance to the neighbours; between two knots closer than that the two
  bumps sum to 1, a smooth blend of their residuals). The result passes
  through every event point exactly (the knots are also copied over, so they
  are bitwise the input) and is C² wherever the spline is. Why local: an
  event point carries the tremor and noise of its sample; an interpolant of
  the residuals over the whole knot sequence (a spline or PCHIP through r_k)
  would carry that offset along whole segments of several seconds and undid
  most of the smoothing, while the bump confines it to ``pin_width`` around
  the event (docs/decisions/0011-event-points-pinned-locally.md).
* λ from a cut-off frequency. For samples dt apart the smoothing spline acts
  as the filter H(f) = 1 / (1 + λ dt (2πf)⁴) (the continuous limit of the
  penalised least squares), so λ = 1 / (dt (2π f_c)⁴) puts the half-gain at
  ``cutoff_hz``. The default of 4 Hz (ours) keeps the hand's movements (the
  minimum-jerk moves of a second or more have their energy below 2 Hz) and
  takes physiological tremor (8-12 Hz) down by a factor of 16 to 80 in
  amplitude. dt is the median sample spacing.
* The first and last samples are knots as well: a primitive starts at the
  beginning of the recording (thesis 5.7.2), so the recording's ends are
  boundaries too.
* :func:`event_knots` takes every event point of a track: an event's sample,
  and a movement cluster's last sample as well (where the hand leaves).
* Resampling (:func:`resample_by_arc_length`, :func:`resample_by_time`,
  :func:`resample_primitive`) is linear interpolation of the smoothed
  samples, which lie 3 ms apart: at hand speeds the chord error is far
  below the sensor noise. Equal arc length is the natural parameter of a 2-D
  primitive (its shape, not its timing, is what is generalised, 5.7.4);
  equal time keeps a synchronized primitive point for point with its
  partner, which is sampled on the same clock.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.interpolate import make_smoothing_spline

from services.skill_learning.core.events import Event
from services.skill_learning.core.tasks import EventType
from shared.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class SmoothingSettings:
    cutoff_hz: float = 4.0  # Hz, ours: half gain of the smoothing spline
    pin_width: float = 0.1  # s, ours: how far an event point's correction reaches either side

    def __post_init__(self) -> None:
        for name in ("cutoff_hz", "pin_width"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"Expected {name} > 0, got {value}", field=name)

    def lam(self, dt: float) -> float:
        """The smoothing spline's λ for samples ``dt`` apart (see the module docstring)."""
        return 1.0 / (dt * (2.0 * math.pi * self.cutoff_hz) ** 4)


@dataclass(frozen=True)
class Resampled:
    """``t`` (M,) s, ``points`` (M, D), ``s`` (M,) arc length from the first point (units of the points)."""

    t: FloatArray
    points: FloatArray
    s: FloatArray


def _times(t: npt.ArrayLike, name: str = "t") -> FloatArray:
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim != 1 or arr.shape[0] < 2:
        raise InvalidInput(f"Expected {name} with shape (N,), N >= 2, got {arr.shape}", field=name)
    if not np.all(np.isfinite(arr)) or np.any(np.diff(arr) <= 0):
        raise InvalidInput(f"Expected {name} finite and strictly increasing", field=name)
    return arr


def _points(x: npt.ArrayLike, n: int, name: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] != n:
        raise InvalidInput(f"Expected {name} with shape ({n}, D), got {arr.shape}", field=name)
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name} holds NaN or infinite values", field=name)
    return arr


def event_knots(events: Iterable[Event], track: str, n: int) -> IntArray:
    """Sorted sample indices of every event point of ``track`` (of ``n`` samples), with 0 and ``n - 1``."""
    if n < 2:
        raise InvalidInput(f"Expected n >= 2 samples, got {n}", field="n")
    idx = {0, n - 1}
    for e in events:
        if e.track != track:
            continue
        idx.add(e.index)
        if e.kind is EventType.MOVEMENT_CLUSTER and "index_end" in e.detail:
            idx.add(int(e.detail["index_end"]))
    out = np.array(sorted(idx), dtype=np.int64)
    if out[0] < 0 or out[-1] > n - 1:
        raise InvalidInput(f"Event indices of track {track!r} lie outside 0..{n - 1}", field="events")
    return out


def smooth_track(
    t: npt.ArrayLike,
    xyz: npt.ArrayLike,
    knots: npt.ArrayLike,
    settings: SmoothingSettings | None = None,
) -> FloatArray:
    """Smoothed samples that pass through the samples at ``knots`` (thesis 5.7.1).

    t     : array, shape (N,)     strictly increasing, s
    xyz   : array, shape (N, D)   positions (any D; m for tip positions)
    knots : array of int          sample indices kept exactly (event points); 0 and N - 1 are added
    → array, shape (N, D)
    """
    s = settings or SmoothingSettings()
    tt = _times(t)
    n = tt.shape[0]
    x = _points(xyz, n, "xyz")
    k = np.asarray(knots)
    if k.ndim != 1 or (k.size and not np.issubdtype(k.dtype, np.integer)):
        raise InvalidInput(f"Expected knots as a 1-D array of sample indices, got {k.dtype} {k.shape}", field="knots")
    if k.size and (k.min() < 0 or k.max() > n - 1):
        raise InvalidInput(f"knots must lie in 0..{n - 1}, got {int(k.min())}..{int(k.max())}", field="knots")
    kk = np.unique(np.concatenate([k.astype(np.int64), [0, n - 1]]))
    if n < 5:  # too few samples to smooth: nothing between the knots to change
        return x.copy()
    dt = float(np.median(np.diff(tt)))
    spline = make_smoothing_spline(tt, x, lam=s.lam(dt), axis=0)
    out = np.asarray(spline(tt), dtype=np.float64)
    out += _pin(tt, kk, x[kk] - out[kk], s.pin_width)
    out[kk] = x[kk]
    return out


def _smoothstep(u: FloatArray) -> FloatArray:
    """Quintic smoothstep on [0, 1]: 0 → 0, 1 → 1, first and second derivatives 0 at both ends."""
    u = np.clip(u, 0.0, 1.0)
    out: FloatArray = u**3 * (10.0 - 15.0 * u + 6.0 * u * u)
    return out


def _pin(t: FloatArray, knots: IntArray, residual: FloatArray, width: float) -> FloatArray:
    """Σ_k residual_k · bump_k(t): bump_k is 1 at t_k and 0 at the neighbouring knots and beyond ``width``."""
    out = np.zeros((t.shape[0], residual.shape[1]))
    tk = t[knots]
    for j in range(knots.shape[0]):
        left = min(width, tk[j] - tk[j - 1]) if j > 0 else 0.0
        right = min(width, tk[j + 1] - tk[j]) if j + 1 < tk.shape[0] else 0.0
        a = int(np.searchsorted(t, tk[j] - left, side="left"))
        b = int(np.searchsorted(t, tk[j] + right, side="right"))
        seg = t[a:b]
        bump = np.ones(seg.shape[0])
        if left > 0:
            before = seg < tk[j]
            bump[before] = 1.0 - _smoothstep((tk[j] - seg[before]) / left)
        if right > 0:
            after = seg > tk[j]
            bump[after] = 1.0 - _smoothstep((seg[after] - tk[j]) / right)
        out[a:b] += bump[:, None] * residual[j][None, :]
    return out


def smooth_events(
    t: npt.ArrayLike,
    xyz: npt.ArrayLike,
    events: Iterable[Event],
    track: str,
    settings: SmoothingSettings | None = None,
) -> FloatArray:
    """:func:`smooth_track` with the event points of ``track`` as knots."""
    tt = _times(t)
    return smooth_track(tt, xyz, event_knots(events, track, tt.shape[0]), settings)


def arc_length(points: npt.ArrayLike) -> FloatArray:
    """Cumulative chord length of ``points`` (N, D), starting at 0."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 1:
        raise InvalidInput(f"Expected points with shape (N, D), got {p.shape}", field="points")
    out: FloatArray = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    return out


def _interp(x_new: FloatArray, x: FloatArray, y: FloatArray) -> FloatArray:
    out: FloatArray = np.column_stack([np.interp(x_new, x, y[:, j]) for j in range(y.shape[1])])
    return out


def _count(count: int) -> None:
    if count < 2:
        raise InvalidInput(f"Expected count >= 2, got {count}", field="count")


def resample_by_arc_length(t: npt.ArrayLike, points: npt.ArrayLike, count: int) -> Resampled:
    """``count`` points at equal arc length along ``points`` (N, D), from the first to the last.

    The times are those at which the path passed each new point. A path that does not move (zero length)
    gives ``count`` copies of its first point at equal times.
    """
    _count(count)
    tt = _times(t)
    p = _points(points, tt.shape[0], "points")
    s = arc_length(p)
    total = float(s[-1])
    if total <= 0.0:
        t_new = np.linspace(tt[0], tt[-1], count)
        return Resampled(t_new, np.repeat(p[:1], count, axis=0), np.zeros(count))
    s_new = np.linspace(0.0, total, count)
    # samples at rest repeat an arc length; np.interp needs increasing abscissae, so drop the repeats
    keep = np.concatenate([[True], np.diff(s) > 0])
    pts = _interp(s_new, s[keep], p[keep])
    pts[0], pts[-1] = p[0], p[-1]
    t_new = np.interp(s_new, s[keep], tt[keep])
    return Resampled(t_new, pts, s_new)


def resample_by_time(t: npt.ArrayLike, points: npt.ArrayLike, count: int) -> Resampled:
    """``count`` points at equal time steps from the first sample to the last."""
    _count(count)
    tt = _times(t)
    p = _points(points, tt.shape[0], "points")
    t_new = np.linspace(tt[0], tt[-1], count)
    pts = _interp(t_new, tt, p)
    pts[0], pts[-1] = p[0], p[-1]
    return Resampled(t_new, pts, arc_length(pts))


def resample_primitive(
    t: npt.ArrayLike,
    smoothed: npt.ArrayLike,
    start: int,
    end: int,
    count: int,
    by: Literal["arc_length", "time"] = "arc_length",
) -> Resampled:
    """Resample samples ``start..end`` (inclusive) of a smoothed track: a 2-D primitive by arc length, a
    synchronized one by time (thesis 5.7.1)."""
    tt = _times(t)
    p = _points(smoothed, tt.shape[0], "smoothed")
    if not 0 <= start < end <= tt.shape[0] - 1:
        raise InvalidInput(f"Expected 0 <= start < end <= {tt.shape[0] - 1}, got {start}, {end}", field="start")
    seg_t, seg_p = tt[start : end + 1], p[start : end + 1]
    if by == "arc_length":
        return resample_by_arc_length(seg_t, seg_p, count)
    if by == "time":
        return resample_by_time(seg_t, seg_p, count)
    raise InvalidInput(f"Expected by to be 'arc_length' or 'time', got {by!r}", field="by")
