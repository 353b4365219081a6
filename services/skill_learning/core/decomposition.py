"""Decomposition of a demonstration into primitives, step 3 of the pipeline (thesis 5.7.2, eq. 5.11-5.13).

The pattern-matching algorithm of 5.7.2: for every tasklet φ_i of the task,
scan the detected events of the not yet consumed part of the demonstration
for the first one that matches the tasklet's delimiting event ε_i; the part
of the trajectory up to that event is the primitive P_i, and the scan goes on
after it. If some tasklet finds no event, the demonstration is rejected
(:class:`~shared.errors.DemonstrationRejected`, ``field`` = the tasklet id).

Input: the task, the samples of every track (the
:class:`~services.skill_learning.core.events.TrackData` the events were
detected on) and the events of
:func:`~services.skill_learning.core.events.detect_events` (first pass and
synced events). Output: per tasklet a :class:`Primitive`, the sample range
``[start, end]`` (indices into the track's original samples, inclusive) and
its times, with the event that ends it.

Where the thesis leaves a choice:

* Tracks. The thesis' pseudo code walks one sequence of tasklets; a task of
  several tracks (fig. 5.5) is walked per track, each track consuming only
  its own events, and a tasklet starts where its predecessor on the track
  ended (the first at the beginning of the recording: "the primitive starts
  at the beginning of the demonstration", waits are inserted later, 5.7.6).
  The tasklets of all tracks are visited in one order that respects the
  dependencies below (ties in the order of the document), so that the
  first tasklet that fails is the one reported.
* Relations. ``a < b`` (eq. 5.4) asks for end(a) <= start(b); since the
  start of b is the end of its predecessor here (the waits are not part of
  the primitives), what can be checked on the events is that b's delimiting
  event comes after a's: the scan for b starts after the end of a. This is
  also what keeps a tasklet from taking an event that belongs to the time its
  track was waiting for a. ``a = b`` and a synchronized tasklet's binding to
  its partner ask for the same end: the ends found must lie within
  ``sync_tolerance`` of each other, else the later tasklet of the pair is
  rejected. An exclusion constrains execution, not the events; it is not
  checked here.
* Synced events. A synced event is a copy of the end event of the tasklet it
  refers to (5.7.1, second pass), so the match is the synced event of this
  track copied from exactly the event that ended the referred tasklet (same
  source track and sample), not merely the next synced event: the detector
  copies every event of the source kind (e.g. every movement cluster of the
  right hand).
* Rests. A track that waits rests, and that rest is a movement cluster that
  starts at, just before or just after the event that ended the previous
  tasklet (every track at t = 0, the left hand after the winding, the
  assistant after the strain). Taking it as the end of the next tasklet would
  make a primitive of a wait. Two rules exclude it: a cluster must start
  strictly after the previous boundary (a cluster that contains the boundary
  is the rest that follows it), and the tip must have left the position of the previous boundary by at least
  ``min_travel`` before the cluster starts (a rest that begins a little after
  the boundary, while the hand settles). A tasklet ended by a movement
  cluster is a movement (thesis 5.7.1: a cluster marks where a movement
  becomes slow and precise), so this discards no real primitive.
* Force threshold events match when the detector used the tasklet's own
  threshold (``detail["threshold_n"]``, within 1e-9 N); detect the track with
  :func:`force_thresholds_from_task`.
* Turning points match on their kind (``max`` / ``min``); gripper events on
  the direction of the change.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from services.skill_learning.core.events import Event, TrackData
from services.skill_learning.core.tasks import EventType, RelationType, Task, Tasklet, TaskletType, validate_task
from shared.errors import DemonstrationRejected, InvalidInput

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class DecompositionSettings:
    min_travel: float = 3.0e-3  # m, ours: twice the thesis' cluster radius of 1.5 mm
    sync_tolerance: float = 0.1  # s, ours: how far apart the ends of a = b (or a bound pair) may be

    def __post_init__(self) -> None:
        for name in ("min_travel", "sync_tolerance"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInput(f"Expected {name} >= 0, got {value}", field=name)


@dataclass(frozen=True)
class Primitive:
    """The part of one track that instantiates one tasklet (eq. 5.12: points up to the event point ε_i).

    ``start`` and ``end`` are sample indices into the track's original samples, both inclusive; ``t_start``
    and ``t_end`` their times (s). ``event`` is the detected event that ends the primitive.
    """

    tasklet: str
    track: str
    type: TaskletType
    start: int
    end: int
    t_start: float
    t_end: float
    event: Event

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start


@dataclass(frozen=True)
class Decomposition:
    """Every tasklet's primitive, in the order of the task's tracks and tasklets."""

    primitives: list[Primitive]
    _by_id: dict[str, Primitive] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_id", {p.tasklet: p for p in self.primitives})

    def __getitem__(self, tasklet_id: str) -> Primitive:
        return self._by_id[tasklet_id]

    def of_track(self, track: str) -> list[Primitive]:
        return [p for p in self.primitives if p.track == track]

    def boundaries(self) -> dict[str, float]:
        """Tasklet id → the time its primitive ends (s)."""
        return {p.tasklet: p.t_end for p in self.primitives}


def force_thresholds_from_task(task: Task) -> dict[str, float]:
    """Manipulator → the threshold (N) of its first force_threshold event, for the detector's per-track threshold.

    The detector has one threshold per track; a track whose tasklets name different thresholds keeps the first.
    """
    out: dict[str, float] = {}
    for track in task.tracks:
        for t in track.tasklets:
            if t.event.type is EventType.FORCE_THRESHOLD and t.event.threshold_n is not None:
                out.setdefault(track.manipulator, t.event.threshold_n)
    return out


# --- order ---------------------------------------------------------------------------------------------------------


def _order(task: Task) -> tuple[list[str], dict[str, list[str]]]:
    """Tasklet ids in an order where every tasklet comes after what it waits for; id → precedence sources."""
    where = task.locate()
    doc = {tid: n for n, tid in enumerate(where)}
    deps: dict[str, set[str]] = {tid: set() for tid in where}
    before: dict[str, list[str]] = {tid: [] for tid in where}
    for track in task.tracks:
        for i, t in enumerate(track.tasklets):
            if i > 0:
                deps[t.id].add(track.tasklets[i - 1].id)
            if t.event.type is EventType.SYNCED and t.event.ref is not None:
                deps[t.id].add(t.event.ref)
    for rel in task.relations:
        if rel.type is RelationType.PRECEDENCE:
            deps[rel.target].add(rel.source)
            before[rel.target].append(rel.source)
    order: list[str] = []
    done: set[str] = set()
    while len(order) < len(doc):
        ready = [tid for tid in doc if tid not in done and deps[tid] <= done]
        if not ready:  # validate_task reports cycles first; kept as a guard
            raise InvalidInput("The task's tasklets wait for each other in a cycle", field="relations")
        nxt = min(ready, key=doc.__getitem__)
        order.append(nxt)
        done.add(nxt)
    return order, before


# --- matching ------------------------------------------------------------------------------------------------------


def _matches(t: Tasklet, e: Event) -> bool:
    ev = t.event
    if e.kind is not ev.type:
        return False
    if ev.type is EventType.TURNING_POINT:
        return ev.extremum is None or e.detail.get("extremum") == ev.extremum.value
    if ev.type is EventType.FORCE_THRESHOLD and ev.threshold_n is not None:
        thr = e.detail.get("threshold_n")
        return thr is None or abs(float(thr) - ev.threshold_n) <= 1e-9
    return True


def _travel(xyz: FloatArray, a: int, b: int) -> float:
    """How far the tip gets from sample ``a`` over samples ``a..b`` (m)."""
    seg = xyz[a : b + 1]
    if seg.shape[0] == 0:
        return 0.0
    return float(np.max(np.linalg.norm(seg - xyz[a], axis=1)))


def _fmt(t: float) -> str:
    return f"{t:.3f} s"


def _describe(t: Tasklet) -> str:
    ev = t.event
    what = ev.type.value
    if ev.type is EventType.TURNING_POINT and ev.extremum is not None:
        what = f"turning_point ({ev.extremum.value})"
    elif ev.type is EventType.SYNCED:
        what = f"synced event of {ev.ref}"
    return f"tasklet {t.id!r} ({t.type.value}, ends at {what})"


def _check_tracks(task: Task, tracks: Sequence[TrackData]) -> dict[str, tuple[FloatArray, FloatArray]]:
    out: dict[str, tuple[FloatArray, FloatArray]] = {}
    for k, tr in enumerate(tracks):
        t = np.asarray(tr.t, dtype=np.float64)
        xyz = np.asarray(tr.xyz, dtype=np.float64)
        if t.ndim != 1 or t.shape[0] < 1:
            raise InvalidInput(f"Expected tracks[{k}].t with shape (N,), got {t.shape}", field=f"tracks[{k}].t")
        if xyz.shape != (t.shape[0], 3):
            raise InvalidInput(
                f"Expected tracks[{k}].xyz with shape ({t.shape[0]}, 3), got {xyz.shape}", field=f"tracks[{k}].xyz"
            )
        if tr.name in out:
            raise InvalidInput(f"Track names must be unique, {tr.name!r} is twice", field=f"tracks[{k}].name")
        out[tr.name] = (t, xyz)
    for j, track in enumerate(task.tracks):
        if track.manipulator not in out:
            raise InvalidInput(f"No samples for track {track.manipulator!r} of the task (tracks[{j}])", field="tracks")
    return out


def decompose(
    task: Task,
    tracks: Sequence[TrackData],
    events: Iterable[Event],
    settings: DecompositionSettings | None = None,
) -> Decomposition:
    """Primitives of a demonstration of ``task`` (thesis 5.7.2), or :class:`DemonstrationRejected`.

    task     : a valid task (else :class:`InvalidInput`)
    tracks   : the samples the events were detected on (``t`` (N,) s and ``xyz`` (N, 3) m are used), one per
               manipulator of the task; others are ignored
    events   : every detected event of the demonstration, all tracks (track = manipulator name)
    settings : :class:`DecompositionSettings`

    The rejection's ``field`` is the tasklet that found no event; ``details`` carry ``tasklet``, ``track`` and
    ``reason``: ``no_event`` (no matching event where the tasklet may end), ``only_earlier_event`` (a matching
    event that no tasklet took lies before where this one may end: tasklets in the wrong order; not said of
    movement clusters, which rests make plentiful) or ``not_synchronized`` (ends that must coincide do not).
    """
    s = settings or DecompositionSettings()
    problems = validate_task(task)
    if problems:
        raise InvalidInput(f"Invalid task: {problems[0].message}", field=problems[0].path or None)
    samples = _check_tracks(task, tracks)
    by_track: dict[str, list[Event]] = {tr.manipulator: [] for tr in task.tracks}
    for e in events:
        if e.track in by_track:
            by_track[e.track].append(e)
    for evs in by_track.values():
        evs.sort(key=lambda e: (e.t, e.index))
    where = task.locate()
    order, before = _order(task)
    found: dict[str, Primitive] = {}

    def reject(t: Tasklet, track: str, reason: str, message: str) -> DemonstrationRejected:
        return DemonstrationRejected(
            f"Demonstration rejected at {_describe(t)} on track {track!r}: {message}",
            field=t.id,
            tasklet=t.id,
            track=track,
            reason=reason,
        )

    for tid in order:
        k, i = where[tid]
        track = task.tracks[k]
        name = track.manipulator
        t = track.tasklets[i]
        prev = found[track.tasklets[i - 1].id] if i > 0 else None
        t_k, xyz_k = samples[name]
        t0, i0 = (prev.t_end, prev.end) if prev is not None else (float(t_k[0]), 0)
        # the scan for t starts after its own track's previous boundary and after every a of a < t
        bound, why = t0, f"the end of {prev.tasklet}" if prev is not None else "the start"
        for src in before[tid]:
            if found[src].t_end > bound:
                bound, why = found[src].t_end, f"the end of {src} ({src} < {tid})"
        match: Event | None = None
        if t.event.type is EventType.SYNCED:
            ref = found[t.event.ref] if t.event.ref is not None else None
            for e in by_track[name]:
                if (
                    ref is not None
                    and e.kind is EventType.SYNCED
                    and e.detail.get("source_track") == ref.track
                    and e.detail.get("source_index") == ref.event.index
                ):
                    match = e
                    break
            if match is None:
                raise reject(
                    t,
                    name,
                    "no_event",
                    f"no synced event copied from the end of {t.event.ref} at "
                    f"{_fmt(ref.t_end) if ref else '?'} (detect the events with the task's sync rules)",
                )
            if not match.t > bound:
                raise reject(
                    t,
                    name,
                    "only_earlier_event",
                    f"its synced event at {_fmt(match.t)} is not after {why} at {_fmt(bound)}",
                )
        else:
            earlier: Event | None = None
            used = {id(p.event) for p in found.values() if p.track == name}
            for e in by_track[name]:
                if not _matches(t, e):
                    continue
                if not e.t > bound:
                    # an unused event of this kind before the bound hints at a wrong order; rests are too
                    # common for a cluster to hint at anything
                    if e.kind is not EventType.MOVEMENT_CLUSTER and id(e) not in used:
                        earlier = e
                    continue
                if e.kind is EventType.MOVEMENT_CLUSTER and _travel(xyz_k, i0, e.index) < s.min_travel:
                    continue  # the rest that began at the previous boundary
                match = e
                break
            if match is None:
                hint = ""
                reason = "no_event"
                if earlier is not None:
                    reason = "only_earlier_event"
                    hint = f"; there is one at {_fmt(earlier.t)}, too early: are tasklets in the wrong order?"
                raise reject(
                    t,
                    name,
                    reason,
                    f"no {t.event.type.value} event after {why} at {_fmt(max(bound, 0.0))}{hint}",
                )
        start_t = prev.t_end if prev is not None else float(t_k[0])
        found[tid] = Primitive(tid, name, t.type, i0, match.index, start_t, match.t, match)

    for tid in order:  # equal ends: a = b, and a synchronized tasklet with its partner
        t = task.tasklet(tid)
        if t.type is TaskletType.SYNCHRONIZED and t.partner is not None:
            _check_equal_end(task, found, t.partner, tid, s, "bound to")
    for rel in task.relations:
        if rel.type is RelationType.SYNCHRONIZATION:
            _check_equal_end(task, found, rel.source, rel.target, s, "=")
    return Decomposition([found[t.id] for track in task.tracks for t in track.tasklets])


def _check_equal_end(
    task: Task, found: Mapping[str, Primitive], a: str, b: str, s: DecompositionSettings, how: str
) -> None:
    pa, pb = found[a], found[b]
    gap = abs(pa.t_end - pb.t_end)
    if gap <= s.sync_tolerance:
        return
    later = pa if pa.t_end > pb.t_end else pb
    t = task.tasklet(later.tasklet)
    raise DemonstrationRejected(
        f"Demonstration rejected at {_describe(t)} on track {later.track!r}: {a} {how} {b} must end together, "
        f"but they end at {_fmt(pa.t_end)} and {_fmt(pb.t_end)}, {gap:.3f} s apart "
        f"(tolerance {s.sync_tolerance:.3f} s)",
        field=later.tasklet,
        tasklet=later.tasklet,
        track=later.track,
        reason="not_synchronized",
    )
