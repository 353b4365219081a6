"""Instantiation of the learned knot at a new place (thesis 5.7.4, 5.7.6).

The oracle is the demonstration generator: the same demonstration generated rigidly moved to the new place
(its ``transform``) and run through the pipeline gives the features a correct instantiation must reproduce there.
The 2-D primitives run through the fluid worker's own solver, in this process.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from services.fluid_worker.core.generalize import generalize
from services.skill_learning.core.builtin_tasks import knot_tying_task
from services.skill_learning.core.demonstration import knot_tying_demonstration
from services.skill_learning.core.features import features_to_json
from services.skill_learning.core.instantiation import (
    JAW_TIME,
    Motion,
    Place,
    Scheduled,
    SkillInstance,
    instantiate,
)
from services.skill_learning.core.knowledge import DemonstrationFeatures, knowledge_base
from services.skill_learning.core.pipeline import run_pipeline
from services.skill_learning.core.tasks import GripperState, Relation, RelationType, Task, TaskletType
from shared.errors import InvalidInput

ANCHOR = np.array([0.0, 0.90, 0.0])  # where the generator's thread leaves the tissue (y up)
UP = np.array([0.0, 1.0, 0.0])
YAW = math.radians(25.0)
NEW_ANCHOR = np.array([0.012, 0.90, -0.008])


def fluid(t: np.ndarray, xy: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    g = generalize(t, xy, start=start)
    return np.asarray(g.t), np.asarray(g.xy)


def _features(seed: int, transform: np.ndarray | None = None) -> dict[str, Any]:
    task = knot_tying_task()
    demo = knot_tying_demonstration(seed, transform=transform)
    return dict(features_to_json(run_pipeline(task, demo.track_data()).features))


def _moved() -> np.ndarray:
    """The place's rigid motion as the generator's 4x4 transform: p -> R (p - ANCHOR) + NEW_ANCHOR."""
    R = Place.make(NEW_ANCHOR, ANCHOR, UP, YAW).rotation
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = NEW_ANCHOR - R @ ANCHOR
    return T


@pytest.fixture(scope="module")
def kb() -> dict[str, Any]:
    sources = [DemonstrationFeatures(s + 1, s + 1, _features(s)) for s in range(2)]
    return knowledge_base(knot_tying_task(), sources)


@pytest.fixture(scope="module")
def moved_features() -> dict[str, Any]:
    """Demonstration 0, generated at the new place."""
    return _features(0, _moved())


@pytest.fixture(scope="module")
def skill(kb: Mapping[str, Any], moved_features: Mapping[str, Any]) -> SkillInstance:
    # The tracks start where the moved demonstration started.
    starts = {
        "right": _start_of(moved_features["right.1"]),
        "left": moved_features["left.1"]["start_position"],
        "assistant": moved_features["assistant.1"]["start_position"],
    }
    return instantiate(knot_tying_task(), kb, Place.make(NEW_ANCHOR, ANCHOR, UP, YAW), fluid, starts=starts)


def _start_of(planar: Mapping[str, Any]) -> np.ndarray:
    plane = planar["plane"]
    x, y = planar["path"][0]
    return np.asarray(plane["point"]) + x * np.asarray(plane["u"]) + y * np.asarray(plane["v"])


def _motions(skill: SkillInstance, tasklet: str) -> list[Any]:
    return [s for ss in skill.tracks.values() for s in ss if s.motion.tasklet == tasklet]


def test_the_place_is_a_rigid_motion_about_the_tissue_normal() -> None:
    place = Place.make(NEW_ANCHOR, ANCHOR, [0.0, 2.0, 0.0], YAW)
    R = place.rotation
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R @ UP, UP, atol=1e-12)  # the normal stays
    np.testing.assert_allclose(place.point(ANCHOR), NEW_ANCHOR)
    # A point 1 cm along +x of the anchor turns by the yaw about +y (right-handed: +x towards -z).
    np.testing.assert_allclose(
        place.point(ANCHOR + np.array([0.01, 0.0, 0.0])),
        NEW_ANCHOR + 0.01 * np.array([math.cos(YAW), 0.0, -math.sin(YAW)]),
    )


@pytest.mark.parametrize(
    "tasklet", ["left.1", "left.3", "left.4", "left.6", "right.3", "right.5", "assistant.2", "assistant.4"]
)
def test_linear_tasklets_end_where_the_moved_demonstration_ended(
    skill: SkillInstance, moved_features: Mapping[str, Any], tasklet: str
) -> None:
    (s,) = _motions(skill, tasklet)
    # Two demonstrations are averaged (their hands' variability is a few millimetres); demonstration 0 moved.
    assert np.linalg.norm(s.motion.p[-1] - moved_features[tasklet]["end_position"]) < 3e-3


@pytest.mark.parametrize("tasklet", ["right.4", "left.5", "assistant.1"])
def test_force_tasklets_move_the_learned_displacement_turned_to_the_new_place(
    skill: SkillInstance, moved_features: Mapping[str, Any], tasklet: str
) -> None:
    (s,) = _motions(skill, tasklet)
    f = moved_features[tasklet]
    learned = np.asarray(f["end_position"]) - np.asarray(f["start_position"])
    moved = s.motion.p[-1] - s.motion.p[0]
    assert np.linalg.norm(moved - learned) < 3e-3
    assert float(moved @ learned) > 0.5 * float(learned @ learned)  # the same direction, turned
    assert s.motion.source == "force (open loop)"


def test_the_winding_follows_the_moved_demonstrations_path(
    skill: SkillInstance, moved_features: Mapping[str, Any]
) -> None:
    for tasklet in ("right.1", "right.2"):
        (s,) = _motions(skill, tasklet)
        f = moved_features[tasklet]
        plane = f["plane"]
        demo = np.asarray(plane["point"]) + np.asarray(f["path"]) @ np.stack([plane["u"], plane["v"]])
        # every generated point lies near the moved demonstration's path (its distance to the nearest point)
        d = np.min(np.linalg.norm(s.motion.p[:, None, :] - demo[None, :, :], axis=2), axis=1)
        assert np.max(d) < 1.5e-3 and np.mean(d) < 0.5e-3, (tasklet, np.max(d), np.mean(d))
        assert s.motion.source == "fluid"


def test_the_left_hand_follows_the_winding_through_the_learned_mapping(
    skill: SkillInstance, moved_features: Mapping[str, Any]
) -> None:
    approach, span = _motions(skill, "left.2")
    (partner,) = _motions(skill, "right.2")
    assert span.start == pytest.approx(partner.start) and span.end == pytest.approx(partner.end)
    f = moved_features["left.2"]
    demo = np.asarray(f["track_path"])
    # The follower's movement relative to its start, against the moved demonstration's.
    got = span.motion.p - span.motion.p[0]
    want = demo - demo[0]
    d = np.min(np.linalg.norm(got[:, None, :] - want[None, :, :], axis=2), axis=1)
    assert np.max(d) < 1.5e-3, np.max(d)
    extent = np.max(np.linalg.norm(want, axis=1))
    assert np.max(np.linalg.norm(got, axis=1)) > 0.5 * extent  # it moves, not just stands near its start
    assert span.motion.source.startswith("synchronized: ")
    np.testing.assert_allclose(approach.motion.p[-1], span.motion.p[0])


def _lower_bounds(task: Task, skill: SkillInstance) -> dict[str, float]:
    """The earliest start of each tasklet that the relations and the tracks allow, from the schedule's ends."""
    first = {}
    end = {}
    for ss in skill.tracks.values():
        for s in ss:
            first.setdefault(s.motion.tasklet, s)
            end[s.motion.tasklet] = s.end
    bound = {tid: 0.0 for tid in first}
    for ss in skill.tracks.values():
        for a, b in itertools.pairwise(ss):
            if a.motion.tasklet != b.motion.tasklet:
                bound[b.motion.tasklet] = max(bound[b.motion.tasklet], a.end)
    for rel in task.relations:
        if rel.type is RelationType.PRECEDENCE:
            bound[rel.target] = max(bound[rel.target], end[rel.source])
    return bound


