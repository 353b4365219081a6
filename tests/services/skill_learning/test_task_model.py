"""Task patterns and their validation (thesis 5.5, 5.6, eq. 5.1-5.8), pure."""

from __future__ import annotations

import json
from typing import Any

import pytest

from services.skill_learning.core.builtin_tasks import ASSISTANT_STRAIN_N, builtin_tasks, knot_tying_task
from services.skill_learning.core.tasks import (
    DEFINITION_FORMAT,
    EventType,
    GripperState,
    Problem,
    Relation,
    Role,
    Task,
    TaskletType,
    format_path,
    parse_task,
    require_valid,
    validate_task,
)
from shared.errors import InvalidInput

# Positions in the built-in task, written from its docstring: right = tracks[0], left = tracks[1],
# assistant = tracks[2]; the tasklets of each track are numbered from 1 in their ids.
RIGHT, LEFT, ASSIST = 0, 1, 2
N_RELATIONS = 9


def knot_json() -> dict[str, Any]:
    return knot_tying_task().model_dump(mode="json")


def tasklet(data: dict[str, Any], track: int, n: int) -> dict[str, Any]:
    t: dict[str, Any] = data["tracks"][track]["tasklets"][n - 1]
    return t


def problems_of(data: dict[str, Any], **kwargs: Any) -> list[Problem]:
    task, problems = parse_task(data, **kwargs)
    assert task is not None, problems  # these tests are about semantic problems
    return problems


def pairs(problems: list[Problem]) -> set[tuple[str, str]]:
    return {(p.path, p.code) for p in problems}


def two_tracks(a: list[dict[str, Any]], b: list[dict[str, Any]], relations: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "name": "t",
        "initial_condition": {"a": {"gripper": "open"}, "b": {"gripper": "open"}},
        "tracks": [
            {"manipulator": "a", "role": "dominant", "tasklets": a},
            {"manipulator": "b", "role": "subordinate", "tasklets": b},
        ],
        "relations": relations,
    }


def lin(tid: str, event: dict[str, Any] | None = None) -> dict[str, Any]:
    return {"id": tid, "type": "linear", "event": event or {"type": "movement_cluster"}}


def before(a: str, b: str) -> dict[str, Any]:
    return {"type": "precedence", "source": a, "target": b}


# -- the built-in knot-tying task ---------------------------------------------------------------------------------


def test_knot_task_validates_and_follows_the_thesis() -> None:
    task = knot_tying_task()
    assert validate_task(task) == []
    # Three tracks: right dominant, left subordinate, assistant pre-programmed (thesis 5.6).
    assert [(t.manipulator, t.role, t.pre_programmed) for t in task.tracks] == [
        ("right", Role.DOMINANT, False),
        ("left", Role.SUBORDINATE, False),
        ("assistant", Role.ASSISTANT, True),
    ]
    # Right and assistant closed on the needle and the loose thread end, left open (thesis 5.6).
    ic = task.initial_condition
    assert ic["right"].gripper is GripperState.CLOSED and ic["right"].holds == "needle"
    assert ic["assistant"].gripper is GripperState.CLOSED and ic["assistant"].holds == "thread end"
    assert ic["left"].gripper is GripperState.OPEN and ic["left"].holds is None
    # The right hand's first tasklet is 2-D and ends at a maximum (5.6, 5.7.1).
    r1 = task.tracks[RIGHT].tasklets[0]
    assert (r1.type, r1.event.type, r1.event.extremum) == (TaskletType.PLANAR, EventType.TURNING_POINT, "max")
    # The left hand follows the winding by a synchronized tasklet bound to the right's 2-D winding.
    follow = task.tracks[LEFT].tasklets[1]
    assert follow.type is TaskletType.SYNCHRONIZED and follow.partner == "right.2"
    assert task.tasklet("right.2").type is TaskletType.PLANAR
    # Tightening by force on both hands, synchronized; the assistant strains by force up to a threshold.
    assert task.tasklet("right.4").type is task.tasklet("left.5").type is TaskletType.FORCE
    assert Relation(type="synchronization", source="right.4", target="left.5") in task.relations
    strain = task.tasklet("assistant.1")
    assert strain.type is TaskletType.FORCE and strain.event.threshold_n == ASSISTANT_STRAIN_N
    # The left gripper closes once (grab) and opens once (release); the left's first tasklet precedes the right's.
    left_events = [t.event.type for t in task.tracks[LEFT].tasklets]
    assert left_events.count(EventType.GRIPPER_CLOSED) == 1 and left_events.count(EventType.GRIPPER_OPENED) == 1
    assert Relation(type="precedence", source="left.1", target="right.1") in task.relations
    assert list(builtin_tasks()) == ["knot"]


