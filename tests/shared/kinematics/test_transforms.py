"""Tests for shared.kinematics.transforms (thesis 3.3.2-3.3.4, A.1).

Reference values come from pytransform3d, from closed forms written out here,
or from the thesis text; never from the module under test. Random inputs are
seeded and vectorized.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from shared.errors import InvalidInput, InvalidPose
from shared.kinematics import transforms as tf

Array = NDArray[np.float64]

N = 10_000  # vectorized checks
N_REF = 200  # checks that loop over pytransform3d's single-value functions
PI = np.pi


@pytest.fixture
def pr() -> Any:
    return pytest.importorskip("pytransform3d.rotations")


@pytest.fixture
def pt() -> Any:
    return pytest.importorskip("pytransform3d.transformations")


# --------------------------------------------------------------------------- helpers


def random_rotations(rng: np.random.Generator, n: int) -> Array:
    """Haar-distributed rotations from the QR decomposition of Gaussian matrices."""
    Q, Rq = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    Q = Q * np.sign(np.diagonal(Rq, axis1=-2, axis2=-1))[:, None, :]
    Q[np.linalg.det(Q) < 0, :, 0] *= -1.0
    return np.asarray(Q, dtype=np.float64)


def random_unit(rng: np.random.Generator, n: int) -> Array:
    v = rng.normal(size=(n, 3))
    return np.asarray(v / np.linalg.norm(v, axis=-1, keepdims=True), dtype=np.float64)


def random_quaternions(rng: np.random.Generator, n: int) -> Array:
    q = rng.normal(size=(n, 4))
    return np.asarray(q / np.linalg.norm(q, axis=-1, keepdims=True), dtype=np.float64)


def rodrigues(k: Array, theta: Array) -> Array:
    """R = cos(t) I + sin(t) [k]x + (1 - cos(t)) k k^T for unit k, written out independently."""
    c, s = np.cos(theta)[..., None, None], np.sin(theta)[..., None, None]
    x, y, z = k[..., 0], k[..., 1], k[..., 2]
    zero = np.zeros_like(x)
    Kx = np.stack([np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], -2)
    return c * np.eye(3) + s * Kx + (1.0 - c) * (k[..., :, None] * k[..., None, :])


def quat_angle(q1: Array, q2: Array) -> Array:
    """Angle of the rotation between two unit quaternions (sign-blind), robust for small angles."""
    # |q1 - q2| = 2 sin(phi / 2) for the 4-D angle phi, and the rotation angle is 2 phi.
    s = np.where(np.sum(q1 * q2, axis=-1) < 0, -1.0, 1.0)[..., None]
    n = np.linalg.norm(q1 - s * q2, axis=-1)
    return np.asarray(4.0 * np.arcsin(np.clip(n / 2.0, 0.0, 1.0)), dtype=np.float64)


def same_rotation_quat(q1: Array, q2: Array, atol: float) -> None:
    """q1 == +-q2 per row."""
    s = np.where(np.sum(q1 * q2, axis=-1) < 0, -1.0, 1.0)[..., None]
    np.testing.assert_allclose(q1, s * q2, rtol=0, atol=atol)


def angle_diff(a: Array | float, b: Array | float) -> Array:
    """|a - b| wrapped into [0, pi]."""
    return np.asarray(np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b))))), dtype=np.float64)


def assert_rotations(R: Array, atol: float = 1e-12) -> None:
    I = np.eye(3)
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(I, R.shape), rtol=0, atol=atol)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, rtol=0, atol=atol)


# --------------------------------------------------------------------------- elementary rotations


def test_elementary_rotations_are_right_handed() -> None:
    ex, ey, ez = np.eye(3)
    np.testing.assert_allclose(tf.rot_x(PI / 2) @ ey, ez, atol=1e-15)
    np.testing.assert_allclose(tf.rot_y(PI / 2) @ ez, ex, atol=1e-15)
    np.testing.assert_allclose(tf.rot_z(PI / 2) @ ex, ey, atol=1e-15)


def test_elementary_rotations_match_pytransform3d(pr: Any) -> None:
    rng = np.random.default_rng(1)
    angles = rng.uniform(-2 * PI, 2 * PI, N_REF)
    ours = [tf.rot_x(angles), tf.rot_y(angles), tf.rot_z(angles)]
    for basis in range(3):
        ref = np.array([pr.active_matrix_from_angle(basis, a) for a in angles])
        np.testing.assert_allclose(ours[basis], ref, rtol=0, atol=1e-14)


# --------------------------------------------------------------------------- Z-Y-X Euler


def test_zyx_matches_pytransform3d_intrinsic(pr: Any) -> None:
    rng = np.random.default_rng(10)
    e = rng.uniform(-PI, PI, (N_REF, 3))
    ref = np.array([pr.matrix_from_euler(ei, 2, 1, 0, False) for ei in e])
    np.testing.assert_allclose(tf.matrix_from_euler_zyx(e[:, 0], e[:, 1], e[:, 2]), ref, rtol=0, atol=1e-14)
    # pytransform3d's extraction agrees wherever the angles are unique.
    back = np.array([pr.euler_from_matrix(Ri, 2, 1, 0, False) for Ri in ref])
    ours = np.stack(tf.euler_zyx_from_matrix(ref), -1)
    assert np.max(angle_diff(ours, back)) < 1e-10


def test_zyx_matches_pytransform3d_batch() -> None:
    br = pytest.importorskip("pytransform3d.batch_rotations")
    rng = np.random.default_rng(11)
    e = rng.uniform(-PI, PI, (N, 3))
    ref = br.active_matrices_from_intrinsic_euler_angles(2, 1, 0, e)
    np.testing.assert_allclose(tf.matrix_from_euler_zyx(e[:, 0], e[:, 1], e[:, 2]), ref, rtol=0, atol=1e-14)


def test_zyx_roundtrip_regular_angles() -> None:
    rng = np.random.default_rng(12)
    a = rng.uniform(-PI, PI, N)
    b = rng.uniform(-PI / 2 + 1e-3, PI / 2 - 1e-3, N)
    c = rng.uniform(-PI, PI, N)
    a2, b2, c2 = tf.euler_zyx_from_matrix(tf.matrix_from_euler_zyx(a, b, c))
    assert np.max(angle_diff(a2, a)) < 1e-11
    np.testing.assert_allclose(b2, b, rtol=0, atol=1e-11)
    assert np.max(angle_diff(c2, c)) < 1e-11


def test_zyx_roundtrip_random_matrices() -> None:
    R = random_rotations(np.random.default_rng(13), N)
    a, b, c = tf.euler_zyx_from_matrix(R)
    assert np.all(np.abs(b) <= PI / 2)
    assert np.all(np.abs(a) <= PI) and np.all(np.abs(c) <= PI)
    np.testing.assert_allclose(tf.matrix_from_euler_zyx(a, b, c), R, rtol=0, atol=1e-13)


@pytest.mark.parametrize("b", [PI / 2, -PI / 2])
def test_zyx_singular(b: float) -> None:
    rng = np.random.default_rng(14)
    a = rng.uniform(-PI, PI, N)
    c = rng.uniform(-PI, PI, N)
    R = tf.matrix_from_euler_zyx(a, np.full(N, b), c)
    a2, b2, c2 = tf.euler_zyx_from_matrix(R)
    # Only a - c (b = +pi/2) or a + c (b = -pi/2) is defined: compare matrices.
    np.testing.assert_allclose(tf.matrix_from_euler_zyx(a2, b2, c2), R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b2, b, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(c2, 0.0)
    assert np.max(angle_diff(a2, a - c if b > 0 else a + c)) < 1e-12


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_zyx_near_singular(sign: float) -> None:
    rng = np.random.default_rng(15)
    eps = 10.0 ** -rng.uniform(3, 16, N)
    a = rng.uniform(-PI, PI, N)
    c = rng.uniform(-PI, PI, N)
    R = tf.matrix_from_euler_zyx(a, sign * (PI / 2 - eps), c)
    np.testing.assert_allclose(tf.matrix_from_euler_zyx(*tf.euler_zyx_from_matrix(R)), R, rtol=0, atol=1e-11)


# --------------------------------------------------------------------------- Z-Y-Z Euler


def test_zyz_matches_pytransform3d_intrinsic(pr: Any) -> None:
    rng = np.random.default_rng(20)
    e = rng.uniform(-PI, PI, (N_REF, 3))
    e[:, 1] = np.abs(e[:, 1])
    ref = np.array([pr.matrix_from_euler(ei, 2, 1, 2, False) for ei in e])
    np.testing.assert_allclose(tf.matrix_from_euler_zyz(e[:, 0], e[:, 1], e[:, 2]), ref, rtol=0, atol=1e-14)
    # pytransform3d returns b in [0, pi], as our default branch does.
    back = np.array([pr.euler_from_matrix(Ri, 2, 1, 2, False) for Ri in ref])
    ours = np.stack(tf.euler_zyz_from_matrix(ref), -1)
    assert np.max(angle_diff(ours, back)) < 1e-10


def test_zyz_roundtrip_both_branches() -> None:
    rng = np.random.default_rng(21)
    a = rng.uniform(-PI, PI, N)
    b = rng.uniform(1e-3, PI - 1e-3, N)
    c = rng.uniform(-PI, PI, N)
    R = tf.matrix_from_euler_zyz(a, b, c)
    a2, b2, c2 = tf.euler_zyz_from_matrix(R)
    assert np.max(angle_diff(a2, a)) < 1e-11
    np.testing.assert_allclose(b2, b, rtol=0, atol=1e-11)
    assert np.max(angle_diff(c2, c)) < 1e-11
    # The other branch is (a + pi, -b, c + pi), as documented.
    a3, b3, c3 = tf.euler_zyz_from_matrix(R, negative_b=True)
    assert np.max(angle_diff(a3, a + PI)) < 1e-11
    np.testing.assert_allclose(b3, -b, rtol=0, atol=1e-11)
    assert np.max(angle_diff(c3, c + PI)) < 1e-11
    # A negative b fed in comes back exactly on the negative branch.
    a4, b4, c4 = tf.euler_zyz_from_matrix(tf.matrix_from_euler_zyz(a, -b, c), negative_b=True)
    assert np.max(angle_diff(a4, a)) < 1e-11
    np.testing.assert_allclose(b4, -b, rtol=0, atol=1e-11)
    assert np.max(angle_diff(c4, c)) < 1e-11


@pytest.mark.parametrize("negative_b", [False, True])
def test_zyz_roundtrip_random_matrices(negative_b: bool) -> None:
    R = random_rotations(np.random.default_rng(22), N)
    a, b, c = tf.euler_zyz_from_matrix(R, negative_b=negative_b)
    if negative_b:
        assert np.all((b >= -PI) & (b <= 0.0))
    else:
        assert np.all((b >= 0.0) & (b <= PI))
    np.testing.assert_allclose(tf.matrix_from_euler_zyz(a, b, c), R, rtol=0, atol=1e-13)


@pytest.mark.parametrize("negative_b", [False, True])
@pytest.mark.parametrize("b", [0.0, PI, -PI])
def test_zyz_singular(b: float, negative_b: bool) -> None:
    rng = np.random.default_rng(23)
    a = rng.uniform(-PI, PI, N)
    c = rng.uniform(-PI, PI, N)
    R = tf.matrix_from_euler_zyz(a, np.full(N, b), c)
    a2, b2, c2 = tf.euler_zyz_from_matrix(R, negative_b=negative_b)
    np.testing.assert_allclose(tf.matrix_from_euler_zyz(a2, b2, c2), R, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(c2, 0.0)
    if b == 0.0:
        np.testing.assert_array_equal(b2, 0.0)
        assert np.max(angle_diff(a2, a + c)) < 1e-12
    else:
        # Ry(pi) = Ry(-pi); the branch picks the sign of b.
        np.testing.assert_array_equal(b2, -PI if negative_b else PI)
        assert np.max(angle_diff(a2, a - c)) < 1e-12


@pytest.mark.parametrize("negative_b", [False, True])
@pytest.mark.parametrize("near_pi", [False, True])
def test_zyz_near_singular(near_pi: bool, negative_b: bool) -> None:
    rng = np.random.default_rng(24)
    eps = 10.0 ** -rng.uniform(3, 16, N)
    a = rng.uniform(-PI, PI, N)
    c = rng.uniform(-PI, PI, N)
    R = tf.matrix_from_euler_zyz(a, PI - eps if near_pi else eps, c)
    back = tf.matrix_from_euler_zyz(*tf.euler_zyz_from_matrix(R, negative_b=negative_b))
    np.testing.assert_allclose(back, R, rtol=0, atol=1e-11)


# --------------------------------------------------------------------------- Y-Z-X fixed angles


def test_fixed_yzx_is_extrinsic_y_then_z_then_x(pr: Any) -> None:
    rng = np.random.default_rng(30)
    e = rng.uniform(-PI, PI, (N_REF, 3))
    ours = tf.matrix_from_fixed_yzx(e[:, 0], e[:, 1], e[:, 2])
    extrinsic = np.array([pr.matrix_from_euler(ei, 1, 2, 0, True) for ei in e])
    np.testing.assert_allclose(ours, extrinsic, rtol=0, atol=1e-14)
    # Fixed Y-Z-X equals moving X-Z-Y with the angles reversed.
    intrinsic = np.array([pr.matrix_from_euler(ei[::-1], 0, 2, 1, False) for ei in e])
    np.testing.assert_allclose(ours, intrinsic, rtol=0, atol=1e-14)


def test_fixed_yzx_applies_rotations_about_fixed_axes() -> None:
    rng = np.random.default_rng(31)
    alpha, beta, gamma = rng.uniform(-PI, PI, (3, N))
    v = rng.normal(size=(N, 3))
    ex, ey, ez = (np.broadcast_to(e, (N, 3)) for e in np.eye(3))
    # Rotate v step by step about the fixed basis axes with Rodrigues' formula.
    w = np.einsum("nij,nj->ni", rodrigues(ey, alpha), v)
    w = np.einsum("nij,nj->ni", rodrigues(ez, beta), w)
    w = np.einsum("nij,nj->ni", rodrigues(ex, gamma), w)
    got = np.einsum("nij,nj->ni", tf.matrix_from_fixed_yzx(alpha, beta, gamma), v)
    np.testing.assert_allclose(got, w, rtol=0, atol=1e-13)
    # alpha alone is the finger yaw about y, gamma alone the shaft roll about x (thesis 3.3.4 text).
    zero = np.zeros(N)
    np.testing.assert_allclose(tf.matrix_from_fixed_yzx(alpha, zero, zero), rodrigues(ey, alpha), atol=1e-15)
    np.testing.assert_allclose(tf.matrix_from_fixed_yzx(zero, zero, gamma), rodrigues(ex, gamma), atol=1e-15)


def thesis_yzx_matrix(a: Array, b: Array, g: Array) -> Array:
    """The matrix I_V T(YZX) as printed in thesis 3.3.4 (entries copied from the text)."""
    ca, sa, cb, sb, cg, sg = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    rows = [
        [cb * cg, -sb, cb * sg],
        [ca * sb * cg + sa * sg, ca * cb, ca * sb * sg - sa * cg],
        [sa * sb * cg - ca * sg, sa * cb, sa * sb * sg + ca * cg],
    ]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def thesis_yzx_extraction(T: Array) -> tuple[Array, Array, Array]:
    """The extraction printed under that matrix in thesis 3.3.4."""
    alpha_v = np.arctan2(T[..., 2, 1], T[..., 1, 1])
    beta_v = np.arctan2(-T[..., 0, 1], np.sqrt(T[..., 1, 1] ** 2 + T[..., 2, 1] ** 2))
    gamma_v = np.arctan2(T[..., 0, 2], T[..., 0, 0])
    return alpha_v, beta_v, gamma_v


def test_thesis_printed_matrix_swaps_alpha_and_gamma() -> None:
    rng = np.random.default_rng(32)
    a, g = rng.uniform(-PI, PI, (2, N))
    b = rng.uniform(-PI / 2 + 1e-3, PI / 2 - 1e-3, N)
    M = thesis_yzx_matrix(a, b, g)
    # The printed a is the angle about x, the printed g the angle about y: the
    # module follows the text (alpha about y) and so swaps the labels.
    np.testing.assert_allclose(tf.matrix_from_fixed_yzx(alpha=g, beta=b, gamma=a), M, rtol=0, atol=1e-14)
    assert np.max(np.abs(tf.matrix_from_fixed_yzx(alpha=a, beta=b, gamma=g) - M)) > 0.5
    # The printed extraction is consistent with the printed matrix, so its
    # alpha_V is our gamma and its gamma_V our alpha.
    alpha_v, beta_v, gamma_v = thesis_yzx_extraction(M)
    alpha, beta, gamma = tf.fixed_yzx_from_matrix(M)
    np.testing.assert_allclose(alpha_v, a, atol=1e-11)
    np.testing.assert_allclose(gamma_v, g, atol=1e-11)
    np.testing.assert_allclose(alpha, gamma_v, atol=1e-12)
    np.testing.assert_allclose(beta, beta_v, atol=1e-12)
    np.testing.assert_allclose(gamma, alpha_v, atol=1e-12)


def test_fixed_yzx_roundtrip_regular_angles() -> None:
    rng = np.random.default_rng(33)
    alpha, gamma = rng.uniform(-PI, PI, (2, N))
    beta = rng.uniform(-PI / 2 + 1e-3, PI / 2 - 1e-3, N)
    a2, b2, g2 = tf.fixed_yzx_from_matrix(tf.matrix_from_fixed_yzx(alpha, beta, gamma))
    assert np.max(angle_diff(a2, alpha)) < 1e-11
    np.testing.assert_allclose(b2, beta, rtol=0, atol=1e-11)
    assert np.max(angle_diff(g2, gamma)) < 1e-11


def test_fixed_yzx_roundtrip_random_matrices() -> None:
    R = random_rotations(np.random.default_rng(34), N)
    alpha, beta, gamma = tf.fixed_yzx_from_matrix(R)
    assert np.all(np.abs(beta) <= PI / 2)
    # alpha and gamma come from entries of size cos(beta), so each carries an error of about
    # eps / cos(beta) rad, and so does the rebuilt matrix: near the singularity the bound widens.
    error = np.abs(tf.matrix_from_fixed_yzx(alpha, beta, gamma) - R).max(axis=(-2, -1))
    bound = 1e-13 + 16 * np.finfo(np.float64).eps / np.cos(beta)
    assert np.all(error <= bound), (error / bound).max()


@pytest.mark.parametrize("beta", [PI / 2, -PI / 2])
def test_fixed_yzx_singular(beta: float) -> None:
    rng = np.random.default_rng(35)
    alpha, gamma = rng.uniform(-PI, PI, (2, N))
    R = tf.matrix_from_fixed_yzx(alpha, np.full(N, beta), gamma)
    a2, b2, g2 = tf.fixed_yzx_from_matrix(R)
    np.testing.assert_allclose(tf.matrix_from_fixed_yzx(a2, b2, g2), R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b2, beta, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(g2, 0.0)
    # Rx(g) Rz(+-pi/2) = Rz(+-pi/2) Ry(-+g): only alpha -+ gamma is defined.
    assert np.max(angle_diff(a2, alpha - gamma if beta > 0 else alpha + gamma)) < 1e-12


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_fixed_yzx_near_singular(sign: float) -> None:
    rng = np.random.default_rng(36)
    eps = 10.0 ** -rng.uniform(3, 16, N)
    alpha, gamma = rng.uniform(-PI, PI, (2, N))
    R = tf.matrix_from_fixed_yzx(alpha, sign * (PI / 2 - eps), gamma)
    np.testing.assert_allclose(tf.matrix_from_fixed_yzx(*tf.fixed_yzx_from_matrix(R)), R, rtol=0, atol=1e-11)


# --------------------------------------------------------------------------- quaternions


def test_matrix_from_quaternion_matches_pytransform3d(pr: Any) -> None:
    br = pytest.importorskip("pytransform3d.batch_rotations")
    q = random_quaternions(np.random.default_rng(40), N)
    np.testing.assert_allclose(tf.matrix_from_quaternion(q), br.matrices_from_quaternions(q), rtol=0, atol=1e-14)
    ref = np.array([pr.matrix_from_quaternion(qi) for qi in q[:N_REF]])
    np.testing.assert_allclose(tf.matrix_from_quaternion(q[:N_REF]), ref, rtol=0, atol=1e-14)
    # Non-unit quaternions are normalized.
    np.testing.assert_allclose(tf.matrix_from_quaternion(3.7 * q), br.matrices_from_quaternions(q), atol=1e-14)


def test_quaternion_from_matrix_matches_pytransform3d(pr: Any) -> None:
    R = random_rotations(np.random.default_rng(41), N_REF)
    ref = np.array([pr.quaternion_from_matrix(Ri) for Ri in R])
    same_rotation_quat(tf.quaternion_from_matrix(R), ref, atol=1e-13)


def test_quaternion_from_matrix_of_rodrigues() -> None:
    rng = np.random.default_rng(42)
    k = random_unit(rng, N)
    theta = rng.uniform(0.0, PI, N)
    q = tf.quaternion_from_matrix(rodrigues(k, theta))
    expected = np.concatenate([np.cos(theta / 2)[:, None], np.sin(theta / 2)[:, None] * k], -1)
    np.testing.assert_allclose(q, expected, rtol=0, atol=1e-13)


def test_quaternion_roundtrips_and_w_nonnegative() -> None:
    rng = np.random.default_rng(43)
    q = random_quaternions(rng, N)
    q2 = tf.quaternion_from_matrix(tf.matrix_from_quaternion(q))
    assert np.all(q2[:, 0] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(q2, axis=-1), 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(q2, np.where(q[:, :1] < 0, -q, q), rtol=0, atol=1e-13)
    R = random_rotations(rng, N)
    q3 = tf.quaternion_from_matrix(R)
    assert np.all(q3[:, 0] >= 0.0)
    np.testing.assert_allclose(tf.matrix_from_quaternion(q3), R, rtol=0, atol=1e-13)


def test_quaternion_rotation_by_pi() -> None:
    rng = np.random.default_rng(44)
    k = np.concatenate([np.eye(3), -np.eye(3), random_unit(rng, N)])
    R = 2.0 * k[:, :, None] * k[:, None, :] - np.eye(3)  # rotation by pi about k
    q = tf.quaternion_from_matrix(R)
    assert np.all(q[:, 0] >= 0.0)
    np.testing.assert_allclose(q[:, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.abs(np.sum(q[:, 1:] * k, axis=-1)), 1.0, atol=1e-13)
    np.testing.assert_allclose(tf.matrix_from_quaternion(q), R, rtol=0, atol=1e-13)


def test_quaternion_identity_and_near_identity() -> None:
    np.testing.assert_array_equal(tf.quaternion_from_matrix(np.eye(3)), [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(tf.matrix_from_quaternion([1.0, 0.0, 0.0, 0.0]), np.eye(3))
    rng = np.random.default_rng(45)
    k = random_unit(rng, N)
    theta = 10.0 ** -rng.uniform(4, 15, N)
    q = tf.quaternion_from_matrix(rodrigues(k, theta))
    assert np.all(q[:, 0] > 0.0)
    # The vector part is sin(theta/2) k to relative accuracy even for tiny angles.
    np.testing.assert_allclose(q[:, 1:] / (np.sin(theta / 2))[:, None], k, rtol=0, atol=1e-10)
    np.testing.assert_allclose(tf.matrix_from_quaternion(q), rodrigues(k, theta), rtol=0, atol=1e-15)


def test_quaternion_multiply_composes_like_matrices(pr: Any) -> None:
    rng = np.random.default_rng(46)
    q1, q2 = random_quaternions(rng, N), random_quaternions(rng, N)
    q12 = tf.quaternion_multiply(q1, q2)
    np.testing.assert_allclose(np.linalg.norm(q12, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(
        tf.matrix_from_quaternion(q12),
        tf.matrix_from_quaternion(q1) @ tf.matrix_from_quaternion(q2),
        rtol=0,
        atol=1e-13,
    )
    ref = np.array([pr.concatenate_quaternions(a, b) for a, b in zip(q1[:N_REF], q2[:N_REF], strict=True)])
    np.testing.assert_allclose(q12[:N_REF], ref, rtol=0, atol=1e-15)
    # Hamilton units: i j = k, j i = -k, i i = -1.
    i, j, k = np.eye(4)[1:]
    np.testing.assert_array_equal(tf.quaternion_multiply(i, j), k)
    np.testing.assert_array_equal(tf.quaternion_multiply(j, i), -k)
    np.testing.assert_array_equal(tf.quaternion_multiply(i, i), [-1.0, 0.0, 0.0, 0.0])
    conj = q1 * np.array([1.0, -1.0, -1.0, -1.0])
    np.testing.assert_allclose(tf.quaternion_multiply(q1, conj), np.tile([1.0, 0, 0, 0], (N, 1)), atol=1e-15)


# --------------------------------------------------------------------------- slerp


def test_slerp_matches_pytransform3d(pr: Any) -> None:
    rng = np.random.default_rng(50)
    q0, q1 = random_quaternions(rng, N_REF), random_quaternions(rng, N_REF)
    t = rng.uniform(0.0, 1.0, N_REF)
    ref = np.array([pr.quaternion_slerp(a, b, ti, shortest_path=True) for a, b, ti in zip(q0, q1, t, strict=True)])
    same_rotation_quat(tf.slerp(q0, q1, t), ref, atol=1e-13)


def test_slerp_endpoints() -> None:
    rng = np.random.default_rng(51)
    q0, q1 = random_quaternions(rng, N), random_quaternions(rng, N)
    np.testing.assert_allclose(tf.slerp(q0, q1, 0.0), q0, rtol=0, atol=1e-14)
    # t = 1 gives q1 on the shorter arc, i.e. q1 or -q1.
    same_rotation_quat(tf.slerp(q0, q1, 1.0), q1, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(tf.slerp(q0, q1, 0.37), axis=-1), 1.0, atol=1e-15)


def test_slerp_constant_angular_speed() -> None:
    rng = np.random.default_rng(52)
    n = 2000
    q0, q1 = random_quaternions(rng, n), random_quaternions(rng, n)
    total = quat_angle(q0, q1)
    t = np.linspace(0.0, 1.0, 11)[:, None]
    q = tf.slerp(q0[None], q1[None], t)  # (11, n, 4)
    assert q.shape == (11, n, 4)
    np.testing.assert_allclose(quat_angle(q0[None], q), t * total, rtol=0, atol=1e-12)
    np.testing.assert_allclose(quat_angle(q, q1[None]), (1.0 - t) * total, rtol=0, atol=1e-12)
    steps = quat_angle(q[1:], q[:-1])
    np.testing.assert_allclose(steps, np.broadcast_to(total / 10.0, steps.shape), rtol=0, atol=1e-12)


def test_slerp_takes_the_shortest_arc() -> None:
    rng = np.random.default_rng(53)
    q0, q1 = random_quaternions(rng, N), random_quaternions(rng, N)
    t = rng.uniform(0.0, 1.0, N)
    a, b = tf.slerp(q0, q1, t), tf.slerp(q0, -q1, t)
    same_rotation_quat(a, b, atol=1e-13)
    # The rotation angle between the ends is at most pi, and the midpoint sits half way.
    total = quat_angle(q0, q1)
    assert np.all(total <= PI + 1e-12)
    mid = tf.slerp(q0, q1, 0.5)
    np.testing.assert_allclose(quat_angle(q0, mid), total / 2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(quat_angle(mid, q1), total / 2, rtol=0, atol=1e-12)
    # The path never leaves the hemisphere of q0.
    assert np.all(np.sum(q0 * tf.slerp(q0, -q1, t), axis=-1) >= -1e-12)


def test_slerp_near_identical_inputs() -> None:
    rng = np.random.default_rng(54)
    q0 = random_quaternions(rng, N)
    k = random_unit(rng, N)
    delta = 10.0 ** -rng.uniform(7, 17, N)
    dq = np.concatenate([np.cos(delta / 2)[:, None], np.sin(delta / 2)[:, None] * k], -1)
    q1 = tf.quaternion_multiply(q0, dq)
    t = rng.uniform(0.0, 1.0, N)
    q = tf.slerp(q0, q1, t)
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-15)
    np.testing.assert_allclose(quat_angle(q0, q), t * delta, rtol=0, atol=1e-14)
    # Identical and antipodal (same rotation) inputs give that rotation back.
    same_rotation_quat(tf.slerp(q0, q0, t), q0, atol=1e-15)
    same_rotation_quat(tf.slerp(q0, -q0, t), q0, atol=1e-15)


def test_slerp_transform() -> None:
    rng = np.random.default_rng(55)
    n = 1000
    R0, R1 = random_rotations(rng, n), random_rotations(rng, n)
    p0, p1 = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    T0, T1 = tf.transform_from(R0, p0), tf.transform_from(R1, p1)
    t = rng.uniform(0.0, 1.0, n)
    T = tf.slerp_transform(T0, T1, t)
    np.testing.assert_allclose(T[:, :3, 3], p0 + t[:, None] * (p1 - p0), rtol=0, atol=1e-14)
    np.testing.assert_allclose(T[:, 3], np.tile([0.0, 0, 0, 1], (n, 1)), atol=0)
    total = tf.rotation_angle_between(R0, R1)
    np.testing.assert_allclose(tf.rotation_angle_between(R0, T[:, :3, :3]), t * total, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tf.slerp_transform(T0, T1, 0.0), T0, rtol=0, atol=1e-13)
    np.testing.assert_allclose(tf.slerp_transform(T0, T1, 1.0), T1, rtol=0, atol=1e-13)


# --------------------------------------------------------------------------- axis-angle


def test_matrix_from_axis_angle_matches_pytransform3d(pr: Any) -> None:
    rng = np.random.default_rng(60)
    axis = rng.normal(size=(N_REF, 3))  # not normalized on purpose
    angle = rng.uniform(-2 * PI, 2 * PI, N_REF)
    unit = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    ref = np.array([pr.matrix_from_axis_angle(np.r_[u, a]) for u, a in zip(unit, angle, strict=True)])
    np.testing.assert_allclose(tf.matrix_from_axis_angle(axis, angle), ref, rtol=0, atol=1e-14)


def test_axis_angle_from_matrix_matches_pytransform3d(pr: Any) -> None:
    R = random_rotations(np.random.default_rng(61), N_REF)
    ref = np.array([pr.axis_angle_from_matrix(Ri) for Ri in R])
    axis, angle = tf.axis_angle_from_matrix(R)
    np.testing.assert_allclose(angle, ref[:, 3], rtol=0, atol=1e-10)
    np.testing.assert_allclose(axis, ref[:, :3], rtol=0, atol=1e-10)


def test_axis_angle_roundtrip() -> None:
    rng = np.random.default_rng(62)
    k = random_unit(rng, N)
    theta = rng.uniform(1e-3, PI - 1e-3, N)
    R = tf.matrix_from_axis_angle(k, theta)
    np.testing.assert_allclose(R, rodrigues(k, theta), rtol=0, atol=1e-14)
    axis, angle = tf.axis_angle_from_matrix(R)
    np.testing.assert_allclose(angle, theta, rtol=0, atol=1e-13)
    np.testing.assert_allclose(axis, k, rtol=0, atol=1e-12)
    # A negative angle is the same rotation about -k.
    axis2, angle2 = tf.axis_angle_from_matrix(tf.matrix_from_axis_angle(k, -theta))
    np.testing.assert_allclose(angle2, theta, atol=1e-13)
    np.testing.assert_allclose(axis2, -k, atol=1e-12)


def test_axis_angle_near_zero() -> None:
    rng = np.random.default_rng(63)
    k = random_unit(rng, N)
    theta = 10.0 ** -rng.uniform(1, 15, N)
    R = rodrigues(k, theta)
    axis, angle = tf.axis_angle_from_matrix(R)
    np.testing.assert_allclose(angle, theta, rtol=1e-9, atol=0)
    # The axis is as good as the skew part of R, ~1e-16 / theta; below a few
    # 1e-15 rad the module falls back to the x axis, which is as good as any.
    big = theta > 1e-14
    assert np.all(np.linalg.norm(axis - k, axis=-1)[big] < 1e-15 / theta[big] + 1e-12)
    np.testing.assert_allclose(tf.matrix_from_axis_angle(axis, angle), R, rtol=0, atol=1e-14)
    axis0, angle0 = tf.axis_angle_from_matrix(np.eye(3))
    np.testing.assert_array_equal(angle0, 0.0)
    np.testing.assert_array_equal(axis0, [1.0, 0.0, 0.0])


def test_axis_angle_near_pi() -> None:
    rng = np.random.default_rng(64)
    k = random_unit(rng, N)
    delta = 10.0 ** -rng.uniform(1, 15, N)
    theta = PI - delta
    R = rodrigues(k, theta)
    axis, angle = tf.axis_angle_from_matrix(R)
    np.testing.assert_allclose(angle, theta, rtol=0, atol=1e-14)
    assert np.all(angle <= PI)
    # The skew part vanishes at pi, so the sign of the axis is only defined while delta is resolvable.
    sure = delta > 1e-12
    np.testing.assert_allclose(axis[sure], k[sure], rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.abs(np.sum(axis * k, axis=-1)), 1.0, atol=1e-13)
    np.testing.assert_allclose(tf.matrix_from_axis_angle(axis, angle), R, rtol=0, atol=1e-13)
    # Exactly pi: axis up to sign.
    R_pi = 2.0 * k[:, :, None] * k[:, None, :] - np.eye(3)
    axis_pi, angle_pi = tf.axis_angle_from_matrix(R_pi)
    np.testing.assert_allclose(angle_pi, PI, rtol=0, atol=1e-14)
    np.testing.assert_allclose(np.abs(np.sum(axis_pi * k, axis=-1)), 1.0, atol=1e-13)


def test_rotation_angle_between() -> None:
    rng = np.random.default_rng(65)
    R1 = random_rotations(rng, N)
    k = random_unit(rng, N)
    theta = np.concatenate([10.0 ** -rng.uniform(1, 12, N // 2), rng.uniform(0.0, PI, N - N // 2)])
    R2 = R1 @ rodrigues(k, theta)
    np.testing.assert_allclose(tf.rotation_angle_between(R1, R2), theta, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(tf.rotation_angle_between(R2, R1), theta, rtol=1e-8, atol=1e-14)


# --------------------------------------------------------------------------- transforms


def test_transform_construction() -> None:
    rng = np.random.default_rng(70)
    R, p = random_rotations(rng, 5), rng.normal(size=(5, 3))
    T = tf.transform_from(R, p)
    assert T.shape == (5, 4, 4)
    np.testing.assert_array_equal(T[:, :3, :3], R)
    np.testing.assert_array_equal(T[:, :3, 3], p)
    np.testing.assert_array_equal(T[:, 3], np.tile([0.0, 0, 0, 1], (5, 1)))
    np.testing.assert_array_equal(tf.translation(p)[:, :3, :3], np.broadcast_to(np.eye(3), (5, 3, 3)))
    np.testing.assert_array_equal(tf.translation(p)[:, :3, 3], p)
    np.testing.assert_array_equal(tf.homogeneous(R)[:, :3, 3], np.zeros((5, 3)))
    # A translation after a rotation: T = trans(p) @ homogeneous(R).
    np.testing.assert_allclose(tf.translation(p) @ tf.homogeneous(R), T, atol=0)


def test_invert_transform(pt: Any) -> None:
    traj = pytest.importorskip("pytransform3d.trajectories")
    rng = np.random.default_rng(71)
    T = tf.transform_from(random_rotations(rng, N), rng.normal(scale=0.5, size=(N, 3)))
    inv = tf.invert_transform(T)
    np.testing.assert_allclose(inv, traj.invert_transforms(T), rtol=0, atol=1e-14)
    ref = np.array([pt.invert_transform(Ti) for Ti in T[:N_REF]])
    np.testing.assert_allclose(inv[:N_REF], ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(inv, np.linalg.inv(T), rtol=0, atol=1e-13)
    np.testing.assert_allclose(T @ inv, np.broadcast_to(np.eye(4), T.shape), rtol=0, atol=1e-14)


def test_transform_points() -> None:
    rng = np.random.default_rng(72)
    T = tf.transform_from(random_rotations(rng, N), rng.normal(size=(N, 3)))
    p = rng.normal(size=(N, 3))
    ph = np.concatenate([p, np.ones((N, 1))], -1)
    expected = np.einsum("nij,nj->ni", T, ph)[:, :3]
    np.testing.assert_allclose(tf.transform_points(T, p), expected, rtol=0, atol=1e-14)
    # One transform, many points; and the inverse maps them back.
    q = tf.transform_points(T[0], p)
    np.testing.assert_allclose(tf.transform_points(tf.invert_transform(T[0]), q), p, rtol=0, atol=1e-13)


def test_wrap_angle() -> None:
    rng = np.random.default_rng(73)
    a = rng.uniform(-50.0, 50.0, N)
    w = tf.wrap_angle(a)
    assert np.all((w >= -PI) & (w < PI))
    np.testing.assert_allclose(np.cos(w), np.cos(a), atol=1e-12)
    np.testing.assert_allclose(np.sin(w), np.sin(a), atol=1e-12)
    assert tf.wrap_angle(PI) == -PI
    assert tf.wrap_angle(0.0) == 0.0


# --------------------------------------------------------------------------- batch shapes


@pytest.mark.parametrize("lead", [(), (7,), (2, 3), (2, 1, 4)])
def test_batch_shapes(lead: tuple[int, ...]) -> None:
    rng = np.random.default_rng(80)
    n = int(np.prod(lead, dtype=int))
    R = random_rotations(rng, n).reshape((*lead, 3, 3))
    p = rng.normal(size=(*lead, 3))
    T = tf.transform_from(R, p)
    assert T.shape == (*lead, 4, 4)
    assert tf.as_transform(T).shape == (*lead, 4, 4)
    assert tf.as_rotation(R).shape == (*lead, 3, 3)
    assert tf.as_points(p).shape == (*lead, 3)
    assert tf.invert_transform(T).shape == (*lead, 4, 4)
    assert tf.transform_points(T, p).shape == (*lead, 3)
    assert tf.orthonormalize(R).shape == (*lead, 3, 3)
    assert tf.rotation_error(R).shape == lead
    q = tf.quaternion_from_matrix(R)
    assert q.shape == (*lead, 4)
    assert tf.matrix_from_quaternion(q).shape == (*lead, 3, 3)
    assert tf.quaternion_multiply(q, q).shape == (*lead, 4)
    assert tf.slerp(q, q, np.full(lead, 0.5)).shape == (*lead, 4)
    assert tf.slerp_transform(T, T, np.full(lead, 0.5)).shape == (*lead, 4, 4)
    axis, angle = tf.axis_angle_from_matrix(R)
    assert axis.shape == (*lead, 3) and angle.shape == lead
    assert tf.matrix_from_axis_angle(axis + 1e-3, angle).shape == (*lead, 3, 3)
    assert tf.rotation_angle_between(R, R).shape == lead
    for to_angles, from_angles in [
        (tf.euler_zyx_from_matrix, tf.matrix_from_euler_zyx),
        (tf.euler_zyz_from_matrix, tf.matrix_from_euler_zyz),
        (tf.fixed_yzx_from_matrix, tf.matrix_from_fixed_yzx),
    ]:
        angles = to_angles(R)
        assert all(x.shape == lead for x in angles)
        np.testing.assert_allclose(from_angles(*angles), R, atol=1e-13)


def test_batch_values_match_single_values() -> None:
    rng = np.random.default_rng(81)
    R = random_rotations(rng, 6).reshape(2, 3, 3, 3)
    T = tf.transform_from(R, rng.normal(size=(2, 3, 3)))
    inv, q = tf.invert_transform(T), tf.quaternion_from_matrix(R)
    a, b, c = tf.euler_zyx_from_matrix(R)
    for idx in np.ndindex(2, 3):
        np.testing.assert_array_equal(inv[idx], tf.invert_transform(T[idx]))
        np.testing.assert_array_equal(q[idx], tf.quaternion_from_matrix(R[idx]))
        np.testing.assert_array_equal([a[idx], b[idx], c[idx]], tf.euler_zyx_from_matrix(R[idx]))


def test_the_single_matrix_quaternion_equals_the_batch_bit_for_bit() -> None:
    """Every branch of Shepperd's choice (trace, then each diagonal element largest), half turns about
    each axis, ties on the diagonal, and NaN: the one-matrix path on floats gives the batch's numbers."""
    rng = np.random.default_rng(83)
    R = list(random_rotations(rng, 4000))
    for axis in np.eye(3):
        for angle in (0.0, 0.5 * np.pi, np.pi, -0.5 * np.pi, np.pi - 1e-9, 2.0):
            R.append(rodrigues(axis, angle))
    R += [np.diag([-1.0, -1.0, 1.0]), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0])]
    nan = np.eye(3)
    nan[1, 1] = np.nan
    R += [nan, np.full((3, 3), np.nan)]
    batch = tf.quaternion_from_matrix(np.array(R))
    for Ri, qi in zip(R, batch, strict=True):
        np.testing.assert_array_equal(tf.quaternion_from_matrix(Ri), qi)


