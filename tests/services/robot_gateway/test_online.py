"""Online control through the gateway: the program's arms start, "Write Data" records them (thesis 3.4.1).

The recorder is the real skill-learning service (SQLite store, JetStream) on a
private NATS server; the gateway has its own connection, as in ``aramis up``.
What was recorded is read back through the recorder's REST API.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.device_sim.host import SimulatedCell
from services.robot_gateway.gateway import Gateway
from services.robot_gateway.main import create_app as create_gateway_app
from services.robot_gateway.online import OnlineStart, OnlineStop
from services.robot_gateway.settings import GatewaySettings
from services.skill_learning.main import create_app
from services.skill_learning.settings import SkillLearningSettings
from shared.bus import Bus, EmbeddedNats, _connect_client
from shared.errors import InvalidInput, StateConflict
from shared.schemas.state import OperatingState
from tests.services.skill_learning.conftest import drop_stream
from tests.waiting import wait_for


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


@pytest.fixture
async def gateway(sim: SimulatedCell, tmp_path: Path, embedded_nats: EmbeddedNats) -> AsyncIterator[Gateway]:
    nc = await _connect_client(embedded_nats.url, name="test-online-gateway", connect_timeout=5)
    bus = Bus(nc, url=embedded_nats.url)
    gw = Gateway(sim.cell, GatewaySettings(data_dir=tmp_path / "gw", nats_url=embedded_nats.url), bus)
    await gw.start()
    try:
        yield gw
    finally:
        await gw.stop()
        await bus.close()


async def _datasets(client: httpx.AsyncClient) -> list[dict[str, Any]]:
    r = await client.get("/api/datasets")
    assert r.status_code == 200, r.text
    data: list[dict[str, Any]] = r.json()["data"]
    return data


async def test_write_data_records_the_program_from_start_to_stop(gateway: Gateway, recorder: httpx.AsyncClient) -> None:
    started = await gateway.online.start(
        OnlineStart(program="2 arms: manual", arms=["arm1", "arm2"], write_data=True, dataset="knot 1", operator="mk")
    )
    assert started["running"] and started["arms"] == ["arm1", "arm2"]
    assert started["recording"]["ok"] and started["recording"]["recording"]
    arm1, arm2, arm3 = (gateway.arm(n) for n in ("arm1", "arm2", "arm3"))
    await wait_for(lambda: arm1.sm.is_homed and arm2.sm.is_homed, "both arms homed")
    assert arm3.state is OperatingState.DISABLED  # not in the program
    # a second start while this one runs is refused and changes nothing
    with pytest.raises(StateConflict) as info:
        await gateway.online.start(OnlineStart(arms=["arm3"]))
    assert info.value.field == "program" and arm3.state is OperatingState.DISABLED
    stopped = await gateway.online.stop(OnlineStop(wait=10.0))
    assert not stopped["running"] and not stopped["recording"]["recording"]
    assert stopped["recording"]["samples"] > 0
    assert all(rt.state is OperatingState.ENABLED for rt in (arm1, arm2))  # a stop, not a disable
    (ds,) = await _datasets(recorder)
    assert ds["name"] == "knot 1" and ds["program"] == "2 arms: manual" and ds["operator"] == "mk"
    assert "arm1, arm2" in ds["notes"] and ds["ended"] is not None
    r = await recorder.get(f"/api/datasets/{ds['id']}")
    streams = {s["key"]: s["count"] for s in r.json()["streams"]}
    assert any("arm1" in key and count > 0 for key, count in streams.items()), streams


async def test_a_name_the_recorder_refuses_starts_nothing(gateway: Gateway, recorder: httpx.AsyncClient) -> None:
    await gateway.online.start(OnlineStart(arms=["arm1"], write_data=True, dataset="taken"))
    await gateway.online.stop(OnlineStop())
    arm2 = gateway.arm("arm2")
    with pytest.raises(StateConflict) as info:
        await gateway.online.start(OnlineStart(arms=["arm2"], write_data=True, dataset="taken"))
    assert info.value.field == "dataset" and "taken" in info.value.message
    assert arm2.state is OperatingState.DISABLED and not arm2.sm.is_busy
    assert not gateway.online.running
    assert [d["name"] for d in await _datasets(recorder)] == ["taken"]


async def test_bad_starts_name_the_field(gateway: Gateway) -> None:
    with pytest.raises(InvalidInput) as info:
        await gateway.online.start(OnlineStart(write_data=True))
    assert info.value.field == "dataset"
    with pytest.raises(InvalidInput) as info2:
        await gateway.online.start(OnlineStart(arms=[]))
    assert info2.value.field == "arms"
    with pytest.raises(StateConflict):
        await gateway.online.stop(OnlineStop())
    assert all(rt.state is OperatingState.DISABLED for rt in gateway.arms.values())


async def test_write_data_without_a_bus_is_refused(sim: SimulatedCell, tmp_path: Path) -> None:
    gw = Gateway(sim.cell, GatewaySettings(data_dir=tmp_path))
    await gw.start()
    try:
        with pytest.raises(StateConflict) as info:
            await gw.online.start(OnlineStart(write_data=True, dataset="x"))
        assert info.value.field == "write_data"
        assert all(rt.state is OperatingState.DISABLED for rt in gw.arms.values())
    finally:
        await gw.stop()


async def test_over_rest_no_recorder_on_the_bus_starts_nothing(
    sim: SimulatedCell, tmp_path: Path, embedded_nats: EmbeddedNats
) -> None:
    app = create_gateway_app(GatewaySettings(data_dir=tmp_path, nats_url=embedded_nats.url), cell=sim.cell)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://gw") as client:
            r = await client.post("/api/online/start", json={"write_data": True, "dataset": "x"})
            assert r.status_code in (503, 504) and "recording" in r.json()["message"], r.text
            r = await client.post("/api/online/start", json={"arms": ["arm9"]})
            assert r.status_code == 404 and r.json()["field"] == "arm", r.text
            r = await client.post("/api/online/start", json={"program": 3})
            assert r.status_code == 422, r.text
            r = await client.get("/api/online")
            assert r.json()["running"] is False
            assert all(a["state"] == "DISABLED" for a in (await client.get("/api/arms")).json()["data"])
