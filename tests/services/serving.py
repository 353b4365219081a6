"""Real HTTP servers for tests: an ASGI app served by uvicorn on a free port of 127.0.0.1, in a thread of its own.

A thread, not the test's event loop, so that a synchronous client (the
frontend's ``TestClient``, a raw socket, Chromium) can talk to it, and so
that the server's loop can be held up without holding up the client.

``hold_close_after_error`` reproduces, every time, what happens now and then
in production: uvicorn closes the connection whose app raised only after
it has logged the traceback, and a client that pooled the connection as the
response ended may send its next request into the closing socket first.
The server is held (as a slow log write holds it) until the client has
spoken again on that connection, its next request or its own close, at
most :data:`HOLD` seconds; a client that reuses the connection then meets
the close, one that does not (or was told ``Connection: close``) does not.
"""

from __future__ import annotations

import contextlib
import select
import threading
import time
from collections.abc import Iterator
from typing import Any

import uvicorn
from starlette.types import ASGIApp, Receive, Scope, Send

DEADLINE = 20.0
HOLD = 5.0


def _connection_socket(server: uvicorn.Server, client: Any) -> Any:
    for protocol in list(server.server_state.connections):
        transport = getattr(protocol, "transport", None)
        if transport is not None and transport.get_extra_info("peername") == tuple(client):
            return transport.get_extra_info("socket")
    return None


@contextlib.contextmanager
def serving(app: ASGIApp, *, hold_close_after_error: bool = False) -> Iterator[str]:
    """``app`` served (lifespan included) until the block ends; its base URL."""
    holder: dict[str, uvicorn.Server] = {}

    async def held(scope: Scope, receive: Receive, send: Send) -> None:
        try:
            await app(scope, receive, send)
        except Exception:
            sock = _connection_socket(holder["server"], scope.get("client") or ())
            if sock is not None and sock.fileno() >= 0:
                # Blocks the server's loop on purpose: nothing else happens on the server meanwhile.
                select.select([sock], [], [], HOLD)
            raise

    server = uvicorn.Server(
        uvicorn.Config(held if hold_close_after_error else app, host="127.0.0.1", port=0, log_level="warning")
    )
    holder["server"] = server
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    end = time.monotonic() + DEADLINE
    while not server.started:
        assert time.monotonic() < end and thread.is_alive(), "the server did not start"
        time.sleep(0.01)
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=DEADLINE)
