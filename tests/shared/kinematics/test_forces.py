"""Force transformation from the strain gauges to the PHANToM (thesis 2.6, 3.3.5)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.errors import InvalidInput, InvalidPose, StateConflict
from shared.kinematics.forces import (
    basis_force_from_gauge,
    device_force_from_basis,
    gauge_forces_from_counts,
    scale_force,
    tare_offsets,
)
from shared.kinematics.phantom import (
    PHANTOM_MAX_FORCE,
    PhantomGeometry,
    force_matrix,
    servo_scales_from_force,
)
from shared.kinematics.transforms import (
    FloatArray,
    matrix_from_euler_zyz,
    matrix_from_quaternion,
    rot_z,
    transform_from,
)


def random_transforms(rng: np.random.Generator, n: int) -> FloatArray:
    R = matrix_from_quaternion(rng.normal(size=(n, 4)))
    return transform_from(R, rng.uniform(-1.0, 1.0, size=(n, 3)))


# --------------------------------------------------------------------------- counts


def test_counts_to_newton_per_channel() -> None:
    f = gauge_forces_from_counts([[1000, -2000], [10, -20]], gain=[0.001, -0.002], zero=[10, -20])
    np.testing.assert_allclose(f, [[0.99, 3.96], [0.0, 0.0]], atol=1e-15)
    np.testing.assert_allclose(
        gauge_forces_from_counts(np.array([32767, -32768], np.int16), 1e-3, 0), [32.767, -32.768]
    )


def test_counts_are_validated() -> None:
    with pytest.raises(InvalidInput) as e:
        gauge_forces_from_counts([40000, 0], 1e-3, 0)
    assert e.value.field == "counts"
    with pytest.raises(InvalidInput) as e:
        gauge_forces_from_counts([1, 2, 3], 1e-3, 0)
    assert e.value.field == "counts"
    with pytest.raises(InvalidInput) as e:
        gauge_forces_from_counts([1, 2], [1e-3, 0.0], 0)
    assert e.value.field == "gain"
    with pytest.raises(InvalidInput) as e:
        gauge_forces_from_counts([1, 2], 1e-3, [0, 0, 0])
    assert e.value.field == "zero"
    with pytest.raises(InvalidInput) as e:
        gauge_forces_from_counts([np.nan, 2], 1e-3, 0)
    assert e.value.field == "counts"


# --------------------------------------------------------------------------- frames


def test_thesis_case_gauges_parallel_to_the_flange() -> None:
    rng = np.random.default_rng(1)
    T = random_transforms(rng, 200)
    f_G = rng.normal(size=(200, 2))
    f0 = basis_force_from_gauge(f_G, T)
    # 0f = 0_F R . Gf with the axial component zero (thesis 3.3.5, 2.6).
    expected = f_G[:, :1] * T[:, :3, 0] + f_G[:, 1:] * T[:, :3, 1]
    np.testing.assert_allclose(f0, expected, atol=1e-14)
    np.testing.assert_allclose(np.sum(f0 * T[:, :3, 2], axis=-1), 0.0, atol=1e-14)


def test_shaft_roll_turns_the_gauges_with_the_shaft() -> None:
    T = transform_from(matrix_from_euler_zyz(0.3, 1.1, -0.4), [0.1, 1.2, 0.3])
    x_F, y_F = T[:3, 0], T[:3, 1]
    # A quarter turn of the instrument's roll wheel puts the x bridge along y_F.
    np.testing.assert_allclose(basis_force_from_gauge([2.0, 0.0], T, shaft_roll=np.pi / 2), 2.0 * y_F, atol=1e-15)
    np.testing.assert_allclose(basis_force_from_gauge([0.0, 1.0], T, shaft_roll=np.pi / 2), -x_F, atol=1e-15)
    # Mounting angle and roll add up.
    np.testing.assert_allclose(
        basis_force_from_gauge([1.0, 0.0], T, shaft_roll=0.5, gauge_mount_angle=0.2),
        np.cos(0.7) * x_F + np.sin(0.7) * y_F,
        atol=1e-15,
    )


def test_roll_equals_turning_the_flange_about_the_shaft() -> None:
    rng = np.random.default_rng(2)
    T = random_transforms(rng, 100)
    roll = rng.uniform(-np.pi, np.pi, 100)
    f_G = rng.normal(size=(100, 2))
    T_rolled = T.copy()
    T_rolled[:, :3, :3] = T[:, :3, :3] @ rot_z(roll)
    np.testing.assert_allclose(basis_force_from_gauge(f_G, T, shaft_roll=roll), basis_force_from_gauge(f_G, T_rolled))
    np.testing.assert_allclose(
        np.linalg.norm(basis_force_from_gauge(f_G, T, shaft_roll=roll), axis=-1), np.linalg.norm(f_G, axis=-1)
    )


def test_tare_is_subtracted_in_the_gauge_frame() -> None:
    T = transform_from(rot_z(0.0), [0.0, 0.0, 0.0])
    f0 = basis_force_from_gauge([1.5, -0.5], T, shaft_roll=np.pi, tare=[0.5, 0.5])
    np.testing.assert_allclose(f0, [-1.0, 1.0, 0.0], atol=1e-15)
    f3 = basis_force_from_gauge([1.0, 2.0, 3.0], T, tare=[0.0, 0.0, 1.0])
    np.testing.assert_allclose(f3, [1.0, 2.0, 2.0], atol=1e-15)
    with pytest.raises(InvalidInput) as e:
        basis_force_from_gauge([1.0, 2.0], T, tare=[0.0, 0.0, 1.0])
    assert e.value.field == "tare"


def test_device_force_round_trip() -> None:
    rng = np.random.default_rng(3)
    T_0_P = random_transforms(rng, 100)
    f0 = rng.normal(size=(100, 3))
    fP = device_force_from_basis(f0, T_0_P)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", T_0_P[:, :3, :3], fP), f0, atol=1e-14)
    # A force along the device's own axes reads as a unit vector in P.
    np.testing.assert_allclose(device_force_from_basis(T_0_P[0, :3, 1], T_0_P[0]), [0.0, 1.0, 0.0], atol=1e-15)


def test_gauge_to_device_round_trip() -> None:
    rng = np.random.default_rng(4)
    T_0_F = random_transforms(rng, 50)
    T_0_P = random_transforms(rng, 50)
    roll = rng.uniform(-3.0, 3.0, 50)
    f_G = rng.normal(size=(50, 2))
    fP = device_force_from_basis(basis_force_from_gauge(f_G, T_0_F, shaft_roll=roll), T_0_P)
    # Back: into the basis with R_0P, into the gauge frame with (R_0F Rz(roll))^T.
    R_0_G = T_0_F[:, :3, :3] @ rot_z(roll)
    back = np.einsum("nji,nj->ni", R_0_G, np.einsum("nij,nj->ni", T_0_P[:, :3, :3], fP))
    np.testing.assert_allclose(back[:, :2], f_G, atol=1e-14)
    np.testing.assert_allclose(back[:, 2], 0.0, atol=1e-14)


def test_frames_are_validated() -> None:
    with pytest.raises(InvalidPose) as e:
        basis_force_from_gauge([1.0, 0.0], np.eye(3))
    assert e.value.field == "T_0_F"
    with pytest.raises(InvalidInput) as e_input:
        basis_force_from_gauge([1.0, 0.0, 0.0, 0.0], np.eye(4))
    assert e_input.value.field == "f_G"
    with pytest.raises(InvalidInput) as e_input:
        device_force_from_basis([1.0, 0.0], np.eye(4))
    assert e_input.value.field == "f_0"
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InvalidPose) as e:
        device_force_from_basis([1.0, 0.0, 0.0], bad)
    assert e.value.field == "T_0_P"


# --------------------------------------------------------------------------- tare


def test_tare_is_the_mean_of_no_contact_readings() -> None:
    rng = np.random.default_rng(5)
    drift = np.array([0.12, -0.08])
    samples = drift + rng.normal(scale=0.01, size=(500, 2))
    offset = tare_offsets(samples, max_force=0.5)
    np.testing.assert_allclose(offset, drift, atol=3e-3)
    np.testing.assert_allclose(offset, samples.mean(axis=0))


def test_tare_refused_under_contact() -> None:
    samples = np.zeros((20, 2))
    samples[13] = [0.3, 0.4]  # 0.5 N: someone touches the instrument
    with pytest.raises(StateConflict) as e:
        tare_offsets(samples, max_force=0.45)
    assert e.value.field == "samples_G"
    assert e.value.details["sample"] == 13
    assert e.value.details["force"] == pytest.approx(0.5)
    np.testing.assert_allclose(tare_offsets(samples, max_force=0.55), [0.015, 0.02])


def test_tare_inputs_are_validated() -> None:
    with pytest.raises(InvalidInput) as e:
        tare_offsets(np.zeros((0, 2)), max_force=1.0)
    assert e.value.field == "samples_G"
    with pytest.raises(InvalidInput) as e:
        tare_offsets(np.zeros(2), max_force=1.0)
    assert e.value.field == "samples_G"
    with pytest.raises(InvalidInput) as e:
        tare_offsets(np.zeros((3, 2)), max_force=0.0)
    assert e.value.field == "max_force"


# --------------------------------------------------------------------------- scaling


def test_scaling_below_the_limit_is_linear() -> None:
    np.testing.assert_allclose(scale_force([1.0, -2.0, 0.5], 2.0, PHANTOM_MAX_FORCE), [2.0, -4.0, 1.0])
    np.testing.assert_allclose(scale_force(np.zeros(3), 5.0, PHANTOM_MAX_FORCE), np.zeros(3))


def test_saturation_keeps_the_direction() -> None:
    rng = np.random.default_rng(6)
    f = rng.normal(scale=5.0, size=(1000, 3))
    gain = rng.uniform(0.0, 4.0, 1000)
    out = scale_force(f, gain, PHANTOM_MAX_FORCE)
    mag = np.linalg.norm(out, axis=-1)
    wanted = gain * np.linalg.norm(f, axis=-1)
    assert np.any(wanted > PHANTOM_MAX_FORCE) and np.any(wanted < PHANTOM_MAX_FORCE)
    np.testing.assert_allclose(mag, np.minimum(wanted, PHANTOM_MAX_FORCE), atol=1e-12)
    moving = wanted > 1e-9
    np.testing.assert_allclose(np.cross(out, f)[moving], 0.0, atol=1e-11)
    assert np.all(np.sum(out * f, axis=-1)[moving] > 0)


def test_scaling_inputs_are_validated() -> None:
    with pytest.raises(InvalidInput) as e:
        scale_force([1.0, 0.0, 0.0], -1.0, 8.5)
    assert e.value.field == "gain"
    with pytest.raises(InvalidInput) as e:
        scale_force([1.0, 0.0, 0.0], 1.0, 0.0)
    assert e.value.field == "limit"
    with pytest.raises(InvalidInput) as e:
        scale_force([1.0, 0.0], 1.0, 8.5)
    assert e.value.field == "f"


# --------------------------------------------------------------------------- the chain


def test_from_counts_to_servo_scales() -> None:
    """Counts -> gauge -> basis -> device -> amplified -> servo scales (thesis 3.3.5, 3.1.3)."""
    rng = np.random.default_rng(7)
    geometry = PhantomGeometry(upside_down=True)
    T_0_F = random_transforms(rng, 1)[0]
    T_0_P = random_transforms(rng, 1)[0]
    zero = np.array([120.0, -80.0])
    gain = np.array([2e-3, 2.5e-3])
    noise = tare_offsets(gauge_forces_from_counts(zero + rng.integers(-3, 4, size=(50, 2)), gain, zero), max_force=0.1)
    f_G = gauge_forces_from_counts(zero + np.array([900, -400]), gain, zero)
    f0 = basis_force_from_gauge(f_G, T_0_F, shaft_roll=0.4, tare=noise)
    fP = scale_force(device_force_from_basis(f0, T_0_P), 3.0, PHANTOM_MAX_FORCE)
    q3 = np.array([0.2, 0.3, 0.4])
    sigma = servo_scales_from_force(q3, fP, geometry)
    np.testing.assert_allclose(force_matrix(q3, geometry) @ sigma, fP, atol=1e-12)
    assert np.linalg.norm(fP) == pytest.approx(min(3.0 * np.linalg.norm(f_G - noise), PHANTOM_MAX_FORCE))
