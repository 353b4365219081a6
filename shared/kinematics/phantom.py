"""PHANToM master device: stylus kinematics and force generation (thesis 2.5, 3.1.3, A.5).

The master devices are PHANToM Premium 1.5 arms (thesis 2.5: a workspace of about
40 x 25 x 20 cm, at most 8.5 N, servos on the first three joints, an encoder-only
swivel-bend-twist gimbal carrying the stylus). This module gives the pose of the
stylus for measured joint angles, the joint angles for a stylus pose (what a
simulated device reports), and the servo torques that display a force at the wrist.

Frames and joints
-----------------
Frame P (thesis 3.3.3): ``x_P`` to the right, ``y_P`` up, ``z_P`` toward the user.
The actuated joints are ``alpha`` (servo 1, base yaw about ``y_P``), ``beta``
(servo 2, elevation of the upper arm from the horizontal) and ``gamma`` (servo 3,
the forearm measured from the downward vertical). Because the upper arm is a
parallelogram, ``gamma`` is an absolute angle: changing ``beta`` translates the
forearm without turning it (thesis 3.1.3, fig. 3.2). The wrist point is::

    d = l1 cos(beta) + l2 sin(gamma)                  # thesis eq. 3.1, c1 = l1, c2 = l2
    x = d sin(alpha)
    y = l2 - l2 cos(gamma) + l1 sin(beta)
    z = d cos(alpha) - l1

(the form of Cavusoglu et al. 2002), so the home posture ``alpha = beta = gamma = 0``
(upper arm horizontal, forearm hanging down) puts the wrist at the origin of P and
servo 1's axis is the vertical line ``x = 0, z = -l1``. The link lengths
``l1 = l2 = 0.20955 m`` (8.25 in) are the nominal Premium 1.5 values, not measured on
our devices.

The forearm frame is ``R_0N = Ry(alpha) Rx(pi/2 - gamma)``, its ``z_N`` along the
forearm toward the wrist. The thesis gives no geometry of the stylus gimbal; A.5 only
says the PHANToM forms "the same kinematic chain as a standard industrial robot"
with the flange distance set to zero (positions refer to the fulcrum of the stylus,
i.e. the wrist point). We therefore model the gimbal as a Z-Y-Z wrist about the
forearm axis, with joint offsets chosen so that ``q = 0`` is the home posture with
the stylus frame Y equal to P (thesis 3.3.4: "the stylus initially points toward the
direction of the z_P axis")::

    R_P_Y = R_0N Rz(q4 + pi/2) Ry(q5 + pi/2) Rz(q6 - pi/2)

At ``q = 0`` this is ``Rx(pi/2) Rx(-pi/2) = I``; ``q6`` twists the stylus about its
own axis ``z_Y``, and the gimbal lock (``q5 = +-pi/2``, stylus along the forearm) is
far from the home posture.

Upside-down mounting (ARAMIS, thesis 2.4, A.5): the device is turned 180 degrees
about ``z_P``. Its own kinematics are those above, expressed in the turned frame; a
pose in P is flipped by negating the first two rows of the transform before the
inverse kinematics, and forward results are flipped back. Forces and Jacobians are
flipped the same way (a rotation by pi about ``z_P``, ``diag(-1, -1, 1)``).

Inverse kinematics
------------------
Closed form. ``alpha = atan2(x, z + l1)``; in the vertical plane of the arm the
distance ``D`` from servo 2's axis to the wrist gives ``sin(gamma - beta) =
(D^2 - l1^2 - l2^2) / (2 l1 l2)`` (the parallelogram keeps ``|gamma - beta| < pi/2``,
so this is unique), and ``beta`` follows from the direction to the wrist. The gimbal
angles are the Z-Y-Z Euler angles of ``R_0N^T R_P_Y`` less the offsets. Two more
solutions exist in principle (the wrist on the far side of servo 1's axis with
``alpha + pi``, and the second Z-Y-Z branch); all four are formed and the first one
within the joint limits is returned (the nearest to ``q_ref`` where one is given).
The default limits admit only the first. Revolute angles come back in ``[-pi, pi)``,
or as the 2 pi equivalent nearest ``q_ref``.

The default joint limits are nominal: chosen to keep the wrist at least 5 cm from
servo 1's axis and the elbow clear of the stretched and folded postures
(``|gamma - beta| <= 1.35 rad``), not read from the device.

Force generation (thesis 3.1.3, eq. 3.2-3.5), derived
-----------------------------------------------------
By virtual work, servo torques ``tau`` balance a wrist force ``f`` when
``tau = J^T f``, ``J`` the Jacobian of the wrist point with respect to
``(alpha, beta, gamma)``. The thesis normalizes torques "to forces of 1 N at
distance c1", ``sigma_i = tau_i / (c1 * 1 N)``, so ``f = F sigma`` (eq. 3.5) with
``F = c1 J^{-T}``: column ``i`` is the wrist force that servo ``i`` alone produces
per unit ``sigma_i``. Working it out (``J^T F = c1 I``)::

    F1 = (c1 / d) (cos a, 0, -sin a)                                   # horizontal, tangential
    F2 = -(c1 / l1) (sin a sin g, -cos g, cos a sin g) / cos(b - g)    # along the forearm
    F3 = (c1 / l2) (sin a cos b, sin b, cos a cos b) / cos(b - g)      # along the upper arm

F2 lies along the forearm because servo 2 moves the elbow while servo 3 holds the
forearm's direction, so a force along the forearm is the only one servo 3 does not
feel (the thesis' own remark: "the forearm always points towards the direction of
the force vector"); likewise servo 3's force lies along the upper arm. With
``c1 = l1 = l2`` the prefactors of F2 and F3 are 1.

The printed equations have slips, corrected here:

* eq. 3.2 scales F1 by ``d / c1``; a torque at lever ``d`` gives ``tau / d``, so the
  force per unit ``sigma`` is ``c1 / d`` (it grows as the wrist nears servo 1's axis,
  which is why the device is switched off there).
* eq. 3.3 gives servo 2 the upper-arm direction and eq. 3.4 gives servo 3 the
  forearm direction: the two are swapped, contradicting the text above them.
* Neither carries the factor ``1 / cos(beta - gamma)``: the force of a servo is
  ``c1 * 1 N`` only where the lever is perpendicular; it diverges when the arm is
  stretched or folded (``gamma - beta = +-pi/2``), the first singularity the thesis
  names.
* eq. 3.4 prints the y-component as ``sin(beta)``; for a force along the forearm it
  would be ``-cos(gamma)`` (and ``sin(beta)`` belongs to the upper-arm direction).

The thesis' singular postures are refused with :class:`Singular`: the wrist within
``min_axis_distance`` (5 cm) of servo 1's axis, and ``|cos(gamma - beta)|`` below
``min_elbow_cos``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.errors import ConfigError, InvalidInput, InvalidPose, JointLimitViolation, Singular, Unreachable
from shared.kinematics.transforms import (
    FloatArray,
    as_points,
    as_transform,
    euler_zyz_from_matrix,
    rot_x,
    rot_y,
    rot_z,
    transform_from,
    wrap_angle,
)

#: Nominal link length of the PHANToM Premium 1.5 (8.25 in), upper arm and forearm, m.
PHANTOM_LINK_LENGTH = 0.20955

#: Largest force the Premium 1.5 displays, N (thesis 2.5).
PHANTOM_MAX_FORCE = 8.5

#: Nominal joint limits ``(6, 2)``, rad: alpha, beta, gamma (servos), then the gimbal.
DEFAULT_JOINT_LIMITS: FloatArray = np.array(
    [
        [-1.0, 1.0],
        [-0.35, 0.9],
        [-0.3, 1.0],
        [-2.4, 2.4],
        [-1.2, 1.2],
        [-2.6, 2.6],
    ]
)
DEFAULT_JOINT_LIMITS.flags.writeable = False

#: Rotation by pi about z_P: the upside-down mounting (thesis A.5).
_FLIP = np.diag([-1.0, -1.0, 1.0])

#: Joints whose angle is defined modulo 2 pi (the gimbal and the base yaw).
_REVOLUTE_WRAPPED = (0, 3, 5)

# Status codes of the inverse-kinematics kernel.
IK_OK = 0
IK_UNREACHABLE = 1
IK_JOINT_LIMIT = 2

_REACH_TOL = 1e-12
_AXIS_EPS = 1e-12
_GIMBAL_EPS = 1e-12
_LIMIT_TOL = 1e-12


@dataclass(frozen=True, eq=False)
class PhantomGeometry:
    """Geometry and limits of one PHANToM Premium 1.5 (thesis 2.5, 3.1.3).

    l1, l2            : upper-arm length c1 and forearm length c2, m
    upside_down       : device turned 180 degrees about z_P (ARAMIS, thesis 2.4)
    joint_limits      : ``(6, 2)`` lower and upper limit per joint, rad, nominal
    min_axis_distance : forces are refused with the wrist this close to servo 1's axis, m
    min_elbow_cos     : forces are refused where ``|cos(gamma - beta)|`` is smaller
                        (the arm stretched or folded)
    """

    l1: float = PHANTOM_LINK_LENGTH
    l2: float = PHANTOM_LINK_LENGTH
    upside_down: bool = False
    joint_limits: FloatArray = field(default_factory=lambda: DEFAULT_JOINT_LIMITS.copy())
    min_axis_distance: float = 0.05
    min_elbow_cos: float = 0.1

    def __post_init__(self) -> None:
        for name in ("l1", "l2"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0.0):
                raise ConfigError(f"{name} must be a positive finite length in m, got {value!r}", field=name)
        limits = np.array(self.joint_limits, dtype=np.float64)
        if limits.shape != (6, 2):
            raise ConfigError(f"Expected joint_limits with shape (6, 2), got {limits.shape}", field="joint_limits")
        if not np.all(np.isfinite(limits)):
            raise ConfigError("joint_limits contains NaN or infinite values", field="joint_limits")
        bad = np.flatnonzero(limits[:, 0] >= limits[:, 1])
        if bad.size:
            i = int(bad[0])
            raise ConfigError(
                f"joint_limits[{i}]: lower limit {limits[i, 0]:.6g} is not below upper limit {limits[i, 1]:.6g}",
                field="joint_limits",
                joint=i,
            )
        limits.flags.writeable = False
        object.__setattr__(self, "joint_limits", limits)
        if not (np.isfinite(self.min_axis_distance) and self.min_axis_distance >= 0.0):
            raise ConfigError(
                f"min_axis_distance must be finite and >= 0, got {self.min_axis_distance!r}", field="min_axis_distance"
            )
        if not (np.isfinite(self.min_elbow_cos) and 0.0 <= self.min_elbow_cos < 1.0):
            raise ConfigError(f"min_elbow_cos must be in [0, 1), got {self.min_elbow_cos!r}", field="min_elbow_cos")

    def _key(self) -> tuple[Any, ...]:
        return (
            float(self.l1),
            float(self.l2),
            bool(self.upside_down),
            self.joint_limits.tobytes(),
            float(self.min_axis_distance),
            float(self.min_elbow_cos),
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PhantomGeometry):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


# --------------------------------------------------------------------------- validation


def _as_joints(q: ArrayLike, n: int, name: str) -> FloatArray:
    A = np.asarray(q, dtype=np.float64)
    if A.ndim < 1 or A.shape[-1] != n:
        raise InvalidInput(f"Expected {name} with shape (..., {n}), got {A.shape}", field=name)
    if not np.all(np.isfinite(A)):
        raise InvalidInput(f"{name} contains NaN or infinite values", field=name)
    return A


def _flip_rows(A: FloatArray, geometry: PhantomGeometry) -> FloatArray:
    """Express a device-frame vector (or the rows of a matrix) in P when mounted upside down."""
    if not geometry.upside_down:
        return A
    B = A.copy()
    B[..., :2, :] *= -1.0
    return B


# --------------------------------------------------------------------------- forward kinematics


def _wrist_device(alpha: FloatArray, beta: FloatArray, gamma: FloatArray, g: PhantomGeometry) -> FloatArray:
    d = g.l1 * np.cos(beta) + g.l2 * np.sin(gamma)  # thesis eq. 3.1
    return np.stack(
        [d * np.sin(alpha), g.l2 - g.l2 * np.cos(gamma) + g.l1 * np.sin(beta), d * np.cos(alpha) - g.l1],
        axis=-1,
    )


def _forearm_rotation(alpha: ArrayLike, gamma: ArrayLike) -> FloatArray:
    return rot_y(alpha) @ rot_x(np.pi / 2 - np.asarray(gamma, dtype=np.float64))


def _gimbal_rotation(q4: FloatArray, q5: FloatArray, q6: FloatArray) -> FloatArray:
    return rot_z(q4 + np.pi / 2) @ rot_y(q5 + np.pi / 2) @ rot_z(q6 - np.pi / 2)


def wrist_from_joints(q3: ArrayLike, geometry: PhantomGeometry) -> FloatArray:
    """Wrist point in P for the servo angles (thesis eq. 3.1, fig. 3.2).

    q3 : array, shape (..., 3)   alpha, beta, gamma, rad
    returns array, shape (..., 3), m
    """
    q = _as_joints(q3, 3, "q3")
    w = _wrist_device(q[..., 0], q[..., 1], q[..., 2], geometry)
    if geometry.upside_down:
        w[..., :2] *= -1.0
    return w


def pose_from_joints(q: ArrayLike, geometry: PhantomGeometry) -> FloatArray:
    """Stylus pose T_P_Y for the six joint angles (thesis A.5, the gimbal model above).

    q : array, shape (..., 6)   alpha, beta, gamma, q4, q5, q6, rad
    returns array, shape (..., 4, 4)
    """
    A = _as_joints(q, 6, "q")
    R = _forearm_rotation(A[..., 0], A[..., 2]) @ _gimbal_rotation(A[..., 3], A[..., 4], A[..., 5])
    T = transform_from(R, _wrist_device(A[..., 0], A[..., 1], A[..., 2], geometry))
    if geometry.upside_down:
        T[..., :2, :] *= -1.0  # thesis A.5: flip about z_P
    return T


# --------------------------------------------------------------------------- inverse kinematics


def _candidates(T: FloatArray, g: PhantomGeometry, q_ref: FloatArray | None) -> tuple[FloatArray, NDArray[np.bool_]]:
    """All closed-form solutions, shape (..., 4, 6), and whether the wrist is reachable (...)."""
    if g.upside_down:
        T = T.copy()
        T[..., :2, :] *= -1.0  # thesis A.5: flip about z_P before the normal inverse kinematics
    x, y, z = T[..., 0, 3], T[..., 1, 3], T[..., 2, 3] + g.l1
    rho = np.hypot(x, z)
    on_axis = rho < _AXIS_EPS
    alpha_ref = q_ref[..., 0] if q_ref is not None else np.zeros_like(rho)
    alpha_near = np.where(on_axis, alpha_ref, np.arctan2(x, z))
    alpha_far = wrap_angle(alpha_near + np.pi)

    h = y - g.l2  # height above servo 2's axis
    s = (rho * rho + h * h - g.l1**2 - g.l2**2) / (2.0 * g.l1 * g.l2)
    reachable = np.abs(s) <= 1.0 + _REACH_TOL
    s = np.clip(s, -1.0, 1.0)
    phi = np.arcsin(s)  # gamma - beta
    lever = np.arctan2(g.l2 * np.cos(phi), g.l1 + g.l2 * s)

    out = np.empty((*T.shape[:-2], 4, 6))
    for k, (alpha, r) in enumerate(((alpha_near, rho), (alpha_far, -rho))):
        beta = wrap_angle(np.arctan2(h, r) + lever)
        gamma = wrap_angle(beta + phi)
        R_N_Y = np.swapaxes(_forearm_rotation(alpha, gamma), -1, -2) @ T[..., :3, :3]
        for m, negative in enumerate((False, True)):
            a, b, c = euler_zyz_from_matrix(R_N_Y, negative_b=negative)
            # In the gimbal lock only a + c (R = Rz(a + c), b = 0) or a - c (R = Rz(a - c) Ry(pi))
            # is defined: q4 is kept at q_ref (or 0) and q6 takes the rest.
            locked = np.hypot(R_N_Y[..., 0, 2], R_N_Y[..., 1, 2]) < _GIMBAL_EPS
            upright = R_N_Y[..., 2, 2] > 0
            total = np.where(
                upright,
                np.arctan2(R_N_Y[..., 1, 0], R_N_Y[..., 0, 0]),
                np.arctan2(-R_N_Y[..., 1, 0], -R_N_Y[..., 0, 0]),
            )
            a_lock = q_ref[..., 3] + np.pi / 2 if q_ref is not None else np.full_like(total, np.pi / 2)
            c = np.where(locked, np.where(upright, total - a_lock, a_lock - total), c)
            a = np.where(locked, a_lock, a)
            b = np.where(locked, np.where(upright, 0.0, np.pi), b)
            col = 2 * k + m
            out[..., col, 0] = alpha
            out[..., col, 1] = beta
            out[..., col, 2] = gamma
            out[..., col, 3] = wrap_angle(a - np.pi / 2)
            out[..., col, 4] = wrap_angle(b - np.pi / 2)
            out[..., col, 5] = wrap_angle(c + np.pi / 2)
    if q_ref is not None:
        ref = q_ref[..., None, :]
        for j in _REVOLUTE_WRAPPED:
            out[..., j] = ref[..., j] + wrap_angle(out[..., j] - ref[..., j])
    return out, reachable


def _within(q: FloatArray, limits: FloatArray) -> NDArray[np.bool_]:
    # A pose taken at a limit must not be refused for the last bits of its round trip.
    ok: NDArray[np.bool_] = np.all((q >= limits[:, 0] - _LIMIT_TOL) & (q <= limits[:, 1] + _LIMIT_TOL), axis=-1)
    return ok


def _solve(
    T: FloatArray, g: PhantomGeometry, q_ref: FloatArray | None
) -> tuple[FloatArray, NDArray[np.int8], FloatArray]:
    """IK kernel: solution (..., 6), status code (...), and the preferred candidate (..., 6)."""
    cand, reachable = _candidates(T, g, q_ref)
    valid = _within(cand, g.joint_limits) & reachable[..., None]
    if q_ref is None:
        score = np.where(valid, np.arange(4.0), np.inf)
    else:
        score = np.where(valid, np.sum((cand - q_ref[..., None, :]) ** 2, axis=-1), np.inf)
    pick = np.argmin(score, axis=-1)
    q = np.clip(
        np.take_along_axis(cand, pick[..., None, None], axis=-2)[..., 0, :], g.joint_limits[:, 0], g.joint_limits[:, 1]
    )
    status = np.where(~reachable, IK_UNREACHABLE, np.where(np.any(valid, axis=-1), IK_OK, IK_JOINT_LIMIT))
    return q, status.astype(np.int8), cand[..., 0, :]


def joints_from_pose(T_P_Y: ArrayLike, geometry: PhantomGeometry, *, q_ref: ArrayLike | None = None) -> FloatArray:
    """Joint angles for a stylus pose (thesis A.5), analytic.

    T_P_Y : array, shape (4, 4)   stylus pose in P; its position is the wrist point
    q_ref : array, shape (6,)     optional: picks among solutions, fixes the free angle
                                  on servo 1's axis and in the gimbal lock, unwraps angles
    returns array, shape (6,), rad

    Raises :class:`InvalidPose` for a malformed pose, :class:`Unreachable` when the
    wrist is out of the arm's reach and :class:`JointLimitViolation` (with the joint
    index) when every solution breaks a limit.
    """
    T = as_transform(T_P_Y, "T_P_Y")
    if T.shape != (4, 4):
        raise InvalidPose(f"Expected T_P_Y with shape (4, 4), got {T.shape}", field="T_P_Y")
    ref = None if q_ref is None else _as_joints(q_ref, 6, "q_ref")
    if ref is not None and ref.shape != (6,):
        raise InvalidInput(f"Expected q_ref with shape (6,), got {ref.shape}", field="q_ref")
    q, status, first = _solve(T, geometry, ref)
    if status == IK_UNREACHABLE:
        raise Unreachable(
            f"T_P_Y: wrist point {np.round(T[:3, 3], 6).tolist()} m is out of reach of the PHANToM arm",
            field="T_P_Y",
            position=T[:3, 3],
        )
    if status == IK_JOINT_LIMIT:
        lo, hi = geometry.joint_limits[:, 0], geometry.joint_limits[:, 1]
        i = int(np.flatnonzero((first < lo - _LIMIT_TOL) | (first > hi + _LIMIT_TOL))[0])
        raise JointLimitViolation(
            f"T_P_Y needs joint {i} at {first[i]:.6g} rad, outside [{lo[i]:.6g}, {hi[i]:.6g}]",
            field="T_P_Y",
            joint=i,
            value=float(first[i]),
            lower=float(lo[i]),
            upper=float(hi[i]),
        )
    return q


def joints_from_pose_batch(T_P_Y: ArrayLike, geometry: PhantomGeometry) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Vectorized :func:`joints_from_pose` without ``q_ref``.

    T_P_Y : array, shape (..., 4, 4)
    returns q, shape (..., 6), NaN where no solution, and ok, shape (...)
    """
    T = as_transform(T_P_Y, "T_P_Y")
    q, status, _ = _solve(T, geometry, None)
    ok: NDArray[np.bool_] = status == IK_OK
    q = np.where(ok[..., None], q, np.nan)
    return q, ok


