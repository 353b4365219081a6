"""Task patterns: the scaffolding a demonstration must fit (thesis 5.5, 5.6, eq. 5.1-5.8).

A task (eq. 5.4, Φ = {φ*, <, =, ≠}) is drawn as tracks on a timeline (thesis
fig. 5.5): one track per manipulator, each an ordered list of tasklets, each
tasklet ending at a delimiting event, and relations between tasklets of
different tracks. The JSON shape is what a timeline editor draws::

    {
      "name": "...", "description": "...",
      "initial_condition": {"right": {"gripper": "closed", "holds": "needle"}, ...},
      "tracks": [
        {"manipulator": "right", "role": "dominant", "pre_programmed": false,
         "tasklets": [
           {"id": "right.1", "type": "2d", "label": "...", "event": {"type": "turning_point", "extremum": "max"}},
           {"id": "left.2", "type": "synchronized", "partner": "right.2",
            "event": {"type": "synced", "ref": "right.2"}}, ...]}, ...],
      "relations": [{"type": "precedence", "source": "left.1", "target": "right.1"}, ...]
    }

Choices where the thesis leaves room (each is tested):

* Ids. Every tasklet carries an explicit ``id``, unique in the task; every
  reference (a synchronized tasklet's ``partner``, a synced event's ``ref``,
  a relation's ``source`` and ``target``) names an id. Ids do not encode the
  position, so inserting a tasklet in the editor breaks no reference. The
  built-in task follows fig. 5.21's numbering in the form ``<manipulator>.<n>``.
* A synced event (thesis 5.7.1, item 4) is the end event of a tasklet on
  another track: ``{"type": "synced", "ref": "<tasklet id>"}``. It may not
  refer to another synced event, because synced events are copies made in a
  second pass from the events the first pass detected.
* A synchronized tasklet (eq. 5.8) is bound by ``partner`` to a 2-D tasklet on
  another track (our reading of eq. 5.8's "not a synchronized motion
  tasklet"; a linear or force partner has no trajectory worth mapping). Its
  points are mapped from the partner's points (thesis 5.7.3, 5.7.4), so the
  two run at the same time: the binding implies the partner's start and end.
* Time (eq. 5.4). The checks reason on the start and end instants of every
  tasklet: a tasklet lasts a positive time; on a track a tasklet starts no
  earlier than its predecessor ended (the thesis inserts waits between
  tasklets, 5.7.2 and 5.7.6, so the order is ``<=``, not ``=``); ``a < b``
  puts the end of a no later than the start of b; ``a = b`` gives both the
  same start and the same end (thesis 5.5); a synced event puts the end of its
  tasklet at the end of the one it refers to. A set of these constraints
  that cannot hold is reported as a precedence cycle and named. An exclusion
  ``a ≠ b`` is reported when the other constraints force a and b to overlap;
  exclusions are checked pair by pair (deciding several at once is a
  disjunctive scheduling problem that a task pattern does not need).
* Gripper states. A gripper_closed event is a change from open to closed, so
  it contradicts a gripper that is closed already, after the initial
  condition or after an earlier event of the same track (and gripper_opened
  likewise); the whole track is walked, not only its first tasklet. An open
  gripper holds nothing.
* A force_threshold event needs its threshold in N, because only a
  pre-programmed tasklet is stopped by a threshold given in the task; a
  learned force tasklet (eq. 5.7) gets its force from the demonstrations
  (thesis 5.6) and ends at the event the user makes, e.g. opening the gripper.
* Roles: at most one dominant track; only an assistant track may be
  pre-programmed (thesis 5.6: the assistant is scaffolding, not learned).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from shared.errors import InvalidInput
from shared.schemas.numbers import JsonFiniteFloat

ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.:-]{0,63}$"
MANIPULATOR_PATTERN = r"^[A-Za-z][A-Za-z0-9_-]{0,63}$"
DEFINITION_FORMAT = "aramis-task/1"


class Role(StrEnum):
    DOMINANT = "dominant"
    SUBORDINATE = "subordinate"
    ASSISTANT = "assistant"


class TaskletType(StrEnum):
    """The four tasklets of thesis 5.5 (eq. 5.5-5.8)."""

    LINEAR = "linear"
    PLANAR = "2d"
    FORCE = "force"
    SYNCHRONIZED = "synchronized"


class EventType(StrEnum):
    """Delimiting events (thesis 5.6, 5.7.1)."""

    MOVEMENT_CLUSTER = "movement_cluster"
    GRIPPER_CLOSED = "gripper_closed"
    GRIPPER_OPENED = "gripper_opened"
    TURNING_POINT = "turning_point"
    FORCE_THRESHOLD = "force_threshold"
    SYNCED = "synced"


class Extremum(StrEnum):
    MAX = "max"
    MIN = "min"


class GripperState(StrEnum):
    OPEN = "open"
    CLOSED = "closed"


class RelationType(StrEnum):
    """Eq. 5.4: precedence ``<``, synchronization ``=``, exclusion ``≠``."""

    PRECEDENCE = "precedence"
    SYNCHRONIZATION = "synchronization"
    EXCLUSION = "exclusion"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ManipulatorCondition(_Model):
    """State of one manipulator when the task starts (thesis 5.6: the closing states are fixed)."""

    gripper: GripperState
    holds: str | None = Field(default=None, max_length=100, description="what a closed gripper holds")


class Event(_Model):
    """The event that ends a tasklet; only the fields of its type may be set."""

    type: EventType
    extremum: Extremum | None = Field(default=None, description="turning_point only")
    threshold_n: JsonFiniteFloat | None = Field(default=None, description="force_threshold only, N")
    ref: str | None = Field(default=None, description="synced only: id of the tasklet whose end event this is")


class Tasklet(_Model):
    id: str = Field(pattern=ID_PATTERN)
    type: TaskletType
    label: str = Field(default="", max_length=200)
    event: Event
    partner: str | None = Field(default=None, description="synchronized only: id of a 2-D tasklet on another track")


class Track(_Model):
    manipulator: str = Field(pattern=MANIPULATOR_PATTERN)
    role: Role
    pre_programmed: bool = Field(default=False, description="assistant only: executed, not learned")
    tasklets: list[Tasklet] = Field(default_factory=list)


class Relation(_Model):
    """``source < target``, ``source = target`` or ``source ≠ target`` (eq. 5.4)."""

    type: RelationType
    source: str
    target: str


class Task(_Model):
    name: str = Field(min_length=1, max_length=200)
    description: str = Field(default="", max_length=20_000)
    initial_condition: dict[str, ManipulatorCondition] = Field(default_factory=dict)
    tracks: list[Track] = Field(default_factory=list)
    relations: list[Relation] = Field(default_factory=list)

    def locate(self) -> dict[str, tuple[int, int]]:
        """Tasklet id → (track index, tasklet index); the first occurrence of a duplicated id."""
        where: dict[str, tuple[int, int]] = {}
        for k, track in enumerate(self.tracks):
            for i, t in enumerate(track.tasklets):
                where.setdefault(t.id, (k, i))
        return where

    def tasklet(self, tasklet_id: str) -> Tasklet:
        k, i = self.locate()[tasklet_id]
        return self.tracks[k].tasklets[i]

    def definition(self) -> dict[str, Any]:
        """What the store keeps beside the name and description."""
        body = self.model_dump(mode="json", include={"initial_condition", "tracks", "relations"})
        body["format"] = DEFINITION_FORMAT
        return body

    @classmethod
    def from_stored(cls, *, name: str, description: str, definition: Mapping[str, Any]) -> Task:
        body = {k: v for k, v in definition.items() if k != "format"}
        return cls.model_validate({"name": name, "description": description, **body})


class Problem(_Model):
    """One thing wrong with a task: where (``tracks[1].tasklets[2].event.ref``), what, and a stable code."""

    path: str
    message: str
    code: str
    tasklets: list[str] = Field(default_factory=list, description="ids involved, for highlighting")


def format_path(loc: Iterable[int | str]) -> str:
    """``("tracks", 1, "event")`` → ``"tracks[1].event"``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def problems_from_validation_error(exc: ValidationError) -> list[Problem]:
    """Pydantic's structural errors in the same shape as :func:`validate_task`'s problems."""
    problems = []
    for err in exc.errors(include_url=False):
        path = format_path(p for p in err["loc"] if isinstance(p, (int, str)))
        where = path or "the task"
        problems.append(Problem(path=path, message=f"{where}: {err['msg']}", code="schema"))
    return problems


