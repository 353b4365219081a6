"""The demonstration pipeline (thesis 5.7, steps 1-4) and the knowledge base built from it (5.7.3, 6.2)."""

from __future__ import annotations

import json
import math
from functools import cache

import numpy as np
import pytest

from services.skill_learning.core.builtin_tasks import knot_tying_task
from services.skill_learning.core.demonstration import Demonstration, Variant, cell_jaws, knot_tying_demonstration
from services.skill_learning.core.features import PlanarFeatures
from services.skill_learning.core.knowledge import KB_FORMAT, DemonstrationFeatures, knowledge_base
from services.skill_learning.core.pipeline import PipelineResult, crop_tracks, run_pipeline
from services.skill_learning.core.tasks import EventType, Task, TaskletType
from shared.cell import load_cell
from shared.errors import DemonstrationRejected, InvalidInput

TOL = 0.05  # s, the tolerance for primitive boundaries


@cache
def demo(seed: int, variant: Variant = Variant.VALID) -> Demonstration:
    return knot_tying_demonstration(seed, variant=variant)


@cache
def result(seed: int) -> PipelineResult:
    return run_pipeline(knot_tying_task(), demo(seed).track_data())


@pytest.mark.parametrize("seed", [0, 1])
def test_valid_demonstrations_give_every_primitive_within_50_ms(seed: int) -> None:
    r = result(seed)
    task = knot_tying_task()
    truth = {t.id: t for t in demo(seed).truth.tasklets}
    assert [p.tasklet for p in r.primitives] == [t.id for tr in task.tracks for t in tr.tasklets]
    assert len(r.primitives) == 15
    for p in r.primitives:
        assert abs(p.t_start - truth[p.tasklet].t_start) < TOL, p.tasklet
        assert abs(p.t_end - truth[p.tasklet].t_end) < TOL, p.tasklet
    # step 2 keeps every event point of a track as an interpolation point
    for tr in r.tracks:
        idx = sorted({e.index for e in r.events if e.track == tr.name})
        np.testing.assert_array_equal(r.smoothed[tr.name][idx], np.asarray(tr.xyz)[idx])
        assert not np.array_equal(r.smoothed[tr.name], np.asarray(tr.xyz))  # and smooths the rest
    # synced events of the second pass are there (the left hand's sync to the right's winding)
    assert any(e.kind is EventType.SYNCED and e.track == "left" for e in r.events)
    body = json.loads(json.dumps(r.to_json(), allow_nan=False))
    assert [p["tasklet"] for p in body["primitives"]] == list(body["features"])
    assert body["offsets"] == {"right": 0, "left": 0, "assistant": 0}
    assert len(body["events"]) == len(r.events)


def test_a_demonstration_laid_out_for_the_jaws_ends_gives_every_primitive_within_50_ms() -> None:
    """The knot as the cell records it when the jaws' ends tie it (the knots bench's demonstrations)."""
    d = knot_tying_demonstration(0, jaws=cell_jaws(load_cell("aramis")))
    r = run_pipeline(knot_tying_task(), d.track_data())
    truth = {t.id: t for t in d.truth.tasklets}
    assert len(r.primitives) == 15
    for p in r.primitives:
        assert abs(p.t_start - truth[p.tasklet].t_start) < TOL, p.tasklet
        assert abs(p.t_end - truth[p.tasklet].t_end) < TOL, p.tasklet


@pytest.mark.parametrize(
    ("variant", "reason"),
    [
        (Variant.MISSING_GRIPPER_CLOSE, "no_event"),
        (Variant.WRONG_ORDER, "only_earlier_event"),
        (Variant.NOT_PLANAR, "not_planar"),
    ],
)
def test_invalid_variants_are_rejected_at_their_tasklet(variant: Variant, reason: str) -> None:
    d = demo(1, variant)
    with pytest.raises(DemonstrationRejected) as err:
        run_pipeline(knot_tying_task(), d.track_data())
    assert d.truth.defect_tasklet is not None
    assert err.value.field == d.truth.defect_tasklet
    assert err.value.details["reason"] == reason
    assert d.truth.defect_tasklet in err.value.message


def test_a_time_range_keeps_the_boundaries_and_points_into_the_full_track() -> None:
    d = demo(0)
    truth = {t.id: t for t in d.truth.tasklets}
    full = d.track_data()
    cut, offsets = crop_tracks(full, 0.1, float(d.tracks["right"].t[-1]) - 0.05)
    assert all(off > 0 for off in offsets.values())
    r = run_pipeline(knot_tying_task(), cut, offsets=offsets)
    assert r.offsets == offsets
    t_full = {tr.name: np.asarray(tr.t) for tr in full}
    for p in r.primitives:
        assert abs(p.t_end - truth[p.tasklet].t_end) < TOL, p.tasklet
        # offset + index is the sample of the full track at the primitive's end
        assert t_full[p.track][offsets[p.track] + p.end] == p.t_end


