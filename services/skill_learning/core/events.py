"""Event detection, step 1 of the demonstration pipeline (thesis 5.7.1).

Input: per track (manipulator) the samples ``t`` (N,) s, tip positions
``xyz`` (N, 3) m in frame 0, the gripper state (N,) (closed = true, optional)
and the force at the shaft (N, 3) N (optional), all on the same time base
(the caller holds the gripper and resamples the forces onto the pose times).
Output: one list of :class:`Event`, sorted by time, over all tracks.

The four kinds of the thesis, and the choices where it gives no number or
leaves the method open (the defaults of :class:`EventSettings` are the
thesis' values where it has one):

1. Movement clusters ("the user stayed within a radius of 1.5 mm for more
   than 0.2 secs"; "the distance of a sampling point from its
   predecessors"): sample i is the end of a cluster window when every sample
   of the preceding ``cluster_min_duration`` lies within ``cluster_radius``
   of sample i; all samples of such windows are marked, and marked runs
   closer than ``cluster_merge_gap`` are merged ("subsequent occurrences of
   clusters are merged"). One event per run: ``t`` is its start (the hand
   arrives), ``detail["t_end"]`` / ``detail["index_end"]`` its end (the hand
   leaves) and ``detail["center"]`` the mean position.
2. Gripper state changes ("no need for a dedicated detection algorithm"):
   the thesis also notes that users "open and close the gripper without
   intention", so a state that lasts less than ``gripper_min_hold`` between
   two changes is taken as a spurious toggle and dropped, shortest first (the
   thesis gives no value; 0.1 s is ours). A state at either end of the
   recording is kept however short. ``t`` is the first sample of the new
   state.
3. Turning points (the angles of the vectors between consecutive points with
   the y-axis; at least ten descents followed by at least ten ascents is a
   minimum, the inverse a maximum; at most three disturbances within a
   sequence). Applied to raw 3 ms samples, the segment vectors are tremor and
   sensor noise (a 10 Hz tremor of 0.2 mm moves the tip faster than a slow
   hand), so the rule runs on a copy low-passed by a centred moving average
   of ``turning_filter`` s applied twice, taken every ``turning_step`` s.
   Segments shorter than ``turning_min_segment`` (the hand rests) carry no
   direction: they end the sequences around them. A candidate is a local
   extremum of the angle; it is accepted when the ``turning_min_ascents``
   main steps before it (ascents before a maximum) and the
   ``turning_min_descents`` after it (descents after a maximum; the inverse
   around a minimum) are each reached with at most
   ``turning_max_disturbances`` opposite steps, and the angle changes by at
   least ``turning_min_sweep`` over each of the two sequences (a smoothed
   path that slows down on a curve turns its heading back by a few degrees;
   that is no turning point). Accepted extrema of one kind
   with no extremum of the other kind between them that lie within one
   window of each other are one event: the most extreme. The time is the
   segment's midpoint, refined by a parabola through the three angles
   around it; ``index`` the nearest sample. Geometrically, the angle peaks
   where the path heads most steeply down and turns back (on a loop in a
   vertical plane: its side points), and dips where it heads most steeply up.
4. Force events: the magnitude (after a centred moving average of
   ``force_filter`` s) rises to ``force_threshold`` or above; the detector
   re-arms once it falls below ``force_threshold - force_hysteresis``. Only
   upward crossings are events ("a certain force is exceeded"). A track may
   have its own threshold (a pre-programmed tasklet's ``threshold_n``).

Synced events (a second pass, "only if all other types of events have
already been detected"): for every :class:`SyncRule`, each first-pass event
of the source track and kind becomes a ``synced`` event of the target track
at the same time (``index``: the target's nearest sample).
:func:`sync_rules_from_task` derives the rules from a task's synced events.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from services.skill_learning.core.tasks import EventType, Extremum, Task
from shared.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EventSettings:
    cluster_radius: float = 1.5e-3  # m, thesis 5.7.1
    cluster_min_duration: float = 0.2  # s, thesis 5.7.1
    cluster_merge_gap: float = 0.05  # s, ours
    gripper_min_hold: float = 0.1  # s, ours
    turning_min_descents: int = 10  # thesis 5.7.1
    turning_min_ascents: int = 10  # thesis 5.7.1
    turning_max_disturbances: int = 3  # thesis 5.7.1
    turning_filter: float = 0.1  # s, ours: one period of the slowest tremor of interest (10 Hz)
    turning_step: float = 0.03  # s, ours
    turning_min_segment: float = 0.2e-3  # m, ours
    turning_min_sweep: float = 0.25  # rad, ours: the angle change over each side's sequence
    force_threshold: float = 1.0  # N, ours (the built-in task's strain threshold)
    force_hysteresis: float = 0.2  # N, ours
    force_filter: float = 0.015  # s, ours

    def __post_init__(self) -> None:
        for name in (
            "cluster_radius",
            "cluster_min_duration",
            "turning_filter",
            "turning_step",
            "force_threshold",
        ):
            if not getattr(self, name) > 0:
                raise InvalidInput(f"Expected {name} > 0, got {getattr(self, name)}", field=name)
        for name in (
            "cluster_merge_gap",
            "gripper_min_hold",
            "turning_min_segment",
            "force_hysteresis",
            "force_filter",
            "turning_min_sweep",
        ):
            if not getattr(self, name) >= 0:
                raise InvalidInput(f"Expected {name} >= 0, got {getattr(self, name)}", field=name)
        for name in ("turning_min_descents", "turning_min_ascents"):
            if getattr(self, name) < 1:
                raise InvalidInput(f"Expected {name} >= 1, got {getattr(self, name)}", field=name)
        if self.turning_max_disturbances < 0:
            raise InvalidInput("Expected turning_max_disturbances >= 0", field="turning_max_disturbances")


@dataclass(frozen=True)
class TrackData:
    """One track's samples: ``t`` (N,) s, ``xyz`` (N, 3) m, ``gripper`` (N,) closed, ``force`` (N, 3) N."""

    name: str
    t: npt.ArrayLike
    xyz: npt.ArrayLike
    gripper: npt.ArrayLike | None = None
    force: npt.ArrayLike | None = None
    force_threshold: float | None = None  # N; None: EventSettings.force_threshold