def parse_task(data: Any, *, manipulators: Collection[str] | None = None) -> tuple[Task | None, list[Problem]]:
    """Parse and validate JSON data: (the task, []) or (the task or None, every problem)."""
    try:
        task = Task.model_validate(data)
    except ValidationError as exc:
        return None, problems_from_validation_error(exc)
    return task, validate_task(task, manipulators=manipulators)


def require_valid(data: Any, *, manipulators: Collection[str] | None = None) -> Task:
    """The task in ``data``, or :class:`InvalidInput` naming the first problem with every one in ``problems``."""
    task, problems = parse_task(data, manipulators=manipulators)
    if problems or task is None:
        first = problems[0]
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise InvalidInput(
            f"Invalid task: {first.message}{more}",
            field=first.path or None,
            problems=[p.model_dump() for p in problems],
        )
    return task


_Add = Callable[[Problem], None]


# -- validation ---------------------------------------------------------------------------------------------------


def validate_task(task: Task, *, manipulators: Collection[str] | None = None) -> list[Problem]:
    """Every problem of ``task``, in the order of the document; ``[]`` for a valid task.

    ``manipulators``: where given, the manipulators the cell has; a track for
    any other is reported.
    """
    problems: list[Problem] = []
    add = problems.append
    where = _check_ids(task, add)
    _check_tracks(task, add, manipulators)
    _check_initial_condition(task, add)
    for k, track in enumerate(task.tracks):
        for i, t in enumerate(track.tasklets):
            _check_tasklet(task, where, k, i, t, add)
    for r, rel in enumerate(task.relations):
        _check_relation(task, where, r, rel, add)
    _check_grippers(task, add)
    _check_time(task, where, add)
    return problems


