"""The compiled per-cycle poses equal the reference chain (thesis eq. A.1, 3.3.4)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from shared.cell import arm_kinematics, load_cell
from shared.errors import InvalidInput
from shared.kinematics.calibration import Eccentricity
from shared.kinematics.chain import flange_pose_from_arm_joints
from shared.kinematics.compiled import ArmPoses
from shared.kinematics.trocar import instrument_pose_from_joints


@pytest.mark.parametrize(("cell", "arm"), [("aramis", "arm1"), ("aramis", "arm4"), ("endopar", "kuka_right")])
@pytest.mark.parametrize("eccentric", [False, True])
def test_random_joints_give_the_reference_poses(cell: str, arm: str, eccentric: bool) -> None:
    config = load_cell(cell)
    kin = arm_kinematics(config, arm)
    if eccentric:
        kin = dataclasses.replace(kin, eccentricity=Eccentricity(dx=0.004, dy=-0.0025, length=0.45))
    fast = ArmPoses(kin)
    rng = np.random.default_rng(5)
    for _ in range(500):
        q = rng.uniform(-np.pi, np.pi, 6)
        roll, wrist, yaw = rng.uniform(-3.0, 3.0, 3)
        T_0_F, T_0_V = fast.poses(q, roll, wrist, yaw)
        ref_F = flange_pose_from_arm_joints(kin, q)
        ref_V = instrument_pose_from_joints(ref_F, roll, wrist, yaw, kin.instrument)
        np.testing.assert_allclose(T_0_F, ref_F, rtol=0, atol=1e-12)
        np.testing.assert_allclose(T_0_V, ref_V, rtol=0, atol=1e-12)


def test_each_call_returns_new_arrays() -> None:
    """The gateway hands the poses to its publisher: a later call must not change them."""
    kin = arm_kinematics(load_cell("aramis"), "arm1")
    fast = ArmPoses(kin)
    F1, V1 = fast.poses(np.zeros(6), 0.0, 0.0, 0.0)
    keep = F1.copy(), V1.copy()
    fast.poses(np.full(6, 0.3), 1.0, 0.2, 0.1)
    np.testing.assert_array_equal(F1, keep[0])
    np.testing.assert_array_equal(V1, keep[1])


def test_non_finite_joints_are_refused() -> None:
    fast = ArmPoses(arm_kinematics(load_cell("aramis"), "arm1"))
    with pytest.raises(InvalidInput):
        fast.poses(np.array([0, 0, np.nan, 0, 0, 0]), 0.0, 0.0, 0.0)
    with pytest.raises(InvalidInput):
        fast.poses(np.zeros(6), np.inf, 0.0, 0.0)