def test_knot_task_is_a_fresh_object_each_call() -> None:
    a = knot_tying_task()
    a.tracks[0].tasklets.clear()
    assert validate_task(knot_tying_task()) == []


def test_json_round_trip_and_stored_definition() -> None:
    task = knot_tying_task()
    text = json.dumps(task.model_dump(mode="json"))
    assert Task.model_validate_json(text) == task
    definition = task.definition()
    assert definition["format"] == DEFINITION_FORMAT
    assert set(definition) == {"format", "initial_condition", "tracks", "relations"}
    back = Task.from_stored(name=task.name, description=task.description, definition=json.loads(json.dumps(definition)))
    assert back == task


def test_format_path() -> None:
    assert format_path(("tracks", 1, "tasklets", 2, "event", "ref")) == "tracks[1].tasklets[2].event.ref"
    assert format_path(("initial_condition", "right", "holds")) == "initial_condition.right.holds"
    assert format_path(()) == ""


# -- synchronized tasklets ------------------------------------------------------------------------------------------


def test_synchronized_without_partner() -> None:
    data = knot_json()
    tasklet(data, LEFT, 2)["partner"] = None
    problems = problems_of(data)
    assert pairs(problems) == {("tracks[1].tasklets[1].partner", "partner_missing")}
    assert "left.2" in problems[0].message and "2-D" in problems[0].message


@pytest.mark.parametrize(
    ("partner", "codes"),
    [
        ("right.3", {"partner_not_2d"}),  # a linear tasklet on another track
        ("left.1", {"partner_same_track", "partner_not_2d"}),
        ("nowhere", {"partner_unknown"}),
    ],
)
def test_synchronized_partner_must_be_2d_on_another_track(partner: str, codes: set[str]) -> None:
    data = knot_json()
    tasklet(data, LEFT, 2)["partner"] = partner
    problems = problems_of(data)
    assert {p.code for p in problems if p.path == "tracks[1].tasklets[1].partner"} == codes


def test_synchronized_partner_that_is_synchronized_itself() -> None:
    data = knot_json()
    # The right's winding becomes synchronized to the left's follow: neither has a 2-D partner then.
    tasklet(data, RIGHT, 2).update(type="synchronized", partner="left.2")
    problems = problems_of(data)
    assert ("tracks[0].tasklets[1].partner", "partner_not_2d") in pairs(problems)
    assert ("tracks[1].tasklets[1].partner", "partner_not_2d") in pairs(problems)


def test_partner_on_a_tasklet_that_is_not_synchronized() -> None:
    data = knot_json()
    tasklet(data, LEFT, 3)["partner"] = "right.2"
    assert pairs(problems_of(data)) == {("tracks[1].tasklets[2].partner", "partner_not_synchronized")}


# -- synced events ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("ref", "code"),
    [
        (None, "event_ref_missing"),
        ("right.99", "event_ref_unknown"),
        ("right.2", "event_ref_same_track"),
        ("left.2", "event_ref_synced"),  # left.2 itself ends at a synced event
    ],
)
def test_synced_event_must_refer_to_an_event_of_another_track(ref: str | None, code: str) -> None:
    data = knot_json()
    tasklet(data, RIGHT, 3)["event"] = {"type": "synced", "ref": ref}
    problems = problems_of(data)
    assert ("tracks[0].tasklets[2].event.ref", code) in pairs(problems)
    assert all(p.code in {code, "precedence_cycle"} for p in problems), problems


# -- time: precedence cycles, synchronization, exclusion --------------------------------------------------------------


def test_precedence_cycle_through_the_track_order_is_named() -> None:
    data = knot_json()
    # The left hand's last tasklet before the right hand's first: the right hand's order runs into the left's.
    data["relations"].append(before("left.6", "right.1"))
    problems = problems_of(data)
    assert pairs(problems) == {(f"relations[{N_RELATIONS}]", "precedence_cycle")}
    p = problems[0]
    assert p.message.startswith("precedence cycle: ")
    assert "left.6 < right.1" in p.message and "right.1" in p.tasklets and "left.6" in p.tasklets


def test_precedence_cycle_between_two_tracks() -> None:
    data = two_tracks([lin("a1"), lin("a2")], [lin("b1"), lin("b2")], [before("a2", "b1"), before("b2", "a1")])
    problems = problems_of(data)
    assert [p.code for p in problems] == ["precedence_cycle"]
    # end(a1) <= start(a2) < end(a2) <= start(b1) < end(b1) <= start(b2) < end(b2) <= start(a1) < end(a1)
    assert "a1 → a2 → b1 → b2 → a1" in problems[0].message
    assert problems[0].path in {"relations[0]", "relations[1]"}
    assert set(problems[0].tasklets) == {"a1", "a2", "b1", "b2"}


