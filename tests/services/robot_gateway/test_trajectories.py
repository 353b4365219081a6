"""Planned multi-arm trajectories against the simulated ARAMIS cell over the controllers' real sockets.

The trajectories are built here (quintic rest-to-rest motions, most of them of J6, which turns the
instrument about its own shaft: the inserted instruments stay on their ports). What reached the
controllers is the simulated controllers' own: every MOVE datagram they took is kept by the test (a
wrapper around the controller's datagram handler), their logs count refusals and alarms. Expected values
come from the samples and the cell file, never from the gateway's arithmetic.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from services.device_sim.host import SimulatedCell
from services.device_sim.melfa import MelfaController
from services.robot_gateway.arm import ArmRuntime
from services.robot_gateway.gateway import Gateway
from services.robot_gateway.settings import GatewaySettings
from services.robot_gateway.trajectory import TrajectoryRejected, TrajectoryRun
from shared.cell import load_cell
from shared.errors import InvalidInput, NotFound, StateConflict
from shared.schemas.state import OperatingState
from tests.services.robot_gateway.conftest import SimProcess
from tests.services.robot_gateway.helpers import homed, served
from tests.services.robot_gateway.test_gateway import colliding_arm1_posture
from tests.waiting import wait_for

DT = 0.003
CELL = load_cell("aramis")
#: The MXT wire carries single precision.
WIRE = 2e-6


def quintic(q0: np.ndarray, q1: np.ndarray, duration: float, *, rest: float = 0.05) -> np.ndarray:
    """Rest-to-rest samples every DT from ``q0`` to ``q1``, ``rest`` s standing at each end; ``q0`` itself first."""
    n = round(duration / DT)
    s = np.linspace(0.0, 1.0, n + 1)
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    Q = q0 + h[:, None] * (q1 - q0)
    pad = round(rest / DT)
    Q = np.vstack([np.repeat(Q[:1], pad, axis=0), Q, np.repeat(Q[-1:], pad, axis=0)])
    Q[0] = q0
    return Q


def roll(rt: ArmRuntime, angle: float, duration: float = 1.2) -> np.ndarray:
    """``rt``'s J6 turned by ``angle`` rad from where it stands (the shaft turns on its port)."""
    return quintic(rt.q_set.copy(), rt.q_set + np.array([0, 0, 0, 0, 0, angle]), duration)


class Received:
    """The joint commands a simulated controller took (every MOVE datagram), in order."""

    def __init__(self, ctl: MelfaController) -> None:
        self.q: list[np.ndarray] = []
        handler = ctl._on_datagram

        def on_datagram(data: bytes, addr: Any, arrival: float) -> None:
            before = len(ctl._moves)
            handler(data, addr, arrival)
            if len(ctl._moves) > before:
                self.q.append(ctl._moves[-1][1].copy())

        ctl._on_datagram = on_datagram  # type: ignore[method-assign]

    def arrived_in_order(self, samples: np.ndarray) -> np.ndarray:
        """Which rows of ``samples`` arrived, matched in order (single precision on the wire): a row that came
        after a later row's match, or never, reads False."""
        got = np.array(self.q)
        out = np.zeros(len(samples), dtype=bool)
        start = 0
        for i, s in enumerate(samples):
            if start >= len(got):
                break
            hits = np.flatnonzero(np.max(np.abs(got[start:] - s), axis=1) < WIRE)
            if len(hits):
                out[i] = True
                start += int(hits[0]) + 1
        return out


@pytest.fixture
async def gateway(sim: SimulatedCell, tmp_path: Path) -> AsyncIterator[Gateway]:
    gw = Gateway(sim.cell, GatewaySettings(data_dir=tmp_path))
    await gw.start()
    try:
        yield gw
    finally:
        await gw.stop()


async def two_arms(gateway: Gateway) -> tuple[ArmRuntime, ArmRuntime]:
    arm1 = await homed(gateway, "arm1")
    arm2 = await homed(gateway, "arm2")
    return arm1, arm2


