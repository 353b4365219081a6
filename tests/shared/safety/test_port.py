"""PortGuard against dense sampling of the reference chain: its segment bound holds and its kernel agrees."""

from __future__ import annotations

import numpy as np

from shared.cell import arm_kinematics, home_postures, load_cell
from shared.kinematics.chain import ArmKinematics, flange_pose_from_arm_joints
from shared.safety.port import PortGuard

CELL = load_cell("aramis")


def _distance(kin: ArmKinematics, Q: np.ndarray) -> np.ndarray:
    """Distance of the shaft axis from the port for joints Q (N, 6), by the reference chain, m."""
    T = flange_pose_from_arm_joints(kin, Q)
    r = kin.port - T[:, :3, 3]
    z = T[:, :3, 2]
    return np.linalg.norm(r - np.sum(r * z, axis=1, keepdims=True) * z, axis=1)


def test_the_compiled_shaft_numbers_agree_with_the_reference_chain() -> None:
    kin = arm_kinematics(CELL, "arm1")
    guard = PortGuard(kin, "right")
    rng = np.random.default_rng(3)
    Q = home_postures(CELL)["arm1"][0] + rng.uniform(-0.3, 0.3, (200, 6))
    d_ref, s_ref = guard.shaft_batch(Q)
    np.testing.assert_allclose(d_ref, _distance(kin, Q), atol=1e-12)
    for q, d, s in zip(Q, d_ref, s_ref, strict=True):
        np.testing.assert_allclose(guard.shaft(q), (d, s), atol=1e-12)
    d_rows, s_rows = guard.shaft_rows(Q)  # a planned path's numbers: the same compiled arithmetic, row by row
    assert np.array_equal(d_rows, [guard.shaft(q)[0] for q in Q])
    np.testing.assert_allclose(s_rows, s_ref, atol=1e-12)


def test_a_step_passes_only_if_no_point_of_its_segment_leaves_the_tolerance() -> None:
    """Random steps of up to the cell's velocity limits near the port: a passed step never has a densely
    sampled point beyond the tolerance, and a step whose dense maximum is beyond it never passes."""
    kin = arm_kinematics(CELL, "arm1")
    guard = PortGuard(kin, "right")
    home = home_postures(CELL)["arm1"][0]
    step_max = np.radians([60, 60, 60, 90, 90, 120]) * 0.003
    rng = np.random.default_rng(11)
    passed = refused = 0
    for _ in range(300):
        q_a = home + rng.uniform(-1.0, 1.0, 6) * np.array([4e-3, 4e-3, 4e-3, 4e-3, 4e-3, 0.0])
        q_b = q_a + rng.uniform(-1.0, 1.0, 6) * step_max
        dense = _distance(kin, q_a + np.linspace(0.0, 1.0, 201)[:, None] * (q_b - q_a))
        rejection = guard.check_step(q_a, q_b)
        if rejection is None:
            passed += 1
            start = _distance(kin, q_a[None])[0]
            assert dense.max() <= max(guard.tolerance, start) + 1e-12
        else:
            refused += 1
            assert rejection.code == "port"
        if dense.max() > max(guard.tolerance, dense[0]) + 1e-9:
            assert rejection is not None
    assert passed > 20 and refused > 20  # both outcomes were exercised
