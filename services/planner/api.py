"""REST API of the planner: key-frame trajectories, their plans and checks, execution and replay (thesis 3.4.4, 3.4.5).

Routes are thin: they validate the body (pydantic, a 422 naming the field), call the repository, the planner's
core or the executor, and map the error tree through :mod:`services.http`. A plan's violations are a 422 whose
``details.violations`` lists every one (arm, segment, sample time, check, and the duration a segment needs), except
``POST /api/plan``, which answers them in its body for the editor's preview.

Nothing here moves an arm except ``approach``, ``execute``, ``replay`` and the run commands.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.ext.asyncio import AsyncSession

from services.planner import repository
from services.planner.core.plan import CellPlanner, Plan, keyframe_from_posture
from services.planner.executor import Executor, infeasible
from services.planner.schemas import (
    ArmPreview,
    Keyframe,
    PlanOut,
    ReplayRequest,
    RunList,
    RunOut,
    RunRequest,
    Space,
    TrajectoryDefinition,
    TrajectoryIn,
    TrajectoryList,
    TrajectoryOut,
    Violation,
)
from shared.errors import AramisError, InvalidInput, NotFound
from shared.schemas.geometry import Pose
from shared.schemas.numbers import Id, JsonFloat, Offset

router = APIRouter(prefix="/api", tags=["planner"])


async def get_session(request: Request) -> Any:
    async with request.app.state.sessions() as session, session.begin():
        yield session


def get_executor(request: Request) -> Executor:
    executor: Executor = request.app.state.executor
    return executor


# the transaction ends (commits) before the response starts, as in the skill-learning API
SessionDep = Annotated[AsyncSession, Depends(get_session, scope="function")]
ExecutorDep = Annotated[Executor, Depends(get_executor)]


class CopyRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str | None = Field(default=None, min_length=1, max_length=200)


class TeachRequest(BaseModel):
    """Add the arm's current posture as a key-frame (teach-in)."""

    model_config = ConfigDict(extra="forbid")

    arm: str = Field(min_length=1, max_length=64)
    time: JsonFloat = Field(ge=0.0, allow_inf_nan=False, description="s from the trajectory's start")
    space: Space | None = Field(default=None, description="a new track's space; an existing track keeps its own")


class KeyframeEdit(BaseModel):
    """Fields of one key-frame to change (re-time, TCB, sigmoid), the rest kept."""

    model_config = ConfigDict(extra="forbid")

    time: JsonFloat | None = Field(default=None, ge=0.0, allow_inf_nan=False)
    tension: JsonFloat | None = Field(default=None, ge=-1.0, le=1.0, allow_inf_nan=False)
    continuity: JsonFloat | None = Field(default=None, ge=-1.0, le=1.0, allow_inf_nan=False)
    bias: JsonFloat | None = Field(default=None, ge=-1.0, le=1.0, allow_inf_nan=False)
    ease_in: JsonFloat | None = Field(default=None, gt=0.0, allow_inf_nan=False)
    ease_out: JsonFloat | None = Field(default=None, gt=0.0, allow_inf_nan=False)
    steepness: JsonFloat | None = Field(default=None, gt=0.0, le=50.0, allow_inf_nan=False)
    jaw: JsonFloat | None = Field(default=None, allow_inf_nan=False)


# -- trajectories --------------------------------------------------------------------------------------


@router.get("/trajectories", response_model=TrajectoryList, summary="Stored key-frame trajectories")
async def list_trajectories(
    session: SessionDep, offset: Offset = 0, limit: Annotated[int, Query(ge=1, le=1000)] = 100
) -> TrajectoryList:
    rows, total = await repository.list_trajectories(session, offset=offset, limit=limit)
    return TrajectoryList(data=[repository.trajectory_summary(r) for r in rows], total=total)


@router.post("/trajectories", status_code=201, response_model=TrajectoryOut, summary="Store a trajectory")
async def create_trajectory(request: Request, session: SessionDep, body: TrajectoryIn) -> TrajectoryOut:
    _known_arms(request, body)
    return repository.trajectory_out(await repository.create_trajectory(session, body=body))


@router.get("/trajectories/{trajectory_id}", response_model=TrajectoryOut, summary="One trajectory")
async def get_trajectory(session: SessionDep, trajectory_id: Id) -> TrajectoryOut:
    return repository.trajectory_out(await repository.get_trajectory(session, trajectory_id=trajectory_id))