def test_one_problem_per_cycle() -> None:
    data = two_tracks([lin("a1"), lin("a2")], [lin("b1"), lin("b2")], [before("a2", "b1"), before("b2", "a1")])
    assert len(problems_of(data)) == 1


def test_waiting_between_tasklets_is_allowed() -> None:
    # a1 < b1 < a2: track a waits between its tasklets (thesis 5.7.6 inserts the wait).
    data = two_tracks([lin("a1"), lin("a2")], [lin("b1")], [before("a1", "b1"), before("b1", "a2")])
    assert problems_of(data) == []


def test_synced_events_that_chase_each_other() -> None:
    # a1 ends with b2 and b1 ends with a2: end(b1) < end(b2) = end(a1) < end(a2) = end(b1).
    data = two_tracks(
        [lin("a1", {"type": "synced", "ref": "b2"}), lin("a2")],
        [lin("b1", {"type": "synced", "ref": "a2"}), lin("b2")],
        [],
    )
    problems = problems_of(data)
    assert [p.code for p in problems] == ["precedence_cycle"]
    assert problems[0].path in {"tracks[0].tasklets[0].event.ref", "tracks[1].tasklets[0].event.ref"}


def test_synchronization_that_squeezes_a_tasklet_to_nothing() -> None:
    # a1 = b1 and a1 = b2: b1 and b2 would start together although b2 follows b1.
    sync = [{"type": "synchronization", "source": "a1", "target": "b1"}]
    sync.append({"type": "synchronization", "source": "a1", "target": "b2"})
    data = two_tracks([lin("a1")], [lin("b1"), lin("b2")], sync)
    assert [p.code for p in problems_of(data)] == ["precedence_cycle"]


def test_exclusion_of_tasklets_forced_to_overlap() -> None:
    data = knot_json()
    data["relations"].append({"type": "exclusion", "source": "right.4", "target": "left.5"})
    assert pairs(problems_of(data)) == {(f"relations[{N_RELATIONS}]", "exclusion_conflict")}


def test_exclusion_that_can_hold() -> None:
    data = knot_json()
    data["relations"].append({"type": "exclusion", "source": "right.5", "target": "assistant.4"})
    assert problems_of(data) == []


# -- initial condition and gripper states -----------------------------------------------------------------------------


def test_first_gripper_close_contradicts_a_closed_initial_condition() -> None:
    data = two_tracks([lin("a1", {"type": "gripper_closed"})], [lin("b1")], [])
    data["initial_condition"]["a"] = {"gripper": "closed", "holds": "needle"}
    problems = problems_of(data)
    assert pairs(problems) == {("tracks[0].tasklets[0].event.type", "gripper_contradiction")}
    assert "initial condition" in problems[0].message and "a1" in problems[0].message


def test_first_gripper_open_contradicts_an_open_initial_condition() -> None:
    data = knot_json()
    data["initial_condition"]["assistant"] = {"gripper": "open"}
    # The assistant's release (assistant.3) is its first gripper event.
    assert pairs(problems_of(data)) == {("tracks[2].tasklets[2].event.type", "gripper_contradiction")}


def test_later_gripper_event_contradicts_an_earlier_one() -> None:
    data = knot_json()
    tasklet(data, RIGHT, 5)["event"] = {"type": "gripper_opened"}  # right.4 opened it already
    problems = problems_of(data)
    assert pairs(problems) == {("tracks[0].tasklets[4].event.type", "gripper_contradiction")}
    assert "after 'right.4'" in problems[0].message


def test_open_gripper_holds_nothing() -> None:
    data = knot_json()
    data["initial_condition"]["left"] = {"gripper": "open", "holds": "thread end"}
    assert pairs(problems_of(data)) == {("initial_condition.left.holds", "initial_condition")}


def test_initial_condition_for_an_unknown_manipulator_and_a_missing_one() -> None:
    data = knot_json()
    data["initial_condition"]["fourth"] = {"gripper": "open"}
    del data["initial_condition"]["left"]
    assert pairs(problems_of(data)) == {
        ("initial_condition.fourth", "unknown_manipulator"),
        ("initial_condition", "initial_condition"),
    }


def test_track_for_a_manipulator_the_cell_lacks() -> None:
    data = knot_json()
    problems = problems_of(data, manipulators={"right", "left"})
    assert pairs(problems) == {("tracks[2].manipulator", "unknown_manipulator")}
    assert problems_of(data, manipulators={"right", "left", "assistant"}) == []


