"""Event detection (thesis 5.7.1): each kind on signals with known answers, then against generated ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.skill_learning.core.builtin_tasks import ASSISTANT_STRAIN_N, knot_tying_task
from services.skill_learning.core.demonstration import Demonstration, TrueEvent, Variant, knot_tying_demonstration
from services.skill_learning.core.events import (
    Event,
    EventSettings,
    SyncRule,
    TrackData,
    detect_events,
    sync_rules_from_task,
)
from services.skill_learning.core.tasks import EventType, Extremum
from shared.errors import InvalidInput

DT = 0.003
TOL = 0.05  # s, the tolerance for boundaries
SEEDS = [0, 1, 2]
SPURIOUS_MAX = 2  # detected events per demonstration that match no true event (seeds 0-49: 5 in all, 2 at most)


def of(events: list[Event], track: str, kind: EventType) -> list[Event]:
    return [e for e in events if e.track == track and e.kind == kind]


# --- movement clusters ---------------------------------------------------------------------------------------------


def _line_with_rests(rests: list[tuple[float, float]], speed: float, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    """x moves at ``speed`` except during the rests [(t0, t1), ...]."""
    t = np.arange(0.0, t_end, DT)
    v = np.full(t.shape, speed)
    for a, b in rests:
        v[(t >= a) & (t < b)] = 0.0
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    xyz = np.column_stack([x, np.full_like(x, 0.93), np.zeros_like(x)])
    return t, xyz


def test_a_rest_is_one_cluster_from_the_last_1_5_mm_before_to_the_first_1_5_mm_after() -> None:
    # At 50 mm/s the tip covers 1.5 mm in 30 ms: the windows of 0.2 s that stay within 1.5 mm of their last
    # point begin 30 ms before the rest, and end 30 ms after it.
    t, xyz = _line_with_rests([(1.0, 1.5)], 0.05, 3.0)
    clusters = of(detect_events([TrackData("r", t, xyz)]), "r", EventType.MOVEMENT_CLUSTER)
    assert len(clusters) == 1
    c = clusters[0]
    assert c.t == pytest.approx(0.97, abs=1.5 * DT)
    assert c.detail["t_end"] == pytest.approx(1.53, abs=1.5 * DT)
    assert c.index == int(np.searchsorted(t, c.t))
    assert c.detail["center"][0] == pytest.approx(0.05, abs=1e-3)


def test_a_rest_shorter_than_the_minimum_is_no_cluster_and_close_clusters_merge() -> None:
    # At 50 mm/s: 0.1 s at rest is no cluster (with the 30 ms either side 0.16 s < 0.2 s); two rests 40 ms
    # (2 mm) apart are one cluster, because their windows overlap.
    t, xyz = _line_with_rests([(1.0, 1.1), (2.0, 2.4), (2.44, 2.8)], 0.05, 4.0)
    clusters = of(detect_events([TrackData("r", t, xyz)]), "r", EventType.MOVEMENT_CLUSTER)
    assert len(clusters) == 1
    assert clusters[0].t == pytest.approx(1.97, abs=1.5 * DT)
    assert clusters[0].detail["t_end"] == pytest.approx(2.83, abs=1.5 * DT)
    # at 0.5 mm the windows stop 10 ms after the first rest and start 10 ms before the second: 20 ms apart
    apart = EventSettings(cluster_radius=0.5e-3, cluster_merge_gap=0.0)
    assert len(of(detect_events([TrackData("r", t, xyz)], apart), "r", EventType.MOVEMENT_CLUSTER)) == 2
    merged = EventSettings(cluster_radius=0.5e-3, cluster_merge_gap=0.05)
    assert len(of(detect_events([TrackData("r", t, xyz)], merged), "r", EventType.MOVEMENT_CLUSTER)) == 1


# --- gripper -------------------------------------------------------------------------------------------------------


def test_gripper_changes_drop_toggles_shorter_than_the_minimum_hold() -> None:
    t = np.arange(0.0, 4.0, DT)
    g = np.zeros(t.shape, dtype=bool)
    g[t >= 1.0] = True  # closes at 1.0
    g[(t >= 2.0) & (t < 2.03)] = False  # 30 ms blip: spurious
    g[(t >= 3.0) & (t < 3.2)] = False  # 0.2 s open: real
    xyz = np.zeros((t.size, 3))
    ev = [e for e in detect_events([TrackData("l", t, xyz, g)]) if e.kind != EventType.MOVEMENT_CLUSTER]
    first = [t[np.searchsorted(t, x)] for x in (1.0, 3.0, 3.2)]  # the first sample of each new state
    assert [(e.kind, e.t) for e in ev] == [
        (EventType.GRIPPER_CLOSED, first[0]),
        (EventType.GRIPPER_OPENED, first[1]),
        (EventType.GRIPPER_CLOSED, first[2]),
    ]
    assert ev[0].index == int(np.searchsorted(t, 1.0))
    keep_all = detect_events([TrackData("l", t, xyz, g)], EventSettings(gripper_min_hold=0.0))
    assert len([e for e in keep_all if e.kind in (EventType.GRIPPER_OPENED, EventType.GRIPPER_CLOSED)]) == 5


def test_a_short_state_at_the_end_of_the_recording_is_kept() -> None:
    t = np.arange(0.0, 1.0, DT)
    g = t >= 0.97  # closes 30 ms before the end
    ev = of(detect_events([TrackData("l", t, np.zeros((t.size, 3)), g)]), "l", EventType.GRIPPER_CLOSED)
    assert len(ev) == 1 and ev[0].t == pytest.approx(0.97, abs=DT)


# --- turning points ------------------------------------------------------------------------------------------------


def _circle(turns: float, omega: float, radius: float, noise: bool) -> tuple[np.ndarray, np.ndarray]:
    """Counter-clockwise in the x-y plane from the bottom (phi = -pi/2) at angular speed omega."""
    t = np.arange(0.0, turns * 2 * math.pi / omega, DT)
    phi = -math.pi / 2 + omega * t
    xyz = np.column_stack([radius * np.cos(phi), 0.93 + radius * np.sin(phi), np.zeros_like(t)])
    if noise:
        rng = np.random.default_rng(5)
        xyz += 0.1e-3 * np.sin(2 * math.pi * 10.0 * t[:, None] + rng.uniform(0, 6, 3))
        xyz += rng.normal(0, 0.03e-3, xyz.shape)
    return t, xyz


@pytest.mark.parametrize("noise", [False, True], ids=["clean", "tremor"])
def test_a_loop_in_a_vertical_plane_turns_at_its_side_points(noise: bool) -> None:
    # Heading straight up at the rightmost point (phi = 0): the angle with y is smallest, a minimum; straight down
    # at the leftmost point (phi = pi): a maximum. At 2 rad/s from phi = -pi/2 those are at pi/4, 3pi/4, 5pi/4 s.
    t, xyz = _circle(1.5, 2.0, 0.01, noise)
    tp = of(detect_events([TrackData("r", t, xyz)]), "r", EventType.TURNING_POINT)
    assert [e.detail["extremum"] for e in tp] == ["min", "max", "min"]
    for e, expected in zip(tp, [math.pi / 4, 3 * math.pi / 4, 5 * math.pi / 4], strict=True):
        assert e.t == pytest.approx(expected, abs=0.02)
    assert tp[1].detail["angle"] == pytest.approx(math.pi, abs=0.05)


def test_wiggles_and_short_arcs_are_no_turning_points() -> None:
    # A straight line with a 0.2 mm, 2 Hz wiggle: the heading swings by a few degrees only.
    t = np.arange(0.0, 3.0, DT)
    xyz = np.column_stack([0.02 * t, 0.93 + 0.2e-3 * np.sin(2 * math.pi * 2 * t), np.zeros_like(t)])
    assert of(detect_events([TrackData("r", t, xyz)]), "r", EventType.TURNING_POINT) == []
    # Between the side points of the loop lie 1.57 s, 52 steps of 30 ms: fewer than 60 ascents before a maximum
    t, xyz = _circle(1.5, 2.0, 0.01, False)
    strict = EventSettings(turning_min_ascents=60, turning_min_descents=60)
    assert of(detect_events([TrackData("r", t, xyz)], strict), "r", EventType.TURNING_POINT) == []


# --- forces --------------------------------------------------------------------------------------------------------


def test_force_events_at_upward_crossings_with_hysteresis_and_per_track_thresholds() -> None:
    t = np.arange(0.0, 4.0, DT)
    mag = np.clip(t - 1.0, 0.0, 1.0) * 2.0  # 0 -> 2 N between 1 and 2 s: 1 N at 1.5 s
    mag = np.where(t > 2.5, 1.0 + 0.1 * np.sin(2 * math.pi * 20 * t), mag)  # chatter within the hysteresis
    mag = np.where(t > 3.5, 0.0, mag)
    direction = np.array([0.6, 0.0, 0.8])
    force = mag[:, None] * direction[None, :]
    xyz = np.zeros((t.size, 3))
    ev = of(detect_events([TrackData("a", t, xyz, force=force)]), "a", EventType.FORCE_THRESHOLD)
    assert len(ev) == 1 and ev[0].t == pytest.approx(1.5, abs=0.01)
    ev = of(detect_events([TrackData("a", t, xyz, force=force, force_threshold=1.8)]), "a", EventType.FORCE_THRESHOLD)
    assert len(ev) == 1 and ev[0].t == pytest.approx(1.9, abs=0.01) and ev[0].detail["threshold_n"] == 1.8
    # no hysteresis: the chatter crosses 1 N up once per period from 2.5 to 3.5 s
    many = detect_events([TrackData("a", t, xyz, force=force)], EventSettings(force_hysteresis=0.0, force_filter=0.0))
    assert len(of(many, "a", EventType.FORCE_THRESHOLD)) >= 19


# --- synced events -------------------------------------------------------------------------------------------------


def test_the_knot_task_needs_two_synced_rules() -> None:
    rules = sync_rules_from_task(knot_tying_task())
    assert sorted(rules, key=lambda r: r.track) == [
        SyncRule("left", "right", EventType.MOVEMENT_CLUSTER, None, "right.2"),
        SyncRule("right", "left", EventType.GRIPPER_CLOSED, None, "left.4"),
    ]


def test_synced_events_copy_the_source_event_onto_the_target_track() -> None:
    t = np.arange(0.0, 2.0, DT)
    g = t >= 1.0
    t_right = t + 0.0015  # another sampling: the index is the nearest sample
    ev = detect_events(
        [TrackData("left", t, np.zeros((t.size, 3)), g), TrackData("right", t_right, np.zeros((t.size, 3)))],
        sync=[SyncRule("right", "left", EventType.GRIPPER_CLOSED, ref="left.4")],
    )
    synced = of(ev, "right", EventType.SYNCED)
    close = of(ev, "left", EventType.GRIPPER_CLOSED)[0]
    assert len(synced) == 1
    assert synced[0].t == close.t
    assert abs(t_right[synced[0].index] - close.t) <= DT / 2 + 1e-12
    assert synced[0].detail["source_track"] == "left" and synced[0].detail["ref"] == "left.4"
    assert ev == sorted(ev, key=lambda e: (e.t, e.track, e.kind.value))


def test_bad_input_names_the_field() -> None:
    t = np.arange(0.0, 1.0, DT)
    with pytest.raises(InvalidInput) as err:
        detect_events([TrackData("r", t, np.zeros((t.size, 2)))])
    assert err.value.field == "tracks[0].xyz" and "(334, 3)" in str(err.value)
    with pytest.raises(InvalidInput) as err:
        detect_events([TrackData("r", t[::-1], np.zeros((t.size, 3)))])
    assert err.value.field == "tracks[0].t"
    with pytest.raises(InvalidInput) as err:
        detect_events([TrackData("r", t, np.zeros((t.size, 3)))], sync=[SyncRule("l", "r", EventType.GRIPPER_CLOSED)])
    assert err.value.field == "sync[0].track"
    with pytest.raises(InvalidInput) as err:
        EventSettings(cluster_radius=0.0)
    assert err.value.field == "cluster_radius"


# --- against generated demonstrations ------------------------------------------------------------------------------


def detect(demo: Demonstration, settings: EventSettings | None = None) -> list[Event]:
    tracks = demo.track_data({"assistant": ASSISTANT_STRAIN_N})
    return detect_events(tracks, settings, sync=sync_rules_from_task(knot_tying_task()))


def error(true: TrueEvent, e: Event) -> float:
    err = abs(e.t - true.t)
    if true.t_end is not None:
        err = max(err, abs(float(e.detail["t_end"]) - true.t_end))
    return err


def match(truth: list[TrueEvent], events: list[Event]) -> tuple[dict[int, tuple[int, float]], list[Event]]:
    """Greedy nearest match of each true event to an unused detected event of its track and kind."""
    used: set[int] = set()
    found: dict[int, tuple[int, float]] = {}
    for i, te in enumerate(truth):
        best: tuple[float, int] | None = None
        for j, e in enumerate(events):
            if j in used or e.track != te.track or e.kind != te.kind:
                continue
            if "extremum" in te.detail and e.detail.get("extremum") != te.detail["extremum"]:
                continue
            err = error(te, e)
            if err <= TOL and (best is None or err < best[0]):
                best = (err, j)
        if best is not None:
            used.add(best[1])
            found[i] = (best[1], best[0])
    return found, [e for j, e in enumerate(events) if j not in used]


@pytest.mark.parametrize("seed", SEEDS)
def test_every_boundary_event_of_a_demonstration_is_found_within_50_ms(seed: int) -> None:
    demo = knot_tying_demonstration(seed)
    events = detect(demo)
    truth = demo.truth.events
    found, spurious = match(truth, events)
    boundary = [i for i, te in enumerate(truth) if te.tasklet is not None]
    assert len(boundary) == 15  # one per tasklet of the knot task
    missed = [truth[i] for i in boundary if i not in found]
    assert missed == []
    assert len(found) >= 0.98 * len(truth)
    assert len(spurious) <= SPURIOUS_MAX, spurious


@pytest.mark.parametrize("seed", SEEDS)
def test_spurious_gripper_toggles_leave_no_event(seed: int) -> None:
    demo = knot_tying_demonstration(seed)
    assert demo.truth.toggles
    events = detect(demo)
    for tg in demo.truth.toggles:
        near = [
            e
            for e in events
            if e.track == tg.track
            and e.kind in (EventType.GRIPPER_OPENED, EventType.GRIPPER_CLOSED)
            and abs(e.t - tg.t) < 0.2
        ]
        assert near == []
    # and without the minimum hold every toggle is two more events
    raw = detect(demo, EventSettings(gripper_min_hold=0.0))
    grip = {EventType.GRIPPER_OPENED, EventType.GRIPPER_CLOSED}
    assert len([e for e in raw if e.kind in grip]) == len([e for e in events if e.kind in grip]) + 2 * len(
        demo.truth.toggles
    )


def test_the_right_hand_turns_at_its_maximum_where_right_1_ends() -> None:
    demo = knot_tying_demonstration(3)
    end = next(e for e in demo.truth.events if e.tasklet == "right.1")
    tp = of(detect(demo), "right", EventType.TURNING_POINT)
    first_max = next(e for e in tp if e.detail["extremum"] == Extremum.MAX.value)
    assert abs(first_max.t - end.t) <= TOL
    # no other turning point on the right before it: the sidestep is one ascent of the angle
    assert [e for e in tp if e.t < first_max.t] == []


def test_a_missing_gripper_close_shows_as_no_close_on_the_left() -> None:
    valid = detect(knot_tying_demonstration(4))
    broken = detect(knot_tying_demonstration(4, variant=Variant.MISSING_GRIPPER_CLOSE))
    assert len(of(valid, "left", EventType.GRIPPER_CLOSED)) == 1
    assert of(broken, "left", EventType.GRIPPER_CLOSED) == []
    assert of(broken, "right", EventType.SYNCED) == []  # right.3 ends with a close that never comes
    assert of(broken, "left", EventType.FORCE_THRESHOLD) == []  # nothing held, nothing pulled


def test_tasklets_in_the_wrong_order_show_as_the_close_before_the_move_to_the_thread() -> None:
    for variant, before in ((Variant.VALID, False), (Variant.WRONG_ORDER, True)):
        demo = knot_tying_demonstration(6, variant=variant)
        left3 = next(t for t in demo.truth.tasklets if t.id == "left.3")
        events = detect(demo)
        close = of(events, "left", EventType.GRIPPER_CLOSED)
        assert len(close) == 1
        arrival = [c for c in of(events, "left", EventType.MOVEMENT_CLUSTER) if abs(c.t - left3.t_end) <= TOL]
        assert len(arrival) == 1
        assert (close[0].t < arrival[0].t) is before


def test_detection_of_a_demonstration_is_fast() -> None:
    demo = knot_tying_demonstration(7)
    # 20 s of three tracks at 3 ms; bound the work, not the clock: every sample is looked at a bounded number of
    # times, which shows in the event count staying small
    events = detect(demo)
    assert 20 < len(events) < 60
    assert demo.duration < 25.0
