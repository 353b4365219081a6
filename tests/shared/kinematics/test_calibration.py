"""Tests for shared.kinematics.calibration (thesis A.1, 3.3.6 eq. 3.6 / 3.7, fig. 3.18)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.errors import InvalidInput, InvalidPose
from shared.kinematics.calibration import (
    R_FROM_RPRIME,
    Eccentricity,
    base_from_mount,
    basis_from_robot,
    basis_points_from_robot,
    compensate_flange_pose,
    corrected_base,
    eccentricity_correction,
    eccentricity_from_plane_sweep,
    eccentricity_from_sweep,
    fit_rigid,
    fit_rigid_transform,
    frame_from_trihedron_points,
    mounting_error,
    robot_from_basis,
    robot_points_from_basis,
    roll_angles,
    roll_sweep_poses,
)
from shared.kinematics.transforms import (
    matrix_from_axis_angle,
    matrix_from_quaternion,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle_between,
    transform_from,
    transform_points,
)

MM = 1e-3
DEG = np.pi / 180.0


# --------------------------------------------------------------------------- helpers


def random_rotations(rng: np.random.Generator, n: int | None = None) -> np.ndarray:
    shape = (4,) if n is None else (n, 4)
    return matrix_from_quaternion(rng.normal(size=shape))


def random_transforms(rng: np.random.Generator, n: int | None = None, scale: float = 1.0) -> np.ndarray:
    R = random_rotations(rng, n)
    p = rng.uniform(-scale, scale, size=(*R.shape[:-2], 3))
    return transform_from(R, p)


def small_transform(rng: np.random.Generator, max_angle: float, max_shift: float) -> np.ndarray:
    axis = rng.normal(size=3)
    angle = rng.uniform(0.3, 1.0) * max_angle
    shift = rng.normal(size=3)
    shift *= rng.uniform(0.3, 1.0) * max_shift / np.linalg.norm(shift)
    return transform_from(matrix_from_axis_angle(axis, angle), shift)


def trihedron_marks(arm: float = 0.1, marks_per_arm: int = 10) -> np.ndarray:
    """Origin and evenly spaced marks along the three arms, in C coordinates, shape (N, 3)."""
    s = np.linspace(arm / marks_per_arm, arm, marks_per_arm)
    pts = [np.zeros((1, 3))]
    for axis in range(3):
        arm_pts = np.zeros((marks_per_arm, 3))
        arm_pts[:, axis] = s
        pts.append(arm_pts)
    return np.concatenate(pts)


# --------------------------------------------------------------------------- frames (A.1)


def test_permutation_is_a_read_only_rotation() -> None:
    R = R_FROM_RPRIME[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=0)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_array_equal(R_FROM_RPRIME[3], [0, 0, 0, 1])
    np.testing.assert_array_equal(R_FROM_RPRIME[:3, 3], 0)
    with pytest.raises(ValueError, match="read-only"):
        R_FROM_RPRIME[0, 0] = 2.0


def test_upright_robot_axes_match_thesis_3_3_3() -> None:
    # A robot whose Coin mount frame coincides with frame 0: Coin has y up and z
    # towards the viewer; thesis 3.3.3 has the robot's z up, its x towards the
    # user, y to the user's right (Coin's x).
    T_0_R = base_from_mount(np.eye(4))
    np.testing.assert_allclose(T_0_R[:3, 2], [0, 1, 0], atol=1e-15)  # z_R up
    np.testing.assert_allclose(T_0_R[:3, 0], [0, 0, 1], atol=1e-15)  # x_R towards the user
    np.testing.assert_allclose(T_0_R[:3, 1], [1, 0, 0], atol=1e-15)  # y_R to the right


def test_conversions_follow_the_thesis_chain() -> None:
    rng = np.random.default_rng(1)
    T_0_Rp = random_transforms(rng, scale=2.0)
    T_0_X = random_transforms(rng, 50, scale=2.0)
    # thesis A.1, written out with a general inverse
    expected = R_FROM_RPRIME @ np.linalg.inv(T_0_Rp) @ T_0_X
    T_0_R = base_from_mount(T_0_Rp)
    np.testing.assert_allclose(T_0_R, T_0_Rp @ np.linalg.inv(R_FROM_RPRIME), atol=1e-15)
    T_R_X = robot_from_basis(T_0_X, T_0_R)
    assert T_R_X.shape == (50, 4, 4)
    np.testing.assert_allclose(T_R_X, expected, atol=1e-12)
    back = basis_from_robot(T_R_X, T_0_R)
    np.testing.assert_allclose(back, T_0_X, atol=1e-12)
    np.testing.assert_allclose(back, T_0_Rp @ np.linalg.inv(R_FROM_RPRIME) @ T_R_X, atol=1e-12)


def test_batched_bases_broadcast() -> None:
    rng = np.random.default_rng(2)
    T_0_R = base_from_mount(random_transforms(rng, 4))
    T_0_X = random_transforms(rng, 4)
    out = robot_from_basis(T_0_X, T_0_R)
    for i in range(4):
        np.testing.assert_allclose(out[i], np.linalg.inv(T_0_R[i]) @ T_0_X[i], atol=1e-12)


def test_point_conversions_match_pose_conversions() -> None:
    rng = np.random.default_rng(3)
    T_0_R = base_from_mount(random_transforms(rng))
    T_0_X = random_transforms(rng, 20)
    p_0 = T_0_X[:, :3, 3]
    p_R = robot_points_from_basis(p_0, T_0_R)
    np.testing.assert_allclose(p_R, robot_from_basis(T_0_X, T_0_R)[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(basis_points_from_robot(p_R, T_0_R), p_0, atol=1e-12)


def test_conversions_name_bad_inputs() -> None:
    with pytest.raises(InvalidPose, match="T_0_R") as info:
        robot_from_basis(np.eye(4), np.eye(3))
    assert info.value.field == "T_0_R"
    bad = np.eye(4)
    bad[1, 3] = np.nan
    with pytest.raises(InvalidPose) as info:
        basis_from_robot(bad, np.eye(4))
    assert info.value.field == "T_R_X"
    with pytest.raises(InvalidPose) as info:
        robot_points_from_basis(np.zeros(2), np.eye(4))
    assert info.value.field == "p_0"
    with pytest.raises(InvalidPose) as info:
        base_from_mount(2.0 * np.eye(4))
    assert info.value.field == "T_0_Rp"


# --------------------------------------------------------------------------- trihedron and rigid fit


def test_trihedron_frame_recovers_pose() -> None:
    rng = np.random.default_rng(4)
    T = random_transforms(rng, 30)
    origin = T[:, :3, 3]
    on_x = transform_points(T, [0.1, 0.0, 0.0])
    # any point on the positive-y side of the xy plane will do
    in_xy = transform_points(T, np.column_stack([rng.uniform(-0.1, 0.1, 30), rng.uniform(0.02, 0.1, 30), np.zeros(30)]))
    np.testing.assert_allclose(frame_from_trihedron_points(origin, on_x, in_xy), T, atol=1e-12)


def test_trihedron_degenerate_points_are_named() -> None:
    o = np.array([0.1, 0.2, 0.3])
    ex, ey = np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.1, 0.0])
    with pytest.raises(InvalidInput) as info:
        frame_from_trihedron_points(o, o, o + ey)
    assert info.value.field == "on_x"
    with pytest.raises(InvalidInput) as info:
        frame_from_trihedron_points(o, o + ex, o - 3.0 * ex)
    assert info.value.field == "in_xy"
    with pytest.raises(InvalidInput) as info:
        frame_from_trihedron_points(o, o + ex, o)
    assert info.value.field == "in_xy"
    with pytest.raises(InvalidPose) as info:
        frame_from_trihedron_points(o, o + ex, [np.inf, 0, 0])
    assert info.value.field == "in_xy"


@pytest.mark.parametrize("planar", [False, True])
def test_rigid_fit_recovers_exact_transform(planar: bool) -> None:
    rng = np.random.default_rng(5)
    T = random_transforms(rng)
    A = rng.uniform(-0.1, 0.1, size=(12, 3))
    if planar:
        A[:, 2] = 0.0
    fit = fit_rigid(A, transform_points(T, A))
    np.testing.assert_allclose(fit.T, T, atol=1e-12)
    assert fit.rms_residual < 1e-12
    assert fit.max_residual < 1e-12
    np.testing.assert_allclose(fit_rigid_transform(A, transform_points(T, A)), T, atol=1e-12)


def test_rigid_fit_three_points_equals_trihedron_frame() -> None:
    rng = np.random.default_rng(6)
    T = random_transforms(rng)
    A = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0]], dtype=float)
    B = transform_points(T, A)
    np.testing.assert_allclose(fit_rigid_transform(A, B), frame_from_trihedron_points(*B), atol=1e-12)


def test_rigid_fit_never_returns_a_reflection() -> None:
    rng = np.random.default_rng(7)
    A = rng.uniform(-0.1, 0.1, size=(10, 3))
    B = A * np.array([1.0, 1.0, -1.0])  # mirror image: best proper fit is not the identity
    T = fit_rigid(A, B).T
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_rigid_fit_residual_matches_noise() -> None:
    rng = np.random.default_rng(8)
    sigma = 0.1 * MM
    T = random_transforms(rng)
    A = rng.uniform(-0.1, 0.1, size=(400, 3))
    B = transform_points(T, A) + rng.normal(scale=sigma, size=A.shape)
    fit = fit_rigid(A, B)
    # 3 N coordinates, 6 fitted parameters
    expected = sigma * np.sqrt((3 * 400 - 6) / 400)
    assert 0.9 * expected < fit.rms_residual < 1.1 * expected
    assert fit.max_residual >= fit.rms_residual
    assert np.max(np.abs(fit.T - T)) < 10 * sigma


def test_rigid_fit_rejects_bad_point_sets() -> None:
    line = np.outer(np.linspace(0, 0.1, 5), [1.0, 2.0, 3.0])
    with pytest.raises(InvalidInput) as info:
        fit_rigid(line, line)
    assert info.value.field == "points_in_C"
    good = np.eye(3) * 0.1
    with pytest.raises(InvalidInput) as info:
        fit_rigid(good, np.zeros((3, 3)))
    assert info.value.field == "points_measured"
    with pytest.raises(InvalidInput) as info:
        fit_rigid(good[:2], good[:2])
    assert info.value.field == "points_in_C"
    with pytest.raises(InvalidInput) as info:
        fit_rigid(good, np.eye(4)[:, :3])
    assert info.value.field == "points_measured"
    with pytest.raises(InvalidInput) as info:
        fit_rigid(np.zeros((2, 3, 3)), np.zeros((2, 3, 3)))
    assert info.value.field == "points_in_C"


# --------------------------------------------------------------------------- mounting calibration (eq. 3.6 / 3.7)


def calibration_scene(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Two robots on a gantry, R2 displaced by a small unknown error, a trihedron on R1's flange."""
    T_0_R1 = base_from_mount(transform_from(rot_y(rng.uniform(-np.pi, np.pi)), [-0.6, 2.2, 0.1]))
    T_0_R2 = base_from_mount(transform_from(rot_y(rng.uniform(-np.pi, np.pi)) @ rot_x(np.pi), [0.5, 2.3, -0.2]))
    E_true = small_transform(rng, max_angle=1.0 * DEG, max_shift=3 * MM)
    T_R1_F = transform_from(random_rotations(rng), rng.uniform(-0.5, 0.5, 3) + np.array([0.6, 0.0, 0.4]))
    T_F_C = transform_from(rot_z(rng.uniform(-np.pi, np.pi)), [0.0, 0.0, 0.05])
    return {
        "T_0_R1": T_0_R1,
        "T_0_R2": T_0_R2,
        "E_true": E_true,
        "T_0_R2_real": T_0_R2 @ E_true,
        "T_R1_C": T_R1_F @ T_F_C,
    }