def test_pose_from_transform_equals_the_checked_batch_path_bit_for_bit() -> None:
    """The published pose's position and quaternion (Python floats) are as_transform's translation and the
    batch quaternion of its rotation, for random transforms, half turns, and inputs that are no float64
    array (a list, integers), which take the general path."""
    rng = np.random.default_rng(84)
    R = list(random_rotations(rng, 2000))
    for axis in np.eye(3):
        R.append(rodrigues(axis, np.pi))
    T = [tf.transform_from(Ri, rng.normal(scale=0.5, size=3)) for Ri in R]
    batch = tf.quaternion_from_matrix(np.array(R))
    for Ti, qi in zip(T, batch, strict=True):
        position, orientation = tf.pose_from_transform(Ti)
        assert all(type(v) is float for v in position + orientation)
        np.testing.assert_array_equal(position, tf.as_transform(Ti)[:3, 3])
        np.testing.assert_array_equal(orientation, qi)
    assert tf.pose_from_transform(np.eye(4, dtype=int)) == ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    assert tf.pose_from_transform(T[0].tolist()) == tf.pose_from_transform(T[0])


def _bad_transforms() -> list[tuple[str, Array]]:
    good = tf.transform_from(rodrigues(np.array([0.0, 0.0, 1.0]), 0.3), np.array([0.1, 0.2, 0.3]))
    cases = []
    for i, j, value, what in [
        (0, 3, np.nan, "NaN"),
        (2, 1, np.inf, "infinite"),
        (3, 0, 1e-3, "last row"),
        (3, 3, 0.5, "last row"),
        (0, 0, 1.01, "not orthonormal"),
    ]:
        T = good.copy()
        T[i, j] = value
        cases.append((what, T))
    reflection = good.copy()
    reflection[:3, 2] *= -1.0
    cases.append(("reflection", reflection))
    return cases