# -- ids, tracks, relations, events ---------------------------------------------------------------------------------


def test_duplicate_ids() -> None:
    data = knot_json()
    tasklet(data, ASSIST, 4)["id"] = "left.6"
    problems = problems_of(data)
    assert pairs(problems) == {("tracks[2].tasklets[3].id", "duplicate_id")}
    assert "tracks[1].tasklets[5]" in problems[0].message


def test_relation_within_one_track_and_to_nothing() -> None:
    data = knot_json()
    data["relations"].append(before("right.1", "right.3"))
    data["relations"].append(before("left.1", "ghost"))
    assert pairs(problems_of(data)) == {
        (f"relations[{N_RELATIONS}]", "relation_same_track"),
        (f"relations[{N_RELATIONS + 1}].target", "relation_unknown"),
    }


def test_track_rules() -> None:
    data = knot_json()
    data["tracks"][LEFT]["role"] = "dominant"
    data["tracks"][LEFT]["pre_programmed"] = True
    data["tracks"].append({"manipulator": "right", "role": "assistant", "tasklets": []})
    assert pairs(problems_of(data)) == {
        ("tracks[1].role", "role"),
        ("tracks[1].pre_programmed", "pre_programmed"),
        ("tracks[3].manipulator", "duplicate_manipulator"),
        ("tracks[3].tasklets", "empty_track"),
    }


def test_no_tracks() -> None:
    assert pairs(problems_of({"name": "empty"})) == {("tracks", "no_tracks")}


def test_event_fields() -> None:
    data = knot_json()
    tasklet(data, RIGHT, 1)["event"] = {"type": "turning_point"}
    tasklet(data, ASSIST, 1)["event"] = {"type": "force_threshold"}
    tasklet(data, LEFT, 1)["event"] = {"type": "movement_cluster", "threshold_n": 2.0}
    tasklet(data, LEFT, 3)["event"] = {"type": "force_threshold", "threshold_n": -1.0}
    assert pairs(problems_of(data)) == {
        ("tracks[0].tasklets[0].event.extremum", "extremum_missing"),
        ("tracks[2].tasklets[0].event.threshold_n", "threshold_missing"),
        ("tracks[1].tasklets[0].event.threshold_n", "event_field"),
        ("tracks[1].tasklets[2].event.threshold_n", "threshold_invalid"),
    }


def test_every_problem_is_returned_at_once() -> None:
    data = knot_json()
    tasklet(data, LEFT, 2)["partner"] = None
    tasklet(data, RIGHT, 3)["event"] = {"type": "synced", "ref": "nobody"}
    tasklet(data, ASSIST, 4)["id"] = "right.1"
    data["initial_condition"]["left"] = {"gripper": "closed"}
    data["relations"].append(before("left.6", "right.1"))
    found = pairs(problems_of(data))
    assert {
        ("tracks[1].tasklets[1].partner", "partner_missing"),
        ("tracks[0].tasklets[2].event.ref", "event_ref_unknown"),
        ("tracks[2].tasklets[3].id", "duplicate_id"),
        ("tracks[1].tasklets[3].event.type", "gripper_contradiction"),
        (f"relations[{N_RELATIONS}]", "precedence_cycle"),
    } <= found


# -- structure and the error tree -------------------------------------------------------------------------------------


def test_structural_errors_come_with_paths() -> None:
    data = knot_json()
    data["name"] = ""
    data["tracks"][LEFT]["role"] = "boss"
    tasklet(data, RIGHT, 2)["type"] = "3d"
    tasklet(data, RIGHT, 1)["event"]["type"] = "sneeze"
    data["tracks"][ASSIST]["colour"] = "red"
    task, problems = parse_task(data)
    assert task is None
    assert pairs(problems) == {
        ("name", "schema"),
        ("tracks[1].role", "schema"),
        ("tracks[0].tasklets[1].type", "schema"),
        ("tracks[0].tasklets[0].event.type", "schema"),
        ("tracks[2].colour", "schema"),
    }
    assert parse_task([1, 2])[1][0].path == ""


def test_require_valid_raises_invalid_input_with_every_problem() -> None:
    data = knot_json()
    tasklet(data, LEFT, 2)["partner"] = None
    data["relations"].append(before("left.1", "ghost"))
    with pytest.raises(InvalidInput) as info:
        require_valid(data)
    err = info.value
    assert err.field == "tracks[1].tasklets[1].partner"
    paths = [p["path"] for p in err.details["problems"]]
    assert paths == ["tracks[1].tasklets[1].partner", f"relations[{N_RELATIONS}].target"]
    assert "and 1 more" in err.message
    assert require_valid(knot_json()) == knot_tying_task()