def _check_ids(task: Task, add: _Add) -> dict[str, tuple[int, int]]:
    where: dict[str, tuple[int, int]] = {}
    for k, track in enumerate(task.tracks):
        for i, t in enumerate(track.tasklets):
            if t.id in where:
                k0, i0 = where[t.id]
                add(
                    Problem(
                        path=f"tracks[{k}].tasklets[{i}].id",
                        message=f"tasklet id {t.id!r} is used already by tracks[{k0}].tasklets[{i0}]",
                        code="duplicate_id",
                        tasklets=[t.id],
                    )
                )
            else:
                where[t.id] = (k, i)
    return where


def _check_tracks(task: Task, add: _Add, manipulators: Collection[str] | None) -> None:
    if not task.tracks:
        add(Problem(path="tracks", message="a task needs at least one track", code="no_tracks"))
    seen: dict[str, int] = {}
    dominant: int | None = None
    for k, track in enumerate(task.tracks):
        m = track.manipulator
        if m in seen:
            add(
                Problem(
                    path=f"tracks[{k}].manipulator",
                    message=f"manipulator {m!r} has a track already (tracks[{seen[m]}]); one track per manipulator",
                    code="duplicate_manipulator",
                )
            )
        else:
            seen[m] = k
        if manipulators is not None and m not in manipulators:
            known = ", ".join(sorted(manipulators)) or "none"
            add(
                Problem(
                    path=f"tracks[{k}].manipulator",
                    message=f"unknown manipulator {m!r} (known: {known})",
                    code="unknown_manipulator",
                )
            )
        if track.role is Role.DOMINANT:
            if dominant is not None:
                add(
                    Problem(
                        path=f"tracks[{k}].role",
                        message=f"tracks[{dominant}] is the dominant track already; a task has at most one",
                        code="role",
                    )
                )
            else:
                dominant = k
        if track.pre_programmed and track.role is not Role.ASSISTANT:
            add(
                Problem(
                    path=f"tracks[{k}].pre_programmed",
                    message=f"only an assistant track may be pre-programmed; track {m!r} is {track.role.value}",
                    code="pre_programmed",
                )
            )
        if not track.tasklets:
            add(Problem(path=f"tracks[{k}].tasklets", message=f"track {m!r} has no tasklets", code="empty_track"))


