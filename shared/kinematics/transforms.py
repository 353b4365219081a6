"""Rigid transforms and rotation conventions (thesis 3.3.2-3.3.4, A.1).

Every function works on a single value or a batch: rotations are ``(..., 3, 3)``,
homogeneous transforms ``(..., 4, 4)``, quaternions ``(..., 4)`` in
``(w, x, y, z)`` order, angles ``(...)``. ``T_a_b`` is the pose of frame b in
frame a (the thesis writes it with a on the upper left and b on the lower left).

Conventions the thesis uses, all as products of elementary rotations:

* Z-Y-X Euler (the initial shaft frame I, thesis 3.3.4 fig. 3.13):
  ``R = Rz(a) @ Ry(b) @ Rx(c)``, rotations about the moving axes.
* Z-Y-Z Euler (the flange 0_F T, thesis 3.3.4; the robot wrist, A.3):
  ``R = Rz(a) @ Ry(b) @ Rz(c)``.
* Y-Z-X fixed angles (the virtual instrument, thesis 3.3.4): first ``alpha``
  about the fixed y axis, then ``beta`` about the fixed z axis, then ``gamma``
  about the fixed x axis: ``R = Rx(gamma) @ Rz(beta) @ Ry(alpha)``. The matrix
  printed in the thesis is this product, but it (and the extraction printed
  under it, ``alpha_V = atan2(T21, T11)``, which reads the x angle) labels the
  x angle alpha and the y angle gamma, while the text around it uses alpha for
  the finger yaw about y (``alpha_M = alpha_V``) and gamma for the shaft roll
  about x. We follow the text, which is what the instrument joints need: the
  printed matrix with angles ``(a, b, g)`` is
  ``matrix_from_fixed_yzx(alpha=g, beta=b, gamma=a)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.errors import InvalidInput, InvalidPose

FloatArray = NDArray[np.float64]

#: Tolerance on ``R.T @ R - I`` and ``det(R) - 1`` for a matrix to count as a rotation.
ORTHONORMAL_TOL = 1e-6


# --------------------------------------------------------------------------- checks


def as_transform(T: ArrayLike, name: str = "T", *, tol: float = ORTHONORMAL_TOL) -> FloatArray:
    """Validate a homogeneous transform (or batch) and return it as float64.

    Raises :class:`InvalidPose` naming ``name`` when the shape is not
    ``(..., 4, 4)``, a value is NaN or infinite, the rotation part is not
    orthonormal with determinant +1, or the last row is not ``[0, 0, 0, 1]``.
    """
    A = as_real(T, name, "(..., 4, 4)", error=InvalidPose)
    if A.ndim < 2 or A.shape[-2:] != (4, 4):
        raise InvalidPose(f"Expected {name} with shape (..., 4, 4), got {A.shape}", field=name)
    if not np.all(np.isfinite(A)):
        raise InvalidPose(f"{name} contains NaN or infinite values", field=name)
    if np.max(np.abs(A[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])), initial=0.0) > tol:
        raise InvalidPose(f"{name} has a last row other than [0, 0, 0, 1]", field=name)
    _check_rotation(A[..., :3, :3], name, tol)
    return A


def pose_from_transform(
    T: ArrayLike, name: str = "T", *, tol: float = ORTHONORMAL_TOL
) -> tuple[list[float], list[float]]:
    """Position ``(x, y, z)`` and unit quaternion ``(w, x, y, z)`` of one homogeneous transform.

    :func:`as_transform`'s checks, then the translation and :func:`quaternion_from_matrix` of the rotation
    part, as Python floats. A (4, 4) float64 array, every published pose, is checked and converted on
    Python floats, with the same results bit for bit (tested) at a fraction of the cost of NumPy's calls
    on sixteen numbers; anything else, and a matrix that fails a check (for the error's exact words), goes
    through :func:`as_transform`.
    """
    if isinstance(T, np.ndarray) and T.shape == (4, 4) and T.dtype == np.float64:
        rows = T.tolist()
        r0, r1, r2, r3 = rows
        finite = all(map(math.isfinite, r0 + r1 + r2 + r3))
        worst, det = _rotation_error_and_det_of_columns(
            [[r0[0], r1[0], r2[0]], [r0[1], r1[1], r2[1]], [r0[2], r1[2], r2[2]]]
        )
        last = max(abs(r3[0]), abs(r3[1]), abs(r3[2]), abs(r3[3] - 1.0))
        if finite and last <= tol and worst <= tol and det >= 0.0:
            return [r0[3], r1[3], r2[3]], _quaternion_from_rows(rows)
    A = as_transform(T, name, tol=tol)
    if A.shape != (4, 4):
        raise InvalidPose(f"Expected {name} with shape (4, 4), got {A.shape}", field=name)
    return A[:3, 3].tolist(), _quaternion_from_rows(A[:3, :3].tolist())


def as_rotation(R: ArrayLike, name: str = "R", *, tol: float = ORTHONORMAL_TOL) -> FloatArray:
    """Validate a rotation matrix (or batch) and return it as float64."""
    A = as_real(R, name, "(..., 3, 3)", error=InvalidPose)
    if A.ndim < 2 or A.shape[-2:] != (3, 3):
        raise InvalidPose(f"Expected {name} with shape (..., 3, 3), got {A.shape}", field=name)
    if not np.all(np.isfinite(A)):
        raise InvalidPose(f"{name} contains NaN or infinite values", field=name)
    _check_rotation(A, name, tol)
    return A


def as_real(x: ArrayLike, name: str, shape: str, *, error: type[InvalidInput] = InvalidInput) -> FloatArray:
    """``x`` as a float64 array, or ``error`` naming ``name`` and the expected ``shape`` (text).

    ``np.asarray(x, dtype=float)`` raises a bare ValueError, which names no input, for
    ragged or non-numeric input, and drops the imaginary part of complex input with no
    more than a warning. Shape and finiteness are the caller's to check.
    """
    try:
        A = np.asarray(x)
        if A.dtype.kind in "cSUVMm":
            raise TypeError(f"dtype {A.dtype}")
        out: FloatArray = A.astype(np.float64, copy=False)
    except (TypeError, ValueError) as exc:
        raise error(f"Expected {name} as real numbers with shape {shape}, got {exc}", field=name) from exc
    return out


def _check_rotation(R: FloatArray, name: str, tol: float) -> None:
    if R.shape == (3, 3):
        # one matrix (every published pose): the same checks on Python floats, without the batch machinery
        # of matmul and LAPACK's det, which cost ~15 us on nine numbers
        worst, det = _rotation_error_and_det(R)
    else:
        err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3))
        worst = float(np.max(err, initial=0.0))
        det = float(np.min(np.linalg.det(R), initial=1.0))
    if not worst <= tol:
        raise InvalidPose(
            f"{name} has a rotation part that is not orthonormal (max |R^T R - I| = {worst:.3g} > {tol:g})",
            field=name,
        )
    if det < 0.0:
        raise InvalidPose(f"{name} has a reflection (det R = -1), not a rotation", field=name)


def _rotation_error_and_det(R: FloatArray) -> tuple[float, float]:
    """``max |R^T R - I|`` and ``det R`` of one 3x3 matrix."""
    return _rotation_error_and_det_of_columns(R.T.tolist())


def _rotation_error_and_det_of_columns(cols: list[list[float]]) -> tuple[float, float]:
    """:func:`_rotation_error_and_det` of the matrix whose columns are ``cols`` (Python floats)."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = cols
    # |col_i . col_j - delta_ij| for i <= j, in the order of the loop over i, j it unrolls (the publisher
    # checks ~1300 poses a second): the largest, and a NaN wherever one comes up, which the caller refuses
    worst = 0.0
    for d in (
        abs(a0 * a0 + a1 * a1 + a2 * a2 - 1.0),
        abs(a0 * b0 + a1 * b1 + a2 * b2 - 0.0),
        abs(a0 * c0 + a1 * c1 + a2 * c2 - 0.0),
        abs(b0 * b0 + b1 * b1 + b2 * b2 - 1.0),
        abs(b0 * c0 + b1 * c1 + b2 * c2 - 0.0),
        abs(c0 * c0 + c1 * c1 + c2 * c2 - 1.0),
    ):
        if not d <= worst:
            worst = d
    det = a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)
    return worst, det