@router.put("/trajectories/{trajectory_id}", response_model=TrajectoryOut, summary="Replace a trajectory")
async def replace_trajectory(
    request: Request, session: SessionDep, trajectory_id: Id, body: TrajectoryIn
) -> TrajectoryOut:
    _known_arms(request, body)
    row = await repository.replace_trajectory(session, trajectory_id=trajectory_id, body=body)
    return repository.trajectory_out(row)


@router.delete("/trajectories/{trajectory_id}", status_code=204, summary="Delete a trajectory")
async def delete_trajectory(session: SessionDep, trajectory_id: Id) -> Response:
    await repository.delete_trajectory(session, trajectory_id=trajectory_id)
    return Response(status_code=204)


@router.post("/trajectories/{trajectory_id}/copy", status_code=201, response_model=TrajectoryOut, summary="Copy")
async def copy_trajectory(session: SessionDep, trajectory_id: Id, body: CopyRequest | None = None) -> TrajectoryOut:
    row = await repository.copy_trajectory(
        session, trajectory_id=trajectory_id, name=None if body is None else body.name
    )
    return repository.trajectory_out(row)


def _known_arms(request: Request, body: TrajectoryDefinition) -> None:
    planner: CellPlanner = request.app.state.planner
    for i, track in enumerate(body.tracks):
        planner.arm_limits(track.arm, f"tracks.{i}.arm")


async def _save(session: AsyncSession, trajectory_id: int, out: TrajectoryOut) -> TrajectoryOut:
    body = TrajectoryIn.model_validate(out.model_dump(exclude={"id", "created", "updated"}))
    return repository.trajectory_out(
        await repository.replace_trajectory(session, trajectory_id=trajectory_id, body=body)
    )


def _track(out: TrajectoryOut, arm: str) -> int:
    for i, t in enumerate(out.tracks):
        if t.arm == arm:
            return i
    raise NotFound(f"trajectory {out.id} has no track of {arm}", field="arm", value=arm)


def _insert(keyframes: list[Keyframe], kf: Keyframe) -> list[Keyframe]:
    if any(abs(k.time - kf.time) < 1e-9 for k in keyframes):
        raise InvalidInput(f"the track has a key-frame at {kf.time:g} s already", field="time")
    return sorted([*keyframes, kf], key=lambda k: k.time)


@router.post(
    "/trajectories/{trajectory_id}/tracks/{arm}/keyframes",
    status_code=201,
    response_model=TrajectoryOut,
    summary="Insert a key-frame into an arm's track (at its time)",
)
async def insert_keyframe(session: SessionDep, trajectory_id: Id, arm: str, body: Keyframe) -> TrajectoryOut:
    out = repository.trajectory_out(await repository.get_trajectory(session, trajectory_id=trajectory_id))
    i = _track(out, arm)
    out.tracks[i].keyframes = _insert(out.tracks[i].keyframes, body)
    return await _save(session, trajectory_id, out)


@router.patch(
    "/trajectories/{trajectory_id}/tracks/{arm}/keyframes/{index}",
    response_model=TrajectoryOut,
    summary="Re-time or re-parameterize one key-frame",
)
async def edit_keyframe(
    session: SessionDep, trajectory_id: Id, arm: str, index: Annotated[int, Query(ge=0)] | int, body: KeyframeEdit
) -> TrajectoryOut:
    out = repository.trajectory_out(await repository.get_trajectory(session, trajectory_id=trajectory_id))
    i = _track(out, arm)
    kfs = out.tracks[i].keyframes
    if not 0 <= index < len(kfs):
        raise NotFound(f"the track of {arm} has no key-frame {index} ({len(kfs)} key-frames)", field="index")
    changes = body.model_dump(exclude_none=True)
    if "jaw" in changes and kfs[index].pose is None:
        raise InvalidInput("jaw goes with a pose key-frame", field="jaw")
    kf = Keyframe.model_validate({**kfs[index].model_dump(), **changes})
    rest = [k for j, k in enumerate(kfs) if j != index]
    out.tracks[i].keyframes = _insert(rest, kf)
    return await _save(session, trajectory_id, out)


