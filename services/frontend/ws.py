"""Websocket: live service health for the browser."""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

router = APIRouter()

#: Browsers get at most this many updates per second.
MAX_RATE_HZ = 2.0


@router.websocket("/ws/health")
async def health(websocket: WebSocket) -> None:
    await websocket.accept()
    board = websocket.app.state.health
    try:
        while True:
            await websocket.send_json({"data": board.snapshot()})
            board.changed.clear()
            # Wake early on a change, but send at least once a second so ages stay current.
            with contextlib.suppress(TimeoutError):  # asyncio.timeout keeps a cancel (wait_for may not)
                async with asyncio.timeout(1.0):
                    await board.changed.wait()
            await asyncio.sleep(1.0 / MAX_RATE_HZ)
    except WebSocketDisconnect:
        return