async def ticks(rt: ArmRuntime, n: int) -> None:
    start = rt.ticks
    await wait_for(lambda: rt.ticks >= start + n, f"{n} control ticks", timeout=5.0 + 0.02 * n)


def on_path(run: TrajectoryRun, arm: str) -> None:
    """Every setpoint the run recorded for ``arm`` is its trajectory at the recorded time (on the path)."""
    rec = run.records[arm].copy()
    traj = run.trajectories[arm]
    for t, q in zip(rec["t"], rec["setpoint"], strict=True):
        np.testing.assert_allclose(q, traj.at(t / DT)[0], rtol=0, atol=1e-12)


async def stands_still(rt: ArmRuntime, n: int = 20) -> np.ndarray:
    await wait_for(lambda: not np.any(rt.v_set), f"{rt.name} at rest")
    q = rt.q_set.copy()
    await ticks(rt, n)
    np.testing.assert_array_equal(rt.q_set, q)
    return q


async def test_a_two_arm_trajectory_plays_every_sample_to_done(sim: SimulatedCell, gateway: Gateway) -> None:
    arm1, arm2 = await two_arms(gateway)
    received = {name: Received(sim.controllers[name]) for name in ("arm1", "arm2")}  # type: ignore[arg-type]
    Q1, Q2 = roll(arm1, 0.6), roll(arm2, -0.5)
    assert arm1.channel is not None
    # the jaw opens by 0.3 rad along the way (within the drives' wheel rate)
    I1 = np.repeat(arm1.channel.joints_set[None], Q1.shape[0], axis=0)
    I1[:, 3] += 0.3 * (Q1[:, 5] - Q1[0, 5]) / 0.6
    status = await gateway.trajectories.start("two rolls", DT, {"arm1": (Q1, I1), "arm2": (Q2, None)})
    assert status.state == "running" and status.arms == ["arm1", "arm2"] and status.id == "t1"
    assert status.duration == pytest.approx((Q1.shape[0] - 1) * DT)
    run = gateway.trajectories.get(status.id)
    for rt in (arm1, arm2):
        s = rt.status()
        assert s.source == "trajectory" and s.trajectory == "t1" and s.is_busy
    # nothing else moves an arm of it meanwhile
    with pytest.raises(StateConflict, match="trajectory t1"):
        await arm1.move_jp(arm1.q_set)
    with pytest.raises(StateConflict, match="trajectory t1"):
        await arm2.servo_jp(arm2.q_set)
    await wait_for(lambda: run.state == "done", "the trajectory done", timeout=10.0)
    assert run.reason is None and run.ended is not None
    for rt, Q in ((arm1, Q1), (arm2, Q2)):
        assert rt.source == "hold" and not rt.sm.is_busy and rt.trajectory is None
        assert rt.state is OperatingState.ENABLED
        np.testing.assert_array_equal(rt.q_set, Q[-1])
        rec = run.records[rt.name].copy()
        # one tick per sample after the first, each the sample itself, at its own time
        np.testing.assert_array_equal(rec["setpoint"], Q[1:])
        np.testing.assert_allclose(rec["t"], np.arange(1, Q.shape[0]) * DT, rtol=0, atol=1e-12)
        # the measured joints follow with a bounded lag: never farther behind than the peak speed covers in
        # 60 ms (the simulated servo's filter, the controller's 7.1 ms cycle, a loaded host), and on the
        # setpoint at the end
        M, S = rec["measured"], rec["setpoint"]
        peak = float(np.max(np.abs(np.diff(Q, axis=0)))) / DT
        assert float(np.max(np.abs(M - S))) < 0.06 * peak
        assert float(np.max(np.abs(M[-1] - S[-1]))) < 0.01 * peak
        # what reached the controller: every sample, in order, and nothing refused or alarmed
        ctl = sim.controllers[rt.name]
        arrived = received[rt.name].arrived_in_order(Q[1:])
        # UDP may lose a datagram on a loaded host (the protocol has no retransmission, the next cycle's
        # command supersedes it): nearly all of them, the last one included, and none out of order
        assert arrived[-1] and arrived.mean() >= 0.99, np.flatnonzero(~arrived)
        assert ctl.log.counts["reject"] == 0 and ctl.log.counts["alarm"] == 0
        await wait_for(lambda c=ctl, q=Q[-1]: bool(np.max(np.abs(c.q - q)) < 1e-5), "on the last sample")  # type: ignore[misc]
        assert rt.last_rejection is None
    inst = run.records["arm1"].copy()["instrument"]
    assert inst is not None and inst.shape == (Q1.shape[0] - 1, 4)
    np.testing.assert_allclose(inst[-1], I1[-1], atol=1e-12)
    assert run.records["arm2"].copy()["instrument"] is not None  # arm2's instrument held, recorded too
    assert gateway.trajectories.list()[0].id == "t1"


