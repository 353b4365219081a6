"""Execution of a checked plan on the arms through the robot gateway, and replays (thesis 3.4.4, 3.4.5).

Offline mode first (thesis 3.4.1: "the robot will not move until the user has acknowledged"): nothing moves on a
plan or a check; only ``execute`` (or ``replay``) sends a trajectory, and only one that passed every check.

A run:

1. reads every arm's state from the gateway: each arm of the plan must be ENABLED and idle, and its setpoint is
   where the plan starts (:meth:`~services.planner.core.plan.CellPlanner.plan` with ``start``; an arm elsewhere is
   a 409 that says to approach first); the cell's other arms are where the collision check puts them;
2. plans and checks (:func:`~services.planner.core.feasibility.check_plan`) in a worker thread, one plan at a
   time (the checkers keep buffers); a violation is a 422 with every violation, and nothing moves;
3. with ``record``, asks the recorder for a data set (``aramis.skill_learning.recording.start``);
4. sends the samples to the gateway (``POST /api/trajectories``), which checks them again with the same objects
   and plays them at its 3 ms cycle; pause, resume and abort go to the gateway's trajectory, which brakes and
   restarts along the path, and a fault or refusal of any of its arms stops all of them there;
5. follows the gateway's state until the trajectory ends, then reads what was played (setpoints and measured
   joints of every tick), stores the tracking error per arm and stops the recording.

**Tracking error** is, per tick, the distance between the tip at the measured joints and the tip at the
setpoint joints of the same tick (both with the instrument joints the tick commanded), in mm; for an arm
without an instrument the largest joint difference in rad. It includes the controller's lag behind its
setpoint, which is what a user of the trajectory sees.

**Replay** (thesis 3.4.5, "Teach-In"): a recorded data set's setpoint joints (the ``measured_js`` stream keeps
what the gateway wrote and what the controllers measured) are resampled on the gateway's period over the chosen
range, and run like a plan: same start rule, same checks, same execution. The rows are placed on the gateway's
ticks (the stream's ``tick`` column: each tick advances the setpoints by one period), not on their stamps, which
are the Unix time each tick ran: resampling by the stamps gave a replay of a 2 s key-frame run accelerations of
1.3-1.7 times the limit where ticks had run late. A row the recorder lost is then a tick missing, bridged
linearly (replayed row by row instead, one lost row made 7 times the limit). A stream
without ticks (recorded elsewhere) is placed by :func:`tick_times`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.planner import repository
from services.planner.clients import GatewayClient, StoreClient
from services.planner.core.feasibility import check_plan
from services.planner.core.plan import ArmPlan, CellPlanner, Plan
from services.planner.schemas import (
    ReplayRequest,
    RunOut,
    RunRequest,
    RunState,
    Space,
    TrackingError,
    TrajectoryDefinition,
    Violation,
)
from shared import topics
from shared.errors import AramisError, Infeasible, InvalidInput, StateConflict
from shared.kinematics.chain import instrument_pose_from_arm_joints
from shared.kinematics.transforms import FloatArray
from shared.schemas.samples import RecordingStart, RecordingStatus, RecordingStop

log = logging.getLogger(__name__)

#: The gateway's trajectory states after which nothing more happens.
TERMINAL = frozenset({"done", "stopped", "failed"})
#: s the recorder has to answer a start or stop.
RECORDER_TIMEOUT = 5.0

Sessions = Callable[[], Any]


@dataclass
class ActiveRun:
    run_id: int
    gateway_id: str
    plan: Plan
    recording: RecordingStatus | None
    state: RunState = RunState.RUNNING
    t: float = 0.0
    task: asyncio.Task[None] | None = None
    done: asyncio.Event = field(default_factory=asyncio.Event)


def infeasible(violations: list[Violation]) -> Infeasible:
    first = violations[0]
    more = f" (and {len(violations) - 1} more)" if len(violations) > 1 else ""
    return Infeasible(
        f"{first.message}{more}",
        field=f"{first.arm}.keyframes.{first.segment[0]}",
        violations=[v.model_dump(mode="json") for v in violations],
    )


def tick_errors(planner: CellPlanner, arm: str, record: dict[str, Any]) -> tuple[FloatArray, str]:
    """Per tick of one arm's record, its tracking error (module docstring), and the unit: mm or rad."""
    measured = np.asarray(record.get("measured") or [], dtype=np.float64).reshape(-1, 6)
    setpoint = np.asarray(record.get("setpoint") or [], dtype=np.float64).reshape(-1, 6)
    kin = planner.limits[arm].kin
    inst = record.get("instrument")
    if measured.shape[0] == 0:
        return np.zeros(0), "mm" if kin is not None else "rad"
    if kin is not None and inst is not None and len(inst) == len(measured):
        I = np.asarray(inst, dtype=np.float64).reshape(-1, 4)
        tip_m = instrument_pose_from_arm_joints(kin, measured, I[:, 0], I[:, 1], I[:, 2])[:, :3, 3]
        tip_s = instrument_pose_from_arm_joints(kin, setpoint, I[:, 0], I[:, 1], I[:, 2])[:, :3, 3]
        return np.linalg.norm(tip_m - tip_s, axis=1) * 1e3, "mm"
    return np.max(np.abs(measured - setpoint), axis=1, initial=0.0), "rad"


