"""REST and websocket API of the robot gateway (CRTK commands and states, thesis 3.4.1).

Routes are thin: they validate the body, call the arm's command and map the
error tree through :mod:`services.http` (404 unknown arm, 409 not allowed in
the current state, 422 a setpoint that fails a check, with the rejection's
``code``, ``message``, ``field`` and ``joint``; 503 a controller that does not
answer). Every command answers with the arm's state after it.

Cartesian commands (``servo_cp``, ``move_cp``) take the pose of the virtual
instrument point V in frame ``"0"`` (:mod:`services.robot_gateway.commands`);
``jaw`` sets the jaw target; ``POST /api/forces/tare`` resets force offsets
(409 with the force while something touches the instrument). Their routes
are declared before the generic ``/arms/{arm}/{command}`` route, which would
otherwise answer them.

``/trajectories`` plays a planned multi-arm trajectory (the key-frame planner's samples at the control
period, :mod:`services.robot_gateway.trajectory`): the body is validated here (its shape against the
cell: known arms, the same number of samples, finite numbers of the right lengths, instrument samples only
for an arm that carries one), every check before anything moves runs in the control process.
``GET .../record`` answers its arrays as JSON without a response model (a 10 s run of four arms is ~15 000
rows: validating them costs the API process a second for nothing).

``/ws/state`` pushes the whole gateway state at ``robot_gateway_ws_rate``
messages per second: enough for a browser, far below the control rate. The
full-rate stream is on NATS. A client disconnecting only ends its push loop;
it commands nothing, so it can never leave an arm moving.
"""

from __future__ import annotations

import asyncio
from enum import StrEnum
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Depends, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from services.robot_gateway.client import ControlClient
from services.robot_gateway.commands import CartesianCommand, JawCommand, TareCommand
from services.robot_gateway.online import OnlineControl, OnlinePublic, OnlineStart, OnlineStop
from services.robot_gateway.status import ArmStatus, GatewayStatus, SwitchesStatus, TrajectoryStatus
from shared.errors import InvalidInput, NotFound
from shared.schemas.numbers import JsonFiniteFloat, JsonFloat

router = APIRouter(prefix="/api", tags=["robot gateway"])
ws_router = APIRouter()


def get_control(request: Request) -> ControlClient:
    control: ControlClient = request.app.state.control
    return control


def online_control(request: Request) -> OnlineControl:
    online: OnlineControl = request.app.state.online
    return online


ControlDep = Annotated[ControlClient, Depends(get_control)]
OnlineDep = Annotated[OnlineControl, Depends(online_control)]


class JointCommand(BaseModel):
    """A joint-space setpoint or target."""

    model_config = ConfigDict(extra="forbid")

    # Not finite-checked here: the arm's own check names the joint (code not_finite).
    # At most 16: no arm has more joints, and a longer list is refused here, in the API process, instead of
    # being handed to the control process to find out.
    position: list[JsonFloat] = Field(
        min_length=1, max_length=16, description="joint positions, rad (m for a prismatic joint)"
    )


class CollisionSetting(BaseModel):
    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(description="check every new setpoint against the whole-cell collision model")


class TareResult(BaseModel):
    arm: str
    tare: list[float] = Field(description="the new offset in the gauge frame, N")


class TareList(BaseModel):
    data: list[TareResult]
    count: int


class ArmList(BaseModel):
    data: list[ArmStatus]
    count: int


class Command(StrEnum):
    enable = "enable"
    disable = "disable"
    pause = "pause"
    resume = "resume"
    home = "home"
    reset = "reset"
    hold = "hold"


class ControlPublic(BaseModel):
    """The control process of the gateway, as the API process supervises it."""

    running: bool
    pid: int | None = Field(description="its process id while it runs")
    started: float | None = Field(description="Unix time it became ready")
    failure: str | None = Field(description="how it ended, while it does not run")
    restarts: int = Field(description="times it was started again after it died")
    dropped: dict[str, int] = Field(
        default_factory=dict,
        description="outbox: samples lost while nobody took them; samples, status: messages not sent while "
        "this process did not keep up",
    )


class TimingPublic(BaseModel):
    ticks: int = Field(description="ticks in the window")
    late_ticks: int = Field(description="ticks more than a period late, since the start")
    lateness_p50: float = Field(description="s")
    lateness_p99: float = Field(description="s")
    lateness_max: float = Field(description="s")
    setpoint_latency_p50: float | None = Field(description="accepted servo_jp to the first write tracking it, s")
    setpoint_latency_p99: float | None
    setpoint_latency_max: float | None
    setpoints: int = Field(description="accepted servo_jp targets in the window")