@pytest.mark.parametrize(("what", "T"), _bad_transforms(), ids=[w for w, _ in _bad_transforms()])
def test_pose_from_transform_refuses_what_as_transform_refuses_with_its_words(what: str, T: Array) -> None:
    with pytest.raises(InvalidPose) as expected:
        tf.as_transform(T, "T_0_V")
    with pytest.raises(InvalidPose) as got:
        tf.pose_from_transform(T, "T_0_V")
    assert str(got.value) == str(expected.value) and got.value.field == "T_0_V"


def test_pose_from_transform_takes_one_transform_only() -> None:
    with pytest.raises(InvalidPose, match=r"shape \(4, 4\)"):
        tf.pose_from_transform(np.stack([np.eye(4), np.eye(4)]))
    with pytest.raises(InvalidPose, match="shape"):
        tf.pose_from_transform(np.eye(3))


def test_broadcasting() -> None:
    rng = np.random.default_rng(82)
    # Angles broadcast against each other.
    a, b, c = rng.uniform(-PI, PI, (2, 1)), rng.uniform(-1.0, 1.0, (1, 3)), 0.3
    R = tf.matrix_from_euler_zyx(a, b, c)
    assert R.shape == (2, 3, 3, 3)
    np.testing.assert_allclose(R[1, 2], tf.matrix_from_euler_zyx(a[1, 0], b[0, 2], c), atol=1e-15)
    assert tf.matrix_from_euler_zyz(a, b, c).shape == (2, 3, 3, 3)
    assert tf.matrix_from_fixed_yzx(a, b, c).shape == (2, 3, 3, 3)
    # Rotation and translation batches broadcast.
    Rb, pb = random_rotations(rng, 2).reshape(2, 1, 3, 3), rng.normal(size=(1, 4, 3))
    T = tf.transform_from(Rb, pb)
    assert T.shape == (2, 4, 4, 4)
    np.testing.assert_array_equal(T[1, 3, :3, :3], Rb[1, 0])
    np.testing.assert_array_equal(T[1, 3, :3, 3], pb[0, 3])
    assert tf.transform_from(Rb[0, 0], pb[0]).shape == (4, 4, 4)
    # One transform applied to many points, many transforms to one point.
    pts = rng.normal(size=(5, 6, 3))
    assert tf.transform_points(T[0, 0], pts).shape == (5, 6, 3)
    assert tf.transform_points(T, pts[0, 0]).shape == (2, 4, 3)
    # Quaternion products and slerp broadcast over leading dimensions.
    q1, q2 = random_quaternions(rng, 2).reshape(2, 1, 4), random_quaternions(rng, 3)
    assert tf.quaternion_multiply(q1, q2).shape == (2, 3, 4)
    assert tf.slerp(q2[0], q2, 0.5).shape == (3, 4)
    assert tf.slerp(q2[0], q2[1], np.linspace(0.0, 1.0, 9)).shape == (9, 4)
    # One axis with many angles, many axes with one angle.
    assert tf.matrix_from_axis_angle([0.0, 0.0, 1.0], np.linspace(0.0, 1.0, 5)).shape == (5, 3, 3)
    assert tf.matrix_from_axis_angle(rng.normal(size=(5, 3)), 0.2).shape == (5, 3, 3)
    assert tf.rot_x(0.1).shape == (3, 3)
    assert tf.rot_z(np.zeros((2, 5))).shape == (2, 5, 3, 3)


