"""PHANToM kinematics and force generation (thesis 2.5, 3.1.3, A.5)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.errors import ConfigError, InvalidInput, InvalidPose, JointLimitViolation, Singular, Unreachable
from shared.kinematics.phantom import (
    DEFAULT_JOINT_LIMITS,
    PhantomGeometry,
    force_matrix,
    joints_from_pose,
    joints_from_pose_batch,
    pose_from_joints,
    servo_scales_from_force,
    servo_torques_from_force,
    wrist_from_joints,
    wrist_jacobian,
)
from shared.kinematics.transforms import FloatArray, rotation_angle_between

L = 0.20955
FLIP = np.diag([-1.0, -1.0, 1.0])
NORMAL = PhantomGeometry()
UPSIDE_DOWN = PhantomGeometry(upside_down=True)
WIDE = PhantomGeometry(
    joint_limits=np.array([[-np.pi, np.pi], [-1.0, 1.2], [-1.5, 1.5], [-np.pi, np.pi], [-1.6, 1.6], [-np.pi, np.pi]])
)


def random_joints(rng: np.random.Generator, n: int, limits: FloatArray = DEFAULT_JOINT_LIMITS) -> FloatArray:
    return rng.uniform(limits[:, 0], limits[:, 1], size=(n, 6))


def arm_points(q3: FloatArray, l1: float = L, l2: float = L) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Shoulder, elbow and wrist built link by link from the description of fig. 3.2 (normal mounting).

    Servo 1's axis is vertical through the shoulder; at home the upper arm points to +z_P
    and the forearm hangs down from the elbow to the origin of P.
    """
    a, b, g = q3[..., 0], q3[..., 1], q3[..., 2]
    shoulder = np.broadcast_to(np.array([0.0, l2, -l1]), q3.shape)
    radial = np.stack([np.sin(a), np.zeros_like(a), np.cos(a)], axis=-1)
    up = np.array([0.0, 1.0, 0.0])
    upper = np.cos(b)[..., None] * radial + np.sin(b)[..., None] * up
    forearm = np.sin(g)[..., None] * radial - np.cos(g)[..., None] * up  # absolute: parallelogram
    elbow = shoulder + l1 * upper
    return shoulder, elbow, elbow + l2 * forearm


def numeric_jacobian(q3: FloatArray, geometry: PhantomGeometry, h: float = 1e-6) -> FloatArray:
    J = np.empty((*q3.shape[:-1], 3, 3))
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        J[..., :, i] = (wrist_from_joints(q3 + e, geometry) - wrist_from_joints(q3 - e, geometry)) / (2 * h)
    return J


def angular_axis(q: FloatArray, joint: int, geometry: PhantomGeometry, h: float = 1e-6) -> FloatArray:
    """Unit axis of the rotation the stylus frame makes when one joint moves."""
    e = np.zeros(6)
    e[joint] = h
    dR = (pose_from_joints(q + e, geometry)[..., :3, :3] - pose_from_joints(q - e, geometry)[..., :3, :3]) / (2 * h)
    W = dR @ np.swapaxes(pose_from_joints(q, geometry)[..., :3, :3], -1, -2)
    w = np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)
    axis: FloatArray = w / np.linalg.norm(w, axis=-1, keepdims=True)
    return axis


# --------------------------------------------------------------------------- geometry


def test_geometry_validation_names_the_field() -> None:
    with pytest.raises(ConfigError) as e:
        PhantomGeometry(l1=-0.1)
    assert e.value.field == "l1"
    with pytest.raises(ConfigError) as e:
        PhantomGeometry(joint_limits=np.zeros((5, 2)))
    assert e.value.field == "joint_limits"
    bad = DEFAULT_JOINT_LIMITS.copy()
    bad[2] = [1.0, 0.5]
    with pytest.raises(ConfigError) as e:
        PhantomGeometry(joint_limits=bad)
    assert e.value.details["joint"] == 2
    with pytest.raises(ConfigError):
        PhantomGeometry(min_axis_distance=float("nan"))