def test_the_schedule_meets_every_relation_and_waits_no_longer_than_one_needs(skill: SkillInstance) -> None:
    task = knot_tying_task()
    span = {tid: skill.span(tid) for tid in task.locate()}
    for rel in task.relations:
        a, b = span[rel.source], span[rel.target]
        if rel.type is RelationType.PRECEDENCE:
            assert b[0] >= a[1] - 1e-9, rel
        elif rel.type is RelationType.SYNCHRONIZATION:
            assert a == pytest.approx(b), rel
    assert span["right.3"][1] == pytest.approx(span["left.4"][1])  # right.3 ends with left.4's close
    assert span["left.2"][1] == pytest.approx(span["right.2"][1])
    for ss in skill.tracks.values():  # one motion at a time on a track
        for a, b in itertools.pairwise(ss):
            assert b.start >= a.end - 1e-9
    # Waiting only where needed: each tasklet starts at its earliest allowed time, or with its sync partner.
    bounds = _lower_bounds(task, skill)
    together = {"right.4": "left.5", "left.5": "right.4"}
    for tid, lb in bounds.items():
        start = span[tid][0]
        assert start >= lb - 1e-9
        if tid not in together and tid != "right.2":  # right.2 may wait for left.2's approach
            assert start == pytest.approx(lb), tid
    assert skill.duration < 30.0  # the demonstrations took 16-18 s


