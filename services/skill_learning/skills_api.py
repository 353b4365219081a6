"""REST routes of skills (thesis 5.7.4-5.7.6): instantiate a task's knowledge at a place, read, execute, abort.

* ``POST /api/tasks/{task_id}/skills`` :class:`InstantiateRequest`: the knowledge base of the task's accepted
  demonstrations instantiated at the place (:mod:`services.skill_learning.skills`), checked by the planner and
  stored with the task: 201 with the skill (its place, schedule, key-frames, preview), ``feasible`` false and
  every violation (its tasklet, track, arm, time, check and reason) when a check fails. A task without an
  accepted demonstration is 409.
* ``GET /api/tasks/{task_id}/skills``, ``GET /api/skills/{id}``, ``DELETE /api/skills/{id}``.
* ``POST /api/skills/{id}/approach``: every arm to the skill's first key-frame (the planner's approach), for a
  skill planned ahead.
* ``POST /api/skills/{id}/execute`` ``{"record"?}``: runs the skill through the planner's executor; an infeasible
  skill is refused (422 with its violations) and nothing moves. ``GET /api/skills/{id}`` then shows the run's
  state and progress; ``POST /api/skills/{id}/pause|resume|abort`` commands it.
"""

from __future__ import annotations

import asyncio
import contextlib
import uuid
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.ext.asyncio import AsyncSession

from services.skill_learning import demonstrations_repository as demos
from services.skill_learning import skills_repository, task_repository
from services.skill_learning.api import SessionDep
from services.skill_learning.core.knowledge import knowledge_base
from services.skill_learning.skills import SkillService
from shared.errors import AramisError, InvalidInput, NotFound, StateConflict
from shared.schemas.numbers import Id, JsonFiniteFloat, Offset
from shared.store.models import Skill

__all__ = [
    "ExecuteRequest",
    "InstantiateRequest",
    "get_skills",
    "instantiate_and_store",
    "router",
    "skill_out",
    "start_run",
    "trajectory_name",
]

router = APIRouter(tags=["skills"])

Vector3 = Annotated[list[JsonFiniteFloat], Field(min_length=3, max_length=3)]


class InstantiateRequest(BaseModel):
    """Where to tie the knot, and from where the tracks start."""

    model_config = ConfigDict(extra="forbid")

    anchor: Vector3 | None = Field(
        default=None, description="where the thread leaves the tissue at the new place, frame 0, m (default: cell's)"
    )
    yaw_deg: JsonFiniteFloat = Field(default=0.0, ge=-180.0, le=180.0, description="turn about the tissue normal")
    learned_anchor: Vector3 | None = Field(
        default=None, description="where the thread left the tissue in the demonstrations (default: the cell's)"
    )
    starts: dict[str, Vector3] | None = Field(
        default=None,
        max_length=8,
        description="track -> tip position (m) it starts at, to plan ahead; null: where the arms stand now",
    )
    arms: dict[str, str] | None = Field(
        default=None, max_length=8, description="track -> arm (default: the arm at its port)"
    )
    speed: JsonFiniteFloat = Field(default=1.0, gt=0.0, le=1.0, description="fraction of the demonstrated speed")


class ExecuteRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    record: bool = Field(default=False, description="record the run as a data set")


def get_skills(request: Request) -> SkillService:
    service: SkillService | None = getattr(request.app.state, "skills", None)
    if service is None:
        raise StateConflict("Skills need the planner: the service runs without ARAMIS_SKILL_LEARNING_PLANNER_URL")
    return service


SkillsDep = Annotated[SkillService, Depends(get_skills)]


def _summary(row: Skill) -> dict[str, Any]:
    return {
        "id": row.id,
        "task_id": row.task_id,
        "created": row.created,
        "place": row.place,
        "feasible": row.feasible,
        "duration": row.duration,
        "violations": len(row.body.get("violations", [])),
        "trajectory_id": row.trajectory_id,
        "run_id": row.run_id,
    }


async def skill_out(row: Skill, skills: SkillService | None) -> dict[str, Any]:
    run: dict[str, Any] | None = None
    if row.run_id is not None and skills is not None:
        try:
            run = await skills.planner.run(row.run_id)
        except AramisError as exc:  # the skill is still there to read; its run's state is not known now
            run = {"id": row.run_id, "state": "unknown", "reason": str(exc)}
    return {**row.body, "id": row.id, "task_id": row.task_id, "created": row.created,
            "trajectory_id": row.trajectory_id, "run_id": row.run_id, "run": run}  # fmt: skip


async def instantiate_and_store(
    session: AsyncSession, skills: SkillService, task_id: int, body: InstantiateRequest
) -> Skill:
    """The task's skill at the place ``body`` names, checked by the planner and stored (the route's work)."""
    task = task_repository.task_from_row(await task_repository.get_task(session, task_id=task_id))
    features = await demos.accepted_features(session, task_id=task_id)
    if not features:
        raise StateConflict(f"Task {task_id} has no accepted demonstration to learn the skill from", field="task_id")
    kb = await asyncio.to_thread(knowledge_base, task, features)
    place = skills.place(body.anchor, body.yaw_deg, body.learned_anchor)
    out = await skills.instantiate(task, kb, place=place, starts=body.starts, arms=body.arms, speed=body.speed)
    out["task_id"] = task_id
    # The planner's trajectory of this skill is found by this key, never by the row's id (which SQLite reuses).
    out["key"] = uuid.uuid4().hex
    return await skills_repository.create_skill(
        session, task_id=task_id, place=out["place"], feasible=out["feasible"], duration=out["duration"], body=out
    )


