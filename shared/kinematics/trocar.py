"""Trocar (port) kinematics of a minimally invasive instrument (thesis 3.3.1-3.3.4).

The surgeon commands the pose of a *virtual* instrument ``T_0_V`` (thesis fig. 3.10);
the shaft of the real instrument must pass through a fixed port P in the patient's
body wall. This module maps ``(T_0_V, P)`` onto the pose of the robot flange ``T_0_F``
and the three joints of the instrument (shaft roll, wrist, finger yaw), and back.
The robot's own inverse kinematics (``T_R_F`` to joint angles) is not done here.

Instrument model
----------------
Frames and lengths (mechanical axes of thesis 3.3.1: ``x_M`` along the shaft, ``z_M``
the wrist axis, ``y_M`` the finger axis):

* F: the robot flange. The shaft leaves it along ``z_F`` (``x_M = z_F``); the
  instrument's roll wheel turns the shaft about ``z_F``.
* L: the wrist joint ("inflexion point"), at distance ``l`` (``shaft_length``) from F
  along the shaft. The frame at L has ``x`` along the shaft, ``y = y_F`` at zero roll
  and ``z`` along the wrist axis (``= -x_F`` at zero roll).
* W: the distal wrist link, turned about ``z_L`` by the wrist angle; its origin is the
  finger pivot V, at distance ``w`` (``wrist_length``) from L along ``x_W``.
* V: the virtual instrument frame at the finger pivot: ``x_V`` towards the closed end
  effector, ``y_V`` the finger (yaw) axis ``y_M``, ``z_V`` parallel to the wrist axis.
  All virtual rotations intersect at V.

Forward kinematics (:func:`instrument_pose_from_joints`)::

    T_0_L = T_0_F @ Rz(roll) @ Tz(l) @ Ry(-pi/2)
    T_0_W = T_0_L @ Rz(wrist) @ Tx(w)
    T_0_V = T_0_W @ Ry(yaw)

with the instrument joints ``roll = gamma'_M`` (roll wheel), ``wrist = beta_M`` and
``yaw = alpha_M`` (mean of the two fingers). The gripper's two fingers sit at
``yaw + jaw/2`` and ``yaw - jaw/2`` (:func:`finger_angles_from_yaw_jaw`), ``jaw >= 0``
being the opening.

Inverse (thesis 3.3.4), :func:`trocar_from_virtual`:

1. Initial shaft frame I at V with ``x_I`` along ``P -> V`` (``d = |V - P|``): Z-Y-X Euler
   angles ``theta = atan2(dy, dx)``, ``-phi`` with ``phi = atan2(dz, dxy)``, no rotation
   about ``x''``, so ``y_I`` is parallel to the xy0-plane. When ``dxy = 0`` (V straight
   above or below P) ``theta`` is whatever ``atan2`` gives; any roll of I about
   ``x_I`` is a valid reference, because it changes only ``gamma_V`` and not
   ``alpha_V`` or ``beta_V`` (``Rx(psi)^T Rx(g) Rz(b) Ry(a) = Rx(g - psi) Rz(b) Ry(a)``),
   and neither the flange pose nor the instrument joints depend on ``gamma_V`` here.
2. ``R_IV = R_0I^T R_0V`` and its Y-Z-X fixed angles ``(alpha_V, beta_V, gamma_V)``
   (:func:`~shared.kinematics.transforms.fixed_yzx_from_matrix`,
   ``R_IV = Rx(gamma_V) Rz(beta_V) Ry(alpha_V)``).
3. ``alpha_M = alpha_V``. ``beta_M`` from the triangle P, L, V (thesis fig. 3.14): the
   angle at V between the sides ``d`` (to P) and ``w`` (to L) is ``beta4 = |beta_V|``;
   the law of tangents gives the angle at L,
   ``gamma4 = atan((d - w)/(d + w) cot(beta4/2)) + 90 deg - beta4/2``, and the wrist
   bends by its exterior angle, ``beta_M = sign(beta_V) (180 deg - gamma4)``. It is
   computed as ``atan2((d - w) cos(beta4/2), (d + w) sin(beta4/2))``, which equals the
   ``atan`` form for ``d > w`` and stays regular at ``beta4 = 0`` (straight wrist),
   where the cotangent is infinite.
4. Wrist point ``L = V - w x_W`` with ``x_W`` the x axis of ``R_0V Ry(-alpha_M)``.
5. Flange orientation: ``z_F = (L - P)/|L - P|``; Z-Y-Z Euler angles
   ``alpha_F = atan2(z_y, z_x)``, ``beta_F = atan2(hypot(z_x, z_y), z_z)``; the reference
   ``y_F0 = Rz(alpha_F) Ry(beta_F) y`` is parallel to the xy0-plane (thesis: "the
   yF-axis is initially parallel to the xy0-plane"). The total shaft roll ``gamma_M``
   is the signed angle about ``z_F`` from ``y_F0`` to ``y_S = z_W x x_S`` (``x_S = z_F``
   the shaft, ``z_W`` the wrist axis). It is split as ``gamma_M = gamma'_M + gamma_F``
   with ``gamma_F = flange_roll_share * gamma_M`` done by the robot's last axis
   (thesis: "optionally perform a part (or even the complete) instrument rotation by
   means of the last axis of the robot") and ``gamma'_M`` by the roll wheel.
   ``R_0F = Rz(alpha_F) Ry(beta_F) Rz(gamma_F)``.
6. Flange position ``F = L - l z_F``.

Choices
-------
* ``gamma_M`` as a direct signed angle. The thesis intersects the normals of the planes
  (V+, L, P) and (V, L, P) and takes the quadrant from ``gamma_V``. Both planes contain
  the shaft, so the angle between them is the rotation about the shaft that carries the
  in-plane direction perpendicular to the shaft of one (``y_F0``) onto that of the other
  (``y_S``). ``atan2(((y_F0 x y_S) . z_F), y_F0 . y_S)`` gives this angle with its sign
  in one step and keeps full precision near 0 and 180 deg, where ``acos`` of a scalar
  product does not. It also stays defined for a straight wrist (``beta_M = 0``), where
  the plane (V, L, P) degenerates to a line and its normal ``PV x PL`` vanishes; ``y_S``
  comes from the wrist axis, which is always defined.
* ``beta_V`` lies in ``[-pi/2, pi/2]`` (the principal Y-Z-X branch), i.e. the wrist link
  never points back towards the port more than perpendicular to ``PV``. Since
  ``|beta_V| < |beta_M|`` this covers every pose with ``|beta_M| <= pi/2``, so every pose
  within the default wrist limits. At ``|beta_V| = pi/2`` the Y-Z-X angles are not unique
  (``gamma_V`` is set to 0); the solution is still exact, one of a family in which the
  wrist plane swings about ``PV``.
* Singularity of the flange angles: when ``z_F`` is (anti)parallel to ``z_0``,
  ``alpha_F`` is undefined and set to 0 (threshold ``hypot(z_x, z_y) <= 1e-12``). The
  flange pose stays exact, but near this direction ``alpha_F`` turns fast and the split
  of the roll between the robot and the roll wheel jumps with it (the total ``gamma_M``
  absorbs the jump); only ``flange_roll_share = 1`` leaves the roll wheel still. With
  the thesis' basis frame (Coin orientation, y up) this is a horizontal shaft.
* ``gamma_M`` comes out in ``(-pi, pi]``. Give ``roll_hint`` (the previous ``gamma_M``)
  to get the ``2 pi`` equivalent nearest to it instead, so a servo loop does not see a
  jump of ``2 pi`` when the shaft roll passes 180 deg; the roll wheel's range
  (``roll_limits``, nominally about +-260 deg on EndoWrist instruments) allows it.
* The batch kernel works on the frames' components and takes the cosines and sines
  of ``theta``, ``phi``, ``alpha_F`` and ``beta_F`` from the vectors they are defined
  by (``cos theta = dx / dxy`` ...) instead of building Euler matrices and multiplying
  them; it agrees with the matrix form to rounding (about 1e-15) and runs in blocks
  of ``_SOLVE_BLOCK`` poses so that its temporaries stay in cache.
* Validity: ``d`` must exceed ``w`` by more than 1 nm, otherwise the wrist would have
  to pass through the port; the insertion depth ``|P L|`` must lie in
  ``[min_insertion, l)`` (the port lies on the shaft between the flange and the wrist);
  instrument joints must lie within the geometry's limits (1e-9 rad slack for
  round-off). The single-pose form raises; the batch form returns status codes.
* Stylus mapping (:func:`virtual_from_stylus`): ``T_0_V = T_0_P @ T_P_Y @ Ry(-pi/2)``.
  The stylus points along ``z_Y``; ``Ry(-90 deg)`` turns ``x_V`` onto it, as the thesis
  text says ("rotate the stylus matrix by -90 degrees"). The starting-point offset of
  the instrument is a translation in the basis frame 0, applied after an optional motion
  scale about a centre point (also in frame 0).

Thesis slips corrected here
---------------------------
* ``I_V T = 0_V T . 0_I T^-1`` (thesis 3.3.4) is the rotation from I to V expressed in
  frame 0 (``R_0V R_0I^T``). Fixed angles "refer to the initial system", so they must be
  taken from the rotation relative to I, ``R_0I^T R_0V``.
* The printed Y-Z-X matrix labels the x angle alpha and the y angle gamma, while the text
  uses alpha for the finger yaw about y and gamma for the shaft roll about x; the text's
  names are used (see :mod:`shared.kinematics.transforms`).
* The text says ``z_I`` is preset parallel to the xz0-plane; the construction (no
  rotation about ``x''``) makes ``y_I`` parallel to the xy0-plane, as the text says a
  paragraph later. The construction is followed.
* "the rotation about the mechanical yM-axis (betaM)": ``beta_M`` is about the wrist
  axis ``z_M``.
* The matrix for L steps back along z (translation ``(0, 0, -w)``) while the text steps
  back along the wrist's x axis ("the x-axis of the resulting system points against the
  direction of the wrist"); x is right.
* The flange matrix ``0_F T`` has ``L_x`` in all three rows of its translation; it is
  ``(L_x, L_y, L_z) - l z_F``.
* In the printed stylus product the -90 deg matrix stands on the left, where ``0_P T``
  belongs; a rotation there would turn the whole PHANToM workspace instead of the
  stylus about its own tip. It is applied on the stylus side. The offset ``Y_V T`` is
  right-multiplied in the thesis, which for a pure translation means a vector in the
  stylus frame: the instrument would swing around the stylus with every rotation of
  the hand. An offset that sets a starting point belongs in the basis frame.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.errors import ConfigError, InvalidInput, InvalidPose, JointLimitViolation, Unreachable
from shared.kinematics.transforms import (
    ORTHONORMAL_TOL,
    FloatArray,
    as_points,
    as_real,
    as_transform,
    rot_y,
    rot_z,
    transform_from,
    wrap_angle,
)

__all__ = [
    "INSTRUMENT_JOINTS",
    "InstrumentGeometry",
    "TrocarSolution",
    "TrocarStatus",
    "finger_angles_from_yaw_jaw",
    "instrument_pose_from_joints",
    "tip_point_from_pose",
    "trocar_from_virtual",
    "trocar_from_virtual_batch",
    "virtual_from_stylus",
    "wrist_angle_from_triangle",
    "wrist_point_from_flange",
    "yaw_jaw_from_finger_angles",
]

#: Instrument joints in drive order; the index is reported with limit violations.
INSTRUMENT_JOINTS: tuple[str, ...] = ("roll", "wrist", "yaw", "jaw")

#: V must be farther than ``w`` plus this from the port (m), so that ``|P L| > 0``.
_MIN_CLEARANCE = 1e-9
#: Slack on joint limits (rad) so that a joint exactly at its limit survives round-off.
_LIMIT_TOL = 1e-9
#: Poses per call of the kernel in :func:`trocar_from_virtual_batch`.
_SOLVE_BLOCK = 8192
#: Below this ``hypot(z_x, z_y)`` of ``z_F``, ``alpha_F`` is undefined and set to 0.
_ZYZ_SINGULAR = 1e-12


# --------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class InstrumentGeometry:
    """Lengths and joint limits of one instrument (thesis 3.3.1, fig. 3.14).

    shaft_length      : l, flange F to the wrist joint L along ``z_F``, m
    wrist_length      : w, wrist joint L to the finger pivot V, m
    jaw_length        : finger length beyond V, for the tip point, m
    roll_limits       : roll wheel ``gamma'_M``, rad (EndoWrist nominal about +-260 deg)
    wrist_limits      : wrist ``beta_M``, rad
    yaw_limits        : mean finger yaw ``alpha_M``, rad
    jaw_limits        : gripper opening (angle between the fingers), rad, ``>= 0``
    min_insertion     : least depth ``|P L|`` of the wrist joint below the port, m
    flange_roll_share : part of the shaft roll done by the robot's last axis, in [0, 1]
    """

    shaft_length: float
    wrist_length: float
    jaw_length: float = 0.01
    roll_limits: tuple[float, float] = (-4.5, 4.5)
    wrist_limits: tuple[float, float] = (-1.57, 1.57)
    yaw_limits: tuple[float, float] = (-1.57, 1.57)
    jaw_limits: tuple[float, float] = (0.0, 1.4)
    min_insertion: float = 0.0
    flange_roll_share: float = 0.0

    def __post_init__(self) -> None:
        for name in ("shaft_length", "wrist_length", "jaw_length", "min_insertion", "flange_roll_share"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ConfigError(f"{name} must be a number, got {value!r}", field=name, value=value)
            if not math.isfinite(float(value)):
                raise ConfigError(f"{name} must be finite, got {value!r}", field=name, value=value)
            object.__setattr__(self, name, float(value))
        for name in ("shaft_length", "wrist_length"):
            if getattr(self, name) <= 0.0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)!r} m", field=name)
        if self.jaw_length < 0.0:
            raise ConfigError(f"jaw_length must not be negative, got {self.jaw_length!r} m", field="jaw_length")
        if not 0.0 <= self.min_insertion < self.shaft_length:
            raise ConfigError(
                f"min_insertion must lie in [0, shaft_length = {self.shaft_length}) m, got {self.min_insertion!r}",
                field="min_insertion",
                value=self.min_insertion,
            )
        if not 0.0 <= self.flange_roll_share <= 1.0:
            raise ConfigError(
                f"flange_roll_share must lie in [0, 1], got {self.flange_roll_share!r}",
                field="flange_roll_share",
                value=self.flange_roll_share,
            )
        for name in ("roll_limits", "wrist_limits", "yaw_limits", "jaw_limits"):
            object.__setattr__(self, name, _limit_pair(getattr(self, name), name))
        if self.jaw_limits[0] < 0.0:
            raise ConfigError(
                f"jaw_limits must not go below 0 (the closed gripper), got {self.jaw_limits}",
                field="jaw_limits",
                value=self.jaw_limits,
            )

    def limits(self, joint: str) -> tuple[float, float]:
        """Limits ``(lo, hi)`` of an instrument joint named in :data:`INSTRUMENT_JOINTS`."""
        if joint not in INSTRUMENT_JOINTS:
            raise InvalidInput(
                f"Unknown instrument joint {joint!r}; expected one of {INSTRUMENT_JOINTS}", field="joint"
            )
        pair: tuple[float, float] = getattr(self, f"{joint}_limits")
        return pair


def _limit_pair(value: object, name: str) -> tuple[float, float]:
    if not isinstance(value, (tuple, list)) or len(value) != 2:
        raise ConfigError(f"{name} must be a pair (lo, hi) of numbers, got {value!r}", field=name)
    try:
        lo, hi = float(value[0]), float(value[1])
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a pair (lo, hi) of numbers, got {value!r}", field=name) from exc
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ConfigError(f"{name} must be finite, got {value!r}", field=name, value=value)
    if lo > hi:
        raise ConfigError(f"{name} must be ordered (lo <= hi), got ({lo}, {hi})", field=name, value=(lo, hi))
    return (lo, hi)


# --------------------------------------------------------------------------- results


class TrocarStatus(IntEnum):
    """Per-pose outcome of :func:`trocar_from_virtual_batch`."""

    OK = 0
    INVALID = 1  # T_0_V not a finite rigid transform, or a non-finite port, jaw or roll_hint
    TOO_CLOSE_TO_PORT = 2  # |V - P| <= w: the wrist would have to pass the port
    INSERTION = 3  # |P L| outside [min_insertion, shaft_length)
    INSTRUMENT_LIMIT = 4  # roll, wrist, yaw or jaw outside its limits


@dataclass(frozen=True)
class TrocarSolution:
    """Flange pose and instrument joints for virtual instrument poses, batch shape ``(...)``.

    T_0_F       : (..., 4, 4) flange pose in frame 0
    T_0_I       : (..., 4, 4) initial shaft frame I (origin V, ``x_I`` along P -> V)
    alpha_v, beta_v, gamma_v : (...) Y-Z-X fixed angles of ``R_IV``, rad
    roll        : (...) roll wheel ``gamma'_M``, rad
    wrist       : (...) wrist ``beta_M``, rad
    yaw         : (...) mean finger yaw ``alpha_M``, rad
    gamma_m     : (...) total shaft roll ``gamma'_M + gamma_F``, rad
    gamma_f     : (...) part of the shaft roll done by the flange, rad
    wrist_point : (..., 3) wrist joint L in frame 0, m
    insertion   : (...) depth ``|P L|`` of the wrist joint below the port, m
    valid       : (...) True where ``status == OK``
    status      : (...) :class:`TrocarStatus` codes
    jaw         : (...) gripper opening, rad
    fingers     : (..., 2) finger angles ``yaw + jaw/2``, ``yaw - jaw/2``, rad

    In the batch form, rows with status INVALID or TOO_CLOSE_TO_PORT hold NaN; rows
    with INSERTION or INSTRUMENT_LIMIT hold the (unreachable) solution, which shows by
    how much the pose misses.
    """

    T_0_F: FloatArray
    T_0_I: FloatArray
    alpha_v: FloatArray
    beta_v: FloatArray
    gamma_v: FloatArray
    roll: FloatArray
    wrist: FloatArray
    yaw: FloatArray
    gamma_m: FloatArray
    gamma_f: FloatArray
    wrist_point: FloatArray
    insertion: FloatArray
    valid: NDArray[np.bool_]
    status: NDArray[np.int8]
    jaw: FloatArray
    fingers: FloatArray


# --------------------------------------------------------------------------- forward


def _finite_angles(value: ArrayLike, name: str) -> FloatArray:
    a = as_real(value, name, "(...)")
    if not np.all(np.isfinite(a)):
        raise InvalidInput(f"{name} contains NaN or infinite values", field=name)
    return a


def instrument_pose_from_joints(
    T_0_F: ArrayLike, roll: ArrayLike, wrist: ArrayLike, yaw: ArrayLike, geometry: InstrumentGeometry
) -> FloatArray:
    """Virtual instrument pose from the flange pose and instrument joints (module docstring).

    T_0_F            : (..., 4, 4) flange pose in frame 0
    roll, wrist, yaw : (...) instrument joints ``gamma'_M``, ``beta_M``, ``alpha_M``, rad
    returns          : (..., 4, 4) ``T_0_V``, broadcast over all inputs

    Joint limits are not checked here.
    """
    T = as_transform(T_0_F, "T_0_F")
    r = _finite_angles(roll, "roll")
    b = _finite_angles(wrist, "wrist")
    a = _finite_angles(yaw, "yaw")
    # T_0_L = T_0_F Rz(roll) Tz(l) Ry(-pi/2): Tz(l) commutes with Rz(roll).
    R_0L = T[..., :3, :3] @ rot_z(r) @ rot_y(-0.5 * np.pi)
    L = T[..., :3, 3] + geometry.shaft_length * T[..., :3, 2]
    R_0W = R_0L @ rot_z(b)
    V = L + geometry.wrist_length * R_0W[..., :, 0]
    return transform_from(R_0W @ rot_y(a), V)


def wrist_point_from_flange(T_0_F: ArrayLike, geometry: InstrumentGeometry) -> FloatArray:
    """Wrist joint L ``(..., 3)`` from the flange pose ``(..., 4, 4)``: ``F + l z_F``.

    The shaft roll turns the shaft about its own axis, so L does not depend on it.
    """
    T = as_transform(T_0_F, "T_0_F")
    out: FloatArray = T[..., :3, 3] + geometry.shaft_length * T[..., :3, 2]
    return out


def tip_point_from_pose(T_0_V: ArrayLike, geometry: InstrumentGeometry) -> FloatArray:
    """Tip of the closed end effector ``(..., 3)``: ``V + jaw_length x_V``."""
    T = as_transform(T_0_V, "T_0_V")
    out: FloatArray = T[..., :3, 3] + geometry.jaw_length * T[..., :3, 0]
    return out


def finger_angles_from_yaw_jaw(
    yaw: ArrayLike, jaw: ArrayLike, geometry: InstrumentGeometry | None = None
) -> tuple[FloatArray, FloatArray]:
    """Finger angles ``(yaw + jaw/2, yaw - jaw/2)`` about ``y_M``, rad, broadcast ``(...)``.

    With ``geometry``, ``yaw`` and ``jaw`` are checked against its limits.
    """
    a = _finite_angles(yaw, "yaw")
    j = _finite_angles(jaw, "jaw")
    if geometry is not None:
        _check_limits(a, "yaw", geometry)
        _check_limits(j, "jaw", geometry)
    return a + 0.5 * j, a - 0.5 * j


def yaw_jaw_from_finger_angles(
    finger_1: ArrayLike, finger_2: ArrayLike, geometry: InstrumentGeometry | None = None
) -> tuple[FloatArray, FloatArray]:
    """Mean yaw ``(f1 + f2)/2`` and opening ``f1 - f2`` of the two fingers, rad.

    Finger 1 is the one on the positive side of the mean about ``y_M``, so an open
    gripper has ``jaw > 0``. With ``geometry``, both are checked against its limits
    (a negative ``jaw``, fingers crossed over, then fails).
    """
    f1 = _finite_angles(finger_1, "finger_1")
    f2 = _finite_angles(finger_2, "finger_2")
    yaw = 0.5 * (f1 + f2)
    jaw = f1 - f2
    if geometry is not None:
        _check_limits(yaw, "yaw", geometry)
        _check_limits(jaw, "jaw", geometry)
    return yaw, jaw


def _check_limits(value: FloatArray, joint: str, geometry: InstrumentGeometry, field: str | None = None) -> None:
    lo, hi = geometry.limits(joint)
    bad = (value < lo - _LIMIT_TOL) | (value > hi + _LIMIT_TOL)
    if np.any(bad):
        worst = float(np.asarray(value)[bad].flat[0])
        raise JointLimitViolation(
            f"Instrument joint '{joint}' (index {INSTRUMENT_JOINTS.index(joint)}) = {worst:.6g} rad "
            f"is outside its limits [{lo:g}, {hi:g}]",
            field=field or joint,
            joint=joint,
            index=INSTRUMENT_JOINTS.index(joint),
            value=worst,
            limits=(lo, hi),
        )


# --------------------------------------------------------------------------- inverse


def wrist_angle_from_triangle(beta_v: ArrayLike, d: ArrayLike, w: ArrayLike) -> FloatArray:
    """Mechanical wrist angle ``beta_M`` from the triangle P, L, V (thesis 3.3.4, fig. 3.14).

    beta_v : (...) virtual wrist angle, the signed angle at V between ``V -> P`` and
             ``V -> L`` (``|beta_v| <= pi/2``), rad
    d      : (...) ``|V - P|``, m, ``> w``
    w      : (...) wrist length ``|V - L|``, m

    Law of tangents, ``gamma4 = atan((d - w)/(d + w) cot(beta4/2)) + 90 deg - beta4/2``,
    written with atan2 so that ``beta4 = 0`` gives ``gamma4 = 180 deg``;
    ``beta_M = sign(beta_v) (180 deg - gamma4)``.
    """
    bv = np.asarray(beta_v, dtype=np.float64)
    d_ = np.asarray(d, dtype=np.float64)
    w_ = np.asarray(w, dtype=np.float64)
    half = 0.5 * np.abs(bv)
    # thesis 3.3.4, law of tangents in the triangle P, L, V
    gamma4 = np.arctan2((d_ - w_) * np.cos(half), (d_ + w_) * np.sin(half)) + 0.5 * np.pi - half
    exterior = np.pi - gamma4
    out: FloatArray = np.where(bv < 0.0, -exterior, exterior)
    return out


def _rigid_rows(T: FloatArray, tol: float = ORTHONORMAL_TOL) -> NDArray[np.bool_]:
    """Per-matrix check that ``T`` (..., 4, 4) is a finite rigid transform.

    The same test as :func:`~shared.kinematics.transforms.as_transform`, written with
    column dot products on the 16 entries as contiguous component arrays: a batched
    ``R^T R`` and ``det`` cost several times more on tens of thousands of 3x3 matrices.
    """
    finite = np.all(np.isfinite(T), axis=(-2, -1))
    Ts = np.where(finite[..., None, None], T, np.eye(4)) if not np.all(finite) else T
    C = _components(Ts)  # (16, ...): entry (r, c) at 4 r + c
    last = np.maximum(np.maximum(np.abs(C[12]), np.abs(C[13])), np.maximum(np.abs(C[14]), np.abs(C[15] - 1.0)))
    c0, c1, c2 = (C[0], C[4], C[8]), (C[1], C[5], C[9]), (C[2], C[6], C[10])
    err = np.abs(_dot3(c0, c0) - 1.0)
    for e in (_dot3(c1, c1) - 1.0, _dot3(c2, c2) - 1.0, _dot3(c0, c1), _dot3(c0, c2), _dot3(c1, c2)):
        np.maximum(err, np.abs(e), out=err)
    det = _dot3(c0, _cross3(c1, c2)) > 0.0
    ok: NDArray[np.bool_] = finite & (last <= tol) & (err <= tol) & det
    return ok


#: Rows per block when moving between ``(N, 16)`` and ``(16, N)``: a plain transposed copy of a large
#: batch reads with a 128-byte stride and runs several times slower than blocks that stay in cache.
_TRANSPOSE_BLOCK = 256


def _components(T: FloatArray) -> FloatArray:
    """The 16 entries of ``T`` (..., 4, 4) as one contiguous ``(16, ...)`` array, row-major entry order."""
    flat = T.reshape(-1, 16)
    n = flat.shape[0]
    out = np.empty((16, n))
    for s in range(0, n, _TRANSPOSE_BLOCK):
        out[:, s : s + _TRANSPOSE_BLOCK] = flat[s : s + _TRANSPOSE_BLOCK].T
    return out.reshape(16, *T.shape[:-2])


_Vec = tuple[FloatArray, FloatArray, FloatArray]


def _cross3(a: _Vec, b: _Vec) -> _Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot3(a: _Vec, b: _Vec) -> FloatArray:
    out: FloatArray = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    return out


def _matrix_from_columns(
    x: _Vec, y: _Vec, z: _Vec, p: _Vec, shape: tuple[int, ...], out: FloatArray | None = None
) -> FloatArray:
    """Transforms ``(*shape, 4, 4)`` from the columns of the rotation and the translation, component-wise.

    out : C-contiguous ``(*shape, 4, 4)`` array to write them to (a new one when None); returned
    """
    C = np.zeros((16, *shape))
    for c, col in enumerate((x, y, z, p)):
        for r in range(3):
            C[4 * r + c] = col[r]
    C[15] = 1.0
    # entries lead in C; one transposed copy (contiguous reads) puts them last
    dest = np.empty((*shape, 4, 4)) if out is None else out
    np.copyto(dest.reshape(-1, 16), C.reshape(16, -1).T)
    return dest


def _solve(
    T: FloatArray,
    P: FloatArray,
    jaw: FloatArray,
    roll_hint: FloatArray | None,
    invalid: NDArray[np.bool_],
    g: InstrumentGeometry,
    out: tuple[FloatArray, FloatArray] | None = None,
) -> TrocarSolution:
    """The trocar kernel on broadcast inputs of batch shape ``(...)``; never raises.

    ``out``: C-contiguous ``(..., 4, 4)`` arrays that receive ``T_0_F`` and ``T_0_I`` (new ones when None).

    Written on the components of the frames (``(...)`` arrays per coordinate) with
    the cosines and sines of the Euler angles of thesis 3.3.4 taken from the vectors
    they come from rather than from the angles, and the matrix products written out
    on the entries that are used: batched 3x3 products and trigonometry are most of
    the cost on large batches. The angles and frames are those of the module docstring.
    """
    l, w = g.shaft_length, g.wrist_length
    shape = invalid.shape
    # Rows that cannot be solved are replaced by a harmless pose (V at the origin
    # looking along x, the port behind it at mid insertion) so that no NaN or division
    # by zero runs through the kernel; their outputs are set to NaN at the end.
    P_safe = np.array([-(w + 0.5 * (g.min_insertion + l)), 0.0, 0.0])
    if np.any(invalid):
        T = np.where(invalid[..., None, None], np.eye(4), T)
        P = np.where(invalid[..., None], P_safe, P)
    d = np.linalg.norm(T[..., :3, 3] - P, axis=-1)
    too_close = ~invalid & (d <= w + _MIN_CLEARANCE)
    bad = invalid | too_close
    any_bad = bool(np.any(bad))
    if np.any(too_close):
        T = np.where(too_close[..., None, None], np.eye(4), T)
        P = np.where(too_close[..., None], P_safe, P)

    C = _components(T)
    x_V, y_V, z_V = (C[0], C[4], C[8]), (C[1], C[5], C[9]), (C[2], C[6], C[10])
    V = (C[3], C[7], C[11])
    Pc = np.broadcast_to(np.moveaxis(P, -1, 0), (3, *shape))
    dx, dy, dz = V[0] - Pc[0], V[1] - Pc[1], V[2] - Pc[2]
    d = np.sqrt(dx * dx + dy * dy + dz * dz)

    # thesis 3.3.4 fig. 3.13: R_0I = Rz(theta) Ry(-phi), theta = atan2(dy, dx), phi = atan2(dz, dxy);
    # cos and sin of both from d, columns x_I = (ct cp, st cp, sp), y_I = (-st, ct, 0), z_I = (-ct sp, -st sp, cp)
    dxy = np.sqrt(dx * dx + dy * dy)  # np.hypot is several times slower, and no overflow is possible here
    flat = dxy > 0.0
    dxy_safe = np.where(flat, dxy, 1.0)
    ct, st = dx / dxy_safe, dy / dxy_safe
    if not np.all(flat):
        # V straight above or below P: theta is whatever atan2 gives for the signed zeros
        theta = np.arctan2(dy, dx)
        ct, st = np.where(flat, ct, np.cos(theta)), np.where(flat, st, np.sin(theta))
    cp, sp = dxy / d, dz / d
    x_I = (ct * cp, st * cp, sp)
    y_I = (-st, ct, np.zeros(shape))
    z_I = (-ct * sp, -st * sp, cp)

    # thesis 3.3.4: Y-Z-X fixed angles of R_IV = R_0I^T R_0V (slip: not R_0V R_0I^T); entry (i, j) is
    # column i of R_0I dotted with column j of R_0V, and only the entries the extraction reads are formed
    R00, R01, R02 = _dot3(x_I, x_V), _dot3(x_I, y_V), _dot3(x_I, z_V)
    R11 = y_I[0] * y_V[0] + y_I[1] * y_V[1]
    R21 = _dot3(z_I, y_V)
    cb_v = np.sqrt(R00 * R00 + R02 * R02)
    beta_v = np.arctan2(-R01, cb_v)
    singular = cb_v < 1e-12  # as fixed_yzx_from_matrix
    alpha_v = np.arctan2(R02, R00)
    gamma_v = np.arctan2(R21, R11)
    if np.any(singular):
        alpha_v = np.where(singular, np.arctan2(-_dot3(z_I, x_V), _dot3(z_I, z_V)), alpha_v)
        gamma_v = np.where(singular, 0.0, gamma_v)
    yaw = alpha_v
    wrist = wrist_angle_from_triangle(beta_v, d, w)

    # thesis 3.3.4: back-rotate by -alpha_M to the wrist frame, R_0W = R_0V Ry(-yaw), step back along x_W
    ca, sa = np.cos(yaw), np.sin(yaw)
    x_W = (ca * x_V[0] + sa * z_V[0], ca * x_V[1] + sa * z_V[1], ca * x_V[2] + sa * z_V[2])
    z_W = (ca * z_V[0] - sa * x_V[0], ca * z_V[1] - sa * x_V[1], ca * z_V[2] - sa * x_V[2])
    L = (V[0] - w * x_W[0], V[1] - w * x_W[1], V[2] - w * x_W[2])
    s = (L[0] - Pc[0], L[1] - Pc[1], L[2] - Pc[2])
    insertion = np.sqrt(_dot3(s, s))
    inv = 1.0 / np.maximum(insertion, _MIN_CLEARANCE)
    z_F = (s[0] * inv, s[1] * inv, s[2] * inv)

    # thesis 3.3.4: Z-Y-Z Euler angles (alpha_F, beta_F) of the flange from its z axis, as cos and sin:
    # alpha_F = atan2(z_y, z_x) (0 below the singular threshold), beta_F = atan2(hypot(z_x, z_y), z_z)
    hxy = np.sqrt(z_F[0] * z_F[0] + z_F[1] * z_F[1])
    regular = hxy > _ZYZ_SINGULAR
    h_safe = np.where(regular, hxy, 1.0)
    caf = np.where(regular, z_F[0] / h_safe, 1.0)
    saf = np.where(regular, z_F[1] / h_safe, 0.0)
    r = np.sqrt(hxy * hxy + z_F[2] * z_F[2])
    cbf, sbf = z_F[2] / r, hxy / r
    y_F0 = (-saf, caf)  # parallel to the xy0-plane: no z component
    n_S = _cross3(z_W, z_F)
    inv = 1.0 / np.sqrt(_dot3(n_S, n_S))
    y_S = (n_S[0] * inv, n_S[1] * inv, n_S[2] * inv)
    # thesis fig. 3.15: shaft roll carrying y_F0 (gamma_M = 0) onto the shaft frame's y; y_F0 x y_S . z_F
    # and y_F0 . y_S written out with the zero z component of y_F0
    sin_m = (y_F0[1] * y_S[2]) * z_F[0] - (y_F0[0] * y_S[2]) * z_F[1] + (y_F0[0] * y_S[1] - y_F0[1] * y_S[0]) * z_F[2]
    gamma_m = np.arctan2(sin_m, y_F0[0] * y_S[0] + y_F0[1] * y_S[1])
    if roll_hint is not None:
        gamma_m = roll_hint + wrap_angle(gamma_m - roll_hint)
    gamma_f = g.flange_roll_share * gamma_m
    roll = gamma_m - gamma_f  # gamma_M = gamma'_M + gamma_F

    # thesis 3.3.4: R_0F = Rz(alpha_F) Ry(beta_F) Rz(gamma_F) on its columns: Rz(alpha_F) Ry(beta_F) has
    # x = (ca cb, sa cb, -sb), y = y_F0, z = (ca sb, sa sb, cb); Rz(gamma_F) turns x and y about z
    cg, sg = np.cos(gamma_f), np.sin(gamma_f)
    a0 = (caf * cbf, saf * cbf, -sbf)
    a1 = (-saf, caf, np.zeros(shape))
    x_F = (a0[0] * cg + a1[0] * sg, a0[1] * cg + a1[1] * sg, a0[2] * cg)
    y_F = (a1[0] * cg - a0[0] * sg, a1[1] * cg - a0[1] * sg, -(a0[2] * sg))
    z_Fr = (caf * sbf, saf * sbf, cbf)
    # thesis 3.3.4: 0_F T, translation L - l z_F (slip: L_x in every row)
    F = (L[0] - l * z_F[0], L[1] - l * z_F[1], L[2] - l * z_F[2])
    T_0_F = _matrix_from_columns(x_F, y_F, z_Fr, F, shape, None if out is None else out[0])
    T_0_I = _matrix_from_columns(x_I, y_I, z_I, V, shape, None if out is None else out[1])

    def outside(value: FloatArray, joint: str) -> NDArray[np.bool_]:
        lo, hi = g.limits(joint)
        out: NDArray[np.bool_] = (value < lo - _LIMIT_TOL) | (value > hi + _LIMIT_TOL)
        return out

    bad_insertion = (insertion < g.min_insertion) | (insertion >= l)
    bad_joint = outside(roll, "roll") | outside(wrist, "wrist") | outside(yaw, "yaw") | outside(jaw, "jaw")
    status = np.full(shape, TrocarStatus.OK, dtype=np.int8)
    status[bad_joint] = TrocarStatus.INSTRUMENT_LIMIT
    status[bad_insertion] = TrocarStatus.INSERTION
    status[too_close] = TrocarStatus.TOO_CLOSE_TO_PORT
    status[invalid] = TrocarStatus.INVALID

    def blank(a: FloatArray) -> FloatArray:
        if not any_bad:
            return a
        mask = bad.reshape(bad.shape + (1,) * (a.ndim - bad.ndim))
        out: FloatArray = np.where(mask, np.nan, a)
        return out

    if out is not None and any_bad:
        # in place: the caller's arrays are the result
        T_0_F[bad] = np.nan
        T_0_I[bad] = np.nan
    elif out is None:
        T_0_F, T_0_I = blank(T_0_F), blank(T_0_I)
    jaw_b = np.broadcast_to(jaw, shape)
    return TrocarSolution(
        T_0_F=T_0_F,
        T_0_I=T_0_I,
        alpha_v=blank(alpha_v),
        beta_v=blank(beta_v),
        gamma_v=blank(gamma_v),
        roll=blank(roll),
        wrist=blank(wrist),
        yaw=blank(yaw),
        gamma_m=blank(gamma_m),
        gamma_f=blank(gamma_f),
        wrist_point=blank(np.stack(L, axis=-1)),
        insertion=blank(insertion),
        valid=status == TrocarStatus.OK,
        status=status,
        jaw=blank(np.array(jaw_b, dtype=np.float64)),
        fingers=blank(np.stack([yaw + 0.5 * jaw_b, yaw - 0.5 * jaw_b], axis=-1)),
    )


#: Fields of :class:`TrocarSolution` that :func:`_solve` writes into the caller's arrays.
_IN_PLACE = ("T_0_F", "T_0_I")
_FIELDS = tuple(f.name for f in dataclasses.fields(TrocarSolution))


def _solve_blocks(
    T: FloatArray,
    P: FloatArray,
    j: FloatArray,
    h: FloatArray | None,
    geometry: InstrumentGeometry,
    rigid: bool = False,
) -> TrocarSolution:
    """:func:`_solve` on flat inputs (T (n, 4, 4), P (n, 3), j (n,), h (n,) or None), in blocks.

    Blocks keep their temporaries in cache (about twice as fast as one pass over a large batch);
    their results go straight into arrays allocated once for the whole batch. ``rigid``: the caller
    guarantees that every row of ``T`` is a finite rigid transform, which is then not checked again.
    """
    n = T.shape[0]
    sol: TrocarSolution | None = None
    # the two transforms are written in place by the kernel, the rest copied from each block
    mats = (np.empty((n, 4, 4)), np.empty((n, 4, 4))) if n > _SOLVE_BLOCK else None
    for s in range(0, max(n, 1), _SOLVE_BLOCK):
        sl = slice(s, s + _SOLVE_BLOCK)
        Tb, Pb, jb = T[sl], P[sl], j[sl]
        invalid = ~np.all(np.isfinite(Pb), axis=-1) | ~np.isfinite(jb)
        if not rigid:
            invalid |= ~_rigid_rows(Tb)
        hb = None
        if h is not None:
            invalid = invalid | ~np.isfinite(h[sl])
            hb = np.where(invalid, 0.0, h[sl])
        jb = np.where(invalid, geometry.jaw_limits[0], jb)
        if mats is None:
            return _solve(Tb, Pb, jb, hb, invalid, geometry)
        part = _solve(Tb, Pb, jb, hb, invalid, geometry, (mats[0][sl], mats[1][sl]))
        if sol is None:
            sol = TrocarSolution(
                **{
                    f.name: np.empty((n, *getattr(part, f.name).shape[1:]), dtype=getattr(part, f.name).dtype)
                    for f in dataclasses.fields(part)
                    if f.name not in _IN_PLACE
                },
                T_0_F=mats[0],
                T_0_I=mats[1],
            )
        for name in _FIELDS:
            if name not in _IN_PLACE:
                getattr(sol, name)[sl] = getattr(part, name)
    assert sol is not None
    return sol


def _trocar_from_rigid_poses(T_0_V: FloatArray, port: FloatArray, geometry: InstrumentGeometry) -> TrocarSolution:
    """:func:`trocar_from_virtual_batch` with the default jaw and no roll hint, for trusted input.

    T_0_V : (n, 4, 4) float poses that the caller built as finite rigid transforms (not checked again)
    port  : (3,) finite trocar point P
    """
    n = T_0_V.shape[0]
    j = np.broadcast_to(np.float64(geometry.jaw_limits[0]), (n,))
    return _solve_blocks(T_0_V, np.broadcast_to(port, (n, 3)), j, None, geometry, rigid=True)


def trocar_from_virtual_batch(
    T_0_V: ArrayLike,
    port: ArrayLike,
    geometry: InstrumentGeometry,
    *,
    jaw: ArrayLike | None = None,
    roll_hint: ArrayLike | None = None,
) -> TrocarSolution:
    """Trocar kinematics for a batch of virtual instrument poses (thesis 3.3.4).

    T_0_V     : (..., 4, 4) virtual instrument poses in frame 0
    port      : (3,) or (..., 3) trocar point P in frame 0, m
    jaw       : (...) gripper opening, rad; default the lower jaw limit (closed)
    roll_hint : (...) previous total shaft roll ``gamma_M``; the result is its nearest
                ``2 pi`` equivalent (default: ``gamma_M`` in ``(-pi, pi]``)
    returns   : :class:`TrocarSolution` with the broadcast batch shape

    Raises only for wrong shapes; each pose's problems go to ``status`` / ``valid``
    and do not affect the other rows.
    """
    T = as_real(T_0_V, "T_0_V", "(..., 4, 4)", error=InvalidPose)
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise InvalidPose(f"Expected T_0_V with shape (..., 4, 4), got {T.shape}", field="T_0_V")
    P = as_real(port, "port", "(3,) or (..., 3)", error=InvalidPose)
    if P.ndim < 1 or P.shape[-1] != 3:
        raise InvalidPose(f"Expected port with shape (3,) or (..., 3), got {P.shape}", field="port")
    j = as_real(geometry.jaw_limits[0] if jaw is None else jaw, "jaw", "(...)")
    h = None if roll_hint is None else as_real(roll_hint, "roll_hint", "(...)")
    shapes = {"T_0_V": T.shape[:-2], "port": P.shape[:-1], "jaw": j.shape}
    if h is not None:
        shapes["roll_hint"] = h.shape
    try:
        batch = np.broadcast_shapes(*shapes.values())
    except ValueError as exc:
        detail = ", ".join(f"{k} {v}" for k, v in shapes.items())
        raise InvalidInput(f"Batch shapes do not broadcast: {detail}", field="port") from exc
    n = math.prod(batch)
    T = np.broadcast_to(T, (*batch, 4, 4)).reshape(n, 4, 4)
    P = np.broadcast_to(P, (*batch, 3)).reshape(n, 3)
    j = np.broadcast_to(j, batch).reshape(n)
    if h is not None:
        h = np.broadcast_to(h, batch).reshape(n)
    sol = _solve_blocks(T, P, j, h, geometry)
    return TrocarSolution(
        **{
            f.name: getattr(sol, f.name).reshape(*batch, *getattr(sol, f.name).shape[1:])
            for f in dataclasses.fields(sol)
        }
    )


def trocar_from_virtual(
    T_0_V: ArrayLike,
    port: ArrayLike,
    geometry: InstrumentGeometry,
    *,
    jaw: float | None = None,
    roll_hint: float | None = None,
) -> TrocarSolution:
    """Flange pose and instrument joints for one virtual instrument pose (thesis 3.3.4).

    T_0_V     : (4, 4) pose of the virtual instrument in frame 0
    port      : (3,) trocar point P in frame 0, m
    jaw       : gripper opening, rad; default the lower jaw limit (closed)
    roll_hint : previous total shaft roll ``gamma_M``, rad (see the module docstring)
    returns   : :class:`TrocarSolution` with scalar (0-d) fields

    Raises :class:`InvalidPose` (field ``T_0_V`` or ``port``) for a pose that is not a
    finite rigid transform or a non-finite port, :class:`Unreachable` when V is within
    the wrist length of the port or the insertion depth is out of range, and
    :class:`JointLimitViolation` naming the instrument joint beyond its limits.
    """
    T = as_real(T_0_V, "T_0_V", "(4, 4)", error=InvalidPose)
    if T.shape != (4, 4):
        raise InvalidPose(f"Expected T_0_V with shape (4, 4), got {T.shape}", field="T_0_V")
    T = as_transform(T, "T_0_V")
    P = as_real(port, "port", "(3,)", error=InvalidPose)
    if P.shape != (3,):
        raise InvalidPose(f"Expected port with shape (3,), got {P.shape}", field="port")
    P = as_points(P, "port")
    j = geometry.jaw_limits[0] if jaw is None else jaw
    j_arr = as_real(j, "jaw", "()")
    if j_arr.shape != () or not np.isfinite(j_arr):
        raise InvalidInput(f"jaw must be a finite number, got {jaw!r}", field="jaw")
    h_arr: FloatArray | None = None
    if roll_hint is not None:
        h_arr = as_real(roll_hint, "roll_hint", "()")
        if h_arr.shape != () or not np.isfinite(h_arr):
            raise InvalidInput(f"roll_hint must be a finite number, got {roll_hint!r}", field="roll_hint")
    sol = _solve(T, P, j_arr, h_arr, np.zeros((), dtype=np.bool_), geometry)

    status = TrocarStatus(int(sol.status))
    if status == TrocarStatus.TOO_CLOSE_TO_PORT:
        dist = float(np.linalg.norm(T[:3, 3] - P))
        raise Unreachable(
            f"T_0_V is {dist:.6g} m from the port, not farther than the wrist length "
            f"w = {geometry.wrist_length:g} m: the wrist would have to pass the port",
            field="T_0_V",
            distance=dist,
            wrist_length=geometry.wrist_length,
        )
    if status == TrocarStatus.INSERTION:
        ins = float(sol.insertion)
        raise Unreachable(
            f"T_0_V needs an insertion depth |P L| = {ins:.6g} m, outside "
            f"[{geometry.min_insertion:g}, {geometry.shaft_length:g}) m "
            "(the port must lie on the shaft between the flange and the wrist)",
            field="T_0_V",
            insertion=ins,
            limits=(geometry.min_insertion, geometry.shaft_length),
        )
    if status == TrocarStatus.INSTRUMENT_LIMIT:
        values = {"roll": sol.roll, "wrist": sol.wrist, "yaw": sol.yaw, "jaw": sol.jaw}
        for joint in INSTRUMENT_JOINTS:
            _check_limits(values[joint], joint, geometry, field="jaw" if joint == "jaw" else "T_0_V")
    return sol


# --------------------------------------------------------------------------- stylus


def virtual_from_stylus(
    T_P_Y: ArrayLike,
    T_0_P: ArrayLike,
    offset_0: ArrayLike | None = None,
    scale: float = 1.0,
    centre_0: ArrayLike | None = None,
) -> FloatArray:
    """Virtual instrument pose from the PHANToM stylus pose (thesis 3.3.4).

    T_P_Y    : (..., 4, 4) stylus pose in the PHANToM frame P (stylus along ``z_Y``)
    T_0_P    : (4, 4) or (..., 4, 4) PHANToM frame in the basis frame 0
    offset_0 : (3,) or (..., 3) starting-point offset of the instrument in frame 0, m
    scale    : motion scale (> 0) of the stylus position about ``centre_0``
    centre_0 : (3,) or (..., 3) centre of the scaling in frame 0, m (default the origin)
    returns  : (..., 4, 4) ``T_0_V``

    ``R_0V = R_0P R_PY Ry(-pi/2)`` (``x_V = z_Y``);
    ``V = c + scale (p_0Y - c) + offset_0`` with ``p_0Y`` the stylus tip in frame 0.
    """
    A = as_transform(T_P_Y, "T_P_Y")
    B = as_transform(T_0_P, "T_0_P")
    s = np.asarray(scale, dtype=np.float64)
    if s.shape != () or not np.isfinite(s) or s <= 0.0:
        raise InvalidInput(f"scale must be a positive finite number, got {scale!r}", field="scale")
    offset = np.zeros(3) if offset_0 is None else as_points(offset_0, "offset_0")
    centre = np.zeros(3) if centre_0 is None else as_points(centre_0, "centre_0")
    T_0_Y = B @ A
    p = centre + s * (T_0_Y[..., :3, 3] - centre) + offset
    # thesis 3.3.4: the stylus points along z_Y; Ry(-90 deg) turns x_V onto it
    return transform_from(T_0_Y[..., :3, :3] @ rot_y(-0.5 * np.pi), p)
