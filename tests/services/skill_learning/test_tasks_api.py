"""Task patterns over REST, stored on SQLite and PostgreSQL (thesis 5.6)."""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from sqlalchemy.ext.asyncio import AsyncSession, async_sessionmaker

from services.http import install_error_handlers
from services.skill_learning import task_repository, tasks_api
from services.skill_learning.core.builtin_tasks import KNOT_NAME, knot_tying_task
from shared.db import engine_from_url, session_factory
from shared.store.migrate import aupgrade
from shared.store.models import Task as TaskRow


@dataclass
class Api:
    client: httpx.AsyncClient
    sessions: async_sessionmaker[AsyncSession]


@pytest.fixture
async def api(db_url: str) -> AsyncIterator[Api]:
    # The routes alone on a migrated store: no bus is needed for task patterns.
    await aupgrade(db_url)
    engine = engine_from_url(db_url)
    app = FastAPI()
    install_error_handlers(app)
    app.include_router(tasks_api.router)
    app.state.sessions = session_factory(engine)
    try:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://skill") as client:
            yield Api(client, app.state.sessions)
    finally:
        await engine.dispose()


def knot() -> dict[str, Any]:
    return knot_tying_task().model_dump(mode="json")


def broken() -> dict[str, Any]:
    data = knot()
    data["tracks"][1]["tasklets"][1]["partner"] = None  # left.2, the synchronized follow
    data["relations"].append({"type": "precedence", "source": "left.6", "target": "right.1"})
    return data


async def test_create_read_list_update_delete(api: Api) -> None:
    c = api.client
    r = await c.post("/api/tasks", json=knot())
    assert r.status_code == 201, r.text
    body = r.json()
    task_id = body["id"]
    assert body["name"] == KNOT_NAME and body["created"] > 0
    assert [t["manipulator"] for t in body["tracks"]] == ["right", "left", "assistant"]

    got = (await c.get(f"/api/tasks/{task_id}")).json()
    assert got == body
    listing = (await c.get("/api/tasks")).json()
    assert listing["count"] == 1 and [t["id"] for t in listing["data"]] == [task_id]

    changed = knot()
    changed["name"] = "knot, slow"
    changed["tracks"][0]["tasklets"][1]["label"] = "wind twice"
    r = await c.put(f"/api/tasks/{task_id}", json=changed)
    assert r.status_code == 200, r.text
    got = (await c.get(f"/api/tasks/{task_id}")).json()
    assert got["name"] == "knot, slow" and got["tracks"][0]["tasklets"][1]["label"] == "wind twice"
    assert got["id"] == task_id and got["created"] == body["created"]

    r = await c.delete(f"/api/tasks/{task_id}")
    assert r.status_code == 204 and r.content == b""
    assert (await c.get(f"/api/tasks/{task_id}")).status_code == 404
    assert (await c.delete(f"/api/tasks/{task_id}")).status_code == 404
    assert (await c.put(f"/api/tasks/{task_id}", json=knot())).status_code == 404
    assert (await c.get("/api/tasks")).json() == {"data": [], "count": 0}


async def test_duplicate_name_is_a_conflict(api: Api) -> None:
    c = api.client
    assert (await c.post("/api/tasks", json=knot())).status_code == 201
    r = await c.post("/api/tasks", json=knot())
    assert r.status_code == 409
    assert r.json()["error"] == "state_conflict" and r.json()["field"] == "name"

    other = knot()
    other["name"] = "other"
    other_id = (await c.post("/api/tasks", json=other)).json()["id"]
    r = await c.put(f"/api/tasks/{other_id}", json=knot())  # renaming onto the first task's name
    assert r.status_code == 409 and r.json()["field"] == "name"
    # Keeping its own name is no conflict.
    other["description"] = "changed"
    assert (await c.put(f"/api/tasks/{other_id}", json=other)).status_code == 200
    assert (await c.get("/api/tasks")).json()["count"] == 2


