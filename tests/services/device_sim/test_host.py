"""The whole simulated cell in one process, driven through the gateway's adapters over real sockets and CAN.

The end-to-end force path: an instrument pushed into the tissue through the MELFA
real-time channel makes the world model press back, the amplifier turns that into
counts on the CAN bus, and the force adapter's counts, calibrated and rotated with
the flange pose (thesis 3.3.5), give back the lateral part of the contact force.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable

import httpx
import numpy as np
import pytest

from services.device_sim.host import SimulatedCell
from services.device_sim.main import create_app
from services.device_sim.settings import DeviceSimSettings
from services.robot_gateway.adapters.force import CanForceAdapter
from services.robot_gateway.adapters.melfa import MelfaAdapter
from services.robot_gateway.adapters.switches import CanSwitchAdapter
from shared.cell import arm_kinematics, home_postures, load_cell
from shared.kinematics.chain import (
    arm_joints_from_instrument_pose,
    flange_pose_from_arm_joints,
    straight_instrument_pose,
)
from shared.kinematics.forces import basis_force_from_gauge, gauge_forces_from_counts


async def _until(predicate: Callable[[], bool], timeout: float = 5.0, what: str = "condition") -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.005)


@pytest.fixture
async def sim(tmp_path) -> AsyncIterator[SimulatedCell]:  # type: ignore[no-untyped-def]
    settings = DeviceSimSettings(data_dir=tmp_path)
    cell = SimulatedCell(load_cell("aramis"), settings, ephemeral=True)
    await cell.start()
    try:
        yield cell
    finally:
        await cell.stop()


async def test_every_device_of_the_cell_runs_on_its_own_port(sim: SimulatedCell) -> None:
    file_cell = load_cell("aramis")
    assert set(sim.controllers) == {"arm1", "arm2", "arm3", "arm4"}
    assert set(sim.drives) == set(sim.amplifiers) == {"arm1", "arm2", "arm3"}
    ports = set()
    for arm in sim.cell.arms:
        ctl = sim.controllers[arm.name]
        assert arm.controller.port == ctl.address[1]  # type: ignore[union-attr]
        assert arm.controller.realtime_port == ctl.realtime_address[1]  # type: ignore[union-attr]
        ports |= {arm.controller.port, arm.controller.realtime_port}
    assert len(ports) == 8
    # Ephemeral: nothing on the configured lab ports, a private CAN bus.
    assert not ports & {a.controller.port for a in file_cell.arms}
    assert sim.cell.can.port != file_cell.can.port
    assert sim.world_updates > 0 or await _wait_updates(sim)


async def _wait_updates(sim: SimulatedCell) -> bool:
    await _until(lambda: sim.world_updates > 0, what="a world update")
    return True


async def _stream(adapter: MelfaAdapter, q_from: np.ndarray, q_to: np.ndarray, seconds: float) -> None:
    """Stream a straight joint-space ramp at the gateway's 3 ms cadence, then hold the end."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    while True:
        s = min(1.0, (loop.time() - t0) / seconds)
        assert adapter.write(0.0, 0.003, q_from + s * (q_to - q_from)).name == "OK"
        if s >= 1.0:
            return
        await asyncio.sleep(0.003)