@dataclass(frozen=True)
class Event:
    kind: EventType
    t: float
    index: int
    track: str
    detail: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class SyncRule:
    """Copy each ``kind`` event of ``source`` (of ``extremum``, for turning points) onto ``track``."""

    track: str
    source: str
    kind: EventType
    extremum: Extremum | None = None
    ref: str | None = None  # the tasklet whose end event this is, for the record


def sync_rules_from_task(task: Task) -> list[SyncRule]:
    """One rule per synced event of ``task`` whose reference resolves to a non-synced event on another track."""
    where = task.locate()
    rules = []
    for track in task.tracks:
        for t in track.tasklets:
            if t.event.type is not EventType.SYNCED or t.event.ref not in where:
                continue
            k, i = where[t.event.ref]
            src = task.tracks[k]
            ev = src.tasklets[i].event
            if ev.type is EventType.SYNCED or src.manipulator == track.manipulator:
                continue
            rules.append(SyncRule(track.manipulator, src.manipulator, ev.type, ev.extremum, t.event.ref))
    return rules


# --- input ---------------------------------------------------------------------------------------------------------


@dataclass
class _Track:
    name: str
    t: FloatArray
    xyz: FloatArray
    gripper: npt.NDArray[np.bool_] | None
    force: FloatArray | None
    force_threshold: float | None
    dt: float


