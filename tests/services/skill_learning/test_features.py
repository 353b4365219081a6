"""Feature extraction (thesis 5.7.3): planefit, the synchronized mapping, and features of generated demonstrations."""

from __future__ import annotations

import dataclasses
import json
import math
from functools import cache
from typing import Any

import numpy as np
import pytest

from services.skill_learning.core.builtin_tasks import knot_tying_task
from services.skill_learning.core.decomposition import Decomposition, decompose, force_thresholds_from_task
from services.skill_learning.core.demonstration import SYNC_GAIN, Demonstration, Variant, knot_tying_demonstration
from services.skill_learning.core.events import TrackData, detect_events, sync_rules_from_task
from services.skill_learning.core.features import (
    FeatureSettings,
    ForceFeatures,
    LinearFeatures,
    PlanarFeatures,
    SynchronizedFeatures,
    affine_transform,
    extract_features,
    features_to_json,
    planefit,
    similarity_transform,
)
from shared.errors import DemonstrationRejected, InvalidInput

SEEDS = [0, 1, 2]


def rotation(axis: list[float], angle: float) -> np.ndarray:
    k = np.asarray(axis, dtype=np.float64)
    k = k / np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def in_plane_frame(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def arc_on_plane(point: np.ndarray, normal: np.ndarray, n: int = 150) -> np.ndarray:
    """A counter-clockwise arc (seen from +normal) of 1.2 turns with a decaying radius: not a line, not symmetric."""
    u, v = in_plane_frame(normal)
    phi = np.linspace(0.0, 1.2 * 2 * math.pi, n)
    r = 0.02 * np.exp(-0.3 * phi)
    out: np.ndarray = point + (r * np.cos(phi))[:, None] * u + (r * np.sin(phi))[:, None] * v
    return out


def angle_between_lines(a: np.ndarray, b: np.ndarray) -> float:
    c = abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.acos(min(1.0, c))


def kabsch_2d_rms(a: np.ndarray, b: np.ndarray) -> float:
    """RMS distance between 2-D paths after the best proper rotation and translation of a onto b."""
    ac, bc = a - a.mean(axis=0), b - b.mean(axis=0)
    u, _, vt = np.linalg.svd(bc.T @ ac)
    d = np.diag([1.0, np.sign(np.linalg.det(u @ vt))])
    r = u @ d @ vt
    return float(np.sqrt(np.mean(np.sum((ac @ r.T - bc) ** 2, axis=1))))


# --- planefit ------------------------------------------------------------------------------------------------------


def test_planefit_recovers_a_tilted_plane_with_the_thesis_regression() -> None:
    # z = 0.3 x - 0.2 y + 0.05: 21° from horizontal, where eq. 5.14 is well-conditioned
    a, b, c = 0.3, -0.2, 0.05
    normal = np.array([-a, -b, 1.0])
    pts = arc_on_plane(np.array([0.01, 0.02, 0.3 * 0.01 - 0.2 * 0.02 + c]), normal)
    plane = planefit(pts)
    assert plane.method == "regression"
    assert plane.coefficients == pytest.approx((a, b, c), abs=1e-9)
    assert angle_between_lines(plane.normal, normal) < 1e-9
    assert plane.mse < 1e-20
    # the arc turns counter-clockwise seen from +normal, so that is the side the normal points to
    assert plane.normal @ normal > 0
    assert np.linalg.norm(plane.normal) == pytest.approx(1.0)
    assert np.cross(plane.u, plane.v) == pytest.approx(plane.normal, abs=1e-12)
    assert abs((pts - plane.point) @ plane.normal).max() < 1e-12


def test_planefit_of_a_plane_parallel_to_z_uses_tls() -> None:
    # the plane x + 0.5 y = 0.01 contains the z direction: z = a x + b y + c cannot describe it
    normal = np.array([1.0, 0.5, 0.0])
    rng = np.random.default_rng(3)
    pts = arc_on_plane(np.array([0.01, 0.0, 0.9]), normal) + rng.normal(0.0, 1e-6, (150, 3))
    plane = planefit(pts)
    assert plane.method == "tls"
    assert plane.condition_regression > 1e3 * plane.condition_tls
    assert angle_between_lines(plane.normal, normal) < 1e-3
    assert plane.mse < 1e-11  # the 1 µm noise
    # the thesis' regression alone fails: its directional distances (eq. 5.14) are millimetres on a plane that
    # holds every point within 1 µm, so its MSE would reject it, and its normal is off by 100 times more
    assert plane.coefficients is not None
    ra, rb, rc = plane.coefficients
    dz = pts[:, 2] - (ra * pts[:, 0] + rb * pts[:, 1] + rc)
    assert float(np.mean(dz**2)) > 1e6 * plane.mse
    assert angle_between_lines(np.array([-ra, -rb, 1.0]), normal) > 100 * angle_between_lines(plane.normal, normal)
    # exactly parallel (no noise): the regression's design is singular and TLS still finds the plane
    exact = planefit(arc_on_plane(np.array([0.01, 0.0, 0.9]), normal))
    assert exact.method == "tls" and angle_between_lines(exact.normal, normal) < 1e-9


def test_planefit_orientation_and_path_follow_the_geometry() -> None:
    normal = np.array([0.2, -0.4, 1.0])
    pts = arc_on_plane(np.array([0.0, 0.0, 0.1]), normal)
    fwd, back = planefit(pts), planefit(pts[::-1])
    # run backwards the arc turns clockwise: the normal flips
    assert fwd.normal == pytest.approx(-back.normal, abs=1e-9)
    # the 2-D coordinates keep the distances of the 3-D points
    q = fwd.coordinates(pts)
    assert np.linalg.norm(q[1:] - q[:-1], axis=1) == pytest.approx(np.linalg.norm(pts[1:] - pts[:-1], axis=1))
    # and the start -> end chord points along +u
    assert q[-1, 0] > q[0, 0]
    with pytest.raises(InvalidInput) as err:
        planefit(np.zeros((2, 3)))
    assert err.value.field == "points"


# --- similarity and affine maps ------------------------------------------------------------------------------------


@pytest.mark.parametrize("planar", [False, True])
def test_similarity_transform_recovers_rotation_scale_and_translation(planar: bool) -> None:
    rng = np.random.default_rng(7)
    src = rng.normal(0.0, 0.02, (60, 3))
    if planar:  # a 2-D primitive: its points span two directions only
        src[:, 2] = 0.0
    rot = rotation([0.3, -1.0, 0.4], 2.1)
    scale, trans = 0.7, np.array([0.1, -0.05, 0.9])
    dst = scale * src @ rot.T + trans
    sim = similarity_transform(src, dst)
    assert sim.rotation == pytest.approx(rot, abs=1e-10)
    assert sim.scale == pytest.approx(scale, rel=1e-10)
    assert sim.translation == pytest.approx(trans, abs=1e-12)
    assert sim.rms < 1e-14
    assert sim.apply(src) == pytest.approx(dst, abs=1e-14)
    aff = affine_transform(src, dst)
    assert aff.rms < 1e-14
    if not planar:
        assert aff.matrix[:, :3] == pytest.approx(scale * rot, abs=1e-10)


def test_a_mirror_image_gets_a_proper_rotation_and_the_affine_map_fits_it() -> None:
    rng = np.random.default_rng(8)
    src = rng.normal(0.0, 0.02, (60, 3)) * [1.0, 0.8, 0.5]
    mirror = np.diag([1.0, 1.0, -1.0])
    dst = src @ mirror.T + [0.0, 0.0, 0.1]
    sim = similarity_transform(src, dst)
    assert np.linalg.det(sim.rotation) == pytest.approx(1.0)
    assert sim.rotation @ sim.rotation.T == pytest.approx(np.eye(3), abs=1e-12)
    # the best rotation leaves the weakest direction (z, std 10 mm) flipped: a real residual remains
    assert sim.rms > 5e-3
    # a plain SVD without the sign correction would return the reflection itself
    u, _, vt = np.linalg.svd((dst - dst.mean(0)).T @ (src - src.mean(0)))
    assert np.linalg.det(u @ vt) == pytest.approx(-1.0)
    aff = affine_transform(src, dst)
    assert aff.rms < 1e-14
    assert aff.matrix[:, :3] == pytest.approx(mirror, abs=1e-10)


# --- generated demonstrations --------------------------------------------------------------------------------------


def run(demo: Demonstration, decomposition: Decomposition | None = None) -> tuple[Decomposition, list[TrackData]]:
    task = knot_tying_task()
    thr = force_thresholds_from_task(task)
    tracks = demo.track_data(thr)
    if decomposition is None:
        decomposition = decompose(task, tracks, detect_events(tracks, sync=sync_rules_from_task(task)))
    return decomposition, tracks


@cache
def pipeline(seed: int, variant: Variant = Variant.VALID) -> tuple[Demonstration, Decomposition, list[TrackData]]:
    demo = knot_tying_demonstration(seed, variant=variant)
    d, tracks = run(demo)
    return demo, d, tracks


def floats(x: Any) -> list[float]:
    if isinstance(x, dict):
        return [v for y in x.values() for v in floats(y)]
    if isinstance(x, list):
        return [v for y in x for v in floats(y)]
    if isinstance(x, float):
        return [x]
    return []


@pytest.mark.parametrize("seed", SEEDS)
def test_features_of_valid_demonstrations(seed: int) -> None:
    demo, d, tracks = pipeline(seed)
    task = knot_tying_task()
    f = extract_features(task, d, tracks)
    assert list(f) == [t.id for tr in task.tracks for t in tr.tasklets]
    body = features_to_json(f)
    text = json.dumps(body, allow_nan=False)  # JSON for the knowledge base, every number finite
    assert all(math.isfinite(v) for v in floats(json.loads(text)))
    for tid in f:
        assert body[tid]["tasklet"] == tid and body[tid]["start"] == d[tid].start and body[tid]["end"] == d[tid].end
    # 2-D: the winding lies in the x-y plane (normal along z); a true point of the path is on it
    for tid in ("right.1", "right.2"):
        p = f[tid]
        assert isinstance(p, PlanarFeatures)
        assert angle_between_lines(p.plane.normal, np.array([0.0, 0.0, 1.0])) < 0.01
        assert math.sqrt(p.mse) < 0.1e-3
        assert p.path.shape == (200, 2) and p.t.shape == (200,)
        assert p.t[0] == pytest.approx(d[tid].t_start) and p.t[-1] == pytest.approx(d[tid].t_end)
    # linear: the ends are the clean path's, within the tremor and noise
    clean = {k: s.clean_xyz for k, s in demo.tracks.items()}
    for tid in ("left.1", "left.3", "right.5", "assistant.2"):
        x = f[tid]
        assert isinstance(x, LinearFeatures)
        assert np.linalg.norm(x.start_position - clean[x.track][x.start]) < 0.3e-3
        assert np.linalg.norm(x.end_position - clean[x.track][x.end]) < 0.3e-3
        assert x.duration == pytest.approx(d[tid].duration)
    # force: the pull peaks at 2-3 N (generator); the strain ends when it crosses its 1 N threshold, so its
    # maximum is there, at the end
    for tid in ("right.4", "left.5"):
        x = f[tid]
        assert isinstance(x, ForceFeatures)
        assert 1.9 < float(np.linalg.norm(x.max_force)) < 3.1
        assert d[tid].t_start <= x.t_max_force <= d[tid].t_end
    strain = f["assistant.1"]
    assert isinstance(strain, ForceFeatures) and 0.95 < float(np.linalg.norm(strain.max_force)) < 1.1
    assert strain.t_max_force == pytest.approx(d["assistant.1"].t_end, abs=0.03)
    # synchronized: the left hand moves by -SYNC_GAIN times the right's displacement, i.e. a half turn about
    # the winding's normal, scaled by SYNC_GAIN
    s = f["left.2"]
    assert isinstance(s, SynchronizedFeatures)
    assert s.partner == "right.2" and s.chosen == "similarity"
    assert s.similarity.scale == pytest.approx(SYNC_GAIN, rel=0.02)
    assert s.similarity.rotation == pytest.approx(np.diag([-1.0, -1.0, 1.0]), abs=0.02)
    assert s.residual < 0.15e-3
    assert s.affine.rms <= s.similarity.rms


@pytest.mark.parametrize("seed", [1, 2])
def test_a_winding_that_is_not_planar_is_rejected_at_the_winding(seed: int) -> None:
    demo, d, tracks = pipeline(seed, Variant.NOT_PLANAR)
    with pytest.raises(DemonstrationRejected) as err:
        extract_features(knot_tying_task(), d, tracks)
    assert err.value.field == demo.truth.defect_tasklet == "right.2"
    assert err.value.details["reason"] == "not_planar" and err.value.details["track"] == "right"
    assert err.value.details["mse"] > 10 * err.value.details["max_mse"]
    assert "right.2" in err.value.message and "planefit" in err.value.message
    # the same demonstration passes with a threshold above its 6 mm wave
    ok = extract_features(knot_tying_task(), d, tracks, settings=FeatureSettings(planefit_max_mse=1e-4))
    assert isinstance(ok["right.2"], PlanarFeatures)


def test_an_affine_partner_map_is_kept_when_it_fits_clearly_better() -> None:
    # the left hand follows the right by a shear during the winding: no similarity fits it
    demo, d, tracks = pipeline(0)
    left = demo.tracks["left"].xyz.copy()
    right = demo.tracks["right"].xyz
    a, b = d["right.2"].start, d["right.2"].end
    shear = np.array([[0.6, 0.4, 0.0], [0.0, -0.3, 0.0], [0.0, 0.0, 1.0]])
    left[a : b + 1] = (right[a : b + 1] - right[a]) @ shear.T + left[a]
    tracks = [dataclasses.replace(tr, xyz=left) if tr.name == "left" else tr for tr in tracks]
    f = extract_features(knot_tying_task(), d, tracks, smoothed={"left": left, "right": right})
    s = f["left.2"]
    assert isinstance(s, SynchronizedFeatures)
    assert s.chosen == "affine"
    assert s.affine.rms < 1e-9 < 1e-3 < s.similarity.rms
    assert s.affine.matrix[:2, :2] == pytest.approx(shear[:2, :2], abs=1e-6)


def test_a_moved_demonstration_gives_the_same_features_up_to_the_move() -> None:
    # a rotation about y (turning points refer to the y-axis) and a translation, through the whole pipeline
    rot = rotation([0.0, 1.0, 0.0], 1.2)  # 69°: the winding's plane turns steep, and TLS takes over
    trans = np.array([0.05, -0.02, 0.1])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot, trans
    _demo, d, tracks = pipeline(1)
    d2, tracks2 = run(knot_tying_demonstration(1, transform=T))
    assert [(p.start, p.end) for p in d2.primitives] == [(p.start, p.end) for p in d.primitives]
    # and an arbitrary rotation, keeping the decomposition (the events would change)
    rot3 = rotation([0.4, 0.5, -0.8], 2.5)
    tracks3 = [
        dataclasses.replace(tr, xyz=np.asarray(tr.xyz) @ rot3.T + trans, force=np.asarray(tr.force) @ rot3.T)
        for tr in tracks
    ]
    task = knot_tying_task()
    f = extract_features(task, d, tracks)
    for r, dd, trs in ((rot, d2, tracks2), (rot3, d, tracks3)):
        g = extract_features(task, dd, trs)
        for tid in ("right.1", "right.2"):
            p, q = f[tid], g[tid]
            assert isinstance(p, PlanarFeatures) and isinstance(q, PlanarFeatures)
            assert q.plane.point == pytest.approx(r @ p.plane.point + trans, abs=1e-6)
            assert angle_between_lines(q.plane.normal, r @ p.plane.normal) < 1e-3
            assert kabsch_2d_rms(p.path, q.path) < 1e-6
            assert q.t == pytest.approx(p.t)
        for tid in ("left.1", "right.3", "assistant.4"):
            x, y = f[tid], g[tid]
            assert isinstance(x, LinearFeatures) and isinstance(y, LinearFeatures)
            assert y.start_position == pytest.approx(r @ x.start_position + trans, abs=1e-9)
            assert y.end_position == pytest.approx(r @ x.end_position + trans, abs=1e-9)
            assert y.duration == pytest.approx(x.duration)
        x4, y4 = f["right.4"], g["right.4"]
        assert isinstance(x4, ForceFeatures) and isinstance(y4, ForceFeatures)
        assert y4.max_force == pytest.approx(r @ x4.max_force, abs=1e-9)
        s, t = f["left.2"], g["left.2"]
        assert isinstance(s, SynchronizedFeatures) and isinstance(t, SynchronizedFeatures)
        assert t.similarity.scale == pytest.approx(s.similarity.scale, rel=1e-6)
        assert t.similarity.rms == pytest.approx(s.similarity.rms, rel=1e-6)
        assert t.similarity.rotation == pytest.approx(r @ s.similarity.rotation @ r.T, abs=1e-6)
    steep = extract_features(task, d2, tracks2)["right.2"]
    assert isinstance(steep, PlanarFeatures) and steep.plane.method == "tls"


def test_bad_input_names_the_field() -> None:
    _demo, d, tracks = pipeline(0)
    no_force = [dataclasses.replace(tr, force=None) if tr.name == "right" else tr for tr in tracks]
    with pytest.raises(InvalidInput) as err:
        extract_features(knot_tying_task(), d, no_force)
    assert err.value.field == "tracks[0].force"
    with pytest.raises(InvalidInput) as err:
        extract_features(knot_tying_task(), d, tracks[:2])
    assert err.value.field == "tracks"
    with pytest.raises(InvalidInput) as err:
        extract_features(knot_tying_task(), d, tracks, smoothed={"left": np.zeros((3, 3))})
    assert err.value.field == "smoothed"
    with pytest.raises(InvalidInput) as err:
        FeatureSettings(planefit_condition_ratio=0.5)
    assert err.value.field == "planefit_condition_ratio"
    with pytest.raises(InvalidInput) as err:
        similarity_transform(np.zeros((4, 3)), np.zeros((5, 3)))
    assert err.value.field == "target"
