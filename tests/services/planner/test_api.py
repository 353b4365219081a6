"""The planner's REST API without a gateway: stored trajectories, key-frame edits, plans and checks."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from services.planner.core.plan import CellPlanner, keyframe_from_posture
from services.planner.schemas import Space
from shared.cell import load_cell
from tests.services.planner.conftest import Planner

_PLANNER = CellPlanner(load_cell("aramis"), 0.003)


def pose_keyframe(arm: str, time: float, offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> dict[str, Any]:
    q, inst = _PLANNER.home(arm)
    kf = keyframe_from_posture(_PLANNER, arm, q, inst, time, Space.POSE).model_dump(mode="json", exclude_none=True)
    kf["pose"]["position"] = (np.asarray(kf["pose"]["position"]) + offset).tolist()
    return kf


def fields(body: dict[str, Any]) -> list[str]:
    """The fields a 422 names: FastAPI's validation locations (body first) or the error tree's ``field``."""
    if "detail" in body:
        return [".".join(str(x) for x in d["loc"][1:]) for d in body["detail"]]
    return [body["field"]]


def trajectory(name: str = "circle", duration: float = 4.0) -> dict[str, Any]:
    kfs = [pose_keyframe("arm1", duration * i / 4, (0.004 * np.sin(i), 0.0, 0.004 * (1 - np.cos(i)))) for i in range(5)]
    kfs[-1] = pose_keyframe("arm1", duration)
    return {"name": name, "interpolation": "tcb", "tracks": [{"arm": "arm1", "space": "pose", "keyframes": kfs}]}


async def test_store_list_load_copy_and_delete(planner: Planner) -> None:
    c = planner.client
    r = await c.post("/api/trajectories", json=trajectory())
    assert r.status_code == 201, r.text
    stored = r.json()
    assert stored["tracks"][0]["keyframes"][2]["time"] == 2.0
    listed = (await c.get("/api/trajectories")).json()
    assert listed["total"] == 1 and listed["data"][0]["arms"] == ["arm1"] and listed["data"][0]["keyframes"] == 5
    assert listed["data"][0]["duration"] == 4.0
    assert (await c.get(f"/api/trajectories/{stored['id']}")).json()["tracks"] == stored["tracks"]
    again = await c.post("/api/trajectories", json=trajectory())
    assert again.status_code == 409 and again.json()["field"] == "name"
    copy = await c.post(f"/api/trajectories/{stored['id']}/copy")
    assert copy.status_code == 201 and copy.json()["name"] == "circle (copy)"
    assert copy.json()["tracks"] == stored["tracks"]
    assert (await c.delete(f"/api/trajectories/{stored['id']}")).status_code == 204
    assert (await c.get(f"/api/trajectories/{stored['id']}")).status_code == 404
    assert (await c.get("/api/trajectories")).json()["total"] == 1


async def test_insert_retime_and_delete_keyframes(planner: Planner) -> None:
    c = planner.client
    tid = (await c.post("/api/trajectories", json=trajectory())).json()["id"]
    r = await c.post(f"/api/trajectories/{tid}/tracks/arm1/keyframes", json=pose_keyframe("arm1", 2.5, (0.001, 0, 0)))
    assert r.status_code == 201, r.text
    times = [k["time"] for k in r.json()["tracks"][0]["keyframes"]]
    assert times == [0.0, 1.0, 2.0, 2.5, 3.0, 4.0]
    # re-time key-frame 3 (2.5 s) to 3.5 s: the track stays in time order
    r = await c.patch(f"/api/trajectories/{tid}/tracks/arm1/keyframes/3", json={"time": 3.5, "tension": 0.5})
    assert r.status_code == 200, r.text
    kfs = r.json()["tracks"][0]["keyframes"]
    assert [k["time"] for k in kfs] == [0.0, 1.0, 2.0, 3.0, 3.5, 4.0] and kfs[4]["tension"] == 0.5
    clash = await c.patch(f"/api/trajectories/{tid}/tracks/arm1/keyframes/4", json={"time": 1.0})
    assert clash.status_code == 422 and clash.json()["field"] == "time"
    bad = await c.patch(f"/api/trajectories/{tid}/tracks/arm1/keyframes/4", json={"tension": 2})
    assert bad.status_code == 422 and "tension" in bad.text
    r = await c.delete(f"/api/trajectories/{tid}/tracks/arm1/keyframes/4")
    assert [k["time"] for k in r.json()["tracks"][0]["keyframes"]] == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert (await c.delete(f"/api/trajectories/{tid}/tracks/arm1/keyframes/9")).status_code == 404
    assert (
        await c.post(f"/api/trajectories/{tid}/tracks/arm7/keyframes", json=pose_keyframe("arm1", 1.5))
    ).status_code == 404


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda t: t["tracks"][0].update(arm="arm9"), "tracks.0.arm"),
        (lambda t: t["tracks"][0]["keyframes"][1].update(time=-1.0), "tracks.0.keyframes.1.time"),
        (lambda t: t["tracks"][0]["keyframes"][1].update(joints=[0.0] * 6), "tracks.0.keyframes.1"),
        (lambda t: t["tracks"][0]["keyframes"].__delitem__(slice(1, None)), "tracks.0.keyframes"),
        (lambda t: t.update(interpolation="linear"), "interpolation"),
        (lambda t: t["tracks"].append(t["tracks"][0]), "tracks"),
    ],
)
async def test_bad_definitions_are_refused_naming_the_field(planner: Planner, change: Any, field: str) -> None:
    body = trajectory()
    change(body)
    r = await planner.client.post("/api/trajectories", json=body)
    assert r.status_code == 422, r.text
    assert any(f.startswith(field) for f in fields(r.json())), r.text
    assert (await planner.client.get("/api/trajectories")).json()["total"] == 0


async def test_plan_answers_the_preview_and_check_answers_422_with_every_violation(planner: Planner) -> None:
    c = planner.client
    body = trajectory()
    r = await c.post("/api/plan", json={"interpolation": "tcb", "tracks": body["tracks"]})
    assert r.status_code == 200, r.text
    plan = r.json()
    assert plan["feasible"] and plan["violations"] == [] and plan["samples"] == math.ceil(4.0 / 0.003) + 1
    assert plan["preview_times"][0] == 0.0 and plan["preview_times"][-1] == 4.0
    assert len(plan["preview"][0]["joints"]) == len(plan["preview_times"]) == len(plan["preview"][0]["tip"])
    assert 0 < plan["peak_velocity"]["arm1"] < 1
    # too fast: 2 mm in 50 ms
    body["tracks"][0]["keyframes"][1] = pose_keyframe("arm1", 0.05, (0.002, 0.0, 0.002))
    tid = (await c.post("/api/trajectories", json=body)).json()["id"]
    r = await c.post(f"/api/trajectories/{tid}/check")
    assert r.status_code == 422, r.text
    err = r.json()
    violations = err["details"]["violations"]
    first = violations[0]
    assert first["arm"] == "arm1" and first["segment"] == [0, 1] and first["check"] in ("velocity", "acceleration")
    assert first["needed_duration"] > 0.05 and err["field"] == "arm1.keyframes.0"
    preview = (await c.post("/api/plan", json={"tracks": body["tracks"]})).json()
    assert not preview["feasible"] and first["time"] in preview["preview_times"]


async def test_commands_that_need_the_gateway_say_it_cannot_be_reached(planner: Planner) -> None:
    c = planner.client
    tid = (await c.post("/api/trajectories", json=trajectory())).json()["id"]
    for method, path, body in (
        ("POST", f"/api/trajectories/{tid}/execute", {}),
        ("POST", f"/api/trajectories/{tid}/teach", {"arm": "arm1", "time": 5.0}),
        ("GET", "/api/arms/arm1/posture", None),
    ):
        r = await c.request(method, path, json=body)
        assert r.status_code == 502, (path, r.text)
        assert "robot gateway" in r.json()["message"]
    assert (await c.get("/api/runs")).json()["data"] == []
    assert (await c.post("/api/runs/1/abort")).status_code == 404
