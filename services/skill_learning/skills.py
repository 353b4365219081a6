"""Skills: a task's knowledge instantiated at a place, checked by the planner and executed (thesis 5.7.4-5.7.6).

The instantiation itself is :mod:`services.skill_learning.core.instantiation`; this module gives it what it needs
and takes its key-frames on:

* the task and its knowledge base come from this service's store;
* the 2-D primitives from the fluid workers, over the bus (their queue group, :mod:`shared.fluid_client`), one
  request per 2-D tasklet;
* where the arms stand, and each tip's orientation, from the planner (``GET /api/arms/{arm}/posture``);
* the checks from the planner (``POST /api/plan``: every sample through the trocar and robot inverse kinematics,
  the joint and instrument limits, the port and the whole-cell collision check), whose violations are named here
  by the tasklet that runs at their time;
* the execution from the planner's executor: the skill stored as a key-frame trajectory, then run (pause, resume
  and abort are the run's).

Choices:

* **Arms.** A track's arm is the arm at the port of the track's name (``right`` is the arm at port ``right``,
  arm1 in the ARAMIS cell), as the demonstration store maps them, unless the request names it.
* **Orientation.** The knowledge base holds tip positions only (the demonstrations' tracks carry no orientation,
  5.7.3), so each key-frame's orientation follows the shaft: the orientation the tip has at instantiation, turned
  by the smallest rotation that takes the shaft's direction there (port to tip) to the shaft's direction at the
  key-frame. The instrument's wrist keeps its bend and roll, and the robot's wrist turns only as much as the shaft
  pivots. Holding one orientation for the whole skill instead made the robot's wrist joints (j4, j5) turn fast
  wherever the shaft pivoted near their singular posture, beyond their acceleration limits.
* **Jaw.** A closed gripper is the instrument's lower jaw limit, an open one :data:`JAW_OPEN` (or the upper limit,
  if smaller). The first key-frame has the arm's current jaw and, when the skill starts from the cell's state, its
  current tip position, so that the plan starts exactly where the arm stands (the planner's pinned start).
* **The initial condition** (5.6: the right gripper holds the needle, the assistant the thread's end, the left
  gripper is open) is compared with the arms' jaws; a difference is a warning, and the jaw changes during the
  track's first motion.
* **The place's anchor** must lie on the tissue plane (within :data:`ANCHOR_TOLERANCE`): it is where the thread
  leaves the tissue.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from services.http_client import ServiceClient
from services.skill_learning.core.instantiation import Place, SkillInstance, instantiate
from services.skill_learning.core.tasks import GripperState, Task
from shared.bus import Bus
from shared.cell import CellConfig, arm_kinematics
from shared.errors import InvalidInput
from shared.fluid_client import request_generalize
from shared.kinematics.transforms import (
    FloatArray,
    matrix_from_axis_angle,
    matrix_from_quaternion,
    quaternion_from_matrix,
)

__all__ = ["ANCHOR_TOLERANCE", "JAW_OPEN", "PlannerClient", "SkillService"]

#: The planner's limits of a trajectory (services/planner/schemas.py): the longest, and key-frames per arm.
MAX_DURATION = 60.0
MAX_KEYFRAMES = 200

#: rad, the jaw of an open gripper (at most the instrument's upper limit).
JAW_OPEN = 0.6
#: m, how far the place's anchor may lie off the tissue plane.
ANCHOR_TOLERANCE = 1e-3


class PlannerClient(ServiceClient):
    """The planner: postures, plans, stored trajectories and their runs."""

    def __init__(self, base_url: str, *, timeout: float = 60.0) -> None:
        super().__init__("planner", base_url, timeout=timeout)

    async def posture(self, arm: str) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("GET", f"/arms/{arm}/posture", space="pose")
        return result

    async def plan(self, definition: dict[str, Any]) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("POST", "/plan", definition)
        return result

    async def trajectory_named(self, name: str) -> dict[str, Any] | None:
        """The stored trajectory called ``name``, page by page, or None."""
        offset = 0
        while True:
            page: dict[str, Any] = await self.request("GET", "/trajectories", offset=offset, limit=1000)
            for t in page["data"]:
                if t["name"] == name:
                    return dict(t)
            offset += len(page["data"])
            if not page["data"] or offset >= int(page["total"]):
                return None

    async def delete_trajectory(self, trajectory_id: int) -> None:
        await self.request("DELETE", f"/trajectories/{trajectory_id}")

    async def store(self, body: dict[str, Any]) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("POST", "/trajectories", body)
        return result

    async def approach(self, trajectory_id: int) -> list[dict[str, Any]]:
        result: list[dict[str, Any]] = await self.request("POST", f"/trajectories/{trajectory_id}/approach")
        return result

    async def execute(self, trajectory_id: int, record: bool) -> dict[str, Any]:
        path = f"/trajectories/{trajectory_id}/execute"
        result: dict[str, Any] = await self.request("POST", path, {"record": record})
        return result

    async def run(self, run_id: int) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("GET", f"/runs/{run_id}")
        return result

    async def command(self, run_id: int, command: str) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("POST", f"/runs/{run_id}/{command}")
        return result


def _arms(task: Task, cell: CellConfig, requested: Mapping[str, str] | None) -> dict[str, str]:
    requested = dict(requested or {})
    names = {a.name for a in cell.arms}
    for manip, arm in requested.items():
        if manip not in {t.manipulator for t in task.tracks}:
            raise InvalidInput(f"arms: {manip!r} is no track of the task", field=f"arms.{manip}")
        if arm not in names:
            raise InvalidInput(f"arms.{manip}: the cell has no arm {arm!r}", field=f"arms.{manip}")
    out: dict[str, str] = {}
    for track in task.tracks:
        if not track.tasklets:
            continue
        arm_name = requested.get(track.manipulator)
        if arm_name is None:
            at_port = [a.name for a in cell.arms if a.port == track.manipulator and a.instrument is not None]
            if not at_port:
                raise InvalidInput(
                    f"No arm of the cell stands at a port named {track.manipulator!r}; name it in arms",
                    field=f"arms.{track.manipulator}",
                )
            arm_name = at_port[0]
        out[track.manipulator] = arm_name
    if len(set(out.values())) != len(out):
        raise InvalidInput("arms: two tracks on one arm", field="arms")
    return out


class SkillService:
    """Instantiates skills (module docstring) with the bus's fluid workers and the planner."""

    def __init__(self, bus: Bus, planner: PlannerClient, cell: CellConfig, *, fluid_timeout: float = 60.0) -> None:
        self.bus = bus
        self.planner = planner
        self.cell = cell
        self.fluid_timeout = fluid_timeout

    def place(self, anchor: Any | None, yaw_deg: float, learned_anchor: Any | None) -> Place:
        world = self.cell.world
        if world.tissue is None:
            raise InvalidInput("The cell has no tissue to tie a knot on", field="anchor")
        default = world.thread.anchor if world.thread is not None else world.tissue.point
        place = Place.make(
            anchor if anchor is not None else default,
            learned_anchor if learned_anchor is not None else default,
            world.tissue.normal,
            math.radians(yaw_deg),
        )
        off = float((place.anchor - np.asarray(world.tissue.point)) @ place.normal)
        if abs(off) > ANCHOR_TOLERANCE:
            raise InvalidInput(
                f"anchor lies {off * 1e3:.1f} mm off the tissue plane; the thread leaves the tissue there",
                field="anchor",
            )
        return place

    def _jaws(self, arm: str) -> tuple[float, float]:
        inst = self.cell.arm(arm).instrument
        if inst is None:
            raise InvalidInput(f"{arm} carries no instrument", field=f"arms.{arm}")
        lo, hi = float(inst.jaw_limits[0]), float(inst.jaw_limits[1])
        return lo, min(hi, JAW_OPEN)

    async def _generalize_in_thread(
        self, task: Task, kb: Mapping[str, Any], place: Place, starts: Mapping[str, Any] | None, speed: float
    ) -> SkillInstance:
        loop = asyncio.get_running_loop()

        def generalize(t: FloatArray, xy: FloatArray, start: FloatArray) -> tuple[FloatArray, FloatArray]:
            # a dict: request_generalize validates it and refuses a bad one as InvalidInput naming the field
            req = {"t": t.tolist(), "xy": np.asarray(xy).tolist(), "start": [float(start[0]), float(start[1])]}
            fut = asyncio.run_coroutine_threadsafe(request_generalize(self.bus, req, timeout=self.fluid_timeout), loop)
            res = fut.result(timeout=self.fluid_timeout + 5.0)
            return np.asarray(res.t, dtype=np.float64), np.asarray(res.xy, dtype=np.float64)

        return await asyncio.to_thread(instantiate, task, kb, place, generalize, starts=starts, speed=speed)

    async def instantiate(
        self,
        task: Task,
        kb: Mapping[str, Any],
        *,
        place: Place,
        starts: Mapping[str, Any] | None,
        arms: Mapping[str, str] | None,
        speed: float = 1.0,
    ) -> dict[str, Any]:
        """The skill's body (what GET /api/skills/{id} answers without id and run): schedule, key-frames, verdict."""
        t0 = time.perf_counter()
        arm_of = _arms(task, self.cell, arms)
        postures = {m: await self.planner.posture(a) for m, a in arm_of.items()}
        from_state = starts is None
        if from_state:
            starts = {m: p["pose"]["position"] for m, p in postures.items()}
        warnings = self._condition_warnings(task, arm_of, postures)
        instance = await self._generalize_in_thread(task, kb, place, starts, speed)
        _within_planner_limits(instance)
        t1 = time.perf_counter()
        definition = self._definition(instance, arm_of, postures, from_state=from_state)
        plan = await self.planner.plan(definition)
        t2 = time.perf_counter()
        track_of = {a: m for m, a in arm_of.items()}
        violations = [
            {
                "tasklet": instance.tasklet_at(track_of[v["arm"]], float(v["time"])),
                "track": track_of[v["arm"]],
                "arm": v["arm"],
                "time": v["time"],
                "check": v["check"],
                "message": v["message"],
                "needed_duration": v.get("needed_duration"),
            }
            for v in plan["violations"]
        ]
        return {
            "task_id": None,
            "place": {
                "anchor": place.anchor.tolist(),
                "learned_anchor": place.learned_anchor.tolist(),
                "normal": place.normal.tolist(),
                "yaw_deg": math.degrees(place.yaw),
            },
            "arms": arm_of,
            "from_state": from_state,
            "speed": speed,
            "feasible": bool(plan["feasible"]),
            "duration": instance.duration,
            "tasklets": _tasklets(instance),
            "violations": violations,
            "warnings": warnings,
            "definition": definition,
            "preview_times": plan["preview_times"],
            "preview": plan["preview"],
            "timing": {"instantiate_s": t1 - t0, "check_s": t2 - t1},
        }

    def _condition_warnings(
        self, task: Task, arm_of: Mapping[str, str], postures: Mapping[str, Mapping[str, Any]]
    ) -> list[str]:
        out = []
        for manip, arm in arm_of.items():
            cond = task.initial_condition.get(manip)
            jaw = postures[manip].get("jaw")
            if cond is None or jaw is None:
                continue
            closed, opened = self._jaws(arm)
            is_closed = abs(float(jaw) - closed) < abs(float(jaw) - opened)
            if is_closed != (cond.gripper is GripperState.CLOSED):
                out.append(
                    f"{arm}'s jaw is {float(jaw):.2f} rad; the task starts with {manip}'s gripper "
                    f"{cond.gripper.value}: it changes during the first motion"
                )
        return out

    def _definition(
        self,
        instance: SkillInstance,
        arm_of: Mapping[str, str],
        postures: Mapping[str, Mapping[str, Any]],
        *,
        from_state: bool,
    ) -> dict[str, Any]:
        tracks = []
        for manip, frames in instance.keyframes().items():
            arm = arm_of[manip]
            posture = postures[manip]
            port = arm_kinematics(self.cell, arm).port
            R0 = matrix_from_quaternion(posture["pose"]["orientation"])
            s0 = _unit(np.asarray(posture["pose"]["position"]) - port)
            closed, opened = self._jaws(arm)
            out = []
            for i, k in enumerate(frames):
                jaw = closed if k.gripper is GripperState.CLOSED else opened
                position = list(k.position)
                if i == 0:
                    jaw = float(posture["jaw"]) if posture.get("jaw") is not None else jaw
                    if from_state:
                        position = list(posture["pose"]["position"])
                turn = _turn(s0, _unit(np.asarray(position) - port))
                orientation = quaternion_from_matrix(turn @ R0).tolist()
                out.append(
                    {
                        "time": k.time,
                        "pose": {"frame": "0", "position": position, "orientation": orientation},
                        "jaw": jaw,
                        "tension": 1.0 if k.stop else 0.0,
                    }
                )
            tracks.append({"arm": arm, "space": "pose", "keyframes": out})
        return {"interpolation": "tcb", "tracks": tracks}


