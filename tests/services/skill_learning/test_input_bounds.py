"""Out-of-range integers and numbers that are not numbers: a 422 naming the field, on SQLite and PostgreSQL.

Every route of the service with an id, an offset or a number in its body,
served on a migrated store without a bus (the routes take no recorder until
the input is valid). Before the bounds, an id of 2**63 was an
``OverflowError`` in SQLite's driver and an id of 2**31 a ``DataError`` in
PostgreSQL's (the id columns are ``INTEGER``), both answered 500.
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest
from fastapi import FastAPI

from services.http import install_error_handlers
from services.skill_learning import api as store_api
from services.skill_learning import demonstrations_api, tasks_api
from services.skill_learning.core.builtin_tasks import knot_tying_task
from shared.db import engine_from_url, session_factory
from shared.schemas.numbers import ID_MAX, INT64_MAX
from shared.store.migrate import aupgrade
from shared.store.models import Dataset

HUGE = 2**63  # one past int64: SQLite's driver overflows on it


class NotRecording:
    def is_recording(self, dataset_id: int) -> bool:
        return False


@dataclass
class Api:
    client: httpx.AsyncClient
    dataset_id: int
    task_id: int


@pytest.fixture
async def api(db_url: str) -> AsyncIterator[Api]:
    await aupgrade(db_url)
    engine = engine_from_url(db_url)
    app = FastAPI()
    install_error_handlers(app)
    for router in (store_api.router, tasks_api.router, demonstrations_api.router):
        app.include_router(router)
    app.state.sessions = session_factory(engine)
    app.state.recorder = NotRecording()
    async with app.state.sessions() as session, session.begin():
        ds = Dataset(name="ds", cell="aramis", started=time.time(), status="complete")
        session.add(ds)
        await session.flush()
        dataset_id = ds.id
    try:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://skill") as client:
            task_id = (await client.post("/api/tasks", json=knot())).json()["id"]
            yield Api(client, dataset_id, task_id)
    finally:
        await engine.dispose()


def knot() -> dict[str, Any]:
    return knot_tying_task().model_dump(mode="json")


def loc(r: httpx.Response) -> list[list[Any]]:
    assert r.status_code == 422, r.text
    return [e["loc"] for e in r.json()["detail"]]


# (method, path, id field, body): every route with an id in its path
ID_ROUTES = [
    ("GET", "/api/datasets/{}", "dataset_id", None),
    ("DELETE", "/api/datasets/{}", "dataset_id", None),
    ("GET", "/api/datasets/{}/samples/arm.arm1.measured_js", "dataset_id", None),
    ("GET", "/api/datasets/{}/annotations", "dataset_id", None),
    ("POST", "/api/datasets/{}/annotations", "dataset_id", {"t": 1.0, "code": 1}),
    ("GET", "/api/datasets/{}/export", "dataset_id", None),
    ("GET", "/api/tasks/{}", "task_id", None),
    ("PUT", "/api/tasks/{}", "task_id", "knot"),
    ("DELETE", "/api/tasks/{}", "task_id", None),
    ("POST", "/api/tasks/{}/copy", "task_id", None),
    ("GET", "/api/tasks/{}/knowledge", "task_id", None),
    ("GET", "/api/demonstrations/{}", "demonstration_id", None),
]


def _json(body: Any) -> Any:
    return knot() if body == "knot" else body


@pytest.mark.parametrize(("method", "path", "field", "body"), ID_ROUTES, ids=[f"{m} {p}" for m, p, _, _ in ID_ROUTES])
async def test_an_id_out_of_range_is_a_422_naming_it(api: Api, method: str, path: str, field: str, body: Any) -> None:
    for bad in (HUGE, ID_MAX + 1, 0, -1):
        r = await api.client.request(method, path.format(bad), json=_json(body))
        assert loc(r) == [["path", field]], (bad, r.text)
    # the largest id there can be is looked up like any other: not there
    r = await api.client.request(method, path.format(ID_MAX), json=_json(body))
    assert r.status_code == 404 and r.json()["field"] == field, r.text


@pytest.mark.parametrize("path", ["/api/datasets", "/api/tasks"])
async def test_an_offset_out_of_range_is_a_422_naming_it(api: Api, path: str) -> None:
    for bad in (HUGE, -1):
        assert loc(await api.client.get(path, params={"offset": bad})) == [["query", "offset"]]
    r = await api.client.get(path, params={"offset": INT64_MAX})
    assert r.status_code == 200 and r.json()["data"] == [] and r.json()["count"] == 1, r.text
    assert loc(await api.client.get(path, params={"limit": HUGE})) == [["query", "limit"]]


async def test_an_annotation_code_must_be_an_integer_that_fits(api: Api) -> None:
    c = api.client
    url = f"/api/datasets/{api.dataset_id}/annotations"
    for bad in (HUGE, 2**31, -(2**31) - 1, True, "1", 1.5):
        assert loc(await c.post(url, json={"t": 1.0, "code": bad})) == [["body", "code"]], bad
    for bad_t in (True, "1.5"):
        assert loc(await c.post(url, json={"t": bad_t, "code": 1})) == [["body", "t"]], bad_t
    # a JSON integer is a number: accepted for the float field
    r = await c.post(url, json={"t": 1, "code": 2**31 - 1})
    assert r.status_code == 201 and r.json()["t"] == 1.0 and r.json()["code"] == 2**31 - 1, r.text
    assert (await c.get(url)).json()["count"] == 1
    # the recorder's annotation has the same code
    assert loc(await c.post("/api/recording/activity", json={"code": HUGE})) == [["body", "code"]]
    assert loc(await c.post("/api/recording/stop", json={"wait": "1"})) == [["body", "wait"]]


async def test_a_demonstration_names_its_task_and_data_set_by_ids_in_range(api: Api) -> None:
    c = api.client
    good = {"task_id": api.task_id, "dataset_id": api.dataset_id}
    for field in ("task_id", "dataset_id"):
        for bad in (HUGE, ID_MAX + 1, 0, True, "1", 1.0):
            r = await c.post("/api/demonstrations", json={**good, field: bad})
            assert loc(r) == [["body", field]], (field, bad)
    for field in ("t_start", "t_end"):
        for bad in (True, "0.5"):
            assert loc(await c.post("/api/demonstrations", json={**good, field: bad})) == [["body", field]]
    r = await c.post("/api/demonstrations", json={**good, "task_id": ID_MAX})
    assert r.status_code == 404 and r.json()["field"] == "task_id"


async def test_a_task_threshold_must_be_a_number(api: Api) -> None:
    data = knot()
    track = next(k for k, t in enumerate(data["tracks"]) if t["manipulator"] == "assistant")
    i = next(i for i, t in enumerate(data["tracks"][track]["tasklets"]) if t["event"]["type"] == "force_threshold")
    path = f"tracks[{track}].tasklets[{i}].event.threshold_n"
    for bad in (True, "2.0"):
        data["tracks"][track]["tasklets"][i]["event"]["threshold_n"] = bad
        r = await api.client.post("/api/tasks/validate", json=data)
        assert {p["path"] for p in r.json()["problems"]} == {path}, r.text
    data["tracks"][track]["tasklets"][i]["event"]["threshold_n"] = 2
    r = await api.client.post("/api/tasks/validate", json=data)
    assert r.json() == {"valid": True, "problems": []}
