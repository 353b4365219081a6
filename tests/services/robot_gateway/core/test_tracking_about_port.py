"""A servo_cp stream about the port, tracked tick by tick as the gateway's stream does, judged by the port.

The stream: the poses of the straight home instrument turning about the port at a constant rate, each solved
to joints nearest the previous one (as servo_cp does), sent at 50 or 100 Hz; every 3 ms tick the filter
continues from the written setpoint towards the newest target. Each written step is judged by
PortGuard.check_step and the stop after it by PortGuard.check_stop, as the tick judges a stream's step.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_gateway.core.motion import SynchronizedTrackingFilter, TrackingFilter
from shared.cell import arm_kinematics, home_postures, load_cell
from shared.kinematics.chain import arm_joints_from_instrument_pose, straight_instrument_pose
from shared.kinematics.transforms import matrix_from_axis_angle, transform_from
from shared.safety.checks import SetpointGuard
from shared.safety.port import PortGuard

CELL = load_cell("aramis")
KIN = arm_kinematics(CELL, "arm1")
CONFIG = CELL.arm("arm1")
V = np.asarray(CONFIG.max_joint_velocity, dtype=np.float64)
A = np.asarray(CONFIG.max_joint_acceleration, dtype=np.float64)
DT = 0.003
HOME = home_postures(CELL)["arm1"][0]


def stream_targets(rate_deg: float, hz: float, axis: str, total_deg: float) -> list[np.ndarray]:
    T0 = straight_instrument_pose(KIN)
    out, q = [], HOME
    for k in range(int(np.ceil(total_deg / rate_deg * hz)) + 1):
        deg = min(rate_deg * k / hz, total_deg)
        R = matrix_from_axis_angle(np.eye(3)["xyz".index(axis)], np.radians(deg))
        T = transform_from(R @ T0[:3, :3], KIN.port + 0.07 * (R @ T0[:3, 0]))
        q = arm_joints_from_instrument_pose(KIN, T, q_ref=q).q
        out.append(q)
    return out


def track(cls: type[TrackingFilter], targets: list[np.ndarray], hz: float) -> tuple[float, int]:
    """The largest segment bound of the written steps (m) and how many steps the tick would refuse."""
    port = PortGuard(KIN, "right")
    guard = SetpointGuard(CONFIG.robot.joint_limits, V, A, DT)
    f = cls(HOME, V, A, DT)
    q_set, v_set = HOME.copy(), np.zeros(6)
    worst, refused = 0.0, 0
    for i in range(1, int((len(targets) / hz + 0.5) / DT)):
        goal = targets[min(int(i * DT * hz), len(targets) - 1)]
        f.q, f.v = q_set, v_set
        q, _ = f.advance(goal)
        q = q.copy()
        assert guard.check(q, q_set, v_set) is None
        worst = max(worst, port.segment_bound(q_set, q)[2])
        v = (q - q_set) / DT
        T = float(np.max(np.abs(v) / A))
        if port.check_step(q_set, q) is not None or (
            T > 0.0 and port.check_stop(q_set, q, q + 0.5 * T * v) is not None
        ):
            refused += 1
        q_set, v_set = q, v
    np.testing.assert_array_equal(q_set, targets[-1])
    return worst, refused


@pytest.mark.parametrize("hz", [50.0, 100.0])
@pytest.mark.parametrize("axis", ["x", "z"])
def test_a_30_degree_per_second_stream_about_the_port_stays_on_it_when_synchronized(hz: float, axis: str) -> None:
    targets = stream_targets(30.0, hz, axis, 15.0)
    worst, refused = track(SynchronizedTrackingFilter, targets, hz)
    assert refused == 0 and worst < 0.5 * KIN.port_tolerance
    # joint by joint, the same stream takes the shaft off the port and the tick refuses its steps
    worst, refused = track(TrackingFilter, targets, hz)
    assert refused > 0 and worst > 2.0 * KIN.port_tolerance