# --------------------------------------------------------------------------- force generation


def wrist_jacobian(q3: ArrayLike, geometry: PhantomGeometry) -> FloatArray:
    """Jacobian of the wrist point in P with respect to (alpha, beta, gamma).

    q3 : array, shape (..., 3), rad
    returns array, shape (..., 3, 3), m/rad; column i is d(wrist)/d(q_i)
    """
    q = _as_joints(q3, 3, "q3")
    a, b, c = q[..., 0], q[..., 1], q[..., 2]
    sa, ca, sb, cb, sg, cg = np.sin(a), np.cos(a), np.sin(b), np.cos(b), np.sin(c), np.cos(c)
    d = geometry.l1 * cb + geometry.l2 * sg
    J = np.empty((*q.shape[:-1], 3, 3))
    J[..., :, 0] = np.stack([d * ca, np.zeros_like(d), -d * sa], axis=-1)
    J[..., :, 1] = geometry.l1 * np.stack([-sb * sa, cb, -sb * ca], axis=-1)
    J[..., :, 2] = geometry.l2 * np.stack([cg * sa, sg, cg * ca], axis=-1)
    return _flip_rows(J, geometry)


def _check_force_posture(q: FloatArray, geometry: PhantomGeometry) -> None:
    b, c = q[..., 1], q[..., 2]
    d = np.abs(geometry.l1 * np.cos(b) + geometry.l2 * np.sin(c))
    near_axis = d < geometry.min_axis_distance
    if np.any(near_axis):
        dist = float(np.min(d))
        raise Singular(
            f"q3: the wrist is {dist:.4g} m from servo 1's axis, closer than {geometry.min_axis_distance:g} m; "
            "forces are switched off there (thesis 3.1.3)",
            field="q3",
            axis_distance=dist,
            min_axis_distance=geometry.min_axis_distance,
        )
    elbow = np.abs(np.cos(b - c))
    if np.any(elbow < geometry.min_elbow_cos):
        worst = float(np.min(elbow))
        raise Singular(
            f"q3: the arm is stretched or folded (|cos(gamma - beta)| = {worst:.4g} < {geometry.min_elbow_cos:g})",
            field="q3",
            elbow_cos=worst,
            min_elbow_cos=geometry.min_elbow_cos,
        )


