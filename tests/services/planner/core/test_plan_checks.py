"""Plans of the built-in cell through the gateway's own checks: every violation kind on purpose, named right."""

from __future__ import annotations

import numpy as np
import pytest

from services.planner.core.feasibility import check_plan
from services.planner.core.plan import START_TOLERANCE, CellPlanner, keyframe_from_posture
from services.planner.schemas import ArmTrack, Interpolation, Keyframe, Space, TrajectoryDefinition
from shared.cell import load_cell
from shared.errors import InvalidInput, StateConflict
from shared.kinematics.chain import instrument_pose_from_arm_joints
from shared.schemas.geometry import Pose

PERIOD = 0.003


@pytest.fixture(scope="module")
def planner() -> CellPlanner:
    return CellPlanner(load_cell("aramis"), PERIOD)


def home_keyframe(planner: CellPlanner, arm: str, space: Space = Space.POSE, time: float = 0.0) -> Keyframe:
    q, inst = planner.home(arm)
    return keyframe_from_posture(planner, arm, q, inst, time, space)


def moved(kf: Keyframe, time: float, offset: tuple[float, float, float], jaw: float | None = None) -> Keyframe:
    assert kf.pose is not None
    p = np.asarray(kf.pose.position) + np.asarray(offset)
    return Keyframe(
        time=time,
        pose=Pose(frame="0", position=p.tolist(), orientation=kf.pose.orientation),
        jaw=kf.jaw if jaw is None else jaw,
    )


def circle_track(planner: CellPlanner, arm: str, duration: float, radius: float = 0.01, n: int = 8) -> ArmTrack:
    k0 = home_keyframe(planner, arm)
    kfs = [k0]
    for i in range(1, n):
        a = 2 * np.pi * i / (n - 1)
        kfs.append(moved(k0, duration * i / (n - 1), (radius * np.sin(a), 0.0, radius * (1 - np.cos(a)))))
    return ArmTrack(arm=arm, keyframes=kfs)


def checks(planner: CellPlanner, *tracks: ArmTrack, mode: Interpolation = Interpolation.TCB) -> list[str]:
    plan = planner.plan(TrajectoryDefinition(interpolation=mode, tracks=list(tracks)))
    return [v.check for v in check_plan(planner, plan)]


@pytest.mark.parametrize("mode", list(Interpolation))
def test_a_slow_circle_of_three_arms_passes_every_check(planner: CellPlanner, mode: Interpolation) -> None:
    tracks = [circle_track(planner, a, 6.0) for a in ("arm1", "arm2", "arm3")]
    plan = planner.plan(TrajectoryDefinition(interpolation=mode, tracks=tracks))
    assert check_plan(planner, plan) == []
    # samples on the tick grid from 0 to the end, the last one the final key-frame
    assert plan.times[0] == 0.0 and plan.times[-1] == 6.0
    assert np.allclose(np.diff(plan.times[:-1]), PERIOD)
    for arm, track in zip(plan.arms, tracks, strict=True):
        # the tips pass through every key-frame position at its time (the samples at key-frame times)
        for kf in track.keyframes:
            k = round(kf.time / PERIOD)
            if abs(plan.times[k] - kf.time) < 1e-12:
                assert kf.pose is not None
                assert np.allclose(arm.tip[k], kf.pose.position, atol=1e-12)  # type: ignore[index]
        # and the joints solved there put the tip where it was planned (forward kinematics)
        kin = planner.limits[arm.arm].kin
        assert kin is not None and arm.instrument is not None
        T = instrument_pose_from_arm_joints(
            kin, arm.q, arm.instrument[:, 0], arm.instrument[:, 1], arm.instrument[:, 2]
        )
        assert np.max(np.abs(T[:, :3, 3] - arm.tip)) <= 1e-9


def test_too_little_time_is_a_velocity_violation_with_the_time_the_segment_needs(planner: CellPlanner) -> None:
    k0 = home_keyframe(planner, "arm1")
    track = ArmTrack(arm="arm1", keyframes=[k0, moved(k0, 0.05, (0.002, 0.0, 0.002)), moved(k0, 3.0, (0.0, 0.0, 0.0))])
    plan = planner.plan(TrajectoryDefinition(tracks=[track]))
    violations = check_plan(planner, plan)
    speed = [v for v in violations if v.check in ("velocity", "acceleration")]
    assert speed, violations
    v = speed[0]
    assert v.arm == "arm1" and v.segment == (0, 1) and v.joint is not None
    assert v.needed_duration is not None and v.needed_duration > 0.05
    assert v.time == pytest.approx(plan.times[v.index])
    assert "arm1, key-frames 0 to 1" in v.message and "at least" in v.message
    # the recommendation is enough: the segment re-timed to it passes the speed checks
    retimed = track.model_copy(deep=True)
    shift = v.needed_duration - 0.05
    for kf in retimed.keyframes[1:]:
        kf.time += shift
    again = check_plan(planner, planner.plan(TrajectoryDefinition(tracks=[retimed])))
    assert [x for x in again if x.check in ("velocity", "acceleration") and x.segment == (0, 1)] == []


