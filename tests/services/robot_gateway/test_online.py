"""Online control through the gateway service: the program's arms start, "Write Data" records them (thesis 3.4.1).

The recorder is the real skill-learning service (SQLite store, JetStream) on a
private NATS server; the gateway is its app with its control process, on its own
connection, as in ``aramis up``. What was recorded is read back through the
recorder's REST API.
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import httpx
import pytest

from services.robot_gateway.main import create_app as create_gateway_app
from services.robot_gateway.online import OnlineControl
from services.robot_gateway.settings import GatewaySettings
from services.skill_learning.main import create_app
from services.skill_learning.settings import SkillLearningSettings
from shared.bus import Bus, EmbeddedNats, _connect_client
from shared.errors import HardwareError
from tests.services.robot_gateway.conftest import SimProcess
from tests.services.skill_learning.conftest import drop_stream


@pytest.fixture
async def recorder(tmp_path: Path, embedded_nats: EmbeddedNats) -> AsyncIterator[httpx.AsyncClient]:
    """The skill-learning service and a client of its REST API."""
    nc = await _connect_client(embedded_nats.url, name="test-online-cleanup", connect_timeout=5)
    cleanup = Bus(nc, url=embedded_nats.url)
    await drop_stream(cleanup)  # the recording stream's subjects overlap any other test's stream
    settings = SkillLearningSettings(
        data_dir=tmp_path / "skill",
        nats_url=embedded_nats.url,
        database_url=f"sqlite+aiosqlite:///{tmp_path / 'store.db'}",
        skill_learning_commit_interval=0.05,
    )
    app = create_app(settings)
    try:
        async with app.router.lifespan_context(app):
            transport = httpx.ASGITransport(app=app)
            async with httpx.AsyncClient(transport=transport, base_url="http://skill") as client:
                yield client
    finally:
        await drop_stream(cleanup)
        await cleanup.close()


@contextlib.asynccontextmanager
async def gateway_app(settings: GatewaySettings, sim: SimProcess) -> AsyncIterator[httpx.AsyncClient]:
    """The gateway service's app (lifespan: bus, control process) and a client of its REST API."""
    app = create_gateway_app(settings, cell=sim.cell)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://gw") as client:
            yield client


@pytest.fixture
async def gateway(
    sim_process: SimProcess, tmp_path: Path, embedded_nats: EmbeddedNats
) -> AsyncIterator[httpx.AsyncClient]:
    settings = GatewaySettings(data_dir=tmp_path / "gw", nats_url=embedded_nats.url)
    async with gateway_app(settings, sim_process) as client:
        yield client


async def _datasets(client: httpx.AsyncClient) -> list[dict[str, Any]]:
    r = await client.get("/api/datasets")
    assert r.status_code == 200, r.text
    data: list[dict[str, Any]] = r.json()["data"]
    return data


async def _arm(client: httpx.AsyncClient, name: str) -> dict[str, Any]:
    r = await client.get(f"/api/arms/{name}")
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    return body


async def test_write_data_records_the_program_from_start_to_stop(
    gateway: httpx.AsyncClient, recorder: httpx.AsyncClient
) -> None:
    body = {"program": "2 arms: manual", "arms": ["arm1", "arm2"], "write_data": True, "dataset": "knot 1"}
    r = await gateway.post("/api/online/start", json={**body, "operator": "mk"})
    assert r.status_code == 200, r.text
    started = r.json()
    assert started["running"] and started["ok"] and started["arms"] == ["arm1", "arm2"]
    assert started["recording"]["ok"] and started["recording"]["recording"]
    # the start answers once the program's arms stand homed
    for name in ("arm1", "arm2"):
        a = await _arm(gateway, name)
        assert a["state"] == "ENABLED" and a["is_homed"] and not a["is_busy"], a
        assert started["arm_states"][name] == {"state": "ENABLED", "is_homed": True, "fault": None}
    assert (await _arm(gateway, "arm3"))["state"] == "DISABLED"  # not in the program
    # a second start while this one runs is refused and changes nothing
    r = await gateway.post("/api/online/start", json={"arms": ["arm3"]})
    assert r.status_code == 409 and r.json()["field"] == "program", r.text
    assert (await _arm(gateway, "arm3"))["state"] == "DISABLED"
    r = await gateway.post("/api/online/stop", json={"wait": 10.0})
    assert r.status_code == 200, r.text
    stopped = r.json()
    assert not stopped["running"] and not stopped["recording"]["recording"]
    assert stopped["recording"]["samples"] > 0
    for name in ("arm1", "arm2"):
        assert (await _arm(gateway, name))["state"] == "ENABLED"  # a stop, not a disable
    (ds,) = await _datasets(recorder)
    assert ds["name"] == "knot 1" and ds["program"] == "2 arms: manual" and ds["operator"] == "mk"
    assert "arm1, arm2" in ds["notes"] and ds["ended"] is not None
    r = await recorder.get(f"/api/datasets/{ds['id']}")
    streams = {s["key"]: s["count"] for s in r.json()["streams"]}
    assert any("arm1" in key and count > 0 for key, count in streams.items()), streams


