"""A write through the skill-learning API is committed before it is answered (read-your-writes).

A browser that deletes or imports a data set and reads the list right after must see the change: the
request's transaction (``api.get_session``) has to end before the response starts, not after it is sent.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from sqlalchemy import event

from services.http import install_error_handlers
from services.skill_learning import api
from services.skill_learning.core.demonstration import knot_tying_demonstration
from services.skill_learning.demo_store import demonstration_npz
from shared.db import engine_from_url, session_factory
from shared.store.migrate import aupgrade


class NotRecording:
    """The recorder as the delete route asks it: no data set is being written (no bus here)."""

    def is_recording(self, dataset_id: int) -> bool:
        return False


@pytest.fixture
async def logged(db_url: str) -> AsyncIterator[tuple[httpx.AsyncClient, list[str]]]:
    await aupgrade(db_url)
    engine = engine_from_url(db_url)
    log: list[str] = []
    event.listen(engine.sync_engine, "commit", lambda conn: log.append("commit"))
    app = FastAPI()
    install_error_handlers(app)
    app.include_router(api.router)
    app.state.sessions = session_factory(engine)
    app.state.recorder = NotRecording()

    async def answer_logged(scope: Any, receive: Any, send: Any) -> None:
        async def logged_send(message: Any) -> None:
            if message["type"] == "http.response.start":
                log.append(f"answer {message['status']}")
            await send(message)

        await app(scope, receive, logged_send)

    try:
        transport = httpx.ASGITransport(app=answer_logged)
        async with httpx.AsyncClient(transport=transport, base_url="http://skill") as client:
            yield client, log
    finally:
        await engine.dispose()


async def test_an_import_and_a_delete_are_committed_before_their_answers(
    logged: tuple[httpx.AsyncClient, list[str]],
) -> None:
    client, log = logged
    data = demonstration_npz(knot_tying_demonstration(0), name="knot")
    r = await client.post("/api/datasets/import", content=data)
    assert r.status_code == 201, r.text
    assert log == ["commit", "answer 201"]
    log.clear()
    r = await client.delete(f"/api/datasets/{r.json()['id']}")
    assert r.status_code == 204
    assert log == ["commit", "answer 204"]
