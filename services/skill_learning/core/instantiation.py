"""A learned skill instantiated at a new place: every tasklet's motion, the tracks synchronized (thesis 5.7.4, 5.7.6).

Input: the task, its knowledge base (:func:`~services.skill_learning.core.knowledge.knowledge_base`), the new place
(:class:`Place`) and where each manipulator's tip stands when the skill starts (``starts``; for planning ahead, a
track without a start begins at its first tasklet's learned start moved to the new place). Output: a
:class:`SkillInstance`, each track's motions on one clock, and :meth:`SkillInstance.keyframes`, the tip key-frames
the planner interpolates, checks and executes (non-stop Hermite, ``interpolation: tcb``).

The new place
-------------
The demonstrations were tied where the thread left the tissue (``learned_anchor``, the cell's thread anchor); the
new knot is tied at ``anchor``, turned by ``yaw`` about the tissue normal. The place is the rigid motion
``p -> R (p - learned_anchor) + anchor`` (``R`` the rotation by ``yaw`` about the normal). Choice: a knot is tied on
the tissue, so the place turns about its normal only; a tilted tissue would need a tilted place.

Per tasklet type (5.7.4)
------------------------
Each track keeps a cursor, the tip position where its previous motion ended (its start at first).

* **Linear**: from the cursor to the learned end position (the knowledge base's mean) moved to the new place, in
  the learned mean duration. The learned start is not used: the tip is where the previous motion left it.
* **2-D**: the learned plane (the first demonstration's, onto whose path the mean path is aligned) moved to the new
  place; the fluid primitive (``generalize``, the fluid worker) generates the mean path from the cursor's position
  in the plane, on the demonstrations' mean timing. The cursor's distance from the plane is faded out linearly over
  the path (the primitive lives in the plane; the tip starts where it stands).
* **Force**: the learned displacement (mean end minus mean start), turned to the new place, from the cursor, in the
  learned duration. Open loop: the thesis moves until the measured force reaches the learned force plus 25 %; the
  planner's executor plays planned samples and has no force loop, so the learned displacement stands in for it
  (``source`` says ``force (open loop)``).
* **Synchronized**: the learned mapping (affine or network, fitted on displacements from the common span's first
  point) applied to the partner's generated motion, turned to the new place and its output turned back: ``q_i =
  c + R f(R^T (p_i - p_0))``. Before the span the follower moves on the connecting line from its cursor to ``c``,
  the cursor plus the learned offset from the tasklet's start to the span's start (the demonstrations' mean), and
  waits there for the partner.

``speed`` (0 < speed <= 1) scales every motion's timing by ``1 / speed``: a skill the planner finds too fast for
an arm's limits (its violations give the durations that would do) runs slower, along the same paths.

A tasklet ended by a gripper event (``gripper_closed``, ``gripper_opened``) changes the jaw after its motion, in
:data:`JAW_TIME` at the end position: closing while still moving would grasp short of the thread.

Synchronization (5.7.6: "by waiting")
-------------------------------------
Every motion has its learned duration; the schedule only delays and adds waits:

* on a track, a tasklet starts when the one before it ended (a later start holds the position: a wait);
* ``a < b`` (precedence): ``b`` starts when ``a`` ended;
* ``a = b`` (synchronization): both start together and end together, the shorter one waiting at its end;
* ``a ≠ b`` (exclusion): the one that would start later starts when the other ended;
* a ``synced`` event ends its tasklet with the referenced one's end (the earlier-ending of the two waits);
* a synchronized tasklet's span runs with its partner.

The constraints are relaxed to a fixed point (each pass only moves times later); a task whose relations never
settle is refused (:class:`~shared.errors.InvalidInput`, field ``relations``).

Key-frames
----------
Per track: the start, then per motion its points at times offset by the motion's scheduled start (a motion
whose end is shared runs at its own speed and waits; :class:`Scheduled`). A linear or force motion is two
key-frames; a path (2-D, synchronized span) a key-frame every :data:`PATH_KEYFRAME_SPACING` s at least (at most
:data:`PATH_KEYFRAMES` per motion). A key-frame stops the tip (TCB tension 1: a zero tangent, so a Hermite
segment between two stopping key-frames is a straight line with smooth start and stop) except inside a path
and where one path continues into another without a wait or a jaw phase between them (right.1 into
right.2, one spiral in the demonstration).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.skill_learning.core.features import Affine
from services.skill_learning.core.sync_learning import SyncNetwork
from services.skill_learning.core.tasks import EventType, GripperState, RelationType, Task, TaskletType
from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray

__all__ = [
    "FOLLOW_BLEND",
    "JAW_TIME",
    "PATH_KEYFRAMES",
    "PATH_KEYFRAME_SPACING",
    "Generalize",
    "Motion",
    "Place",
    "Scheduled",
    "SkillInstance",
    "SkillKeyframe",
    "instantiate",
]

#: s to open or close a gripper at a tasklet's end (module docstring).
JAW_TIME = 0.3
#: s over which a synchronized tasklet's follower blends into its mapping (module docstring).
FOLLOW_BLEND = 0.4
#: s between a path's key-frames at most (module docstring).
PATH_KEYFRAME_SPACING = 0.1
#: Key-frames per path motion at most; a longer path gets them farther apart.
PATH_KEYFRAMES = 40
#: Passes of the schedule's relaxation before the relations are declared unsatisfiable.
_MAX_PASSES = 200
_EPS = 1e-9

#: The fluid primitive: (demonstrated times (M,), points (M, 2), start (2,)) -> (times (K,), points (K, 2)).
Generalize = Callable[[FloatArray, FloatArray, FloatArray], tuple[FloatArray, FloatArray]]


def _vec3(value: Any, name: str) -> FloatArray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InvalidInput(f"Expected {name} as 3 finite numbers, got {np.shape(value)}", field=name)
    return v


@dataclass(frozen=True)
class Place:
    """Where the knot is tied (module docstring): ``p -> R (p - learned_anchor) + anchor``."""

    anchor: FloatArray
    learned_anchor: FloatArray
    normal: FloatArray
    yaw: float = 0.0

    @classmethod
    def make(cls, anchor: Any, learned_anchor: Any, normal: Any, yaw: float = 0.0) -> Place:
        n = _vec3(normal, "normal")
        norm = float(np.linalg.norm(n))
        if not norm > 0.0:
            raise InvalidInput("The tissue normal is zero", field="normal")
        if not np.isfinite(yaw):
            raise InvalidInput("yaw must be finite", field="yaw")
        return cls(_vec3(anchor, "anchor"), _vec3(learned_anchor, "learned_anchor"), n / norm, float(yaw))

    @property
    def rotation(self) -> FloatArray:
        """``R``: the rotation by ``yaw`` about the normal (Rodrigues)."""
        k = self.normal
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        R: FloatArray = np.eye(3) + np.sin(self.yaw) * K + (1.0 - np.cos(self.yaw)) * (K @ K)
        return R

    def point(self, p: Any) -> FloatArray:
        out: FloatArray = (np.asarray(p, dtype=np.float64) - self.learned_anchor) @ self.rotation.T + self.anchor
        return out

    def vector(self, v: Any) -> FloatArray:
        out: FloatArray = np.asarray(v, dtype=np.float64) @ self.rotation.T
        return out


@dataclass
class Motion:
    """One tasklet's motion (or a synchronized tasklet's part), times from its own start.

    t : (M,) s, t[0] = 0, increasing;  p : (M, 3) tip positions, frame 0, m
    gripper : the gripper's state after the motion (it changes during the last :data:`JAW_TIME`), or None
    path : whether the points are a path (key-frames along it) or a straight move (its two ends)
    """

    tasklet: str
    track: str
    kind: TaskletType
    t: FloatArray
    p: FloatArray
    source: str
    path: bool
    gripper: GripperState | None = None

    @property
    def duration(self) -> float:
        return float(self.t[-1])


@dataclass
class Scheduled:
    """A motion on the skill's clock, from ``start`` to ``end``.

    A motion that must end later than its own duration (an end shared with another tasklet) runs at its own speed
    and then waits: at its end position, or, when it changes the gripper, before the change, so that the jaw
    moves at the shared end (5.6: the two hands release the knot together).
    """

    motion: Motion
    start: float
    end: float

    @property
    def waits(self) -> float:
        return max(self.end - self.start - self.motion.duration, 0.0)

    def samples(self) -> tuple[FloatArray, FloatArray]:
        """``(times (K,), points (K, 3))`` on the skill's clock, the wait included."""
        m = self.motion
        t = self.start + m.t
        p = m.p
        if self.waits <= _EPS:
            return t, p
        if m.gripper is not None:  # the jaw phase is the last sample pair: shift it to the end
            t = np.concatenate([t[:-1], [t[-2] + self.waits, t[-1] + self.waits]])
            p = np.vstack([p[:-1], p[-2:]])
            return t, p
        return np.append(t, self.end), np.vstack([p, p[-1]])


