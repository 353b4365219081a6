"""Keyword-only async functions on the planner's tables: key-frame trajectories and their runs (thesis 3.4.4).

A trajectory row keeps the name, description, interpolation and the arms in columns and the tracks (every arm's
key-frames, :class:`~services.planner.schemas.ArmTrack`) as JSON in ``keyframes``. Callers pass definitions the
schemas validated; names are unique among trajectories (409 naming ``name`` otherwise).
"""

from __future__ import annotations

import time
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.ext.asyncio import AsyncSession

from services.planner.schemas import (
    ArmTrack,
    Interpolation,
    RunOut,
    RunState,
    TrackingError,
    TrajectoryIn,
    TrajectoryOut,
    TrajectorySummary,
)
from shared.errors import NotFound, StateConflict
from shared.store.models import KeyframeRun, KeyframeTrajectory

#: Copies of one trajectory that :func:`copy_trajectory` names by itself.
MAX_COPIES = 100


def trajectory_out(row: KeyframeTrajectory) -> TrajectoryOut:
    return TrajectoryOut(
        id=row.id,
        name=row.name,
        description=row.description,
        interpolation=Interpolation(row.interpolation),
        tracks=[ArmTrack.model_validate(t) for t in row.keyframes],
        created=row.created,
        updated=row.updated,
    )


def trajectory_summary(row: KeyframeTrajectory) -> TrajectorySummary:
    tracks = row.keyframes
    return TrajectorySummary(
        id=row.id,
        name=row.name,
        description=row.description,
        interpolation=Interpolation(row.interpolation),
        arms=[t["arm"] for t in tracks],
        keyframes=sum(len(t["keyframes"]) for t in tracks),
        duration=max((float(t["keyframes"][-1]["time"]) for t in tracks), default=0.0),
        updated=row.updated,
    )


async def _name_free(session: AsyncSession, *, name: str, trajectory_id: int | None = None) -> None:
    row = await session.scalar(select(KeyframeTrajectory).where(KeyframeTrajectory.name == name))
    if row is not None and row.id != trajectory_id:
        raise StateConflict(f"a trajectory named {name!r} exists already (id {row.id})", field="name")


def _columns(body: TrajectoryIn) -> dict[str, Any]:
    return {
        "name": body.name,
        "description": body.description,
        "interpolation": body.interpolation.value,
        "arm": ",".join(t.arm for t in body.tracks),
        "keyframes": [t.model_dump(mode="json", exclude_none=True) for t in body.tracks],
    }


async def list_trajectories(
    session: AsyncSession, *, offset: int = 0, limit: int = 100
) -> tuple[list[KeyframeTrajectory], int]:
    count = int((await session.scalar(select(func.count()).select_from(KeyframeTrajectory))) or 0)
    rows = await session.scalars(select(KeyframeTrajectory).order_by(KeyframeTrajectory.id).offset(offset).limit(limit))
    return list(rows.all()), count


async def get_trajectory(session: AsyncSession, *, trajectory_id: int) -> KeyframeTrajectory:
    row = await session.get(KeyframeTrajectory, trajectory_id)
    if row is None:
        raise NotFound(f"no trajectory with id {trajectory_id}", field="trajectory_id", value=trajectory_id)
    return row


async def create_trajectory(session: AsyncSession, *, body: TrajectoryIn) -> KeyframeTrajectory:
    await _name_free(session, name=body.name)
    now = time.time()
    row = KeyframeTrajectory(created=now, updated=now, **_columns(body))
    session.add(row)
    await session.flush()
    return row


async def replace_trajectory(session: AsyncSession, *, trajectory_id: int, body: TrajectoryIn) -> KeyframeTrajectory:
    row = await get_trajectory(session, trajectory_id=trajectory_id)
    await _name_free(session, name=body.name, trajectory_id=trajectory_id)
    for key, value in _columns(body).items():
        setattr(row, key, value)
    row.updated = time.time()
    await session.flush()
    return row


async def delete_trajectory(session: AsyncSession, *, trajectory_id: int) -> None:
    row = await get_trajectory(session, trajectory_id=trajectory_id)
    await session.delete(row)
    await session.flush()


async def copy_trajectory(session: AsyncSession, *, trajectory_id: int, name: str | None = None) -> KeyframeTrajectory:
    row = await get_trajectory(session, trajectory_id=trajectory_id)
    stored = trajectory_out(row).model_dump(exclude={"id", "created", "updated"})
    body = TrajectoryIn.model_validate({**stored, "name": name or row.name})
    if name is None:
        for n in range(1, MAX_COPIES + 1):
            candidate = f"{row.name} (copy {n})" if n > 1 else f"{row.name} (copy)"
            if await session.scalar(select(KeyframeTrajectory.id).where(KeyframeTrajectory.name == candidate)) is None:
                body = body.model_copy(update={"name": candidate[:200]})
                break
        else:
            raise StateConflict(f"{MAX_COPIES} copies of {row.name!r} exist: give the copy a name", field="name")
    return await create_trajectory(session, body=body)


# -- runs ---------------------------------------------------------------------------------------------


def run_out(row: KeyframeRun, *, t: float = 0.0) -> RunOut:
    return RunOut(
        id=row.id,
        trajectory_id=row.trajectory_id,
        kind=row.kind,  # type: ignore[arg-type]
        state=RunState(row.state),
        reason=row.reason,
        gateway_id=row.gateway_id,
        started=row.started,
        ended=row.ended,
        t=t,
        duration=row.duration,
        arms=list(row.arms),
        tracking=[TrackingError.model_validate(x) for x in row.tracking],
        dataset_id=row.dataset_id,
    )


async def create_run(
    session: AsyncSession, *, trajectory_id: int | None, kind: str, arms: list[str], duration: float
) -> KeyframeRun:
    row = KeyframeRun(
        trajectory_id=trajectory_id,
        kind=kind,
        state=RunState.CHECKING.value,
        arms=arms,
        duration=duration,
        started=time.time(),
        tracking=[],
    )
    session.add(row)
    await session.flush()
    return row


async def get_run(session: AsyncSession, *, run_id: int) -> KeyframeRun:
    row = await session.get(KeyframeRun, run_id)
    if row is None:
        raise NotFound(f"no run with id {run_id}", field="run_id", value=run_id)
    return row


async def update_run(session: AsyncSession, *, run_id: int, **values: Any) -> KeyframeRun:
    row = await get_run(session, run_id=run_id)
    for key, value in values.items():
        setattr(row, key, value)
    await session.flush()
    return row


async def list_runs(session: AsyncSession, *, trajectory_id: int | None = None, limit: int = 50) -> list[KeyframeRun]:
    query = select(KeyframeRun).order_by(KeyframeRun.id.desc()).limit(limit)
    if trajectory_id is not None:
        query = query.where(KeyframeRun.trajectory_id == trajectory_id)
    return list((await session.scalars(query)).all())