def test_the_grippers_change_at_their_tasklets_ends_and_the_hands_release_together(skill: SkillInstance) -> None:
    kfs = skill.keyframes()
    assert set(kfs) == {"right", "left", "assistant"}
    for track, frames in kfs.items():
        times = [k.time for k in frames]
        assert times[0] == 0.0 and all(b > a for a, b in itertools.pairwise(times)), track
        np.testing.assert_allclose(frames[0].position, skill.starts[track])
        assert times[-1] == pytest.approx(skill.duration)

    def change(track: str) -> list[tuple[float, GripperState]]:
        frames = kfs[track]
        return [(b.time, b.gripper) for a, b in itertools.pairwise(frames) if a.gripper != b.gripper]

    # The initial condition (5.6): right and assistant closed, left open.
    assert kfs["right"][0].gripper is GripperState.CLOSED and kfs["left"][0].gripper is GripperState.OPEN
    left = change("left")
    assert [g for _, g in left] == [GripperState.CLOSED, GripperState.OPEN]
    assert left[0][0] == pytest.approx(skill.span("left.4")[1])  # closed at the end of grab, not on the way
    (right_open,) = change("right")
    assert right_open[1] is GripperState.OPEN
    assert right_open[0] == pytest.approx(left[1][0])  # right.4 = left.5: released together
    (released,) = change("assistant")
    assert released[0] == pytest.approx(skill.span("assistant.3")[1])
    # The jaw moves while the tip stands: the key-frame before the change is at the same position.
    for track in ("left", "right", "assistant"):
        frames = kfs[track]
        for a, b in itertools.pairwise(frames):
            if a.gripper != b.gripper:
                assert b.time - a.time == pytest.approx(JAW_TIME)
                np.testing.assert_allclose(a.position, b.position)


def test_an_exclusion_keeps_two_tasklets_apart(kb: Mapping[str, Any]) -> None:
    task = knot_tying_task()
    # left.3 and assistant.2 are ordered already; left.1 and assistant.1 would overlap without the exclusion.
    task.relations.append(Relation(type=RelationType.EXCLUSION, source="left.1", target="assistant.1"))
    skill = instantiate(task, kb, Place.make(ANCHOR, ANCHOR, UP), fluid)
    a, b = skill.span("left.1"), skill.span("assistant.1")
    assert a[1] <= b[0] + 1e-9 or b[1] <= a[0] + 1e-9


def test_relations_in_a_circle_are_refused(kb: Mapping[str, Any]) -> None:
    task = knot_tying_task()
    task.relations.append(Relation(type=RelationType.PRECEDENCE, source="left.3", target="right.2"))
    with pytest.raises(InvalidInput) as e:
        instantiate(task, kb, Place.make(ANCHOR, ANCHOR, UP), fluid)
    assert e.value.field == "relations"


