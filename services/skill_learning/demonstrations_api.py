"""REST routes of demonstrations (thesis 5.7): submit a data set for a task, read the outcome, the knowledge base.

* ``POST /api/demonstrations`` ``{"task_id", "dataset_id", "t_start"?, "t_end"?}``: reads the data set's
  tracks (:func:`~services.skill_learning.demo_store.read_demonstration`, one per manipulator of the task),
  cuts them to the time range, runs :func:`~services.skill_learning.core.pipeline.run_pipeline` in a worker
  thread (numeric work stays off the event loop) and stores the outcome. 201 with the demonstration: ``id``,
  ``status`` ``accepted``, ``events``, ``primitives`` (pointers into the data set) and ``features``. A
  demonstration that does not fit the task is stored too, ``status`` ``rejected``, and answered 422 with the
  error tree's body (``error`` = ``demonstration_rejected``, ``field`` = the tasklet, ``details.reason``) plus
  its ``demonstration_id``. 404 for an unknown task or data set.
* ``GET /api/demonstrations/{id}``: the same body as the submission answered (a rejected one: ``status``
  ``rejected`` and its ``rejection``).
* ``GET /api/tasks/{task_id}/knowledge``: :func:`~services.skill_learning.core.knowledge.knowledge_base` over
  every accepted demonstration of the task, in a worker thread: with three or more demonstrations it trains
  the synchronization networks (leave-one-out, under a second for six knot demonstrations). What is
  persisted are the features per tasklet; the averages, alignments and mappings are derived from them on
  each request, deterministically (a fixed seed), so they can never disagree with the stored demonstrations.

A rejected demonstration is answered with a response, not raised, so that the request's transaction commits
the rejected row.
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Mapping
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field
from sqlalchemy.ext.asyncio import AsyncSession

from services.http import finite_json
from services.skill_learning import demo_store, repository, task_repository
from services.skill_learning import demonstrations_repository as demos
from services.skill_learning.api import SessionDep
from services.skill_learning.core.features import features_to_json
from services.skill_learning.core.knowledge import knowledge_base
from services.skill_learning.core.pipeline import PipelineResult, crop_tracks, event_to_json, run_pipeline
from services.skill_learning.core.tasks import Task
from shared.cell import CellConfig, builtin_cells, load_cell
from shared.config import DEFAULT_CELL
from shared.errors import DemonstrationRejected
from shared.schemas.numbers import Id, JsonFiniteFloat, JsonId
from shared.store.models import Demonstration, Primitive
from shared.store.streams import stream_key

router = APIRouter(tags=["demonstrations"])


class DemonstrationCreate(BaseModel):
    task_id: JsonId
    dataset_id: JsonId
    t_start: JsonFiniteFloat | None = Field(default=None, description="s, the first time of the data set to use")
    t_end: JsonFiniteFloat | None = Field(default=None, description="s, the last time of the data set to use")


def get_service_cell(request: Request) -> str:
    settings = getattr(request.app.state, "settings", None)
    return str(getattr(settings, "cell", DEFAULT_CELL))


CellDep = Annotated[str, Depends(get_service_cell)]


@functools.cache
def _cell(dataset_cell: str, service_cell: str) -> CellConfig:
    # the data set's own cell when it is a built-in one (its arms map to the tracks); never a stored path.
    # Read once per pair, as the other services read theirs once at start-up: not a file read per request.
    return load_cell(dataset_cell if dataset_cell in builtin_cells() else service_cell)


def _body(row: Demonstration, prims: list[Primitive]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "id": row.id,
        "task_id": row.task_id,
        "dataset_id": row.dataset_id,
        "t_start": row.t_start,
        "t_end": row.t_end,
        "status": row.status,
        "created": row.created,
    }
    if row.status == demos.REJECTED:
        out["rejection"] = row.detail
        return out
    out["events"] = row.detail.get("events", [])
    out["offsets"] = row.detail.get("offsets", {})
    out["primitives"] = [
        {
            "id": p.id,
            "tasklet": p.tasklet,
            "track": p.features.get("track"),
            "type": p.features.get("type"),
            "dataset_id": p.dataset_id,
            "stream": p.stream,
            "start": p.features.get("start"),
            "end": p.features.get("end"),
            "sample_start": p.features.get("sample_start"),
            "sample_end": p.features.get("sample_end"),
            "t_start": p.t_start,
            "t_end": p.t_end,
            "duration": p.t_end - p.t_start,
            "event": p.features.get("event"),
        }
        for p in prims
    ]
    out["features"] = {p.tasklet: {k: v for k, v in p.features.items() if k != "event"} for p in prims}
    return out


async def _create_row(
    session: AsyncSession, body: DemonstrationCreate, status: str, detail: Mapping[str, Any]
) -> Demonstration:
    """The demonstration's row for the span ``body`` names, accepted or rejected."""
    return await demos.create_demonstration(
        session,
        task_id=body.task_id,
        dataset_id=body.dataset_id,
        t_start=body.t_start,
        t_end=body.t_end,
        status=status,
        detail=detail,
    )