@router.post("/api/tasks/{task_id}/skills", status_code=201, summary="Instantiate the task's skill at a place")
async def create_skill(session: SessionDep, skills: SkillsDep, task_id: Id, body: InstantiateRequest) -> dict[str, Any]:
    return await skill_out(await instantiate_and_store(session, skills, task_id, body), None)


@router.get("/api/tasks/{task_id}/skills", summary="A task's skills, newest first")
async def list_skills(
    session: SessionDep, task_id: Id, offset: Offset = 0, limit: Annotated[int, Query(ge=1, le=500)] = 100
) -> dict[str, Any]:
    await task_repository.get_task(session, task_id=task_id)
    rows, count = await skills_repository.list_skills(session, task_id=task_id, offset=offset, limit=limit)
    return {"data": [_summary(r) for r in rows], "count": count}


@router.get("/api/skills/{skill_id}", summary="A skill: schedule, trajectory, checks, preview and its run")
async def get_skill(request: Request, session: SessionDep, skill_id: Id) -> dict[str, Any]:
    row = await skills_repository.get_skill(session, skill_id=skill_id)
    return await skill_out(row, getattr(request.app.state, "skills", None))


@router.delete("/api/skills/{skill_id}", status_code=204, summary="Delete a skill (409 while it runs)")
async def delete_skill(request: Request, session: SessionDep, skill_id: Id) -> Response:
    row = await skills_repository.get_skill(session, skill_id=skill_id)
    run = (await skill_out(row, getattr(request.app.state, "skills", None)))["run"]
    if run is not None and run.get("state") in ("checking", "running", "paused"):
        raise StateConflict(f"Skill {skill_id} is running (run {row.run_id}): abort it first", field="skill_id")
    skills: SkillService | None = getattr(request.app.state, "skills", None)
    if row.trajectory_id is not None and skills is not None:
        # the planner's copy goes with the skill; one already gone there is no reason to keep the skill
        with contextlib.suppress(NotFound):
            await skills.planner.delete_trajectory(row.trajectory_id)
    await skills_repository.delete_skill(session, skill_id=skill_id)
    return Response(status_code=204)


def trajectory_name(row: Skill, task_name: str) -> str:
    """The planner's name of the skill's trajectory: unique by the skill's key, within the planner's 200."""
    return f"skill {row.id} {row.body.get('key', '')[:12]}: {task_name}"[:200]


async def _trajectory(session: AsyncSession, skills: SkillService, row: Skill) -> int:
    """The planner's trajectory of the skill, stored there once. Nothing is written here: with SQLite the planner's
    own writes would wait for this transaction; a request that failed after storing it finds it again by its name."""
    if row.trajectory_id is not None:
        return row.trajectory_id
    task = await task_repository.get_task(session, task_id=row.task_id)
    name = trajectory_name(row, task.name)
    found = await skills.planner.trajectory_named(name)
    if found is not None:
        return int(found["id"])
    stored = await skills.planner.store(
        {
            "name": name,
            "description": f"Task {row.task_id} ({task.name}) instantiated at {row.place['anchor']}",
            **row.body["definition"],
        }
    )
    return int(stored["id"])


def _feasible(row: Skill) -> None:
    if not row.feasible:
        violations = row.body.get("violations", [])
        first = violations[0] if violations else {}
        raise InvalidInput(
            f"Skill {row.id} failed its checks: {first.get('tasklet')} at {first.get('time', 0.0):.3f} s, "
            f"{first.get('check')}: {first.get('message')}",
            field="skill_id",
            violations=violations,
        )


@router.post("/api/skills/{skill_id}/approach", summary="Move every arm to the skill's first key-frame")
async def approach(session: SessionDep, skills: SkillsDep, skill_id: Id) -> dict[str, Any]:
    row = await skills_repository.get_skill(session, skill_id=skill_id)
    _feasible(row)
    trajectory_id = await _trajectory(session, skills, row)
    moves = await skills.planner.approach(trajectory_id)
    await skills_repository.set_execution(session, skill_id=skill_id, trajectory_id=trajectory_id, run_id=row.run_id)
    return {"trajectory_id": trajectory_id, "moves": moves}


async def start_run(
    session: AsyncSession, skills: SkillService, row: Skill, record: bool
) -> tuple[Skill, dict[str, Any]]:
    """Run the stored skill ``row`` through the planner (refused, 422, when it failed a check): the row after, the
    planner's run."""
    _feasible(row)
    trajectory_id = await _trajectory(session, skills, row)
    run = await skills.planner.execute(trajectory_id, record)
    row = await skills_repository.set_execution(
        session, skill_id=row.id, trajectory_id=trajectory_id, run_id=int(run["id"])
    )
    return row, run


@router.post("/api/skills/{skill_id}/execute", status_code=201, summary="Run the skill (422 if it failed a check)")
async def execute(
    session: SessionDep, skills: SkillsDep, skill_id: Id, body: ExecuteRequest | None = None
) -> dict[str, Any]:
    row = await skills_repository.get_skill(session, skill_id=skill_id)
    row, run = await start_run(session, skills, row, (body or ExecuteRequest()).record)
    # the run as the planner answered it: no second call while this transaction holds SQLite's write lock
    return {**(await skill_out(row, None)), "run": run}


@router.post("/api/skills/{skill_id}/{command}", summary="pause, resume or abort the skill's run")
async def command(session: SessionDep, skills: SkillsDep, skill_id: Id, command: str) -> dict[str, Any]:
    if command not in ("pause", "resume", "abort"):
        raise NotFound(f"no skill command {command!r} (pause, resume, abort)", field="command")
    row = await skills_repository.get_skill(session, skill_id=skill_id)
    if row.run_id is None:
        raise StateConflict(f"Skill {skill_id} has not been executed", field="skill_id")
    result: dict[str, Any] = await skills.planner.command(row.run_id, command)
    return result
