"""Key-frame trajectories executed on the simulated cell through the gateway, as ``aramis up`` runs them.

One whole system for the module (:func:`tests.system.running_system`): the simulated cell, the gateway, the
store, the planner, reached through the frontend as a client would. Each test starts from arm1 and arm2
ENABLED, homed and standing still (:func:`ready`), builds its key-frames by teach-in from where they stand, and
leaves no run going.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.system import System, arm, ready, running_system
from tests.waiting import poll

ARMS = ("arm1", "arm2")
SERVICES = {"device_sim", "robot_gateway", "frontend", "skill_learning", "planner"}


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    with running_system(tmp_path_factory.mktemp("planner"), services=SERVICES, deadline=180.0) as s:
        yield s


@pytest.fixture(scope="module")
def api(system: System) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=system.url, timeout=60.0) as client:
        yield client


def posture(api: httpx.Client, name: str, t: float) -> dict[str, Any]:
    r = api.get(f"/api/planner/arms/{name}/posture", params={"time": t, "space": "pose"})
    assert r.status_code == 200, r.text
    kf: dict[str, Any] = r.json()
    return kf


def moved(kf: dict[str, Any], t: float, offset: tuple[float, float, float], jaw: float | None = None) -> dict[str, Any]:
    out = {**kf, "time": t, "pose": {**kf["pose"], "position": (np.asarray(kf["pose"]["position"]) + offset).tolist()}}
    if jaw is not None:
        out["jaw"] = jaw
    return out


def loop_trajectory(api: httpx.Client, name: str, duration: float = 3.0, size: float = 0.004) -> int:
    """A stored trajectory: each arm from where it stands round a small loop and back, in ``duration`` s."""
    tracks = []
    for i, a in enumerate(ARMS):
        k0 = posture(api, a, 0.0)
        sign = 1.0 if i == 0 else -1.0
        kfs = [
            k0,
            moved(k0, duration / 3, (sign * size, 0.0, size), jaw=0.3),
            moved(k0, 2 * duration / 3, (0.0, 0.0, 2 * size), jaw=0.1),
            moved(k0, duration, (0.0, 0.0, 0.0), jaw=k0.get("jaw", 0.0)),
        ]
        tracks.append({"arm": a, "space": "pose", "keyframes": kfs})
    r = api.post("/api/planner/trajectories", json={"name": name, "interpolation": "tcb", "tracks": tracks})
    assert r.status_code == 201, r.text
    tid: int = r.json()["id"]
    return tid


def wait_run(api: httpx.Client, run_id: int, states: set[str], timeout: float = 60.0) -> dict[str, Any]:
    def reached() -> dict[str, Any] | None:
        run: dict[str, Any] = api.get(f"/api/planner/runs/{run_id}").json()
        return run if run["state"] in states else None

    result: dict[str, Any] = poll(reached, f"run {run_id} in {states}", timeout=timeout, interval=0.05)
    return result


def rejections(api: httpx.Client) -> dict[str, Any]:
    return {a: arm(api, a)["last_rejection"] for a in ARMS}


def controller_refusals(api: httpx.Client) -> dict[str, dict[str, int]]:
    """Per arm, how many commands its simulated controller and instrument drives refused or alarmed on so far."""
    out = {}
    for a in ARMS:
        counts: dict[str, int] = {}
        for name in api.get("/api/device_sim/status").json()["devices"]:
            if name.startswith(f"{a}."):
                r = api.get(f"/api/device_sim/devices/{name}/events")
                assert r.status_code == 200, r.text
                got = r.json()["counts"]
                counts[name] = got.get("reject", 0) + got.get("alarm", 0)
        out[a] = counts
    return out


def test_a_checked_trajectory_runs_to_its_end_with_its_tracking_error(api: httpx.Client) -> None:
    ready(api, ARMS)
    tid = loop_trajectory(api, "loop")
    before = rejections(api)
    refused_before = controller_refusals(api)
    r = api.post(f"/api/planner/trajectories/{tid}/execute", json={})
    assert r.status_code == 201, r.text
    run = r.json()
    assert run["state"] == "running" and run["arms"] == list(ARMS) and run["gateway_id"]
    assert {arm(api, a)["source"] for a in ARMS} == {"trajectory"}
    done = wait_run(api, run["id"], {"done", "failed", "stopped"})
    assert done["state"] == "done", done
    # the gateway refused nothing on the way, nor did the simulated controllers and drives (their event logs),
    # and every arm stands where its last key-frame put it
    assert rejections(api) == before
    refused_after = controller_refusals(api)
    assert all(refused_after[a] for a in ARMS), refused_after  # the arms' devices were found
    assert refused_after == refused_before
    plan = api.post(f"/api/planner/trajectories/{tid}/check").json()  # the same plan, from where they stand now
    for a, preview in zip(ARMS, plan["preview"], strict=True):
        assert np.allclose(arm(api, a)["setpoint_js"], preview["joints"][0], atol=1e-9)
    tracking = {t["arm"]: t for t in done["tracking"]}
    assert set(tracking) == set(ARMS)
    for t in tracking.values():
        assert t["unit"] == "mm" and t["samples"] >= 3.0 / 0.003 and 0.0 < t["p50"] <= t["p99"] <= t["max"] < 5.0
    listed = api.get("/api/planner/runs", params={"trajectory_id": tid}).json()["data"]
    assert [x["id"] for x in listed] == [run["id"]] and listed[0]["state"] == "done"


def test_pause_holds_every_arm_and_resume_finishes_the_trajectory(api: httpx.Client) -> None:
    ready(api, ARMS)
    tid = loop_trajectory(api, "paused loop", duration=4.0)
    run = api.post(f"/api/planner/trajectories/{tid}/execute", json={}).json()
    poll(lambda: api.get(f"/api/planner/runs/{run['id']}").json()["t"] > 1.0, "a second of the run", timeout=30.0)
    paused = api.post(f"/api/planner/runs/{run['id']}/pause")
    assert paused.status_code == 200, paused.text
    wait_run(api, run["id"], {"paused"})

    last: list[Any] = [None]

    def standing() -> bool:
        # the setpoints of two polls 0.1 s apart (several of the gateway's snapshots) are the same
        now = [arm(api, a)["setpoint_js"] for a in ARMS]
        same = now == last[0]
        last[0] = now
        return same

    poll(standing, "arms standing while paused", timeout=10.0, interval=0.1)
    t_paused = api.get(f"/api/planner/runs/{run['id']}").json()["t"]
    assert 1.0 < t_paused < 4.0
    assert api.post(f"/api/planner/runs/{run['id']}/resume").status_code == 200
    done = wait_run(api, run["id"], {"done", "failed", "stopped"})
    assert done["state"] == "done", done


def test_abort_stops_along_the_path_and_leaves_the_arms_enabled(api: httpx.Client) -> None:
    ready(api, ARMS)
    tid = loop_trajectory(api, "aborted loop", duration=4.0)
    run = api.post(f"/api/planner/trajectories/{tid}/execute", json={}).json()
    poll(lambda: api.get(f"/api/planner/runs/{run['id']}").json()["t"] > 0.8, "part of the run", timeout=30.0)
    assert api.post(f"/api/planner/runs/{run['id']}/abort").status_code == 200
    stopped = wait_run(api, run["id"], {"done", "failed", "stopped"})
    assert stopped["state"] == "stopped", stopped
    for a in ARMS:
        s = arm(api, a)
        assert s["state"] == "ENABLED" and s["source"] == "hold" and s["fault"] is None
    assert api.post(f"/api/planner/runs/{run['id']}/resume").status_code == 409


def test_a_fault_of_one_arm_stops_every_arm_of_the_trajectory(api: httpx.Client) -> None:
    ready(api, ARMS)
    tid = loop_trajectory(api, "faulted loop", duration=4.0)
    run = api.post(f"/api/planner/trajectories/{tid}/execute", json={}).json()
    poll(lambda: api.get(f"/api/planner/runs/{run['id']}").json()["t"] > 0.8, "part of the run", timeout=30.0)
    r = api.post("/api/device_sim/controllers/arm2/joint_limit_alarm", json={"joint": 3})
    assert r.status_code == 200, r.text
    failed = wait_run(api, run["id"], {"done", "failed", "stopped"})
    assert failed["state"] == "failed" and "arm2" in (failed["reason"] or ""), failed
    poll(lambda: arm(api, "arm1")["source"] == "hold", "arm1 stopped", timeout=10.0)
    assert arm(api, "arm1")["state"] == "ENABLED"
    assert arm(api, "arm2")["state"] == "FAULT"
    api.post("/api/device_sim/devices/arm2/recover")  # clear the alarm at the controller, then reset in ready()


def test_nothing_moves_on_a_trajectory_that_fails_a_check_or_starts_elsewhere(api: httpx.Client) -> None:
    ready(api, ARMS)
    k0 = posture(api, "arm1", 0.0)
    fast = {
        "name": "too fast",
        "tracks": [{"arm": "arm1", "keyframes": [k0, moved(k0, 0.05, (0.002, 0.0, 0.002)), moved(k0, 2.0, (0, 0, 0))]}],
    }
    tid = api.post("/api/planner/trajectories", json=fast).json()["id"]
    before = arm(api, "arm1")["setpoint_js"]
    r = api.post(f"/api/planner/trajectories/{tid}/execute", json={})
    assert r.status_code == 422, r.text
    assert r.json()["details"]["violations"][0]["needed_duration"] > 0.05
    elsewhere = loop_trajectory(api, "from elsewhere")
    api.post("/api/robot_gateway/arms/arm1/move_cp", json={"pose": moved(k0, 0.0, (0.0, 0.0, 0.003))["pose"]})
    poll(lambda: arm(api, "arm1")["source"] == "hold" and not arm(api, "arm1")["is_busy"], "arm1 moved", timeout=30.0)
    moved_to = arm(api, "arm1")["setpoint_js"]
    r = api.post(f"/api/planner/trajectories/{elsewhere}/execute", json={})
    assert r.status_code == 409 and "move it there first" in r.json()["message"], r.text
    assert arm(api, "arm1")["setpoint_js"] == moved_to != before
    # approach puts it at the first key-frame, and then it runs
    assert api.post(f"/api/planner/trajectories/{elsewhere}/approach").status_code == 200
    poll(lambda: arm(api, "arm1")["source"] == "hold" and not arm(api, "arm1")["is_busy"], "arm1 back", timeout=30.0)
    run = api.post(f"/api/planner/trajectories/{elsewhere}/execute", json={})
    assert run.status_code == 201, run.text
    assert wait_run(api, run.json()["id"], {"done", "failed", "stopped"})["state"] == "done"


def test_a_recorded_run_is_a_data_set_that_replays(api: httpx.Client, tmp_path: Path) -> None:
    ready(api, ARMS)
    tid = loop_trajectory(api, "recorded loop", duration=2.0)
    run = api.post(f"/api/planner/trajectories/{tid}/execute", json={"record": True, "dataset_name": "kf run"}).json()
    done = wait_run(api, run["id"], {"done", "failed", "stopped"})
    assert done["state"] == "done" and done["dataset_id"] is not None, done
    ds = poll(
        lambda: (
            (d := api.get(f"/api/skill_learning/datasets/{done['dataset_id']}").json())["status"] == "complete" and d
        ),
        "the data set stored",
        timeout=30.0,
    )
    assert {s["key"] for s in ds["streams"]} >= {"arm.arm1.measured_js", "arm.arm2.measured_js"}
    # each row carries the gateway's tick, which the replay goes by (not the stamps' jitter)
    assert all(s["columns"][-1] == "tick" for s in ds["streams"] if s["key"].endswith(".measured_js"))
    # replay from where it started: the arms go back first (the first key-frame), then the recorded setpoints
    assert api.post(f"/api/planner/trajectories/{tid}/approach").status_code == 200
    ready(api, ARMS)
    started = time.time()
    r = api.post("/api/planner/replay", json={"dataset": done["dataset_id"], "arms": list(ARMS)})
    if r.status_code == 422:
        # the recording starts before the run and its first samples stand still: the whole range replays
        pytest.fail(r.text)
    assert r.status_code == 201, r.text
    replayed = wait_run(api, r.json()["id"], {"done", "failed", "stopped"})
    assert replayed["state"] == "done" and replayed["kind"] == "replay", replayed
    assert replayed["duration"] >= 2.0 and replayed["started"] >= started
