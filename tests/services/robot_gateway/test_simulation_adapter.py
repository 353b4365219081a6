"""The simulation-only robot: setpoints become measured one cycle later; nothing moves unless active."""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_gateway.adapters.base import Lifecycle, RobotInterface, Status
from services.robot_gateway.adapters.simulation import SimulationOnlyRobot
from shared.errors import StateConflict


async def test_follows_the_setpoint_one_cycle_later() -> None:
    robot = SimulationOnlyRobot("arm1", np.zeros(6))
    assert isinstance(robot, RobotInterface)
    await robot.configure()
    await robot.activate()
    assert robot.write(0.0, 0.003, np.full(6, 0.1)) is Status.OK
    r = robot.read(0.003, 0.003)
    assert r.fresh and r.counter == 1
    np.testing.assert_array_equal(r.position, np.full(6, 0.1))
    r = robot.read(0.006, 0.003)
    assert not r.fresh and r.missed == 1


async def test_refuses_bad_or_early_commands() -> None:
    robot = SimulationOnlyRobot("arm1", np.zeros(6))
    assert robot.write(0.0, 0.003, np.ones(6)) is Status.NOT_ACTIVE
    await robot.configure()
    assert robot.write(0.0, 0.003, np.ones(6)) is Status.NOT_ACTIVE
    await robot.activate()
    assert robot.write(0.0, 0.003, np.array([0, 0, np.nan, 0, 0, 0])) is Status.INVALID
    assert robot.write(0.0, 0.003, np.ones(5)) is Status.INVALID
    np.testing.assert_array_equal(robot.read(0.0, 0.003).position, np.zeros(6))
    await robot.deactivate()
    assert robot.lifecycle is Lifecycle.INACTIVE
    await robot.shutdown()
    with pytest.raises(StateConflict):
        await robot.configure()