def tracking_error(planner: CellPlanner, arm: str, record: dict[str, Any]) -> TrackingError | None:
    """The tracking error of one arm's record (module docstring); None for an empty record."""
    err, unit = tick_errors(planner, arm, record)
    if err.size == 0:
        return None
    return TrackingError(
        arm=arm,
        unit=unit,  # type: ignore[arg-type]
        p50=float(np.percentile(err, 50)),
        p99=float(np.percentile(err, 99)),
        max=float(np.max(err)),
        samples=int(err.shape[0]),
    )


def tick_times(stamps: FloatArray, period: float) -> FloatArray:
    """The trajectory times of the rows of a recorded joint stream without a ``tick`` column, for replay.

    The stamps are the Unix time each tick ran, which jitters by up to a period on a loaded machine; the
    setpoints, though, advance by one period of their source per tick. A stream at the control rate (median
    interval within 25 % of ``period``) is therefore replayed row by row, one period each; only a gap of more than
    2.5 periods counts as that many ticks. A single lost row is indistinguishable from a late tick here, and
    doubles one step of the replay (which its checks may then refuse): the ``tick`` column has no such doubt.
    Any other stream keeps its stamps.
    """
    t = np.asarray(stamps, dtype=np.float64)
    if t.shape[0] < 2:
        return t
    gaps = np.diff(t)
    if abs(float(np.median(gaps)) - period) > 0.25 * period:
        return t
    ticks = np.where(gaps > 2.5 * period, np.rint(gaps / period), 1.0)
    return np.concatenate(([t[0]], t[0] + period * np.cumsum(ticks)))


def gateway_body(plan: Plan, label: str) -> dict[str, Any]:
    return {
        "label": label,
        "period": plan.period,
        "arms": {
            a.arm: {"q": a.q.tolist(), "instrument": None if a.instrument is None else a.instrument.tolist()}
            for a in plan.arms
        },
    }