def test_bad_input_names_the_field() -> None:
    full = demo(0).track_data()
    with pytest.raises(InvalidInput) as err:
        crop_tracks(full, 5.0, 4.0)
    assert err.value.field == "t_end"
    with pytest.raises(InvalidInput) as err:
        crop_tracks(full, math.inf, None)
    assert err.value.field == "t_start"
    with pytest.raises(InvalidInput) as err:
        crop_tracks(full, 1.0, 1.001)  # under 2 samples
    assert err.value.field == "t_start"
    with pytest.raises(InvalidInput) as err:
        run_pipeline(knot_tying_task(), full[:2])
    assert err.value.field == "tracks" and "assistant" in err.value.message


def source(demo_id: int, r: PipelineResult) -> DemonstrationFeatures:
    body = r.to_json()
    return DemonstrationFeatures(
        demonstration_id=demo_id,
        dataset_id=100 + demo_id,
        features=body["features"],
        streams={"right": "arm.arm1.measured_cp", "left": "arm.arm2.measured_cp", "assistant": "arm.arm3.measured_cp"},
        offsets={"right": 7, "left": 0, "assistant": 0},
    )


def test_knowledge_base_of_two_demonstrations() -> None:
    task = knot_tying_task()
    r0, r1 = result(0), result(1)
    kb = json.loads(json.dumps(knowledge_base(task, [source(1, r0), source(2, r1)]), allow_nan=False))
    assert kb["format"] == KB_FORMAT and kb["demonstrations"] == [1, 2]
    assert list(kb["tasklets"]) == [t.id for tr in task.tracks for t in tr.tasklets]
    for tid, entry in kb["tasklets"].items():
        assert entry["count"] == 2
        inst = entry["instances"]
        assert [i["demonstration_id"] for i in inst] == [1, 2] and [i["dataset_id"] for i in inst] == [101, 102]
        off = 7 if entry["track"] == "right" else 0
        assert inst[0]["sample_start"] == off + r0.decomposition[tid].start
        assert inst[1]["sample_end"] == off + r1.decomposition[tid].end
        assert inst[0]["stream"].endswith(".measured_cp")
    # linear and force parameters are averages: the mean end of a linear move lies between the two demos' clean
    # paths' ends (within the tremor), and the force maxima average to the mean of the two magnitudes
    clean = {s: demo(s).tracks for s in (0, 1)}
    for tid in ("left.1", "right.5", "assistant.2"):
        mean = np.asarray(kb["tasklets"][tid]["mean"]["end_position"])
        ends = [clean[s][r.decomposition[tid].track].clean_xyz[r.decomposition[tid].end] for s, r in ((0, r0), (1, r1))]
        assert np.linalg.norm(mean - (ends[0] + ends[1]) / 2) < 0.3e-3, tid
        d0, d1 = (r.decomposition[tid].duration for r in (r0, r1))
        assert kb["tasklets"][tid]["mean"]["duration"] == pytest.approx((d0 + d1) / 2)
    for tid in ("right.4", "left.5", "assistant.1"):
        m = kb["tasklets"][tid]["mean"]
        f = [np.asarray(r.to_json()["features"][tid]["max_force"]) for r in (r0, r1)]
        assert m["max_force"] == pytest.approx(list((f[0] + f[1]) / 2))
        assert 0.9 < float(np.linalg.norm(m["max_force"])) < 3.1
    # 2-D: both demonstrations' windings, aligned onto the first by the SVD similarity
    for tid in ("right.1", "right.2"):
        entry = kb["tasklets"][tid]
        assert entry["type"] == "2d" and "mean" not in entry
        prims = entry["primitives"]
        assert len(prims) == 2 and all(p["aligned"] for p in prims)
        first = r0.features[tid]
        second = r1.features[tid]
        assert isinstance(first, PlanarFeatures) and isinstance(second, PlanarFeatures)
        np.testing.assert_allclose(prims[0]["path"], first.path, atol=1e-12)  # the reference maps onto itself
        a = np.asarray(prims[1]["path"])
        before = float(np.sqrt(np.mean(np.sum((second.path - first.path) ** 2, axis=1))))
        after = float(np.sqrt(np.mean(np.sum((a - first.path) ** 2, axis=1))))
        assert after <= before and after == pytest.approx(prims[1]["alignment"]["rms"])
        assert after < 1.0e-3  # the same winding, to within a millimetre
        assert np.asarray(entry["mean_path"]) == pytest.approx((first.path + a) / 2)