def touches(scene: dict[str, np.ndarray], points_in_C: np.ndarray) -> np.ndarray:
    """The trihedron's points as R2 reads them: physical place via R1, expressed in R2's real frame."""
    T_0_C = scene["T_0_R1"] @ scene["T_R1_C"]
    return transform_points(np.linalg.inv(scene["T_0_R2_real"]) @ T_0_C, points_in_C)


@pytest.mark.parametrize("seed", [10, 11, 12])
def test_mounting_error_is_recovered_without_noise(seed: int) -> None:
    rng = np.random.default_rng(seed)
    scene = calibration_scene(rng)
    marks = trihedron_marks()
    touched = touches(scene, marks)
    T_R2p_C_fit = fit_rigid_transform(marks, touched)
    T_R2p_C_tri = frame_from_trihedron_points(touched[0], touched[10], touched[20])
    for T_R2p_C in (T_R2p_C_fit, T_R2p_C_tri):
        E = mounting_error(scene["T_0_R1"], scene["T_0_R2"], scene["T_R1_C"], T_R2p_C)
        np.testing.assert_allclose(E, scene["E_true"], atol=1e-9)
        # eq. 3.6 holds with the recovered error
        np.testing.assert_allclose(scene["T_0_R1"] @ scene["T_R1_C"], scene["T_0_R2"] @ E @ T_R2p_C, atol=1e-9)