class Executor:
    """Runs plans on the arms (module docstring)."""

    def __init__(
        self,
        planner: CellPlanner,
        gateway: GatewayClient,
        store: StoreClient | None,
        sessions: Sessions,
        *,
        bus: Any | None = None,
        poll_interval: float = 0.05,
    ) -> None:
        self.planner = planner
        self.gateway = gateway
        self.store = store
        self.sessions = sessions
        self.bus = bus
        self.poll_interval = float(poll_interval)
        self.active: dict[int, ActiveRun] = {}
        self._planning = asyncio.Lock()

    # -- planning ---------------------------------------------------------------------------------------

    async def plan_checked(
        self,
        definition: TrajectoryDefinition,
        *,
        start: dict[str, tuple[FloatArray, FloatArray | None]] | None = None,
        others: dict[str, tuple[FloatArray, FloatArray | None]] | None = None,
        collision: bool = True,
    ) -> tuple[Plan, list[Violation]]:
        """Plan and check in a worker thread, one at a time (module docstring)."""
        planner = self.planner

        def work() -> tuple[Plan, list[Violation]]:
            plan = planner.plan(definition, start=start)
            return plan, check_plan(planner, plan, collision=collision, others=others)

        async with self._planning:
            return await asyncio.to_thread(work)

    async def cell_state(self) -> tuple[dict[str, dict[str, Any]], dict[str, tuple[FloatArray, FloatArray | None]]]:
        """Every arm's gateway status by name, and where each stands (setpoint joints, instrument setpoint)."""
        arms = {a["arm"]: a for a in await self.gateway.arms()}
        where: dict[str, tuple[FloatArray, FloatArray | None]] = {}
        for name, a in arms.items():
            inst = a.get("instrument")
            where[name] = (
                np.asarray(a["setpoint_js"], dtype=np.float64),
                None if inst is None else np.asarray(inst["setpoint_js"], dtype=np.float64),
            )
        return arms, where

    @staticmethod
    def _ready(arms: dict[str, dict[str, Any]], names: list[str]) -> None:
        for name in names:
            a = arms.get(name)
            if a is None:
                raise InvalidInput(f"the gateway has no arm {name!r}", field="tracks.arm")
            if a["state"] != "ENABLED":
                raise StateConflict(f"{name} is {a['state']}: enable it first", field=f"{name}.state")
            if a["is_busy"] or a["source"] not in ("hold",):
                raise StateConflict(f"{name} is moving ({a['source']}): wait until it stands", field=f"{name}.state")

    # -- execution --------------------------------------------------------------------------------------

    async def execute(
        self, definition: TrajectoryDefinition, req: RunRequest, *, trajectory_id: int | None, label: str
    ) -> RunOut:
        names = [t.arm for t in definition.tracks]
        arms, where = await self.cell_state()
        self._ready(arms, names)
        start = {n: where[n] for n in names}
        others = {n: w for n, w in where.items() if n not in start}
        plan, violations = await self.plan_checked(definition, start=start, others=others)
        if violations:
            raise infeasible(violations)
        return await self._run(plan, req, trajectory_id=trajectory_id, kind="trajectory", label=label)

    async def replay(self, req: ReplayRequest) -> RunOut:
        """Replay a recorded data set's joint trajectory (module docstring)."""
        if self.store is None:
            raise StateConflict("replay needs the skill-learning service's address", field="dataset")
        ds = await self.store.dataset(req.dataset)
        streams = {s["key"]: s for s in ds.get("streams", [])}
        recorded = sorted(k.split(".")[1] for k in streams if k.startswith("arm.") and k.endswith(".measured_js"))
        names = req.arms or recorded
        missing = [n for n in names if n not in recorded]
        if missing:
            raise InvalidInput(
                f"data set {req.dataset} recorded no joints of {', '.join(missing)} "
                f"(it has: {', '.join(recorded) or 'none'})",
                field="arms",
            )
        if not names:
            raise InvalidInput(f"data set {req.dataset} recorded no arm joints", field="dataset")
        t_first = min(float(streams[f"arm.{n}.measured_js"]["t_first"]) for n in names)
        t_last = max(float(streams[f"arm.{n}.measured_js"]["t_last"]) for n in names)
        t0 = t_first + (req.start or 0.0)
        t1 = t_last if req.end is None else t_first + req.end
        if not t1 > t0:
            raise InvalidInput(f"the range is empty: start {req.start} s, end {req.end} s of the data set", field="end")
        period = self.planner.period
        times = np.arange(0.0, t1 - t0 + 1e-12, period)
        arm_plans: list[ArmPlan] = []
        for n in names:
            t, values, columns = await self.store.samples(req.dataset, f"arm.{n}.measured_js", t0, t1)
            if len(t) < 2:
                raise InvalidInput(f"{n}: fewer than two recorded samples in the range", field="start")
            V = np.asarray(values, dtype=np.float64)
            stamps = np.asarray(t, dtype=np.float64) - t0
            if "tick" in columns:  # the gateway's tick of each row: one period of the setpoints' clock each
                ticks = V[:, columns.index("tick")]
                tt = stamps[0] + (ticks - ticks[0]) * period
            else:
                tt = tick_times(stamps, period)
            sp = [columns.index(f"setpoint_{i}") for i in range(6)]
            q = np.stack([np.interp(times, tt, V[:, j]) for j in sp], axis=1)
            inst_cols = [c for c in columns if c.startswith("instrument_")]
            instrument = None
            if len(inst_cols) >= 3 and self.planner.limits[n].kin is not None:
                cols = [columns.index(c) for c in inst_cols[:3]] + [columns.index("jaw")]
                instrument = np.stack([np.interp(times, tt, V[:, j]) for j in cols], axis=1)
            seg = np.zeros(times.shape[0], dtype=np.int64)
            arm_plans.append(ArmPlan(n, Space.JOINT, np.array([0.0, float(times[-1])]), q, instrument, None, seg, None))
        plan = Plan(period, times, float(times[-1]), arm_plans)
        arms, where = await self.cell_state()
        self._ready(arms, names)
        self.planner.pin(plan, {n: where[n] for n in names})
        others = {k: w for k, w in where.items() if k not in names}

        def work() -> list[Violation]:
            return check_plan(self.planner, plan, others=others)

        async with self._planning:
            violations = await asyncio.to_thread(work)
        if violations:
            raise infeasible(violations)
        return await self._run(plan, req, trajectory_id=None, kind="replay", label=f"replay of data set {req.dataset}")

    async def _run(self, plan: Plan, req: RunRequest, *, trajectory_id: int | None, kind: str, label: str) -> RunOut:
        names = [a.arm for a in plan.arms]
        async with self.sessions() as session, session.begin():
            row = await repository.create_run(
                session, trajectory_id=trajectory_id, kind=kind, arms=names, duration=plan.duration
            )
            run_id = row.id
        recording: RecordingStatus | None = None
        try:
            if req.record:
                recording = await self._start_recording(req.dataset_name or f"{label}, run {run_id}", label)
            started = await self.gateway.start_trajectory(gateway_body(plan, label))
        except AramisError as exc:
            if recording is not None:
                await self._stop_recording()
            async with self.sessions() as session, session.begin():
                await repository.update_run(
                    session, run_id=run_id, state=RunState.FAILED.value, reason=exc.message, ended=time.time()
                )
            raise
        run = ActiveRun(run_id, str(started["id"]), plan, recording)
        async with self.sessions() as session, session.begin():
            row = await repository.update_run(
                session,
                run_id=run_id,
                state=RunState.RUNNING.value,
                gateway_id=run.gateway_id,
                dataset_id=None if recording is None else recording.dataset_id,
            )
            out = repository.run_out(row)
        self.active[run_id] = run
        run.task = asyncio.create_task(self._follow(run), name=f"run-{run_id}")
        return out

    async def _follow(self, run: ActiveRun) -> None:
        """Until the gateway's trajectory ends; then the record, the tracking error, the recording's stop."""
        state, reason = "failed", None
        try:
            while True:
                try:
                    status = await self.gateway.trajectory(run.gateway_id)
                except AramisError as exc:
                    log.warning("run %d: the gateway's state of %s: %s", run.run_id, run.gateway_id, exc.message)
                    await asyncio.sleep(self.poll_interval * 4)
                    continue
                run.t = float(status.get("t", 0.0))
                state, reason = str(status["state"]), status.get("reason")
                if state in TERMINAL:
                    break
                run.state = RunState(state) if state in RunState._value2member_map_ else RunState.RUNNING
                await asyncio.sleep(self.poll_interval)
            tracking: list[dict[str, Any]] = []
            try:
                record = await self.gateway.record(run.gateway_id)
                for arm, rec in record["arms"].items():
                    err = tracking_error(self.planner, arm, rec)
                    if err is not None:
                        tracking.append(err.model_dump())
            except AramisError as exc:
                log.warning("run %d: no record: %s", run.run_id, exc.message)
            if run.recording is not None:
                await self._stop_recording()
            # the run reads as ended only once its row holds the tracking error (status() answers the row then)
            async with self.sessions() as session, session.begin():
                await repository.update_run(
                    session, run_id=run.run_id, state=state, reason=reason, ended=time.time(), tracking=tracking
                )
        except asyncio.CancelledError:
            raise
        except Exception as exc:
            log.exception("run %d: following the trajectory failed", run.run_id)
            with contextlib.suppress(Exception):
                async with self.sessions() as session, session.begin():
                    await repository.update_run(
                        session,
                        run_id=run.run_id,
                        state="failed",
                        reason=f"the planner lost the run: {exc}",
                        ended=time.time(),
                        tracking=[],
                    )
        finally:
            run.done.set()
            self.active.pop(run.run_id, None)

    async def command(self, run_id: int, command: str) -> RunOut:
        run = self.active.get(run_id)
        if run is None:
            async with self.sessions() as session:
                row = await repository.get_run(session, run_id=run_id)
            raise StateConflict(f"run {run_id} is {row.state}: nothing to {command}", field="run_id")
        status = await self.gateway.command(run.gateway_id, command)
        run.t = float(status.get("t", run.t))
        if status.get("state") in RunState._value2member_map_:
            run.state = RunState(status["state"])
        return await self.status(run_id)

    async def status(self, run_id: int) -> RunOut:
        async with self.sessions() as session:
            row = await repository.get_run(session, run_id=run_id)
            out = repository.run_out(row)
        run = self.active.get(run_id)
        if run is not None:
            out = out.model_copy(update={"state": run.state, "t": run.t})
        elif out.state in (RunState.DONE,):
            out = out.model_copy(update={"t": out.duration})
        return out

    async def wait(self, run_id: int) -> None:
        run = self.active.get(run_id)
        if run is not None:
            await run.done.wait()

    async def close(self) -> None:
        """Leaves a running trajectory to the gateway (which stops it if this service's client goes away only
        through abort); stops following it."""
        for run in list(self.active.values()):
            if run.task is not None:
                run.task.cancel()

    # -- the recorder -----------------------------------------------------------------------------------

    async def _start_recording(self, name: str, label: str) -> RecordingStatus:
        if self.bus is None:
            raise StateConflict("recording needs the bus: this planner runs without NATS", field="record")
        body = RecordingStart(name=name[:200], program="planner", notes=label)
        reply: RecordingStatus = await self.bus.request_model(
            topics.RECORDING_START, body, RecordingStatus, RECORDER_TIMEOUT
        )
        if not reply.ok:
            raise StateConflict(f"the recorder refused the data set: {reply.error}", field="dataset_name")
        return reply

    async def _stop_recording(self) -> None:
        assert self.bus is not None
        try:
            reply = await self.bus.request_model(
                topics.RECORDING_STOP, RecordingStop(wait=5.0), RecordingStatus, 5.0 + RECORDER_TIMEOUT
            )
            if not reply.ok:
                log.warning("the recorder refused the stop: %s", reply.error)
        except AramisError as exc:
            log.warning("the recording did not stop cleanly: %s", exc.message)
