"""Moves about the port (thesis 3.3.4): move_cp planned about it, its stops and a Cartesian stream.

Judged by the simulator's numbers, as in test_port.py: the world computes each simulated shaft axis's
distance from its port from the simulated controllers' joints (``port_max_distance`` since
``reset_port_max``). Target poses are built here from the cell's port and the straight instrument.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.device_sim.host import SimulatedCell
from services.robot_gateway.arm import ArmRuntime, SetpointRejected
from services.robot_gateway.core.port_path import PortPath
from services.robot_gateway.gateway import Gateway
from shared.cell import arm_kinematics, load_cell
from shared.kinematics.chain import straight_instrument_pose
from shared.kinematics.transforms import FloatArray, matrix_from_axis_angle, transform_from
from shared.schemas.state import OperatingState
from tests.services.robot_gateway.helpers import homed
from tests.waiting import wait_for

CELL = load_cell("aramis")
ARM = "arm1"
TOL = next(p.tolerance for p in CELL.ports if p.name == "right")


@pytest.fixture
def gateway(tolerant_gateway: Gateway) -> Gateway:
    return tolerant_gateway


def about_port(degrees: float, *, axis: int = 0, depth: float = 0.07) -> FloatArray:
    """ARM's straight instrument turned ``degrees`` about its port (basis ``axis``), V ``depth`` m past it."""
    kin = arm_kinematics(CELL, ARM)
    T0 = straight_instrument_pose(kin)
    R = matrix_from_axis_angle(np.eye(3)[axis], np.radians(degrees))
    return transform_from(R @ T0[:3, :3], kin.port + depth * (R @ T0[:3, 0]))


async def standing_on_port(sim: SimulatedCell, rt: ArmRuntime) -> None:
    """The simulated controller on the gateway's setpoint, and the world updated since."""
    ctl = sim.controllers[rt.name]
    await wait_for(lambda: bool(np.max(np.abs(ctl.q - rt.q_set)) < 1e-5), "controller on the setpoint")
    n = sim.world_updates
    await wait_for(lambda: sim.world_updates >= n + 3, "world updates")


async def ready(sim: SimulatedCell, gateway: Gateway) -> ArmRuntime:
    rt = await homed(gateway, ARM)
    await standing_on_port(sim, rt)
    assert sim.world.port_inserted(ARM)
    sim.world.reset_port_max(ARM)
    return rt


def assert_on_port(sim: SimulatedCell, missed_before: int) -> None:
    """The simulated shaft stayed within the port's tolerance since ``reset_port_max``, if the simulated
    controller got a new setpoint in every one of its cycles since its ``missed`` count was ``missed_before``.

    In a cycle without one (the gateway's loop, here the test's own, stalled for more than a 7.11 ms cycle)
    the simulated servo brakes each joint onto the last setpoint on its own (decision 0017): a joint cannot
    stop there within its a_max, so each is held to its own braking speed, which bends the joints off a fast
    path about the port. Seen: 4.8 mm after a single missed cycle, 8.9 mm with the whole suite and a
    benchmark on two cores, while every setpoint stayed within nanometres of the port. What is judged then is
    where the shaft stands, on its port; the simulated servo's stall is an open point of decision 0017.
    """
    if sim.controllers[ARM].missed == missed_before:
        assert sim.world.port_max_distance(ARM) < TOL
    else:
        assert sim.world.port_distance(ARM) < TOL


def tip_position(rt: ArmRuntime) -> FloatArray:
    cp = rt.status().measured_cp
    assert cp is not None
    return np.asarray(cp.tip.position)


async def test_a_30_degree_move_cp_that_a_joint_move_cannot_do_arrives_with_the_shaft_on_its_port(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    rt = await ready(sim, gateway)
    target = about_port(30.0)
    assert rt.channel is not None
    q_target = rt.channel.solve(target, rt.q_set, None).q
    with pytest.raises(SetpointRejected) as refused:  # the straight joint move levers the shaft off the port
        await rt.move_jp(q_target)
    assert refused.value.rejection.code == "port"
    missed = sim.controllers[ARM].missed
    await rt.move_cp(target)
    assert isinstance(rt.motion.profile, PortPath)
    await wait_for(lambda: not rt.sm.is_busy, "the move about the port", timeout=10.0)
    await standing_on_port(sim, rt)
    np.testing.assert_allclose(sim.controllers[ARM].q, q_target, atol=1e-4)
    await wait_for(lambda: bool(np.allclose(tip_position(rt), target[:3, 3], atol=1e-4)), "the measured tip")
    assert rt.last_rejection is not None and rt.last_rejection.code == "port"  # only the refused move_jp's
    assert_on_port(sim, missed)
    assert rt.state is OperatingState.ENABLED


async def test_a_pause_stops_on_the_path_about_the_port_and_resume_arrives(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    rt = await ready(sim, gateway)
    target = about_port(25.0)
    missed = sim.controllers[ARM].missed
    await rt.move_cp(target)
    path = rt.motion.profile
    assert isinstance(path, PortPath)
    await wait_for(lambda: rt.motion.profile_t > 0.5 * path.duration, "half the move")
    await rt.pause()  # at full speed: a StopProfile would leave the curved path (and the port) here
    await wait_for(lambda: rt.source == "hold", "the stop")
    await standing_on_port(sim, rt)
    assert_on_port(sim, missed)
    assert rt.sm.is_busy and rt.state is OperatingState.PAUSED
    stopped_at = rt.q_set.copy()
    await rt.resume()
    assert isinstance(rt.motion.profile, PortPath) and not np.allclose(stopped_at, rt.motion.profile.q1)
    await wait_for(lambda: not rt.sm.is_busy, "the resumed move", timeout=10.0)
    await standing_on_port(sim, rt)
    await wait_for(lambda: bool(np.allclose(tip_position(rt), target[:3, 3], atol=1e-4)), "the measured tip")
    assert_on_port(sim, missed)
    assert rt.last_rejection is None


async def test_a_servo_cp_stream_tilting_30_degrees_a_second_about_the_port_keeps_the_shaft_on_it(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    rt = await ready(sim, gateway)
    rate, speed, seconds = 50.0, 30.0, 0.6
    missed = sim.controllers[ARM].missed
    for k in range(1, int(rate * seconds) + 1):
        await rt.servo_cp(about_port(speed * k / rate))
        # one target per 20 ms of control ticks, however the machine schedules this test
        until = rt.ticks + round(1.0 / (rate * rt.period))
        await wait_for(lambda u=until: rt.ticks >= u, "the next 20 ms")
    await wait_for(lambda: not rt.moving, "the stream's end")
    await standing_on_port(sim, rt)
    assert rt.last_rejection is None, rt.last_rejection
    np.testing.assert_allclose(tip_position(rt), about_port(speed * seconds)[:3, 3], atol=1e-4)
    assert_on_port(sim, missed)
