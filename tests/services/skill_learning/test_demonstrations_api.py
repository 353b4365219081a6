"""Demonstrations over REST (thesis 5.7): submit a stored data set for a task, read the outcome and the knowledge
base, on SQLite and PostgreSQL."""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from functools import cache

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from sqlalchemy import func, select
from sqlalchemy.ext.asyncio import AsyncSession, async_sessionmaker

from services.http import install_error_handlers
from services.skill_learning import demo_store, demonstrations_api, repository, task_repository, tasks_api
from services.skill_learning.core.builtin_tasks import knot_tying_task
from services.skill_learning.core.demonstration import Demonstration, Variant, knot_tying_demonstration
from shared.db import engine_from_url, session_factory
from shared.store.migrate import aupgrade
from shared.store.models import Demonstration as DemonstrationRow
from shared.store.models import KnowledgeBaseEntry, Primitive

TOL = 0.05  # s, the tolerance for primitive boundaries
ARMS = {"right": "arm1", "left": "arm2", "assistant": "arm3"}  # the ARAMIS cell's ports


@cache
def demo(seed: int, variant: Variant = Variant.VALID) -> Demonstration:
    return knot_tying_demonstration(seed, variant=variant)


@dataclass
class Api:
    client: httpx.AsyncClient
    sessions: async_sessionmaker[AsyncSession]
    task_id: int

    async def dataset(self, d: Demonstration, name: str) -> int:
        async with self.sessions() as session, session.begin():
            return (await demo_store.store_demonstration(session, d, name=name)).id

    async def count(self, model: type) -> int:
        async with self.sessions() as session:
            return int(await session.scalar(select(func.count()).select_from(model)) or 0)


@pytest.fixture
async def api(db_url: str) -> AsyncIterator[Api]:
    # The routes alone on a migrated store: no bus is needed for demonstrations.
    await aupgrade(db_url)
    engine = engine_from_url(db_url)
    app = FastAPI()
    install_error_handlers(app)
    app.include_router(tasks_api.router)  # as in the service: the knowledge route sits beside the task routes
    app.include_router(demonstrations_api.router)
    app.state.sessions = session_factory(engine)
    async with app.state.sessions() as session, session.begin():
        task_id = (await task_repository.create_task(session, task=knot_tying_task())).id
    try:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://skill") as client:
            yield Api(client, app.state.sessions, task_id)
    finally:
        await engine.dispose()


async def test_a_valid_demonstration_is_segmented_and_stored(api: Api) -> None:
    d = demo(0)
    ds = await api.dataset(d, "knot 0")
    r = await api.client.post("/api/demonstrations", json={"task_id": api.task_id, "dataset_id": ds})
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["status"] == "accepted" and body["task_id"] == api.task_id and body["dataset_id"] == ds
    prims = body["primitives"]
    assert len(prims) == 15
    truth = {t.id: t for t in d.truth.tasklets}
    for p in prims:
        assert abs(p["t_start"] - truth[p["tasklet"]].t_start) < TOL, p["tasklet"]
        assert abs(p["t_end"] - truth[p["tasklet"]].t_end) < TOL, p["tasklet"]
        assert p["stream"] == f"arm.{ARMS[p['track']]}.measured_cp" and p["dataset_id"] == ds
        assert p["event"]["t"] == p["t_end"]
    assert set(body["features"]) == set(truth)
    assert body["features"]["right.2"]["type"] == "2d" and len(body["features"]["right.2"]["path"]) == 200
    assert {e["kind"] for e in body["events"]} >= {"movement_cluster", "gripper_closed", "synced"}
    # the primitives point into the stored streams: the samples at their ranges are at their times
    async with api.sessions() as session:
        for p in prims[:3] + prims[-2:]:
            s = await repository.read_samples(session, dataset_id=ds, stream=p["stream"], limit=2**62)
            assert s.t[p["sample_start"]] == p["t_start"] and s.t[p["sample_end"]] == p["t_end"]
    got = await api.client.get(f"/api/demonstrations/{body['id']}")
    assert got.status_code == 200 and got.json() == body
    assert await api.count(Primitive) == 15 and await api.count(KnowledgeBaseEntry) == 15


async def test_a_time_range_cuts_the_data_set(api: Api) -> None:
    d = demo(0)
    ds = await api.dataset(d, "knot 0")
    t_end = float(d.tracks["right"].t[-1]) - 0.05
    r = await api.client.post(
        "/api/demonstrations", json={"task_id": api.task_id, "dataset_id": ds, "t_start": 0.1, "t_end": t_end}
    )
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["t_start"] == 0.1 and body["t_end"] == t_end
    assert all(off > 0 for off in body["offsets"].values())
    for p in body["primitives"]:
        assert p["sample_end"] == body["offsets"][p["track"]] + p["end"]
        assert 0.1 <= p["t_start"] and p["t_end"] <= t_end
    r = await api.client.post(
        "/api/demonstrations", json={"task_id": api.task_id, "dataset_id": ds, "t_start": 3.0, "t_end": 2.0}
    )
    assert r.status_code == 422 and r.json()["field"] == "t_end"