def force_matrix(q3: ArrayLike, geometry: PhantomGeometry) -> FloatArray:
    """F of thesis eq. 3.5, derived as ``c1 J^{-T}`` (see the module docstring for the slips).

    q3 : array, shape (..., 3), rad
    returns array, shape (..., 3, 3); column i is the wrist force in P, N, per unit
    normalized torque sigma_i of servo i

    Raises :class:`Singular` near servo 1's axis or with the arm stretched or folded.
    """
    q = _as_joints(q3, 3, "q3")
    _check_force_posture(q, geometry)
    a, b, c = q[..., 0], q[..., 1], q[..., 2]
    sa, ca, sb, cb, sg, cg = np.sin(a), np.cos(a), np.sin(b), np.cos(b), np.sin(c), np.cos(c)
    c1 = geometry.l1
    d = geometry.l1 * cb + geometry.l2 * sg  # thesis eq. 3.1
    k = np.cos(b - c)
    F = np.empty((*q.shape[:-1], 3, 3))
    F[..., :, 0] = (c1 / d)[..., None] * np.stack([ca, np.zeros_like(d), -sa], axis=-1)  # eq. 3.2, corrected
    F[..., :, 1] = -(c1 / geometry.l1 / k)[..., None] * np.stack([sa * sg, -cg, ca * sg], axis=-1)  # eq. 3.3
    F[..., :, 2] = (c1 / geometry.l2 / k)[..., None] * np.stack([sa * cb, sb, ca * cb], axis=-1)  # eq. 3.4
    return _flip_rows(F, geometry)