@dataclass(frozen=True)
class SkillKeyframe:
    """One tip key-frame of a track: ``time`` s, ``position`` (3,) m, ``gripper`` state, ``stop`` (tension 1)."""

    time: float
    position: tuple[float, float, float]
    gripper: GripperState
    stop: bool
    tasklet: str | None


@dataclass
class SkillInstance:
    """The skill at its place: per track (manipulator) its scheduled motions; ``starts`` where each track begins."""

    tracks: dict[str, list[Scheduled]]
    starts: dict[str, FloatArray]
    initial_gripper: dict[str, GripperState]

    @property
    def duration(self) -> float:
        return max((s[-1].end for s in self.tracks.values() if s), default=0.0)

    def tasklet_at(self, track: str, time: float) -> str | None:
        """The tasklet running on ``track`` at ``time`` (at a boundary, the one that ends there), else None."""
        for s in self.tracks.get(track, []):
            if s.start - _EPS <= time < s.end + _EPS:
                return s.motion.tasklet
        return None

    def span(self, tasklet: str) -> tuple[float, float]:
        """When ``tasklet`` runs on the skill's clock (a synchronized tasklet: its approach and its span)."""
        found = [(s.start, s.end) for ss in self.tracks.values() for s in ss if s.motion.tasklet == tasklet]
        if not found:
            raise InvalidInput(f"No tasklet {tasklet!r} in the skill", field="tasklet")
        return min(a for a, _ in found), max(b for _, b in found)

    def keyframes(self) -> dict[str, list[SkillKeyframe]]:
        """Each track's tip key-frames (module docstring), all tracks ending at the skill's end."""
        out: dict[str, list[SkillKeyframe]] = {}
        end = self.duration
        for track, scheduled in self.tracks.items():
            pos = self.starts[track]
            grip = self.initial_gripper[track]
            kfs: list[SkillKeyframe] = [SkillKeyframe(0.0, _tuple(pos), grip, True, None)]
            flows = False  # whether the last motion was a path that ended moving (no wait, no jaw phase)
            for s in scheduled:
                m = s.motion
                if s.start > kfs[-1].time + _EPS:  # a wait: hold where the last motion ended
                    kfs.append(SkillKeyframe(s.start, _tuple(pos), grip, True, m.tasklet))
                    flows = False
                elif flows and m.path:
                    # one path continuing into another: the boundary does not stop the tip
                    last = kfs[-1]
                    kfs[-1] = SkillKeyframe(last.time, last.position, last.gripper, False, last.tasklet)
                times, points = s.samples()
                own = len(m.t) - (1 if m.gripper is not None else 0)  # the motion's samples before its jaw phase
                if m.path:
                    idx = np.concatenate([_path_indices(times[:own]), np.arange(own, len(times))])
                else:
                    idx = np.arange(1, len(times))
                jaw_start = times[-2] if m.gripper is not None else np.inf
                for k in idx:
                    if times[k] <= kfs[-1].time + _EPS:
                        continue
                    g = m.gripper if (m.gripper is not None and times[k] > jaw_start + _EPS) else grip
                    # a path stops at its own last sample: before its jaw phase or wait, the tip stands
                    stop = (not m.path) or k >= own - 1
                    kfs.append(SkillKeyframe(float(times[k]), _tuple(points[k]), g, stop, m.tasklet))
                if m.gripper is not None:
                    grip = m.gripper
                pos = m.p[-1]
                flows = m.path and m.gripper is None and s.waits <= _EPS
            if end > kfs[-1].time + _EPS:
                kfs.append(SkillKeyframe(end, _tuple(pos), grip, True, None))
            out[track] = kfs
        return out