@router.delete(
    "/trajectories/{trajectory_id}/tracks/{arm}/keyframes/{index}",
    response_model=TrajectoryOut,
    summary="Delete one key-frame (a track keeps at least two)",
)
async def delete_keyframe(session: SessionDep, trajectory_id: Id, arm: str, index: int) -> TrajectoryOut:
    out = repository.trajectory_out(await repository.get_trajectory(session, trajectory_id=trajectory_id))
    i = _track(out, arm)
    kfs = out.tracks[i].keyframes
    if not 0 <= index < len(kfs):
        raise NotFound(f"the track of {arm} has no key-frame {index} ({len(kfs)} key-frames)", field="index")
    if len(kfs) <= 2:
        raise InvalidInput("a track keeps at least two key-frames: delete the track instead", field="index")
    out.tracks[i].keyframes = [k for j, k in enumerate(kfs) if j != index]
    return await _save(session, trajectory_id, out)


@router.get("/arms/{arm}/posture", response_model=Keyframe, summary="The arm's current posture as a key-frame")
async def posture(
    request: Request,
    executor: ExecutorDep,
    arm: str,
    time: Annotated[float, Query(ge=0.0, allow_inf_nan=False)] = 0.0,
    space: Space = Space.POSE,
) -> Keyframe:
    planner: CellPlanner = request.app.state.planner
    planner.arm_limits(arm)
    _, where = await executor.cell_state()
    if arm not in where:
        raise NotFound(f"the gateway has no arm {arm!r}", field="arm")
    q, inst = where[arm]
    return keyframe_from_posture(planner, arm, q, inst, time, space)


@router.post(
    "/trajectories/{trajectory_id}/teach",
    response_model=TrajectoryOut,
    summary="Add the arm's current posture as a key-frame (teach-in)",
)
async def teach(
    request: Request, session: SessionDep, executor: ExecutorDep, trajectory_id: Id, body: TeachRequest
) -> TrajectoryOut:
    planner: CellPlanner = request.app.state.planner
    planner.arm_limits(body.arm)
    out = repository.trajectory_out(await repository.get_trajectory(session, trajectory_id=trajectory_id))
    _, where = await executor.cell_state()
    q, inst = where[body.arm]
    existing = next((t for t in out.tracks if t.arm == body.arm), None)
    space = existing.space if existing is not None else (body.space or Space.POSE)
    kf = keyframe_from_posture(planner, body.arm, q, inst, body.time, space)
    if existing is None:
        raise NotFound(
            f"trajectory {trajectory_id} has no track of {body.arm}: a track needs two key-frames; add it with PUT",
            field="arm",
        )
    existing.keyframes = _insert(existing.keyframes, kf)
    return await _save(session, trajectory_id, out)


# -- plans ---------------------------------------------------------------------------------------------


def plan_out(plan: Plan, violations: list[Violation], preview_rate: float, planner: CellPlanner) -> PlanOut:
    step = max(1, round(1.0 / (preview_rate * plan.period)))
    idx = np.unique(np.append(np.arange(0, plan.samples, step), plan.samples - 1))
    for v in violations:  # a failing sample is in the preview, so the view can show where
        idx = np.union1d(idx, [v.index])
    peaks_v: dict[str, float] = {}
    peaks_a: dict[str, float] = {}
    previews: list[ArmPreview] = []
    for a in plan.arms:
        lim = planner.limits[a.arm]
        q = np.nan_to_num(a.q)
        vel = np.diff(q, axis=0) / plan.period
        acc = np.diff(vel, axis=0) / plan.period
        peaks_v[a.arm] = float(np.max(np.abs(vel) / lim.guard.v_max)) if vel.size else 0.0
        peaks_a[a.arm] = float(np.max(np.abs(acc) / lim.guard.a_max)) if acc.size else 0.0
        previews.append(
            ArmPreview(
                arm=a.arm,
                joints=np.round(q[idx], 9).tolist(),
                instrument=None if a.instrument is None else np.round(np.nan_to_num(a.instrument[idx]), 9).tolist(),
                tip=None if a.tip is None else np.round(a.tip[idx], 9).tolist(),
                keyframe_times=a.keyframe_times.tolist(),
            )
        )
    return PlanOut(
        feasible=not violations,
        duration=plan.duration,
        period=plan.period,
        samples=plan.samples,
        arms=[a.arm for a in plan.arms],
        violations=violations,
        preview_times=np.round(plan.times[idx], 9).tolist(),
        preview=previews,
        peak_velocity=peaks_v,
        peak_acceleration=peaks_a,
    )


