"""Skills through a whole ``aramis up``: two generated demonstrations learned, the knot instantiated at a new place
(the fluid workers over the bus, the planner's checks) and refused, and a feasible skill executed on the simulated
cell from where its arm stands.

Reached through the frontend as a client would. What moved is judged by the gateway's arm states (the tip where
the skill's last key-frame put it, setpoints unchanged after a refusal) and the planner's run (done, its tracking
error stored).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from tests.services.skill_learning.skill_setup import ARMS, learn_assistant_part, learn_knot, learned_starts
from tests.system import System, arm, ready, running_system
from tests.waiting import poll

SERVICES = {"device_sim", "robot_gateway", "frontend", "skill_learning", "planner", "fluid_worker"}


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with running_system(tmp_path_factory.mktemp("skills"), services=SERVICES, deadline=180.0) as s:
        yield s


@pytest.fixture(scope="module")
def api(system: System) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=system.url, timeout=120.0) as client:
        yield client


@pytest.fixture(scope="module")
def task_id(api: httpx.Client) -> int:
    return learn_knot(api)


@pytest.fixture(scope="module")
def assistant_task(api: httpx.Client, task_id: int) -> int:
    return learn_assistant_part(api, task_id)


NEW_PLACE = {"anchor": [0.006, 0.90, -0.004], "yaw_deg": 10.0}  # 7 mm from the demonstrations' knot, turned


def test_the_knot_at_a_new_place_is_checked_and_every_violation_names_its_tasklet(
    api: httpx.Client, task_id: int
) -> None:
    """The generated demonstrations bring the instruments within their collision envelopes (the winding passes
    8 mm from the left jaw; the assistant holds the thread 2 cm from the needle driver): the planner's whole-cell
    check finds it, the skill is stored infeasible with the tasklets named, and executing it moves nothing. Planned
    ahead from the demonstrations' starts: the arms need not stand anywhere in particular."""
    before = {a: arm(api, a)["setpoint_js"] for a in ARMS}
    r = api.post(
        f"/api/skill_learning/tasks/{task_id}/skills", json={**NEW_PLACE, "starts": learned_starts(api, task_id)}
    )
    assert r.status_code == 201, r.text
    skill = r.json()
    assert skill["arms"] == {"right": "arm1", "left": "arm2", "assistant": "arm3"}
    sources = {t["id"]: t["source"] for t in skill["tasklets"]}
    assert sources["right.1"] == sources["right.2"] == "fluid"  # the fluid workers answered over the bus
    assert sources["left.1"] == "linear" and sources["right.4"] == "force (open loop)"
    assert sources["left.2"] in ("synchronized: affine", "synchronized: network")
    assert skill["preview"] and len(skill["preview_times"]) > 10
    assert not skill["feasible"]
    collisions = [v for v in skill["violations"] if v["check"] == "collision"]
    assert collisions and all("would hit" in v["message"] for v in collisions)
    for v in skill["violations"]:
        assert v["arm"] == skill["arms"][v["track"]]
        running = [t for t in skill["tasklets"] if t["track"] == v["track"] and t["start"] <= v["time"] <= t["end"]]
        assert v["tasklet"] is None or v["tasklet"] in [t["id"] for t in running], v
    sid = skill["id"]
    r = api.post(f"/api/skill_learning/skills/{sid}/execute")
    assert r.status_code == 422, r.text
    assert r.json()["field"] == "skill_id" and r.json()["details"]["violations"] == skill["violations"]
    assert {a: arm(api, a)["setpoint_js"] for a in ARMS} == before  # nothing moved
    assert api.get(f"/api/skill_learning/skills/{sid}").json()["run"] is None
    listed = api.get(f"/api/skill_learning/tasks/{task_id}/skills").json()["data"]
    assert [s["id"] for s in listed if s["id"] == sid] and listed[0]["feasible"] is False