class TrajectoryArm(BaseModel):
    """One arm's part of a trajectory: a sample per control period."""

    model_config = ConfigDict(extra="forbid")

    q: list[list[JsonFiniteFloat]] = Field(
        min_length=2, description="N samples of the robot joints, rad; the first is where the arm stands"
    )
    instrument: list[list[JsonFiniteFloat]] | None = Field(
        default=None,
        description="N samples of the instrument joints (roll, wrist, yaw, jaw), rad; null: the instrument holds",
    )


class TrajectoryBody(BaseModel):
    """A planned trajectory of one or more arms on a common clock (sample k at k * period)."""

    model_config = ConfigDict(extra="forbid")

    label: str = Field(default="", max_length=200, description="free text, shown in the status")
    period: JsonFiniteFloat = Field(description="time between two samples: the gateway's control period, s")
    arms: dict[str, TrajectoryArm] = Field(min_length=1, description="arm name -> its samples")


class TrajectoryList(BaseModel):
    data: list[TrajectoryStatus] = Field(description="newest first")
    count: int


def _shaped(control: ControlClient, body: TrajectoryBody) -> dict[str, tuple[Any, Any]]:
    """The body's arrays after the checks of its shape against the cell (422 / 404 naming the field)."""
    if abs(body.period - control.settings.robot_gateway_period) > 1e-12:
        raise InvalidInput(
            f"period = {body.period!r} s is not the gateway's control period "
            f"{control.settings.robot_gateway_period!r} s",
            field="period",
        )
    cell = {arm.name: arm for arm in control.cell.arms}
    samples: int | None = None
    out: dict[str, tuple[Any, Any]] = {}
    for name, part in body.arms.items():
        arm = cell.get(name)
        if arm is None:
            raise NotFound(f"no arm {name!r} (arms: {', '.join(cell)})", field=f"arms.{name}")
        n = len(arm.robot.joint_limits)
        if samples is None:
            samples = len(part.q)
        elif len(part.q) != samples:
            raise InvalidInput(
                f"{name}: {len(part.q)} samples, where the other arms have {samples}", field=f"arms.{name}.q"
            )
        for k, row in enumerate(part.q):
            if len(row) != n:
                raise InvalidInput(f"{name}: sample {k} has {len(row)} joints, not {n}", field=f"arms.{name}.q.{k}")
        inst = None
        if part.instrument is not None:
            if arm.instrument is None or arm.port is None:
                raise InvalidInput(f"{name} carries no instrument", field=f"arms.{name}.instrument")
            if len(part.instrument) != samples:
                raise InvalidInput(
                    f"{name}: {len(part.instrument)} instrument samples, not {samples}",
                    field=f"arms.{name}.instrument",
                )
            for k, row in enumerate(part.instrument):
                if len(row) != 4:
                    raise InvalidInput(
                        f"{name}: instrument sample {k} has {len(row)} joints, not 4",
                        field=f"arms.{name}.instrument.{k}",
                    )
            inst = np.array(part.instrument, dtype=np.float64)
        out[name] = (np.array(part.q, dtype=np.float64), inst)
    return out


@router.get("/arms", response_model=ArmList, summary="State of every arm")
async def list_arms(control: ControlDep) -> ArmList:
    data = control.arms()
    return ArmList(data=data, count=len(data))


@router.get("/arms/{arm}", response_model=ArmStatus, summary="State of one arm")
async def get_arm(arm: str, control: ControlDep) -> ArmStatus:
    return control.arm(arm)


@router.post(
    "/arms/{arm}/servo_jp",
    response_model=ArmStatus,
    summary="Newest setpoint of a joint stream (CRTK servo_jp)",
    description="The target of a tracking filter (velocity and acceleration limited); it must lie within "
    "v_max * stream timeout of the current setpoint on every joint (else it is a jump: use move_jp). A stream "
    "older than the stream timeout stops under control. 409 unless ENABLED and homed, 422 when a check fails.",
)
async def servo_jp(arm: str, body: JointCommand, control: ControlDep) -> ArmStatus:
    return await control.arm_command(arm, "servo_jp", body.position)