def _check_initial_condition(task: Task, add: _Add) -> None:
    on_track = {t.manipulator for t in task.tracks}
    for m, cond in task.initial_condition.items():
        if m not in on_track:
            add(
                Problem(
                    path=f"initial_condition.{m}",
                    message=f"initial condition for unknown manipulator {m!r}: no track has it",
                    code="unknown_manipulator",
                )
            )
        if cond.gripper is GripperState.OPEN and cond.holds:
            add(
                Problem(
                    path=f"initial_condition.{m}.holds",
                    message=f"the gripper of {m!r} is open, so it cannot hold {cond.holds!r}",
                    code="initial_condition",
                )
            )
    for k, track in enumerate(task.tracks):
        if track.manipulator not in task.initial_condition:
            add(
                Problem(
                    path="initial_condition",
                    message=f"no initial condition for manipulator {track.manipulator!r} (tracks[{k}])",
                    code="initial_condition",
                )
            )


def _check_tasklet(task: Task, where: Mapping[str, tuple[int, int]], k: int, i: int, t: Tasklet, add: _Add) -> None:
    base = f"tracks[{k}].tasklets[{i}]"
    if t.type is TaskletType.SYNCHRONIZED:
        if t.partner is None:
            add(
                Problem(
                    path=f"{base}.partner",
                    message=f"synchronized tasklet {t.id!r} has no partner: bind it to a 2-D tasklet on another track",
                    code="partner_missing",
                    tasklets=[t.id],
                )
            )
        elif t.partner not in where:
            add(
                Problem(
                    path=f"{base}.partner",
                    message=f"synchronized tasklet {t.id!r} is bound to {t.partner!r}, which is no tasklet of the task",
                    code="partner_unknown",
                    tasklets=[t.id],
                )
            )
        else:
            pk, pi = where[t.partner]
            partner = task.tracks[pk].tasklets[pi]
            if pk == k:
                add(
                    Problem(
                        path=f"{base}.partner",
                        message=f"synchronized tasklet {t.id!r} is bound to {t.partner!r} on its own track; "
                        "the partner must be on another track",
                        code="partner_same_track",
                        tasklets=[t.id, t.partner],
                    )
                )
            if partner.type is not TaskletType.PLANAR:
                add(
                    Problem(
                        path=f"{base}.partner",
                        message=f"synchronized tasklet {t.id!r} is bound to {t.partner!r}, a {partner.type.value} "
                        "tasklet; the partner must be a 2d tasklet",
                        code="partner_not_2d",
                        tasklets=[t.id, t.partner],
                    )
                )
    elif t.partner is not None:
        add(
            Problem(
                path=f"{base}.partner",
                message=f"tasklet {t.id!r} is {t.type.value}; only a synchronized tasklet has a partner",
                code="partner_not_synchronized",
                tasklets=[t.id],
            )
        )
    _check_event(task, where, k, base, t, add)


