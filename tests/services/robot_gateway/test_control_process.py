"""The gateway service as two processes: the API process, and the control process it starts and supervises.

Against the simulated ARAMIS cell in a process of its own, over the controllers'
real sockets and CAN, and a real NATS server. What moved is judged by the
simulator's numbers (its controllers' joints, alarms and real-time modes).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import resource
import signal
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import tomli_w

from services.robot_gateway.publisher import Publisher
from services.robot_gateway.settings import GatewaySettings
from shared import topics
from shared.bus import Bus, EmbeddedNats, _connect_client
from shared.schemas.samples import ArmJointSample
from shared.schemas.state import ArmState, CommandRejection, OperatingState
from tests.services.robot_gateway.conftest import REPO, SimProcess
from tests.services.robot_gateway.helpers import served
from tests.system import free_port
from tests.waiting import wait_for

PERIOD = 0.003
A_MAX = math.radians(300)  # the cell file's joint acceleration limit of the MELFA arms


async def _arm(client: httpx.AsyncClient, name: str = "arm1") -> dict[str, Any]:
    r = await client.get(f"/api/arms/{name}")
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    return body


async def _until(
    client: httpx.AsyncClient, what: str, ok: Any, name: str = "arm1", timeout: float = 30.0
) -> dict[str, Any]:
    """Poll the arm's state until ``ok(state)``; that state."""
    end = asyncio.get_running_loop().time() + timeout
    while True:
        a = await _arm(client, name)
        if ok(a):
            return a
        assert asyncio.get_running_loop().time() < end, f"{name}: {what} (last state {a})"
        await asyncio.sleep(0.02)


async def _homed(client: httpx.AsyncClient, name: str = "arm1") -> dict[str, Any]:
    for command in ("enable", "home"):
        r = await client.post(f"/api/arms/{name}/{command}")
        assert r.status_code == 200, r.text
    return await _until(client, "homed", lambda a: a["is_homed"] and not a["is_busy"], name)


async def _reaches(sim: SimProcess, arm: str, q: list[float], tol: float = 1e-4) -> np.ndarray:
    """Wait until the simulated controller of ``arm`` stands at ``q``; its joints."""
    target = np.asarray(q)
    end = asyncio.get_running_loop().time() + 30.0
    while True:
        got = np.asarray((await sim.controller(arm))["q"])
        if np.max(np.abs(got - target)) < tol:
            return got
        assert asyncio.get_running_loop().time() < end, f"{arm} at {got.tolist()}, not {q}"
        await asyncio.sleep(0.02)


def _may_use_fifo(priority: int) -> bool:
    """Whether this process's user may ask for SCHED_FIFO at ``priority``: CAP_SYS_NICE (bit 23 of the
    effective capabilities) or an RLIMIT_RTPRIO that high (sched(7))."""
    caps = next(line for line in Path("/proc/self/status").read_text().splitlines() if line.startswith("CapEff:"))
    return bool(int(caps.split()[1], 16) >> 23 & 1) or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= priority


@pytest.fixture
async def gateway(sim_process: SimProcess, tmp_path: Path, nats_url: str) -> AsyncIterator[str]:
    assert sim_process.cell is not None
    async with served(GatewaySettings(data_dir=tmp_path / "gw", nats_url=nats_url), sim_process.cell) as url:
        yield url


@pytest.fixture
async def client(gateway: str) -> AsyncIterator[httpx.AsyncClient]:
    async with httpx.AsyncClient(base_url=gateway, timeout=30.0) as c:
        yield c