def rotation_error(R: ArrayLike) -> FloatArray:
    """Max deviation from orthonormality, ``max |R^T R - I|``, per matrix."""
    A = np.asarray(R, dtype=np.float64)
    out: FloatArray = np.max(np.abs(np.swapaxes(A, -1, -2) @ A - np.eye(3)), axis=(-2, -1))
    return out


def as_points(p: ArrayLike, name: str = "p") -> FloatArray:
    """Validate a point or batch of points ``(..., 3)``."""
    A = as_real(p, name, "(..., 3)", error=InvalidPose)
    if A.ndim < 1 or A.shape[-1] != 3:
        raise InvalidPose(f"Expected {name} with shape (..., 3), got {A.shape}", field=name)
    if not np.all(np.isfinite(A)):
        raise InvalidPose(f"{name} contains NaN or infinite values", field=name)
    return A


# --------------------------------------------------------------------------- basics


def rot_x(angle: ArrayLike) -> FloatArray:
    """Rotation about x by ``angle`` (rad), shape ``(..., 3, 3)``."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*a.shape, 3, 3))
    R[..., 0, 0] = 1.0
    R[..., 1, 1] = c
    R[..., 1, 2] = -s
    R[..., 2, 1] = s
    R[..., 2, 2] = c
    return R


def rot_y(angle: ArrayLike) -> FloatArray:
    """Rotation about y by ``angle`` (rad), shape ``(..., 3, 3)``."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*a.shape, 3, 3))
    R[..., 1, 1] = 1.0
    R[..., 0, 0] = c
    R[..., 0, 2] = s
    R[..., 2, 0] = -s
    R[..., 2, 2] = c
    return R