async def test_pressing_into_the_tissue_reaches_the_force_adapter(sim: SimulatedCell) -> None:
    cell = sim.cell
    arm = cell.arm("arm1")
    kin = arm_kinematics(cell, "arm1")
    tissue_y = cell.world.tissue.point[1]  # type: ignore[union-attr]
    q_home, inst_home = home_postures(cell)["arm1"]

    # The tip (V plus the jaw along x_V, the shaft) 4 mm inside the tissue, pushed along the shaft.
    T = straight_instrument_pose(kin)
    shaft = T[:3, 0]
    tip_y = T[1, 3] + arm.instrument.jaw_length * shaft[1]  # type: ignore[union-attr]
    T_in = straight_instrument_pose(kin, depth=0.07 + (tissue_y - 0.004 - tip_y) / shaft[1])
    q_in = arm_joints_from_instrument_pose(kin, T_in, q_ref=q_home).q

    robot = MelfaAdapter.from_arm(arm)
    force = CanForceAdapter.from_config("arm1", arm.instrument.force_sensor, cell.can)  # type: ignore[union-attr]
    await robot.configure()
    await force.configure()
    await robot.activate()
    await force.activate()
    try:
        await _stream(robot, q_home, q_in, seconds=1.0)
        ctl = sim.controllers["arm1"]
        # Keep the MXT watchdog fed while the servo settles.
        for _ in range(1000):
            robot.write(0.0, 0.003, q_in)
            await asyncio.sleep(0.003)
            if np.max(np.abs(ctl.q - q_in)) < 1e-6:
                break
        np.testing.assert_allclose(ctl.q, q_in, atol=1e-6)
        await _until(lambda: sim.world.state()["arms"]["arm1"]["contact"], what="contact")
        force.read(0.0, 0.003)  # discard what came before the contact settled
        samples = []
        for _ in range(60):
            robot.write(0.0, 0.003, q_in)
            await asyncio.sleep(0.005)
            r = force.read(0.0, 0.005)
            samples.append(r.counts.copy())
        counts = np.concatenate(samples)
        assert len(counts) > 100  # at 1220 values/s over ~0.3 s
        sensor = arm.instrument.force_sensor  # type: ignore[union-attr]
        f_G = gauge_forces_from_counts(counts.mean(axis=0), sensor.gain, np.zeros(2))
        T_0_F = flange_pose_from_arm_joints(kin, robot.read(0.0, 0.003).position)
        f_0 = basis_force_from_gauge(f_G, T_0_F, shaft_roll=inst_home[0], gauge_mount_angle=sensor.gauge_mount_angle)

        # Expected from the physics, not from the world model: a spring of stiffness k pressed
        # 4 mm pushes back along the tissue normal; the gauges see its part across the shaft.
        k = cell.world.tissue.stiffness  # type: ignore[union-attr]
        normal = np.asarray(cell.world.tissue.normal)  # type: ignore[union-attr]
        f_true = k * 0.004 * normal
        z_F = T_0_F[:3, 2]
        f_lateral = f_true - (f_true @ z_F) * z_F
        # Tolerance: the amplifier's noise, drift and wire disturbance are a few counts (2.5e-4 N each).
        np.testing.assert_allclose(f_0, f_lateral, atol=0.05)
        assert np.linalg.norm(f_lateral) > 0.3
    finally:
        await force.shutdown()
        await robot.deactivate()
        await robot.shutdown()


async def test_control_api_steps_on_foot_switches_and_injects_faults(sim: SimulatedCell) -> None:
    app = create_app(DeviceSimSettings())
    app.state.cell = sim  # the lifespan is not run: the fixture's cell serves the routes
    switches = CanSwitchAdapter.from_config("switches", sim.cell.switches, sim.cell.can)
    await switches.configure()
    await switches.activate()
    transport = httpx.ASGITransport(app=app)
    try:
        async with httpx.AsyncClient(transport=transport, base_url="http://sim") as client:
            await _until(lambda: switches.read(0, 0).status.name == "OK", what="the switch box")
            assert not switches.read(0, 0).states["clutch"]
            r = await client.put("/api/switches/clutch", json={"pressed": True})
            assert r.status_code == 200 and r.json()["clutch"] is True
            await _until(lambda: switches.read(0, 0).states["clutch"], what="clutch on the bus")

            r = await client.put("/api/switches/sneeze", json={"pressed": True})
            assert r.status_code == 422 and r.json()["field"] == "switch"
            r = await client.patch("/api/devices/arm1.controller/faults", json={"drop_next": 3, "delay": 0.01})
            assert r.status_code == 200 and r.json()["drop_next"] == 3
            assert sim.controllers["arm1"].faults.delay == 0.01
            r = await client.patch("/api/devices/arm1.controller/faults", json={"drop_rate": 2.0})
            assert r.status_code == 422 and "drop_rate" in r.text
            assert sim.controllers["arm1"].faults.drop_rate == 0.0  # a rejected patch changes nothing
            r = await client.patch("/api/devices/arm1.drives/faults", json={"deaf": True})
            assert r.status_code == 200 and sim.drives["arm1"].faults.deaf
            r = await client.delete("/api/devices/arm1.drives/faults")
            assert r.json()["deaf"] is False and not sim.drives["arm1"].faults.deaf
            r = await client.post("/api/controllers/arm1/joint_limit_alarm", json={"joint": 7})
            assert r.status_code == 422 and sim.controllers["arm1"].alarm is None
            r = await client.post("/api/controllers/arm1/joint_limit_alarm", json={"joint": 2})
            assert r.status_code == 200 and r.json()["alarm"]["message"].endswith("J2"), r.text
            r = await client.get("/api/devices/arm9.controller/events")
            assert r.status_code == 404 and r.json()["field"] == "device"
            r = await client.get("/api/cell")
            assert r.json()["arms"][0]["controller"]["port"] == sim.controllers["arm1"].address[1]
            r = await client.get("/api/status")
            assert set(r.json()["devices"]) >= {"arm1.controller", "arm1.drives", "arm1.amplifier", "switches"}
            r = await client.get("/api/devices")  # each listed under the name its routes take
            for device in r.json()["data"]:
                assert (await client.get(f"/api/devices/{device['name']}/events")).status_code == 200, device
    finally:
        await switches.shutdown()


