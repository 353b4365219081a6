"""The whole arm: instrument pose in the basis frame to robot and instrument joints.

This chains the pieces of the thesis' control scheme (3.3.4, A.1, A.3/A.4): the
trocar kinematics turns the virtual instrument pose ``T_0_V`` and the port into
the flange pose ``T_0_F`` and the instrument joints; the flange pose goes into
the robot frame (``T_R_F = inv(T_0_R) T_0_F``, thesis A.1); the robot's inverse
kinematics gives the six arm joints. The forward direction (robot FK, then
instrument FK) is the check every solution must pass: it reproduces ``T_0_V``
while the shaft passes through the port.

An optional eccentricity compensation (thesis 3.3.6) is applied to the ideal
flange pose before the robot IK, as the thesis prescribes, and undone in the
forward direction.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.errors import InvalidPose
from shared.kinematics.calibration import Eccentricity, eccentricity_correction
from shared.kinematics.robots import (
    BatchIK,
    Branch,
    IKStatus,
    RobotModel,
    _joints_from_rigid_poses_batch,
    joints_from_pose,
    joints_from_pose_batch,
    pose_from_joints,
)
from shared.kinematics.transforms import FloatArray, invert_transform, matrix_from_axis_angle, rot_z, transform_from
from shared.kinematics.trocar import (
    InstrumentGeometry,
    TrocarSolution,
    TrocarStatus,
    _trocar_from_rigid_poses,
    instrument_pose_from_joints,
    trocar_from_virtual,
    trocar_from_virtual_batch,
)

#: How far the shaft axis of an inserted instrument may pass from its port point by default, m.
DEFAULT_PORT_TOLERANCE = 0.002


@dataclass(frozen=True)
class ArmKinematics:
    """One instrument arm: robot model, base pose, instrument, port, optional eccentricity.

    robot          : the arm's kinematic model (limits and default branch included)
    T_0_R          : (4, 4) robot base frame R in the basis frame 0 (thesis A.1)
    instrument     : the instrument on the flange
    port           : (3,) trocar point in frame 0, m
    eccentricity   : measured instrument eccentricity (thesis 3.3.6), or None
    port_tolerance : how far the shaft axis of the inserted instrument may pass from ``port``, m
                     (the cell file's ``ports[].tolerance``; the gateway's port check)
    """

    robot: RobotModel
    T_0_R: FloatArray
    instrument: InstrumentGeometry
    port: FloatArray
    eccentricity: Eccentricity | None = None
    port_tolerance: float = DEFAULT_PORT_TOLERANCE

    @property
    def T_R_0(self) -> FloatArray:
        return invert_transform(self.T_0_R)


@dataclass(frozen=True)
class ArmSolution:
    """Joints for one instrument pose.

    q       : (6,) robot joints (controller convention), rad
    trocar  : the trocar solution (flange pose, instrument joints roll/wrist/yaw/jaw)
    T_R_F   : (4, 4) flange pose commanded to the robot (eccentricity compensated)
    """

    q: FloatArray
    trocar: TrocarSolution
    T_R_F: FloatArray

    @property
    def instrument_joints(self) -> FloatArray:
        """(4,) roll, wrist, yaw, jaw of the instrument, rad."""
        t = self.trocar
        return np.array([t.roll, t.wrist, t.yaw, t.jaw], dtype=np.float64)


class ArmStatus(IntEnum):
    """Per-pose outcome of :func:`arm_joints_from_instrument_pose_batch`.

    Trocar problems come first (the robot is not even asked), then the robot's.
    """

    OK = 0
    INVALID = 1
    TOO_CLOSE_TO_PORT = 2
    INSERTION = 3
    INSTRUMENT_LIMIT = 4
    UNREACHABLE = 5
    JOINT_LIMIT = 6


_FROM_TROCAR = {
    TrocarStatus.INVALID: ArmStatus.INVALID,
    TrocarStatus.TOO_CLOSE_TO_PORT: ArmStatus.TOO_CLOSE_TO_PORT,
    TrocarStatus.INSERTION: ArmStatus.INSERTION,
    TrocarStatus.INSTRUMENT_LIMIT: ArmStatus.INSTRUMENT_LIMIT,
}
_FROM_IK = {IKStatus.UNREACHABLE: ArmStatus.UNREACHABLE, IKStatus.JOINT_LIMIT: ArmStatus.JOINT_LIMIT}


@dataclass(frozen=True)
class ArmBatch:
    """Joints for a batch of instrument poses, batch shape ``(N,)``.

    q           : (N, 6) robot joints, NaN where not valid
    instrument  : (N, 4) roll, wrist, yaw, jaw, NaN where not valid
    valid       : (N,) bool
    status      : (N,) :class:`ArmStatus`
    limit_joint : (N,) index of the robot joint out of limits, -1 if none
    trocar      : the trocar batch solution
    """

    q: FloatArray
    instrument: FloatArray
    valid: NDArray[np.bool_]
    status: NDArray[np.int8]
    limit_joint: NDArray[np.int8]
    trocar: TrocarSolution


def _robot_flange(arm: ArmKinematics, T_0_F: FloatArray) -> FloatArray:
    """``T_R_F`` to command: ``inv(T_0_R) @ T_0_F``, eccentricity compensated (thesis A.1, 3.3.6).

    The compensation is :func:`~shared.kinematics.calibration.compensate_flange_pose` (``T_0_F @ inv(R_corr)``),
    applied without its input check: the batch path hands in the trocar's NaN rows, which
    must pass through to the robot IK as INVALID instead of raising for the whole batch.
    """
    T = T_0_F if arm.eccentricity is None else T_0_F @ eccentricity_correction(arm.eccentricity).T
    return arm.T_R_0 @ T


def arm_joints_from_instrument_pose(
    arm: ArmKinematics,
    T_0_V: ArrayLike,
    *,
    jaw: float | None = None,
    q_ref: ArrayLike | None = None,
    roll_hint: float | None = None,
    branch: Branch | None = None,
) -> ArmSolution:
    """Robot and instrument joints that put the virtual instrument at ``T_0_V``.

    T_0_V : (4, 4) virtual instrument pose in frame 0
    q_ref : (6,) current robot joints: the nearest solution is taken
    Raises the trocar's or the robot's error (InvalidPose, Unreachable, JointLimitViolation).
    """
    trocar = trocar_from_virtual(T_0_V, arm.port, arm.instrument, jaw=jaw, roll_hint=roll_hint)
    T_R_F = _robot_flange(arm, trocar.T_0_F)
    q = joints_from_pose(arm.robot, T_R_F, branch=branch, q_ref=q_ref)
    return ArmSolution(q=q, trocar=trocar, T_R_F=T_R_F)


def arm_joints_from_instrument_pose_batch(
    arm: ArmKinematics,
    T_0_V: ArrayLike,
    *,
    jaw: ArrayLike | None = None,
    q_ref: ArrayLike | None = None,
    branch: Branch | None = None,
    roll_hint: ArrayLike | None = None,
) -> ArmBatch:
    """Batch form of :func:`arm_joints_from_instrument_pose` over ``(N, 4, 4)`` poses.

    q_ref     : (6,) or (N, 6) robot joints near which each solution is taken
    roll_hint : (N,) instrument roll near which each roll is taken (a planned path keeps it continuous)

    Never raises for a single pose's problem; each row gets a status.
    """
    T = np.asarray(T_0_V, dtype=np.float64)
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise InvalidPose(f"Expected T_0_V with shape (N, 4, 4), got {T.shape}", field="T_0_V")
    T = T.reshape(-1, 4, 4)
    trocar = trocar_from_virtual_batch(T, arm.port, arm.instrument, jaw=jaw, roll_hint=roll_hint)
    # Rows the trocar rejected hold NaN or an out-of-range flange; the robot IK
    # flags them invalid too, and their status stays the trocar's.
    ik = joints_from_pose_batch(arm.robot, _robot_flange(arm, trocar.T_0_F), branch=branch, q_ref=q_ref)
    return _arm_batch(trocar, ik)


@dataclass(frozen=True)
class _ArmRows:
    """The joints and status of :class:`ArmBatch` without the trocar solution, batch shape ``(N,)``."""

    q: FloatArray
    instrument: FloatArray
    valid: NDArray[np.bool_]
    status: NDArray[np.int8]


#: Poses per block of :func:`_arm_rows_from_rigid_poses`: one block of the trocar kernel.
_CHAIN_BLOCK = 8192


def _arm_rows_from_rigid_poses(arm: ArmKinematics, T_0_V: FloatArray) -> _ArmRows:
    """:func:`arm_joints_from_instrument_pose_batch` (default jaw and branch, no ``q_ref``) for trusted input.

    T_0_V : (N, 4, 4) float poses the caller built as finite rigid transforms. The same joints and
    status, without checking the poses, nor the trocar's flange poses (rigid where finite), again.
    The whole chain runs block by block, so its intermediate poses stay in cache and are never
    kept for the whole batch.
    """
    n = T_0_V.shape[0]
    q = np.empty((n, 6))
    instrument = np.empty((n, 4))
    status = np.empty(n, dtype=np.int8)
    for s in range(0, n, _CHAIN_BLOCK):
        sl = slice(s, s + _CHAIN_BLOCK)
        trocar = _trocar_from_rigid_poses(T_0_V[sl], arm.port, arm.instrument)
        block = _arm_batch(trocar, _joints_from_rigid_poses_batch(arm.robot, _robot_flange(arm, trocar.T_0_F)))
        q[sl], instrument[sl], status[sl] = block.q, block.instrument, block.status
    return _ArmRows(q=q, instrument=instrument, valid=status == ArmStatus.OK, status=status)


def nearest_turns(q: FloatArray, q_ref: ArrayLike, limits: FloatArray) -> FloatArray:
    """``q`` (..., 6) with each joint moved by whole turns to lie nearest ``q_ref`` where its ``limits`` allow."""
    turn = 2.0 * np.pi
    shifted = q + turn * np.round((np.asarray(q_ref) - q) / turn)
    inside = (shifted >= limits[:, 0]) & (shifted <= limits[:, 1])
    out: FloatArray = np.where(inside, shifted, q)
    return out


def arm_joints_along_path(arm: ArmKinematics, T_0_V: FloatArray, q_ref: FloatArray) -> _ArmRows:
    """Joints for a planned path of rigid poses ``T_0_V`` (N, 4, 4), each robot joint taken nearest its row of
    ``q_ref`` (N, 6) by whole turns where the joint's limits allow (the default branch, the default jaw).

    The fast form of :func:`arm_joints_from_instrument_pose_batch` for poses the caller built as finite rigid
    transforms (a planner's samples): the same solutions, three to four times sooner, because the rows are
    not checked again and no reference posture steers the branch (a path keeps the arm's default branch);
    the rows that fail so are solved again nearest their reference.
    """
    rows = _arm_rows_from_rigid_poses(arm, T_0_V)
    q = rows.q
    q[:] = nearest_turns(q, q_ref, arm.robot.joint_limits)
    bad = ~rows.valid
    if bad.any():
        # a row the default wrap put beyond a limit may have a solution a whole turn away: the reference's
        again = arm_joints_from_instrument_pose_batch(arm, T_0_V[bad], q_ref=q_ref[bad])
        q[bad] = again.q
        rows.instrument[bad] = again.instrument
        rows.valid[bad] = again.valid
        rows.status[bad] = again.status
    return rows


def _arm_batch(trocar: TrocarSolution, ik: BatchIK) -> ArmBatch:
    """The per-pose status and joints of the arm from the trocar's and the robot's solutions, batch ``(N,)``."""
    status = np.full(trocar.status.shape[0], ArmStatus.OK, dtype=np.int8)
    for code, arm_code in _FROM_IK.items():
        status[ik.status == code] = arm_code
    status[ik.status == IKStatus.INVALID] = ArmStatus.INVALID
    for tcode, arm_code in _FROM_TROCAR.items():
        status[trocar.status == tcode] = arm_code
    valid = status == ArmStatus.OK
    instrument = np.stack([trocar.roll, trocar.wrist, trocar.yaw, trocar.jaw], axis=-1)
    instrument = np.where(valid[:, None], instrument, np.nan)
    q = np.where(valid[:, None], ik.q, np.nan)
    limit_joint = np.where(status == ArmStatus.JOINT_LIMIT, ik.limit_joint, -1).astype(np.int8)
    return ArmBatch(q=q, instrument=instrument, valid=valid, status=status, limit_joint=limit_joint, trocar=trocar)


def flange_pose_from_arm_joints(arm: ArmKinematics, q: ArrayLike) -> FloatArray:
    """Flange pose in frame 0 of the ideal (non-eccentric) instrument, batch ``(..., 6) -> (..., 4, 4)``."""
    T_0_F = arm.T_0_R @ pose_from_joints(arm.robot, q)
    if arm.eccentricity is None:
        return T_0_F
    # compensate_flange_pose right-multiplies inv(R_corr); undo it.
    return T_0_F @ eccentricity_correction(arm.eccentricity)


def instrument_pose_from_arm_joints(
    arm: ArmKinematics, q: ArrayLike, roll: ArrayLike, wrist: ArrayLike, yaw: ArrayLike
) -> FloatArray:
    """The full forward chain: robot FK, then instrument FK (thesis 3.3.4), ``T_0_V``."""
    return instrument_pose_from_joints(flange_pose_from_arm_joints(arm, q), roll, wrist, yaw, arm.instrument)


def nominal_shaft_direction(arm: ArmKinematics) -> FloatArray:
    """(3,) unit vector from above the arm's side of the table down through its port.

    The direction an instrument on this arm naturally takes: from a point half way
    between the table centre and the robot base, 0.5 m above the port, through the port.
    """
    above = np.array([0.5 * arm.T_0_R[0, 3], arm.port[1] + 0.5, 0.5 * arm.T_0_R[2, 3]])
    u = arm.port - above
    out: FloatArray = u / np.linalg.norm(u)
    return out


def straight_instrument_pose(arm: ArmKinematics, depth: float = 0.07) -> FloatArray:
    """(4, 4) ``T_0_V`` of a straight instrument along :func:`nominal_shaft_direction`, V ``depth`` m past the port.

    x_V along the shaft, y_V horizontal (perpendicular to the basis y axis): the
    posture a cell is set up in, used as each arm's home.
    """
    x = nominal_shaft_direction(arm)
    y = np.cross([0.0, 1.0, 0.0], x)
    y /= np.linalg.norm(y)
    out: FloatArray = transform_from(np.stack([x, y, np.cross(x, y)], axis=1), arm.port + depth * x)
    return out


def sample_instrument_poses(
    arm: ArmKinematics,
    n: int,
    rng: np.random.Generator,
    *,
    cone: float = np.radians(25.0),
    max_depth: float = 0.15,
    joint_fraction: float = 0.9,
) -> FloatArray:
    """Random instrument poses whose shaft passes the arm's port, ``(n, 4, 4)`` ``T_0_V``.

    Shaft directions uniform in angle within ``cone`` (rad) of
    :func:`nominal_shaft_direction`, wrist-joint depth below the port in
    ``[min_insertion + 5 mm, max_depth]``, any flange roll, and wrist and yaw
    within ``joint_fraction`` of their limits, through the instrument's forward
    kinematics. The robot may not reach all of them: that is for the IK to say.
    """
    g = arm.instrument
    u0 = nominal_shaft_direction(arm)
    tilt = matrix_from_axis_angle(np.cross(u0, rng.normal(size=(n, 3))), rng.uniform(0.0, cone, n))
    u = tilt @ u0
    # A frame with z along the shaft, from any helper axis not parallel to it.
    helper = np.where(np.abs(u[:, 1:2]) < 0.9, np.array([[0.0, 1.0, 0.0]]), np.array([[1.0, 0.0, 0.0]]))
    x = np.cross(helper, u)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    R_0F = np.stack([x, np.cross(u, x), u], axis=-1) @ rot_z(rng.uniform(-np.pi, np.pi, n))
    L = arm.port + rng.uniform(g.min_insertion + 0.005, max_depth, n)[:, None] * u
    T_0_F = transform_from(R_0F, L - g.shaft_length * u)
    wrist = rng.uniform(*g.wrist_limits, n) * joint_fraction
    yaw = rng.uniform(*g.yaw_limits, n) * joint_fraction
    return instrument_pose_from_joints(T_0_F, np.zeros(n), wrist, yaw, g)