async def test_invalid_task_is_refused_with_every_problem(api: Api) -> None:
    c = api.client
    r = await c.post("/api/tasks", json=broken())
    assert r.status_code == 422
    body = r.json()
    assert body["error"] == "invalid_input"
    assert body["field"] == "tracks[1].tasklets[1].partner"
    found = {(p["path"], p["code"]) for p in body["details"]["problems"]}
    assert found == {("tracks[1].tasklets[1].partner", "partner_missing"), ("relations[9]", "precedence_cycle")}
    assert (await c.get("/api/tasks")).json()["count"] == 0

    task_id = (await c.post("/api/tasks", json=knot())).json()["id"]
    r = await c.put(f"/api/tasks/{task_id}", json=broken())
    assert r.status_code == 422 and r.json()["field"] == "tracks[1].tasklets[1].partner"
    assert (await c.get(f"/api/tasks/{task_id}")).json()["relations"] == knot()["relations"]


async def test_structural_errors_use_the_same_format(api: Api) -> None:
    data = knot()
    data["tracks"][1]["role"] = "boss"
    del data["tracks"][0]["tasklets"][0]["event"]
    r = await api.client.post("/api/tasks", json=data)
    assert r.status_code == 422
    found = {(p["path"], p["code"]) for p in r.json()["details"]["problems"]}
    assert found == {("tracks[1].role", "schema"), ("tracks[0].tasklets[0].event", "schema")}
    r = await api.client.post("/api/tasks", json=[1, 2])
    assert r.status_code == 422 and r.json()["details"]["problems"][0]["path"] == ""


async def test_validate_without_storing(api: Api) -> None:
    c = api.client
    r = await c.post("/api/tasks/validate", json=knot())
    assert r.status_code == 200 and r.json() == {"valid": True, "problems": []}
    r = await c.post("/api/tasks/validate", json=broken())
    assert r.status_code == 200
    body = r.json()
    assert body["valid"] is False
    assert [p["code"] for p in body["problems"]] == ["partner_missing", "precedence_cycle"]
    r = await c.post("/api/tasks/validate", json={"name": 3})
    assert r.json()["valid"] is False and {p["path"] for p in r.json()["problems"]} == {"name"}
    assert (await c.get("/api/tasks")).json()["count"] == 0


async def test_builtin_knot_task(api: Api) -> None:
    c = api.client
    listing = (await c.get("/api/tasks/builtin")).json()
    assert listing["count"] == 1 and listing["data"][0]["key"] == "knot"
    served = await c.get("/api/tasks/builtin/knot")
    assert served.status_code == 200 and served.json() == knot()
    assert listing["data"][0]["task"] == knot()
    missing = await c.get("/api/tasks/builtin/bowline")
    assert missing.status_code == 404 and missing.json()["field"] == "key"
    # What the built-in route serves is accepted as a new task as it stands.
    assert (await c.post("/api/tasks", json=served.json())).status_code == 201


async def test_seeding_is_idempotent(api: Api) -> None:
    async with api.sessions() as session, session.begin():
        first = await task_repository.seed_builtin_tasks(session)
    assert [row.name for row in first] == [KNOT_NAME]
    async with api.sessions() as session, session.begin():
        assert await task_repository.seed_builtin_tasks(session) == []
    listing = (await api.client.get("/api/tasks")).json()
    assert listing["count"] == 1 and listing["data"][0]["name"] == KNOT_NAME
    assert listing["data"][0]["builtin"] == "knot"
    assert {k: v for k, v in listing["data"][0].items() if k not in {"id", "created", "builtin"}} == knot()


async def seeded(api: Api) -> dict[str, Any]:
    """The stored built-in knot task, as the service seeds it."""
    async with api.sessions() as session, session.begin():
        await task_repository.seed_builtin_tasks(session)
    listing = (await api.client.get("/api/tasks")).json()
    (row,) = [t for t in listing["data"] if t["builtin"] == "knot"]
    assert isinstance(row, dict)
    return row


async def test_the_built_in_task_is_read_only(api: Api) -> None:
    c = api.client
    row = await seeded(api)
    task_id = row["id"]
    r = await c.delete(f"/api/tasks/{task_id}")
    assert r.status_code == 409, r.text
    body = r.json()
    assert body["error"] == "state_conflict" and body["field"] == "task_id"
    assert "built-in" in body["message"] and f"/api/tasks/{task_id}/copy" in body["message"]
    changed = knot()
    changed["description"] = "mine now"
    r = await c.put(f"/api/tasks/{task_id}", json=changed)
    assert r.status_code == 409 and "built-in" in r.json()["message"]
    renamed = {**knot(), "name": "knot, renamed"}
    assert (await c.put(f"/api/tasks/{task_id}", json=renamed)).status_code == 409
    # still there, unchanged
    assert (await c.get(f"/api/tasks/{task_id}")).json() == row
    assert (await c.get("/api/tasks")).json()["count"] == 1