def rot_z(angle: ArrayLike) -> FloatArray:
    """Rotation about z by ``angle`` (rad), shape ``(..., 3, 3)``."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*a.shape, 3, 3))
    R[..., 2, 2] = 1.0
    R[..., 0, 0] = c
    R[..., 0, 1] = -s
    R[..., 1, 0] = s
    R[..., 1, 1] = c
    return R


def transform_from(R: ArrayLike, p: ArrayLike) -> FloatArray:
    """Homogeneous transform from rotation ``(..., 3, 3)`` and translation ``(..., 3)``."""
    R_ = np.asarray(R, dtype=np.float64)
    p_ = np.asarray(p, dtype=np.float64)
    shape = np.broadcast_shapes(R_.shape[:-2], p_.shape[:-1])
    T = np.zeros((*shape, 4, 4))
    T[..., :3, :3] = R_
    T[..., :3, 3] = p_
    T[..., 3, 3] = 1.0
    return T


def translation(p: ArrayLike) -> FloatArray:
    """Pure translation ``(..., 4, 4)`` by ``p`` ``(..., 3)``."""
    p_ = np.asarray(p, dtype=np.float64)
    return transform_from(np.broadcast_to(np.eye(3), (*p_.shape[:-1], 3, 3)), p_)


def homogeneous(R: ArrayLike) -> FloatArray:
    """Rotation ``(..., 3, 3)`` as a transform with zero translation."""
    R_ = np.asarray(R, dtype=np.float64)
    return transform_from(R_, np.zeros((*R_.shape[:-2], 3)))


def invert_transform(T: ArrayLike) -> FloatArray:
    """Inverse of a rigid transform: ``[R^T, -R^T p]``, batch ``(..., 4, 4)``."""
    T_ = np.asarray(T, dtype=np.float64)
    Rt = np.swapaxes(T_[..., :3, :3], -1, -2)
    return transform_from(Rt, -np.einsum("...ij,...j->...i", Rt, T_[..., :3, 3]))


def transform_points(T: ArrayLike, p: ArrayLike) -> FloatArray:
    """Apply ``T`` ``(..., 4, 4)`` to points ``(..., 3)``."""
    T_ = np.asarray(T, dtype=np.float64)
    p_ = np.asarray(p, dtype=np.float64)
    out: FloatArray = np.einsum("...ij,...j->...i", T_[..., :3, :3], p_) + T_[..., :3, 3]
    return out


def orthonormalize(R: ArrayLike) -> FloatArray:
    """Nearest rotation matrix (polar decomposition via SVD), batch ``(..., 3, 3)``."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    out: FloatArray = U @ Vt
    return out