async def test_the_control_process_runs_the_arms_and_the_api_answers_from_its_snapshots(
    sim_process: SimProcess, client: httpx.AsyncClient
) -> None:
    control = (await client.get("/api/control")).json()
    assert control["running"] and control["pid"] not in (None, os.getpid()) and control["failure"] is None
    # Real-time scheduling by default where this machine permits it (shared.realtime), the API process not.
    fifo = os.SCHED_FIFO, GatewaySettings().realtime_priority
    policy = os.sched_getscheduler(control["pid"]) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    got = policy, os.sched_getparam(control["pid"]).sched_priority
    assert got == (fifo if _may_use_fifo(fifo[1]) else (os.SCHED_OTHER, 0))
    assert os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_OTHER
    rt = await _homed(client)
    target = [*rt["setpoint_js"][:5], rt["setpoint_js"][5] + 0.3]
    r = await client.post("/api/arms/arm1/move_jp", json={"position": target})
    assert r.status_code == 200 and r.json()["is_busy"], r.text  # the reply is the state after the command
    done = await _until(client, "the move done", lambda a: not a["is_busy"])
    assert done["setpoint_js"] == pytest.approx(target, abs=1e-12)
    await _reaches(sim_process, "arm1", target)
    timing = (await client.get("/api/timing")).json()
    assert timing["arm1"]["ticks"] > 100 and timing["arm1"]["lateness_p50"] >= 0.0


async def test_samples_and_states_are_published_on_nats(
    sim_process: SimProcess, client: httpx.AsyncClient, nats_url: str
) -> None:
    nc = await _connect_client(nats_url, name="test-gateway-samples", connect_timeout=5)
    bus = Bus(nc, url=nats_url)
    samples: list[ArmJointSample] = []
    states: list[ArmState] = []

    async def on_sample(m: ArmJointSample) -> None:
        samples.append(m)

    async def on_state(m: ArmState) -> None:
        states.append(m)

    try:
        await bus.subscribe_model(topics.arm_measured_js("arm1"), ArmJointSample, on_sample)
        await bus.subscribe_model(topics.arm_state("arm1"), ArmState, on_state)
        await bus.barrier()
        assert (await client.post("/api/arms/arm1/enable")).status_code == 200
        await wait_for(lambda: len(samples) >= 20, "measured_js samples")
        await wait_for(lambda: any(s.state is OperatingState.ENABLED for s in states), "the ENABLED state")
    finally:
        await bus.close()
    q = (await sim_process.controller("arm1"))["q"]
    np.testing.assert_allclose(samples[-1].measured, q, atol=1e-3)


async def test_a_sample_that_fails_its_schema_is_not_published_and_the_rest_are(nats_url: str) -> None:
    """One bad sample (a NaN, which the schema refuses) must not end the publisher."""
    nc = await _connect_client(nats_url, name="test-gateway-publisher", connect_timeout=5)
    bus = Bus(nc, url=nats_url)
    got: list[ArmJointSample] = []

    async def on_sample(m: ArmJointSample) -> None:
        got.append(m)

    try:
        await bus.subscribe_model(topics.arm_measured_js("arm9"), ArmJointSample, on_sample)
        await bus.barrier()
        publisher = Publisher(bus)
        good = np.zeros(6)
        bad = np.full(6, np.nan)
        await publisher.publish([("js", ("arm9", float(i), good, good, None)) for i in range(3)])
        await publisher.publish([("js", ("arm9", 9.0, bad, bad, None))])
        await publisher.publish([("js", ("arm9", float(i), good, good, None)) for i in range(3, 6)])
        await wait_for(lambda: len(got) >= 6, "the good samples")
    finally:
        await bus.close()
    assert publisher.unpublishable == 1 and publisher.published == 6
    assert [s.stamp for s in got] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]


async def test_streamed_commands_are_validated_here_and_applied_there(
    sim_process: SimProcess, client: httpx.AsyncClient, nats_url: str
) -> None:
    rt = await _homed(client)
    nc = await _connect_client(nats_url, name="test-gateway-stream", connect_timeout=5)
    rejections: list[CommandRejection] = []
    bus = Bus(nc, url=nats_url)

    async def on_rejection(m: CommandRejection) -> None:
        rejections.append(m)

    try:
        await bus.subscribe_model(topics.arm_rejection("arm1"), CommandRejection, on_rejection)
        await bus.barrier()
        subject = topics.arm_command("arm1")
        await nc.publish(subject, b'{"command": "servo_jp", "position": "not joints"}')
        await nc.publish(subject, b"{not json")
        await wait_for(lambda: len(rejections) >= 2, "the rejections of the invalid messages")
        assert all(r.code == "invalid" and r.source == "stream" for r in rejections)
        q = np.array(rt["setpoint_js"])
        step = 0.4 * A_MAX * PERIOD**2
        for _ in range(60):
            q[5] += step  # the roll about the shaft: the instrument stays on its port
            await nc.publish(subject, json.dumps({"command": "servo_jp", "position": q.tolist()}).encode())
            await asyncio.sleep(PERIOD)
        held = await _until(client, "the stale stream to hold", lambda a: a["source"] == "hold" and a["counters"])
    finally:
        await bus.close()
    assert held["setpoint_js"][5] - rt["setpoint_js"][5] > 20 * step  # the stream moved the arm
    assert held["counters"]["stream_rejections"] == 2 and held["state"] == "ENABLED"
    await _reaches(sim_process, "arm1", held["setpoint_js"], tol=1e-5)


