"""The key-frame editor in Chromium (issue 17, "Web page" and "Preview"; thesis 3.4.4).

What the page does is judged by the planner's own answers: the stored trajectory (``GET
/api/planner/trajectories/<id>``) after a teach-in, a drag or a fix, the 422 the planner gives a bad field, the
plan's preview joints against what the 3-D view draws, the run's state and tracking error.

The tests share one system (module scope). Only the teach-in and the execution move arm1 (enable, home,
``move_cp``, the approach); the others store their trajectories through the API from the planner's postures,
so they need no arm at rest.
"""

from __future__ import annotations

import re
import uuid
from typing import Any

import httpx
import numpy as np
import pytest
from playwright.sync_api import expect

from tests.system import System
from tests.waiting import poll

ARM = "arm1"
#: How far the teach-in moves arm1's tip between its two key-frames, m (x of frame 0).
STEP = 0.003


def js(x: float) -> str:
    """A number as JavaScript's String() writes it (a whole number without ".0"): a data attribute's text."""
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def client(system: System) -> httpx.Client:
    return httpx.Client(base_url=system.url, timeout=30.0)


def planner_up(api: httpx.Client) -> None:
    poll(lambda: api.get("/api/planner/trajectories").status_code == 200, "the planner answering", timeout=60.0)


def arm_state(api: httpx.Client) -> dict[str, Any]:
    r = api.get(f"/api/robot_gateway/arms/{ARM}")
    r.raise_for_status()
    body: dict[str, Any] = r.json()
    return body


def at_rest(api: httpx.Client) -> dict[str, Any]:
    """arm1's state once it is idle and its measured joints have settled."""
    last: dict[str, Any] = {}

    def settled() -> bool:
        nonlocal last
        s = arm_state(api)
        ok = not s["is_busy"] and bool(last) and np.allclose(s["measured_js"], last["measured_js"], atol=1e-6)
        last = s
        return ok

    poll(settled, f"{ARM} at rest", timeout=30.0, interval=0.1)
    return last


def ready(api: httpx.Client) -> None:
    """arm1 ENABLED, homed and at rest. On a loaded machine a command can be answered 503 (the simulated device
    late) or a drive's watchdog can fault the arm: a fault is reset and a command sent again, as a person would."""
    for _ in range(10):
        s = arm_state(api)
        if s["state"] == "ENABLED" and s["is_homed"] and not s["is_busy"]:
            at_rest(api)
            return
        if s["is_busy"]:
            at_rest(api)
            continue
        command = {"FAULT": "reset", "DISABLED": "enable"}.get(s["state"], "home")
        api.post(f"/api/robot_gateway/arms/{ARM}/{command}")

        def changed(before: dict[str, Any] = s) -> bool:
            a = arm_state(api)
            return bool(a["state"] != before["state"] or a["is_homed"] != before["is_homed"] or a["is_busy"])

        try:
            poll(changed, f"{ARM} after {command}", timeout=15.0, interval=0.1)
        except AssertionError:
            continue  # refused or lost (a 503 of a late device): look again and send it again
    raise AssertionError(f"{ARM} never became ready: {arm_state(api)}")


