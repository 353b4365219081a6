"""The shared HTTP plumbing: error handlers, the request body limit, offline docs, and that every service has them.

Bad input is a 4xx naming the field, never a 500, even when it holds NaN or
inf; an unexpected exception is a JSON 500 after which no client reuses the
connection; a body over its route's limit is a 413 before the app holds it.
"""

from __future__ import annotations

import importlib
import socket
from collections.abc import AsyncIterator, Iterable, Iterator

import httpx
import pytest
from fastapi import FastAPI, Request
from pydantic import BaseModel

from services.http import (
    DEFAULT_BODY_LIMIT,
    ROUTE_BODY_LIMITS,
    BodyLimit,
    install_error_handlers,
    install_http,
    route_body_limits,
)
from services.skill_learning.api import MAX_IMPORT_BYTES
from shared.errors import AramisError, InvalidInput
from tests.services.serving import serving


class Body(BaseModel):
    position: list[float]
    mode: int


def _app() -> FastAPI:
    app = FastAPI()
    install_error_handlers(app)

    @app.post("/echo")
    async def echo(body: Body) -> dict[str, object]:
        return {"ok": True}

    @app.post("/refuse")
    async def refuse(body: Body) -> dict[str, object]:
        raise InvalidInput("position is not finite", field="position", value=body.position[0])

    return app


async def test_non_finite_input_is_echoed_in_a_422_not_a_500() -> None:
    transport = httpx.ASGITransport(app=_app())
    async with httpx.AsyncClient(transport=transport, base_url="http://t") as client:
        # Python's json writes -Infinity / NaN; a client library may send them.
        json = {"content-type": "application/json"}
        r = await client.post("/echo", content=b'{"position": [1.0, -Infinity], "mode": NaN}', headers=json)
        assert r.status_code == 422
        assert any(e["loc"] == ["body", "mode"] for e in r.json()["detail"])
        r = await client.post("/refuse", content=b'{"position": [Infinity], "mode": 1}', headers=json)
        assert r.status_code == 422
        body = r.json()
        assert body["field"] == "position" and body["details"]["value"] == "inf"


# --- the catch-all 500 ---------------------------------------------------------------------------------------------


def _failing_app() -> FastAPI:
    app = FastAPI(docs_url=None, redoc_url=None)
    install_http(app, service="test")
    moves: list[int] = []
    app.state.moves = moves

    @app.get("/api/boom")
    async def boom() -> None:
        raise RuntimeError("a bug, with a secret in its message")

    @app.post("/api/move")
    async def move() -> dict[str, int]:
        moves.append(1)
        return {"moves": len(moves)}

    return app


def test_an_unexpected_exception_is_a_json_500_that_closes_the_connection() -> None:
    app = _failing_app()
    # The server closes the connection late (see tests.services.serving): the client must not have pooled it.
    with serving(app, hold_close_after_error=True) as url, httpx.Client(base_url=url, timeout=10.0) as client:
        for _ in range(3):
            r = client.get("/api/boom")
            assert r.status_code == 500 and r.headers["connection"] == "close"
            body = r.json()
            assert body["error"] == "internal_error" and "RuntimeError" in body["message"]
            assert "secret" not in body["message"]
            # A POST right after: on a fresh connection, run once.
            assert client.post("/api/move").status_code == 200
    assert app.state.moves == [1, 1, 1]


# --- the body limit ------------------------------------------------------------------------------------------------


def _sink_app(service: str = "test") -> FastAPI:
    """``/api/sink`` reads the body as it streams and keeps what it got; ``/api/datasets/import`` the same."""
    app = FastAPI(docs_url=None, redoc_url=None)
    install_http(app, service=service)
    seen: list[int] = []
    app.state.seen = seen

    async def sink(request: Request) -> dict[str, int]:
        n = 0
        async for chunk in request.stream():
            n += len(chunk)
            seen.append(n)
        return {"bytes": n}

    app.add_api_route("/api/sink", sink, methods=["POST"])
    app.add_api_route("/api/datasets/import", sink, methods=["POST"])

    @app.post("/api/json")
    async def json_body(body: Body) -> dict[str, int]:
        return {"mode": body.mode}

    return app


async def _chunks(total: int, size: int = 64 * 1024) -> AsyncIterator[bytes]:
    sent = 0
    while sent < total:
        n = min(size, total - sent)
        sent += n
        yield b"x" * n


async def test_a_declared_length_over_the_limit_is_refused_before_the_app_runs() -> None:
    app = _sink_app()
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t") as client:
        r = await client.post("/api/sink", content=b"x" * (DEFAULT_BODY_LIMIT + 1))
        assert r.status_code == 413 and r.headers["connection"] == "close"
        body = r.json()
        assert body["error"] == "body_too_large" and body["field"] == "body"
        assert "1 MiB (1048576 bytes)" in body["message"] and "POST /api/sink" in body["message"]
        assert body["details"] == {"limit": DEFAULT_BODY_LIMIT, "content_length": DEFAULT_BODY_LIMIT + 1}
        assert app.state.seen == []
        # At the limit it passes.
        r = await client.post("/api/sink", content=b"x" * DEFAULT_BODY_LIMIT)
        assert r.status_code == 200 and r.json() == {"bytes": DEFAULT_BODY_LIMIT}


