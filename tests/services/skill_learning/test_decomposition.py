"""Decomposition into primitives (thesis 5.7.2): hand-made event streams, then generated demonstrations."""

from __future__ import annotations

import dataclasses
import itertools
from functools import cache

import numpy as np
import pytest

from services.skill_learning.core.builtin_tasks import knot_tying_task
from services.skill_learning.core.decomposition import (
    Decomposition,
    DecompositionSettings,
    decompose,
    force_thresholds_from_task,
)
from services.skill_learning.core.demonstration import Demonstration, Variant, knot_tying_demonstration
from services.skill_learning.core.events import Event, TrackData, detect_events, sync_rules_from_task
from services.skill_learning.core.tasks import Event as TaskEvent
from services.skill_learning.core.tasks import (
    EventType,
    GripperState,
    ManipulatorCondition,
    RelationType,
    Role,
    Task,
    Tasklet,
    TaskletType,
    Track,
)
from shared.errors import DemonstrationRejected, InvalidInput

DT = 0.003
TOL = 0.05  # s, the tolerance for boundaries
SEEDS = [0, 1, 2]


# --- hand-made streams ---------------------------------------------------------------------------------------------


def one_track_task() -> Task:
    def tl(tid: str, kind: TaskletType, ev: EventType) -> Tasklet:
        return Tasklet(id=tid, type=kind, event=TaskEvent(type=ev))

    track = Track(
        manipulator="a",
        role=Role.DOMINANT,
        tasklets=[
            tl("a.1", TaskletType.LINEAR, EventType.MOVEMENT_CLUSTER),
            tl("a.2", TaskletType.LINEAR, EventType.GRIPPER_CLOSED),
            tl("a.3", TaskletType.LINEAR, EventType.MOVEMENT_CLUSTER),
        ],
    )
    return Task(name="t", initial_condition={"a": ManipulatorCondition(gripper=GripperState.OPEN)}, tracks=[track])


def ramp_track(n: int = 2000) -> TrackData:
    """The tip moves along x at 10 mm/s all the time, so the travel rule never excludes a cluster."""
    t = np.arange(n) * DT
    return TrackData("a", t, np.column_stack([0.01 * t, np.zeros(n), np.zeros(n)]))


def ev(kind: EventType, i: int, **detail: object) -> Event:
    return Event(kind, i * DT, i, "a", dict(detail))


def test_each_tasklet_takes_the_first_matching_event_after_the_previous_one() -> None:
    # thesis 5.7.2: "All other events occurring before this movement cluster will be skipped"
    events = [
        ev(EventType.GRIPPER_CLOSED, 50),  # before the first cluster: skipped
        ev(EventType.MOVEMENT_CLUSTER, 300),
        ev(EventType.MOVEMENT_CLUSTER, 400),  # a.2 waits for a close: skipped
        ev(EventType.GRIPPER_CLOSED, 700),
        ev(EventType.GRIPPER_CLOSED, 800),
        ev(EventType.MOVEMENT_CLUSTER, 1200),
        ev(EventType.MOVEMENT_CLUSTER, 1500),  # after the last tasklet: left over
    ]
    d = decompose(one_track_task(), [ramp_track()], events)
    assert [(p.tasklet, p.start, p.end) for p in d.primitives] == [
        ("a.1", 0, 300),
        ("a.2", 300, 700),
        ("a.3", 700, 1200),
    ]
    assert d["a.2"].t_start == pytest.approx(300 * DT) and d["a.2"].t_end == pytest.approx(700 * DT)
    assert d["a.3"].event.index == 1200
    assert d.boundaries() == {"a.1": 300 * DT, "a.2": 700 * DT, "a.3": 1200 * DT}


