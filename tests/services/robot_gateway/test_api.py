"""The gateway's REST and websocket API, served by uvicorn on an ephemeral port, in front of the simulated cell."""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import AsyncIterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import websockets

from services.device_sim.host import SimulatedCell
from services.robot_gateway.settings import GatewaySettings
from shared.cell import load_cell
from tests.services.robot_gateway.helpers import served
from tests.waiting import wait_for


@pytest.fixture
async def base_url(sim: SimulatedCell, tmp_path: Path, nats_url: str) -> AsyncIterator[str]:
    settings = GatewaySettings(data_dir=tmp_path, nats_url=nats_url, robot_gateway_port=0)
    async with served(settings, sim.cell) as url:
        yield url


@pytest.fixture
async def client(base_url: str) -> AsyncIterator[httpx.AsyncClient]:
    async with httpx.AsyncClient(base_url=base_url, timeout=10.0) as c:
        yield c


async def arm(client: httpx.AsyncClient, name: str = "arm1") -> dict:  # type: ignore[type-arg]
    r = await client.get(f"/api/arms/{name}")
    assert r.status_code == 200, r.text
    return r.json()  # type: ignore[no-any-return]


async def homed(client: httpx.AsyncClient) -> dict:  # type: ignore[type-arg]
    assert (await client.post("/api/arms/arm1/enable")).status_code == 200
    assert (await client.post("/api/arms/arm1/home")).status_code == 200
    for _ in range(500):
        state = await arm(client)
        if state["is_homed"] and not state["is_busy"]:
            return state
        await asyncio.sleep(0.01)
    raise AssertionError("arm1 did not finish homing")


async def test_state_commands(client: httpx.AsyncClient) -> None:
    r = await client.get("/api/arms")
    assert r.status_code == 200
    body = r.json()
    assert body["count"] == 4 and {a["state"] for a in body["data"]} == {"DISABLED"}
    start = await arm(client)
    r = await client.post("/api/arms/arm1/servo_jp", json={"position": start["setpoint_js"]})
    assert r.status_code == 409
    r = await client.post("/api/arms/arm1/enable")
    assert r.status_code == 200 and r.json()["state"] == "ENABLED"
    r = await client.post("/api/arms/arm1/move_jp", json={"position": start["setpoint_js"]})
    assert r.status_code == 409 and "homed" in r.json()["message"]
    await homed(client)
    r = await client.post("/api/arms/arm1/pause")
    assert r.status_code == 200 and r.json()["state"] == "PAUSED"
    r = await client.post("/api/arms/arm1/move_jp", json={"position": start["setpoint_js"]})
    assert r.status_code == 409
    r = await client.post("/api/arms/arm1/resume")
    assert r.status_code == 200 and r.json()["state"] == "ENABLED"
    r = await client.post("/api/arms/arm1/hold")
    assert r.status_code == 200
    r = await client.post("/api/arms/arm1/disable")
    assert r.status_code == 200 and r.json()["state"] == "DISABLED" and r.json()["is_homed"]
    r = await client.post("/api/arms/arm1/reset")
    assert r.status_code == 409 and r.json()["field"] == "state"


async def test_bad_requests(client: httpx.AsyncClient) -> None:
    r = await client.get("/api/arms/arm9")
    assert r.status_code == 404 and r.json()["field"] == "arm"
    r = await client.post("/api/arms/arm1/fly")
    assert r.status_code == 422
    r = await client.post("/api/arms/arm1/move_jp", json={"position": [0.0] * 6, "speed": 1})
    assert r.status_code == 422
    r = await client.post("/api/arms/arm1/move_jp", json={"position": "up"})
    assert r.status_code == 422
    r = await client.put("/api/collision", json={"enabled": "maybe"})
    assert r.status_code == 422


def _locs(r: httpx.Response) -> set[tuple[object, ...]]:
    assert r.status_code == 422, r.text
    return {tuple(e["loc"]) for e in r.json()["detail"]}