def test_geometry_is_comparable_and_hashable() -> None:
    a = PhantomGeometry(upside_down=True)
    b = PhantomGeometry(upside_down=True, joint_limits=DEFAULT_JOINT_LIMITS.tolist())
    assert a == b and hash(a) == hash(b)
    assert a != NORMAL
    assert not a.joint_limits.flags.writeable


def test_default_limits_keep_clear_of_the_singular_postures() -> None:
    lim = DEFAULT_JOINT_LIMITS
    worst_d = L * np.cos(max(abs(lim[1, 0]), abs(lim[1, 1]))) + L * np.sin(lim[2, 0])
    assert worst_d > NORMAL.min_axis_distance
    worst_elbow = max(lim[2, 1] - lim[1, 0], lim[1, 1] - lim[2, 0])
    assert np.cos(worst_elbow) > NORMAL.min_elbow_cos


# --------------------------------------------------------------------------- forward kinematics


def test_home_posture_is_the_origin_with_the_axes_of_p() -> None:
    np.testing.assert_allclose(pose_from_joints(np.zeros(6), NORMAL), np.eye(4), atol=1e-15)
    np.testing.assert_allclose(pose_from_joints(np.zeros(6), UPSIDE_DOWN), np.diag([-1.0, -1.0, 1.0, 1.0]), atol=1e-15)


def test_wrist_matches_the_arm_built_link_by_link() -> None:
    q = random_joints(np.random.default_rng(1), 1000, WIDE.joint_limits)[:, :3]
    _, _, wrist = arm_points(q)
    np.testing.assert_allclose(wrist_from_joints(q, NORMAL), wrist, atol=1e-14)
    np.testing.assert_allclose(wrist_from_joints(q, UPSIDE_DOWN), wrist @ FLIP, atol=1e-14)
    np.testing.assert_allclose(pose_from_joints(np.c_[q, q], NORMAL)[:, :3, 3], wrist, atol=1e-14)


def test_wrist_with_unequal_links() -> None:
    g = PhantomGeometry(l1=0.2, l2=0.3)
    q = random_joints(np.random.default_rng(2), 100)[:, :3]
    np.testing.assert_allclose(wrist_from_joints(q, g), arm_points(q, 0.2, 0.3)[2], atol=1e-14)
    np.testing.assert_allclose(wrist_from_joints(np.zeros(3), g), 0.0, atol=1e-15)


def test_parallelogram_upper_arm_does_not_turn_the_stylus() -> None:
    q = random_joints(np.random.default_rng(3), 200)
    q2 = q.copy()
    q2[:, 1] = np.random.default_rng(4).uniform(DEFAULT_JOINT_LIMITS[1, 0], DEFAULT_JOINT_LIMITS[1, 1], size=200)
    R1 = pose_from_joints(q, NORMAL)[:, :3, :3]
    R2 = pose_from_joints(q2, NORMAL)[:, :3, :3]
    np.testing.assert_allclose(R1, R2, atol=1e-14)


def test_gimbal_axes() -> None:
    q = random_joints(np.random.default_rng(5), 300)
    _, elbow, wrist = arm_points(q[:, :3])
    forearm = (wrist - elbow) / L
    T = pose_from_joints(q, NORMAL)
    # The first gimbal joint swivels about the forearm, the last twists the stylus about its own axis z_Y.
    np.testing.assert_allclose(angular_axis(q, 3, NORMAL), forearm, atol=1e-8)
    np.testing.assert_allclose(angular_axis(q, 5, NORMAL), T[:, :3, 2], atol=1e-8)
    bend = angular_axis(q, 4, NORMAL)
    np.testing.assert_allclose(np.sum(bend * forearm, axis=-1), 0.0, atol=1e-8)
    np.testing.assert_allclose(np.sum(bend * T[:, :3, 2], axis=-1), 0.0, atol=1e-8)
    # Servo 1 turns everything about y_P.
    np.testing.assert_allclose(np.abs(angular_axis(q, 0, NORMAL)), np.tile([0.0, 1.0, 0.0], (300, 1)), atol=1e-8)