def test_a_tasklet_without_its_event_rejects_the_demonstration_and_names_it() -> None:
    events = [ev(EventType.MOVEMENT_CLUSTER, 300), ev(EventType.MOVEMENT_CLUSTER, 1200)]
    with pytest.raises(DemonstrationRejected) as err:
        decompose(one_track_task(), [ramp_track()], events)
    assert err.value.field == "a.2"
    assert err.value.details["reason"] == "no_event"
    assert "gripper_closed" in err.value.message and "a.2" in err.value.message
    # the close comes before the first cluster only: the order is wrong, and the message says so
    events = [ev(EventType.GRIPPER_CLOSED, 100), *events]
    with pytest.raises(DemonstrationRejected) as err:
        decompose(one_track_task(), [ramp_track()], events)
    assert err.value.field == "a.2"
    assert err.value.details["reason"] == "only_earlier_event"
    assert "wrong order" in err.value.message


def test_a_cluster_at_the_start_is_the_initial_rest_not_a_tasklet() -> None:
    events = [
        ev(EventType.MOVEMENT_CLUSTER, 0),
        ev(EventType.MOVEMENT_CLUSTER, 300),
        ev(EventType.GRIPPER_CLOSED, 700),
        ev(EventType.MOVEMENT_CLUSTER, 1200),
    ]
    d = decompose(one_track_task(), [ramp_track()], events)
    assert d["a.1"].end == 300


def test_a_rest_that_begins_just_after_the_boundary_is_skipped() -> None:
    # the tip stops at sample 700 (the close) and rests; the detector's cluster begins 60 ms later
    n = 2000
    t = np.arange(n) * DT
    x = np.minimum(t, 700 * DT) * 0.01 + np.maximum(t - 1000 * DT, 0.0) * 0.02
    track = TrackData("a", t, np.column_stack([x, np.zeros(n), np.zeros(n)]))
    events = [
        ev(EventType.MOVEMENT_CLUSTER, 300),
        ev(EventType.GRIPPER_CLOSED, 700),
        ev(EventType.MOVEMENT_CLUSTER, 720),  # the rest
        ev(EventType.MOVEMENT_CLUSTER, 1400),  # after moving on: 8 mm
    ]
    assert decompose(one_track_task(), [track], events)["a.3"].end == 1400
    d0 = decompose(one_track_task(), [track], events, DecompositionSettings(min_travel=0.0))
    assert d0["a.3"].end == 720


def test_bad_input_names_the_field() -> None:
    task = one_track_task()
    with pytest.raises(InvalidInput) as err:
        decompose(task, [TrackData("b", np.zeros(3), np.zeros((3, 3)))], [])
    assert err.value.field == "tracks"
    with pytest.raises(InvalidInput) as err:
        decompose(task, [TrackData("a", np.arange(3.0), np.zeros((3, 2)))], [])
    assert err.value.field == "tracks[0].xyz"
    broken = task.model_copy(update={"initial_condition": {}})
    with pytest.raises(InvalidInput):
        decompose(broken, [ramp_track()], [])
    with pytest.raises(InvalidInput) as err:
        DecompositionSettings(sync_tolerance=-1.0)
    assert err.value.field == "sync_tolerance"


# --- generated knot-tying demonstrations ---------------------------------------------------------------------------


@cache
def demo_and_events(seed: int, variant: Variant = Variant.VALID) -> tuple[Demonstration, list[TrackData], list[Event]]:
    task = knot_tying_task()
    thr = force_thresholds_from_task(task)
    demo = knot_tying_demonstration(seed, variant=variant)
    tracks = demo.track_data(thr)
    return demo, tracks, detect_events(tracks, sync=sync_rules_from_task(task))


def boundary_errors(demo: Demonstration, d: Decomposition) -> dict[str, float]:
    return {x.id: abs(d[x.id].t_end - x.t_end) for x in demo.truth.tasklets}


def test_the_knot_task_asks_for_the_assistants_strain_threshold() -> None:
    assert force_thresholds_from_task(knot_tying_task()) == {"assistant": 1.0}


