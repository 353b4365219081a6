"""Poses between two poses about the port, judged by the trocar kinematics' own inverse and by geometry."""

from __future__ import annotations

import numpy as np
import pytest

from shared.cell import arm_kinematics, load_cell
from shared.errors import InvalidInput
from shared.kinematics.chain import sample_instrument_poses
from shared.kinematics.port_motion import PortInterpolation
from shared.kinematics.trocar import instrument_pose_from_joints, trocar_from_virtual

KIN = arm_kinematics(load_cell("aramis"), "arm1")
G = KIN.instrument
P = KIN.port


def _axis_distance(T_0_S: np.ndarray) -> float:
    """Distance of the port point from the line through the frame's origin along its z axis, m."""
    r = P - T_0_S[:3, 3]
    z = T_0_S[:3, 2]
    return float(np.linalg.norm(r - np.dot(r, z) * z))


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arctan2(np.linalg.norm(np.cross(a, b)), np.dot(a, b)))


def _pair(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A start (flange pose, instrument joints) and a target (pose) of random poses through the port."""
    rng = np.random.default_rng(seed)
    A, B = sample_instrument_poses(KIN, 2, rng)
    start = trocar_from_virtual(A, P, G, jaw=0.2)
    inst0 = np.array([float(start.roll), float(start.wrist), float(start.yaw), 0.2])
    return start.T_0_F, inst0, A, B


@pytest.mark.parametrize("seed", range(8))
def test_every_pose_of_the_way_turns_about_the_port(seed: int) -> None:
    T_0_F0, inst0, A, B = _pair(seed)
    target = trocar_from_virtual(B, P, G, jaw=0.6, roll_hint=float(inst0[0]))
    way = PortInterpolation.between(T_0_F0, inst0, target, B, P, G)
    u0, u1 = T_0_F0[:3, 2], target.T_0_F[:3, 2]
    swing = _angle(u0, u1)
    np.testing.assert_allclose(way.pose(0.0), A, atol=1e-12)
    np.testing.assert_array_equal(way.pose(1.0), B)
    assert way.jaw(1.0) == 0.6 and way.jaw(0.0) == pytest.approx(0.2)
    depth0 = float(np.linalg.norm(T_0_F0[:3, 3] + G.shaft_length * u0 - P))
    roll_prev = float(inst0[0])
    for s in np.linspace(0.0, 1.0, 11):
        S = way.shaft_frame(float(s))
        assert _axis_distance(S) < 1e-12  # the shaft through the port
        u = S[:3, 2]
        # the great circle from the start's axis to the target's, at a constant rate
        assert _angle(u0, u) == pytest.approx(s * swing, abs=1e-9)
        assert _angle(u, u1) == pytest.approx((1.0 - s) * swing, abs=1e-9)
        L = S[:3, 3] + G.shaft_length * u
        assert np.linalg.norm(L - P) == pytest.approx(depth0 + s * (float(target.insertion) - depth0), abs=1e-12)
        # the trocar's inverse of the pose gives this shaft, and wrist and yaw on the straight line
        sol = trocar_from_virtual(way.pose(float(s)), P, G, jaw=way.jaw(float(s)), roll_hint=roll_prev)
        np.testing.assert_allclose(sol.T_0_F[:3, 2], u, atol=1e-9)
        assert float(sol.wrist) == pytest.approx(inst0[1] + s * (float(target.wrist) - inst0[1]), abs=1e-9)
        assert float(sol.yaw) == pytest.approx(inst0[2] + s * (float(target.yaw) - inst0[2]), abs=1e-9)
        # no jump of the roll on the way (the target's roll is the one nearest the start's)
        assert abs(float(sol.roll) - roll_prev) < 0.5 * np.pi
        roll_prev = float(sol.roll)
    assert roll_prev == pytest.approx(float(target.roll), abs=1e-9)


def test_a_roll_of_more_than_half_a_turn_goes_the_way_the_target_says() -> None:
    T_0_F0, inst0, _, _ = _pair(1)
    # the same shaft and wrist, the roll wheel 200 degrees further: the trocar's roll nearest the hint
    B = instrument_pose_from_joints(T_0_F0, inst0[0] + np.radians(200.0), inst0[1], inst0[2], G)
    target = trocar_from_virtual(B, P, G, roll_hint=float(inst0[0]) + np.radians(200.0))
    way = PortInterpolation.between(T_0_F0, inst0, target, B, P, G)
    assert way.twist == pytest.approx(np.radians(200.0), abs=1e-9)
    assert way.swing == pytest.approx(0.0, abs=1e-9)


def test_a_start_a_little_off_the_port_is_turned_onto_it() -> None:
    T_0_F0, inst0, _, B = _pair(2)
    off = T_0_F0.copy()
    off[:3, 3] += 0.001 * T_0_F0[:3, 0]  # the flange 1 mm sideways: the axis passes the port 1 mm off
    assert _axis_distance(off) > 0.9e-3
    target = trocar_from_virtual(B, P, G, roll_hint=float(inst0[0]))
    way = PortInterpolation.between(off, inst0, target, B, P, G)
    S0 = way.shaft_frame(0.0)
    assert _axis_distance(S0) < 1e-12
    L0 = off[:3, 3] + G.shaft_length * off[:3, 2]
    np.testing.assert_allclose(S0[:3, 3] + G.shaft_length * S0[:3, 2], L0, atol=1e-12)  # the same wrist joint


def test_a_start_whose_wrist_is_not_past_the_port_is_refused() -> None:
    T_0_F0, inst0, _, B = _pair(3)
    above = T_0_F0.copy()
    above[:3, 3] -= 0.5 * T_0_F0[:3, 2]  # pulled back half a metre along the shaft
    target = trocar_from_virtual(B, P, G)
    with pytest.raises(InvalidInput) as info:
        PortInterpolation.between(above, inst0, target, B, P, G)
    assert info.value.field == "q0"
