"""REST routes of the task patterns (thesis 5.6): thin, validate through ``core.tasks``, call the repository.

Bodies are taken as raw JSON and parsed by :func:`core.tasks.require_valid`,
so a structural error (a missing field, an unknown event type) and a semantic
one (a precedence cycle) come back alike: 422 with the error tree's body and
every problem, each with its path::

    {"error": "invalid_input", "message": "Invalid task: ...", "field": "tracks[1].tasklets[1].partner",
     "details": {"problems": [{"path": "...", "message": "...", "code": "partner_missing", "tasklets": [...]}]}}

The built-in tasks are served under ``/api/tasks/builtin``; storing them is
:func:`task_repository.seed_builtin_tasks`, called from the lifespan. A stored
built-in (``builtin`` names its key) is read-only: ``PUT`` and ``DELETE`` on it
answer 409 and change nothing; ``POST /api/tasks/{id}/copy`` makes an editable
copy of it (or of any task).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Body, Query, Response
from pydantic import BaseModel, Field

from services.skill_learning import task_repository
from services.skill_learning.api import SessionDep
from services.skill_learning.core.builtin_tasks import builtin_tasks
from services.skill_learning.core.tasks import Problem, Task, parse_task, require_valid
from shared.errors import NotFound
from shared.schemas.numbers import Id, Offset
from shared.store.models import Task as TaskRow

router = APIRouter(prefix="/api/tasks", tags=["tasks"])

# The body is parsed by core.tasks (one problem format for every error); this gives it its schema in OpenAPI.
_TASK_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Task"}}},
    }
}
TaskBody = Annotated[Any, Body()]


class TaskPublic(Task):
    id: int
    created: float = Field(description="s since the Unix epoch")
    builtin: str | None = Field(
        default=None, description="key of the built-in task this is (read-only: copy it to edit); null for others"
    )


class ValidationResult(BaseModel):
    valid: bool
    problems: list[Problem]


class BuiltinTask(BaseModel):
    key: str
    task: Task


def _public(row: TaskRow) -> TaskPublic:
    task = task_repository.task_from_row(row)
    return TaskPublic(**task.model_dump(), id=row.id, created=row.created, builtin=row.builtin)


@router.get("/builtin", summary="The built-in task patterns (not stored)")
async def list_builtin() -> dict[str, Any]:
    data = [BuiltinTask(key=k, task=t).model_dump(mode="json") for k, t in builtin_tasks().items()]
    return {"data": data, "count": len(data)}


@router.get("/builtin/{key}", summary="One built-in task pattern, e.g. knot (thesis 5.6)")
async def get_builtin(key: str) -> Task:
    tasks = builtin_tasks()
    if key not in tasks:
        raise NotFound(f"No built-in task {key!r} (known: {', '.join(sorted(tasks))})", field="key", value=key)
    return tasks[key]


@router.get("/schema", summary="JSON schema of a task, for editors")
async def task_schema() -> dict[str, Any]:
    return Task.model_json_schema()


@router.post("/validate", summary="Validate a task without storing it", openapi_extra=_TASK_BODY)
async def validate(payload: TaskBody) -> ValidationResult:
    _, problems = parse_task(payload)
    return ValidationResult(valid=not problems, problems=problems)


@router.post(
    "",
    status_code=201,
    summary="Create a task (422 with every problem; 409 for a taken name)",
    openapi_extra=_TASK_BODY,
)
async def create_task(session: SessionDep, payload: TaskBody) -> TaskPublic:
    task = require_valid(payload)
    return _public(await task_repository.create_task(session, task=task))


@router.get("", summary="Stored tasks")
async def list_tasks(
    session: SessionDep, offset: Offset = 0, limit: Annotated[int, Query(ge=1, le=1000)] = 100
) -> dict[str, Any]:
    rows, count = await task_repository.list_tasks(session, offset=offset, limit=limit)
    return {"data": [_public(r).model_dump(mode="json") for r in rows], "count": count}


@router.get("/{task_id}", summary="One stored task")
async def get_task(session: SessionDep, task_id: Id) -> TaskPublic:
    return _public(await task_repository.get_task(session, task_id=task_id))


@router.post("/{task_id}/copy", status_code=201, summary="Copy a task (a built-in one too) into a new, editable one")
async def copy_task(
    session: SessionDep,
    task_id: Id,
    name: Annotated[str | None, Query(min_length=1, max_length=200, description="default: '<name> (copy)'")] = None,
) -> TaskPublic:
    return _public(await task_repository.copy_task(session, task_id=task_id, name=name))


@router.put(
    "/{task_id}",
    summary="Replace a stored task (validated like a new one; 409 for a built-in one)",
    openapi_extra=_TASK_BODY,
)
async def update_task(session: SessionDep, task_id: Id, payload: TaskBody) -> TaskPublic:
    task = require_valid(payload)
    return _public(await task_repository.update_task(session, task_id=task_id, task=task))


@router.delete("/{task_id}", status_code=204, summary="Delete a stored task (409 for a built-in one)")
async def delete_task(session: SessionDep, task_id: Id) -> Response:
    await task_repository.delete_task(session, task_id=task_id)
    return Response(status_code=204)
