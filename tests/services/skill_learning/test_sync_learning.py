"""The learned synchronization mapping (thesis 1.3, 5.7.3, 6.2): affine map or network, by held-out error."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from functools import cache

import numpy as np
import pytest

from services.skill_learning.core.builtin_tasks import knot_tying_task
from services.skill_learning.core.demonstration import SYNC_GAIN, knot_tying_demonstration
from services.skill_learning.core.features import SynchronizedFeatures
from services.skill_learning.core.pipeline import PipelineResult, run_pipeline
from services.skill_learning.core.sync_learning import (
    NetworkSettings,
    SyncNetwork,
    fit_sync_mapping,
    train_network,
)
from shared.errors import InvalidInput

CENTER = np.array([0.01, 0.02, 0.15])


def spiral(rng: np.random.Generator, m: int = 200) -> np.ndarray:
    """A planar (x-y) winding like the right hand's: radius 20 mm decaying to 8 mm, 1.2-1.5 turns."""
    phi0 = rng.uniform(0, 2 * math.pi)
    phi = phi0 + np.linspace(0, 2 * math.pi * rng.uniform(1.2, 1.5), m)
    r = 0.008 + 0.012 * np.exp(-np.linspace(0, 3, m)) + rng.uniform(-1e-3, 1e-3)
    return CENTER + np.column_stack([r * np.cos(phi), r * np.sin(phi), np.zeros(m)])


A = np.array([[-0.5, 0.1, 0.0], [0.05, -0.4, 0.0], [0.1, 0.2, 0.3]])
T = np.array([0.02, -0.01, 0.005])


def affine_follower(p: np.ndarray) -> np.ndarray:
    return p @ A.T + T


def bulge_follower(p: np.ndarray) -> np.ndarray:
    """Radially bulged: points at radius r move out by 6 mm · sin(π r / 20 mm), and up by the same."""
    d = p - CENTER
    r = np.linalg.norm(d[:, :2], axis=1)
    push = 0.006 * np.sin(math.pi * r / 0.02)
    unit = d[:, :2] / np.maximum(r, 1e-12)[:, None]
    out = p.copy()
    out[:, :2] += push[:, None] * unit
    out[:, 2] += push
    return out


def pairs_of(
    follower: Callable[[np.ndarray], np.ndarray], n: int, seed: int, noise: float = 0.05e-3
) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p = spiral(rng)
        q = follower(p) + rng.normal(0, noise, p.shape)
        out.append((p + rng.normal(0, noise, p.shape), q))
    return out


def test_an_affine_follower_keeps_the_affine_map() -> None:
    choice = fit_sync_mapping(pairs_of(affine_follower, 5, seed=1))
    assert choice.kind == "affine"
    assert choice.network is not None  # trained and compared
    assert choice.affine_error is not None and choice.network_error is not None
    assert choice.affine_error < 0.2e-3  # the affine map explains it up to the noise
    assert not choice.network_error < 0.8 * choice.affine_error


@pytest.mark.parametrize("seed", [2, 7])
def test_a_radial_bulge_chooses_the_network(seed: int) -> None:
    pairs = pairs_of(bulge_follower, 5, seed=seed)
    choice = fit_sync_mapping(pairs)
    assert choice.kind == "network"
    assert choice.affine_error is not None and choice.network_error is not None
    assert choice.affine_error > 1e-3
    assert choice.network_error < 0.5 * choice.affine_error
    # a fresh demonstration, seen by neither fit
    p, q = pairs_of(bulge_follower, 1, seed=99)[0]
    net_err = float(np.sqrt(np.mean(np.sum((choice.apply(p) - q) ** 2, axis=1))))
    aff_err = float(np.sqrt(np.mean(np.sum((choice.affine.apply(p) - q) ** 2, axis=1))))
    assert net_err < 0.5 * aff_err