async def test_the_endopar_cell_runs_kuka_rsi_and_leaves_the_staubli_to_simulation(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from services.robot_gateway.adapters.kuka import KukaRsiAdapter

    # A loaded 2-core test machine can stall the loop for longer than 10 RSI cycles; this test is
    # about the cell's wiring, the late-reply stop has its own tests.
    settings = DeviceSimSettings(data_dir=tmp_path, device_sim_rsi_max_late=100)
    sim = SimulatedCell(load_cell("endopar"), settings, ephemeral=True)
    await sim.start()
    try:
        assert set(sim.controllers) == {"kuka_right", "kuka_left"}
        assert sim.unsimulated == ["camera"]
        arm = sim.cell.arm("kuka_right")
        robot = KukaRsiAdapter.from_arm(arm, sensor_port=0)
        await robot.configure()
        await robot.activate()
        q0 = robot.read(0.0, 0.003).position.copy()
        target = q0 + np.radians([2.0, -1.0, 1.0, 0.0, 0.0, 3.0])
        ctl = sim.controllers["kuka_right"]
        for _ in range(2000):
            robot.write(0.0, 0.003, target)
            await asyncio.sleep(0.003)
            if np.max(np.abs(ctl.q - target)) < 1e-6:
                break
        np.testing.assert_allclose(ctl.q, target, atol=1e-6)
        await _until(lambda: np.allclose(robot.read(0.0, 0.003).position, target, atol=1e-5), what="RSI feedback")
        await robot.deactivate()
        await robot.shutdown()
    finally:
        await sim.stop()


async def test_fault_numbers_must_be_json_numbers_in_range(sim: SimulatedCell) -> None:
    app = create_app(DeviceSimSettings())
    app.state.cell = sim  # the lifespan is not run: the fixture's cell serves the routes
    url = "/api/devices/arm1.controller/faults"
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://sim") as client:
        for field, bad in [
            ("seed", 2**63),
            ("seed", 2**31),
            ("seed", True),
            ("drop_next", "3"),
            ("drop_next", 1.0),
            ("delay", True),
            ("drop_rate", "0.5"),
        ]:
            r = await client.patch(url, json={field: bad})
            assert r.status_code == 422, (field, bad, r.text)
            assert [e["loc"] for e in r.json()["detail"]] == [["body", field]], (field, bad)
        assert sim.controllers["arm1"].faults.to_dict()["seed"] == 0  # a rejected patch changes nothing
        # a JSON integer is a number: accepted for the float fields
        r = await client.patch(url, json={"delay": 0, "drop_rate": 0, "seed": -7})
        assert r.status_code == 200 and r.json()["delay"] == 0.0 and r.json()["seed"] == -7, r.text