async def test_a_copy_of_the_built_in_task_is_editable(api: Api) -> None:
    c = api.client
    row = await seeded(api)
    r = await c.post(f"/api/tasks/{row['id']}/copy")
    assert r.status_code == 201, r.text
    copy = r.json()
    assert copy["name"] == f"{KNOT_NAME} (copy)" and copy["builtin"] is None and copy["id"] != row["id"]
    assert copy["tracks"] == row["tracks"] and copy["relations"] == row["relations"]
    second = (await c.post(f"/api/tasks/{row['id']}/copy")).json()
    assert second["name"] == f"{KNOT_NAME} (copy 2)"
    named = await c.post(f"/api/tasks/{row['id']}/copy", params={"name": "my knot"})
    assert named.status_code == 201 and named.json()["name"] == "my knot"
    assert (await c.post(f"/api/tasks/{row['id']}/copy", params={"name": "my knot"})).status_code == 409

    edited = {k: v for k, v in copy.items() if k not in {"id", "created", "builtin"}}
    edited["description"] = "mine now"
    r = await c.put(f"/api/tasks/{copy['id']}", json=edited)
    assert r.status_code == 200 and r.json()["description"] == "mine now"
    assert (await c.delete(f"/api/tasks/{copy['id']}")).status_code == 204
    assert (await c.get(f"/api/tasks/{row['id']}")).json() == row
    assert (await c.post("/api/tasks/999999/copy")).status_code == 404


async def test_seeding_marks_an_unchanged_earlier_seed(api: Api) -> None:
    # Before built-ins were marked, the seeding stored the knot task as an ordinary row.
    async with api.sessions() as session, session.begin():
        await task_repository.create_task(session, task=knot_tying_task())
    row = await seeded(api)
    assert (await api.client.delete(f"/api/tasks/{row['id']}")).status_code == 409
    assert (await api.client.get("/api/tasks")).json()["count"] == 1


async def test_a_stored_built_in_follows_the_code_when_the_code_changes_it(api: Api) -> None:
    row = await seeded(api)
    # The row as an older version of the code stored it.
    async with api.sessions() as session, session.begin():
        stored = await session.get(TaskRow, row["id"])
        assert stored is not None
        stored.description = "the knot as an older version described it"
    assert (await api.client.get(f"/api/tasks/{row['id']}")).json()["description"] != knot()["description"]
    async with api.sessions() as session, session.begin():
        assert await task_repository.seed_builtin_tasks(session) == []
    again = (await api.client.get(f"/api/tasks/{row['id']}")).json()
    assert again == row and again["builtin"] == "knot"
    assert (await api.client.get("/api/tasks")).json()["count"] == 1


async def test_seeding_leaves_a_user_task_of_the_built_in_name_editable(api: Api) -> None:
    c = api.client
    edited = {**knot(), "description": "my own knot"}
    task_id = (await c.post("/api/tasks", json=edited)).json()["id"]
    async with api.sessions() as session, session.begin():
        assert await task_repository.seed_builtin_tasks(session) == []
    got = (await c.get(f"/api/tasks/{task_id}")).json()
    assert got["builtin"] is None and got["description"] == "my own knot"
    assert (await c.delete(f"/api/tasks/{task_id}")).status_code == 204


async def test_schema_and_openapi(api: Api) -> None:
    schema = (await api.client.get("/api/tasks/schema")).json()
    assert set(schema["properties"]) == {"name", "description", "initial_condition", "tracks", "relations"}
    doc = (await api.client.get("/openapi.json")).json()
    body = doc["paths"]["/api/tasks"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    name = body["$ref"].rsplit("/", 1)[-1]
    assert set(doc["components"]["schemas"][name]["properties"]) == set(schema["properties"])
