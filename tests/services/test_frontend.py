"""The frontend against a real NATS server: health from heartbeats, the cell, the static UI."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from services.frontend.main import create_app
from services.frontend.settings import FrontendSettings

DEADLINE = 15.0


@pytest.fixture
def client(tmp_path: Path, nats_url: str) -> Iterator[TestClient]:
    settings = FrontendSettings(data_dir=tmp_path, nats_url=nats_url, cell="endopar")
    with TestClient(create_app(settings)) as c:
        yield c


def _wait_for_service(client: TestClient, name: str) -> dict[str, object]:
    end = time.monotonic() + DEADLINE
    while time.monotonic() < end:
        body = client.get("/api/health").json()
        for entry in body["data"]:
            if entry["service"] == name and entry["alive"]:
                return dict(entry)
        time.sleep(0.05)
    raise AssertionError(f"{name} never reported alive")


def test_health_lists_the_frontend_from_its_own_heartbeat(client: TestClient, nats_url: str) -> None:
    entry = _wait_for_service(client, "frontend")
    assert entry["status"] == "ok"
    assert client.get("/api/health").json()["bus"] == nats_url


def test_cell_endpoint_serves_the_configured_cell(client: TestClient) -> None:
    cell = client.get("/api/cell").json()
    assert cell["name"] == "endopar"
    assert {a["model"] for a in cell["arms"]} >= {"kuka_kr6_2"}
    cells = client.get("/api/cells").json()
    assert set(cells["data"]) >= {"aramis", "endopar"} and cells["count"] == len(cells["data"])


def test_static_ui_is_served_from_the_same_origin(client: TestClient) -> None:
    page = client.get("/")
    assert page.status_code == 200 and "<title>ARAMIS</title>" in page.text
    assert client.get("/app.js").status_code == 200


def test_websocket_pushes_health(client: TestClient) -> None:
    _wait_for_service(client, "frontend")
    with client.websocket_connect("/ws/health") as ws:
        message = ws.receive_json()
    assert any(e["service"] == "frontend" for e in message["data"])


def test_unknown_route_is_404_not_500(client: TestClient) -> None:
    assert client.get("/api/nothing").status_code == 404