async def test_a_rest_client_that_disconnects_mid_stream_leaves_the_arm_holding(
    sim_process: SimProcess, client: httpx.AsyncClient, gateway: str
) -> None:
    """A servo_jp stream over REST whose client goes away with a request in flight: the stream goes stale,
    the arm holds where the stream left it, enabled, and the controller stands there."""
    rt = await _homed(client)
    start = np.array(rt["setpoint_js"])
    # Steps small enough to be taken from rest whenever the tick saw the previous one or not.
    step = 0.4 * A_MAX * PERIOD**2
    q = start.copy()
    async with httpx.AsyncClient(base_url=gateway, timeout=10.0) as streamer:
        for _ in range(60):
            q[5] += step  # J6 turns the inserted shaft on its port
            r = await streamer.post("/api/arms/arm1/servo_jp", json={"position": q.tolist()})
            assert r.status_code == 200, r.text
        assert r.json()["source"] == "stream"
        # The client goes away with a request in flight.
        q[5] += step
        pending = asyncio.create_task(streamer.post("/api/arms/arm1/servo_jp", json={"position": q.tolist()}))
        await asyncio.sleep(0)
        pending.cancel()
    with pytest.raises(asyncio.CancelledError):
        await pending
    held = await _until(client, "the stale stream to hold", lambda a: a["source"] == "hold")
    assert held["state"] == "ENABLED" and held["fault"] is None, held
    held_q = np.array(held["setpoint_js"])
    assert held_q[5] - start[5] > 50 * step  # the stream did move the arm
    await _reaches(sim_process, "arm1", held["setpoint_js"], tol=1e-5)
    cycles = (await sim_process.controller("arm1"))["cycles"]
    ctl = await _poll(lambda: sim_process.controller("arm1"), lambda c: c["cycles"] >= cycles + 30, "controller cycles")
    np.testing.assert_allclose(ctl["q"], held_q, atol=1e-5)
    assert ctl["alarm"] is None and ctl["realtime"]
    after = await _arm(client)
    assert after["source"] == "hold" and after["setpoint_js"] == held["setpoint_js"]
    assert after["state"] == "ENABLED"


async def test_a_killed_control_process_is_reported_refuses_motion_and_restarts(
    sim_process: SimProcess, client: httpx.AsyncClient
) -> None:
    await _homed(client)
    pid = (await client.get("/api/control")).json()["pid"]
    os.kill(pid, signal.SIGKILL)
    control = await _poll_control(client, lambda c: not c["running"])
    assert control["failure"] == f"exited with code {-signal.SIGKILL}" and control["pid"] is None
    for method, path, body in [
        ("POST", "/api/arms/arm1/move_jp", {"position": [0.0] * 6}),
        ("POST", "/api/arms/arm1/enable", None),
        ("GET", "/api/arms", None),
    ]:
        r = await client.request(method, path, json=body)
        assert r.status_code == 503 and r.json()["field"] == "control" and "not running" in r.json()["message"], r.text
    # Nobody writes to the controller any more: its own watchdog stops it (the MXT real-time mode ends).
    await _poll(lambda: sim_process.controller("arm1"), lambda c: not c["realtime"], "the controller's watchdog")
    r = await client.post("/api/control/restart")
    assert r.status_code == 200 and r.json()["running"] and r.json()["restarts"] == 1, r.text
    assert r.json()["pid"] != pid
    assert (await client.post("/api/control/restart")).status_code == 409
    # The devices latched their watchdogs' faults while nobody fed them (the controller's alarm, the
    # instrument drives' 0x8130): the arm shows FAULT at the start or at the first enable, and a reset clears
    # them at the devices, as after any fault.
    if (await _arm(client))["state"] != "FAULT":
        r = await client.post("/api/arms/arm1/enable")
        assert r.status_code in (200, 503), r.text
        if r.status_code == 503:
            assert (await _arm(client))["state"] == "FAULT"
        else:
            assert (await client.post("/api/arms/arm1/disable")).status_code == 200
    if (await _arm(client))["state"] == "FAULT":
        assert (await client.post("/api/arms/arm1/reset")).status_code == 200
    assert (await _arm(client))["state"] == "DISABLED"
    rt = await _homed(client)
    target = [*rt["setpoint_js"][:5], rt["setpoint_js"][5] - 0.2]
    assert (await client.post("/api/arms/arm1/move_jp", json={"position": target})).status_code == 200
    await _until(client, "the move done", lambda a: not a["is_busy"])
    await _reaches(sim_process, "arm1", target)