def wrap_angle(a: ArrayLike) -> FloatArray:
    """Angle(s) wrapped into ``[-pi, pi)``."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


# --------------------------------------------------------------------------- Euler angles


def matrix_from_euler_zyx(a: ArrayLike, b: ArrayLike, c: ArrayLike) -> FloatArray:
    """Z-Y-X Euler angles: ``Rz(a) @ Ry(b) @ Rx(c)`` (thesis 3.3.4, frame I)."""
    return rot_z(a) @ rot_y(b) @ rot_x(c)


def euler_zyx_from_matrix(R: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Inverse of :func:`matrix_from_euler_zyx` with ``b`` in ``[-pi/2, pi/2]``.

    At the singularity ``|b| = pi/2`` only ``a - c`` (or ``a + c``) is defined;
    ``c`` is then set to 0.
    """
    R_ = np.asarray(R, dtype=np.float64)
    cb = np.hypot(R_[..., 0, 0], R_[..., 1, 0])
    b = np.arctan2(-R_[..., 2, 0], cb)
    singular = cb < 1e-12
    a = np.where(singular, np.arctan2(-R_[..., 0, 1], R_[..., 1, 1]), np.arctan2(R_[..., 1, 0], R_[..., 0, 0]))
    c = np.where(singular, 0.0, np.arctan2(R_[..., 2, 1], R_[..., 2, 2]))
    return a, b, c


def matrix_from_euler_zyz(a: ArrayLike, b: ArrayLike, c: ArrayLike) -> FloatArray:
    """Z-Y-Z Euler angles: ``Rz(a) @ Ry(b) @ Rz(c)`` (thesis 3.3.4, flange 0_F T)."""
    return rot_z(a) @ rot_y(b) @ rot_z(c)


def euler_zyz_from_matrix(R: ArrayLike, *, negative_b: bool = False) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Inverse of :func:`matrix_from_euler_zyz`.

    ``b`` is in ``[0, pi]``, or in ``[-pi, 0]`` with ``negative_b`` (the other
    branch: ``(a + pi, -b, c + pi)``). At ``b = 0`` or ``pi`` only ``a + c`` or
    ``a - c`` is defined and ``c`` is set to 0.
    """
    R_ = np.asarray(R, dtype=np.float64)
    sb = np.hypot(R_[..., 0, 2], R_[..., 1, 2])
    singular = sb < 1e-12
    sign = -1.0 if negative_b else 1.0
    b = np.arctan2(sign * sb, R_[..., 2, 2])
    a_reg = np.arctan2(sign * R_[..., 1, 2], sign * R_[..., 0, 2])
    c_reg = np.arctan2(sign * R_[..., 2, 1], -sign * R_[..., 2, 0])
    # Singular: R = Rz(a +- c) (b = 0) or Rz(a) Ry(pi) Rz(c) = ... (b = pi).
    a_sing = np.where(
        R_[..., 2, 2] > 0, np.arctan2(R_[..., 1, 0], R_[..., 0, 0]), np.arctan2(-R_[..., 1, 0], -R_[..., 0, 0])
    )
    b = np.where(singular, np.where(R_[..., 2, 2] > 0, 0.0, sign * np.pi), b)
    a = np.where(singular, a_sing, a_reg)
    c = np.where(singular, 0.0, c_reg)
    return a, b, c


def matrix_from_fixed_yzx(alpha: ArrayLike, beta: ArrayLike, gamma: ArrayLike) -> FloatArray:
    """Y-Z-X fixed angles (thesis 3.3.4): ``Rx(gamma) @ Rz(beta) @ Ry(alpha)``.

    alpha : finger yaw about the fixed y axis (applied first)
    beta  : wrist pitch about the fixed z axis
    gamma : shaft roll about the fixed x axis (applied last)
    """
    return rot_x(gamma) @ rot_z(beta) @ rot_y(alpha)


def fixed_yzx_from_matrix(R: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Inverse of :func:`matrix_from_fixed_yzx` with ``beta`` in ``[-pi/2, pi/2]``.

    The extraction of thesis 3.3.4 with the text's angle names (the thesis
    prints it with alpha and gamma swapped, as its matrix)::

        alpha = atan2(R02, R00)
        beta  = atan2(-R01, sqrt(R00^2 + R02^2))
        gamma = atan2(R21, R11)

    At ``|beta| = pi/2`` only ``alpha +- gamma`` is defined; ``gamma`` is set to 0.
    """
    R_ = np.asarray(R, dtype=np.float64)
    cb = np.hypot(R_[..., 0, 0], R_[..., 0, 2])
    beta = np.arctan2(-R_[..., 0, 1], cb)
    singular = cb < 1e-12
    alpha_reg = np.arctan2(R_[..., 0, 2], R_[..., 0, 0])
    gamma_reg = np.arctan2(R_[..., 2, 1], R_[..., 1, 1])
    # With cos(beta) = 0 and gamma = 0 the matrix is Rz(beta) Ry(alpha); read alpha
    # from its last row [-sin(alpha), 0, cos(alpha)].
    alpha_sing = np.arctan2(-R_[..., 2, 0], R_[..., 2, 2])
    alpha = np.where(singular, alpha_sing, alpha_reg)
    gamma = np.where(singular, 0.0, gamma_reg)
    return alpha, beta, gamma


