"""The store's side of skills: a task's instantiations and the planner's ids of their execution."""

from __future__ import annotations

import time
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.ext.asyncio import AsyncSession

from shared.errors import NotFound
from shared.store.models import Skill

__all__ = ["create_skill", "delete_skill", "get_skill", "list_skills", "set_execution"]


async def create_skill(
    session: AsyncSession, *, task_id: int, place: dict[str, Any], feasible: bool, duration: float, body: dict[str, Any]
) -> Skill:
    row = Skill(task_id=task_id, place=place, feasible=feasible, duration=duration, body=body, created=time.time())
    session.add(row)
    await session.flush()
    return row


async def get_skill(session: AsyncSession, *, skill_id: int) -> Skill:
    row = await session.get(Skill, skill_id)
    if row is None:
        raise NotFound(f"No skill {skill_id}", field="skill_id")
    return row


async def list_skills(
    session: AsyncSession, *, task_id: int | None = None, offset: int = 0, limit: int = 100
) -> tuple[list[Skill], int]:
    query = select(Skill)
    count = select(func.count()).select_from(Skill)
    if task_id is not None:
        query = query.where(Skill.task_id == task_id)
        count = count.where(Skill.task_id == task_id)
    rows = (await session.scalars(query.order_by(Skill.id.desc()).offset(offset).limit(limit))).all()
    return list(rows), int(await session.scalar(count) or 0)


async def set_execution(session: AsyncSession, *, skill_id: int, trajectory_id: int, run_id: int | None) -> Skill:
    row = await get_skill(session, skill_id=skill_id)
    row.trajectory_id = trajectory_id
    row.run_id = run_id
    await session.flush()
    return row


async def delete_skill(session: AsyncSession, *, skill_id: int) -> None:
    row = await get_skill(session, skill_id=skill_id)
    await session.delete(row)
    await session.flush()
