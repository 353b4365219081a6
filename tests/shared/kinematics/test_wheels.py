"""The instrument's wheel and joint maps (shared.kinematics.wheels)."""

from __future__ import annotations

import numpy as np

from shared.kinematics.wheels import instrument_joints_from_wheels, wheels_from_instrument_joints


def test_fingers_make_yaw_and_jaw() -> None:
    # Fingers at +0.3 and -0.1 rad: the gripper points at their mean, opened by their difference.
    j = instrument_joints_from_wheels(np.array([0.5, -0.2, 0.3, -0.1]))
    np.testing.assert_allclose(j, [0.5, -0.2, 0.1, 0.4])


def test_conversions_are_inverse() -> None:
    rng = np.random.default_rng(3)
    J = rng.uniform(-1, 1, (50, 4))
    np.testing.assert_allclose(instrument_joints_from_wheels(wheels_from_instrument_joints(J)), J, atol=1e-12)


def test_one_instrument_gives_the_numbers_of_the_batch() -> None:
    # the (4,) form runs on Python floats: the same operations as the batch form's, the same bits
    rng = np.random.default_rng(4)
    J = rng.uniform(-5, 5, (200, 4))
    W = rng.uniform(-5, 5, (200, 4))
    wheels = wheels_from_instrument_joints(J)
    joints = instrument_joints_from_wheels(W)
    for k in range(J.shape[0]):
        assert np.array_equal(wheels_from_instrument_joints(J[k]), wheels[k])
        assert np.array_equal(instrument_joints_from_wheels(W[k]), joints[k])
        assert instrument_joints_from_wheels(list(W[k])).dtype == np.float64
