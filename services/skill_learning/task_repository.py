"""Keyword-only async functions on the ``tasks`` table: task patterns (thesis 5.6).

A row keeps the name and description in columns and the rest of the task
(initial condition, tracks, relations) as JSON in ``definition``, tagged with
``core.tasks.DEFINITION_FORMAT`` so a later shape can be migrated. Callers pass
tasks that :func:`~services.skill_learning.core.tasks.validate_task` accepted;
this module does not validate again.
"""

from __future__ import annotations

import time

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.ext.asyncio import AsyncSession

from services.skill_learning.core.builtin_tasks import builtin_tasks
from services.skill_learning.core.tasks import Task as TaskModel
from shared.errors import NotFound, StateConflict
from shared.store.models import Task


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


async def create_task(session: AsyncSession, *, task: TaskModel) -> Task:
    await _name_free(session, name=task.name)
    row = Task(name=task.name, description=task.description, definition=task.definition(), created=time.time())
    session.add(row)
    await _flush(session, name=task.name)
    return row


async def update_task(session: AsyncSession, *, task_id: int, task: TaskModel) -> Task:
    row = await get_task(session, task_id=task_id)
    await _name_free(session, name=task.name, task_id=task_id)
    row.name = task.name
    row.description = task.description
    row.definition = task.definition()
    await _flush(session, name=task.name)
    return row


async def delete_task(session: AsyncSession, *, task_id: int) -> None:
    row = await get_task(session, task_id=task_id)
    await session.delete(row)
    await session.flush()


async def seed_builtin_tasks(session: AsyncSession) -> list[Task]:
    """Store every built-in task whose name is not taken yet; the rows created (none on a second call).

    A task of the same name is left alone, so edits a user made to a seeded
    task survive a restart. One service process seeds at a time (the lifespan);
    two racing processes would see a :class:`StateConflict` from the loser.
    """
    created = []
    for task in builtin_tasks().values():
        if await find_task(session, name=task.name) is None:
            created.append(await create_task(session, task=task))
    return created