def test_a_keyframe_out_of_reach_is_refused_naming_it(planner: CellPlanner) -> None:
    k0 = home_keyframe(planner, "arm1")
    track = ArmTrack(arm="arm1", keyframes=[k0, moved(k0, 2.0, (0.0, -0.5, 0.0))])
    with pytest.raises(InvalidInput) as exc:
        planner.plan(TrajectoryDefinition(tracks=[track]))
    assert exc.value.field == "tracks.0.keyframes.1.pose" and "arm1 key-frame 1" in exc.value.message


def test_a_spline_that_overshoots_a_limit_between_keyframes_is_an_ik_violation(planner: CellPlanner) -> None:
    # two key-frames 1 mm short of the least insertion (|P L| = 0.02 m): the non-stop spline, still moving
    # towards the port at the first of them, overshoots it between the two
    k0 = home_keyframe(planner, "arm1")
    kin = planner.limits["arm1"].kin
    assert k0.pose is not None and kin is not None
    tip = np.asarray(k0.pose.position)
    axis = (tip - kin.port) / np.linalg.norm(tip - kin.port)
    near = kin.port + axis * (0.02 + kin.instrument.wrist_length + 0.001)
    offset = tuple(near - tip)
    track = ArmTrack(
        arm="arm1", keyframes=[k0, moved(k0, 1.0, offset), moved(k0, 1.5, offset), moved(k0, 3.0, (0, 0, 0))]
    )
    violations = check_plan(planner, planner.plan(TrajectoryDefinition(tracks=[track])))
    assert [v.check for v in violations] == ["ik"]
    assert violations[0].segment == (1, 2) and "inserted too far or not far enough" in violations[0].message


def test_the_jaw_stays_within_its_limits_where_the_spline_would_overshoot(planner: CellPlanner) -> None:
    k0 = home_keyframe(planner, "arm1")
    track = ArmTrack(
        arm="arm1",
        keyframes=[
            k0,
            moved(k0, 0.5, (0, 0, 0), jaw=1.4),
            moved(k0, 1.0, (0, 0, 0), jaw=1.4),
            moved(k0, 2.0, (0, 0, 0), jaw=0.0),
        ],
    )
    plan = planner.plan(TrajectoryDefinition(tracks=[track]))
    jaw = plan.arms[0].instrument[:, 3]  # type: ignore[index]
    assert jaw.max() == 1.4 and jaw.min() == 0.0


