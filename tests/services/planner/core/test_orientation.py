"""Orientations through key-frames on SO(3) (services.planner.core.orientation)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.planner.core.interpolation import tcb_hermite
from services.planner.core.orientation import orientation_stop_and_go, orientation_tcb
from shared.errors import InvalidInput


def _keyframes(seed: int, k: int = 6) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.3, 1.2, k))
    R = Rotation.from_rotvec(np.cumsum(rng.normal(size=(k, 3)) * 0.7, axis=0)).as_matrix()
    return times, R


@pytest.mark.parametrize("seed", range(8))
def test_about_one_axis_the_orientation_is_the_tcb_spline_of_the_angle(seed: int) -> None:
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.3, 1.0, 6))
    angle = np.cumsum(rng.uniform(-1.2, 1.2, 6))
    tcb = rng.uniform(-0.8, 0.8, (6, 3))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    t = np.linspace(times[0], times[-1], 700)
    ours = orientation_tcb(times, Rotation.from_rotvec(angle[:, None] * axis).as_matrix(), t, tcb)
    theta = tcb_hermite(times, angle[:, None], tcb).evaluate(t)[0][:, 0]
    assert np.max(np.abs(ours - Rotation.from_rotvec(theta[:, None] * axis).as_matrix())) <= 1e-12


@pytest.mark.parametrize("seed", range(6))
def test_keyframes_are_met_and_the_angular_velocity_is_continuous(seed: int) -> None:
    times, R = _keyframes(seed)
    tcb = np.zeros((6, 3))
    assert np.max(np.abs(orientation_tcb(times, R, times, tcb) - R)) <= 1e-12
    eps = 1e-6
    for k in range(1, 5):
        before = orientation_tcb(times, R, [times[k] - eps, times[k]], tcb)
        after = orientation_tcb(times, R, [times[k], times[k] + eps], tcb)
        w_in = Rotation.from_matrix(before[0].T @ before[1]).as_rotvec() / eps
        w_out = Rotation.from_matrix(after[0].T @ after[1]).as_rotvec() / eps
        assert np.max(np.abs(w_in - w_out)) <= 1e-3 * max(1.0, float(np.linalg.norm(w_in)))


def test_the_ends_are_at_rest() -> None:
    times, R = _keyframes(1)
    eps = 1e-5
    ends = orientation_tcb(times, R, [times[0], times[0] + eps, times[-1] - eps, times[-1]])
    w0 = np.linalg.norm(Rotation.from_matrix(ends[0].T @ ends[1]).as_rotvec()) / eps
    w1 = np.linalg.norm(Rotation.from_matrix(ends[2].T @ ends[3]).as_rotvec()) / eps
    assert w0 <= 1e-3 and w1 <= 1e-3


def test_the_stop_mode_is_the_geodesic_carried_by_the_fraction() -> None:
    _, R = _keyframes(2, 3)
    seg = np.array([0, 0, 0, 1, 1])
    frac = np.array([0.0, 0.5, 1.0, 0.25, 1.0])
    out = orientation_stop_and_go(R, seg, frac)
    assert np.array_equal(out[0], R[0]) and np.array_equal(out[2], R[1]) and np.array_equal(out[4], R[2])
    half = Rotation.from_matrix(R[0].T @ out[1]).magnitude()
    assert half == pytest.approx(0.5 * Rotation.from_matrix(R[0].T @ R[1]).magnitude(), abs=1e-12)


def test_a_half_turn_between_keyframes_is_refused() -> None:
    R = Rotation.from_rotvec([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi]]).as_matrix()
    with pytest.raises(InvalidInput) as exc:
        orientation_tcb([0.0, 1.0], R, [0.5])
    assert exc.value.field == "keyframes.1.pose.orientation"