async def _plan(request: Request, executor: Executor, definition: TrajectoryDefinition) -> PlanOut:
    _known_arms(request, definition)
    try:
        _, where = await executor.cell_state()
    except AramisError:
        where = {}  # the gateway is away: the other arms stand at home for the collision check
    names = {t.arm for t in definition.tracks}
    others = {n: w for n, w in where.items() if n not in names}
    plan, violations = await executor.plan_checked(definition, others=others)
    return plan_out(plan, violations, request.app.state.settings.planner_preview_rate, request.app.state.planner)


@router.post("/plan", response_model=PlanOut, summary="Plan and check a definition; violations in the body")
async def plan(request: Request, executor: ExecutorDep, body: TrajectoryDefinition) -> PlanOut:
    return await _plan(request, executor, body)


@router.post(
    "/trajectories/{trajectory_id}/check",
    response_model=PlanOut,
    summary="Plan and check a stored trajectory: 422 with every violation",
)
async def check(request: Request, session: SessionDep, executor: ExecutorDep, trajectory_id: Id) -> PlanOut:
    out = repository.trajectory_out(await repository.get_trajectory(session, trajectory_id=trajectory_id))
    result = await _plan(request, executor, out)
    if result.violations:
        raise infeasible(result.violations)
    return result


# -- execution -----------------------------------------------------------------------------------------


@router.post(
    "/trajectories/{trajectory_id}/approach",
    response_model=list[dict[str, Any]],
    summary="Move every arm of the trajectory to its first key-frame (the gateway's move_cp or move_jp)",
)
async def approach(
    request: Request, session: SessionDep, executor: ExecutorDep, trajectory_id: Id
) -> list[dict[str, Any]]:
    planner: CellPlanner = request.app.state.planner
    out = repository.trajectory_out(await repository.get_trajectory(session, trajectory_id=trajectory_id))
    answers = []
    for track in out.tracks:
        kf = track.keyframes[0]
        if track.space is Space.POSE:
            if kf.pose is not None:
                pose, jaw = kf.pose.model_dump(), kf.jaw
            else:
                assert kf.joints is not None and kf.instrument is not None
                T = planner.tip_of(track.arm, np.asarray(kf.joints), np.asarray(kf.instrument))
                pose, jaw = Pose.from_matrix(T, frame="0").model_dump(), float(kf.instrument[3])
            answers.append(await executor.gateway.move_cp(track.arm, pose, jaw))
        else:
            plan = planner.plan(TrajectoryDefinition(interpolation=out.interpolation, tracks=[track]))
            answers.append(await executor.gateway.move_jp(track.arm, plan.arms[0].q[0].tolist()))
    return answers


@router.post(
    "/trajectories/{trajectory_id}/execute",
    status_code=201,
    response_model=RunOut,
    summary="Check the trajectory from where the arms stand and run it (422 with every violation)",
)
async def execute(
    session: SessionDep, executor: ExecutorDep, trajectory_id: Id, body: RunRequest | None = None
) -> RunOut:
    out = repository.trajectory_out(await repository.get_trajectory(session, trajectory_id=trajectory_id))
    await session.commit()  # the run is written in the executor's own transactions
    return await executor.execute(
        out, body or RunRequest(), trajectory_id=trajectory_id, label=f"key-frames {out.name}"
    )


@router.post("/replay", status_code=201, response_model=RunOut, summary="Replay a recorded data set (thesis 3.4.5)")
async def replay(executor: ExecutorDep, body: ReplayRequest) -> RunOut:
    return await executor.replay(body)


@router.get("/runs", response_model=RunList, summary="Runs, newest first")
async def list_runs(
    session: SessionDep, executor: ExecutorDep, trajectory_id: Annotated[int | None, Query(ge=1)] = None
) -> RunList:
    rows = await repository.list_runs(session, trajectory_id=trajectory_id)
    data = []
    for row in rows:
        out = repository.run_out(row)
        live = executor.active.get(row.id)
        if live is not None:
            out = out.model_copy(update={"state": live.state, "t": live.t})
        data.append(out)
    return RunList(data=data)


@router.get("/runs/{run_id}", response_model=RunOut, summary="One run: its state, progress and tracking error")
async def get_run(executor: ExecutorDep, run_id: Id) -> RunOut:
    return await executor.status(run_id)


@router.post("/runs/{run_id}/{command}", response_model=RunOut, summary="pause, resume or abort a running run")
async def run_command(executor: ExecutorDep, run_id: Id, command: str) -> RunOut:
    if command not in ("pause", "resume", "abort"):
        raise NotFound(f"no run command {command!r} (pause, resume, abort)", field="command")
    return await executor.command(run_id, command)