def _check_event(task: Task, where: Mapping[str, tuple[int, int]], k: int, base: str, t: Tasklet, add: _Add) -> None:
    ev = t.event
    path = f"{base}.event"
    allowed = {
        EventType.TURNING_POINT: "extremum",
        EventType.FORCE_THRESHOLD: "threshold_n",
        EventType.SYNCED: "ref",
    }
    for field in ("extremum", "threshold_n", "ref"):
        if getattr(ev, field) is not None and allowed.get(ev.type) != field:
            add(
                Problem(
                    path=f"{path}.{field}",
                    message=f"{field} does not apply to a {ev.type.value} event (tasklet {t.id!r})",
                    code="event_field",
                    tasklets=[t.id],
                )
            )
    if ev.type is EventType.TURNING_POINT and ev.extremum is None:
        add(
            Problem(
                path=f"{path}.extremum",
                message=f"turning_point event of {t.id!r} needs an extremum: max or min",
                code="extremum_missing",
                tasklets=[t.id],
            )
        )
    if ev.type is EventType.FORCE_THRESHOLD:
        if ev.threshold_n is None:
            add(
                Problem(
                    path=f"{path}.threshold_n",
                    message=f"force_threshold event of {t.id!r} needs threshold_n, the force in N",
                    code="threshold_missing",
                    tasklets=[t.id],
                )
            )
        elif not (math.isfinite(ev.threshold_n) and ev.threshold_n > 0):
            add(
                Problem(
                    path=f"{path}.threshold_n",
                    message=f"threshold_n of {t.id!r} must be a force above 0 N, got {ev.threshold_n}",
                    code="threshold_invalid",
                    tasklets=[t.id],
                )
            )
    if ev.type is EventType.SYNCED:
        ref = ev.ref
        if ref is None:
            add(
                Problem(
                    path=f"{path}.ref",
                    message=f"synced event of {t.id!r} refers to nothing: name the tasklet of another track it follows",
                    code="event_ref_missing",
                    tasklets=[t.id],
                )
            )
        elif ref not in where:
            add(
                Problem(
                    path=f"{path}.ref",
                    message=f"synced event of {t.id!r} refers to {ref!r}, which is no tasklet of the task",
                    code="event_ref_unknown",
                    tasklets=[t.id],
                )
            )
        else:
            rk, ri = where[ref]
            target = task.tracks[rk].tasklets[ri]
            if rk == k:
                add(
                    Problem(
                        path=f"{path}.ref",
                        message=f"synced event of {t.id!r} refers to {ref!r} on its own track; "
                        "a synced event is an event of another track",
                        code="event_ref_same_track",
                        tasklets=[t.id, ref],
                    )
                )
            if target.event.type is EventType.SYNCED:
                add(
                    Problem(
                        path=f"{path}.ref",
                        message=f"synced event of {t.id!r} refers to {ref!r}, whose event is a synced event itself; "
                        "refer to the tasklet with the original event",
                        code="event_ref_synced",
                        tasklets=[t.id, ref],
                    )
                )


def _check_relation(task: Task, where: Mapping[str, tuple[int, int]], r: int, rel: Relation, add: _Add) -> None:
    base = f"relations[{r}]"
    known = True
    for side in ("source", "target"):
        ref = getattr(rel, side)
        if ref not in where:
            known = False
            add(
                Problem(
                    path=f"{base}.{side}",
                    message=f"{rel.type.value} relation refers to {ref!r}, which is no tasklet of the task",
                    code="relation_unknown",
                    tasklets=[ref],
                )
            )
    if known and where[rel.source][0] == where[rel.target][0]:
        m = task.tracks[where[rel.source][0]].manipulator
        add(
            Problem(
                path=base,
                message=f"{rel.type.value} relation between {rel.source!r} and {rel.target!r}, both on track {m!r}; "
                "relations join tasklets of different tracks (the order on a track is implicit)",
                code="relation_same_track",
                tasklets=[rel.source, rel.target],
            )
        )


def _check_grippers(task: Task, add: _Add) -> None:
    for k, track in enumerate(task.tracks):
        cond = task.initial_condition.get(track.manipulator)
        if cond is None:
            continue  # reported by _check_initial_condition
        state = cond.gripper
        since = "by the initial condition"
        for i, t in enumerate(track.tasklets):
            ev = t.event.type
            if ev not in (EventType.GRIPPER_CLOSED, EventType.GRIPPER_OPENED):
                continue
            after = GripperState.CLOSED if ev is EventType.GRIPPER_CLOSED else GripperState.OPEN
            if state is after:
                add(
                    Problem(
                        path=f"tracks[{k}].tasklets[{i}].event.type",
                        message=f"tasklet {t.id!r} ends with {ev.value}, but the gripper of {track.manipulator!r} "
                        f"is {state.value} already {since}",
                        code="gripper_contradiction",
                        tasklets=[t.id],
                    )
                )
            state = after
            since = f"after {t.id!r}"