def servo_torques_from_force(q3: ArrayLike, f_P: ArrayLike, geometry: PhantomGeometry) -> FloatArray:
    """Servo torques that hold the wrist force f_P: ``tau = J^T f`` (virtual work).

    q3  : array, shape (..., 3), rad
    f_P : array, shape (..., 3)   force on the user's hand at the wrist, in P, N
    returns array, shape (..., 3), N m, positive in the sense of increasing joint angle

    Raises :class:`Singular` where :func:`force_matrix` does.
    """
    q = _as_joints(q3, 3, "q3")
    f = as_points(f_P, "f_P")
    _check_force_posture(q, geometry)
    tau: FloatArray = np.einsum("...ji,...j->...i", wrist_jacobian(q, geometry), f)
    return tau


def servo_scales_from_force(q3: ArrayLike, f_P: ArrayLike, geometry: PhantomGeometry) -> FloatArray:
    """Normalized servo torques sigma with ``F sigma = f_P`` (thesis eq. 3.5).

    ``sigma_i = tau_i / (c1 * 1 N)``: servo i's torque as a force of sigma_i newton at
    the lever c1 (thesis 3.1.3), computed as ``J^T f / c1`` rather than by inverting F.

    q3  : array, shape (..., 3), rad
    f_P : array, shape (..., 3), N
    returns array, shape (..., 3), dimensionless

    Raises :class:`Singular` within ``min_axis_distance`` of servo 1's axis or with
    ``|cos(gamma - beta)| < min_elbow_cos``.
    """
    sigma: FloatArray = servo_torques_from_force(q3, f_P, geometry) / geometry.l1
    return sigma