def sync_tasklet(task: Task) -> str:
    ids = [t.id for tr in task.tracks for t in tr.tasklets if t.type is TaskletType.SYNCHRONIZED]
    assert len(ids) == 1  # the built-in knot has one: the left hand following the right's winding
    return str(ids[0])


def test_knowledge_base_fits_the_synchronization_mapping_over_the_demonstrations() -> None:
    task = knot_tying_task()
    tid = sync_tasklet(task)
    results = [result(s) for s in (0, 1, 2)]
    kb = json.loads(
        json.dumps(knowledge_base(task, [source(i + 1, r) for i, r in enumerate(results)]), allow_nan=False)
    )
    m = kb["tasklets"][tid]["mapping"]
    assert kb["tasklets"][tid]["mapping_reason"] is None
    assert m["frame"] == "displacement_from_span_start" and m["demonstrations"] == 3
    # the generator's left hand follows the right's displacement linearly: the affine map is kept, with a
    # held-out error at the tremor's level, and the network was trained and compared
    assert m["kind"] == "affine" and m["network"] is not None
    assert m["affine_error"] < 0.5e-3 and m["network_error"] >= 0.8 * m["affine_error"]
    # applied to a demonstration's partner displacements, the map gives that demonstration's own follower
    # displacements (the affine map of its own features, fitted on absolute points, would too)
    aff = np.asarray(m["affine"]["matrix"])
    for r in results:
        f = r.to_json()["features"][tid]
        p, q = np.asarray(f["partner_path"]), np.asarray(f["track_path"])
        pred = (p - p[0]) @ aff[:, :3].T + aff[:, 3]
        assert float(np.sqrt(np.mean(np.sum((pred - (q - q[0])) ** 2, axis=1)))) < 0.5e-3
    # two demonstrations: no network to hold one out for
    two = knowledge_base(task, [source(1, results[0]), source(2, results[1])])["tasklets"][tid]["mapping"]
    assert two["kind"] == "affine" and two["network"] is None and "fewer than" in two["reason"]
    # the same demonstrations, the same knowledge base
    assert knowledge_base(task, [source(i + 1, r) for i, r in enumerate(results)])["tasklets"][tid]["mapping"] == m


def test_knowledge_base_learns_a_dependency_the_affine_map_cannot_express() -> None:
    """The follower's stored points replaced by a radial bulge of the partner's: the network is chosen, so the
    knowledge base really fits the stored pairs."""
    task = knot_tying_task()
    tid = sync_tasklet(task)
    sources = []
    for i, seed in enumerate((0, 1, 2, 3)):
        feats = {k: dict(v) for k, v in result(seed).to_json()["features"].items()}
        p = np.asarray(feats[tid]["partner_path"])
        d = p - p.mean(axis=0)
        r = np.linalg.norm(d[:, :2], axis=1)
        push = 0.006 * np.sin(math.pi * r / max(float(r.max()), 1e-6))
        q = p + np.column_stack([push * d[:, 0] / np.maximum(r, 1e-9), push * d[:, 1] / np.maximum(r, 1e-9), push])
        feats[tid]["track_path"] = q.tolist()
        sources.append(DemonstrationFeatures(i + 1, 100 + i, feats))
    m = knowledge_base(task, sources)["tasklets"][tid]["mapping"]
    assert m["kind"] == "network", m["reason"]
    assert m["network_error"] < 0.8 * m["affine_error"]


def test_knowledge_base_without_stored_paths_names_why_there_is_no_mapping() -> None:
    task = knot_tying_task()
    tid = sync_tasklet(task)
    feats = {k: dict(v) for k, v in result(0).to_json()["features"].items()}
    del feats[tid]["partner_path"]
    entry = knowledge_base(task, [DemonstrationFeatures(1, 2, feats), source(2, result(1))])["tasklets"][tid]
    assert entry["mapping"] is None and "demonstration 1 of 2" in entry["mapping_reason"]
    assert entry["mean"]["duration"] is not None  # the averages are still there


def test_knowledge_base_without_demonstrations_and_with_missing_features() -> None:
    task = knot_tying_task()
    kb = knowledge_base(task, [])
    assert kb["demonstrations"] == [] and all(e["count"] == 0 for e in kb["tasklets"].values())
    broken = source(1, result(0))
    feats = dict(broken.features)
    del feats["left.4"]
    with pytest.raises(InvalidInput) as err:
        knowledge_base(task, [DemonstrationFeatures(1, 2, feats)])
    assert err.value.field == "left.4"