async def test_an_invalid_demonstration_is_stored_as_rejected(api: Api) -> None:
    d = demo(1, Variant.MISSING_GRIPPER_CLOSE)
    ds = await api.dataset(d, "knot 1, no close")
    r = await api.client.post("/api/demonstrations", json={"task_id": api.task_id, "dataset_id": ds})
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["error"] == "demonstration_rejected"
    assert body["field"] == "left.4" == d.truth.defect_tasklet
    assert body["details"]["reason"] == "no_event" and "left.4" in body["message"]
    got = await api.client.get(f"/api/demonstrations/{body['demonstration_id']}")
    assert got.status_code == 200
    stored = got.json()
    assert stored["status"] == "rejected" and stored["rejection"]["field"] == "left.4"
    assert "primitives" not in stored
    async with api.sessions() as session:
        row = await session.get(DemonstrationRow, body["demonstration_id"])
        assert row is not None and row.status == "rejected" and row.dataset_id == ds
    assert await api.count(Primitive) == 0
    kb = (await api.client.get(f"/api/tasks/{api.task_id}/knowledge")).json()
    assert kb["demonstrations"] == []


async def test_knowledge_base_of_two_demonstrations(api: Api) -> None:
    bodies = []
    for seed in (0, 1):
        ds = await api.dataset(demo(seed), f"knot {seed}")
        r = await api.client.post("/api/demonstrations", json={"task_id": api.task_id, "dataset_id": ds})
        assert r.status_code == 201, r.text
        bodies.append(r.json())
    bad = await api.dataset(demo(2, Variant.WRONG_ORDER), "knot 2, wrong order")
    r = await api.client.post("/api/demonstrations", json={"task_id": api.task_id, "dataset_id": bad})
    assert r.status_code == 422 and r.json()["field"] == "left.4"
    r = await api.client.get(f"/api/tasks/{api.task_id}/knowledge")
    assert r.status_code == 200, r.text
    kb = r.json()
    assert kb["demonstrations"] == [b["id"] for b in bodies]  # the rejected one is not part of it
    tasklets = kb["tasklets"]
    assert len(tasklets) == 15
    for tid in ("left.1", "left.3", "right.5", "assistant.2"):
        ends = [np.asarray(b["features"][tid]["end_position"]) for b in bodies]
        assert tasklets[tid]["mean"]["end_position"] == pytest.approx(list((ends[0] + ends[1]) / 2))
        assert tasklets[tid]["count"] == 2
    for tid in ("right.4", "left.5", "assistant.1"):
        forces = [np.asarray(b["features"][tid]["max_force"]) for b in bodies]
        assert tasklets[tid]["mean"]["max_force"] == pytest.approx(list((forces[0] + forces[1]) / 2))
    for tid in ("right.1", "right.2"):
        entry = tasklets[tid]
        assert (
            len(entry["primitives"]) == 2
            and [p["demonstration_id"] for p in entry["primitives"]] == kb["demonstrations"]
        )
        assert entry["primitives"][1]["alignment"]["rms"] < 1.0e-3
        inst = entry["instances"]
        prim = {p["tasklet"]: p for p in bodies[1]["primitives"]}[tid]
        assert inst[1]["sample_start"] == prim["sample_start"] and inst[1]["stream"] == prim["stream"]
        assert inst[1]["dataset_id"] == bodies[1]["dataset_id"]
    # the synchronized tasklet's mapping over both stored demonstrations: the affine map (two are too few to
    # hold one out), fitted on the stored resampled points
    sync = tasklets["left.2"]
    assert sync["type"] == "synchronized" and sync["mapping_reason"] is None
    mapping = sync["mapping"]
    assert mapping["kind"] == "affine" and mapping["demonstrations"] == 2 and mapping["network"] is None
    assert mapping["affine"]["rms"] < 0.5e-3


async def test_unknown_ids_are_404(api: Api) -> None:
    c = api.client
    ds = await api.dataset(demo(0), "knot 0")
    r = await c.post("/api/demonstrations", json={"task_id": api.task_id + 99, "dataset_id": ds})
    assert r.status_code == 404 and r.json()["field"] == "task_id"
    r = await c.post("/api/demonstrations", json={"task_id": api.task_id, "dataset_id": ds + 99})
    assert r.status_code == 404 and r.json()["field"] == "dataset_id"
    r = await c.get("/api/demonstrations/12345")
    assert r.status_code == 404 and r.json()["field"] == "demonstration_id"
    r = await c.get(f"/api/tasks/{api.task_id + 99}/knowledge")
    assert r.status_code == 404 and r.json()["field"] == "task_id"
    assert await api.count(DemonstrationRow) == 0