def _within_planner_limits(instance: SkillInstance) -> None:
    """Refuse, naming the skill's own fields, what the planner would refuse naming its key-frames."""
    if instance.duration > MAX_DURATION:
        raise InvalidInput(
            f"The skill takes {instance.duration:.1f} s, longer than the planner's {MAX_DURATION:g} s: raise speed",
            field="speed",
        )
    for track, frames in instance.keyframes().items():
        if len(frames) > MAX_KEYFRAMES:
            raise InvalidInput(
                f"Track {track} needs {len(frames)} key-frames, more than the planner's {MAX_KEYFRAMES}",
                field=f"tracks.{track}",
            )


def _unit(v: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    if not n > 1e-9:
        raise InvalidInput("A key-frame's tip lies on its port", field="starts")
    out: FloatArray = v / n
    return out


def _turn(a: FloatArray, b: FloatArray) -> FloatArray:
    """The smallest rotation taking the unit vector ``a`` to ``b``."""
    axis = np.cross(a, b)
    sin = float(np.linalg.norm(axis))
    cos = float(a @ b)
    if sin < 1e-12:
        return np.eye(3)  # the shaft does not pivot (it cannot turn by 180 degrees about its port)
    out: FloatArray = matrix_from_axis_angle(axis / sin, np.arctan2(sin, cos))
    return out


def _tasklets(instance: SkillInstance) -> list[dict[str, Any]]:
    out = []
    for track, scheduled in instance.tracks.items():
        for s in scheduled:
            m = s.motion
            out.append(
                {
                    "id": m.tasklet,
                    "track": track,
                    "type": m.kind.value,
                    "source": m.source,
                    "start": s.start,
                    "end": s.end,
                    "waits": s.waits,
                }
            )
    return out