# -- time: start and end instants of every tasklet ----------------------------------------------------------------


@dataclass(frozen=True)
class _Edge:
    """``u <= v`` (``u < v`` where strict) between instants, with why and where it comes from."""

    u: int
    v: int
    strict: bool
    why: str
    path: str
    kind: str  # duration, track, partner, synced, precedence, synchronization
    tasklet: str | None = None  # set on a tasklet's own start < end


class _TimeGraph:
    def __init__(self, task: Task, where: Mapping[str, tuple[int, int]]) -> None:
        self.ids = list(where)
        self.node = {tid: 2 * n for n, tid in enumerate(self.ids)}  # start = 2n, end = 2n + 1
        self.out: list[list[_Edge]] = [[] for _ in range(2 * len(self.ids))]

        def start(tid: str) -> int:
            return self.node[tid]

        def end(tid: str) -> int:
            return self.node[tid] + 1

        def equal(a: int, b: int, why: str, path: str, kind: str) -> None:
            self._add(_Edge(a, b, False, why, path, kind))
            self._add(_Edge(b, a, False, why, path, kind))

        def other_track(ref: str, k: int) -> bool:
            return ref in where and where[ref][0] != k

        for k, track in enumerate(task.tracks):
            prev: str | None = None
            for i, t in enumerate(track.tasklets):
                if where.get(t.id) != (k, i):
                    continue  # a duplicate id; reported elsewhere
                self._add(
                    _Edge(start(t.id), end(t.id), True, f"{t.id} runs", f"tracks[{k}].tasklets[{i}]", "duration", t.id)
                )
                if prev is not None:
                    self._add(
                        _Edge(
                            end(prev),
                            start(t.id),
                            False,
                            f"{prev} then {t.id} on track {track.manipulator}",
                            f"tracks[{k}].tasklets[{i}]",
                            "track",
                        )
                    )
                prev = t.id
                # Only a valid binding constrains time; a broken one is reported already and would add noise.
                if (
                    t.type is TaskletType.SYNCHRONIZED
                    and t.partner is not None
                    and other_track(t.partner, k)
                    and task.tasklet(t.partner).type is TaskletType.PLANAR
                ):
                    path = f"tracks[{k}].tasklets[{i}].partner"
                    why = f"{t.id} runs with its partner {t.partner}"
                    equal(start(t.id), start(t.partner), why, path, "partner")
                    equal(end(t.id), end(t.partner), why, path, "partner")
                if t.event.type is EventType.SYNCED and t.event.ref is not None and other_track(t.event.ref, k):
                    equal(
                        end(t.id),
                        end(t.event.ref),
                        f"{t.id} ends with {t.event.ref}",
                        f"tracks[{k}].tasklets[{i}].event.ref",
                        "synced",
                    )
        for r, rel in enumerate(task.relations):
            if rel.source not in where or rel.target not in where or where[rel.source][0] == where[rel.target][0]:
                continue
            path = f"relations[{r}]"
            if rel.type is RelationType.PRECEDENCE:
                self._add(
                    _Edge(end(rel.source), start(rel.target), False, f"{rel.source} < {rel.target}", path, "precedence")
                )
            elif rel.type is RelationType.SYNCHRONIZATION:
                why = f"{rel.source} = {rel.target}"
                equal(start(rel.source), start(rel.target), why, path, "synchronization")
                equal(end(rel.source), end(rel.target), why, path, "synchronization")

    def _add(self, e: _Edge) -> None:
        self.out[e.u].append(e)

    def path(self, src: int, dst: int, *, strict: bool) -> list[_Edge] | None:
        """Shortest chain of edges from ``src`` to ``dst`` (with at least one strict edge if ``strict``), or None."""
        # Breadth-first over (instant, seen a strict edge yet).
        need_strict = strict
        parent: dict[tuple[int, bool], tuple[tuple[int, bool], _Edge] | None] = {(src, False): None}
        queue = deque([(src, False)])
        while queue:
            state = queue.popleft()
            node, seen_strict = state
            if node == dst and (seen_strict or not need_strict):
                chain: list[_Edge] = []
                cur: tuple[int, bool] = state
                while (link := parent[cur]) is not None:
                    cur, edge = link
                    chain.append(edge)
                return chain[::-1]
            for e in self.out[node]:
                nxt = (e.v, seen_strict or e.strict)
                if nxt not in parent:
                    parent[nxt] = (state, e)
                    queue.append(nxt)
        return None

    def sccs(self) -> list[int]:
        """Strongly connected component of every instant (Kosaraju, iterative)."""
        n = len(self.out)
        order: list[int] = []
        seen = [False] * n
        for s in range(n):
            if seen[s]:
                continue
            seen[s] = True
            stack = [(s, 0)]
            while stack:
                v, j = stack.pop()
                if j < len(self.out[v]):
                    stack.append((v, j + 1))
                    w = self.out[v][j].v
                    if not seen[w]:
                        seen[w] = True
                        stack.append((w, 0))
                else:
                    order.append(v)
        rev: list[list[int]] = [[] for _ in range(n)]
        for edges in self.out:
            for e in edges:
                rev[e.v].append(e.u)
        comp = [-1] * n
        c = 0
        for s in reversed(order):
            if comp[s] != -1:
                continue
            comp[s] = c
            todo = [s]
            while todo:
                v = todo.pop()
                for w in rev[v]:
                    if comp[w] == -1:
                        comp[w] = c
                        todo.append(w)
            c += 1
        return comp


