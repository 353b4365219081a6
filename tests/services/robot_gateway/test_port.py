"""The port constraint (thesis 3.3.4) end to end: the gateway against the simulated ARAMIS cell.

The constraint is judged by the simulator's numbers: the world model computes the distance of
each simulated shaft axis from its port with its own kinematics of the simulated controllers'
joints (``sim.world.port_distance``, the largest since ``reset_port_max``). Tolerances come from
the cell file; joint targets from the trocar and robot IK, never from the gateway's port check.
"""

from __future__ import annotations

import re
from pathlib import Path

import httpx
import numpy as np
import pytest

from services.device_sim.host import SimulatedCell
from services.robot_gateway.arm import ArmRuntime, SetpointRejected
from services.robot_gateway.gateway import Gateway
from services.robot_gateway.settings import GatewaySettings
from shared.cell import arm_kinematics, load_cell
from shared.kinematics.chain import flange_pose_from_arm_joints, straight_instrument_pose
from shared.kinematics.robots import joints_from_pose
from shared.kinematics.transforms import matrix_from_axis_angle, transform_from
from shared.schemas.state import CommandRejection, OperatingState
from tests.services.robot_gateway.helpers import homed, served, tilted_about_port
from tests.waiting import wait_for

CELL = load_cell("aramis")
#: The cell file's tolerance of the assistant port (arm3) and of the right port (arm1), m.
TOL3 = next(p.tolerance for p in CELL.ports if p.name == "assistant")
TOL1 = next(p.tolerance for p in CELL.ports if p.name == "right")
#: What a stop after a refused stream step may add to the simulated distance, m: the braking path's bend off
#: the judged end (second order, ~0.03 mm at these speeds), the simulated controller's command filter cutting
#: the corner of the setpoint path and its joints settling on the stop each on its own, and the world's 100 Hz
#: sampling. Half a millimetre, a quarter of the tolerance.
STOP_MARGIN = 0.0005


@pytest.fixture
def gateway(tolerant_gateway: Gateway) -> Gateway:
    return tolerant_gateway


async def ticks(rt: ArmRuntime, n: int) -> None:
    start = rt.ticks
    await wait_for(lambda: rt.ticks >= start + n, f"{n} control ticks")


async def settled(sim: SimulatedCell, rt: ArmRuntime) -> None:
    ctl = sim.controllers[rt.name]
    await wait_for(lambda: bool(np.max(np.abs(ctl.q - rt.q_set)) < 1e-5), "controller on the setpoint")


async def world_caught_up(sim: SimulatedCell) -> None:
    n = sim.world_updates
    await wait_for(lambda: sim.world_updates >= n + 3, "world updates")


async def test_the_issues_move_jp_to_zero_on_arm3_is_refused_and_nothing_moves(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    rt = await homed(gateway, "arm3")
    await settled(sim, rt)
    await world_caught_up(sim)
    assert sim.world.port_inserted("arm3") and sim.world.port_distance("arm3") < TOL3
    sim.world.reset_port_max("arm3")
    before = sim.controllers["arm3"].q.copy()
    with pytest.raises(SetpointRejected) as info:
        await rt.move_jp(np.zeros(6))
    rejection = info.value.rejection
    assert rejection.code == "port"
    m = re.search(
        r"at t = ([0-9.]+) s of the ([0-9.]+) s move.* ([0-9.]+) mm from the port 'assistant'", rejection.reason
    )
    assert m, rejection.reason
    t, duration, mm = (float(g) for g in m.groups())
    assert 0.0 < t < duration and mm > TOL3 * 1e3
    assert not rt.sm.is_busy and rt.source == "hold"
    await ticks(rt, 30)
    await world_caught_up(sim)
    np.testing.assert_allclose(sim.controllers["arm3"].q, before, atol=1e-6)  # the controller never moved
    assert sim.world.port_max_distance("arm3") < TOL3
    port = rt.status().port
    assert port.inserted is True and port.tolerance == TOL3 and port.port == "assistant"


async def test_the_rest_api_answers_422_naming_time_and_distance(sim: SimulatedCell, tmp_path: Path) -> None:
    async with served(GatewaySettings(data_dir=tmp_path, robot_gateway_port=0), sim.cell) as url:
        async with httpx.AsyncClient(base_url=url, timeout=10.0) as client:
            assert (await client.post("/api/arms/arm3/enable")).status_code == 200
            assert (await client.post("/api/arms/arm3/home")).status_code == 200
            r = await client.post("/api/arms/arm3/move_jp", json={"position": [0.0] * 6})
            assert r.status_code == 422, r.text
            body = r.json()
            assert body["error"] == "port"
            assert re.search(r"t = [0-9.]+ s .* [0-9.]+ mm", body["rejection"]["reason"]), body
            state = (await client.get("/api/arms/arm3")).json()
            assert state["port"]["inserted"] is True and state["port"]["distance"] < TOL3
            assert state["is_busy"] is False


async def _moved_about_the_port(sim: SimulatedCell, gateway: Gateway) -> ArmRuntime:
    """arm1 homed, the port's largest distance reset, then move_cp 4 deg about the port and 1 cm deeper."""
    rt = await homed(gateway, "arm1")
    await settled(sim, rt)
    await world_caught_up(sim)
    sim.world.reset_port_max("arm1")
    kin = arm_kinematics(CELL, "arm1")
    T0 = straight_instrument_pose(kin)
    R = matrix_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(4.0))
    T = transform_from(R @ T0[:3, :3], kin.port + 0.08 * (R @ T0[:3, 0]))
    await rt.move_cp(T)
    await wait_for(lambda: not rt.sm.is_busy, "the Cartesian move")
    return rt