# --------------------------------------------------------------------------- angle-axis


def matrix_from_axis_angle(axis: ArrayLike, angle: ArrayLike) -> FloatArray:
    """Rodrigues' formula. ``axis`` ``(..., 3)`` (normalized here), ``angle`` ``(...)``."""
    k = np.asarray(axis, dtype=np.float64)
    n = np.linalg.norm(k, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise InvalidPose("axis has zero length", field="axis")
    k = k / n
    th = np.asarray(angle, dtype=np.float64)[..., None, None]
    K = np.zeros((*k.shape[:-1], 3, 3))
    K[..., 0, 1], K[..., 0, 2] = -k[..., 2], k[..., 1]
    K[..., 1, 0], K[..., 1, 2] = k[..., 2], -k[..., 0]
    K[..., 2, 0], K[..., 2, 1] = -k[..., 1], k[..., 0]
    out: FloatArray = np.eye(3) + np.sin(th) * K + (1.0 - np.cos(th)) * (K @ K)
    return out


def axis_angle_from_matrix(R: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Axis ``(..., 3)`` and angle ``(...)`` in ``[0, pi]`` of a rotation.

    Goes through the quaternion, which stays accurate near 0 and near pi
    (where the skew part of R vanishes). At angle 0 the axis is ``[1, 0, 0]``.
    """
    q = quaternion_from_matrix(R)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, np.abs(q[..., 0]))
    sign = np.where(q[..., 0] < 0, -1.0, 1.0)[..., None]
    safe = np.where(s[..., None] > 1e-15, v * sign / np.maximum(s, 1e-300)[..., None], np.array([1.0, 0.0, 0.0]))
    return safe, angle


# --------------------------------------------------------------------------- quaternions


def quaternion_from_matrix(R: ArrayLike) -> FloatArray:
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` (Shepperd's method).

    One (3, 3) matrix, the case of every published pose, is computed on Python floats with the same
    operations in the same order as the batch path, so with the same result bit for bit (tested), at a
    twentieth of the time.
    """
    R_ = np.asarray(R, dtype=np.float64)
    if R_.shape == (3, 3):
        return _quaternion_from_one(R_)
    m00, m11, m22 = R_[..., 0, 0], R_[..., 1, 1], R_[..., 2, 2]
    tr = m00 + m11 + m22
    # Four candidate solutions, each accurate where its divisor is large.
    cand = np.stack(
        [
            np.stack(
                [1 + tr, R_[..., 2, 1] - R_[..., 1, 2], R_[..., 0, 2] - R_[..., 2, 0], R_[..., 1, 0] - R_[..., 0, 1]],
                -1,
            ),
            np.stack(
                [
                    R_[..., 2, 1] - R_[..., 1, 2],
                    1 + m00 - m11 - m22,
                    R_[..., 0, 1] + R_[..., 1, 0],
                    R_[..., 0, 2] + R_[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    R_[..., 0, 2] - R_[..., 2, 0],
                    R_[..., 0, 1] + R_[..., 1, 0],
                    1 - m00 + m11 - m22,
                    R_[..., 1, 2] + R_[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    R_[..., 1, 0] - R_[..., 0, 1],
                    R_[..., 0, 2] + R_[..., 2, 0],
                    R_[..., 1, 2] + R_[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        axis=-2,
    )
    pick = np.argmax(np.stack([tr, m00, m11, m22], -1), axis=-1)
    q = np.take_along_axis(cand, pick[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    out: FloatArray = np.where(q[..., :1] < 0, -q, q)
    return out


def _quaternion_from_one(R: FloatArray) -> FloatArray:
    return np.array(_quaternion_from_rows(R.tolist()))


def _quaternion_from_rows(rows: list[list[float]]) -> list[float]:
    """:func:`quaternion_from_matrix` of one matrix given by its rows (Python floats), as a list."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = rows[0][:3], rows[1][:3], rows[2][:3]
    tr = m00 + m11 + m22
    # the batch path's argmax over (tr, m00, m11, m22): the first of equal maxima, the first NaN
    pick, best = 0, tr
    for k, value in ((1, m00), (2, m11), (3, m22)):
        if best != best:
            break
        if value > best or value != value:
            pick, best = k, value
    if pick == 0:
        c = (1 + tr, m21 - m12, m02 - m20, m10 - m01)
    elif pick == 1:
        c = (m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20)
    elif pick == 2:
        c = (m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21)
    else:
        c = (m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22)
    n = math.sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2] + c[3] * c[3])
    q = [c[0] / n, c[1] / n, c[2] / n, c[3] / n]
    if q[0] < 0:
        q = [-q[0], -q[1], -q[2], -q[3]]
    return q


def matrix_from_quaternion(q: ArrayLike) -> FloatArray:
    """Rotation matrix from a quaternion ``(w, x, y, z)`` (normalized here)."""
    q_ = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q_, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise InvalidPose("quaternion has zero norm", field="q")
    w, x, y, z = np.moveaxis(q_ / n, -1, 0)
    R = np.empty((*q_.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def quaternion_multiply(q1: ArrayLike, q2: ArrayLike) -> FloatArray:
    """Hamilton product ``q1 * q2`` (rotation q2 first, then q1)."""
    a = np.asarray(q1, dtype=np.float64)
    b = np.asarray(q2, dtype=np.float64)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def slerp(q0: ArrayLike, q1: ArrayLike, t: ArrayLike) -> FloatArray:
    """Spherical linear interpolation along the shorter arc.

    q0, q1 : ``(..., 4)`` unit quaternions; t : ``(...)`` in ``[0, 1]``.
    Near-identical inputs fall back to normalized linear interpolation, where
    ``sin(theta)`` would lose all precision.
    """
    a = np.asarray(q0, dtype=np.float64)
    b = np.asarray(q1, dtype=np.float64)
    t_ = np.asarray(t, dtype=np.float64)[..., None]
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    s = np.sin(theta)
    close = s < 1e-9
    w0 = np.where(close, 1.0 - t_, np.sin((1.0 - t_) * theta) / np.where(close, 1.0, s))
    w1 = np.where(close, t_, np.sin(t_ * theta) / np.where(close, 1.0, s))
    q = w0 * a + w1 * b
    out: FloatArray = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return out


def slerp_transform(T0: ArrayLike, T1: ArrayLike, t: ArrayLike) -> FloatArray:
    """Interpolate poses: slerp on the rotation, linear on the translation."""
    A = np.asarray(T0, dtype=np.float64)
    B = np.asarray(T1, dtype=np.float64)
    t_ = np.asarray(t, dtype=np.float64)
    q = slerp(quaternion_from_matrix(A[..., :3, :3]), quaternion_from_matrix(B[..., :3, :3]), t_)
    p = (1.0 - t_)[..., None] * A[..., :3, 3] + t_[..., None] * B[..., :3, 3]
    return transform_from(matrix_from_quaternion(q), p)


def rotation_angle_between(R1: ArrayLike, R2: ArrayLike) -> FloatArray:
    """Angle (rad) of the rotation ``R1^T R2``, accurate for small angles too."""
    A = np.asarray(R1, dtype=np.float64)
    B = np.asarray(R2, dtype=np.float64)
    _, angle = axis_angle_from_matrix(np.swapaxes(A, -1, -2) @ B)
    return angle