async def expect_refused(
    sim: SimulatedCell,
    gateway: Gateway,
    arms: dict[str, tuple[Any, Any]],
    error: type[Exception],
    *,
    field: str,
    period: float = DT,
    check: str | None = None,
    index: Callable[[int], bool] | None = None,
) -> Any:
    """Start ``arms``; the refusal's class and field (and check, and index), and nothing moved."""
    before = {name: rt.q_set.copy() for name, rt in gateway.arms.items()}
    with pytest.raises(error) as info:
        await gateway.trajectories.start("refused", period, arms)
    exc = info.value
    assert getattr(exc, "field", None) == field, exc
    if check is not None:
        assert isinstance(exc, TrajectoryRejected)
        assert exc.details["check"] == check and exc.rejection.code == check, exc
        assert index is not None and index(exc.details["index"]), exc
        assert exc.details["time"] == pytest.approx(exc.details["index"] * DT)
        assert exc.details["arm"] in exc.message and f"sample {exc.details['index']}" in exc.message
    for name, rt in gateway.arms.items():
        np.testing.assert_array_equal(rt.q_set, before[name])
        assert rt.trajectory is None and rt.source == "hold"
    await ticks(gateway.arm("arm1"), 10)
    for name in ("arm1", "arm2"):
        np.testing.assert_allclose(sim.controllers[name].q, before[name], atol=1e-5)
    assert not gateway.trajectories.list()
    return exc


