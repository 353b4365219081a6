"""Websocket reverse proxy: ``/ws/<service>/<path>`` in the browser is ``<upstream>/ws/<path>`` of the service.

The browser keeps one origin for its websockets as for REST (docs/architecture.md, "Data flow"): the
workbench's live views (the gateway's ``/ws/state``) connect to the frontend, which opens the service's
websocket and relays messages both ways, text as text and bytes as bytes, until either side closes.

* A service not in ``frontend_upstreams``, or a path that would leave the service's ``/ws`` (the checks of
  the REST door, :func:`services.frontend.proxy._check_path`): the socket is accepted and closed at once
  with 1008 (policy violation) and the reason, before anything is opened upstream.
* A service that cannot be reached or refuses the handshake: the browser's socket is accepted and closed at
  once with 1011 (internal error) and a reason naming the service, so the page can say what is wrong
  instead of seeing a bare failed handshake.
* The upstream closing: the browser's socket closes with the upstream's code (1000 where it gave none);
  the browser leaving closes the upstream socket.

Nothing is buffered beyond the message in flight: a slow browser holds up the upstream's sends (websockets'
own flow control), which for the gateway's state stream means fewer, fresher messages, never a growing queue.
"""

from __future__ import annotations

import asyncio
import contextlib
from urllib.parse import quote

import websockets
from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from websockets.asyncio.client import ClientConnection
from websockets.exceptions import ConnectionClosed

from services.frontend.proxy import _PATH_SAFE, _check_path
from shared.errors import InvalidPath

router = APIRouter()

#: Opening the upstream websocket: the handshake must complete within this many seconds.
OPEN_TIMEOUT = 5.0
#: Close codes (RFC 6455 section 7.4.1).
POLICY_VIOLATION = 1008
INTERNAL_ERROR = 1011
#: Close reasons are limited to 123 bytes by the protocol.
_REASON_BYTES = 123


def _reason(text: str) -> str:
    return text.encode()[:_REASON_BYTES].decode(errors="ignore")


def _upstream_url(base: str, path: str, query: bytes) -> str:
    url = f"{base.rstrip('/')}/ws/{quote(path, safe=_PATH_SAFE)}"
    url = "ws" + url[len("http") :] if url.startswith("http") else url
    return f"{url}?{query.decode('latin-1')}" if query else url


async def _browser_to_upstream(browser: WebSocket, upstream: ClientConnection) -> None:
    while True:
        message = await browser.receive()
        if message["type"] == "websocket.disconnect":
            return
        if (text := message.get("text")) is not None:
            await upstream.send(text)
        elif (data := message.get("bytes")) is not None:
            await upstream.send(data)


async def _upstream_to_browser(browser: WebSocket, upstream: ClientConnection) -> None:
    async for message in upstream:
        if isinstance(message, str):
            await browser.send_text(message)
        else:
            await browser.send_bytes(message)


@router.websocket("/ws/{service}/{path:path}")
async def forward(websocket: WebSocket, service: str, path: str) -> None:
    upstreams: dict[str, str] = websocket.app.state.settings.frontend_upstreams
    base = upstreams.get(service)
    try:
        if base is None:
            raise InvalidPath(f"no service {service!r} behind /ws (known: {', '.join(sorted(upstreams))})")
        _check_path(service, path)
    except InvalidPath as exc:
        # Accepted first: a close before the handshake completes reaches a browser as a bare failure.
        await websocket.accept()
        await websocket.close(code=POLICY_VIOLATION, reason=_reason(str(exc)))
        return
    url = _upstream_url(base, path, websocket.scope.get("query_string", b""))
    try:
        upstream = await websockets.connect(url, open_timeout=OPEN_TIMEOUT, max_size=None)
    except (OSError, TimeoutError, websockets.InvalidHandshake, websockets.InvalidURI) as exc:
        await websocket.accept()
        await websocket.close(code=INTERNAL_ERROR, reason=_reason(f"service {service!r}: {type(exc).__name__}: {exc}"))
        return
    await websocket.accept()
    async with upstream:
        tasks = [
            asyncio.create_task(_browser_to_upstream(websocket, upstream)),
            asyncio.create_task(_upstream_to_browser(websocket, upstream)),
        ]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            for task in tasks:
                with contextlib.suppress(asyncio.CancelledError, ConnectionClosed, WebSocketDisconnect, OSError):
                    await task
        upstream_closed = tasks[1] in done
    if upstream_closed:
        code = upstream.close_code or 1000
        with contextlib.suppress(RuntimeError, OSError):  # the browser may have left meanwhile
            await websocket.close(code=code, reason=_reason(upstream.close_reason or ""))