def test_a_feasible_skill_is_executed_from_where_the_arm_stands_and_ends_at_the_new_place(
    api: httpx.Client, assistant_task: int
) -> None:
    ready(api, ARMS, timeout=90.0)
    r = api.post(f"/api/skill_learning/tasks/{assistant_task}/skills", json=NEW_PLACE)
    assert r.status_code == 201, r.text
    skill = r.json()
    assert skill["feasible"], skill["violations"][:3]
    assert skill["from_state"] and set(skill["arms"]) == {"assistant"}
    # The assistant's last tasklet ends at its learned end moved to the new place (the place's rigid motion).
    kb = api.get(f"/api/skill_learning/tasks/{assistant_task}/knowledge").json()["tasklets"]
    yaw = np.radians(NEW_PLACE["yaw_deg"])
    R = np.array([[np.cos(yaw), 0.0, np.sin(yaw)], [0.0, 1.0, 0.0], [-np.sin(yaw), 0.0, np.cos(yaw)]])  # about +y
    learned_end = np.asarray(kb["assistant.4"]["mean"]["end_position"])
    want = R @ (learned_end - skill["place"]["learned_anchor"]) + NEW_PLACE["anchor"]
    (track,) = skill["definition"]["tracks"]
    last = track["keyframes"][-1]
    np.testing.assert_allclose(last["pose"]["position"], want, atol=1e-9)
    sid = skill["id"]
    r = api.post(f"/api/skill_learning/skills/{sid}/execute", json={"record": False})
    assert r.status_code == 201, r.text
    assert r.json()["run"]["state"] in ("checking", "running", "done"), r.json()["run"]

    def ended() -> dict[str, Any] | None:
        got: dict[str, Any] = api.get(f"/api/skill_learning/skills/{sid}").json()
        return got if got["run"]["state"] in ("done", "failed", "stopped") else None

    done = poll(ended, "the skill's run to end", timeout=skill["duration"] + 60.0, interval=0.5)
    assert done["run"]["state"] == "done", done["run"]
    (tracking,) = done["run"]["tracking"]
    assert tracking["arm"] == "arm3" and tracking["unit"] == "mm" and tracking["p99"] < 2.0, tracking
    tip = arm(api, "arm3")["measured_cp"]["tip"]["position"]
    assert np.linalg.norm(np.asarray(tip) - want) < 1e-3
    # The released gripper: the jaw of the last key-frame is the open one.
    assert last["jaw"] > 0.3


def _press(api: httpx.Client, switch: str = "skill") -> None:
    """Press and release a foot switch of the simulated box, each seen by the gateway before the next."""
    for pressed in (True, False):
        r = api.put(f"/api/device_sim/switches/{switch}", json={"pressed": pressed})
        assert r.status_code == 200, r.text
        poll(
            lambda p=pressed: api.get("/api/robot_gateway/switches").json()["states"][switch] is p,
            f"the gateway seeing {switch} {'pressed' if pressed else 'released'}",
            timeout=10.0,
        )


def test_the_skill_switch_runs_the_armed_skill_from_where_the_arm_stands_and_a_second_press_aborts_it(
    api: httpx.Client, assistant_task: int
) -> None:
    ready(api, ("arm3",), timeout=90.0)
    r = api.put("/api/skill_learning/skills/armed", json={"task_id": assistant_task, **NEW_PLACE, "starts": {}})
    assert r.status_code == 422 and r.json()["field"] == "starts", r.text  # the switch takes the arms' own starts
    r = api.put("/api/skill_learning/skills/armed", json={"task_id": 10_000, **NEW_PLACE})
    assert r.status_code == 404, r.text
    r = api.put("/api/skill_learning/skills/armed", json={"task_id": assistant_task, **NEW_PLACE})
    assert r.status_code == 200 and r.json()["armed"]["task_id"] == assistant_task, r.text
    before = len(api.get(f"/api/skill_learning/tasks/{assistant_task}/skills").json()["data"])
    _press(api)

    def running() -> dict[str, Any] | None:
        last = api.get("/api/skill_learning/skills/armed").json()["last"]
        return last if last and last.get("state") == "running" else None

    last = poll(running, "the press to run the armed skill", timeout=60.0, interval=0.2)
    skill = api.get(f"/api/skill_learning/skills/{last['skill_id']}").json()
    assert skill["from_state"] and skill["task_id"] == assistant_task and skill["run_id"] == last["run_id"]
    assert len(api.get(f"/api/skill_learning/tasks/{assistant_task}/skills").json()["data"]) == before + 1
    # Manual input is blocked while the skill runs: the gateway refuses the arm's other motion commands.
    q = arm(api, "arm3")["setpoint_js"]
    r = api.post("/api/robot_gateway/arms/arm3/move_jp", json={"position": q})
    assert r.status_code == 409 and "plays trajectory" in r.json()["message"], r.text
    _press(api)  # pressed again while it runs: aborted

    def aborted() -> dict[str, Any] | None:
        last = api.get("/api/skill_learning/skills/armed").json()["last"]
        return last if last and last.get("action") == "abort" and last.get("state") == "stopped" else None

    last = poll(aborted, "the second press to abort the skill", timeout=30.0, interval=0.2)
    run = api.get(f"/api/planner/runs/{last['run_id']}").json()
    assert run["state"] == "stopped" and run["t"] < run["duration"], run
    poll(lambda: not arm(api, "arm3")["is_busy"], "arm3 stopped", timeout=30.0, interval=0.2)
    assert arm(api, "arm3")["state"] == "ENABLED"
    assert api.delete("/api/skill_learning/skills/armed").status_code == 204
    assert api.get("/api/skill_learning/skills/armed").json()["armed"] is None