# --------------------------------------------------------------------------- validation


def _valid_T(rng: np.random.Generator) -> Array:
    return tf.transform_from(random_rotations(rng, 1)[0], rng.normal(size=3))


def _assert_invalid(fn: Any, value: Any, name: str, *words: str) -> InvalidPose:
    with pytest.raises(InvalidPose) as info:
        fn(value, name)
    err = info.value
    assert err.field == name
    assert name in str(err)
    for w in words:
        assert w in str(err)
    assert isinstance(err, InvalidInput) and isinstance(err, ValueError)
    assert err.to_dict()["field"] == name
    return err


def test_as_transform_accepts_valid_input() -> None:
    rng = np.random.default_rng(90)
    T = _valid_T(rng)
    out = tf.as_transform(T, "T_0_V")
    assert out.dtype == np.float64
    np.testing.assert_array_equal(out, T)
    np.testing.assert_array_equal(tf.as_transform(np.eye(4, dtype=int)), np.eye(4))
    np.testing.assert_array_equal(tf.as_transform(np.eye(4).tolist()), np.eye(4))
    # Rounding noise well inside the tolerance is accepted; a tighter tol rejects it.
    noisy = T.copy()
    noisy[:3, :3] += 1e-9 * rng.normal(size=(3, 3))
    tf.as_transform(noisy, "T_0_V")
    with pytest.raises(InvalidPose):
        tf.as_transform(noisy, "T_0_V", tol=1e-12)
    assert tf.as_transform(np.zeros((0, 4, 4))).shape == (0, 4, 4)