def test_corrected_base_puts_both_robots_on_the_same_point() -> None:
    rng = np.random.default_rng(13)
    scene = calibration_scene(rng)
    marks = trihedron_marks()
    E = mounting_error(
        scene["T_0_R1"], scene["T_0_R2"], scene["T_R1_C"], fit_rigid_transform(marks, touches(scene, marks))
    )
    T_0_R2_corr = corrected_base(scene["T_0_R2"], E)
    targets = rng.uniform([-0.3, 1.9, -0.3], [0.3, 2.2, 0.3], size=(200, 3))
    # Each robot is commanded in its own frame; where it physically goes follows its real mounting.
    reached_1 = transform_points(scene["T_0_R1"], robot_points_from_basis(targets, scene["T_0_R1"]))
    reached_2 = transform_points(scene["T_0_R2_real"], robot_points_from_basis(targets, T_0_R2_corr))
    np.testing.assert_allclose(reached_1, targets, atol=1e-9)
    np.testing.assert_allclose(reached_2, reached_1, atol=1e-9)
    # Poses too, not only points.
    T_0_X = transform_from(random_rotations(rng, 200), targets)
    np.testing.assert_allclose(scene["T_0_R2_real"] @ robot_from_basis(T_0_X, T_0_R2_corr), T_0_X, atol=1e-9)
    # Without the correction R2 misses by about the size of its mounting error.
    uncorrected = transform_points(scene["T_0_R2_real"], robot_points_from_basis(targets, scene["T_0_R2"]))
    assert np.min(np.linalg.norm(uncorrected - targets, axis=1)) > 0.5 * MM