def test_stylus_points_along_z_p_at_home_orientation() -> None:
    for alpha in (-0.5, 0.0, 0.7):
        q = np.array([alpha, 0.3, 0.2, 0.0, 0.0, 0.0])
        z = pose_from_joints(q, NORMAL)[:3, 2]
        # gamma tilts the forearm and the gimbal with it; alpha yaws it.
        expected = np.array([np.sin(alpha) * np.cos(0.2), np.sin(0.2), np.cos(alpha) * np.cos(0.2)])
        np.testing.assert_allclose(z, expected, atol=1e-14)


def test_forward_rejects_bad_joints() -> None:
    with pytest.raises(InvalidInput) as e:
        pose_from_joints(np.zeros(5), NORMAL)
    assert e.value.field == "q"
    with pytest.raises(InvalidInput) as e:
        wrist_from_joints([0.0, np.nan, 0.0], NORMAL)
    assert e.value.field == "q3"


# --------------------------------------------------------------------------- inverse kinematics


@pytest.mark.parametrize("geometry", [NORMAL, UPSIDE_DOWN], ids=["normal", "upside_down"])
def test_inverse_round_trip_batch(geometry: PhantomGeometry) -> None:
    q = random_joints(np.random.default_rng(10), 10_000)
    T = pose_from_joints(q, geometry)
    q_ik, ok = joints_from_pose_batch(T, geometry)
    assert ok.all()
    np.testing.assert_allclose(q_ik, q, atol=1e-9, rtol=0)
    T_ik = pose_from_joints(q_ik, geometry)
    assert np.max(np.linalg.norm(T_ik[:, :3, 3] - T[:, :3, 3], axis=-1)) < 1e-9
    assert np.max(rotation_angle_between(T_ik[:, :3, :3], T[:, :3, :3])) < 1e-9


@pytest.mark.parametrize("geometry", [NORMAL, UPSIDE_DOWN], ids=["normal", "upside_down"])
def test_inverse_round_trip_single(geometry: PhantomGeometry) -> None:
    for q in random_joints(np.random.default_rng(11), 200):
        np.testing.assert_allclose(joints_from_pose(pose_from_joints(q, geometry), geometry), q, atol=1e-9, rtol=0)


def test_poses_at_the_joint_limits_round_trip() -> None:
    corners = np.array(np.meshgrid(*([0, 1],) * 6, indexing="ij")).reshape(6, -1).T
    q = np.where(corners == 0, DEFAULT_JOINT_LIMITS[:, 0], DEFAULT_JOINT_LIMITS[:, 1])
    q_ik, ok = joints_from_pose_batch(pose_from_joints(q, NORMAL), NORMAL)
    assert ok.all()
    np.testing.assert_allclose(q_ik, q, atol=1e-9, rtol=0)
    assert np.all((q_ik >= DEFAULT_JOINT_LIMITS[:, 0]) & (q_ik <= DEFAULT_JOINT_LIMITS[:, 1]))


def test_upside_down_is_a_half_turn_about_z_p() -> None:
    q = random_joints(np.random.default_rng(12), 100)
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    np.testing.assert_allclose(pose_from_joints(q, UPSIDE_DOWN), flip @ pose_from_joints(q, NORMAL), atol=1e-15)


def test_inverse_rejects_malformed_poses() -> None:
    T = pose_from_joints(np.zeros(6), NORMAL)
    T[0, 3] = np.nan
    with pytest.raises(InvalidPose) as e:
        joints_from_pose(T, NORMAL)
    assert e.value.field == "T_P_Y"
    with pytest.raises(InvalidPose) as e:
        joints_from_pose(np.eye(3), NORMAL)
    assert e.value.field == "T_P_Y"
    with pytest.raises(InvalidPose):
        joints_from_pose(np.stack([np.eye(4)] * 2), NORMAL)
    with pytest.raises(InvalidInput) as e_input:
        joints_from_pose(np.eye(4), NORMAL, q_ref=np.zeros(5))
    assert e_input.value.field == "q_ref"