async def test_numbers_in_a_body_must_be_json_numbers(client: httpx.AsyncClient) -> None:
    n = len((await arm(client))["setpoint_js"])
    for command in ("move_jp", "servo_jp"):
        r = await client.post(f"/api/arms/arm1/{command}", json={"position": [False] * n})
        assert _locs(r) == {("body", "position", j) for j in range(n)}
        r = await client.post(f"/api/arms/arm1/{command}", json={"position": ["0.1"] * n})
        assert _locs(r) == {("body", "position", j) for j in range(n)}
        # JSON integers are numbers: the body is taken, and the disabled arm refuses the command
        r = await client.post(f"/api/arms/arm1/{command}", json={"position": [0] * n})
        assert r.status_code == 409 and r.json()["field"] == "state", r.text
    pose = {"frame": "0", "position": [0.1, 0.0, 0.2]}
    r = await client.post("/api/arms/arm1/move_cp", json={"pose": {**pose, "position": [True, 0.0, 0.2]}})
    assert _locs(r) == {("body", "pose", "position", 0)}
    r = await client.post("/api/arms/arm1/move_cp", json={"pose": pose, "jaw": "0.3"})
    assert _locs(r) == {("body", "jaw")}
    r = await client.post("/api/arms/arm1/move_cp", json={"pose": {**pose, "orientation": [1, 0, 0, 0]}, "jaw": 0})
    assert r.status_code == 409, r.text
    assert _locs(await client.post("/api/arms/arm1/jaw", json={"angle": True})) == {("body", "angle")}
    assert _locs(await client.post("/api/online/stop", json={"wait": False})) == {("body", "wait")}


async def test_rejected_setpoints_name_the_joint_and_move_nothing(
    sim: SimulatedCell, client: httpx.AsyncClient
) -> None:
    state = await homed(client)
    ctl = sim.controllers["arm1"]
    await wait_for(lambda: bool(np.max(np.abs(ctl.q - np.array(state["setpoint_js"]))) < 1e-5), "settled")
    before = ctl.q.copy()
    q = list(state["setpoint_js"])
    q[1] = float(load_cell("aramis").arm("arm1").robot.joint_limits[1, 1]) + 0.01
    r = await client.post("/api/arms/arm1/move_jp", json={"position": q})
    assert r.status_code == 422
    body = r.json()
    assert body["error"] == "joint_limit" and body["field"] == "position" and body["joint"] == 1
    assert "j2" in body["message"]
    nan = json.dumps({"position": [*state["setpoint_js"][:2], math.nan, *state["setpoint_js"][3:]]})
    r = await client.post("/api/arms/arm1/servo_jp", content=nan, headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["error"] == "not_finite" and r.json()["joint"] == 2
    r = await client.post("/api/arms/arm1/servo_jp", json={"position": state["setpoint_js"][:5]})
    assert r.status_code == 422 and r.json()["error"] == "shape"
    after = await arm(client)
    assert after["last_rejection"]["code"] == "shape"
    np.testing.assert_allclose(ctl.q, before, atol=2e-5)


async def test_collision_switch_stop_and_switches(client: httpx.AsyncClient) -> None:
    assert (await client.get("/api/collision")).json() == {"enabled": True}
    r = await client.put("/api/collision", json={"enabled": False})
    assert r.status_code == 200 and r.json() == {"enabled": False}
    assert (await client.get("/api/collision")).json() == {"enabled": False}
    r = await client.get("/api/switches")
    assert r.status_code == 200 and set(r.json()["states"]) >= {"emergency_stop", "clutch"}
    r = await client.post("/api/stop")
    assert r.status_code == 200 and r.json()["count"] == 4


async def test_openapi_documents_the_commands(client: httpx.AsyncClient) -> None:
    paths = (await client.get("/openapi.json")).json()["paths"]
    assert {"/api/arms", "/api/arms/{arm}/servo_jp", "/api/arms/{arm}/move_jp", "/api/stop"} <= set(paths)


async def test_websocket_pushes_the_state(base_url: str) -> None:
    url = base_url.replace("http://", "ws://") + "/ws/state"
    async with websockets.connect(url) as ws:
        first = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
        second = json.loads(await asyncio.wait_for(ws.recv(), 5.0))
    assert [a["arm"] for a in first["arms"]] == ["arm1", "arm2", "arm3", "arm4"]
    assert second["arms"][0]["counters"]["ticks"] > first["arms"][0]["counters"]["ticks"]