def test_noisy_touches_recover_the_error_to_the_noise_level() -> None:
    rng = np.random.default_rng(14)
    sigma = 0.1 * MM
    scene = calibration_scene(rng)
    marks = trihedron_marks()
    touched = touches(scene, marks) + rng.normal(scale=sigma, size=marks.shape)
    fit = fit_rigid(marks, touched)
    assert 0.7 * sigma * np.sqrt(3) < fit.rms_residual < 1.3 * sigma * np.sqrt(3)
    E = mounting_error(scene["T_0_R1"], scene["T_0_R2"], scene["T_R1_C"], fit.T)
    # Rotation: the marks lever the noise over about the arm length (0.1 m), averaged over 31 marks.
    assert rotation_angle_between(E[:3, :3], scene["E_true"][:3, :3]) < 3 * sigma / 0.1
    true_angle = rotation_angle_between(np.eye(3), scene["E_true"][:3, :3])
    assert rotation_angle_between(E[:3, :3], scene["E_true"][:3, :3]) < 0.1 * true_angle
    # Where it was measured (around the trihedron) the corrected robot is off by less than the noise.
    T_0_C = scene["T_0_R1"] @ scene["T_R1_C"]
    around = transform_points(T_0_C, rng.uniform(-0.1, 0.1, size=(500, 3)))
    T_0_R2_corr = corrected_base(scene["T_0_R2"], E)
    reached = transform_points(scene["T_0_R2_real"], robot_points_from_basis(around, T_0_R2_corr))
    assert np.max(np.linalg.norm(reached - around, axis=1)) < 2 * sigma


def test_mounting_error_names_bad_inputs() -> None:
    bad = np.eye(4)
    bad[:3, :3] *= 1.1
    with pytest.raises(InvalidPose) as info:
        mounting_error(np.eye(4), np.eye(4), np.eye(4), bad)
    assert info.value.field == "T_R2p_C"
    with pytest.raises(InvalidPose) as info:
        corrected_base(np.eye(4), np.eye(3))
    assert info.value.field == "T_R2_R2p"