def _check(k: int, tr: TrackData) -> _Track:
    base = f"tracks[{k}]"
    t = np.asarray(tr.t, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 2:
        raise InvalidInput(f"Expected {base}.t with shape (N,), N >= 2, got {t.shape}", field=f"{base}.t")
    n = t.shape[0]
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InvalidInput(f"Expected {base}.t finite and strictly increasing", field=f"{base}.t")
    xyz = np.asarray(tr.xyz, dtype=np.float64)
    if xyz.shape != (n, 3):
        raise InvalidInput(f"Expected {base}.xyz with shape ({n}, 3), got {xyz.shape}", field=f"{base}.xyz")
    if not np.all(np.isfinite(xyz)):
        raise InvalidInput(f"{base}.xyz holds NaN or infinite values", field=f"{base}.xyz")
    grip = None
    if tr.gripper is not None:
        g = np.asarray(tr.gripper)
        if g.shape != (n,):
            raise InvalidInput(f"Expected {base}.gripper with shape ({n},), got {g.shape}", field=f"{base}.gripper")
        grip = g.astype(bool)
    force = None
    if tr.force is not None:
        force = np.asarray(tr.force, dtype=np.float64)
        if force.shape != (n, 3):
            raise InvalidInput(f"Expected {base}.force with shape ({n}, 3), got {force.shape}", field=f"{base}.force")
        if not np.all(np.isfinite(force)):
            raise InvalidInput(f"{base}.force holds NaN or infinite values", field=f"{base}.force")
    if tr.force_threshold is not None and not tr.force_threshold > 0:
        raise InvalidInput(f"Expected {base}.force_threshold > 0", field=f"{base}.force_threshold")
    return _Track(tr.name, t, xyz, grip, force, tr.force_threshold, float(np.median(np.diff(t))))


# --- the four kinds ------------------------------------------------------------------------------------------------


def _runs(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Inclusive (start, end) index pairs of the true runs of ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.nonzero(d == 1)[0]
    ends = np.nonzero(d == -1)[0] - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _movement_clusters(tr: _Track, s: EventSettings) -> list[Event]:
    n = tr.t.shape[0]
    w = math.ceil(s.cluster_min_duration / tr.dt) + 1  # samples spanning at least the duration
    if n < w:
        return []
    windows = np.lib.stride_tricks.sliding_window_view(tr.xyz, w, axis=0)  # (n - w + 1, 3, w)
    ends = tr.xyz[w - 1 :]
    d2 = np.sum((windows - ends[:, :, None]) ** 2, axis=1)  # (n - w + 1, w)
    ok = np.all(d2 <= s.cluster_radius**2, axis=1)
    # mark every sample of every accepted window: a difference array over the window starts
    diff = np.zeros(n + 1, dtype=np.int64)
    starts = np.nonzero(ok)[0]
    np.add.at(diff, starts, 1)
    np.add.at(diff, starts + w, -1)
    marked = np.cumsum(diff[:n]) > 0
    runs = _runs(marked)
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and tr.t[a] - tr.t[merged[-1][1]] <= s.cluster_merge_gap:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    out = []
    for a, b in merged:
        center = tr.xyz[a : b + 1].mean(axis=0)
        detail = {"t_end": float(tr.t[b]), "index_end": int(b), "center": [float(c) for c in center]}
        out.append(Event(EventType.MOVEMENT_CLUSTER, float(tr.t[a]), int(a), tr.name, detail))
    return out


def _gripper_changes(tr: _Track, s: EventSettings) -> list[Event]:
    if tr.gripper is None:
        return []
    g = tr.gripper
    change = np.nonzero(g[1:] != g[:-1])[0] + 1
    # runs as [start index, state]; interior runs shorter than the minimum hold are flipped, shortest first
    runs: list[list[int]] = [[0, int(g[0])]] + [[int(i), int(g[i])] for i in change]
    t = tr.t
    n = t.shape[0]

    def length(j: int) -> float:
        end = runs[j + 1][0] if j + 1 < len(runs) else n
        return float(t[end - 1] - t[runs[j][0]] + tr.dt)

    while len(runs) > 2:
        interior = range(1, len(runs) - 1)
        j = min(interior, key=length)
        if length(j) >= s.gripper_min_hold:
            break
        del runs[j : j + 2]  # the toggle and the return to the previous state: neighbours j-1 and j+1 fuse
    out = []
    for j in range(1, len(runs)):
        i, state = runs[j]
        kind = EventType.GRIPPER_CLOSED if state else EventType.GRIPPER_OPENED
        out.append(Event(kind, float(t[i]), i, tr.name))
    return out


def _nearest(t: FloatArray, x: float) -> int:
    """Index of the sample time in ``t`` (sorted) nearest to ``x``; the earlier one on a tie."""
    i = int(np.clip(np.searchsorted(t, x), 0, t.shape[0] - 1))
    if i > 0 and abs(t[i - 1] - x) < abs(t[i] - x):
        i -= 1
    return i


def _moving_average(x: FloatArray, w: int) -> FloatArray:
    """Centred moving average of ``w`` samples along axis 0, the ends padded with the edge values."""
    if w <= 1:
        return x
    lo, hi = w // 2, w - 1 - w // 2
    pad = np.concatenate([np.repeat(x[:1], lo, axis=0), x, np.repeat(x[-1:], hi, axis=0)])
    c = np.cumsum(np.concatenate([np.zeros((1, *x.shape[1:])), pad]), axis=0)
    out: FloatArray = (c[w:] - c[:-w]) / w
    return out


def _turning_points(tr: _Track, s: EventSettings) -> list[Event]:
    w = max(1, round(s.turning_filter / tr.dt))
    p = _moving_average(_moving_average(tr.xyz, w), w)
    step = max(1, round(s.turning_step / tr.dt))
    idx = np.arange(0, tr.t.shape[0], step)
    q, tq = p[idx], tr.t[idx]
    seg = np.diff(q, axis=0)
    ln = np.linalg.norm(seg, axis=1)
    moving = ln >= s.turning_min_segment
    ang = np.arccos(np.clip(seg[:, 1] / np.maximum(ln, 1e-15), -1.0, 1.0))
    tmid = 0.5 * (tq[1:] + tq[:-1])
    found: list[tuple[int, Extremum, float, float]] = []  # segment, kind, angle, refined time
    for a, b in _runs(moving):
        found.extend(_extrema(ang[a : b + 1], tmid[a : b + 1], a, s))
    # one event per cluster of same-kind extrema
    span = s.turning_min_ascents + s.turning_min_descents
    kept: list[tuple[int, Extremum, float, float]] = []
    for e in found:
        if kept and kept[-1][1] is e[1] and e[0] - kept[-1][0] < span:
            better = e[2] > kept[-1][2] if e[1] is Extremum.MAX else e[2] < kept[-1][2]
            if better:
                kept[-1] = e
            continue
        kept.append(e)
    out = []
    for _k, kind, angle, tk in kept:
        i = _nearest(tr.t, tk)
        out.append(Event(EventType.TURNING_POINT, float(tr.t[i]), i, tr.name, {"extremum": kind.value, "angle": angle}))
    return out


def _reach(sign: FloatArray, start: int, direction: int, main: float, need: int, allow: int) -> int | None:
    """From ``start`` walking by ``direction``: the step where ``need`` steps of sign ``main`` are reached before
    more than ``allow`` others, or None."""
    got = bad = 0
    j = start
    while 0 <= j < sign.shape[0]:
        if sign[j] == main:
            got += 1
            if got >= need:
                return j
        else:
            bad += 1
            if bad > allow:
                return None
        j += direction
    return None


def _extrema(
    ang: FloatArray, tm: FloatArray, offset: int, s: EventSettings
) -> list[tuple[int, Extremum, float, float]]:
    if ang.shape[0] < 3:
        return []
    sign = np.sign(np.diff(ang))  # sign[j]: step from angle j to j + 1
    out = []
    for k in range(1, ang.shape[0] - 1):
        before, after = sign[k - 1], sign[k]
        if before > 0 and after < 0:
            kind, up, down = Extremum.MAX, s.turning_min_ascents, s.turning_min_descents
        elif before < 0 and after > 0:
            kind, up, down = Extremum.MIN, s.turning_min_descents, s.turning_min_ascents
        else:
            continue
        lead = 1.0 if kind is Extremum.MAX else -1.0
        allow = s.turning_max_disturbances
        jb = _reach(sign, k - 1, -1, lead, up, allow)
        ja = _reach(sign, k, 1, -lead, down, allow)
        if jb is None or ja is None:
            continue
        if min(abs(ang[k] - ang[jb]), abs(ang[k] - ang[ja + 1])) < s.turning_min_sweep:
            continue
        # parabola through the three angles around the extremum
        y0, y1, y2 = ang[k - 1], ang[k], ang[k + 1]
        den = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / den if den != 0 else 0.0
        frac = float(np.clip(frac, -0.5, 0.5))
        tk = tm[k] + frac * (tm[k + 1] - tm[k] if frac > 0 else tm[k] - tm[k - 1])
        out.append((offset + k, kind, float(y1), float(tk)))
    return out


def _force_events(tr: _Track, s: EventSettings) -> list[Event]:
    if tr.force is None:
        return []
    thr = tr.force_threshold if tr.force_threshold is not None else s.force_threshold
    w = max(1, round(s.force_filter / tr.dt))
    mag = _moving_average(np.linalg.norm(tr.force, axis=1), w)
    out = []
    armed = bool(mag[0] < thr)
    rearm = thr - s.force_hysteresis
    above = mag >= thr
    below = mag < rearm
    i = 0
    n = mag.shape[0]
    while i < n:
        if armed:
            nxt = np.argmax(above[i:])
            if not above[i + nxt]:
                break
            i += int(nxt)
            out.append(Event(EventType.FORCE_THRESHOLD, float(tr.t[i]), i, tr.name, {"threshold_n": thr}))
            armed = False
        else:
            nxt = np.argmax(below[i:])
            if not below[i + nxt]:
                break
            i += int(nxt)
            armed = True
    return out


# --- all together --------------------------------------------------------------------------------------------------


def detect_events(
    tracks: Sequence[TrackData],
    settings: EventSettings | None = None,
    *,
    sync: Sequence[SyncRule] = (),
) -> list[Event]:
    """Every event of every track (thesis 5.7.1), sorted by time, then track and kind."""
    s = settings or EventSettings()
    checked = [_check(k, tr) for k, tr in enumerate(tracks)]
    names = [tr.name for tr in checked]
    if len(set(names)) != len(names):
        raise InvalidInput(f"Track names must be unique, got {names}", field="tracks")
    by_name: Mapping[str, _Track] = {tr.name: tr for tr in checked}
    for j, rule in enumerate(sync):
        for attr in ("track", "source"):
            if getattr(rule, attr) not in by_name:
                raise InvalidInput(f"sync[{j}].{attr}: no track {getattr(rule, attr)!r}", field=f"sync[{j}].{attr}")
        if rule.kind is EventType.SYNCED:
            raise InvalidInput(
                f"sync[{j}].kind: a synced event cannot refer to a synced event", field=f"sync[{j}].kind"
            )
    events: list[Event] = []
    for tr in checked:
        events += _movement_clusters(tr, s)
        events += _gripper_changes(tr, s)
        events += _turning_points(tr, s)
        events += _force_events(tr, s)
    synced: list[Event] = []
    for rule in sync:
        target = by_name[rule.track]
        for e in events:
            if e.track != rule.source or e.kind is not rule.kind:
                continue
            if rule.extremum is not None and e.detail.get("extremum") != rule.extremum.value:
                continue
            i = _nearest(target.t, e.t)
            detail = {"source_track": e.track, "source_kind": e.kind.value, "source_index": e.index, "ref": rule.ref}
            synced.append(Event(EventType.SYNCED, e.t, i, rule.track, detail))
    out = events + synced
    out.sort(key=lambda e: (e.t, e.track, e.kind.value))
    return out
