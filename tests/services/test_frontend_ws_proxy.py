"""The frontend's websocket proxy (``/ws/<service>/<path>``), both ends real servers, a real websocket client."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path

import pytest
import websockets
from fastapi import FastAPI, WebSocket, WebSocketDisconnect
from websockets.exceptions import ConnectionClosed

from services.frontend.main import create_app
from services.frontend.settings import FrontendSettings
from tests.services.serving import serving
from tests.system import free_port

TIMEOUT = 10.0


def _service() -> FastAPI:
    app = FastAPI()

    @app.websocket("/ws/echo")
    async def echo(websocket: WebSocket) -> None:
        await websocket.accept()
        await websocket.send_text(f"hello {websocket.query_params.get('who', 'nobody')}")
        try:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    return
                if message.get("text") == "bye":
                    await websocket.close(code=4001, reason="asked to")
                    return
                if (text := message.get("text")) is not None:
                    await websocket.send_text(text.upper())
                else:
                    await websocket.send_bytes(bytes(reversed(message["bytes"])))
        except WebSocketDisconnect:
            return

    return app


@pytest.fixture
def front(tmp_path: Path, nats_url: str) -> Iterator[str]:
    with serving(_service()) as upstream:
        dead = f"http://127.0.0.1:{free_port()}"
        settings = FrontendSettings(
            data_dir=tmp_path, nats_url=nats_url, frontend_upstreams={"svc": upstream, "down": dead}
        )
        with serving(create_app(settings)) as url:
            yield "ws" + url[len("http") :]


def _run(coro: object) -> object:
    return asyncio.run(asyncio.wait_for(coro, TIMEOUT))  # type: ignore[arg-type]


def test_messages_pass_both_ways_with_the_query(front: str) -> None:
    async def talk() -> list[object]:
        async with websockets.connect(f"{front}/ws/svc/echo?who=surgeon") as ws:
            got: list[object] = [await ws.recv()]
            await ws.send("tie")
            got.append(await ws.recv())
            await ws.send(b"\x01\x02\x03")
            got.append(await ws.recv())
            return got

    assert _run(talk()) == ["hello surgeon", "TIE", b"\x03\x02\x01"]


def test_the_upstreams_close_code_and_reason_reach_the_browser(front: str) -> None:
    async def talk() -> tuple[int, str]:
        async with websockets.connect(f"{front}/ws/svc/echo") as ws:
            await ws.recv()
            await ws.send("bye")
            with pytest.raises(ConnectionClosed):
                await ws.recv()
            assert ws.close_code is not None
            return ws.close_code, ws.close_reason or ""

    assert _run(talk()) == (4001, "asked to")


@pytest.mark.parametrize(
    ("path", "code", "words"),
    [
        ("/ws/nosuch/echo", 1008, "no service 'nosuch'"),
        ("/ws/svc/a/%2e%2e/echo", 1008, "'..'"),
        ("/ws/down/echo", 1011, "service 'down'"),
    ],
)
def test_what_cannot_be_forwarded_closes_with_a_reason(front: str, path: str, code: int, words: str) -> None:
    async def talk() -> tuple[int | None, str]:
        async with websockets.connect(f"{front}{path}") as ws:
            with pytest.raises(ConnectionClosed):
                await ws.recv()
            return ws.close_code, ws.close_reason or ""

    got_code, reason = _run(talk())  # type: ignore[misc]
    assert got_code == code and words in reason