def phase_warp_follower_pairs(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The follower lags behind along the movement: a function of where, and of when on the span."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p = spiral(rng)
        s = np.linspace(0, 1, p.shape[0])
        q = affine_follower(p) + np.column_stack([0.004 * np.sin(math.pi * s), np.zeros_like(s), 0.003 * s**2])
        out.append((p, q))
    return out


def test_a_phase_dependent_warp_chooses_the_network() -> None:
    choice = fit_sync_mapping(phase_warp_follower_pairs(4, seed=3))
    assert choice.kind == "network"
    assert choice.affine_error is not None and choice.network_error is not None
    assert choice.network_error < 0.3 * choice.affine_error


def test_too_few_demonstrations_keep_the_affine_map_without_training() -> None:
    pairs = pairs_of(bulge_follower, 2, seed=4)
    choice = fit_sync_mapping(pairs, min_demos=3)
    assert choice.kind == "affine"
    assert choice.network is None and choice.affine_error is None and choice.network_error is None
    assert choice.demonstrations == 2
    # the affine map of both demonstrations together
    x = np.concatenate([p for p, _ in pairs])
    y = np.concatenate([q for _, q in pairs])
    resid = y - choice.apply(x)
    design = np.column_stack([x[:, :2], np.ones(len(x))])  # the partner is planar: x, y span it
    best, *_ = np.linalg.lstsq(design, y, rcond=None)
    assert np.sqrt(np.mean(np.sum(resid**2, axis=1))) == pytest.approx(
        np.sqrt(np.mean(np.sum((y - design @ best) ** 2, axis=1))), rel=1e-6
    )


def test_the_result_is_deterministic_and_json_round_trips() -> None:
    pairs = pairs_of(bulge_follower, 3, seed=5)
    a = fit_sync_mapping(pairs, seed=7).to_json()
    b = fit_sync_mapping(pairs, seed=7).to_json()
    assert json.dumps(a) == json.dumps(b)
    c = fit_sync_mapping(pairs, seed=8).to_json()
    assert c["network"]["w1"] != a["network"]["w1"]
    data = json.loads(json.dumps(a))
    assert data["kind"] in ("affine", "network")
    net = SyncNetwork.from_json(data["network"])
    p, _ = pairs[0]
    original = fit_sync_mapping(pairs, seed=7).network
    assert original is not None
    np.testing.assert_allclose(net.apply(p), original.apply(p), rtol=0, atol=1e-12)


def test_training_starts_at_the_affine_map() -> None:
    pairs = pairs_of(bulge_follower, 3, seed=6)
    net = train_network(pairs, NetworkSettings(epochs=1, learning_rate=0.0))
    p, _ = pairs[0]
    np.testing.assert_allclose(net.apply(p), net.affine.apply(p), rtol=0, atol=1e-15)


def test_bad_input_names_the_field() -> None:
    good = pairs_of(affine_follower, 3, seed=0)
    with pytest.raises(InvalidInput) as e:
        fit_sync_mapping([])
    assert e.value.field == "pairs"
    with pytest.raises(InvalidInput) as e:
        fit_sync_mapping([*good, (good[0][0], good[0][1][:-1])])
    assert e.value.field == "pairs[3]"
    bad = good[1][0].copy()
    bad[5, 1] = math.nan
    with pytest.raises(InvalidInput) as e:
        fit_sync_mapping([good[0], (bad, good[1][1])])
    assert e.value.field == "pairs[1].partner_points"
    with pytest.raises(InvalidInput) as e:
        fit_sync_mapping(good, min_demos=1)
    assert e.value.field == "min_demos"
    with pytest.raises(InvalidInput) as e:
        fit_sync_mapping(good, margin=1.5)
    assert e.value.field == "margin"
    with pytest.raises(InvalidInput) as e:
        fit_sync_mapping(good, holdout="kfold")  # type: ignore[arg-type]
    assert e.value.field == "holdout"


# --- the generated knot-tying demonstrations ----------------------------------------------------------------------


@cache
def result(seed: int) -> PipelineResult:
    d = knot_tying_demonstration(seed)
    return run_pipeline(knot_tying_task(), d.track_data())


def knot_pairs(seed: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per synchronized tasklet, the resampled (partner, follower) points its features were fitted on."""
    r = result(seed)
    return {tid: (f.partner_path, f.track_path) for tid, f in r.features.items() if isinstance(f, SynchronizedFeatures)}


def test_knot_demonstrations_give_a_finite_choice() -> None:
    per_demo = [knot_pairs(seed) for seed in (0, 1, 2)]
    tasklets = set(per_demo[0])
    assert tasklets  # the built-in task has a synchronized tasklet
    for tid in tasklets:
        choice = fit_sync_mapping([d[tid] for d in per_demo])
        assert choice.kind in ("affine", "network")
        assert choice.affine_error is not None and choice.network_error is not None
        assert math.isfinite(choice.affine_error) and math.isfinite(choice.network_error)
        json.dumps(choice.to_json())
        # the left hand follows the right by -SYNC_GAIN times its displacement: an affine dependency
        lin = choice.affine.matrix[:, :2]
        planar = np.linalg.svd(lin, compute_uv=False)
        assert planar[0] == pytest.approx(SYNC_GAIN, rel=0.1)