async def _poll(get: Any, ok: Any, what: str, timeout: float = 30.0) -> Any:
    end = asyncio.get_running_loop().time() + timeout
    while True:
        value = await get()
        if ok(value):
            return value
        assert asyncio.get_running_loop().time() < end, f"{what}: {value}"
        await asyncio.sleep(0.02)


async def _poll_control(client: httpx.AsyncClient, ok: Any) -> dict[str, Any]:
    async def get() -> dict[str, Any]:
        body: dict[str, Any] = (await client.get("/api/control")).json()
        return body

    result: dict[str, Any] = await _poll(get, ok, "the control process")
    return result


async def test_large_bodies_leave_the_arms_running(sim_process: SimProcess, client: httpx.AsyncClient) -> None:
    """2 MB and 15 MB bodies to gateway routes while an arm holds: refused (413), and the arm is untouched.

    Before the control process, parsing such a body on the event loop of the control ticks faulted an
    enabled arm ("real-time command timeout") or stopped every arm.
    """
    rt = await _homed(client)
    big = b'{"position": [' + b"0.0, " * 400_000 + b"0.0]}"  # ~2 MB
    for _ in range(10):
        r = await client.post("/api/arms/arm1/move_jp", content=big, headers={"content-type": "application/json"})
        assert r.status_code == 413, r.text
    # under the body limit: parsed and refused by the API process (no arm has 100000 joints)
    under = b'{"position": [' + b"0.0, " * 180_000 + b"0.0]}"  # ~0.9 MB
    for _ in range(5):
        r = await client.post("/api/arms/arm1/move_jp", content=under, headers={"content-type": "application/json"})
        assert r.status_code == 422, r.text
    # 15 MB: refused as it arrives; the server may close the connection before the client has sent it all
    with contextlib.suppress(httpx.TransportError):
        r = await client.post("/api/arms/arm2/servo_jp", content=big * 7, headers={"content-type": "application/json"})
        assert r.status_code == 413, r.text
    after = await _arm(client)
    assert after["state"] == "ENABLED" and after["fault"] is None, after
    assert after["setpoint_js"] == rt["setpoint_js"]
    ctl = await sim_process.controller("arm1")
    assert ctl["alarm"] is None and ctl["realtime"]
    assert (await client.get("/api/switches")).json()["emergency_stop"] is False