async def _store_accepted(
    session: AsyncSession, body: DemonstrationCreate, task: Task, result: PipelineResult, streams: dict[str, str]
) -> tuple[Demonstration, list[Primitive]]:
    detail = {"events": [event_to_json(e) for e in result.events], "offsets": dict(result.offsets)}
    row = await _create_row(session, body, demos.ACCEPTED, detail)
    track_index = {tr.manipulator: k for k, tr in enumerate(task.tracks)}
    feats = features_to_json(result.features)
    items = []
    for p in result.primitives:
        off = result.offsets.get(p.track, 0)
        f = {
            **feats[p.tasklet],
            "sample_start": off + p.start,
            "sample_end": off + p.end,
            "event": event_to_json(p.event),
        }
        items.append(
            {
                "tasklet": p.tasklet,
                "track_index": track_index[p.track],
                "stream": streams[p.track],
                "t_start": p.t_start,
                "t_end": p.t_end,
                "features": f,
            }
        )
    prims = await demos.add_primitives(session, demonstration=row, task_id=body.task_id, primitives=items)
    return row, prims


@router.post(
    "/api/demonstrations",
    status_code=201,
    response_model=None,
    responses={422: {"description": "the demonstration does not fit the task (stored as rejected)"}},
    summary="Submit a data set as a demonstration of a task",
)
async def submit_demonstration(
    session: SessionDep, body: DemonstrationCreate, service_cell: CellDep
) -> dict[str, Any] | JSONResponse:
    task = task_repository.task_from_row(await task_repository.get_task(session, task_id=body.task_id))
    ds = await repository.get_dataset(session, dataset_id=body.dataset_id)
    cell = _cell(ds.cell, service_cell)
    names = [tr.manipulator for tr in task.tracks]
    tracks, _truth = await demo_store.read_demonstration(session, dataset_id=ds.id, cell=cell, tracks=names)
    arms = demo_store.arms_of_tracks(cell, names)
    streams = {name: stream_key("arm", arms[name].arm, "measured_cp") for name in names}
    cut, offsets = crop_tracks(tracks, body.t_start, body.t_end)
    try:
        result = await asyncio.to_thread(run_pipeline, task, cut, offsets=offsets)
    except DemonstrationRejected as exc:
        row = await _create_row(session, body, demos.REJECTED, finite_json(exc.to_dict()))
        return JSONResponse(
            status_code=exc.status_code, content=finite_json({**exc.to_dict(), "demonstration_id": row.id})
        )
    row, prims = await _store_accepted(session, body, task, result, streams)
    return _body(row, prims)


@router.get("/api/demonstrations/{demonstration_id}", summary="A demonstration's primitives or its rejection")
async def get_demonstration(session: SessionDep, demonstration_id: Id) -> dict[str, Any]:
    row = await demos.get_demonstration(session, demonstration_id=demonstration_id)
    return _body(row, await demos.demonstration_primitives(session, demonstration_id=demonstration_id))


@router.get("/api/tasks/{task_id}/knowledge", summary="The task-specific knowledge base of a task")
async def get_knowledge(session: SessionDep, task_id: Id) -> dict[str, Any]:
    task = task_repository.task_from_row(await task_repository.get_task(session, task_id=task_id))
    features = await demos.accepted_features(session, task_id=task_id)
    return await asyncio.to_thread(knowledge_base, task, features)