def test_bad_input_is_refused_with_its_field(kb: Mapping[str, Any]) -> None:
    task = knot_tying_task()
    place = Place.make(ANCHOR, ANCHOR, UP)
    with pytest.raises(InvalidInput) as e:
        instantiate(task, kb, place, fluid, starts={"elbow": [0, 0, 0]})
    assert e.value.field == "starts.elbow"
    with pytest.raises(InvalidInput) as e:
        instantiate(task, kb, place, fluid, starts={"left": [0, 0]})
    assert e.value.field == "starts.left"
    with pytest.raises(InvalidInput) as e:
        Place.make([0, 0], ANCHOR, UP)
    assert e.value.field == "anchor"
    with pytest.raises(InvalidInput) as e:
        Place.make(ANCHOR, ANCHOR, [0, 0, 0])
    assert e.value.field == "normal"
    unlearned = {**kb, "tasklets": {k: v for k, v in kb["tasklets"].items() if k != "left.3"}}
    with pytest.raises(InvalidInput) as e:
        instantiate(task, unlearned, place, fluid)
    assert e.value.field == "left.3"


def test_a_slower_skill_takes_the_same_paths_in_proportionally_more_time(
    kb: Mapping[str, Any], skill: SkillInstance
) -> None:
    slow = instantiate(
        knot_tying_task(), kb, Place.make(NEW_ANCHOR, ANCHOR, UP, YAW), fluid, starts=skill.starts, speed=0.5
    )
    for track, scheduled in skill.tracks.items():
        for fast_s, slow_s in zip(scheduled, slow.tracks[track], strict=True):
            f, s = fast_s.motion, slow_s.motion
            assert f.tasklet == s.tasklet
            np.testing.assert_allclose(s.p, f.p, atol=1e-12)  # the same path, point for point
            jaw = JAW_TIME if f.gripper is not None else 0.0  # the jaw takes its own time at any speed
            assert s.duration - jaw == pytest.approx(2.0 * (f.duration - jaw)), f.tasklet
    assert 1.8 * skill.duration < slow.duration < 2.05 * skill.duration
    with pytest.raises(InvalidInput) as e:
        instantiate(knot_tying_task(), kb, Place.make(ANCHOR, ANCHOR, UP), fluid, speed=1.5)
    assert e.value.field == "speed"


def test_a_path_that_closes_the_gripper_stops_before_its_jaw_moves_and_the_next_path_starts_from_rest() -> None:
    """Key-frames of a 2-D motion ended by a gripper event: the tip stands (a stopping key-frame) at the path's last
    point before the jaw closes, and a path after it does not flow on from the jaw phase."""
    t = np.linspace(0.0, 1.0, 21)
    path = np.column_stack([0.01 * np.cos(np.pi * t), 0.01 * np.sin(np.pi * t), np.zeros_like(t)])
    grab = Motion("a.1", "a", TaskletType.PLANAR, np.append(t, 1.0 + JAW_TIME), np.vstack([path, path[-1]]),
                  "fluid", True, GripperState.CLOSED)  # fmt: skip
    on = Motion("a.2", "a", TaskletType.PLANAR, t.copy(), path[::-1].copy(), "fluid", True)
    end = 1.0 + JAW_TIME
    skill = SkillInstance(
        tracks={"a": [Scheduled(grab, 0.0, end), Scheduled(on, end, end + 1.0)]},
        starts={"a": path[0]},
        initial_gripper={"a": GripperState.OPEN},
    )
    frames = skill.keyframes()["a"]
    at_end = next(k for k in frames if k.time == pytest.approx(1.0))
    assert at_end.stop and at_end.gripper is GripperState.OPEN  # stands, still open
    closed = next(k for k in frames if k.time == pytest.approx(end))
    assert closed.stop and closed.gripper is GripperState.CLOSED
    np.testing.assert_allclose(closed.position, at_end.position)
    assert [k.stop for k in frames if 0.0 < k.time < 1.0] and not any(k.stop for k in frames if 0.0 < k.time < 1.0)