@router.post(
    "/arms/{arm}/move_jp",
    response_model=ArmStatus,
    summary="Move to a joint target (CRTK move_jp)",
    description="A synchronized move from rest; the target and the path are collision checked first. "
    "409 unless ENABLED, homed and at rest, 422 when a check fails.",
)
async def move_jp(arm: str, body: JointCommand, control: ControlDep) -> ArmStatus:
    return await control.arm_command(arm, "move_jp", body.position)


@router.post(
    "/arms/{arm}/servo_cp",
    response_model=ArmStatus,
    summary="Newest instrument pose of a Cartesian stream (CRTK servo_cp)",
    description="Trocar and IK nearest the current setpoint, then the servo_jp way. 409 unless ENABLED and "
    "homed or without an instrument, 422 naming the field (pose, pose.frame, jaw, position) otherwise.",
)
async def servo_cp(arm: str, body: CartesianCommand, control: ControlDep) -> ArmStatus:
    return await control.arm_command(arm, "servo_cp", body.matrix(), jaw=body.jaw)


@router.post(
    "/arms/{arm}/move_cp",
    response_model=ArmStatus,
    summary="Move the instrument to a pose (CRTK move_cp)",
    description="Trocar and IK nearest the current setpoint, then the move_jp way.",
)
async def move_cp(arm: str, body: CartesianCommand, control: ControlDep) -> ArmStatus:
    return await control.arm_command(arm, "move_cp", body.matrix(), jaw=body.jaw)


@router.post(
    "/arms/{arm}/jaw",
    response_model=ArmStatus,
    summary="Jaw opening: an angle (rad) or open / closed",
    description="Body {'angle': rad} or {'open': true|false} (to the upper / lower jaw limit).",
)
async def jaw(arm: str, body: JawCommand, control: ControlDep) -> ArmStatus:
    return await control.arm_command(arm, "jaw", angle=body.angle, open=body.open)


@router.post(
    "/forces/tare",
    response_model=TareList,
    summary="Reset the force offset of one arm, or of every arm with a force sensor",
    description="The mean of the last 50 ms of gauge readings; 409 with the force while it exceeds "
    "robot_gateway_tare_max_force (something touches the instrument).",
)
async def tare(body: TareCommand, control: ControlDep) -> dict[str, Any]:
    if body.arm is not None:
        control.arm(body.arm)  # 404 naming the arm
    data = await control.call("", "tare", body.arm)
    return {"data": data, "count": len(data)}


@router.post(
    "/arms/{arm}/{command}",
    response_model=ArmStatus,
    summary="CRTK state command: enable, disable, pause, resume, home, reset, hold",
)
async def state_command(arm: str, command: Command, control: ControlDep) -> ArmStatus:
    return await control.arm_command(arm, command.value)


@router.post("/stop", response_model=ArmList, summary="Controlled stop of every arm")
async def stop_all(control: ControlDep) -> ArmList:
    status: GatewayStatus = await control.call("", "stop_all", "stop requested through the API")
    control.keep(status)
    return ArmList(data=status.arms, count=len(status.arms))


@router.post(
    "/trajectories",
    response_model=TrajectoryStatus,
    status_code=201,
    summary="Play a planned multi-arm trajectory at the control period",
    description="Every sample is checked first (state, the first sample where the arm stands, the setpoint "
    "guard from rest to rest, the instrument, the port, the whole-cell collision check at every sample): 409 "
    "for an arm's state, 422 naming the arm, the sample index, its time and the check; nothing moves then. "
    "Then every arm starts at once.",
)
async def start_trajectory(body: TrajectoryBody, control: ControlDep) -> TrajectoryStatus:
    arms = _shaped(control, body)
    status: TrajectoryStatus = await control.call("", "trajectory_start", body.label, body.period, arms)
    return status


@router.get("/trajectories", response_model=TrajectoryList, summary="The newest trajectories, newest first")
async def list_trajectories(control: ControlDep) -> TrajectoryList:
    data: list[TrajectoryStatus] = await control.call("", "trajectory_list")
    return TrajectoryList(data=data, count=len(data))


@router.get("/trajectories/{tid}", response_model=TrajectoryStatus, summary="One trajectory's state")
async def get_trajectory(tid: str, control: ControlDep) -> TrajectoryStatus:
    status: TrajectoryStatus = await control.call("", "trajectory_get", tid)
    return status