def test_inverse_out_of_reach() -> None:
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]  # 0.71 m from servo 2's axis, the arm reaches 0.42 m
    with pytest.raises(Unreachable) as e:
        joints_from_pose(T, NORMAL)
    assert e.value.field == "T_P_Y"
    q, ok = joints_from_pose_batch(np.stack([T, np.eye(4)]), NORMAL)
    assert ok.tolist() == [False, True]
    assert np.all(np.isnan(q[0])) and np.allclose(q[1], 0.0, atol=1e-15)


@pytest.mark.parametrize("joint, value", [(0, 1.2), (1, 1.0), (2, -0.4), (3, 2.6), (4, 1.4), (5, -2.8)])
def test_inverse_names_the_joint_beyond_its_limit(joint: int, value: float) -> None:
    q = np.array([0.1, 0.2, 0.3, 0.2, 0.1, 0.3])
    q[joint] = value
    with pytest.raises(JointLimitViolation) as e:
        joints_from_pose(pose_from_joints(q, NORMAL), NORMAL)
    assert e.value.field == "T_P_Y"
    assert e.value.details["joint"] == joint
    assert e.value.details["value"] == pytest.approx(value, abs=1e-9)
    _, ok = joints_from_pose_batch(pose_from_joints(q, NORMAL), NORMAL)
    assert not ok


