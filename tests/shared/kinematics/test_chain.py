"""The whole arm: trocar kinematics + robot IK, checked through the forward chain (thesis 3.3.4, A.3/A.4)."""

from __future__ import annotations

import numpy as np
import pytest

from shared.cell import arm_kinematics, load_cell
from shared.errors import InvalidPose, JointLimitViolation, Unreachable
from shared.kinematics.calibration import Eccentricity
from shared.kinematics.chain import (
    ArmKinematics,
    ArmStatus,
    _arm_rows_from_rigid_poses,
    arm_joints_from_instrument_pose,
    arm_joints_from_instrument_pose_batch,
    flange_pose_from_arm_joints,
    instrument_pose_from_arm_joints,
    sample_instrument_poses,
)
from shared.kinematics.transforms import rotation_angle_between

TOL = 1e-9


@pytest.fixture(scope="module")
def arm1() -> ArmKinematics:
    return arm_kinematics(load_cell("aramis"), "arm1")


def _check_chain(k: ArmKinematics, T_0_V: np.ndarray, q: np.ndarray, instrument: np.ndarray) -> None:
    roll, wrist, yaw = instrument[:, 0], instrument[:, 1], instrument[:, 2]
    back = instrument_pose_from_arm_joints(k, q, roll, wrist, yaw)
    assert np.max(np.linalg.norm(back[:, :3, 3] - T_0_V[:, :3, 3], axis=1)) < TOL
    assert np.max(rotation_angle_between(back[:, :3, :3], T_0_V[:, :3, :3])) < TOL
    # The shaft (flange -> wrist joint) passes through the port, which lies between them.
    T_0_F = flange_pose_from_arm_joints(k, q)
    F, z = T_0_F[:, :3, 3], T_0_F[:, :3, 2]
    along = k.port - F
    s = np.sum(along * z, axis=1)
    off_axis = np.linalg.norm(along - s[:, None] * z, axis=1)
    assert np.max(off_axis) < TOL
    assert np.all((s > 0) & (s < k.instrument.shaft_length))
    lo, hi = k.robot.joint_limits.T
    assert np.all((q >= lo - 1e-12) & (q <= hi + 1e-12))


@pytest.mark.parametrize(("cell", "arm"), [("aramis", "arm1"), ("aramis", "arm3"), ("endopar", "kuka_right")])
def test_full_chain_reproduces_10000_targets_through_the_port(cell: str, arm: str) -> None:
    k = arm_kinematics(load_cell(cell), arm)
    T_0_V = sample_instrument_poses(k, 14_000, np.random.default_rng(len(arm)))
    sol = arm_joints_from_instrument_pose_batch(k, T_0_V)
    assert sol.valid.sum() >= 10_000, np.unique(sol.status, return_counts=True)
    _check_chain(k, T_0_V[sol.valid], sol.q[sol.valid], sol.instrument[sol.valid])


def test_batch_agrees_with_the_single_pose_chain(arm1: ArmKinematics) -> None:
    T_0_V = sample_instrument_poses(arm1, 300, np.random.default_rng(7))
    T_0_V[5, 0, 0] = np.nan
    T_0_V[6, :3, 3] = arm1.port  # at the port: too close
    T_0_V[7, :3, 3] += np.array([0.0, -5.0, 0.0])  # beyond the shaft
    batch = arm_joints_from_instrument_pose_batch(arm1, T_0_V)
    assert batch.status[5] == ArmStatus.INVALID
    assert batch.status[6] == ArmStatus.TOO_CLOSE_TO_PORT
    assert batch.status[7] == ArmStatus.INSERTION
    for i in range(T_0_V.shape[0]):
        if batch.valid[i]:
            single = arm_joints_from_instrument_pose(arm1, T_0_V[i])
            np.testing.assert_allclose(single.q, batch.q[i], atol=1e-12)
            np.testing.assert_allclose(single.instrument_joints, batch.instrument[i], atol=1e-12)
        else:
            with pytest.raises((InvalidPose, Unreachable, JointLimitViolation)):
                arm_joints_from_instrument_pose(arm1, T_0_V[i])


