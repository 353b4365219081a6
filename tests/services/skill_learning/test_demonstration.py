"""The knot-tying demonstration generator (thesis 5.6, 5.7) and its data set in the store."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from services.skill_learning import demo_store, repository
from services.skill_learning.core.builtin_tasks import ASSISTANT_STRAIN_N, knot_tying_task
from services.skill_learning.core.demonstration import (
    SAMPLE_PERIOD,
    WORK_POINT,
    Demonstration,
    GroundTruth,
    TrackSamples,
    Variant,
    cell_jaws,
    knot_tying_demonstration,
)
from services.skill_learning.core.tasks import EventType
from shared.cell import load_cell
from shared.db import engine_from_url, session_factory
from shared.errors import InvalidInput
from shared.store.migrate import aupgrade


@pytest.fixture(scope="module")
def demo() -> Demonstration:
    return knot_tying_demonstration(11)


def planarity(xyz: np.ndarray) -> float:
    """RMS distance of points (N, 3) from their total-least-squares plane."""
    c = xyz - xyz.mean(axis=0)
    return float(np.linalg.svd(c, compute_uv=False)[-1] / math.sqrt(xyz.shape[0]))


def section(s: TrackSamples, t0: float, t1: float) -> np.ndarray:
    return s.clean_xyz[(s.t >= t0) & (s.t <= t1)]


def test_a_seed_makes_it_reproducible() -> None:
    a, b, c = knot_tying_demonstration(3), knot_tying_demonstration(3), knot_tying_demonstration(4)
    for k in a.tracks:
        np.testing.assert_array_equal(a.tracks[k].xyz, b.tracks[k].xyz)
        np.testing.assert_array_equal(a.tracks[k].gripper, b.tracks[k].gripper)
        np.testing.assert_array_equal(a.tracks[k].force, b.tracks[k].force)
    assert a.truth.to_json() == b.truth.to_json()
    assert a.truth.to_json() != c.truth.to_json()


def test_three_tracks_at_the_gateway_rate_in_the_working_area(demo: Demonstration) -> None:
    assert list(demo.tracks) == ["right", "left", "assistant"]
    for s in demo.tracks.values():
        assert np.allclose(np.diff(s.t), SAMPLE_PERIOD)
        assert s.xyz.shape == (s.t.size, 3) and s.force.shape == (s.t.size, 3) and s.gripper.shape == (s.t.size,)
        # a few centimetres around the working point, above the tissue (y = 0.90 m)
        assert np.max(np.linalg.norm(s.xyz - np.array(WORK_POINT), axis=1)) < 0.06
        assert np.min(s.xyz[:, 1]) > 0.90
    # the right hand starts on the right of the left one, as the ports are placed
    assert demo.tracks["right"].xyz[0, 0] > demo.tracks["left"].xyz[0, 0]


def test_tremor_is_8_to_12_hz_and_a_fraction_of_a_millimetre(demo: Demonstration) -> None:
    for k in ("right", "left"):
        s = demo.tracks[k]
        d = s.xyz - s.clean_xyz
        assert np.max(np.abs(d)) < 0.5e-3
        spectrum = np.abs(np.fft.rfft(d[:, 0]))
        f = np.fft.rfftfreq(d.shape[0], SAMPLE_PERIOD)
        peak = f[np.argmax(spectrum[1:]) + 1]
        assert 8.0 <= peak <= 12.0
    # the assistant is a program: sensor noise only
    a = demo.tracks["assistant"]
    assert np.std(a.xyz - a.clean_xyz) < 0.05e-3


def test_the_truth_follows_the_task_tasklet_by_tasklet(demo: Demonstration) -> None:
    task = knot_tying_task()
    truth = demo.truth
    for track in task.tracks:
        mine = [t for t in truth.tasklets if t.track == track.manipulator]
        assert [t.id for t in mine] == [t.id for t in track.tasklets]
        assert mine[0].t_start == 0.0
        for a, b in itertools.pairwise(mine):
            assert a.t_end == b.t_start and a.t_start < a.t_end
    for tasklet in (t for track in task.tracks for t in track.tasklets):
        ends = [e for e in truth.events if e.tasklet == tasklet.id]
        assert len(ends) == 1, tasklet.id
        assert ends[0].kind == tasklet.event.type
        assert ends[0].t == next(t.t_end for t in truth.tasklets if t.id == tasklet.id)
        if tasklet.event.extremum is not None:
            assert ends[0].detail["extremum"] == tasklet.event.extremum.value
    end = {t.id: t.t_end for t in truth.tasklets}
    # relations of the task, on the end events
    assert end["left.1"] < end["right.1"] < end["right.2"] < end["assistant.1"] < end["left.3"]
    assert end["left.3"] < end["assistant.2"] < end["left.4"] < end["assistant.3"] < end["right.4"]
    assert abs(end["right.4"] - end["left.5"]) <= 0.01
    assert end["right.3"] == end["left.4"] and end["left.2"] == end["right.2"]


def test_grippers_and_forces_match_the_truth(demo: Demonstration) -> None:
    truth = demo.truth
    toggled = {tg.track for tg in truth.toggles}
    for k, s in demo.tracks.items():
        g = s.gripper.copy()
        for tg in truth.toggles:  # undo the spurious toggles
            if tg.track == k:
                span = (s.t >= tg.t) & (s.t < tg.t + tg.duration)
                g[span] = ~g[span]
        changes = s.t[np.nonzero(np.diff(g.astype(int)))[0] + 1]
        kinds = {EventType.GRIPPER_OPENED, EventType.GRIPPER_CLOSED}
        assert list(changes) == [e.t for e in truth.events_of(k) if e.kind in kinds]
    assert toggled and all(0.0 < tg.duration < 0.1 for tg in truth.toggles)
    assert demo.tracks["right"].gripper[0] and demo.tracks["assistant"].gripper[0]
    assert not demo.tracks["left"].gripper[0]
    # the assistant strains to the task's threshold; the hands pull 2-3 N while tightening
    strain = truth.events_of("assistant", EventType.FORCE_THRESHOLD)[0]
    a = demo.tracks["assistant"]
    f = np.linalg.norm(a.force, axis=1)
    near = np.abs(a.t - strain.t) < 0.05
    assert np.min(f[near]) < ASSISTANT_STRAIN_N < np.max(f[near])
    for k in ("right", "left"):
        peak = np.max(np.linalg.norm(demo.tracks[k].force, axis=1))
        assert 1.9 < peak < 3.2
        opened = next(e for e in truth.events_of(k, EventType.GRIPPER_OPENED))
        late = demo.tracks[k].t > opened.t + 0.1
        assert np.max(np.linalg.norm(demo.tracks[k].force[late], axis=1)) < 0.2


def test_the_winding_is_planar_and_loops_around_the_left_tip(demo: Demonstration) -> None:
    tt = {t.id: t for t in demo.truth.tasklets}
    r, left = demo.tracks["right"], demo.tracks["left"]
    w = tt["right.2"]
    assert planarity(section(r, w.t_start, w.t_end)) < 0.1e-3
    # the right tip turns around the left tip: the angle of right - left about z sweeps more than a full turn
    sel = (r.t >= tt["right.1"].t_start) & (r.t <= w.t_end)
    rel = r.clean_xyz[sel] - left.clean_xyz[sel]
    sweep = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    assert sweep[-1] - sweep[0] > 2 * math.pi


def test_the_invalid_variants_carry_their_defect() -> None:
    missing = knot_tying_demonstration(2, variant=Variant.MISSING_GRIPPER_CLOSE)
    assert not np.any(missing.tracks["left"].gripper & ~_toggles(missing, "left"))
    assert missing.truth.events_of("left", EventType.GRIPPER_CLOSED) == []
    assert missing.truth.defect_tasklet == "left.4"

    wrong = knot_tying_demonstration(2, variant=Variant.WRONG_ORDER)
    close = wrong.truth.events_of("left", EventType.GRIPPER_CLOSED)
    left3 = next(t for t in wrong.truth.tasklets if t.id == "left.3")
    assert len(close) == 1 and close[0].t < left3.t_end and close[0].tasklet is None

    flat = knot_tying_demonstration(2)
    bent = knot_tying_demonstration(2, variant=Variant.NOT_PLANAR)
    w = next(t for t in bent.truth.tasklets if t.id == "right.2")
    assert planarity(section(flat.tracks["right"], w.t_start, w.t_end)) < 0.1e-3
    assert planarity(section(bent.tracks["right"], w.t_start, w.t_end)) > 2e-3
    assert bent.truth.defect_tasklet == "right.2"


def _toggles(demo: Demonstration, track: str) -> np.ndarray:
    s = demo.tracks[track]
    mask = np.zeros(s.t.shape, dtype=bool)
    for tg in demo.truth.toggles:
        if tg.track == track:
            mask |= (s.t >= tg.t) & (s.t < tg.t + tg.duration)
    return mask


def test_a_rigid_transform_moves_positions_and_forces() -> None:
    c, s = math.cos(0.4), math.sin(0.4)
    T = np.array([[c, 0, s, 0.01], [0, 1, 0, -0.02], [-s, 0, c, 0.03], [0, 0, 0, 1.0]])
    a, b = knot_tying_demonstration(5), knot_tying_demonstration(5, transform=T)
    for k in a.tracks:
        np.testing.assert_allclose(b.tracks[k].xyz, a.tracks[k].xyz @ T[:3, :3].T + T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(b.tracks[k].force, a.tracks[k].force @ T[:3, :3].T, atol=1e-12)
    with pytest.raises(InvalidInput) as err:
        knot_tying_demonstration(5, transform=np.diag([2.0, 1.0, 1.0, 1.0]))
    assert err.value.field == "transform"
    with pytest.raises(InvalidInput) as err:
        knot_tying_demonstration(5, variant="tangled")
    assert err.value.field == "variant"


def test_the_truth_survives_json(demo: Demonstration) -> None:
    back = GroundTruth.from_json(demo.truth.to_json())
    assert back == demo.truth
    with pytest.raises(InvalidInput):
        GroundTruth.from_json({"format": "something else"})


async def test_the_demonstration_round_trips_through_the_store(db_url: str, demo: Demonstration) -> None:
    await aupgrade(db_url)
    engine = engine_from_url(db_url)
    sessions = session_factory(engine)
    try:
        async with sessions() as session, session.begin():
            ds = await demo_store.store_demonstration(session, demo, name="knot 11")
            dataset_id = ds.id
        async with sessions() as session:
            keys = {s.key for s in await repository.dataset_streams(session, dataset_id=dataset_id)}
            arms = {"right": "arm1", "left": "arm2", "assistant": "arm3"}  # the ARAMIS cell's ports
            for arm in arms.values():
                assert {f"arm.{arm}.measured_cp", f"arm.{arm}.gripper", f"arm.{arm}.measured_cf"} <= keys
            cp = await repository.read_samples(session, dataset_id=dataset_id, stream="arm.arm1.measured_cp")
            q = cp.values[:, 3:7]
            assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
            # the tip's x-axis points along the shaft, away from the port
            port = np.array(next(p.position for p in load_cell("aramis").ports if p.name == "right"))
            w, x, y, z = q[0]
            x_axis = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
            shaft = cp.values[0, :3] - port
            assert np.dot(x_axis, shaft / np.linalg.norm(shaft)) == pytest.approx(1.0, abs=1e-9)
            tracks, truth = await demo_store.read_demonstration(session, dataset_id=dataset_id)
        assert truth == demo.truth
        assert [t.name for t in tracks] == ["right", "left", "assistant"]
        for tr in tracks:
            s = demo.tracks[tr.name]
            np.testing.assert_array_equal(tr.t, s.t)
            np.testing.assert_array_equal(tr.xyz, s.xyz)
            np.testing.assert_array_equal(tr.gripper, s.gripper)
            np.testing.assert_array_equal(tr.force, s.force)
    finally:
        await engine.dispose()


def test_the_export_file_is_what_the_importer_validates(demo: Demonstration) -> None:
    parsed = repository.parse_npz(demo_store.demonstration_npz(demo, name="knot"))
    assert parsed.meta["dataset"]["program"] == demo_store.PROGRAM
    assert GroundTruth.from_json(json.loads(parsed.meta["dataset"]["notes"])) == demo.truth
    cols, t, _ = parsed.streams["arm.arm2.gripper"]
    assert cols == ["closed"]
    # a sample at the start and one per change, as the gateway publishes the gripper
    g = demo.tracks["left"].gripper
    assert t.size == 1 + int(np.count_nonzero(np.diff(g.astype(int))))


def _peak_speed(s: TrackSamples) -> float:
    return float(np.max(np.linalg.norm(np.diff(s.clean_xyz, axis=0), axis=1)) / SAMPLE_PERIOD)


def test_hesitation_stretches_the_waits_and_keeps_the_moves() -> None:
    quick = knot_tying_demonstration(5)
    slow = knot_tying_demonstration(5, hesitation=3.0)
    # the initial rest (0.3-0.5 s) and the final one (0.6-0.9 s) alone grow by at least 2 x 0.9 s
    assert slow.duration - quick.duration >= 2.0 * 0.9
    for k in quick.tracks:
        # the same moves at the same speeds, only further apart
        assert _peak_speed(slow.tracks[k]) == pytest.approx(_peak_speed(quick.tracks[k]), rel=1e-3)
    left = slow.tracks["left"]
    still = left.t < 3.0 * 0.3
    assert np.all(left.clean_xyz[still] == left.clean_xyz[0])
    assert [t.id for t in slow.truth.tasklets] == [t.id for t in quick.truth.tasklets]
    ends = [t.t_end for t in slow.truth.tasklets]
    assert all(b > a for a, b in itertools.pairwise(ends[:5]))  # the right track's tasklets stay in order


def test_laid_out_for_the_jaws_ends_the_recorded_tips_are_the_jaws_bases_behind_the_same_story() -> None:
    """With the cell's ports and jaw lengths, each recorded clean tip is V of a straight instrument whose jaws' end
    is where the default layout puts the tip: V + jaw_length (V - port) / |V - port| gives the default back, except
    for the two places the layout changes (module docstring): the right's winding and the left's grab."""
    jaws = cell_jaws(load_cell("aramis"))
    plain = knot_tying_demonstration(4)
    based = knot_tying_demonstration(4, jaws=jaws)
    # the right's winding is another one from its start, and the left follows it from the turning point on
    follows = next(x.t_start for x in based.truth.tasklets if x.id == "left.2")
    until = {"assistant": np.inf, "left": follows - 0.01, "right": 0.2}
    for k, (port, length) in jaws.items():
        same = based.tracks[k].t < until[k]
        v = based.tracks[k].clean_xyz[same]
        d = v - np.asarray(port)
        ends = v + length * d / np.linalg.norm(d, axis=1, keepdims=True)
        np.testing.assert_allclose(ends, plain.tracks[k].clean_xyz[same], atol=1e-12)
        gap = np.linalg.norm(v - plain.tracks[k].clean_xyz[same], axis=1)
        np.testing.assert_allclose(gap, length, rtol=1e-9)  # a jaw's length behind, all along
    # the same story: the pipeline's test finds every primitive of it where its truth says (test_pipeline.py)
    assert [x.id for x in based.truth.tasklets] == [x.id for x in plain.truth.tasklets]


def test_jaws_must_name_every_track_with_a_port_and_a_length() -> None:
    jaws = cell_jaws(load_cell("aramis"))
    with pytest.raises(InvalidInput) as e:
        knot_tying_demonstration(0, jaws={k: v for k, v in jaws.items() if k != "left"})
    assert e.value.field == "jaws"
    with pytest.raises(InvalidInput) as e:
        knot_tying_demonstration(0, jaws={**jaws, "right": ([0.0, 1.0], 0.012)})
    assert e.value.field == "jaws.right"
    with pytest.raises(InvalidInput) as e:
        knot_tying_demonstration(0, jaws={**jaws, "assistant": (jaws["assistant"][0], -0.01)})
    assert e.value.field == "jaws.assistant"


def test_hesitation_is_checked() -> None:
    for bad in (0.5, math.nan, math.inf):
        with pytest.raises(InvalidInput) as err:
            knot_tying_demonstration(0, hesitation=bad)
        assert err.value.field == "hesitation"