def _check_time(task: Task, where: Mapping[str, tuple[int, int]], add: _Add) -> None:
    g = _TimeGraph(task, where)
    comp = g.sccs()
    reported: set[int] = set()
    for tid in g.ids:
        s, e = g.node[tid], g.node[tid] + 1
        if comp[s] != comp[e] or comp[s] in reported:
            continue
        reported.add(comp[s])
        chain = g.path(e, s, strict=False)
        if chain is None:  # cannot happen: e and s are in one component
            continue
        # The cycle: tid runs, then the chain back to its start.
        cycle = [tid, *[x.tasklet for x in chain if x.tasklet is not None], tid]
        causes = [x for x in chain if x.kind != "duration"]
        # Point at what the user most likely got wrong: a precedence arrow, a synchronization, a reference, the order.
        rank = {"precedence": 0, "synchronization": 1, "synced": 2, "partner": 2, "track": 3}
        blame = min(causes, key=lambda x: rank[x.kind]) if causes else chain[0]
        add(
            Problem(
                path=blame.path,
                message="precedence cycle: "
                + " → ".join(cycle)
                + " ("
                + "; ".join(f"{x.why} [{x.path}]" for x in causes)
                + ")",
                code="precedence_cycle",
                tasklets=list(dict.fromkeys(cycle)),
            )
        )
    if reported:
        return  # an infeasible order makes every exclusion check meaningless
    for r, rel in enumerate(task.relations):
        if rel.type is not RelationType.EXCLUSION:
            continue
        if rel.source not in where or rel.target not in where or where[rel.source][0] == where[rel.target][0]:
            continue
        a, b = rel.source, rel.target
        b_first_blocked = g.path(g.node[b], g.node[a] + 1, strict=True)  # forced: start(b) < end(a)
        a_first_blocked = g.path(g.node[a], g.node[b] + 1, strict=True)  # forced: start(a) < end(b)
        if b_first_blocked is not None and a_first_blocked is not None:
            add(
                Problem(
                    path=f"relations[{r}]",
                    message=f"exclusion {a} ≠ {b} cannot hold: the other constraints make them overlap "
                    f"(each starts before the other ends)",
                    code="exclusion_conflict",
                    tasklets=[a, b],
                )
            )
