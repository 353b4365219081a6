"""The frontend against a real NATS server: health from heartbeats, the cell, the static UI."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import uvicorn
from fastapi import FastAPI, Request, Response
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


@pytest.fixture
def upstream() -> Iterator[str]:
    """A real HTTP service on a free port, standing in for one of the services."""
    app = FastAPI()

    @app.get("/api/things/{x}")
    async def thing(x: str, q: int = 0) -> dict[str, object]:
        return {"x": x, "q": q}

    @app.post("/api/echo")
    async def echo(request: Request) -> Response:
        return Response(content=await request.body(), media_type="application/octet-stream", status_code=201)

    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    end = time.monotonic() + DEADLINE
    while not server.started:
        assert time.monotonic() < end and thread.is_alive(), "upstream did not start"
        time.sleep(0.01)
    port = server.servers[0].sockets[0].getsockname()[1]
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=10)


def _dead_url() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"http://127.0.0.1:{s.getsockname()[1]}"


def test_services_are_reached_through_the_frontend_origin(tmp_path: Path, nats_url: str, upstream: str) -> None:
    settings = FrontendSettings(
        data_dir=tmp_path, nats_url=nats_url, frontend_upstreams={"store": upstream, "down": _dead_url()}
    )
    with TestClient(create_app(settings)) as c:
        assert c.get("/api/store/things/a", params={"q": 3}).json() == {"x": "a", "q": 3}
        posted = c.post("/api/store/echo", content=b"\x00\x01raw")
        assert posted.status_code == 201 and posted.content == b"\x00\x01raw"
        assert c.get("/api/store/nothing").status_code == 404
        unknown = c.get("/api/nosuch/x")
        assert unknown.status_code == 404 and "no service 'nosuch'" in unknown.json()["message"]
        down = c.get("/api/down/x")
        assert down.status_code == 503 and "'down'" in down.json()["message"]
        # The frontend's own routes are not forwarded.
        assert c.get("/api/cell").json()["name"] == "aramis"