@pytest.mark.parametrize("seed", SEEDS)
def test_every_tasklet_boundary_of_a_demonstration_is_within_50_ms(seed: int) -> None:
    demo, tracks, events = demo_and_events(seed)
    task = knot_tying_task()
    d = decompose(task, tracks, events)
    assert [p.tasklet for p in d.primitives] == [t.id for tr in task.tracks for t in tr.tasklets]
    errors = boundary_errors(demo, d)
    assert len(errors) == 15
    assert max(errors.values()) <= TOL, errors
    for tr in task.tracks:
        prims = d.of_track(tr.manipulator)
        t = demo.tracks[tr.manipulator].t
        assert prims[0].start == 0 and prims[0].t_start == t[0]
        for a, b in itertools.pairwise(prims):
            assert b.start == a.end and b.t_start == a.t_end  # eq. 5.13: disjoint, and nothing is lost
        for p in prims:
            assert p.start < p.end and t[p.end] == p.t_end and t[p.start] == p.t_start
    # the synced ends are the ends they copy
    assert d["left.2"].t_end == d["right.2"].t_end
    assert d["right.3"].t_end == d["left.4"].t_end


def test_rests_alone_keep_waits_out_of_the_primitives() -> None:
    # Without the precedence relations only the rest rules stand between the assistant's rest after the strain
    # (it begins ~0.1 s after assistant.1 ends) and assistant.2.
    demo, tracks, events = demo_and_events(0)
    task = knot_tying_task()
    bare = task.model_copy(update={"relations": [r for r in task.relations if r.type is not RelationType.PRECEDENCE]})
    assert max(boundary_errors(demo, decompose(bare, tracks, events)).values()) <= TOL
    careless = decompose(bare, tracks, events, DecompositionSettings(min_travel=0.0))
    assert boundary_errors(demo, careless)["assistant.2"] > 1.0


@pytest.mark.parametrize("variant", [Variant.MISSING_GRIPPER_CLOSE, Variant.WRONG_ORDER])
def test_an_invalid_demonstration_is_rejected_at_its_defect(variant: Variant) -> None:
    demo, tracks, events = demo_and_events(1, variant)
    with pytest.raises(DemonstrationRejected) as err:
        decompose(knot_tying_task(), tracks, events)
    assert demo.truth.defect_tasklet == "left.4"
    assert err.value.field == "left.4"
    assert err.value.details["track"] == "left"
    expected = "no_event" if variant is Variant.MISSING_GRIPPER_CLOSE else "only_earlier_event"
    assert err.value.details["reason"] == expected


def test_a_winding_that_is_not_planar_still_decomposes() -> None:
    # Its events are all there; the planefit of feature extraction (5.7.3) is what rejects it.
    demo, tracks, events = demo_and_events(2, Variant.NOT_PLANAR)
    d = decompose(knot_tying_task(), tracks, events)
    assert demo.truth.defect_tasklet == "right.2"
    assert max(boundary_errors(demo, d).values()) <= TOL


def test_synced_ends_need_the_synced_events() -> None:
    _demo, tracks, events = demo_and_events(0)
    first_pass = [e for e in events if e.kind is not EventType.SYNCED]
    with pytest.raises(DemonstrationRejected) as err:
        decompose(knot_tying_task(), tracks, first_pass)
    assert err.value.field == "left.2" and "sync" in err.value.message


def test_tasklets_that_must_end_together_and_do_not_are_rejected() -> None:
    # right.4 = left.5: move the left hand's opening 0.3 s later
    _demo, tracks, events = demo_and_events(0)
    d = decompose(knot_tying_task(), tracks, events)
    opening = d["left.5"].event
    late = dataclasses.replace(opening, t=opening.t + 0.3, index=opening.index + 100)
    moved = [late if e is opening else e for e in events]
    with pytest.raises(DemonstrationRejected) as err:
        decompose(knot_tying_task(), tracks, moved)
    assert err.value.field == "left.5" and err.value.details["reason"] == "not_synchronized"
    loose = decompose(knot_tying_task(), tracks, moved, DecompositionSettings(sync_tolerance=0.5))
    assert loose["left.5"].t_end == pytest.approx(opening.t + 0.3)