# --------------------------------------------------------------------------- eccentricity


def random_eccentricity(rng: np.random.Generator, max_dev: float = 3 * MM) -> Eccentricity:
    dx, dy = rng.uniform(-max_dev, max_dev, 2)
    return Eccentricity(dx=float(dx), dy=float(dy), length=float(rng.uniform(0.35, 0.45)))


def sweep(rng: np.random.Generator, ecc: Eccentricity, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    start = random_transforms(rng, scale=0.5)
    T_0_F = roll_sweep_poses(start, angles)
    return T_0_F, transform_points(T_0_F, ecc.tip_in_flange)


def test_eccentricity_tip_geometry() -> None:
    ecc = Eccentricity(dx=3 * MM, dy=-4 * MM, length=0.4)
    e = ecc.tip_in_flange
    assert np.linalg.norm(e) == pytest.approx(0.4, abs=1e-15)
    assert e[2] == pytest.approx(np.sqrt(0.4**2 - 25e-6))
    assert ecc.tilt == pytest.approx(np.arcsin(5e-3 / 0.4))
    with pytest.raises(InvalidInput) as info:
        Eccentricity(dx=0.3, dy=0.3, length=0.4)
    assert info.value.field == "length"
    with pytest.raises(InvalidInput) as info:
        Eccentricity(dx=np.nan, dy=0.0, length=0.4)
    assert info.value.field == "dx"


def test_roll_sweep_poses_and_angles() -> None:
    rng = np.random.default_rng(20)
    start = random_transforms(rng)
    angles = np.array([0.0, 0.5, 2.0, 4.0, 6.0])
    T = roll_sweep_poses(start, angles)
    np.testing.assert_allclose(T[:, :3, 3], np.broadcast_to(start[:3, 3], (5, 3)), atol=1e-15)
    np.testing.assert_allclose(T[:, :3, 2], np.broadcast_to(start[:3, 2], (5, 3)), atol=1e-15)
    np.testing.assert_allclose(roll_angles(T), angles, atol=1e-12)


@pytest.mark.parametrize("seed", [21, 22, 23])
def test_sweep_recovers_eccentricity_exactly(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ecc = random_eccentricity(rng)
    T_0_F, tips = sweep(rng, ecc, np.linspace(0, 2 * np.pi, 36, endpoint=False))
    est = eccentricity_from_sweep(T_0_F, tips)
    assert est.dx == pytest.approx(ecc.dx, abs=1e-12)
    assert est.dy == pytest.approx(ecc.dy, abs=1e-12)
    assert est.length == pytest.approx(ecc.length, abs=1e-12)
    assert est.rms_residual < 1e-12


def test_sweep_span_is_measured_on_the_circle() -> None:
    rng = np.random.default_rng(24)
    ecc = random_eccentricity(rng)
    # -50 deg .. +50 deg wraps through 0: 100 deg of coverage, accepted
    T_0_F, tips = sweep(rng, ecc, np.radians(np.linspace(-50, 50, 11)))
    assert eccentricity_from_sweep(T_0_F, tips).dx == pytest.approx(ecc.dx, abs=1e-12)
    # four poses a quarter turn apart cover 270 deg
    T_0_F, tips = sweep(rng, ecc, np.radians([0, 90, 180, 270]))
    assert eccentricity_from_sweep(T_0_F, tips).dy == pytest.approx(ecc.dy, abs=1e-12)


def test_short_or_small_sweeps_are_rejected() -> None:
    rng = np.random.default_rng(25)
    ecc = random_eccentricity(rng)
    T_0_F, tips = sweep(rng, ecc, np.radians(np.linspace(0, 80, 20)))
    with pytest.raises(InvalidInput, match=r"80\.0 deg") as info:
        eccentricity_from_sweep(T_0_F, tips)
    assert info.value.field == "T_0_F"
    # the same sweep passes with a lower threshold
    assert eccentricity_from_sweep(T_0_F, tips, min_span=np.radians(60)).dx == pytest.approx(ecc.dx, abs=1e-12)
    T_0_F, tips = sweep(rng, ecc, np.radians([0, 180]))
    with pytest.raises(InvalidInput) as info:
        eccentricity_from_sweep(T_0_F, tips)
    assert info.value.field == "T_0_F"
    T_0_F, tips = sweep(rng, ecc, np.radians([0, 120, 240]))
    with pytest.raises(InvalidInput) as info:
        eccentricity_from_sweep(T_0_F, tips[:2])
    assert info.value.field == "tip_points"
    with pytest.raises(InvalidInput) as info:
        eccentricity_from_sweep(T_0_F[0], tips[0])
    assert info.value.field in ("T_0_F", "tip_points")


def test_tip_behind_the_flange_is_rejected() -> None:
    rng = np.random.default_rng(26)
    T_0_F = roll_sweep_poses(random_transforms(rng), np.linspace(0, 2 * np.pi, 8, endpoint=False))
    tips = transform_points(T_0_F, [0.001, 0.0, -0.3])
    with pytest.raises(InvalidInput) as info:
        eccentricity_from_sweep(T_0_F, tips)
    assert info.value.field == "tip_points"


def test_noisy_sweep_recovers_within_the_noise() -> None:
    rng = np.random.default_rng(27)
    sigma = 0.05 * MM
    K = 72
    ecc = random_eccentricity(rng)
    T_0_F, tips = sweep(rng, ecc, np.linspace(0, 2 * np.pi, K, endpoint=False))
    est = eccentricity_from_sweep(T_0_F, tips + rng.normal(scale=sigma, size=tips.shape))
    # each component of e is the mean of K noisy readings
    bound = 4 * sigma / np.sqrt(K)
    assert abs(est.dx - ecc.dx) < bound
    assert abs(est.dy - ecc.dy) < bound
    assert abs(est.length - ecc.length) < bound
    assert 0.8 * sigma * np.sqrt(3) < est.rms_residual < 1.2 * sigma * np.sqrt(3)


def plane_sweep(
    rng: np.random.Generator, ecc: Eccentricity, angles: np.ndarray, sheet_origin: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tool pointing down onto a plane S (z_F = -z_S), tip touching it; marks read on a shifted sheet."""
    T_0_S = random_transforms(rng)
    e = ecc.tip_in_flange
    T_S_F0 = transform_from(rot_x(np.pi) @ rot_z(rng.uniform(-np.pi, np.pi)), [0.02, -0.03, e[2]])
    T_0_F = roll_sweep_poses(T_0_S @ T_S_F0, angles)
    tips_S = transform_points(np.linalg.inv(T_0_S) @ T_0_F, e)
    np.testing.assert_allclose(tips_S[:, 2], 0.0, atol=1e-12)  # the scene is what it claims
    return T_0_F, tips_S[:, :2] - sheet_origin, T_0_S


def test_plane_sweep_recovers_eccentricity() -> None:
    rng = np.random.default_rng(28)
    ecc = random_eccentricity(rng)
    angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    T_0_F, marks, T_0_S = plane_sweep(rng, ecc, angles, np.zeros(2))
    est = eccentricity_from_plane_sweep(T_0_F, marks, T_0_S)
    assert (est.dx, est.dy, est.length) == pytest.approx((ecc.dx, ecc.dy, ecc.length), abs=1e-12)
    # a sheet laid at an unknown place: the offset is fitted away
    T_0_F, marks, T_0_S = plane_sweep(rng, ecc, angles, np.array([0.013, -0.021]))
    est = eccentricity_from_plane_sweep(T_0_F, marks, T_0_S, fit_plane_origin=True)
    assert (est.dx, est.dy, est.length) == pytest.approx((ecc.dx, ecc.dy, ecc.length), abs=1e-12)
    assert est.rms_residual < 1e-12
    # ... and not fitting it is visibly wrong
    est = eccentricity_from_plane_sweep(T_0_F, marks, T_0_S)
    assert est.rms_residual > 1 * MM


def test_plane_sweep_rejects_short_sweeps_and_bad_marks() -> None:
    rng = np.random.default_rng(29)
    ecc = random_eccentricity(rng)
    T_0_F, marks, T_0_S = plane_sweep(rng, ecc, np.radians(np.linspace(0, 45, 10)), np.zeros(2))
    with pytest.raises(InvalidInput) as info:
        eccentricity_from_plane_sweep(T_0_F, marks, T_0_S, fit_plane_origin=True)
    assert info.value.field == "T_0_F"
    T_0_F, marks, T_0_S = plane_sweep(rng, ecc, np.radians([0, 120, 240]), np.zeros(2))
    with pytest.raises(InvalidInput) as info:
        eccentricity_from_plane_sweep(T_0_F, np.zeros((3, 3)), T_0_S)
    assert info.value.field == "points_in_plane"
    with pytest.raises(InvalidInput) as info:
        eccentricity_from_plane_sweep(T_0_F, marks, np.stack([T_0_S, T_0_S]))
    assert info.value.field == "T_0_S"


def test_correction_is_the_minimal_rotation_onto_the_real_axis() -> None:
    rng = np.random.default_rng(30)
    for _ in range(20):
        ecc = random_eccentricity(rng)
        R = eccentricity_correction(ecc)
        u = ecc.tip_in_flange / ecc.length
        np.testing.assert_allclose(R[:3, :3] @ [0, 0, 1], u, atol=1e-15)
        np.testing.assert_array_equal(R[:3, 3], 0.0)
        np.testing.assert_array_equal(R[3], [0, 0, 0, 1])
        # minimal: its angle is the angle between z_F and the axis, nothing more
        assert rotation_angle_between(np.eye(3), R[:3, :3]) == pytest.approx(np.arccos(u[2]), abs=1e-12)
    np.testing.assert_allclose(eccentricity_correction(Eccentricity(0.0, 0.0, 0.4)), np.eye(4), atol=0)


def test_thesis_small_angle_form_agrees_to_first_order() -> None:
    # Thesis 3.3.6 with the axes put right: a deviation along x is a turn about y.
    rng = np.random.default_rng(31)
    direction = rng.normal(size=2)
    direction /= np.linalg.norm(direction)
    l = 0.4
    errors = []
    literal_errors = []
    for dev in (4e-3, 4e-4):
        ecc = Eccentricity(dx=float(dev * direction[0]), dy=float(dev * direction[1]), length=l)
        R = eccentricity_correction(ecc)[:3, :3]
        approx = rot_y(np.arcsin(ecc.dx / l)) @ rot_x(-np.arcsin(ecc.dy / l))
        literal = rot_x(np.arcsin(ecc.dx / l)) @ rot_y(np.arcsin(ecc.dy / l))  # as printed
        errors.append(rotation_angle_between(R, approx))
        literal_errors.append(rotation_angle_between(R, literal))
    tilt = 4e-3 / l
    assert errors[0] < tilt**2  # second order
    assert errors[0] / errors[1] > 50  # shrinks quadratically (ideally 100)
    assert literal_errors[0] > tilt  # the printed axes are wrong at first order
    assert literal_errors[0] / literal_errors[1] == pytest.approx(10, rel=0.05)


@pytest.mark.parametrize("seed", [32, 33])
def test_compensated_flange_puts_real_instrument_on_the_ideal_axis(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ecc_true = random_eccentricity(rng, max_dev=5 * MM)
    T_0_F, tips = sweep(rng, ecc_true, np.linspace(0, 2 * np.pi, 36, endpoint=False))
    est = eccentricity_from_sweep(T_0_F, tips)
    T_ideal = random_transforms(rng, 500)
    T_real = compensate_flange_pose(T_ideal, est)
    assert T_real.shape == (500, 4, 4)
    e = ecc_true.tip_in_flange
    intended_tip = transform_points(T_ideal, [0.0, 0.0, ecc_true.length])
    np.testing.assert_allclose(transform_points(T_real, e), intended_tip, atol=1e-9)
    # the real axis runs from the flange origin along R e/|e|; the ideal one along z_F
    np.testing.assert_allclose(T_real[:, :3, 3], T_ideal[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(T_real[:, :3, :3] @ (e / np.linalg.norm(e)), T_ideal[:, :3, 2], atol=1e-9)
    # uncompensated, the tip misses by the lateral deviation
    miss = np.linalg.norm(transform_points(T_ideal, e) - intended_tip, axis=1)
    np.testing.assert_allclose(miss, np.hypot(ecc_true.dx, ecc_true.dy), rtol=1e-3)


def test_compensate_names_bad_pose() -> None:
    with pytest.raises(InvalidPose) as info:
        compensate_flange_pose(np.zeros((4, 4)), Eccentricity(0.001, 0.0, 0.4))
    assert info.value.field == "T_0_F_ideal"
