"""The frontend against a real NATS server and real upstream servers: health, the cell, the static UI, the proxy.

The proxy tests stand real uvicorn servers behind the frontend
(:mod:`tests.services.serving`): what they check lives in the connections
between the two (a connection the upstream closes after a 500, a path that
httpx would normalize, a transport error), which an in-process transport
does not have.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI, Request, Response
from fastapi.testclient import TestClient

from services.frontend import proxy
from services.frontend.main import create_app
from services.frontend.settings import FrontendSettings
from services.http import DEFAULT_BODY_LIMIT
from tests.services.serving import serving
from tests.system import free_port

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
    assert page.status_code == 200 and "<title>ARAMIS workbench</title>" in page.text
    assert client.get("/js/main.js").status_code == 200
    assert client.get("/vendor/three/three.module.js").status_code == 200  # vendored: nothing from a CDN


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

    with serving(app) as url:
        yield url


def _dead_url() -> str:
    return f"http://127.0.0.1:{free_port()}"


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
        assert down.status_code == 502 and "'down'" in down.json()["message"]
        assert down.json()["error"] == "upstream_error" and "not reachable" in down.json()["message"]
        # The frontend's own routes are not forwarded.
        assert c.get("/api/cell").json()["name"] == "aramis"


@contextlib.contextmanager
def _front(tmp_path: Path, nats_url: str, **upstreams: str) -> Iterator[httpx.Client]:
    """The frontend served by uvicorn too, and a client of it.

    Not ``TestClient``: it decodes a percent-encoded path twice (``%252e`` reaches the app as ``.``),
    where a server decodes it once.
    """
    app = create_app(FrontendSettings(data_dir=tmp_path, nats_url=nats_url, frontend_upstreams=upstreams))
    with serving(app) as url, httpx.Client(base_url=url, timeout=DEADLINE) as client:
        yield client


def _plain_upstream() -> FastAPI:
    """A service without the ARAMIS plumbing: a 500 from it does not say ``Connection: close``."""
    app = FastAPI()
    moves: list[int] = []
    app.state.moves = moves

    @app.get("/api/boom")
    async def boom() -> None:
        raise RuntimeError("boom")

    @app.post("/api/move")
    async def move() -> dict[str, int]:
        moves.append(1)
        return {"moves": len(moves)}

    @app.get("/api/things/{x}")
    async def thing(x: str) -> dict[str, str]:
        return {"x": x}

    @app.get("/health")
    async def root_health() -> dict[str, str]:
        return {"outside": "/api"}

    @app.post("/api/datasets/import")
    async def import_body(request: Request) -> dict[str, int]:
        return {"bytes": len(await request.body())}

    return app


def test_a_connection_that_carried_a_5xx_is_never_used_again(tmp_path: Path, nats_url: str) -> None:
    upstream_app = _plain_upstream()
    # The upstream closes the connection after a 500 only once the client spoke on it again (see serving).
    with serving(upstream_app, hold_close_after_error=True) as url, _front(tmp_path, nats_url, plain=url) as c:
        for _ in range(3):
            boom = c.get("/api/plain/boom")
            assert boom.status_code == 500 and boom.text == "Internal Server Error"
            moved = c.post("/api/plain/move")
            assert moved.status_code == 200, moved.text
    # Each POST reached the service exactly once: nothing is retried.
    assert upstream_app.state.moves == [1, 1, 1]


@pytest.mark.parametrize(
    ("raw", "shown"),
    [
        ("/api/robot_gateway/..%2Fopenapi.json", "'../openapi.json'"),
        ("/api/robot_gateway/%2e%2e/health", "'../health'"),
        ("/api/robot_gateway/things/%2E/x", "'things/./x'"),
        ("/api/robot_gateway/arms/%00", "'arms/\\x00'"),
        ("/api/robot_gateway/things/a%5C..%5Chealth", "'things/a\\\\..\\\\health'"),
        ("/api/robot_gateway/things/%7F", "'things/\\x7f'"),
    ],
)
def test_paths_that_leave_the_api_prefix_or_hold_control_characters_are_refused(
    tmp_path: Path, nats_url: str, raw: str, shown: str
) -> None:
    with serving(_plain_upstream()) as url, _front(tmp_path, nats_url, robot_gateway=url) as c:
        r = c.get(raw)
        assert r.status_code == 400, (r.status_code, r.text)
        body = r.json()
        assert body["error"] == "invalid_path" and body["field"] == "path"
        assert shown in body["message"] and "'robot_gateway'" in body["message"], body


def test_a_forwarded_path_is_decoded_once_as_the_client_meant_it(tmp_path: Path, nats_url: str) -> None:
    with serving(_plain_upstream()) as url, _front(tmp_path, nats_url, robot_gateway=url) as c:
        # An encoded percent arrives as a percent, not as the dot it would become if decoded twice.
        assert c.get("/api/robot_gateway/things/%252e%252e").json() == {"x": "%2e%2e"}
        assert c.get("/api/robot_gateway/things/a%2Fb%3Fc").status_code == 404  # a/b?c: two segments upstream
        assert c.get("/api/robot_gateway/things/caf%C3%A9").json() == {"x": "café"}
        assert c.get("/api/robot_gateway/things/a%20b", params={"q": "1 2"}).json() == {"x": "a b"}


def test_transport_errors_are_502_and_504_naming_the_service(
    tmp_path: Path, nats_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    release = threading.Event()
    slow = FastAPI()

    @slow.get("/api/slow")
    async def wait() -> dict[str, bool]:
        await asyncio.to_thread(release.wait, 10.0)
        return {"late": True}

    hits: list[bytes] = []

    def hang_up(conn: socket.socket) -> None:
        # Reads one request, counts it and closes without an answer.
        with conn:
            conn.settimeout(10.0)
            data = b""
            while b"\r\n\r\n" not in data and (chunk := conn.recv(65536)):
                data += chunk
            hits.append(data)

    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        broken = f"http://127.0.0.1:{listener.getsockname()[1]}"

        listener.settimeout(0.05)
        done = threading.Event()

        def accept() -> None:
            # Every connection until the test is done, so that a retry would be counted too.
            while not done.is_set():
                try:
                    conn, _addr = listener.accept()
                except TimeoutError:
                    continue
                hang_up(conn)

        acceptor = threading.Thread(target=accept, daemon=True)
        acceptor.start()
        monkeypatch.setattr(proxy, "TIMEOUT", httpx.Timeout(0.3, connect=2.0))
        try:
            with serving(slow) as slow_url, _front(tmp_path, nats_url, slow=slow_url, broken=broken) as c:
                r = c.get("/api/slow/slow")
                assert r.status_code == 504 and r.json()["error"] == "upstream_timeout"
                assert "'slow'" in r.json()["message"]
                release.set()
                r = c.post("/api/broken/arms/arm1/move_jp", json={"position": [0.0] * 6})
                assert r.status_code == 502 and r.json()["error"] == "upstream_error"
                assert "'broken'" in r.json()["message"] and "broke off" in r.json()["message"]
        finally:
            release.set()
            done.set()
            acceptor.join(timeout=DEADLINE)
    # A POST that may have arrived is not sent again.
    assert len(hits) == 1 and hits[0].startswith(b"POST /api/arms/arm1/move_jp ")


def test_bodies_over_the_limit_of_the_route_they_are_forwarded_to_are_refused_at_the_door(
    tmp_path: Path, nats_url: str
) -> None:
    upstream_app = _plain_upstream()
    seen: list[int] = []

    @upstream_app.post("/api/sink")
    async def sink(request: Request) -> dict[str, int]:
        seen.append(len(await request.body()))
        return {"bytes": seen[-1]}

    def chunks(total: int) -> Iterator[bytes]:
        for _ in range(total // 65536):
            yield b"x" * 65536

    with serving(upstream_app) as url, _front(tmp_path, nats_url, store=url, skill_learning=url) as c:
        r = c.post("/api/store/sink", content=b"x" * (DEFAULT_BODY_LIMIT + 1))
        assert r.status_code == 413 and "1 MiB" in r.json()["message"]
        assert c.post("/api/store/sink", content=chunks(2 * DEFAULT_BODY_LIMIT)).status_code == 413
        assert seen == []  # refused before anything was forwarded
        assert c.post("/api/store/sink", content=b"x" * DEFAULT_BODY_LIMIT).json() == {"bytes": DEFAULT_BODY_LIMIT}
        # The dataset import takes more, through the door as at the service.
        big = 3 * DEFAULT_BODY_LIMIT
        assert c.post("/api/skill_learning/datasets/import", content=b"x" * big).json() == {"bytes": big}
        assert c.post("/api/skill_learning/datasets/import", content=chunks(big)).json() == {"bytes": big}
        assert c.post("/api/store/datasets/import", content=b"x" * big).status_code == 413


def test_a_services_openapi_and_docs_work_through_the_door(tmp_path: Path, nats_url: str) -> None:
    with serving(_plain_upstream()) as url, _front(tmp_path, nats_url, plain=url) as c:
        document = c.get("/api/plain/openapi.json").json()
        assert document["servers"] == [{"url": "/api/plain"}]
        assert set(document["paths"]) == {"/boom", "/move", "/things/{x}", "/datasets/import"}  # not /health
        assert set(document["paths"]["/move"]) == {"post"}
        page = c.get("/api/plain/docs").text
        assert "'/api/plain/openapi.json'" in page and "https://" not in page
        assert '"/docs-assets/swagger-ui-bundle.js"' in page
        assert "/docs-assets/redoc.standalone.js" in c.get("/api/plain/redoc").text
        assert c.get("/docs-assets/swagger-ui-bundle.js").status_code == 200
        assert c.get("/api/nosuch/docs").status_code == 404
        # The frontend's own docs: its routes, not the proxy's catch-all.
        assert "/docs-assets/swagger-ui.css" in c.get("/docs").text
        own = c.get("/openapi.json").json()["paths"]
        assert {"/api/health", "/api/cell", "/api/cells"} <= set(own) and not any("{service}" in p for p in own)


def test_front_door_openapi_keeps_only_what_the_door_forwards() -> None:
    document = {
        "openapi": "3.1.0",
        "paths": {
            "/api/arms": {"get": {"summary": "a"}, "head": {}, "parameters": []},
            "/api/docs": {"get": {}},
            "/api/only-head": {"head": {}},
            "/openapi.json": {"get": {}},
            "/api": {"get": {}},
        },
    }
    out = proxy.front_door_openapi(document, "robot_gateway")
    assert out["paths"] == {"/arms": {"get": {"summary": "a"}, "parameters": []}}
    assert out["servers"] == [{"url": "/api/robot_gateway"}] and out["openapi"] == "3.1.0"
    assert "/api/arms" in document["paths"]  # the service's document is not changed in place