async def test_a_name_the_recorder_refuses_starts_nothing(
    gateway: httpx.AsyncClient, recorder: httpx.AsyncClient
) -> None:
    r = await gateway.post("/api/online/start", json={"arms": ["arm1"], "write_data": True, "dataset": "taken"})
    assert r.status_code == 200, r.text
    assert (await gateway.post("/api/online/stop", json={})).status_code == 200
    r = await gateway.post("/api/online/start", json={"arms": ["arm2"], "write_data": True, "dataset": "taken"})
    assert r.status_code == 409 and r.json()["field"] == "dataset" and "taken" in r.json()["message"], r.text
    arm2 = await _arm(gateway, "arm2")
    assert arm2["state"] == "DISABLED" and not arm2["is_busy"]
    assert not (await gateway.get("/api/online")).json()["running"]
    assert [d["name"] for d in await _datasets(recorder)] == ["taken"]


async def test_bad_starts_name_the_field(gateway: httpx.AsyncClient) -> None:
    r = await gateway.post("/api/online/start", json={"write_data": True})
    assert r.status_code == 422 and r.json()["field"] == "dataset", r.text
    r = await gateway.post("/api/online/start", json={"arms": []})
    assert r.status_code == 422 and r.json()["field"] == "arms", r.text
    r = await gateway.post("/api/online/stop", json={})
    assert r.status_code == 409, r.text
    arms = (await gateway.get("/api/arms")).json()["data"]
    assert all(a["state"] == "DISABLED" for a in arms)


async def test_an_arm_that_cannot_start_fails_the_start_and_names_itself(
    sim_process: SimProcess, gateway: httpx.AsyncClient
) -> None:
    """arm2's controller has its emergency stop pressed: the start fails (503, ``details.arms`` naming arm2 and
    why), arm1, started before it, is stopped, and online control does not claim to run."""
    await sim_process.send("PUT", "/controllers/arm2/estop", {"active": True})
    r = await gateway.post("/api/online/start", json={"arms": ["arm1", "arm2"]})
    assert r.status_code == 503, r.text
    body = r.json()
    assert body["field"] == "arms" and set(body["details"]["arms"]) == {"arm2"}, body
    assert "arm2" in body["message"]
    assert not (await gateway.get("/api/online")).json()["running"]
    arm1 = await _arm(gateway, "arm1")
    assert arm1["state"] == "ENABLED" and not arm1["is_busy"] and arm1["source"] in ("hold", "stop"), arm1
    assert (await _arm(gateway, "arm2"))["state"] != "ENABLED"
    await sim_process.send("PUT", "/controllers/arm2/estop", {"active": False})


class _Arms:
    """A control client's state as the homing wait reads it (for :meth:`OnlineControl._homed` alone)."""

    def __init__(self, states: dict[str, list[SimpleNamespace]]) -> None:
        self.states = states  # arm -> the states it reports, one per look, the last one kept

    def arm(self, name: str) -> SimpleNamespace:
        seq = self.states[name]
        return seq.pop(0) if len(seq) > 1 else seq[0]


def _state(state: str, homed: bool, busy: bool, fault: str | None = None) -> SimpleNamespace:
    """The fields of an :class:`~services.robot_gateway.status.ArmStatus` the homing wait reads."""
    return SimpleNamespace(state=state, is_homed=homed, is_busy=busy, fault=fault)


async def test_the_homing_wait_names_an_arm_that_faults_on_the_way_and_waits_for_the_others() -> None:
    homing = _state("ENABLED", False, True)
    arms = _Arms(
        {
            "arm1": [homing, homing, _state("ENABLED", True, False)],
            "arm2": [homing, _state("FAULT", False, False, "controller fault: 1100")],
        }
    )
    online = OnlineControl(arms, None)  # type: ignore[arg-type]
    with pytest.raises(HardwareError) as info:
        await online._homed(["arm1", "arm2"])
    assert info.value.field == "arms" and info.value.details["arms"] == {"arm2": "FAULT: controller fault: 1100"}
    arms = _Arms({"arm1": [homing, homing, _state("ENABLED", True, False)], "arm2": [_state("ENABLED", True, False)]})
    await OnlineControl(arms, None)._homed(["arm1", "arm2"])  # type: ignore[arg-type]
    assert arms.states["arm1"] == [_state("ENABLED", True, False)]  # it looked until arm1 stood homed
    stopped = _Arms({"arm1": [_state("ENABLED", False, False)]})
    with pytest.raises(HardwareError, match="stopped before it was homed"):
        await OnlineControl(stopped, None)._homed(["arm1"])  # type: ignore[arg-type]


async def test_over_rest_no_recorder_on_the_bus_starts_nothing(
    sim_process: SimProcess, tmp_path: Path, embedded_nats: EmbeddedNats
) -> None:
    settings = GatewaySettings(data_dir=tmp_path, nats_url=embedded_nats.url)
    async with gateway_app(settings, sim_process) as client:
        r = await client.post("/api/online/start", json={"write_data": True, "dataset": "x"})
        assert r.status_code in (503, 504) and "recording" in r.json()["message"], r.text
        r = await client.post("/api/online/start", json={"arms": ["arm9"]})
        assert r.status_code == 404 and r.json()["field"] == "arm", r.text
        r = await client.post("/api/online/start", json={"program": 3})
        assert r.status_code == 422, r.text
        r = await client.get("/api/online")
        assert r.json()["running"] is False
        assert all(a["state"] == "DISABLED" for a in (await client.get("/api/arms")).json()["data"])