@router.get(
    "/trajectories/{tid}/record",
    summary="What a trajectory played so far: per arm and tick the trajectory time, the setpoint, the measured "
    "joints and the instrument joint setpoints",
)
async def trajectory_record(tid: str, control: ControlDep) -> JSONResponse:
    record: dict[str, Any] = await control.call("", "trajectory_record", tid)
    arms = {
        name: {key: None if value is None else value.tolist() for key, value in arm.items()}
        for name, arm in record["arms"].items()
    }
    return JSONResponse({"id": record["id"], "period": record["period"], "arms": arms})


class TrajectoryCommand(StrEnum):
    pause = "pause"
    resume = "resume"
    abort = "abort"


@router.post(
    "/trajectories/{tid}/{command}",
    response_model=TrajectoryStatus,
    summary="pause (brake along the path), resume (ramp back up along it), abort (brake along it, stopped)",
)
async def trajectory_command(tid: str, command: TrajectoryCommand, control: ControlDep) -> TrajectoryStatus:
    status: TrajectoryStatus = await control.call("", f"trajectory_{command.value}", tid)
    return status


@router.get("/online", response_model=OnlinePublic, summary="Whether online control runs, and its recording")
async def get_online(online: OnlineDep) -> dict[str, Any]:
    return online.public()


@router.post(
    "/online/start",
    response_model=OnlinePublic,
    summary="Start online control: enable and home the program's arms; with write_data, record a data set",
    description="Answers once every arm of the program stands homed; 503 naming each arm that failed "
    "(details.arms) when one did not get there, with every arm of the program stopped and no recording.",
)
async def start_online(body: OnlineStart, online: OnlineDep) -> dict[str, Any]:
    return await online.start(body)


@router.post("/online/stop", response_model=OnlinePublic, summary="Stop online control and its recording")
async def stop_online(online: OnlineDep, body: OnlineStop | None = None) -> dict[str, Any]:
    return await online.stop(body or OnlineStop())


@router.get("/switches", response_model=SwitchesStatus, summary="Foot switch states")
async def switches(control: ControlDep) -> SwitchesStatus:
    return control.state().switches


@router.get("/collision", response_model=CollisionSetting, summary="Whether setpoints are collision checked")
async def get_collision(control: ControlDep) -> dict[str, Any]:
    return {"enabled": control.state().collision}


@router.put("/collision", response_model=CollisionSetting, summary="Switch the collision check on or off")
async def put_collision(body: CollisionSetting, control: ControlDep) -> dict[str, Any]:
    status: GatewayStatus = await control.call("", "set_collision", body.enabled)
    control.keep(status)
    return {"enabled": status.collision}


@router.get("/control", response_model=ControlPublic, summary="The control process: running, or how it ended")
async def get_control_process(control: ControlDep) -> dict[str, Any]:
    return control.public()


@router.post(
    "/control/restart",
    response_model=ControlPublic,
    summary="Start the control process again after it died (409 while it runs); its arms come up DISABLED",
)
async def restart_control_process(control: ControlDep) -> dict[str, Any]:
    await control.restart()
    return control.public()


@router.get(
    "/timing",
    response_model=dict[str, TimingPublic],
    summary="Per arm and for all arms ('all'): how late the control ticks started and how long an accepted "
    "servo_jp waited for its write",
    description="Since the last DELETE /api/timing, within the newest ~98 s of ticks. For diagnosis and "
    "benchmarks; the control loop keeps the rings.",
)
async def timing(control: ControlDep) -> dict[str, Any]:
    data: dict[str, Any] = await control.call("", "timing")
    return data


@router.delete("/timing", status_code=204, summary="Start the window of GET /api/timing now")
async def reset_timing(control: ControlDep) -> None:
    await control.call("", "reset_timing")


@ws_router.websocket("/ws/state")
async def state_stream(websocket: WebSocket) -> None:
    """The gateway state (as ``GET /api/arms`` plus switches) at ``robot_gateway_ws_rate`` per second."""
    control: ControlClient = websocket.app.state.control
    online: OnlineControl = websocket.app.state.online
    interval = 1.0 / control.settings.robot_gateway_ws_rate
    await websocket.accept()
    try:
        while True:
            state = {} if control.snapshot is None else control.snapshot.model_dump(mode="json")
            await websocket.send_json({**state, "online": online.public(), "control": control.public()})
            await asyncio.sleep(interval)
    except (WebSocketDisconnect, OSError):
        # uvicorn raises ClientDisconnected (an OSError) when sending to a client that left.
        return