def posture_keyframe(
    api: httpx.Client, time: float, offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> dict[str, Any]:
    """arm1's current posture as the planner makes it a key-frame (a pose), its tip shifted by ``offset``."""
    r = api.get(f"/api/planner/arms/{ARM}/posture", params={"time": time, "space": "pose"})
    assert r.status_code == 200, r.text
    kf: dict[str, Any] = {k: v for k, v in r.json().items() if v is not None}
    kf["pose"]["position"] = (np.asarray(kf["pose"]["position"]) + offset).tolist()
    return kf


def store(api: httpx.Client, name: str, keyframes: list[dict[str, Any]]) -> int:
    body = {
        "name": f"{name} {uuid.uuid4().hex[:6]}",
        "interpolation": "tcb",
        "tracks": [{"arm": ARM, "space": "pose", "keyframes": keyframes}],
    }
    r = api.post("/api/planner/trajectories", json=body)
    assert r.status_code == 201, r.text
    tid: int = r.json()["id"]
    return tid


def stored(api: httpx.Client, tid: int) -> list[dict[str, Any]]:
    keyframes: list[dict[str, Any]] = api.get(f"/api/planner/trajectories/{tid}").json()["tracks"][0]["keyframes"]
    return keyframes


def open_editor(page: Any, tid: int | None = None) -> None:
    page.goto(f"/#/keyframes/{tid}" if tid else "/#/keyframes")
    page.wait_for_function("() => window.__aramisKeyframes !== undefined")
    if tid:
        expect(page.locator(".kf-state")).to_have_attribute("data-state", "stored")


def rows(page: Any) -> Any:
    return page.locator(f'.kf-track[data-arm="{ARM}"] tbody tr')


def test_a_trajectory_is_taught_in_from_arm1s_postures(page: Any, workbench: System) -> None:
    with client(workbench) as api:
        planner_up(api)
        ready(api)
        home = at_rest(api)["measured_cp"]["tip"]
        open_editor(page)
        name = f"taught {uuid.uuid4().hex[:6]}"
        page.fill('input[name="name"]', name)
        page.press('input[name="name"]', "Tab")
        page.select_option('select[name="new-arm"]', ARM)
        page.select_option('select[name="new-space"]', "pose")
        page.click('button[data-action="add-track"]')
        teach = page.locator(f'.kf-track[data-arm="{ARM}"]')
        teach.locator('input[name="teach-time"]').fill("0")
        teach.locator('button[data-action="teach"]').click()
        expect(rows(page)).to_have_count(1)
        # arm1's tip a few mm along x, through the gateway's REST API, then its posture taught at 2 s
        target = {**home, "frame": "0", "position": np.add(home["position"], (STEP, 0.0, 0.0)).tolist()}
        r = api.post(f"/api/robot_gateway/arms/{ARM}/move_cp", json={"pose": target})
        assert r.status_code == 200, r.text
        moved = at_rest(api)["measured_cp"]["tip"]
        teach.locator('input[name="teach-time"]').fill("2")
        teach.locator('button[data-action="teach"]').click()
        expect(rows(page)).to_have_count(2)
        page.click('button[data-action="save"]')
        expect(page.locator(".kf-state")).to_have_attribute("data-state", "stored")
        listed = api.get("/api/planner/trajectories").json()["data"]
        (summary,) = [t for t in listed if t["name"] == name]
        assert summary["arms"] == [ARM] and summary["keyframes"] == 2 and summary["duration"] == 2.0
        kfs = stored(api, summary["id"])
        assert [k["time"] for k in kfs] == [0.0, 2.0]
        np.testing.assert_allclose(kfs[0]["pose"]["position"], home["position"], atol=2e-4)
        np.testing.assert_allclose(kfs[1]["pose"]["position"], moved["position"], atol=2e-4)
        assert np.linalg.norm(np.subtract(kfs[1]["pose"]["position"], kfs[0]["pose"]["position"])) > STEP / 2
        expect(page.locator(f'.kf-list li[data-id="{summary["id"]}"]')).to_have_class(re.compile(r"\bcurrent\b"))
        expect(page.locator(f'.kf-axis .marker[data-arm="{ARM}"]')).to_have_count(2)


def test_a_dragged_marker_retimes_the_stored_keyframe_and_a_refused_edit_shows_on_its_field(
    page: Any, workbench: System
) -> None:
    with client(workbench) as api:
        planner_up(api)
        tid = store(api, "drag", [posture_keyframe(api, 0.0), posture_keyframe(api, 2.0, (STEP, 0.0, 0.0))])
        open_editor(page, tid)
        marker = page.locator(f'.kf-axis .marker[data-arm="{ARM}"][data-index="1"]')
        box = marker.bounding_box()
        x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(x, y)
        page.mouse.down()
        page.mouse.move(x - 40, y, steps=4)
        page.mouse.move(x - 120, y, steps=6)
        page.mouse.up()
        t = poll(lambda: (v := stored(api, tid)[1]["time"]) != 2.0 and v, "the re-timed key-frame stored", timeout=15.0)
        assert 1.0 < t < 1.95, t
        assert abs(t * 100 - round(t * 100)) < 1e-9, f"{t} is not on the 10 ms grid"
        expect(marker).to_have_attribute("data-time", js(t))
        expect(page.locator('[data-field="tracks.0.keyframes.1.time"]')).to_have_value(js(t))
        # a tension beyond 1: the planner's 422, on the field, and nothing stored
        field = page.locator('[data-field="tracks.0.keyframes.0.tension"]')
        field.fill("2")
        field.press("Tab")
        expect(field).to_have_attribute("aria-invalid", "true")
        expect(field).to_have_value("2")
        error = page.locator('.field-error[data-error-for="tracks.0.keyframes.0.tension"]')
        expect(error).to_contain_text("less than or equal to 1")
        expect(page.locator(".toast.error").last).to_contain_text("less than or equal to 1")
        assert stored(api, tid)[0]["tension"] == 0.0
        field.fill("0.5")
        field.press("Tab")
        expect(page.locator(".field-error")).to_have_count(0)
        poll(lambda: stored(api, tid)[0]["tension"] == 0.5, "the corrected tension stored", timeout=15.0)


def test_a_feasible_plan_is_previewed_and_the_slider_poses_the_arm(page: Any, workbench: System) -> None:
    with client(workbench) as api:
        planner_up(api)
        tid = store(api, "preview", [posture_keyframe(api, 0.0), posture_keyframe(api, 2.0, (STEP, 0.0, STEP))])
        open_editor(page, tid)
        page.click('button[data-action="plan"]')
        expect(page.locator(".kf-plan-note")).to_have_attribute("data-state", "feasible")
        plan = page.evaluate("() => window.__aramisKeyframes.plan")
        assert plan["feasible"] and plan["violations"] == [] and plan["arms"] == [ARM]
        expect(page.locator(f'.kf-peaks-table tr[data-arm="{ARM}"] td').nth(1)).to_have_text(
            f"{plan['peak_velocity'][ARM]:.3f}"
        )
        times = plan["preview_times"]
        joints = plan["preview"][0]["joints"]
        stage = page.locator(".kf-stage")
        expect(stage).to_have_attribute("data-time", js(times[0]))
        for i in (len(times) // 2, len(times) - 1):
            page.locator(".kf-scrub").fill(str(i))
            expect(stage).to_have_attribute("data-time", js(times[i]))
            drawn = page.evaluate(f"() => window.__aramisKeyframes.preview.arms['{ARM}'].q")
            np.testing.assert_allclose(drawn, joints[i], atol=1e-12)
        assert not np.allclose(joints[0], joints[len(times) // 2], atol=1e-6), "the preview does not move the arm"
        # play from the start runs to the end
        page.locator(".kf-scrub").fill("0")
        page.click('button[data-action="play"]')
        expect(stage).to_have_attribute("data-time", js(times[-1]), timeout=30_000)


def test_an_infeasible_plan_shows_the_needed_duration_and_its_fix_makes_it_feasible(
    page: Any, workbench: System
) -> None:
    with client(workbench) as api:
        planner_up(api)
        # 2 mm and 2 mm in 50 ms: faster than arm1's joints may move
        tid = store(
            api,
            "too fast",
            [posture_keyframe(api, 0.0), posture_keyframe(api, 0.05, (0.002, 0.0, 0.002)), posture_keyframe(api, 1.0)],
        )
        open_editor(page, tid)
        page.click('button[data-action="plan"]')
        expect(page.locator(".kf-plan-note")).to_have_attribute("data-state", "infeasible")
        plan = page.evaluate("() => window.__aramisKeyframes.plan")
        first = plan["violations"][0]
        assert first["arm"] == ARM and first["check"] in ("velocity", "acceleration") and first["segment"] == [0, 1]
        item = page.locator(".kf-violations li").first
        expect(item).to_contain_text(f"give the segment at least {first['needed_duration']:.3f} s")
        expect(page.locator(f'.kf-axis .violation[data-arm="{ARM}"]').first).to_be_attached()
        for _ in range(4):
            plans = page.evaluate("() => window.__aramisKeyframes.plans")
            page.locator('.kf-violations button[data-action="fix"]').first.click()
            page.wait_for_function(f"() => window.__aramisKeyframes.plans > {plans}")
            if page.evaluate("() => window.__aramisKeyframes.plan.feasible"):
                break
        expect(page.locator(".kf-plan-note")).to_have_attribute("data-state", "feasible")
        expect(page.locator(".kf-axis .violation")).to_have_count(0)
        kfs = stored(api, tid)
        assert kfs[1]["time"] - kfs[0]["time"] >= first["needed_duration"] - 1e-9, kfs
        assert kfs[2]["time"] - kfs[1]["time"] == pytest.approx(0.95), "the later key-frames shift with it"


def test_a_stored_trajectory_executes_with_progress_and_tracking_error(page: Any, workbench: System) -> None:
    with client(workbench) as api:
        planner_up(api)
        probe = api.post("/api/robot_gateway/trajectories", json={})
        if probe.status_code in (404, 405):
            pytest.skip("the gateway does not play trajectories")
        ready(api)
        tid = store(api, "run", [posture_keyframe(api, 0.0, (STEP, 0.0, 0.0)), posture_keyframe(api, 3.0)])
        open_editor(page, tid)
        start = stored(api, tid)[0]["pose"]["position"]
        page.click('button[data-action="approach"]')

        def at_start() -> bool:
            tip = arm_state(api)["measured_cp"]["tip"]["position"]
            return bool(np.linalg.norm(np.subtract(tip, start)) < 3e-4)

        poll(at_start, f"{ARM} at the first key-frame", timeout=30.0, interval=0.1)
        at_rest(api)
        page.click('button[data-action="execute"]')
        note = page.locator(".kf-run-note")
        expect(note).to_have_attribute("data-state", "done", timeout=60_000)
        run = page.evaluate("() => window.__aramisKeyframes.run")
        seen = page.evaluate("() => window.__aramisKeyframes.runSeen")
        assert run["state"] == "done" and run["t"] == pytest.approx(run["duration"])
        assert any(0.0 < s["t"] < run["duration"] for s in seen), f"no progress shown on the way: {seen}"
        progress = page.locator(".kf-progress")
        assert float(progress.get_attribute("value") or 0) == pytest.approx(run["duration"], abs=1e-6)
        (tracking,) = [e for e in run["tracking"] if e["arm"] == ARM]
        row = page.locator(f'.kf-tracking-table tr[data-arm="{ARM}"] td')
        expect(row.nth(2)).to_have_text(f"{tracking['p99']:.3f} {tracking['unit']}")
        assert api.get(f"/api/planner/runs/{run['id']}").json()["tracking"] == run["tracking"]
        expect(page.locator(f'.kf-runs-table tr[data-run="{run["id"]}"]')).to_have_attribute("data-state", "done")
