"""The foot switch "skill" (thesis 5.7.6): pressed, the armed task's skill is instantiated where the arms stand and
run; pressed again while it runs, it is aborted.

* ``PUT /api/skills/armed`` ``{"task_id", "anchor"?, "yaw_deg"?, "speed"?}`` arms the switch with a task and the
  place to tie at (the instantiation's fields; the tracks always start where the arms stand, as the switch is
  pressed at the patient's side). ``GET`` shows it with what the last press did; ``DELETE`` disarms it.
* The gateway publishes every change of a foot switch (``aramis.gateway.switch.skill.state``); this service
  acts on the press (a change to pressed), in a task of its own so that the bus's callback returns at once.
* While the skill runs, the gateway refuses every other motion command of its arms (a trajectory plays there):
  manual input is blocked until the skill ends or is aborted. Snap mode (3.4.2), which would hand the
  instruments back to the masters, is not built: the haptics service does not exist yet.

Choices: the armed task lives in the service's memory (a restart disarms the switch: a switch that moves robots
should not stay armed across a restart nobody watched). A press while no task is armed does nothing but say so
in the outcome; one while the last press is still being instantiated (that takes seconds) keeps that skill from
starting. The gateway sends each switch's state once when it starts, so a switch held through a restart of the
gateway reads as a press; its arms are then DISABLED (a gateway starts them so), and the planner refuses to run a
skill on arms that are not enabled: nothing moves. Ignoring the first state instead would also ignore the first
press after this service started (the gateway's first state went out before it subscribed).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Request, Response
from pydantic import Field
from sqlalchemy.ext.asyncio import AsyncSession

from services.skill_learning import task_repository
from services.skill_learning.skills import SkillService
from services.skill_learning.skills_api import InstantiateRequest, get_skills, instantiate_and_store, start_run
from shared import topics
from shared.bus import Bus
from shared.errors import AramisError, InvalidInput
from shared.schemas.numbers import JsonId
from shared.schemas.samples import SwitchSample

__all__ = ["ArmRequest", "SkillSwitch", "router"]

log = logging.getLogger(__name__)
SWITCH = "skill"
_ACTIVE = ("checking", "running", "paused")

router = APIRouter(tags=["skills"])


class ArmRequest(InstantiateRequest):
    """The task the switch instantiates and where; ``starts`` is not taken (the arms' own positions are)."""

    task_id: JsonId = Field(description="the task whose skill a press runs")


class SkillSwitch:
    """What a press of the switch does (module docstring)."""

    def __init__(self, skills: SkillService, sessions: Callable[[], Any]) -> None:
        self.skills = skills
        self.sessions = sessions
        self.armed: ArmRequest | None = None
        self.outcome: dict[str, Any] | None = None
        self._pressed = False
        self._abort = False
        self._work: asyncio.Task[None] | None = None

    async def subscribe(self, bus: Bus) -> None:
        await bus.subscribe_model(topics.switch_state(SWITCH), SwitchSample, self.on_switch)

    async def on_switch(self, sample: SwitchSample) -> None:
        # Only a change to pressed acts (the gateway sends every change, and its first state on connecting).
        was, self._pressed = self._pressed, sample.pressed
        if not sample.pressed or was:
            return
        if self._work is not None and not self._work.done():
            # pressed again while the skill is still being instantiated: it must not start
            self._abort = True
            self.outcome = {**(self.outcome or {}), "aborted": time.time(), "reason": "pressed again before it ran"}
            return
        self._abort = False
        self._work = asyncio.create_task(self.press(), name="skill switch")

    async def press(self) -> None:
        """One press: abort the running skill, or instantiate and run the armed one."""
        started = time.time()
        try:
            run = await self._running()
            if run is not None:
                await self.skills.planner.command(int(run["id"]), "abort")  # refused, if unreachable: reported
                self.outcome = {**(self.outcome or {}), "pressed": started, "action": "abort", "state": "stopped"}
                return
            if self.armed is None:
                self.outcome = {"pressed": started, "action": "none", "reason": "no task is armed on the skill switch"}
                return
            self.outcome = {"pressed": started, "action": "instantiate", "task_id": self.armed.task_id}
            request = self.armed.model_copy(update={"starts": None})
            async with self.sessions() as session, session.begin():
                row = await instantiate_and_store(session, self.skills, self.armed.task_id, request)
            self.outcome.update(skill_id=row.id, feasible=row.feasible)
            if self._abort:
                self.outcome.update(action="abort", state="not run", reason="pressed again before it ran")
                return
            async with self.sessions() as session, session.begin():
                row, _ = await start_run(session, self.skills, row, record=False)
            self.outcome.update(action="run", run_id=row.run_id, state="running")
        except AramisError as exc:
            log.warning("skill switch: %s", exc)
            self.outcome = {**(self.outcome or {}), "pressed": started, "state": "refused", "reason": str(exc)}
        except Exception as exc:  # reported, never left as a task's unretrieved exception
            log.exception("skill switch: the press failed")
            self.outcome = {**(self.outcome or {}), "pressed": started, "state": "error", "reason": repr(exc)}

    async def _running(self) -> dict[str, Any] | None:
        """The last press's run while it runs. A run whose state the planner cannot tell counts as running: a
        press meant to abort it must not start another skill."""
        run_id = (self.outcome or {}).get("run_id")
        if run_id is None:
            return None
        try:
            run: dict[str, Any] = await self.skills.planner.run(int(run_id))
        except AramisError as exc:
            return {"id": run_id, "state": "unknown", "reason": str(exc)}
        return run if run.get("state") in _ACTIVE else None

    async def status(self) -> dict[str, Any]:
        outcome = dict(self.outcome) if self.outcome is not None else None
        if outcome is not None and outcome.get("run_id") is not None:
            try:
                run = await self.skills.planner.run(int(outcome["run_id"]))
                outcome["state"], outcome["run"] = run.get("state"), run
            except AramisError as exc:
                outcome["run"] = {"id": outcome["run_id"], "state": "unknown", "reason": str(exc)}
        return {"armed": None if self.armed is None else self.armed.model_dump(), "last": outcome}

    async def close(self) -> None:
        if self._work is not None and not self._work.done():
            self._work.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._work


def get_switch(request: Request) -> SkillSwitch:
    get_skills(request)  # 409 without the planner
    switch: SkillSwitch = request.app.state.skill_switch
    return switch


SwitchDep = Annotated[SkillSwitch, Depends(get_switch)]


@router.get("/api/skills/armed", summary="The task the skill foot switch runs, and what its last press did")
async def armed(switch: SwitchDep) -> dict[str, Any]:
    return await switch.status()


@router.put("/api/skills/armed", summary="Arm the skill foot switch with a task and a place")
async def arm(request: Request, switch: SwitchDep, body: ArmRequest) -> dict[str, Any]:
    if body.starts is not None:
        raise InvalidInput("the skill switch starts where the arms stand: starts is not taken", field="starts")
    sessions = request.app.state.sessions
    async with sessions() as session:
        assert isinstance(session, AsyncSession)
        await task_repository.get_task(session, task_id=body.task_id)  # 404 for an unknown task
    switch.skills.place(body.anchor, body.yaw_deg, body.learned_anchor)  # 422 for a place off the tissue
    switch.armed = body
    return await switch.status()


@router.delete("/api/skills/armed", status_code=204, summary="Disarm the skill foot switch")
async def disarm(switch: SwitchDep) -> Response:
    switch.armed = None
    return Response(status_code=204)