def test_a_straight_instrument_points_along_its_shaft_between_keyframes(planner: CellPlanner) -> None:
    # the endoscope (arm4) has no wrist: between two straight key-frames it stays straight, so it can be solved
    q, inst = planner.home("arm4")
    k0 = keyframe_from_posture(planner, "arm4", q, inst, 0.0, Space.POSE)
    kin = planner.limits["arm4"].kin
    assert k0.pose is not None and kin is not None
    T = planner.tip_of("arm4", q, inst)
    tip = T[:3, 3] + np.array([0.01, 0.0, 0.008])
    x = (tip - kin.port) / np.linalg.norm(tip - kin.port)
    y = np.cross([0.0, 1.0, 0.0], x)
    y /= np.linalg.norm(y)
    R = np.stack([x, y, np.cross(x, y)], axis=1)
    k1 = Keyframe(
        time=3.0, pose=Pose.from_matrix(np.block([[R, tip[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]), frame="0")
    )
    plan = planner.plan(
        TrajectoryDefinition(tracks=[ArmTrack(arm="arm4", keyframes=[k0, k1, k0.model_copy(update={"time": 6.0})])])
    )
    assert check_plan(planner, plan, collision=False) == []
    assert np.max(np.abs(plan.arms[0].instrument[:, 1:3])) <= 1e-9  # type: ignore[index]


def test_an_instrument_faster_than_its_drives_is_an_instrument_violation(planner: CellPlanner) -> None:
    # stop at each key-frame: no overshoot, only too fast
    k0 = home_keyframe(planner, "arm1")
    track = ArmTrack(arm="arm1", keyframes=[k0, moved(k0, 0.08, (0.0, 0.0, 0.0), jaw=1.2), moved(k0, 2.0, (0, 0, 0))])
    plan = planner.plan(TrajectoryDefinition(interpolation=Interpolation.STOP, tracks=[track]))
    violations = check_plan(planner, plan)
    inst = [v for v in violations if v.check == "instrument"]
    assert inst and inst[0].joint == 3 and inst[0].needed_duration is not None and "jaw" in inst[0].message


def test_a_joint_track_of_an_inserted_instrument_leaves_the_port(planner: CellPlanner) -> None:
    q, inst = planner.home("arm1")
    q2 = q.copy()
    q2[0] += 0.3
    track = ArmTrack(
        arm="arm1",
        space=Space.JOINT,
        keyframes=[
            Keyframe(time=0.0, joints=q.tolist(), instrument=inst.tolist()),
            Keyframe(time=8.0, joints=q2.tolist(), instrument=inst.tolist()),
        ],
    )
    violations = check_plan(planner, planner.plan(TrajectoryDefinition(tracks=[track])))
    assert [v.check for v in violations] == ["port"]
    assert "leaves the port" in violations[0].message and violations[0].index > 0


def test_two_tips_driven_into_each_other_collide(planner: CellPlanner) -> None:
    k1, k2 = home_keyframe(planner, "arm1"), home_keyframe(planner, "arm2")
    assert k1.pose is not None and k2.pose is not None
    mid = (np.asarray(k1.pose.position) + np.asarray(k2.pose.position)) / 2
    t1 = ArmTrack(arm="arm1", keyframes=[k1, moved(k1, 4.0, tuple(mid - k1.pose.position))])
    t2 = ArmTrack(arm="arm2", keyframes=[k2, moved(k2, 4.0, tuple(mid - k2.pose.position))])
    plan = planner.plan(TrajectoryDefinition(tracks=[t1, t2]))
    violations = check_plan(planner, plan)
    assert [v.check for v in violations] == ["collision"]
    assert "would hit" in violations[0].message and 0.0 < violations[0].time < 4.0
    # the collision check is the whole cell's: without it the same plan passes
    assert check_plan(planner, plan, collision=False) == []


def test_a_plan_starts_where_the_arm_stands_or_says_so(planner: CellPlanner) -> None:
    track = circle_track(planner, "arm1", 4.0)
    definition = TrajectoryDefinition(tracks=[track])
    q, inst = planner.home("arm1")
    plan = planner.plan(definition, start={"arm1": (q, inst)})
    assert np.array_equal(plan.arms[0].q[0], q)
    away = q.copy()
    away[2] += 10 * START_TOLERANCE
    with pytest.raises(StateConflict) as exc:
        planner.plan(definition, start={"arm1": (away, inst)})
    assert "move it there first" in exc.value.message


def test_keyframes_closer_than_a_period_are_refused(planner: CellPlanner) -> None:
    k0 = home_keyframe(planner, "arm1")
    track = ArmTrack(arm="arm1", keyframes=[k0, moved(k0, 0.001, (0.0, 0.0, 0.001))])
    with pytest.raises(InvalidInput) as exc:
        planner.plan(TrajectoryDefinition(tracks=[track]))
    assert exc.value.field == "tracks.0.keyframes.1.time"


def test_a_joint_keyframe_in_a_pose_track_needs_the_instrument(planner: CellPlanner) -> None:
    q, _ = planner.home("arm1")
    k0 = home_keyframe(planner, "arm1")
    track = ArmTrack(arm="arm1", keyframes=[k0, Keyframe(time=2.0, joints=q.tolist())])
    with pytest.raises(InvalidInput) as exc:
        planner.plan(TrajectoryDefinition(tracks=[track]))
    assert exc.value.field == "tracks.0.keyframes.1.instrument"


def test_mixed_keyframes_are_converted_to_the_tracks_space(planner: CellPlanner) -> None:
    q, inst = planner.home("arm1")
    k_pose = moved(home_keyframe(planner, "arm1"), 3.0, (0.005, 0.0, 0.005))
    joint_track = ArmTrack(
        arm="arm1",
        space=Space.JOINT,
        keyframes=[Keyframe(time=0.0, joints=q.tolist(), instrument=inst.tolist()), k_pose],
    )
    plan = planner.plan(TrajectoryDefinition(tracks=[joint_track]))
    assert k_pose.pose is not None
    assert np.allclose(plan.arms[0].tip[-1], k_pose.pose.position, atol=1e-9)  # type: ignore[index]