@pytest.mark.parametrize("shape", [(3, 3), (4,), (), (4, 3), (3, 4), (2, 4, 3), (4, 4, 3)])
def test_as_transform_rejects_wrong_shape(shape: tuple[int, ...]) -> None:
    err = _assert_invalid(tf.as_transform, np.zeros(shape), "T_0_V", "Expected T_0_V with shape (..., 4, 4)")
    assert str(shape) in str(err)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("where", [(0, 0), (1, 3), (3, 3)])
def test_as_transform_rejects_nan_and_inf(bad: float, where: tuple[int, int]) -> None:
    T = _valid_T(np.random.default_rng(91))
    T[where] = bad
    _assert_invalid(tf.as_transform, T, "T_0_F", "NaN or infinite")
    batch = np.broadcast_to(np.eye(4), (3, 4, 4)).copy()
    batch[2][where] = bad
    _assert_invalid(tf.as_transform, batch, "T_0_F", "NaN or infinite")


@pytest.mark.parametrize(
    "R",
    [
        1.01 * np.eye(3),
        np.array([[1.0, 1e-3, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        np.zeros((3, 3)),
        np.ones((3, 3)),
    ],
)
def test_as_transform_rejects_non_orthonormal(R: Array) -> None:
    _assert_invalid(tf.as_transform, tf.homogeneous(R), "T_0_V", "not orthonormal")
    batch = np.broadcast_to(np.eye(4), (4, 4, 4)).copy()
    batch[1, :3, :3] = R
    _assert_invalid(tf.as_transform, batch, "T_0_V", "not orthonormal")


@pytest.mark.parametrize("R", [np.diag([1.0, 1.0, -1.0]), -np.eye(3), np.eye(3)[[1, 0, 2]]])
def test_as_transform_rejects_reflection(R: Array) -> None:
    _assert_invalid(tf.as_transform, tf.homogeneous(R), "T_0_V", "reflection")
    batch = tf.homogeneous(random_rotations(np.random.default_rng(92), 5))
    batch[3, :3, :3] = batch[3, :3, :3] @ R
    _assert_invalid(tf.as_transform, batch, "T_0_V", "reflection")


@pytest.mark.parametrize("row", [[0.0, 0.0, 0.0, 2.0], [1e-3, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
def test_as_transform_rejects_bad_last_row(row: list[float]) -> None:
    T = _valid_T(np.random.default_rng(93))
    T[3] = row
    _assert_invalid(tf.as_transform, T, "T_V_I", "last row")


@pytest.mark.parametrize(
    "value",
    [[[1.0, 0.0], [0.0]], "identity", np.eye(4) + 0j, np.array([[object()] * 4] * 4)],
)
def test_as_transform_rejects_non_numeric(value: Any) -> None:
    _assert_invalid(tf.as_transform, value, "T_0_V")


def test_as_rotation() -> None:
    rng = np.random.default_rng(94)
    R = random_rotations(rng, 10)
    np.testing.assert_array_equal(tf.as_rotation(R, "R_0_I"), R)
    for shape in [(4, 4), (3,), (), (3, 2), (2, 3, 4)]:
        _assert_invalid(tf.as_rotation, np.zeros(shape), "R_0_I", "Expected R_0_I with shape (..., 3, 3)")
    bad = R.copy()
    bad[4, 1, 2] = np.nan
    _assert_invalid(tf.as_rotation, bad, "R_0_I", "NaN or infinite")
    bad[4, 1, 2] = np.inf
    _assert_invalid(tf.as_rotation, bad, "R_0_I", "NaN or infinite")
    _assert_invalid(tf.as_rotation, 1.001 * R, "R_0_I", "not orthonormal")
    _assert_invalid(tf.as_rotation, -R, "R_0_I", "reflection")
    _assert_invalid(tf.as_rotation, np.eye(3) + 1j, "R_0_I")
    with pytest.raises(InvalidPose) as info:
        tf.as_rotation(np.eye(4))
    assert info.value.field == "R"


def test_as_points() -> None:
    rng = np.random.default_rng(95)
    for shape in [(3,), (5, 3), (2, 4, 3)]:
        p = rng.normal(size=shape)
        np.testing.assert_array_equal(tf.as_points(p, "port"), p)
    assert tf.as_points([1, 2, 3]).dtype == np.float64
    for shape in [(), (2,), (4,), (5, 2), (3, 4)]:
        err = _assert_invalid(tf.as_points, np.zeros(shape), "port", "Expected port with shape (..., 3)")
        assert str(shape) in str(err)
    for bad in [np.nan, np.inf, -np.inf]:
        p = rng.normal(size=(4, 3))
        p[2, 1] = bad
        _assert_invalid(tf.as_points, p, "port", "NaN or infinite")
    _assert_invalid(tf.as_points, [[1.0, 2.0, 3.0], [1.0]], "port")
    _assert_invalid(tf.as_points, [1.0, 2.0, 3.0j], "port")


def test_zero_axis_and_zero_quaternion_are_rejected() -> None:
    with pytest.raises(InvalidPose) as info:
        tf.matrix_from_axis_angle([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], 0.5)
    assert info.value.field == "axis"
    with pytest.raises(InvalidPose) as info:
        tf.matrix_from_quaternion(np.zeros(4))
    assert info.value.field == "q"


def test_rotation_error() -> None:
    rng = np.random.default_rng(96)
    R = random_rotations(rng, N)
    assert np.max(tf.rotation_error(R)) < 1e-14
    # (1 + e) R has R^T R - I = (2e + e^2) I.
    np.testing.assert_allclose(tf.rotation_error(1.01 * R), 0.0201, rtol=1e-10)


def test_orthonormalize_returns_proper_rotations() -> None:
    rng = np.random.default_rng(97)
    M = rng.normal(size=(N, 3, 3))
    assert np.any(np.linalg.det(M) < 0) and np.any(np.linalg.det(M) > 0)
    R = tf.orthonormalize(M)
    assert_rotations(R)
    tf.as_rotation(R, "R")
    # Rotations are fixed points.
    Q = random_rotations(rng, N)
    np.testing.assert_allclose(tf.orthonormalize(Q), Q, rtol=0, atol=1e-14)
    # Noisy rotations come back closer to the original than the noise.
    noisy = Q + 1e-4 * rng.normal(size=Q.shape)
    back = tf.orthonormalize(noisy)
    assert_rotations(back)
    dist = np.linalg.norm(back - Q, axis=(-2, -1))
    assert np.all(dist <= np.linalg.norm(noisy - Q, axis=(-2, -1)) + 1e-15)


def test_orthonormalize_is_the_nearest_rotation() -> None:
    linalg = pytest.importorskip("scipy.linalg")
    rng = np.random.default_rng(98)
    M = rng.normal(size=(300, 3, 3))
    R = tf.orthonormalize(M)
    pos = np.linalg.det(M) > 0
    # With det M > 0 the nearest rotation is the orthogonal polar factor.
    polar = np.array([linalg.polar(m)[0] for m in M[pos]])
    np.testing.assert_allclose(R[pos], polar, rtol=0, atol=1e-12)
    # With det M < 0 no rotation nearby does better (Frobenius norm).
    dist = np.linalg.norm(R - M, axis=(-2, -1))
    for _ in range(20):
        P = R @ rodrigues(random_unit(rng, 300), rng.uniform(0.0, 0.05, 300))
        assert np.all(np.linalg.norm(P - M, axis=(-2, -1)) >= dist - 1e-12)