async def test_the_bus_going_away_mid_stream_leaves_the_arm_holding(sim_process: SimProcess, tmp_path: Path) -> None:
    """A servo_jp stream over NATS, then the NATS server stops: the stream goes stale and the arm holds."""
    assert sim_process.cell is not None
    server = EmbeddedNats(store_dir=tmp_path / "nats", log_dir=tmp_path / "nats-logs")
    server.start()
    try:
        settings = GatewaySettings(data_dir=tmp_path / "gw", nats_url=server.url)
        async with served(settings, sim_process.cell) as url, httpx.AsyncClient(base_url=url, timeout=30.0) as c:
            rt = await _homed(c)
            sender = await _connect_client(server.url, name="test-stream-client", connect_timeout=5)
            try:
                subject = topics.arm_command("arm1")
                q = np.array(rt["setpoint_js"])
                step = 0.4 * A_MAX * PERIOD**2
                for _ in range(40):
                    q[5] += step  # the roll about the shaft: the instrument stays on its port
                    await sender.publish(subject, json.dumps({"command": "servo_jp", "position": q.tolist()}).encode())
                    await asyncio.sleep(PERIOD)
                await _until(c, "the stream", lambda a: a["source"] == "stream")
                server.stop()  # the bus goes away with the stream running
                held = await _until(c, "the hold", lambda a: a["source"] == "hold")
                await _reaches(sim_process, "arm1", held["setpoint_js"], tol=1e-5)
                ticks = held["counters"]["ticks"]
                after = await _until(c, "ticks without the bus", lambda a: a["counters"]["ticks"] > ticks + 30)
            finally:
                with contextlib.suppress(Exception):
                    await sender.close()
        assert after["setpoint_js"] == held["setpoint_js"] and after["state"] == "ENABLED"
        ctl = await sim_process.controller("arm1")
        assert ctl["alarm"] is None
        np.testing.assert_allclose(ctl["q"], held["setpoint_js"], atol=1e-5)
    finally:
        server.stop()


# -- the API process dies -------------------------------------------------------------------------


@contextlib.asynccontextmanager
async def _service(sim: SimProcess, tmp_path: Path, nats_url: str) -> AsyncIterator[tuple[Any, str]]:
    """``python -m services.robot_gateway`` as its own process (the cell file with the simulator's ports)."""
    assert sim.cell is not None
    cell = tmp_path / "cell.toml"
    cell.write_bytes(tomli_w.dumps(sim.cell.model_dump(mode="json", exclude_none=True)).encode())
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARAMIS_")}
    env.update(
        ARAMIS_DATA_DIR=str(tmp_path / "gw-service"),
        ARAMIS_CELL=str(cell),
        ARAMIS_NATS_URL=nats_url,
        ARAMIS_ROBOT_GATEWAY_PORT=str(port),
        ARAMIS_LOG_LEVEL="INFO",
    )
    log = (tmp_path / "gateway.log").open("wb")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "services.robot_gateway", cwd=REPO, env=env, stdout=log, stderr=log
    )
    url = f"http://127.0.0.1:{port}"
    try:
        async with httpx.AsyncClient(base_url=url, timeout=30.0) as c:

            async def up() -> bool:
                with contextlib.suppress(httpx.HTTPError):
                    return (await c.get("/api/control")).status_code == 200
                assert proc.returncode is None, (tmp_path / "gateway.log").read_text()
                return False

            await _poll(up, bool, "the gateway service", timeout=60.0)
        yield proc, url
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        log.close()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by its parent) has ended too
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/stat").read_text().split(")")[1].split()[0] != "Z"
    return False


async def test_the_api_process_killed_stops_the_arms_in_order_and_the_control_process_exits(
    sim_process: SimProcess, tmp_path: Path, nats_url: str
) -> None:
    async with _service(sim_process, tmp_path, nats_url) as (proc, url):
        async with httpx.AsyncClient(base_url=url, timeout=30.0) as c:
            rt = await _homed(c)
            control = (await c.get("/api/control")).json()["pid"]
            target = [*rt["setpoint_js"][:5], rt["setpoint_js"][5] + 1.5]  # a long move, running when killed
            assert (await c.post("/api/arms/arm1/move_jp", json={"position": target})).status_code == 200
        q0 = np.asarray((await sim_process.controller("arm1"))["q"])
        await _poll(lambda: sim_process.controller("arm1"), lambda s: np.max(np.abs(s["q"] - q0)) > 1e-3, "moving")
        proc.send_signal(signal.SIGKILL)
        await proc.wait()

        async def alive() -> bool:
            return _alive(control)

        await _poll(alive, lambda a: not a, "the control process to exit")
    ctl = await sim_process.controller("arm1")
    # left in order (END, servo off), not by the controller's watchdog: no alarm, and it stopped short
    assert not ctl["realtime"] and ctl["alarm"] is None, ctl
    assert abs(ctl["q"][5] - target[5]) > 1e-3
    log = (tmp_path / "gateway.log").read_text()
    assert "the API process is gone" in log