async def test_cartesian_and_joint_moves_about_the_port_pass_and_stay_on_it(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    rt = await _moved_about_the_port(sim, gateway)
    target = tilted_about_port("arm1", -4.0, axis="x", depth=0.06)
    await rt.move_jp(target)
    await wait_for(lambda: not rt.sm.is_busy, "the joint move")
    await settled(sim, rt)
    await world_caught_up(sim)
    np.testing.assert_allclose(sim.controllers["arm1"].q, target, atol=1e-5)
    assert sim.world.port_inserted("arm1")
    assert sim.world.port_distance("arm1") < TOL1  # standing: the simulator's joints on the port
    assert rt.last_rejection is None
    # On the way: see the next test.


async def test_the_simulated_joints_stay_on_the_port_during_a_move_about_it(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    """The setpoints of the 4 degree move pass within 0.6 mm of the port; the simulated controller follows
    them on their joint-space path (services/device_sim/servo.py), so its shaft does too, on the way."""
    rt = await _moved_about_the_port(sim, gateway)
    await settled(sim, rt)
    await world_caught_up(sim)
    assert sim.world.port_max_distance("arm1") < TOL1


async def test_a_stream_that_levers_the_shaft_off_its_port_is_stopped_under_control(
    sim: SimulatedCell, gateway: Gateway, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A coarse stream: every target is on the port, but the tracked joint-space way between two of them
    is not; the tick refuses the step that would leave the port and the arm stops under control."""
    rt = await homed(gateway, "arm1")
    await settled(sim, rt)
    await world_caught_up(sim)
    sim.world.reset_port_max("arm1")
    published: list[CommandRejection] = []
    monkeypatch.setattr(gateway, "emit_rejection", published.append)
    far = tilted_about_port("arm1", 12.0, axis="z")
    await rt.servo_jp(far)  # the target itself is on the port: accepted
    await wait_for(lambda: bool(published), "the tick's refusal", timeout=5.0)
    assert published[0].source == "tick" and published[0].code == "port"
    await wait_for(lambda: rt.source == "hold", "the controlled stop")
    assert rt.state is OperatingState.ENABLED  # a stop, not a fault
    assert np.max(np.abs(rt.q_set - far)) > 1e-3  # stopped on the way, not at the target
    await settled(sim, rt)
    await world_caught_up(sim)
    assert sim.world.port_max_distance("arm1") < TOL1 + STOP_MARGIN
    assert rt.status().port.distance < TOL1 + STOP_MARGIN


async def test_a_stream_target_off_the_port_is_refused_and_the_arm_stays_on_it(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    rt = await homed(gateway, "arm1")
    await settled(sim, rt)
    await world_caught_up(sim)
    sim.world.reset_port_max("arm1")
    q = rt.q_set.copy()
    refused = None
    for _ in range(400):  # J1 alone swings the shaft sideways through the incision: a drifting stream
        q[0] += 2e-4
        try:
            await rt.servo_jp(q)
        except SetpointRejected as exc:
            refused = exc.rejection
            break
        await ticks(rt, 1)
    assert refused is not None and refused.code == "port" and "the target" in refused.reason
    await wait_for(lambda: rt.source == "hold", "the stream to end")
    await settled(sim, rt)
    await world_caught_up(sim)
    assert sim.world.port_max_distance("arm1") < TOL1 + STOP_MARGIN


async def test_with_the_tip_above_its_port_a_joint_move_is_free_and_the_state_says_not_inserted(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    rt = await homed(gateway, "arm3")
    kin = arm_kinematics(CELL, "arm3")
    # Out along the shaft in three moves of 4.5 cm (one move of 13.5 cm would bend off the axis too far):
    # the tip, 8.5 cm past the port at home (V at 7 cm, the jaw 1.5 cm), ends 5 cm above it.
    T = flange_pose_from_arm_joints(kin, rt.q_set)
    for k in (1, 2, 3):
        back = T.copy()
        back[:3, 3] -= 0.045 * k * T[:3, 2]
        await rt.move_jp(joints_from_pose(kin.robot, kin.T_R_0 @ back, q_ref=rt.q_set))
        await wait_for(lambda: not rt.sm.is_busy, f"retraction {k}")
    await settled(sim, rt)
    await world_caught_up(sim)
    port = rt.status().port
    assert port.inserted is False and port.depth < -0.04
    assert not sim.world.port_inserted("arm3")
    swing = rt.q_set + np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])  # sideways: refused while inserted
    await rt.move_jp(swing)
    await wait_for(lambda: not rt.sm.is_busy, "the swing")
    await settled(sim, rt)
    await world_caught_up(sim)
    np.testing.assert_allclose(sim.controllers["arm3"].q, swing, atol=1e-5)
    assert rt.status().port.inserted is False and not sim.world.port_inserted("arm3")
    assert sim.world.port_distance("arm3") > 0.05  # far off the port: the constraint was lifted