async def test_a_chunked_body_is_counted_as_it_streams_and_the_app_never_holds_more_than_the_limit() -> None:
    app = _sink_app()
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t") as client:
        r = await client.post("/api/sink", content=_chunks(3 * DEFAULT_BODY_LIMIT))
        assert r.status_code == 413 and "1 MiB" in r.json()["message"]
        assert r.json()["details"] == {"limit": DEFAULT_BODY_LIMIT}
        assert app.state.seen and max(app.state.seen) <= DEFAULT_BODY_LIMIT
        # FastAPI's own body parsing meets the same limit (not its "error parsing the body" 400).
        r = await client.post("/api/json", content=_chunks(2 * DEFAULT_BODY_LIMIT))
        assert r.status_code == 413
        r = await client.post("/api/sink", content=_chunks(DEFAULT_BODY_LIMIT))
        assert r.status_code == 200 and r.json() == {"bytes": DEFAULT_BODY_LIMIT}


async def test_the_dataset_import_takes_a_larger_body_and_only_there() -> None:
    limit = ROUTE_BODY_LIMITS["skill_learning"]["/api/datasets/import"]
    # The route's own check after buffering (services.skill_learning.api) and the middleware's agree.
    assert limit == MAX_IMPORT_BYTES
    app = _sink_app("skill_learning")
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t") as client:
        big = 3 * DEFAULT_BODY_LIMIT
        r = await client.post("/api/datasets/import", content=b"x" * big)
        assert r.status_code == 200 and r.json() == {"bytes": big}
        r = await client.post("/api/datasets/import", content=_chunks(big))
        assert r.status_code == 200 and r.json() == {"bytes": big}
        assert (await client.post("/api/sink", content=b"x" * big)).status_code == 413
        # Over the larger limit: refused from the declared length, nothing sent to the app.
        headers = {"content-length": str(limit + 1)}
        r = await client.post("/api/datasets/import", content=_chunks(16), headers=headers)
        assert r.status_code == 413 and "512 MiB" in r.json()["message"]
    trajectories = ROUTE_BODY_LIMITS["robot_gateway"]["/api/trajectories"]
    assert route_body_limits("frontend") == {
        "/api/skill_learning/datasets/import": limit,
        "/api/robot_gateway/trajectories": trajectories,
    }
    assert route_body_limits("robot_gateway") == {"/api/trajectories": trajectories}
    assert route_body_limits("device_sim") == {}


def _raw_exchange(url: str, head: bytes, body: Iterable[bytes] = ()) -> tuple[bytes, bytes]:
    """Send ``head`` and ``body`` on a socket of its own; the response's head and body, read until the server closes."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=10.0) as s:
        s.sendall(head)
        for chunk in body:
            s.sendall(chunk)
        data = b""
        while chunk := s.recv(65536):  # the timeout bounds it; a server that keeps the connection fails the test
            data += chunk
    response_head, _, response_body = data.partition(b"\r\n\r\n")
    return response_head, response_body


def test_a_real_server_answers_413_without_reading_the_body_and_closes() -> None:
    with serving(_sink_app()) as url:
        declared = b"POST /api/sink HTTP/1.1\r\nhost: t\r\ncontent-length: 2097152\r\n\r\n"
        head, body = _raw_exchange(url, declared)  # the body is never sent: the answer comes without it
        assert head.startswith(b"HTTP/1.1 413") and b"connection: close" in head.lower()
        assert b"1 MiB" in body

        def chunked() -> Iterator[bytes]:
            # One byte over the limit, then nothing: the server answers when it has counted it.
            for n in [65536] * (DEFAULT_BODY_LIMIT // 65536) + [1]:
                yield b"%x\r\n" % n + b"x" * n + b"\r\n"

        streamed = b"POST /api/sink HTTP/1.1\r\nhost: t\r\ntransfer-encoding: chunked\r\n\r\n"
        head, body = _raw_exchange(url, streamed, chunked())
        assert head.startswith(b"HTTP/1.1 413") and b"1 MiB" in body


# --- docs ----------------------------------------------------------------------------------------------------------


async def test_docs_load_their_assets_from_the_service_itself() -> None:
    app = _sink_app()
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://t") as client:
        page = (await client.get("/docs")).text
        assert "/docs-assets/swagger-ui-bundle.js" in page and "/docs-assets/swagger-ui.css" in page
        assert "'/openapi.json'" in page and "https://" not in page
        redoc = (await client.get("/redoc")).text
        assert "/docs-assets/redoc.standalone.js" in redoc and "https://" not in redoc
        for name in ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js", "favicon.png"):
            r = await client.get(f"/docs-assets/{name}")
            assert r.status_code == 200 and len(r.content) > 1000, name
        assert (await client.get("/openapi.json")).json()["paths"].keys() >= {"/api/sink", "/api/json"}
    with pytest.raises(ValueError, match="docs_url=None"):
        install_http(FastAPI(), service="test")


@pytest.mark.parametrize("name", ["robot_gateway", "skill_learning", "device_sim", "frontend"])
def test_every_service_app_has_the_plumbing(name: str) -> None:
    main = importlib.import_module(f"services.{name}.main")
    app: FastAPI = main.create_app()
    assert app.docs_url is None and app.redoc_url is None
    paths = {getattr(r, "path", None) for r in app.routes}
    assert {"/docs", "/redoc", "/docs-assets"} <= paths
    limits = [m for m in app.user_middleware if m.cls is BodyLimit]  # type: ignore[comparison-overlap]
    assert len(limits) == 1 and limits[0].kwargs["routes"] == route_body_limits(name)
    assert Exception in app.exception_handlers and AramisError in app.exception_handlers