def _tuple(p: FloatArray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


def _path_indices(times: FloatArray) -> np.ndarray:
    """The samples of a path that become key-frames: about every :data:`PATH_KEYFRAME_SPACING` s, both ends."""
    duration = float(times[-1] - times[0])
    count = int(min(PATH_KEYFRAMES, max(2, np.ceil(duration / PATH_KEYFRAME_SPACING) + 1)))
    targets = np.linspace(times[0], times[-1], count)
    idx = np.unique(np.clip(np.searchsorted(times, targets), 0, len(times) - 1))
    return idx


# -- the motions -----------------------------------------------------------------------------------------------


def _entry(kb: Mapping[str, Any], tasklet: str) -> Mapping[str, Any]:
    entry = kb.get("tasklets", {}).get(tasklet)
    if entry is None or not entry.get("count"):
        raise InvalidInput(f"The knowledge base has no demonstration of tasklet {tasklet!r}", field=tasklet)
    return dict(entry)


def _mean(entry: Mapping[str, Any], key: str, tasklet: str) -> Any:
    value = (entry.get("mean") or {}).get(key)
    if value is None:
        raise InvalidInput(f"The knowledge base holds no {key} for tasklet {tasklet!r}", field=tasklet)
    return value


def _learned_start(entry: Mapping[str, Any], tasklet: str) -> FloatArray:
    if entry["type"] == TaskletType.PLANAR.value:
        plane, path = _plane_and_path(entry, tasklet)
        out: FloatArray = plane[0] + path[0, 0] * plane[2] + path[0, 1] * plane[3]
        return out
    return np.asarray(_mean(entry, "start_position", tasklet), dtype=np.float64)


def _plane_and_path(entry: Mapping[str, Any], tasklet: str) -> tuple[tuple[FloatArray, ...], FloatArray]:
    first = entry["instances"][0]["features"]
    plane = first.get("plane")
    path = entry.get("mean_path")
    if plane is None or path is None:
        raise InvalidInput(f"The knowledge base holds no aligned paths for tasklet {tasklet!r}", field=tasklet)
    vecs = tuple(np.asarray(plane[k], dtype=np.float64) for k in ("point", "normal", "u", "v"))
    return vecs, np.asarray(path, dtype=np.float64)


def _mean_times(entry: Mapping[str, Any], n: int) -> FloatArray:
    """The demonstrations' mean timing along the (aligned, equally resampled) paths, from 0."""
    rows = [np.asarray(i["features"]["t"], dtype=np.float64) for i in entry["instances"]]
    rows = [r - r[0] for r in rows if r.shape == (n,)]
    if not rows:
        raise InvalidInput("The knowledge base's paths carry no times", field=str(entry.get("track")))
    t: FloatArray = np.mean(np.stack(rows), axis=0)
    return t


def _active_durations(task: Task, kb: Mapping[str, Any]) -> dict[str, float]:
    """Per tasklet the demonstrations' mean time between its earliest start and its end (module docstring).

    A demonstrated tasklet runs from the event that ended its predecessor on its track to its own event, so its
    span holds the time it waited for other tracks: a tasklet ``b`` with ``a < b`` cannot have started before
    ``a`` ended, and the two of ``a = b`` start together. That waiting is taken out here, as the schedule waits
    again wherever the relations say.
    """
    spans: dict[int, dict[str, tuple[float, float]]] = {}
    for tid, entry in kb.get("tasklets", {}).items():
        for inst in entry.get("instances", []):
            spans.setdefault(int(inst["demonstration_id"]), {})[tid] = (float(inst["t_start"]), float(inst["t_end"]))
    out: dict[str, list[float]] = {}
    for demo in spans.values():
        start = {tid: a for tid, (a, _) in demo.items()}
        for _ in range(len(task.relations) + 1):
            changed = False
            for rel in task.relations:
                if rel.source not in demo or rel.target not in demo:
                    continue
                if rel.type is RelationType.PRECEDENCE:
                    s = max(start[rel.target], demo[rel.source][1])
                    changed |= s > start[rel.target]
                    start[rel.target] = s
                elif rel.type is RelationType.SYNCHRONIZATION:
                    s = max(start[rel.source], start[rel.target])
                    changed |= s > min(start[rel.source], start[rel.target])
                    start[rel.source] = start[rel.target] = s
            if not changed:
                break
        for tid, (_, b) in demo.items():
            out.setdefault(tid, []).append(max(b - min(start[tid], b), 0.0))
    return {tid: float(np.mean(v)) for tid, v in out.items()}


def _gripper_after(event: EventType) -> GripperState | None:
    if event is EventType.GRIPPER_CLOSED:
        return GripperState.CLOSED
    if event is EventType.GRIPPER_OPENED:
        return GripperState.OPEN
    return None


def _with_jaw(t: FloatArray, p: FloatArray, gripper: GripperState | None) -> tuple[FloatArray, FloatArray]:
    if gripper is None:
        return t, p
    return np.append(t, t[-1] + JAW_TIME), np.vstack([p, p[-1]])


def _straight(cursor: FloatArray, end: FloatArray, duration: float) -> tuple[FloatArray, FloatArray]:
    return np.array([0.0, max(duration, _EPS)]), np.vstack([cursor, end])


def _planar(
    entry: Mapping[str, Any], tasklet: str, cursor: FloatArray, place: Place, generalize: Generalize
) -> tuple[FloatArray, FloatArray]:
    (point, normal, u, v), path = _plane_and_path(entry, tasklet)
    o, n, uu, vv = place.point(point), place.vector(normal), place.vector(u), place.vector(v)
    t_demo = _mean_times(entry, len(path))
    rel = cursor - o
    start = np.array([rel @ uu, rel @ vv])
    height = float(rel @ n)
    t, xy = generalize(t_demo, path, start)
    t = np.asarray(t, dtype=np.float64)
    xy = np.asarray(xy, dtype=np.float64)
    if t.ndim != 1 or xy.shape != (len(t), 2) or len(t) < 2 or not np.all(np.diff(t) > 0):
        raise InvalidInput(f"The fluid primitive of {tasklet!r} returned no usable path", field=tasklet)
    fade = 1.0 - (t - t[0]) / (t[-1] - t[0])
    p: FloatArray = o + xy[:, :1] * uu + xy[:, 1:] * vv + (height * fade)[:, None] * n
    p[0] = cursor  # the fluid path starts at the start it was given, up to the solver's rounding
    return t - t[0], p


def _mapping(entry: Mapping[str, Any], tasklet: str) -> tuple[Callable[[FloatArray], FloatArray], str]:
    m = entry.get("mapping")
    if not m:
        raise InvalidInput(
            f"Tasklet {tasklet!r} has no learned mapping: {entry.get('mapping_reason') or 'not fitted'}", field=tasklet
        )
    if m.get("frame") != "displacement_from_span_start":
        raise InvalidInput(f"The mapping of {tasklet!r} is not in displacements from the span's start", field=tasklet)
    if m["kind"] == "network" and m.get("network") is not None:
        net = SyncNetwork.from_json(m["network"])
        return net.apply, "network"
    affine = Affine(np.asarray(m["affine"]["matrix"], dtype=np.float64), float(m["affine"]["rms"]))
    return affine.apply, "affine"


def _connecting_offset(entry: Mapping[str, Any]) -> FloatArray:
    """The demonstrations' mean offset from a synchronized tasklet's start to its span's start, frame 0."""
    rows = []
    for inst in entry["instances"]:
        f = inst["features"]
        if "track_path" in f and "start_position" in f:
            rows.append(np.asarray(f["track_path"][0], dtype=np.float64) - np.asarray(f["start_position"]))
    return np.mean(np.stack(rows), axis=0) if rows else np.zeros(3)


def _connecting_time(entry: Mapping[str, Any]) -> float:
    """The demonstrations' mean time from the tasklet's start to its span's start."""
    rows = []
    for inst in entry["instances"]:
        f = inst["features"]
        tc = f.get("t_common")
        if tc:
            rows.append(float(tc[0]) - float(f["t_start"]))
    return max(float(np.mean(rows)) if rows else 0.0, 0.0)


# -- the schedule ----------------------------------------------------------------------------------------------


@dataclass
class _Item:
    motion: Motion
    start: float = 0.0
    end: float = 0.0


def _schedule(task: Task, items: dict[str, list[_Item]], follows: Mapping[str, str]) -> None:
    """Solve the constraints of the module docstring on ``items`` (per track, in order).

    Starts only move later, pass by pass, and every pass computes the ends afresh from the starts (an end is its
    motion's own end, or the latest of the ends it shares), so a wait is never larger than the relations need.
    """
    by_tasklet: dict[str, list[_Item]] = {}
    for seq in items.values():
        for it in seq:
            by_tasklet.setdefault(it.motion.tasklet, []).append(it)

    def first(tid: str) -> _Item:
        return by_tasklet[tid][0]

    def last(tid: str) -> _Item:
        return by_tasklet[tid][-1]

    same_start: list[tuple[_Item, _Item]] = []
    same_end: list[tuple[_Item, _Item]] = []
    after: list[tuple[_Item, _Item]] = []  # (a, b): b starts when a ended
    exclusive: list[tuple[_Item, _Item, _Item, _Item]] = []
    for seq in items.values():
        after.extend(itertools.pairwise(seq))
    for rel in task.relations:
        if rel.source not in by_tasklet or rel.target not in by_tasklet:
            continue
        src, dst = rel.source, rel.target
        if rel.type is RelationType.PRECEDENCE:
            after.append((last(src), first(dst)))
        elif rel.type is RelationType.SYNCHRONIZATION:
            same_start.append((first(src), first(dst)))
            same_end.append((last(src), last(dst)))
        else:
            exclusive.append((first(src), last(src), first(dst), last(dst)))
    for track in task.tracks:
        for tl in track.tasklets:
            ref = tl.event.ref
            if (
                tl.event.type is EventType.SYNCED
                and ref in by_tasklet
                and tl.id in by_tasklet
                and tl.id not in follows  # a follower's end is its span's, tied to its partner below
            ):
                same_end.append((last(tl.id), last(ref)))
    for span_tid, partner in follows.items():
        same_start.append((last(span_tid), first(partner)))
        same_end.append((last(span_tid), last(partner)))

    every = [it for seq in items.values() for it in seq]
    for _ in range(_MAX_PASSES):
        for it in every:
            it.end = it.start + it.motion.duration
        for _ in range(len(same_end) + 1):  # shared ends: the latest of each group, through chains of pairs
            changed = False
            for a, b in same_end:
                e = max(a.end, b.end)
                if e > a.end + _EPS or e > b.end + _EPS:
                    a.end = b.end = e
                    changed = True
            if not changed:
                break
        moved = False

        def later(it: _Item, t: float) -> None:
            nonlocal moved
            if t > it.start + _EPS:
                it.start = t
                moved = True

        for a, b in after:
            later(b, a.end)
        for a0, a1, b0, b1 in exclusive:
            if a0.start <= b0.start:
                later(b0, a1.end)
            else:
                later(a0, b1.end)
        for a, b in same_start:
            s = max(a.start, b.start)
            later(a, s)
            later(b, s)
        if not moved:
            return
    raise InvalidInput("The task's relations cannot all be met: the schedule does not settle", field="relations")


def _track_order(task: Task) -> list[int]:
    """Track indices so that every synchronized tasklet's partner track comes before it."""
    where = task.locate()
    needs: dict[int, set[int]] = {k: set() for k in range(len(task.tracks))}
    for k, track in enumerate(task.tracks):
        for tl in track.tasklets:
            if tl.type is TaskletType.SYNCHRONIZED and tl.partner in where and where[tl.partner][0] != k:
                needs[k].add(where[tl.partner][0])
    order: list[int] = []
    while len(order) < len(task.tracks):
        ready = [k for k in needs if k not in order and needs[k] <= set(order)]
        if not ready:
            raise InvalidInput("Synchronized tasklets follow each other in a circle", field="tracks")
        order.extend(ready)
    return order


def instantiate(
    task: Task,
    kb: Mapping[str, Any],
    place: Place,
    generalize: Generalize,
    *,
    starts: Mapping[str, Any] | None = None,
    speed: float = 1.0,
) -> SkillInstance:
    """The skill of ``task`` learned in ``kb`` at ``place`` (module docstring).

    starts : manipulator -> tip position (3,) where its track begins; others begin at their first tasklet's
             learned start moved to the place
    speed  : fraction of the demonstrated speed, in (0, 1]
    """
    if not 0.0 < speed <= 1.0:
        raise InvalidInput(f"speed must be in (0, 1], got {speed}", field="speed")
    starts = dict(starts or {})
    unknown = sorted(set(starts) - {t.manipulator for t in task.tracks})
    if unknown:
        raise InvalidInput(f"starts: {unknown[0]!r} is no track of the task", field=f"starts.{unknown[0]}")
    for track in task.tracks:  # every tasklet learned, before any primitive is generated
        for tl in track.tasklets:
            _entry(kb, tl.id)
    items: dict[str, list[_Item]] = {}
    start_of: dict[str, FloatArray] = {}
    follows: dict[str, str] = {}
    motions: dict[str, Motion] = {}
    active = _active_durations(task, kb)
    for k in _track_order(task):
        track = task.tracks[k]
        name = track.manipulator
        if not track.tasklets:
            continue
        if name in starts:
            cursor = _vec3(starts[name], f"starts.{name}")
        else:
            cursor = place.point(_learned_start(_entry(kb, track.tasklets[0].id), track.tasklets[0].id))
        start_of[name] = cursor
        seq: list[_Item] = []
        for tl in track.tasklets:
            entry = _entry(kb, tl.id)
            grip = _gripper_after(tl.event.type)
            if tl.type is TaskletType.LINEAR:
                end = place.point(_mean(entry, "end_position", tl.id))
                t, p = _straight(cursor, end, active.get(tl.id, _mean(entry, "duration", tl.id)))
                source, path = "linear", False
            elif tl.type is TaskletType.FORCE:
                d = np.asarray(_mean(entry, "end_position", tl.id)) - np.asarray(_mean(entry, "start_position", tl.id))
                t, p = _straight(cursor, cursor + place.vector(d), active.get(tl.id, _mean(entry, "duration", tl.id)))
                source, path = "force (open loop)", False
            elif tl.type is TaskletType.PLANAR:
                t, p = _planar(entry, tl.id, cursor, place, generalize)
                source, path = "fluid", True
            else:
                partner = motions.get(tl.partner or "")
                if partner is None:
                    raise InvalidInput(f"Tasklet {tl.id!r}: its partner {tl.partner!r} has no motion", field=tl.id)
                f, kind = _mapping(entry, tl.id)
                c = cursor + place.vector(_connecting_offset(entry))
                ta, pa = _straight(cursor, c, _connecting_time(entry) / speed)
                seq.append(_Item(Motion(tl.id, name, tl.type, ta, pa, "synchronized: approach", False)))
                R = place.rotation
                tp, pp = partner.t, partner.p
                if partner.gripper is not None:  # the partner's jaw phase is no part of the span
                    tp, pp = tp[:-1], pp[:-1]
                # The mapping takes the span at equal time steps (the network's phase input is the row's place
                # in the span): resample, map, and interpolate back onto the partner's own times.
                tu = np.linspace(tp[0], tp[-1], len(tp))
                disp = np.column_stack([np.interp(tu, tp, pp[:, i] - pp[0, i]) for i in range(3)]) @ R  # R^T d
                mu = f(disp) @ R.T
                mu -= mu[0]  # the mapping of a zero displacement is zero up to its fit's offset
                mapped = np.column_stack([np.interp(tp, tu, mu[:, i]) for i in range(3)])
                x = np.clip(tp * speed / FOLLOW_BLEND, 0.0, 1.0)  # in the demonstration's time: same path
                blend = x * x * (3.0 - 2.0 * x)  # smooth step: no jump in velocity at the span's start
                t, p = tp.copy(), c + blend[:, None] * mapped
                follows[tl.id] = partner.tasklet
                source, path = f"synchronized: {kind}", True
            if tl.type is not TaskletType.SYNCHRONIZED:  # a follower's span has its partner's (scaled) times
                t = t / speed
            t, p = _with_jaw(t, p, grip)
            m = Motion(tl.id, name, tl.type, t, p, source, path, grip)
            motions[tl.id] = m
            seq.append(_Item(m))
            cursor = p[-1]
        items[name] = seq
    _schedule(task, items, follows)
    tracks = {
        name: [Scheduled(it.motion, it.start, it.end) for it in seq]
        for name, seq in sorted(items.items(), key=lambda kv: [t.manipulator for t in task.tracks].index(kv[0]))
    }
    initial = {
        t.manipulator: (
            task.initial_condition[t.manipulator].gripper
            if t.manipulator in task.initial_condition
            else GripperState.OPEN
        )
        for t in task.tracks
        if t.manipulator in tracks
    }
    return SkillInstance(tracks=tracks, starts=start_of, initial_gripper=initial)