def test_robot_limits_are_reported_per_pose(arm1: ArmKinematics) -> None:
    limited = ArmKinematics(
        robot=arm1.robot.with_limits(np.array([[-0.1, 0.1]] * 6)),
        T_0_R=arm1.T_0_R,
        instrument=arm1.instrument,
        port=arm1.port,
    )
    T_0_V = sample_instrument_poses(arm1, 50, np.random.default_rng(3))
    batch = arm_joints_from_instrument_pose_batch(limited, T_0_V)
    assert np.all(batch.status == ArmStatus.JOINT_LIMIT)
    assert np.all(batch.limit_joint >= 0) and np.all(np.isnan(batch.q))
    with pytest.raises(JointLimitViolation):
        arm_joints_from_instrument_pose(limited, T_0_V[0])


def test_eccentric_instrument_is_compensated(arm1: ArmKinematics) -> None:
    """With the eccentricity of thesis 3.3.6 known, the real (tilted) instrument still lands on target."""
    ecc = Eccentricity(dx=0.002, dy=-0.0015, length=arm1.instrument.shaft_length)
    k = ArmKinematics(robot=arm1.robot, T_0_R=arm1.T_0_R, instrument=arm1.instrument, port=arm1.port, eccentricity=ecc)
    T_0_V = sample_instrument_poses(k, 2000, np.random.default_rng(11))
    sol = arm_joints_from_instrument_pose_batch(k, T_0_V)
    assert sol.valid.sum() > 1500
    _check_chain(k, T_0_V[sol.valid], sol.q[sol.valid], sol.instrument[sol.valid])
    # The commanded flange differs from the ideal one: the compensation is not a no-op.
    plain = arm_joints_from_instrument_pose_batch(arm1, T_0_V[sol.valid])
    assert np.max(np.abs(plain.q - sol.q[sol.valid])) > 1e-4


def test_eccentric_batch_flags_bad_rows_instead_of_raising(arm1: ArmKinematics) -> None:
    ecc = Eccentricity(dx=0.002, dy=-0.0015, length=arm1.instrument.shaft_length)
    k = ArmKinematics(robot=arm1.robot, T_0_R=arm1.T_0_R, instrument=arm1.instrument, port=arm1.port, eccentricity=ecc)
    T_0_V = sample_instrument_poses(k, 20, np.random.default_rng(12))
    T_0_V[3, 0, 0] = np.nan
    T_0_V[4, :3, 3] = k.port  # at the port: too close
    batch = arm_joints_from_instrument_pose_batch(k, T_0_V)
    assert batch.status[3] == ArmStatus.INVALID
    assert batch.status[4] == ArmStatus.TOO_CLOSE_TO_PORT
    for i in np.flatnonzero(batch.valid):
        np.testing.assert_allclose(arm_joints_from_instrument_pose(k, T_0_V[i]).q, batch.q[i], atol=1e-12)


@pytest.mark.parametrize("eccentric", [False, True])
def test_the_trusted_batch_gives_the_same_result_bit_for_bit(arm1: ArmKinematics, eccentric: bool) -> None:
    # more poses than one block of the trocar kernel, with rows every stage rejects
    ecc = Eccentricity(dx=0.002, dy=-0.0015, length=arm1.instrument.shaft_length) if eccentric else None
    k = ArmKinematics(robot=arm1.robot, T_0_R=arm1.T_0_R, instrument=arm1.instrument, port=arm1.port, eccentricity=ecc)
    T_0_V = sample_instrument_poses(k, 9000, np.random.default_rng(21))
    T_0_V[4, :3, 3] = k.port  # at the port: too close
    T_0_V[8200, :3, 3] += np.array([0.0, -5.0, 0.0])  # beyond the shaft
    ref = arm_joints_from_instrument_pose_batch(k, T_0_V)
    fast = _arm_rows_from_rigid_poses(k, T_0_V)
    assert ref.status[4] == ArmStatus.TOO_CLOSE_TO_PORT and ref.status[8200] == ArmStatus.INSERTION
    assert len(set(ref.status.tolist())) >= 3
    for name in ("q", "instrument", "valid", "status"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)


def test_batch_rejects_a_wrong_shape(arm1: ArmKinematics) -> None:
    with pytest.raises(InvalidPose, match=r"Expected T_0_V with shape \(N, 4, 4\), got \(3, 8, 2\)") as err:
        arm_joints_from_instrument_pose_batch(arm1, np.zeros((3, 8, 2)))
    assert err.value.field == "T_0_V"