async def test_every_refusal_before_the_start_names_the_field_and_nothing_moves(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    arm1, arm2 = await two_arms(gateway)
    Q1, Q2 = roll(arm1, 0.4, 0.6), roll(arm2, -0.4, 0.6)
    await expect_refused(sim, gateway, {"arm1": (Q1, None)}, InvalidInput, field="period", period=0.004)
    await expect_refused(sim, gateway, {"arm1": (Q1, None), "arm9": (Q2, None)}, NotFound, field="arms.arm9")
    await expect_refused(sim, gateway, {"arm1": (Q1, None), "arm2": (Q2[:-1], None)}, InvalidInput, field="arms.arm2.q")
    # not standing at the first sample: 409 naming the distance
    away = Q2 + np.array([0, 0, 0, 0, 0, 0.0123])
    exc = await expect_refused(
        sim, gateway, {"arm1": (Q1, None), "arm2": (away, None)}, StateConflict, field="arms.arm2.q"
    )
    assert "arm2 stands 0.0123 rad from the trajectory's first sample; move there first" in exc.message
    # the instrument: where it stands, and within its joint limits (the jaw opens to 1.4 rad)
    assert arm1.channel is not None
    I1 = np.repeat(arm1.channel.joints_set[None], Q1.shape[0], axis=0)
    exc = await expect_refused(
        sim, gateway, {"arm1": (Q1, I1 + np.array([0, 0, 0.01, 0])), "arm2": (Q2, None)}, StateConflict,
        field="arms.arm1.instrument",
    )  # fmt: skip
    assert "first instrument sample" in exc.message
    wide = I1.copy()
    wide[50:, 3] = 1.45
    await expect_refused(
        sim, gateway, {"arm1": (Q1, wide), "arm2": (Q2, None)}, TrajectoryRejected,
        field="arms.arm1.instrument", check="joint_limit", index=lambda k: k == 50,
    )  # fmt: skip
    # a velocity jump at sample 60
    jump = Q1.copy()
    jump[60:, 5] += 0.05
    await expect_refused(
        sim, gateway, {"arm1": (jump, None), "arm2": (Q2, None)}, TrajectoryRejected,
        field="arms.arm1.q", check="velocity", index=lambda k: k == 60,
    )  # fmt: skip
    # a sample beyond J2's upper limit
    limit = Q2.copy()
    limit[80, 1] = CELL.arm("arm2").robot.joint_limits[1][1] + 0.01
    await expect_refused(
        sim, gateway, {"arm1": (Q1, None), "arm2": (limit, None)}, TrajectoryRejected,
        field="arms.arm2.q", check="joint_limit", index=lambda k: k == 80,
    )  # fmt: skip
    # a trajectory that ends moving: the hold after its last sample
    moving = Q1[: Q1.shape[0] // 2]
    await expect_refused(
        sim, gateway, {"arm1": (moving, None)}, TrajectoryRejected,
        field="arms.arm1.q", check="acceleration", index=lambda k: k == moving.shape[0],
    )  # fmt: skip
    # J1 turns the inserted shaft about the base: it leaves the port
    swing = quintic(arm1.q_set.copy(), arm1.q_set + np.array([0.05, 0, 0, 0, 0, 0]), 0.6)
    await expect_refused(
        sim, gateway, {"arm1": (swing, None)}, TrajectoryRejected,
        field="arms.arm1.q", check="port", index=lambda k: 0 < k < swing.shape[0],
    )  # fmt: skip
    # arm1 heads into arm2 (whose instrument turns meanwhile): the instruments cross
    into = quintic(arm1.q_set.copy(), colliding_arm1_posture(), 2.0)
    Q2long = quintic(arm2.q_set.copy(), arm2.q_set + np.array([0, 0, 0, 0, 0, -0.4]), 2.0)
    exc = await expect_refused(
        sim, gateway, {"arm1": (into, None), "arm2": (Q2long, None)}, TrajectoryRejected,
        field="arms.arm1.q", check="collision", index=lambda k: 0 < k < into.shape[0],
    )  # fmt: skip
    assert "arm1/" in exc.message and "arm2/" in exc.message


async def test_pause_brakes_along_the_path_and_resume_reaches_the_last_sample(
    sim: SimulatedCell, gateway: Gateway
) -> None:
    arm1, arm2 = await two_arms(gateway)
    Q1, Q2 = roll(arm1, 0.6), roll(arm2, -0.6)
    status = await gateway.trajectories.start("pause", DT, {"arm1": (Q1, None), "arm2": (Q2, None)})
    run = gateway.trajectories.get(status.id)
    await wait_for(lambda: run.t > 0.5, "half way")
    assert abs(arm1.v_set[5]) > 0.5  # at speed
    assert gateway.trajectories.pause(run.id).state == "paused"
    with pytest.raises(StateConflict):
        gateway.trajectories.pause(run.id)
    for rt in (arm1, arm2):
        await stands_still(rt)
        assert rt.source == "trajectory" and rt.sm.is_busy and rt.state is OperatingState.ENABLED
    t_paused = run.t
    assert 0.5 < t_paused < run.duration - 0.1
    # the arms stopped on the same clock, on their paths, not at the end
    assert run.players["arm1"].tau == run.players["arm2"].tau
    np.testing.assert_allclose(arm1.q_set, run.trajectories["arm1"].at(t_paused / DT)[0], atol=1e-12)
    with pytest.raises(StateConflict, match="trajectory"):
        await arm1.move_jp(arm1.q_set)
    assert gateway.trajectories.resume(run.id).state == "running"
    await wait_for(lambda: run.state == "done", "done after the resume", timeout=10.0)
    for rt, Q in ((arm1, Q1), (arm2, Q2)):
        on_path(run, rt.name)
        np.testing.assert_array_equal(rt.q_set, Q[-1])
        rec = run.records[rt.name].copy()
        # after the ramp up, each remaining sample exactly, one per tick
        np.testing.assert_array_equal(rec["setpoint"][-100:], Q[-100:])
        steps = np.diff(rec["t"])
        assert np.sum(steps == 0.0) >= 20  # it stood
        assert rt.last_rejection is None
        assert sim.controllers[rt.name].log.counts["reject"] == 0


async def test_abort_and_a_crtk_pause_of_one_arm(sim: SimulatedCell, gateway: Gateway) -> None:
    arm1, arm2 = await two_arms(gateway)
    Q1, Q2 = roll(arm1, 0.6), roll(arm2, -0.6)
    status = await gateway.trajectories.start("abort", DT, {"arm1": (Q1, None), "arm2": (Q2, None)})
    run = gateway.trajectories.get(status.id)
    await wait_for(lambda: run.t > 0.4, "under way")
    await arm2.pause()  # CRTK pause of one arm: the whole run
    assert run.state == "paused" and arm1.state is arm2.state is OperatingState.ENABLED
    await stands_still(arm1)
    assert gateway.trajectories.resume(run.id).state == "running"
    await wait_for(lambda: run.players["arm1"].rate == 1.0, "full speed again")
    assert gateway.trajectories.abort(run.id).state == "running"  # braking
    await wait_for(lambda: run.state == "stopped", "stopped")
    assert run.reason == "aborted" and run.ended is not None
    for rt in (arm1, arm2):
        await stands_still(rt)
        assert rt.source == "hold" and not rt.sm.is_busy and rt.state is OperatingState.ENABLED
        on_path(run, rt.name)
        assert run.t < run.duration
        assert rt.last_rejection is None
    # the arms are free again
    await arm1.move_jp(Q1[0])
    await wait_for(lambda: not arm1.sm.is_busy, "the move back")


async def test_a_held_arm_aborts_the_run(gateway: Gateway) -> None:
    arm1, arm2 = await two_arms(gateway)
    status = await gateway.trajectories.start(
        "hold", DT, {"arm1": (roll(arm1, 0.6), None), "arm2": (roll(arm2, -0.6), None)}
    )
    run = gateway.trajectories.get(status.id)
    await wait_for(lambda: run.t > 0.3, "under way")
    await arm1.hold()
    await wait_for(lambda: run.state == "stopped", "stopped")
    assert run.reason is not None and "arm1" in run.reason
    on_path(run, "arm2")
    # a stop of every arm (a collision of another arm, POST /api/stop) is a stop for a reason: it fails the run
    await wait_for(lambda: not arm1.sm.is_busy and not arm2.sm.is_busy, "the arms free")
    status = await gateway.trajectories.start(
        "stop all", DT, {"arm1": (roll(arm1, 0.3), None), "arm2": (roll(arm2, -0.3), None)}
    )
    run = gateway.trajectories.get(status.id)
    await wait_for(lambda: run.t > 0.3, "under way")
    gateway.stop_all("stop requested through the API")
    await wait_for(lambda: run.ended is not None, "every arm at rest")
    assert run.state == "failed" and run.reason == "arm1: stopped: stop requested through the API", run.reason
    for name in ("arm1", "arm2"):
        on_path(run, name)
        assert gateway.arm(name).state is OperatingState.ENABLED


async def test_a_fault_of_one_arm_stops_the_other_along_its_path(sim: SimulatedCell, gateway: Gateway) -> None:
    arm1, arm2 = await two_arms(gateway)
    Q1, Q2 = roll(arm1, 0.6), roll(arm2, -0.6)
    status = await gateway.trajectories.start("fault", DT, {"arm1": (Q1, None), "arm2": (Q2, None)})
    run = gateway.trajectories.get(status.id)
    await wait_for(lambda: run.t > 0.4, "under way")
    sim.controllers["arm2"].faults.silent = True
    try:
        await wait_for(lambda: arm2.state is OperatingState.FAULT, "arm2 in FAULT")
        await wait_for(lambda: run.state == "failed", "the run failed")
        assert run.reason is not None and run.reason.startswith("arm2: FAULT: controller silent"), run.reason
        await wait_for(lambda: run.ended is not None, "every arm of it at rest")
        await stands_still(arm1)
        assert arm1.state is OperatingState.ENABLED and arm1.source == "hold" and not arm1.sm.is_busy
        on_path(run, "arm1")
        assert run.players["arm1"].tau < run.trajectories["arm1"].last  # stopped before the end
        assert arm1.last_rejection is None
    finally:
        sim.controllers["arm2"].faults.silent = False


async def test_a_refused_tick_setpoint_fails_the_run(gateway: Gateway) -> None:
    """The tick's own check: a setpoint the start's checks passed but the tick refuses (the collision model
    changed: collision checking was off at the start) stops that arm and fails the run."""
    arm1, arm2 = await two_arms(gateway)
    gateway.collision_enabled = False
    into = quintic(arm1.q_set.copy(), colliding_arm1_posture(), 2.0)
    # with collision checking off the port is what the start refuses: judge only the collision here
    arm1_port, arm1.port = arm1.port, None
    try:
        status = await gateway.trajectories.start(
            "blind", DT, {"arm1": (into, None), "arm2": (roll(arm2, -0.4, 2.0), None)}
        )
        run = gateway.trajectories.get(status.id)
        gateway.collision_enabled = True
        await wait_for(lambda: run.state == "failed", "the run failed", timeout=10.0)
        # the arm whose tick saw the contact first stopped where it was, the other braked along its path
        assert run.reason is not None
        refused = run.reason.split(":")[0]
        assert refused in ("arm1", "arm2") and run.reason.startswith(f"{refused}: setpoint refused (collision)")
        await wait_for(lambda: run.ended is not None, "every arm of it at rest")
        on_path(run, "arm2" if refused == "arm1" else "arm1")
        rejection = gateway.arm(refused).last_rejection
        assert rejection is not None and rejection.code == "collision"
    finally:
        arm1.port = arm1_port


# -- the REST routes ------------------------------------------------------------------------------------


@pytest.fixture
async def client(sim_process: SimProcess, tmp_path: Path, nats_url: str) -> AsyncIterator[httpx.AsyncClient]:
    """The service in front of the simulated cell in a process of its own (conftest.SimProcess: the test's
    loop runs the API process and the client, which must not stall the simulated devices)."""
    assert sim_process.cell is not None
    settings = GatewaySettings(data_dir=tmp_path / "gw", nats_url=nats_url, robot_gateway_port=0)
    async with served(settings, sim_process.cell) as url, httpx.AsyncClient(base_url=url, timeout=20.0) as c:
        yield c


async def homed_over_rest(client: httpx.AsyncClient, name: str) -> list[float]:
    assert (await client.post(f"/api/arms/{name}/enable")).status_code == 200
    assert (await client.post(f"/api/arms/{name}/home")).status_code == 200
    for _ in range(1000):
        state = (await client.get(f"/api/arms/{name}")).json()
        if state["is_homed"] and not state["is_busy"]:
            return state["setpoint_js"]  # type: ignore[no-any-return]
        await asyncio.sleep(0.01)
    raise AssertionError(f"{name} did not finish homing")


async def test_the_routes(client: httpx.AsyncClient) -> None:
    q1 = np.array(await homed_over_rest(client, "arm1"))
    q2 = np.array(await homed_over_rest(client, "arm2"))
    Q1 = quintic(q1, q1 + np.array([0, 0, 0, 0, 0, 0.5]), 0.8)
    Q2 = quintic(q2, q2 + np.array([0, 0, 0, 0, 0, -0.5]), 0.8)
    body = {
        "label": "keyframes 12",
        "period": DT,
        "arms": {"arm1": {"q": Q1.tolist()}, "arm2": {"q": Q2.tolist(), "instrument": None}},
    }

    async def post(b: dict[str, Any]) -> httpx.Response:
        return await client.post("/api/trajectories", json=b)

    r = await post({**body, "period": 0.004})
    assert r.status_code == 422 and r.json()["field"] == "period", r.text
    r = await post({**body, "arms": {"arm9": {"q": Q1.tolist()}}})
    assert r.status_code == 404 and r.json()["field"] == "arms.arm9", r.text
    r = await post({**body, "arms": {"arm1": {"q": Q1.tolist()}, "arm2": {"q": Q2[:-1].tolist()}}})
    assert r.status_code == 422 and r.json()["field"] == "arms.arm2.q", r.text
    short = Q1.tolist()
    short[3] = short[3][:5]
    r = await post({**body, "arms": {"arm1": {"q": short}}})
    assert r.status_code == 422 and r.json()["field"] == "arms.arm1.q.3", r.text
    r = await client.post("/api/trajectories", content=b'{"period": 0.003, "arms": {"arm1": {"q": [[NaN]]}}}')
    assert r.status_code == 422, r.text
    r = await post({**body, "arms": {"arm1": {"q": (Q1 + 0.01).tolist()}}})
    assert r.status_code == 409 and r.json()["field"] == "arms.arm1.q" and "move there first" in r.json()["message"]
    jump = Q1.copy()
    jump[40:, 5] += 0.05
    r = await post({**body, "arms": {"arm1": {"q": jump.tolist()}}})
    assert r.status_code == 422, r.text
    err = r.json()
    assert err["error"] == "velocity" and err["field"] == "arms.arm1.q"
    assert err["details"]["index"] == 40 and err["details"]["arm"] == "arm1" and err["details"]["check"] == "velocity"
    assert err["details"]["time"] == pytest.approx(0.12)

    r = await post(body)
    assert r.status_code == 201, r.text
    started = r.json()
    assert started["state"] == "running" and started["label"] == "keyframes 12" and started["arms"] == ["arm1", "arm2"]
    tid = started["id"]
    r = await client.post("/api/arms/arm1/move_jp", json={"position": q1.tolist()})
    assert r.status_code == 409 and tid in r.json()["message"]
    for _ in range(1000):
        state = (await client.get(f"/api/trajectories/{tid}")).json()
        if state["state"] != "running":
            break
        await asyncio.sleep(0.01)
    assert state["state"] == "done" and state["ended"] is not None and state["t"] == pytest.approx(state["duration"])
    listing = (await client.get("/api/trajectories")).json()
    assert listing["count"] == 1 and listing["data"][0]["id"] == tid
    rec = (await client.get(f"/api/trajectories/{tid}/record")).json()
    assert rec["id"] == tid and rec["period"] == DT and set(rec["arms"]) == {"arm1", "arm2"}
    arm1 = rec["arms"]["arm1"]
    assert np.array(arm1["setpoint"]).shape == (Q1.shape[0] - 1, 6) and len(arm1["t"]) == Q1.shape[0] - 1
    np.testing.assert_array_equal(np.array(arm1["setpoint"]), Q1[1:])
    assert np.array(arm1["measured"]).shape == (Q1.shape[0] - 1, 6)
    assert (await client.post(f"/api/trajectories/{tid}/pause")).status_code == 409
    assert (await client.get("/api/trajectories/t99")).status_code == 404
    assert (await client.post(f"/api/trajectories/{tid}/abort")).json()["state"] == "done"
    assert (await client.get("/api/arms/arm1")).json()["source"] == "hold"