def test_q_ref_fixes_alpha_on_servo_1_axis() -> None:
    beta = -0.5
    gamma = -np.arcsin(np.cos(beta))  # l1 = l2: d = 0, the wrist on servo 1's axis, below the shoulder
    q_true = np.array([0.0, beta, gamma, 0.3, 0.2, -0.1])
    T = pose_from_joints(q_true, WIDE)
    assert np.hypot(T[0, 3], T[2, 3] + L) < 1e-15
    q = joints_from_pose(T, WIDE, q_ref=[0.7, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert q[0] == pytest.approx(0.7)
    np.testing.assert_allclose(pose_from_joints(q, WIDE), T, atol=1e-12)


def test_q_ref_fixes_the_swivel_in_the_gimbal_lock() -> None:
    for q5 in (-np.pi / 2, np.pi / 2):
        g = PhantomGeometry(joint_limits=np.r_[WIDE.joint_limits[:4], [[-2.0, 2.0]], WIDE.joint_limits[5:]])
        q_true = np.array([0.2, 0.3, 0.4, 0.5, q5, -0.3])
        T = pose_from_joints(q_true, g)
        q = joints_from_pose(T, g, q_ref=[0.0, 0.0, 0.0, -0.8, 0.0, 0.0])
        assert q[3] == pytest.approx(-0.8)
        assert q[4] == pytest.approx(q5)
        np.testing.assert_allclose(pose_from_joints(q, g), T, atol=1e-12)
        q = joints_from_pose(T, g)
        assert q[3] == 0.0
        np.testing.assert_allclose(pose_from_joints(q, g), T, atol=1e-12)


def test_solutions_beyond_the_default_limits_are_found_when_allowed() -> None:
    rng = np.random.default_rng(13)
    q = random_joints(rng, 3000, WIDE.joint_limits)
    q = q[np.cos(q[:, 2] - q[:, 1]) > 0.05][:2000]  # the parallelogram keeps |gamma - beta| < pi/2
    T = pose_from_joints(q, WIDE)
    q_ik, ok = joints_from_pose_batch(T, WIDE)
    assert ok.all()
    np.testing.assert_allclose(pose_from_joints(q_ik, WIDE), T, atol=1e-9)
    # With q_ref the solution itself comes back, also with the wrist behind servo 1's axis
    # (d < 0) and on the far side of the gimbal's singularity (|q5| > pi/2).
    d = L * np.cos(q[:, 1]) + L * np.sin(q[:, 2])
    behind, beyond = np.flatnonzero(d < 0), np.flatnonzero(np.abs(q[:, 4]) > np.pi / 2)
    assert behind.size > 20 and beyond.size > 5
    for qi in q[np.r_[behind[:20], beyond[:20], np.arange(20)]]:
        np.testing.assert_allclose(joints_from_pose(pose_from_joints(qi, WIDE), WIDE, q_ref=qi), qi, atol=1e-9)


def test_q_ref_unwraps_revolute_angles() -> None:
    g = PhantomGeometry(joint_limits=np.r_[DEFAULT_JOINT_LIMITS[:5], [[-4.0, 4.0]]])
    q_true = np.array([0.1, 0.2, 0.3, 0.1, 0.2, 3.5])
    T = pose_from_joints(q_true, g)
    assert joints_from_pose(T, g)[5] == pytest.approx(3.5 - 2 * np.pi)
    assert joints_from_pose(T, g, q_ref=[0, 0, 0, 0, 0, 3.0])[5] == pytest.approx(3.5)


# --------------------------------------------------------------------------- force generation


@pytest.mark.parametrize("geometry", [NORMAL, UPSIDE_DOWN, PhantomGeometry(l1=0.2, l2=0.25)], ids=str)
def test_force_matrix_is_c1_times_inverse_jacobian_transpose(geometry: PhantomGeometry) -> None:
    q = random_joints(np.random.default_rng(20), 500)[:, :3]
    J = numeric_jacobian(q, geometry)
    np.testing.assert_allclose(
        force_matrix(q, geometry), geometry.l1 * np.swapaxes(np.linalg.inv(J), -1, -2), atol=1e-7
    )
    np.testing.assert_allclose(wrist_jacobian(q, geometry), J, atol=1e-8)


def test_servo_forces_point_along_the_links() -> None:
    q = random_joints(np.random.default_rng(21), 300)[:, :3]
    shoulder, elbow, wrist = arm_points(q)
    F = force_matrix(q, NORMAL)
    forearm = (wrist - elbow) / L
    upper = (elbow - shoulder) / L
    k = np.cos(q[:, 1] - q[:, 2])[:, None]
    # Servo 2's force lies along the forearm, servo 3's along the upper arm (thesis 3.1.3, corrected).
    np.testing.assert_allclose(F[:, :, 1], -forearm / k, atol=1e-12)
    np.testing.assert_allclose(F[:, :, 2], upper / k, atol=1e-12)
    d = np.hypot(wrist[:, 0], wrist[:, 2] + L)[:, None]
    np.testing.assert_allclose(np.linalg.norm(F[:, :, 0], axis=-1, keepdims=True), L / d, atol=1e-12)
    np.testing.assert_allclose(F[:, 1, 0], 0.0, atol=1e-15)


@pytest.mark.parametrize("geometry", [NORMAL, UPSIDE_DOWN], ids=["normal", "upside_down"])
def test_servo_scales_solve_eq_3_5(geometry: PhantomGeometry) -> None:
    rng = np.random.default_rng(22)
    q = random_joints(rng, 500)[:, :3]
    f = rng.uniform(-8.5, 8.5, size=(500, 3))
    sigma = servo_scales_from_force(q, f, geometry)
    J = numeric_jacobian(q, geometry)
    np.testing.assert_allclose(sigma, np.einsum("nji,nj->ni", J, f) / geometry.l1, atol=1e-7)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", force_matrix(q, geometry), sigma), f, atol=1e-10)
    np.testing.assert_allclose(servo_torques_from_force(q, f, geometry), sigma * geometry.l1, atol=1e-14)
    single = servo_scales_from_force(q[0], f[0], geometry)
    assert single.shape == (3,)
    np.testing.assert_allclose(single, sigma[0], atol=1e-14)


def test_virtual_work() -> None:
    rng = np.random.default_rng(23)
    q = random_joints(rng, 500)[:, :3]
    f = rng.normal(size=(500, 3))
    dq = rng.normal(size=(500, 3)) * 1e-5
    tau = servo_torques_from_force(q, f, NORMAL)
    # Work done by the wrist force over a small motion equals the work of the servo torques.
    dw = (wrist_from_joints(q + dq, NORMAL) - wrist_from_joints(q - dq, NORMAL)) / 2
    np.testing.assert_allclose(np.sum(tau * dq, axis=-1), np.sum(f * dw, axis=-1), atol=1e-14)


def test_servo_1_torque_is_the_moment_about_its_axis() -> None:
    rng = np.random.default_rng(24)
    q = random_joints(rng, 200)[:, :3]
    f = rng.normal(size=(200, 3))
    shoulder, _, wrist = arm_points(q)
    moment = np.cross(wrist - shoulder, f)[:, 1]
    np.testing.assert_allclose(servo_torques_from_force(q, f, NORMAL)[:, 0], moment, atol=1e-14)


def test_forces_refused_near_servo_1_axis() -> None:
    beta = 0.9
    for d, refused in ((0.03, True), (0.049, True), (0.051, False), (-0.03, True)):
        gamma = np.arcsin((d - L * np.cos(beta)) / L)
        q3 = np.array([0.2, beta, gamma])
        assert np.hypot(*wrist_from_joints(q3, NORMAL)[[0, 2]] + [0.0, L]) == pytest.approx(abs(d))
        if refused:
            with pytest.raises(Singular) as e:
                servo_scales_from_force(q3, [1.0, 0.0, 0.0], NORMAL)
            assert e.value.field == "q3"
            assert e.value.details["axis_distance"] == pytest.approx(abs(d))
            with pytest.raises(Singular):
                force_matrix(q3, NORMAL)
        else:
            assert np.all(np.isfinite(servo_scales_from_force(q3, [1.0, 0.0, 0.0], NORMAL)))


def test_forces_refused_with_the_arm_stretched() -> None:
    beta = 0.1
    q3 = np.array([0.0, beta, beta + np.pi / 2 - 0.05])  # |cos(gamma - beta)| = 0.05
    with pytest.raises(Singular) as e:
        servo_scales_from_force(q3, [0.0, 1.0, 0.0], NORMAL)
    assert e.value.field == "q3"
    assert "stretched" in str(e.value)
    with pytest.raises(Singular):
        force_matrix(np.stack([np.zeros(3), q3]), NORMAL)


def test_upside_down_flips_forces_consistently() -> None:
    rng = np.random.default_rng(25)
    q = random_joints(rng, 300)[:, :3]
    f = rng.normal(size=(300, 3))
    np.testing.assert_allclose(wrist_from_joints(q, UPSIDE_DOWN), wrist_from_joints(q, NORMAL) @ FLIP, atol=1e-15)
    np.testing.assert_allclose(force_matrix(q, UPSIDE_DOWN), FLIP @ force_matrix(q, NORMAL), atol=1e-13)
    # A force in P is the flipped force in the device's own frame: same torques.
    np.testing.assert_allclose(
        servo_scales_from_force(q, f, UPSIDE_DOWN), servo_scales_from_force(q, f @ FLIP, NORMAL), atol=1e-13
    )
    # Gravity-like load: pushing down in P pushes up in the turned device.
    sigma = servo_scales_from_force(q, np.tile([0.0, -1.0, 0.0], (300, 1)), UPSIDE_DOWN)
    np.testing.assert_allclose(sigma, servo_scales_from_force(q, np.tile([0.0, 1.0, 0.0], (300, 1)), NORMAL))


def test_force_inputs_are_validated() -> None:
    with pytest.raises(InvalidPose) as e:
        servo_scales_from_force(np.zeros(3) + 0.2, [1.0, np.inf, 0.0], NORMAL)
    assert e.value.field == "f_P"
    with pytest.raises(InvalidInput) as e_input:
        force_matrix(np.zeros(2), NORMAL)
    assert e_input.value.field == "q3"
