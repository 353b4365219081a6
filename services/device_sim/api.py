"""Control API of the simulated cell: the foot switches, fault injection and what each device saw.

Tests and the UI use it to do what a person does at a real cell: step on a
foot switch, pull a cable (``silent``, ``deaf``), make the network lossy,
restart a controller, put the CAN bus off, hit a controller's emergency stop,
raise its joint-range alarm, and read each device's log of what it received
and rejected.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request
from pydantic import BaseModel, ConfigDict, Field

from services.device_sim.base import Level
from services.device_sim.host import SimulatedCell
from services.device_sim.melfa import MelfaController
from shared.errors import InvalidInput, NotFound, StateConflict
from shared.schemas.numbers import JsonFloat, JsonInt32, JsonInt64
from shared.wire.can_frames import SWITCH_NAMES

router = APIRouter(prefix="/api")


def get_cell(request: Request) -> SimulatedCell:
    cell: SimulatedCell = request.app.state.cell
    return cell


CellDep = Annotated[SimulatedCell, Depends(get_cell)]


class FaultPatch(BaseModel):
    """Fault switches to change; unset fields stay as they are."""

    model_config = ConfigDict(extra="forbid")

    drop_next: JsonInt64 | None = Field(default=None, ge=0, le=1_000_000, description="replies to swallow next")
    drop_rate: JsonFloat | None = Field(default=None, ge=0.0, le=1.0, description="probability of losing a reply")
    delay: JsonFloat | None = Field(default=None, ge=0.0, le=5.0, description="s every reply is held back")
    silent: bool | None = Field(default=None, description="answer nothing")
    deaf: bool | None = Field(default=None, description="hear nothing (the device's watchdog then trips)")
    # 32 bits are seeds enough, and a nullable field's bounds reach the OpenAPI document as floats,
    # which cannot hold 2**63 - 1 (it would read 2**63).
    seed: JsonInt32 | None = Field(default=None, description="seed of the drop_rate draws, for a reproducible loss")


class SwitchSet(BaseModel):
    model_config = ConfigDict(extra="forbid")
    pressed: bool


class EstopSet(BaseModel):
    model_config = ConfigDict(extra="forbid")
    active: bool


class JointAlarm(BaseModel):
    model_config = ConfigDict(extra="forbid")
    joint: JsonInt32 = Field(ge=1, le=6, description="the joint whose range alarm the controller latches")


@router.get("/status")
async def status(cell: CellDep) -> dict[str, Any]:
    return cell.status()


@router.get("/cell")
async def cell_config(cell: CellDep) -> dict[str, Any]:
    """The cell configuration with the ports the simulators bound (differs from the file when ephemeral)."""
    return cell.cell.model_dump(mode="json")


@router.get("/devices")
async def devices(cell: CellDep) -> dict[str, Any]:
    # the name the routes take last: a device's own status names it as its peers know it ("arm1")
    data = [{**dev.status(), "name": name} for name, dev in cell.devices().items()]
    return {"data": data, "count": len(data)}


@router.get("/devices/{name}/events")
async def events(
    name: str, cell: CellDep, level: Annotated[Level | None, Query(description="only this level")] = None
) -> dict[str, Any]:
    dev = cell.device(name)
    data = [e.to_dict() for e in dev.log.events(level)]
    return {"data": data, "count": len(data), "counts": dict(dev.log.counts)}


@router.patch("/devices/{name}/faults")
async def set_faults(name: str, patch: FaultPatch, cell: CellDep) -> dict[str, Any]:
    dev = cell.device(name)
    dev.faults.update(**patch.model_dump(exclude_none=True))
    return dev.faults.to_dict()


@router.delete("/devices/{name}/faults")
async def clear_faults(name: str, cell: CellDep) -> dict[str, Any]:
    dev = cell.device(name)
    dev.faults.update(drop_next=0, drop_rate=0.0, delay=0.0, silent=False, deaf=False)
    return dev.faults.to_dict()


@router.post("/devices/{name}/restart")
async def restart(name: str, cell: CellDep) -> dict[str, Any]:
    dev = cell.device(name)
    fn = getattr(dev, "restart", None)
    if fn is None:
        raise StateConflict(f"device {name!r} cannot be restarted", field="name")
    await fn()
    return dev.status()


@router.post("/devices/{name}/bus_off")
async def bus_off(name: str, cell: CellDep) -> dict[str, Any]:
    dev = cell.device(name)
    node = getattr(dev, "node", None)
    if node is None or not hasattr(node, "bus_off"):
        raise StateConflict(f"device {name!r} is not on the CAN bus", field="name")
    node.bus_off()
    return dev.status()


@router.post("/devices/{name}/recover")
async def recover(name: str, cell: CellDep) -> dict[str, Any]:
    dev = cell.device(name)
    node = getattr(dev, "node", None)
    if node is None or not hasattr(node, "recover"):
        raise StateConflict(f"device {name!r} is not on the CAN bus", field="name")
    node.recover()
    return dev.status()


@router.put("/controllers/{arm}/estop")
async def controller_estop(arm: str, body: EstopSet, cell: CellDep) -> dict[str, Any]:
    ctl = cell.controllers.get(arm)
    if ctl is None:
        raise NotFound(f"no simulated controller for arm {arm!r}", field="arm")
    if not hasattr(ctl, "emergency_stop"):
        raise StateConflict(f"the controller of {arm!r} has no emergency-stop input", field="arm")
    ctl.emergency_stop(body.active)
    return ctl.status()


@router.post("/controllers/{arm}/joint_limit_alarm")
async def joint_limit_alarm(arm: str, body: JointAlarm, cell: CellDep) -> dict[str, Any]:
    """The controller's own joint-range alarm, as if the joint had left its software limits."""
    ctl = cell.controllers.get(arm)
    if ctl is None:
        raise NotFound(f"no simulated controller for arm {arm!r}", field="arm")
    if not isinstance(ctl, MelfaController):
        raise StateConflict(f"the controller of {arm!r} has no joint-range alarm to inject", field="arm")
    ctl.joint_limit_alarm(body.joint)
    return ctl.status()


@router.get("/switches")
async def switches(cell: CellDep) -> dict[str, bool]:
    if cell.switches is None:
        raise NotFound("this cell has no foot switches", field="switch")
    return cell.switches.states()


@router.put("/switches/{switch}")
async def set_switch(switch: str, body: SwitchSet, cell: CellDep) -> dict[str, bool]:
    if cell.switches is None:
        raise NotFound("this cell has no foot switches", field="switch")
    if switch not in SWITCH_NAMES:
        raise InvalidInput(f"unknown foot switch {switch!r}; known: {', '.join(SWITCH_NAMES)}", field="switch")
    cell.switches.set(switch, body.pressed)
    return cell.switches.states()


@router.get("/world")
async def world(cell: CellDep) -> dict[str, Any]:
    return cell.world.state()
