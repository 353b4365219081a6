"""Keyword-only async functions on the ``tasks`` table: task patterns (thesis 5.6).

A row keeps the name and description in columns and the rest of the task
(initial condition, tracks, relations) as JSON in ``definition``, tagged with
``core.tasks.DEFINITION_FORMAT`` so a later shape can be migrated. Callers pass
tasks that :func:`~services.skill_learning.core.tasks.validate_task` accepted;
this module does not validate again.

The built-in tasks (:func:`~services.skill_learning.core.builtin_tasks.builtin_tasks`)
are stored by :func:`seed_builtin_tasks` with their key in ``builtin``, and such a
row is read-only: replacing or deleting it is a :class:`StateConflict` that says
so, and :func:`copy_task` gives the editable copy. Demonstrations of a built-in
task are stored as of any other.
"""

from __future__ import annotations

import logging
import time

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.ext.asyncio import AsyncSession

from services.skill_learning.core.builtin_tasks import builtin_tasks
from services.skill_learning.core.tasks import Task as TaskModel
from shared.errors import NotFound, StateConflict
from shared.store.models import Task

log = logging.getLogger(__name__)

#: The length of the name column.
NAME_MAX = 200
#: Copies of one task that :func:`copy_task` names by itself before it asks for a name.
MAX_COPIES = 100


def task_from_row(row: Task) -> TaskModel:
    return TaskModel.from_stored(name=row.name, description=row.description, definition=row.definition)


async def list_tasks(session: AsyncSession, *, offset: int = 0, limit: int = 100) -> tuple[list[Task], int]:
    count = int((await session.scalar(select(func.count()).select_from(Task))) or 0)
    rows = await session.scalars(select(Task).order_by(Task.id).offset(offset).limit(limit))
    return list(rows.all()), count


async def get_task(session: AsyncSession, *, task_id: int) -> Task:
    row = await session.get(Task, task_id)
    if row is None:
        raise NotFound(f"No task with id {task_id}", field="task_id", value=task_id)
    return row


async def find_task(session: AsyncSession, *, name: str) -> Task | None:
    row: Task | None = await session.scalar(select(Task).where(Task.name == name))
    return row


async def _name_free(session: AsyncSession, *, name: str, task_id: int | None = None) -> None:
    other = await find_task(session, name=name)
    if other is not None and other.id != task_id:
        raise StateConflict(f"A task named {name!r} exists already (id {other.id})", field="name", value=name)


async def _flush(session: AsyncSession, *, name: str) -> None:
    try:
        await session.flush()
    except IntegrityError as exc:  # a concurrent writer took the name between the check and the flush
        raise StateConflict(f"A task named {name!r} exists already", field="name", value=name) from exc


async def writable_task(session: AsyncSession, *, task_id: int) -> Task:
    """The task's row, or :class:`StateConflict` for a built-in one: it changes only with the code (seeding)."""
    row = await get_task(session, task_id=task_id)
    if row.builtin is not None:
        raise StateConflict(
            f"Task {task_id} is the built-in task {row.builtin!r} and read-only; "
            f"for a task you can edit, copy it (POST /api/tasks/{task_id}/copy) and change the copy",
            field="task_id",
            value=task_id,
            builtin=row.builtin,
        )
    return row


async def create_task(session: AsyncSession, *, task: TaskModel, builtin: str | None = None) -> Task:
    await _name_free(session, name=task.name)
    row = Task(
        name=task.name,
        description=task.description,
        definition=task.definition(),
        created=time.time(),
        builtin=builtin,
    )
    session.add(row)
    await _flush(session, name=task.name)
    return row


def _copy_names(name: str) -> list[str]:
    """``name (copy)``, ``name (copy 2)``, ...: the names a copy may take, each within the column's 200."""
    out = []
    for n in range(1, MAX_COPIES + 1):
        suffix = " (copy)" if n == 1 else f" (copy {n})"
        out.append(name[: NAME_MAX - len(suffix)] + suffix)
    return out


async def copy_task(session: AsyncSession, *, task_id: int, name: str | None = None) -> Task:
    """A new, editable task with the content of ``task_id`` (a built-in one too).

    Named ``name``, or the first free one of ``<name> (copy)``, ``<name> (copy 2)``, ...
    """
    source = task_from_row(await get_task(session, task_id=task_id))
    if name is None:
        for candidate in _copy_names(source.name):
            if await find_task(session, name=candidate) is None:
                name = candidate
                break
        else:
            raise StateConflict(f"Task {task_id} has {MAX_COPIES} copies already; name the copy (?name=)", field="name")
    return await create_task(session, task=source.model_copy(update={"name": name}))


async def update_task(session: AsyncSession, *, task_id: int, task: TaskModel) -> Task:
    row = await writable_task(session, task_id=task_id)
    await _name_free(session, name=task.name, task_id=task_id)
    row.name = task.name
    row.description = task.description
    row.definition = task.definition()
    await _flush(session, name=task.name)
    return row


async def delete_task(session: AsyncSession, *, task_id: int) -> None:
    row = await writable_task(session, task_id=task_id)
    await session.delete(row)
    await session.flush()


async def seed_builtin_tasks(session: AsyncSession) -> list[Task]:
    """Store every built-in task not stored yet, marked read-only; the rows created (none on a second call).

    A stored built-in that differs from the code's (the code changed) is
    brought up to the code's, so that it always equals what
    ``GET /api/tasks/builtin/{key}`` serves.

    A row of the built-in's name that is not marked was stored before built-ins
    were marked (or by a user). If it still equals the built-in, it is the
    built-in and is marked now; otherwise it is a user's task and stays as it
    is, editable, and the built-in is not stored beside it (the name is
    unique; ``GET /api/tasks/builtin/{key}`` still serves it). One service
    process seeds at a time (the lifespan); two racing processes would see a
    :class:`StateConflict` from the loser.
    """
    created = []
    for key, task in builtin_tasks().items():
        stored = await session.scalar(select(Task).where(Task.builtin == key))
        if stored is not None:
            if task_from_row(stored) != task:
                # A new version of the code changed its built-in: the stored row is read-only, nobody's
                # edit to keep, and it must stay what GET /api/tasks/builtin/{key} serves.
                log.warning("built-in task %r changed with the code; stored task %d updated", key, stored.id)
                await _name_free(session, name=task.name, task_id=stored.id)
                stored.name, stored.description, stored.definition = task.name, task.description, task.definition()
                await _flush(session, name=task.name)
            continue
        same_name = await find_task(session, name=task.name)
        if same_name is None:
            created.append(await create_task(session, task=task, builtin=key))
        elif same_name.builtin is None and task_from_row(same_name) == task:
            same_name.builtin = key
            await session.flush()
    return created
