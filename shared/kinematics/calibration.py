"""Frames of the cell, robot mounting calibration and instrument eccentricity.

Three parts, all pure NumPy:

**Frames (thesis A.1).** The basis frame 0 has the orientation of the Coin /
Open Inventor scene (thesis 3.3.3: y up, origin at the bottom of the operating
table). A robot's own base frame R, the one its forward kinematics and its
controller refer to, has z up. The scene places each robot through a
Coin-oriented mount frame R'; the two differ by the fixed permutation
``R_FROM_RPRIME`` (``T_R_R'``, the pose of R' in R; the thesis writes it
``R_R' T``)::

    T_R_X = T_R_R' @ inv(T_0_R') @ T_0_X          # thesis A.1
    T_0_X = T_0_R' @ inv(T_R_R') @ T_R_X          # thesis A.1
    T_0_R = T_0_R' @ T_R'_R = T_0_R' @ inv(T_R_R')

The thesis formula is consistent as printed: every chain composes frame to
frame (R <- R' <- 0 <- X). ``T_0_R`` is the pose of the robot's z-up base frame
(the DH frame 0 of A.2, in which the controller reports flange poses) in the
basis frame, not the Coin mount pose ``T_0_R'``: :func:`base_from_mount` turns
the second into the first, and every conversion here takes ``T_0_R``, so
``robot_from_basis(T_0_X, T_0_R) = inv(T_0_R) @ T_0_X``.

**Mounting calibration (thesis 3.3.6, eq. 3.6 / 3.7).** The reference robot R1
is taken to be mounted exactly as in the CAD model; another robot R2 is really
at ``T_0_R2 @ T_R2_R2'`` with an unknown mounting error ``T_R2_R2'``. A
calibration trihedron C on R1's flange has the pose ``T_R1_C = T_R1_F @ T_F_C``;
touching its points with R2's tool tip gives its pose ``T_R2'_C`` in R2's real
frame (R2's controller knows only its real frame). Then::

    T_0_R1 @ T_R1_C = T_0_R2 @ T_R2_R2' @ T_R2'_C                  # thesis eq. 3.6
    T_R2_R2' = inv(T_0_R2) @ T_0_R1 @ T_R1_C @ inv(T_R2'_C)        # thesis eq. 3.7

Note the clash of primes: in A.1, R' is the Coin-oriented *mount* frame; in
3.3.6, R2' is the robot's *real* (displaced) base frame. Here ``T_0_R1`` and
``T_0_R2`` are always z-up robot base frames (outputs of
:func:`base_from_mount`), and the prime of 3.3.6 is spelled ``p`` in names
(``T_R2p_C``). The trihedron pose is found from touched points either by
:func:`frame_from_trihedron_points` (origin, a point on x, a point in the xy
plane: exact, three points) or by :func:`fit_rigid_transform` (least squares
over any number of touched points: averages touching noise).

**Eccentricity (thesis 3.3.6, fig. 3.18).** The instrument is modelled, as in
fig. 3.18, as a straight shaft from the flange origin that is tilted away from
z_F: its tip is at ``e = (dx, dy, ez)`` in flange coordinates, with
``length = |e|`` (so ``sin(tilt) = hypot(dx, dy) / length``, the thesis' ``l``).
The thesis estimates the parameters from a 360 deg roll of the flange over a
plane and corrects with small-angle rotations. We estimate exactly: the tip
``p_k = R_k e + t_k`` of every pose of the sweep is linear in ``e``, so ``e``
is a linear least-squares solution (:func:`eccentricity_from_sweep` for tip
points measured in 3-D in frame 0; :func:`eccentricity_from_plane_sweep` for
tip marks on a plane, optionally with an unknown in-plane origin of the sheet,
which is where the sweep is indispensable). The correction is the exact minimal
rotation between z_F and the real axis (:func:`eccentricity_correction`).

Slip corrected: the thesis says to turn the flange matrix "about the x-axis for
approx. sin^-1(dx/l) and about the y-axis for approx. sin^-1(dy/l)". A tip
deviation along x is produced, and so corrected, by a rotation about *y*, and a
deviation along y by a rotation about *x*. With our signs the real axis is
``R_corr @ z_F`` with ``R_corr ~ Ry(asin(dx/l)) @ Rx(-asin(dy/l))`` to first
order, and the compensating rotation applied to the flange pose is its inverse
``~ Ry(-asin(dx/l)) @ Rx(asin(dy/l))``; the order of the two small rotations
only matters at second order. The thesis also quotes the angles in degrees; all
angles here are radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from shared.errors import InvalidInput
from shared.kinematics.transforms import (
    FloatArray,
    as_points,
    as_transform,
    invert_transform,
    matrix_from_axis_angle,
    rot_z,
    transform_from,
    transform_points,
)

__all__ = [
    "R_FROM_RPRIME",
    "Eccentricity",
    "RigidFit",
    "base_from_mount",
    "basis_from_robot",
    "basis_points_from_robot",
    "compensate_flange_pose",
    "corrected_base",
    "eccentricity_correction",
    "eccentricity_from_plane_sweep",
    "eccentricity_from_sweep",
    "fit_rigid",
    "fit_rigid_transform",
    "frame_from_trihedron_points",
    "mounting_error",
    "robot_from_basis",
    "robot_points_from_basis",
    "roll_angles",
    "roll_sweep_poses",
]

#: Smallest distance (m) between two touched points that still defines a direction.
MIN_POINT_DISTANCE = 1e-9

#: Points count as collinear when the sine of their spread angle (second over
#: first singular value of the centred set, or the angle at the origin of a
#: trihedron) is below this.
COLLINEAR_TOL = 1e-6

#: Default smallest angular coverage (rad) of the flange roll in an eccentricity sweep.
MIN_SWEEP_SPAN = np.pi / 2


# --------------------------------------------------------------------------- frames (thesis A.1)

#: ``T_R_R'``: pose of the Coin-oriented mount frame R' in the robot's z-up base
#: frame R (thesis A.1, printed there as ``R_R' T``). Its columns are R''s axes
#: in R: x_R' = y_R, y_R' = z_R (Coin's up is the robot's up), z_R' = x_R.
#: Read as a map it takes R' coordinates to R coordinates, hence the name.
R_FROM_RPRIME: FloatArray = np.array(
    [
        [0.0, 0.0, 1.0, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
R_FROM_RPRIME.setflags(write=False)


def base_from_mount(T_0_Rp: ArrayLike) -> FloatArray:
    """Robot base pose ``T_0_R`` from its Coin-oriented mount pose ``T_0_R'`` (thesis A.1).

    T_0_Rp : array, shape (..., 4, 4)   pose of the mount frame R' (y up) in frame 0
    returns: array, shape (..., 4, 4)   pose of the robot's z-up base frame R in frame 0,
                                        ``T_0_R' @ inv(T_R_R')``
    """
    A = as_transform(T_0_Rp, "T_0_Rp")
    # The permutation is orthogonal, so its inverse is its transpose.
    return A @ R_FROM_RPRIME.T


def robot_from_basis(T_0_X: ArrayLike, T_0_R: ArrayLike) -> FloatArray:
    """Pose of X in the robot base frame R from its pose in frame 0 (thesis A.1).

    T_0_X : array, shape (..., 4, 4)   pose of X in frame 0
    T_0_R : array, shape (..., 4, 4)   robot base pose (see :func:`base_from_mount`)
    returns: array, shape (..., 4, 4)  ``T_R_X = inv(T_0_R) @ T_0_X``; batch shapes broadcast
    """
    X = as_transform(T_0_X, "T_0_X")
    B = as_transform(T_0_R, "T_0_R")
    return invert_transform(B) @ X


def basis_from_robot(T_R_X: ArrayLike, T_0_R: ArrayLike) -> FloatArray:
    """Pose of X in frame 0 from its pose in the robot base frame R (thesis A.1).

    T_R_X : array, shape (..., 4, 4)   pose of X in frame R
    T_0_R : array, shape (..., 4, 4)   robot base pose (see :func:`base_from_mount`)
    returns: array, shape (..., 4, 4)  ``T_0_X = T_0_R @ T_R_X``; batch shapes broadcast
    """
    X = as_transform(T_R_X, "T_R_X")
    B = as_transform(T_0_R, "T_0_R")
    return B @ X


def robot_points_from_basis(p_0: ArrayLike, T_0_R: ArrayLike) -> FloatArray:
    """Points given in frame 0, expressed in the robot base frame R (thesis A.1).

    p_0   : array, shape (..., 3)      points in frame 0, metres
    T_0_R : array, shape (..., 4, 4)   robot base pose
    returns: array, shape (..., 3)     the same points in frame R
    """
    p = as_points(p_0, "p_0")
    B = as_transform(T_0_R, "T_0_R")
    return transform_points(invert_transform(B), p)


def basis_points_from_robot(p_R: ArrayLike, T_0_R: ArrayLike) -> FloatArray:
    """Points given in the robot base frame R, expressed in frame 0 (thesis A.1).

    p_R   : array, shape (..., 3)      points in frame R, metres
    T_0_R : array, shape (..., 4, 4)   robot base pose
    returns: array, shape (..., 3)     the same points in frame 0
    """
    p = as_points(p_R, "p_R")
    B = as_transform(T_0_R, "T_0_R")
    return transform_points(B, p)


# --------------------------------------------------------------------------- mounting calibration (thesis 3.3.6)


def frame_from_trihedron_points(origin: ArrayLike, on_x: ArrayLike, in_xy: ArrayLike) -> FloatArray:
    """Frame of a calibration trihedron from three touched points (Gram-Schmidt).

    origin : array, shape (..., 3)   the trihedron's origin
    on_x   : array, shape (..., 3)   a point on its positive x axis
    in_xy  : array, shape (..., 3)   a point in its xy plane on the positive-y side
                                     (typically the end of the y arm)
    returns: array, shape (..., 4, 4) pose of the trihedron in the frame the points are given in

    Raises :class:`InvalidInput` naming ``on_x`` when it coincides with ``origin``
    and ``in_xy`` when it lies on the x axis line.
    """
    o = as_points(origin, "origin")
    a = as_points(on_x, "on_x")
    b = as_points(in_xy, "in_xy")
    try:
        shape = np.broadcast_shapes(o.shape, a.shape, b.shape)
    except ValueError as exc:
        raise InvalidInput(
            f"origin, on_x and in_xy do not broadcast: {o.shape}, {a.shape}, {b.shape}", field="in_xy"
        ) from exc
    vx = np.broadcast_to(a - o, shape)
    vb = np.broadcast_to(b - o, shape)
    nx = np.linalg.norm(vx, axis=-1)
    if np.any(nx < MIN_POINT_DISTANCE):
        raise InvalidInput(
            f"on_x coincides with origin (distance {np.min(nx):.3g} m): the x axis is undefined",
            field="on_x",
            distance=float(np.min(nx)),
        )
    x = vx / nx[..., None]
    y_raw = vb - np.sum(vb * x, axis=-1, keepdims=True) * x
    ny = np.linalg.norm(y_raw, axis=-1)
    nb = np.linalg.norm(vb, axis=-1)
    if np.any((nb < MIN_POINT_DISTANCE) | (ny <= COLLINEAR_TOL * nb)):
        raise InvalidInput(
            "in_xy is collinear with origin and on_x: the xy plane is undefined",
            field="in_xy",
        )
    y = y_raw / ny[..., None]
    z = np.cross(x, y)
    return transform_from(np.stack([x, y, z], axis=-1), np.broadcast_to(o, shape))


@dataclass(frozen=True)
class RigidFit:
    """Least-squares rigid transform between two point sets.

    T            : array, shape (4, 4)  maps C coordinates onto measured coordinates
    rms_residual : RMS distance (m) between the measured points and the mapped C points
    max_residual : largest such distance (m)
    """

    T: FloatArray
    rms_residual: float
    max_residual: float


def _check_spread(P: FloatArray, name: str) -> None:
    """Raise when the points ``(N, 3)`` coincide or lie on one line."""
    s = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    if s[0] < MIN_POINT_DISTANCE or s[1] <= COLLINEAR_TOL * s[0]:
        raise InvalidInput(
            f"{name} are collinear (or coincide): a rigid transform needs at least 3 non-collinear points",
            field=name,
        )


def fit_rigid(points_in_C: ArrayLike, points_measured: ArrayLike) -> RigidFit:
    """Kabsch / SVD least-squares fit of ``points_measured ~ T @ points_in_C``.

    points_in_C     : array, shape (N, 3)  the points in the trihedron frame C (its geometry), N >= 3
    points_measured : array, shape (N, 3)  the same points as touched, in the measuring frame
    returns: :class:`RigidFit` with ``T`` the pose of C in the measuring frame (e.g. ``T_R2p_C``)

    Minimizes ``sum_i |R a_i + t - b_i|^2`` over rotations R (det +1, a
    reflection is never returned, also for coplanar points) and translations t.
    """
    A = as_points(points_in_C, "points_in_C")
    B = as_points(points_measured, "points_measured")
    if A.ndim != 2:
        raise InvalidInput(f"Expected points_in_C with shape (N, 3), got {A.shape}", field="points_in_C")
    if B.shape != A.shape:
        raise InvalidInput(
            f"Expected points_measured with shape {A.shape} (like points_in_C), got {B.shape}",
            field="points_measured",
        )
    if A.shape[0] < 3:
        raise InvalidInput(
            f"Expected at least 3 points in points_in_C, got {A.shape[0]}", field="points_in_C", count=A.shape[0]
        )
    _check_spread(A, "points_in_C")
    _check_spread(B, "points_measured")
    ca = A.mean(axis=0)
    cb = B.mean(axis=0)
    H = (A - ca).T @ (B - cb)
    U, _, Vt = np.linalg.svd(H)
    # Flip the least significant axis when the unconstrained optimum is a reflection.
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d if d != 0.0 else 1.0]) @ U.T
    t = cb - R @ ca
    dist = np.linalg.norm(B - (A @ R.T + t), axis=1)
    return RigidFit(
        T=transform_from(R, t),
        rms_residual=float(np.sqrt(np.mean(dist**2))),
        max_residual=float(np.max(dist)),
    )


def fit_rigid_transform(points_in_C: ArrayLike, points_measured: ArrayLike) -> FloatArray:
    """The transform of :func:`fit_rigid` alone, shape (4, 4); use :func:`fit_rigid` for the residual."""
    return fit_rigid(points_in_C, points_measured).T


def mounting_error(T_0_R1: ArrayLike, T_0_R2: ArrayLike, T_R1_C: ArrayLike, T_R2p_C: ArrayLike) -> FloatArray:
    """Mounting error ``T_R2_R2'`` of robot R2 against the reference robot R1 (thesis eq. 3.7).

    T_0_R1  : array, shape (..., 4, 4)  CAD base pose of the reference robot R1 (taken as exact)
    T_0_R2  : array, shape (..., 4, 4)  CAD base pose of robot R2 (as it would be, mounted perfectly)
    T_R1_C  : array, shape (..., 4, 4)  trihedron pose in R1's base frame, ``T_R1_F @ T_F_C``
    T_R2p_C : array, shape (..., 4, 4)  trihedron pose as measured by R2 in its real frame R2'
    returns : array, shape (..., 4, 4)  ``inv(T_0_R2) @ T_0_R1 @ T_R1_C @ inv(T_R2p_C)``

    All base poses are z-up robot frames (:func:`base_from_mount`). Thesis 3.3.6
    expects rotational errors below about one degree; nothing here assumes so.
    """
    A = as_transform(T_0_R1, "T_0_R1")
    B = as_transform(T_0_R2, "T_0_R2")
    C1 = as_transform(T_R1_C, "T_R1_C")
    C2 = as_transform(T_R2p_C, "T_R2p_C")
    return invert_transform(B) @ A @ C1 @ invert_transform(C2)  # thesis eq. 3.7


def corrected_base(T_0_R2: ArrayLike, T_R2_R2p: ArrayLike) -> FloatArray:
    """Real base pose ``T_0_R2' = T_0_R2 @ T_R2_R2'`` of a calibrated robot (thesis eq. 3.6).

    T_0_R2   : array, shape (..., 4, 4)  CAD base pose of the robot
    T_R2_R2p : array, shape (..., 4, 4)  its mounting error (:func:`mounting_error`)
    returns  : array, shape (..., 4, 4)  the base pose the planning environment uses as ``T_0_R``
                                         for the robot (:func:`robot_from_basis` and friends)
    """
    B = as_transform(T_0_R2, "T_0_R2")
    E = as_transform(T_R2_R2p, "T_R2_R2p")
    return B @ E


# --------------------------------------------------------------------------- eccentricity (thesis 3.3.6)


@dataclass(frozen=True)
class Eccentricity:
    """Tilt of the instrument against the flange z axis (thesis 3.3.6, fig. 3.18).

    dx, dy       : lateral deviation (m) of the tip from the z_F axis, in flange coordinates
    length       : distance (m) from the flange origin to the tip, the thesis' ``l``
    rms_residual : RMS distance (m) between the measured tips and the fitted model (0 when not fitted)
    """

    dx: float
    dy: float
    length: float
    rms_residual: float = 0.0

    def __post_init__(self) -> None:
        for name in ("dx", "dy", "length", "rms_residual"):
            if not np.isfinite(getattr(self, name)):
                raise InvalidInput(f"Eccentricity.{name} is not finite", field=name)
        if self.length <= np.hypot(self.dx, self.dy):
            raise InvalidInput(
                f"Eccentricity.length ({self.length:.6g} m) must exceed the lateral deviation "
                f"hypot(dx, dy) = {np.hypot(self.dx, self.dy):.6g} m: the tip must lie in front of the flange",
                field="length",
            )

    @property
    def tip_in_flange(self) -> FloatArray:
        """The tip ``e = (dx, dy, ez)``, shape (3,), in flange coordinates (``ez > 0``)."""
        ez = np.sqrt(self.length**2 - self.dx**2 - self.dy**2)
        return np.array([self.dx, self.dy, ez])

    @property
    def tilt(self) -> float:
        """Angle (rad) between the instrument axis and z_F."""
        return float(np.arctan2(np.hypot(self.dx, self.dy), self.tip_in_flange[2]))


def roll_sweep_poses(T_0_F_start: ArrayLike, angles: ArrayLike) -> FloatArray:
    """Flange poses of a roll sweep: ``T_0_F_start @ Rz(angle)`` for each angle.

    T_0_F_start : array, shape (4, 4)  flange pose at roll 0 (z_F normal to the plane in the thesis' setup)
    angles      : array, shape (K,)    roll angles about z_F, rad
    returns     : array, shape (K, 4, 4)
    """
    T0 = as_transform(T_0_F_start, "T_0_F_start")
    a = np.asarray(angles, dtype=np.float64)
    if a.ndim != 1 or not np.all(np.isfinite(a)):
        raise InvalidInput(f"Expected angles with shape (K,) and finite values, got {a.shape}", field="angles")
    Rz = np.zeros((*a.shape, 4, 4))
    Rz[..., :3, :3] = rot_z(a)
    Rz[..., 3, 3] = 1.0
    return T0 @ Rz


def roll_angles(T_0_F: ArrayLike) -> FloatArray:
    """Roll of each flange pose about z_F relative to the first, in ``[0, 2 pi)``.

    T_0_F : array, shape (K, 4, 4);  returns shape (K,). Meaningful for a sweep
    that only turns about z_F; other rotations are ignored (projected away).
    """
    T = as_transform(T_0_F, "T_0_F")
    M = np.swapaxes(T[0, :3, :3], -1, -2) @ T[..., :3, :3]
    a = np.mod(np.arctan2(M[..., 1, 0], M[..., 0, 0]), 2.0 * np.pi)
    # mod maps a rounding-level negative angle onto 2 pi itself
    return np.where(a >= 2.0 * np.pi, 0.0, a)


def _sweep_span(angles: FloatArray) -> float:
    """Angular coverage of a set of angles on the circle: 2 pi minus the largest gap."""
    a = np.sort(np.mod(angles, 2.0 * np.pi))
    gaps = np.diff(np.concatenate([a, a[:1] + 2.0 * np.pi]))
    return float(2.0 * np.pi - np.max(gaps))


def _check_sweep(T: FloatArray, count: int, min_span: float, points_name: str) -> None:
    if T.ndim != 3:
        raise InvalidInput(f"Expected T_0_F with shape (K, 4, 4), got {T.shape}", field="T_0_F")
    if count != T.shape[0]:
        raise InvalidInput(
            f"Expected {T.shape[0]} {points_name} (one per pose in T_0_F), got {count}", field=points_name
        )
    if T.shape[0] < 3:
        raise InvalidInput(
            f"An eccentricity sweep needs at least 3 flange poses, got {T.shape[0]}", field="T_0_F", count=T.shape[0]
        )
    span = _sweep_span(roll_angles(T))
    if span < min_span:
        raise InvalidInput(
            f"The sweep in T_0_F covers {np.degrees(span):.1f} deg of flange roll; "
            f"at least {np.degrees(min_span):.1f} deg are needed",
            field="T_0_F",
            span=span,
            min_span=min_span,
        )


def _eccentricity_from_tip(e: FloatArray, rms: float) -> Eccentricity:
    if e[2] <= 0.0:
        raise InvalidInput(
            f"The fitted tip lies behind the flange (ez = {e[2]:.6g} m): check the sweep and the tip points",
            field="tip_points",
            tip=e,
        )
    return Eccentricity(dx=float(e[0]), dy=float(e[1]), length=float(np.linalg.norm(e)), rms_residual=rms)


def eccentricity_from_sweep(
    T_0_F: ArrayLike, tip_points: ArrayLike, *, min_span: float = MIN_SWEEP_SPAN
) -> Eccentricity:
    """Exact least-squares eccentricity from a roll sweep with 3-D tip measurements (thesis 3.3.6).

    T_0_F      : array, shape (K, 4, 4)  flange poses of the sweep (from the robot's FK), K >= 3
    tip_points : array, shape (K, 3)     measured tip positions in frame 0, metres
    min_span   : smallest accepted coverage of the roll about z_F, rad (default 90 deg)

    Model ``p_k = R_k e + t_k``. Since every ``R_k`` is orthonormal the normal
    equations are ``K e = sum_k R_k^T (p_k - t_k)``: ``e`` is the mean of the tips
    in flange coordinates. A single pose would determine ``e`` already; the
    sweep is required because over a full, evenly spaced turn a constant bias of
    the measuring device normal to z_F averages out of (dx, dy) instead of being
    read as eccentricity (and a wide roll keeps most of it out), and because the
    residual then shows whether the instrument is bent or slipping.
    """
    T = as_transform(T_0_F, "T_0_F")
    p = as_points(tip_points, "tip_points")
    if p.ndim != 2:
        raise InvalidInput(f"Expected tip_points with shape (K, 3), got {p.shape}", field="tip_points")
    _check_sweep(T, p.shape[0], min_span, "tip_points")
    R = T[:, :3, :3]
    t = T[:, :3, 3]
    e = np.einsum("kji,kj->i", R, p - t) / T.shape[0]
    residual = np.einsum("kij,j->ki", R, e) + t - p
    rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
    return _eccentricity_from_tip(e, rms)


def eccentricity_from_plane_sweep(
    T_0_F: ArrayLike,
    points_in_plane: ArrayLike,
    T_0_S: ArrayLike,
    *,
    fit_plane_origin: bool = False,
    min_span: float = MIN_SWEEP_SPAN,
) -> Eccentricity:
    """Eccentricity from tip marks on a plane during a roll sweep (thesis 3.3.6).

    T_0_F           : array, shape (K, 4, 4)  flange poses of the sweep, K >= 3
    points_in_plane : array, shape (K, 2)     the tip's mark for each pose, (x, y) in the plane frame S, metres
    T_0_S           : array, shape (4, 4)     the plane frame S: its xy plane is the surface the tip touches
    fit_plane_origin: when True the marks are taken relative to an unknown in-plane origin (a sheet laid
                      anywhere on the surface); that 2-D offset is estimated with e and discarded
    min_span        : smallest accepted coverage of the roll about z_F, rad (default 90 deg)

    The tip touches the surface, so each mark is the 3-D point ``(x, y, 0)`` in
    S and the unknowns stay linear: ``R_Sk e - [c, 0] = [m_k, 0] - t_Sk`` with
    ``c`` the sheet offset when fitted. The normal row is what fixes ``ez``
    (so ``length``): an error in the height of S goes straight into it. With
    ``fit_plane_origin`` the in-plane part of ``e`` is read from how the marks
    turn with the roll, which is why the sweep must cover a wide angle.
    """
    T = as_transform(T_0_F, "T_0_F")
    S = as_transform(T_0_S, "T_0_S")
    if S.shape != (4, 4):
        raise InvalidInput(f"Expected T_0_S with shape (4, 4), got {S.shape}", field="T_0_S")
    m = np.asarray(points_in_plane, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != 2:
        raise InvalidInput(f"Expected points_in_plane with shape (K, 2), got {m.shape}", field="points_in_plane")
    if not np.all(np.isfinite(m)):
        raise InvalidInput("points_in_plane contains NaN or infinite values", field="points_in_plane")
    _check_sweep(T, m.shape[0], min_span, "points_in_plane")
    K = T.shape[0]
    T_S_F = invert_transform(S) @ T
    R = T_S_F[:, :3, :3]
    t = T_S_F[:, :3, 3]
    m3 = np.concatenate([m, np.zeros((K, 1))], axis=1)
    n_unknowns = 5 if fit_plane_origin else 3
    A = np.zeros((K, 3, n_unknowns))
    A[:, :, :3] = R
    if fit_plane_origin:
        A[:, 0, 3] = -1.0
        A[:, 1, 4] = -1.0
    b = m3 - t
    x, *_ = np.linalg.lstsq(A.reshape(3 * K, n_unknowns), b.reshape(3 * K), rcond=None)
    residual = (A @ x - b).reshape(K, 3)
    rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
    return _eccentricity_from_tip(np.asarray(x[:3], dtype=np.float64), rms)


def eccentricity_correction(ecc: Eccentricity) -> FloatArray:
    """Rotation ``R_corr`` about the flange origin taking z_F onto the real instrument axis.

    returns: array, shape (4, 4)  pure rotation with ``R_corr @ [0, 0, 1] = e / |e|``, the minimal
             one (axis ``z_F x e`` in the flange xy plane, angle = the tilt). This is the pose of
             the real instrument axis frame in F; the flange is compensated by its inverse
             (:func:`compensate_flange_pose`).

    The thesis' small-angle form, with its axis slip corrected (see the module
    docstring), is ``Ry(asin(dx/l)) @ Rx(-asin(dy/l))``; it agrees with this
    to first order in the tilt.
    """
    e = ecc.tip_in_flange
    u = e / np.linalg.norm(e)
    lateral = float(np.hypot(u[0], u[1]))
    R = np.eye(4)
    if lateral > 0.0:
        angle = np.arctan2(lateral, u[2])
        R[:3, :3] = matrix_from_axis_angle(np.array([-u[1], u[0], 0.0]), angle)
    return R


def compensate_flange_pose(T_0_F_ideal: ArrayLike, ecc: Eccentricity) -> FloatArray:
    """Flange pose that puts the real, eccentric instrument where the ideal one should be (thesis 3.3.6).

    T_0_F_ideal : array, shape (..., 4, 4)  flange pose for a perfectly straight instrument along z_F
                  (the output of the inverse trocar kinematics)
    returns     : array, shape (..., 4, 4)  ``T_0_F_ideal @ inv(R_corr)``, the input to the robot's IK

    With it the real tip ``T_0_F @ e`` lands at ``T_0_F_ideal @ [0, 0, length]``
    and the real axis (flange origin to tip) lies on the ideal z_F axis.
    """
    T = as_transform(T_0_F_ideal, "T_0_F_ideal")
    R = eccentricity_correction(ecc)
    return T @ R.T
