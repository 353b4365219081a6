"""The live 3-D cell and the arm panels in Chromium (issue 16, items 2 and 3; thesis 3.4.1, 3.4.3).

What the view draws is judged by the services' own numbers: the page's forward kinematics against
:mod:`shared.kinematics` (computed here, in Python), the joints and the flange the view draws against the
gateway's ``GET /api/robot_gateway/arms/arm1`` (``measured_js``, ``measured_cp``), a refusal's text against
the gateway's ``last_rejection``, a fault's against its ``fault``, the e-stop against
``GET /api/robot_gateway/switches``.

The tests share one system (module scope) and run in file order: each that enables arm1 leaves it
DISABLED and homed, with no e-stop pressed, for the next.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from typing import Any

import httpx
import numpy as np
import pytest
from playwright.sync_api import expect

from services.frontend.geometry import cell_geometry
from shared.cell import CellConfig, arm_kinematics, load_cell
from shared.kinematics.chain import instrument_pose_from_arm_joints
from shared.kinematics.robots import link_poses_from_joints
from tests.system import System
from tests.waiting import poll

ARM = "arm1"
#: Frames drawn per second the view is meant to reach (issue 16): printed beside the measured rate, not asserted
#: (a rate is a wall-clock measurement; on this 2-core machine it went from 20 to 46 frames/s with the load).
AIM_FPS = 30.0
#: Random joint vectors per arm for the kinematics comparison.
SAMPLES = 8
#: How long the view may take to draw its first frames (ms). The system at rest keeps ~1.7 of this machine's two
#: cores busy (the control process and the simulated cell at real-time priority among them), so the page gets
#: what is left: with two busy loops beside it the first frame came 16 s after the page opened (its ~40 modules
#: at ~1 s each from a starved frontend) and the third at 22 s, past the 20 s of an action.
FIRST_FRAMES_MS = 90_000


def rest(system: System, method: str, path: str, body: Any = None) -> httpx.Response:
    return httpx.request(method, f"{system.url}{path}", json=body, timeout=30.0)


def arm_state(system: System, arm: str = ARM) -> dict[str, Any]:
    r = rest(system, "GET", f"/api/robot_gateway/arms/{arm}")
    r.raise_for_status()
    body: dict[str, Any] = r.json()
    return body


def switches(system: System) -> dict[str, Any]:
    body: dict[str, Any] = rest(system, "GET", "/api/robot_gateway/switches").json()
    return body


def wait_until(what: str, predicate: Callable[[], bool], timeout: float = 30.0) -> None:
    poll(predicate, what, timeout)


def at_rest(system: System) -> dict[str, Any]:
    """arm1's state once its setpoint stands and its measured joints have settled on it."""
    last: dict[str, Any] = {}

    def settled() -> bool:
        nonlocal last
        s = arm_state(system)
        ok = not s["is_busy"] and bool(last) and np.allclose(s["measured_js"], last["measured_js"], atol=1e-6)
        last = s
        return ok

    wait_until(f"{ARM} at rest", settled)
    return last


def open_cell(page: Any) -> None:
    page.goto(f"/#/cell?arm={ARM}")
    page.wait_for_function("() => window.__aramisCell && window.__aramisCell.stats.frames > 2", timeout=FIRST_FRAMES_MS)
    expect(page.locator(f'.arm-panel[data-arm="{ARM}"]')).to_be_visible()


def panel(page: Any) -> Any:
    return page.locator(f'.arm-panel[data-arm="{ARM}"]')


def click_until(page: Any, system: System, command: str, what: str, done: Callable[[], bool]) -> None:
    """Click ``command`` in arm1's panel until ``done``.

    On a loaded machine the simulated devices answer late: a 503 (no reply in time) or a 409 for the
    emergency stop (the switch box's frames more than its timeout apart count as pressed) is clicked again
    once the gateway sees the e-stop released, as a person would, at most three times; any other refusal
    fails with the panel's text."""
    p = panel(page)
    for _ in range(3):
        wait_until("the e-stop released", lambda: not switches(system)["emergency_stop"])
        button = p.locator(f'button[data-command="{command}"]')
        try:
            expect(button).to_be_enabled(timeout=5000)
        except AssertionError:
            return  # the arm changed state meanwhile (a fault): the caller looks again
        button.click()
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            if done():
                return
            refusal = p.locator(".refusal")
            if refusal.is_visible():
                text = refusal.inner_text()
                if "(503)" not in text and "emergency stop is pressed" not in text:
                    raise AssertionError(f"{what}: {text}")
                break
            time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def enable_and_home(page: Any, system: System) -> None:
    """Enable and home arm1 through its panel's buttons; the gateway says when it stands homed. A FAULT left
    by a loaded machine (a drive's watchdog expiring) is reset first, as a person would."""
    for _ in range(8):
        s = arm_state(system)
        if s["state"] == "ENABLED" and s["is_homed"] and not s["is_busy"]:
            return
        if s["state"] == "FAULT":
            click_until(page, system, "reset", f"{ARM} reset", lambda: arm_state(system)["state"] != "FAULT")
        elif s["state"] == "DISABLED":
            click_until(page, system, "enable", f"{ARM} ENABLED", lambda: arm_state(system)["state"] != "DISABLED")
        elif s["state"] == "ENABLED" and not s["is_homed"]:
            click_until(
                page,
                system,
                "home",
                f"{ARM} homed",
                lambda: (a := arm_state(system))["state"] != "ENABLED" or (a["is_homed"] and not a["is_busy"]),
            )
        else:
            wait_until(f"{ARM} at rest", lambda: not arm_state(system)["is_busy"])
    s = arm_state(system)
    assert s["state"] == "ENABLED" and s["is_homed"], s


def disable(page: Any, system: System) -> None:
    panel(page).locator('button[data-command="disable"]').click()
    wait_until(f"{ARM} DISABLED", lambda: arm_state(system)["state"] == "DISABLED")


def drawn(page: Any) -> dict[str, Any]:
    out: dict[str, Any] = page.evaluate(
        """(arm) => { const c = window.__aramisCell;
                      return {q: c.arms[arm].q, state: c.arms[arm].state, flange: c.drawnOrigin(arm, 6),
                              colour: c.partColour(arm, 'link2')}; }""",
        ARM,
    )
    return out


def slider_click(page: Any, joint: int, value_deg: float) -> None:
    """Drag joint ``joint``'s slider from where its thumb stands to where its track shows ``value_deg``, as a
    person would. A drag, not a click on the track: a joint's whole range spans ~130 px, so a click tens of
    degrees away from the thumb can land on the thumb itself and change nothing."""
    slider = panel(page).locator(f'input[type="range"][data-joint="{joint}"]')
    expect(slider).to_be_enabled()  # the panel has seen the arm ENABLED and homed
    lo, hi = (float(slider.get_attribute(k) or "nan") for k in ("min", "max"))
    now = float(slider.input_value())
    box = slider.bounding_box()
    assert box is not None

    def x_of(deg: float) -> float:
        # Chromium's thumb is ~16 px wide: its centre runs from 8 px in to 8 px before the end.
        return float(box["x"] + 8 + (box["width"] - 16) * (deg - lo) / (hi - lo))

    y = box["y"] + box["height"] / 2
    page.mouse.move(x_of(now), y)
    page.mouse.down()
    page.mouse.move(x_of(value_deg), y, steps=8)
    page.mouse.up()


# -- the page's kinematics ----------------------------------------------------------------------------


def _expected(cell: CellConfig, arm_name: str, q: np.ndarray, inst: np.ndarray) -> dict[str, Any]:
    arm = cell.arm(arm_name)
    frames = arm.T_0_R @ link_poses_from_joints(arm.robot, q)
    out: dict[str, Any] = {"frames": frames}
    if arm.instrument is not None:
        out["V"] = instrument_pose_from_arm_joints(arm_kinematics(cell, arm_name), q, inst[0], inst[1], inst[2])
    return out


def test_the_pages_forward_kinematics_agrees_with_shared_kinematics(page: Any, workbench: System) -> None:
    page.goto("/#/status")
    rng = np.random.default_rng(20261221)
    served = rest(workbench, "GET", "/api/cell/geometry").json()
    # The running cell (from the frontend's endpoint) and the other built-in cell: every robot model.
    cells = [(load_cell("aramis"), served), (load_cell("endopar"), cell_geometry(load_cell("endopar")))]
    models = set()
    for cell, geometry in cells:
        for arm in geometry["arms"]:
            models.add(arm["model"])
            lim = np.asarray(arm["joint_limits"])
            for _ in range(SAMPLES):
                q = rng.uniform(lim[:, 0], lim[:, 1])
                inst = rng.uniform(-1.5, 1.5, 4)
                got = page.evaluate(
                    """async ([arm, q, inst]) => {
                        const k = await import('/js/cell3d/kinematics.js');
                        const chain = k.chainOf(arm);
                        const frames = k.frames(chain, q, arm.instrument ? inst : null).map(k.matrix);
                        const V = arm.instrument ? k.matrix(k.instrumentPose(chain, q, inst)) : null;
                        return {frames, V};
                    }""",
                    [arm, q.tolist(), inst.tolist()],
                )
                want = _expected(cell, arm["name"], q, inst)
                js = np.asarray(got["frames"])
                np.testing.assert_allclose(js[:7], want["frames"], rtol=0, atol=1e-9, err_msg=f"{arm['name']} {q}")
                if "V" in want:
                    np.testing.assert_allclose(np.asarray(got["V"]), want["V"], rtol=0, atol=1e-9)
    assert models == {"melfa_rv6sl", "kuka_kr6_2", "staubli_rx90"}


# -- the view ----------------------------------------------------------------------------------------------


def test_the_cell_renders_and_keeps_drawing_its_frames(unpaced_page: Any, workbench: System) -> None:
    page = unpaced_page
    open_cell(page)
    # Drawn with WebGL (SwiftShader here): the canvas holds a picture, not one clear colour.
    colours = page.evaluate(
        """() => {
            // Drawn and read in one task: the view does not keep its drawing buffer after compositing.
            const scene = window.__aramisCell.scene;
            scene.render();
            const src = scene.renderer.domElement;
            const c = document.createElement('canvas');
            c.width = src.width; c.height = src.height;
            const g = c.getContext('2d');
            g.drawImage(src, 0, 0);
            const d = g.getImageData(0, 0, c.width, c.height).data;
            const seen = new Set();
            for (let i = 0; i < d.length; i += 4 * 37) seen.add((d[i] << 16) | (d[i + 1] << 8) | d[i + 2]);
            return seen.size;
        }"""
    )
    assert colours > 20, f"the 3-D view drew {colours} colours: nothing rendered"
    # Every arm of the cell is drawn with the joints the gateway measures (at rest, DISABLED).
    for a in workbench.cell["arms"]:
        want = arm_state(workbench, a["name"])["measured_js"]
        page.wait_for_function("(a) => window.__aramisCell.arms[a] && window.__aramisCell.arms[a].q", arg=a["name"])
        got = page.evaluate("(a) => window.__aramisCell.arms[a].q", a["name"])
        np.testing.assert_allclose(got, want, atol=1e-4)
    # The frame rate over a whole second, measured by the page (two windows, so the first one's start-up
    # does not count).
    page.wait_for_function("() => window.__aramisCell.stats.fps > 0")
    first = page.evaluate("() => window.__aramisCell.stats.frames")
    page.wait_for_timeout(2500)
    fps = page.evaluate("() => window.__aramisCell.stats.fps")
    frames = page.evaluate("() => window.__aramisCell.stats.frames") - first
    print(f"frame rate: {fps:.1f} frames/s ({frames} frames in 2.5 s; aim {AIM_FPS:g})")
    # the view keeps drawing on its own, whatever states arrive: frames in every second of the window
    assert frames >= 3 and fps > 0, f"the 3-D view drew {frames} frames in 2.5 s"


def test_a_joint_moved_with_its_slider_is_drawn_where_the_gateway_measures_it(page: Any, workbench: System) -> None:
    open_cell(page)
    enable_and_home(page, workbench)
    before = at_rest(workbench)
    # J6 turns the instrument about its own shaft: the port constraint holds at every angle.
    target_deg = float(np.degrees(before["measured_js"][5])) + 40.0
    slider_click(page, 5, target_deg)
    wait_until(
        "the move_jp of J6", lambda: abs(arm_state(workbench)["measured_js"][5] - before["measured_js"][5]) > 0.3
    )
    after = at_rest(workbench)
    sent = json.loads(panel(page).get_attribute("data-sent") or "{}")
    assert sent["what"] == "move_jp J6", sent
    # The gateway stands where the slider was let go (the target the panel sent), J6 only.
    np.testing.assert_allclose(after["measured_js"], sent["position"], atol=1e-4)
    moved = np.asarray(after["measured_js"]) - np.asarray(before["measured_js"])
    # Aimed by pixels on a 720 deg track ~130 px long (5.6 deg a pixel): where it lands is the slider's value,
    # which the panel sent and the gateway reached (above); here only that the drag went the way aimed.
    assert 15.0 < np.degrees(moved[5]) < 65.0, f"J6 moved {np.degrees(moved[5]):.2f} deg, aimed at 40"
    assert np.all(np.abs(moved[:5]) < 1e-4), moved
    # What the view draws follows the gateway: the joints, and the flange three.js puts them at.
    flange = np.asarray(after["measured_cp"]["flange"]["position"])

    def follows() -> bool:
        d = drawn(page)
        return bool(
            np.allclose(d["q"], after["measured_js"], atol=1e-4) and np.allclose(d["flange"], flange, atol=1e-4)
        )

    wait_until("the view drawing the measured joints", follows, 10.0)
    # Not vacuous: the flange the view draws moved with J6 (the shaft axis stays, the flange turns about it)
    # and a view drawing the old joints would be off by the flange's turn.
    d = drawn(page)
    np.testing.assert_allclose(d["flange"], flange, atol=1e-4)
    np.testing.assert_allclose(d["q"][5], after["measured_js"][5], atol=1e-4)
    assert abs(d["q"][5] - before["measured_js"][5]) > 0.5
    expect(panel(page).locator('tr[data-joint="5"] td.measured')).to_have_text(
        f"{np.degrees(after['measured_js'][5]):.2f}"
    )
    tip = after["measured_cp"]["tip"]["position"]
    expect(panel(page).locator("td.tip")).to_have_text(re.compile(re.escape(f"{tip[0] * 1000:.1f}")))
    disable(page, workbench)


def test_a_move_off_the_port_shows_the_gateways_reason(page: Any, workbench: System) -> None:
    open_cell(page)
    enable_and_home(page, workbench)
    before = at_rest(workbench)
    # J1 swings the whole arm: a 20 deg turn takes the inserted shaft off its port (422, with time and distance).
    slider_click(page, 0, float(np.degrees(before["measured_js"][0])) + 20.0)
    refusal = panel(page).locator(".refusal")
    expect(refusal).to_be_visible()
    expect(refusal).to_contain_text("422")
    reason = arm_state(workbench)["last_rejection"]
    assert reason is not None and reason["code"] == "port", reason
    expect(refusal).to_contain_text(reason["reason"])
    assert re.search(r"at t = [\d.]+ s of the [\d.]+ s move.* mm from the port 'right'", reason["reason"]), reason
    # Nothing moved.
    np.testing.assert_allclose(arm_state(workbench)["measured_js"], before["measured_js"], atol=1e-5)
    page.locator("#toasts .toast.error", has_text=reason["reason"]).first.wait_for()
    disable(page, workbench)


def test_a_controller_emergency_stop_shows_the_arm_red_with_its_reason_and_reset_recovers_it(
    page: Any, workbench: System
) -> None:
    open_cell(page)
    enable_and_home(page, workbench)
    page.wait_for_function("(a) => window.__aramisCell.arms[a].state === 'ENABLED'", arg=ARM)
    normal = drawn(page)["colour"]
    r = rest(workbench, "PUT", f"/api/device_sim/controllers/{ARM}/estop", {"active": True})
    assert r.status_code == 200, r.text
    try:
        wait_until(f"{ARM} in FAULT", lambda: arm_state(workbench)["state"] == "FAULT", 15.0)
        fault = arm_state(workbench)["fault"]
        assert fault
        p = panel(page)
        expect(p.locator(".state")).to_have_text("FAULT")
        expect(p.locator("p.fault-text")).to_have_text(f"FAULT: {fault}")
        expect(p.locator("p.fault-text")).to_have_css("color", "rgb(179, 38, 30)")
        # The 3-D view: the arm drawn red, the reason over the picture.
        expect(page.locator(".stage .fault-list")).to_contain_text(f"{ARM}: {fault}")
        page.wait_for_function("(a) => window.__aramisCell.arms[a].state === 'FAULT'", arg=ARM)
        red = drawn(page)["colour"]
        assert red != normal
        assert (red >> 16) > 2 * ((red >> 8) & 0xFF), f"fault colour #{red:06x} is not red"
    finally:
        rest(workbench, "PUT", f"/api/device_sim/controllers/{ARM}/estop", {"active": False})
    panel(page).locator('button[data-command="reset"]').click()
    wait_until(f"{ARM} DISABLED after the reset", lambda: arm_state(workbench)["state"] == "DISABLED", 15.0)
    assert arm_state(workbench)["fault"] is None
    expect(panel(page).locator("p.fault-text")).to_be_hidden()
    expect(page.locator(".stage .fault-list")).to_be_hidden()
    click_until(page, workbench, "enable", f"{ARM} ENABLED again", lambda: arm_state(workbench)["state"] == "ENABLED")
    page.wait_for_function("(a) => window.__aramisCell.arms[a].state === 'ENABLED'", arg=ARM)
    assert drawn(page)["colour"] == normal
    enable_and_home(page, workbench)
    disable(page, workbench)


def test_the_safety_bar_shows_the_emergency_stop_and_the_foot_switches_on_every_view(
    page: Any, workbench: System
) -> None:
    page.goto("/#/status")
    bar = page.locator("header #safety")
    expect(bar.locator('[data-switch="emergency_stop"]')).to_have_text("e-stop released")
    assert rest(workbench, "GET", "/api/robot_gateway/switches").json()["emergency_stop"] is False
    for switch, body in (("clutch", {"pressed": True}), ("emergency_stop", {"pressed": True})):
        assert rest(workbench, "PUT", f"/api/device_sim/switches/{switch}", body).status_code == 200
    try:
        wait_until(
            "the gateway seeing the e-stop",
            lambda: rest(workbench, "GET", "/api/robot_gateway/switches").json()["emergency_stop"],
        )
        estop = bar.locator('[data-switch="emergency_stop"]')
        expect(estop).to_have_text("E-STOP PRESSED")
        # red, and blinking: the blink held at its start (it steps through darker reds the rest of each second)
        expect(estop).to_have_css("animation-name", "estop-blink")
        estop.evaluate("(el) => el.getAnimations().forEach((a) => { a.pause(); a.currentTime = 0; })")
        expect(estop).to_have_css("background-color", "rgb(211, 47, 47)")
        expect(bar.locator('[data-switch="clutch"]')).to_have_class(re.compile(r"\bon\b"))
        page.goto("/#/cell")
        expect(page.locator('header #safety [data-switch="emergency_stop"]')).to_have_text("E-STOP PRESSED")
    finally:
        for switch in ("emergency_stop", "clutch"):
            rest(workbench, "PUT", f"/api/device_sim/switches/{switch}", {"pressed": False})
    wait_until(
        "the e-stop released",
        lambda: not rest(workbench, "GET", "/api/robot_gateway/switches").json()["emergency_stop"],
    )
    expect(page.locator('header #safety [data-switch="emergency_stop"]')).to_have_text("e-stop released")
    expect(page.locator('header #safety [data-switch="clutch"]')).to_have_class(re.compile(r"\boff\b"))


@pytest.fixture(autouse=True)
def _no_estop_left(workbench: System) -> None:
    """Every test starts with the e-stop released (a failed test may have left it pressed)."""
    for switch in ("emergency_stop", "clutch"):
        rest(workbench, "PUT", f"/api/device_sim/switches/{switch}", {"pressed": False})


def test_a_data_sets_tip_trajectories_and_its_demonstrations_events_are_drawn(page: Any, workbench: System) -> None:
    """Thesis fig. 5.7: a recorded knot's tip trajectories as lines, the detected events as spheres. The data
    set is a generated knot demonstration imported over REST and submitted as a demonstration of the knot task;
    what the view draws is judged by the data set's streams and the demonstration's events (the service's)."""
    from services.skill_learning.core.demonstration import knot_tying_demonstration
    from services.skill_learning.demo_store import demonstration_npz

    with httpx.Client(base_url=workbench.url, timeout=120.0) as api:
        data = demonstration_npz(knot_tying_demonstration(3), name="knot for the 3-D view")
        ds = api.post("/api/skill_learning/datasets/import", params={"name": "knot for the 3-D view"}, content=data)
        assert ds.status_code == 201, ds.text
        dataset = api.get(f"/api/skill_learning/datasets/{ds.json()['id']}").json()
        tasks = api.get("/api/skill_learning/tasks", params={"limit": 1000}).json()["data"]
        knot = next(t for t in tasks if t["builtin"] == "knot")
        demo = api.post("/api/skill_learning/demonstrations", json={"task_id": knot["id"], "dataset_id": dataset["id"]})
        assert demo.status_code in (200, 201), demo.text
        events = api.get(f"/api/skill_learning/demonstrations/{demo.json()['id']}").json()["events"]
    tip_streams = sorted(s["key"] for s in dataset["streams"] if s["key"].endswith(".measured_cp"))
    assert tip_streams and events
    open_cell(page)
    page.locator(".overlay-controls select").select_option(value=str(dataset["id"]))
    page.locator('.overlay-controls input[name="demonstration"]').fill(str(demo.json()["id"]))
    page.locator(".overlay-controls button", has_text="Show").click()
    # One read per event places its sphere on the tip's path: tens of reads on a loaded machine.
    expect(page.locator(".overlay-note")).to_contain_text(f"{len(events)} events of demonstration", timeout=60_000)
    drawn_overlay = page.evaluate(
        "() => { const o = window.__aramisCell.overlay; return {lines: o.lines.map((l) => l.arm), events: o.events}; }"
    )
    assert sorted(f"arm.{a}.measured_cp" for a in drawn_overlay["lines"]) == tip_streams
    assert [(e["kind"], e["t"]) for e in drawn_overlay["events"]] == [(e["kind"], e["t"]) for e in events]


def test_the_thread_is_drawn_as_the_simulated_world_has_it_and_follows_it(page: Any, workbench: System) -> None:
    open_cell(page)
    page.wait_for_function("() => window.__aramisCell.thread && window.__aramisCell.thread.t !== null")
    first = page.evaluate("() => window.__aramisCell.thread.t")
    # asked again and again: the world's time moves on in what the page has
    page.wait_for_function("(t) => window.__aramisCell.thread.t > t", arg=first)
    world = httpx.get(f"{workbench.url}/api/device_sim/world", timeout=10.0).json()
    ends = world["thread"]["ends"]
    assert page.evaluate("() => window.__aramisCell.thread.model") == world["thread"]["model"] == "string"
    drawn = page.evaluate("() => window.__aramisCell.drawnThread()")
    np.testing.assert_allclose(drawn, [ends["anchor"], ends["free"]], atol=1e-6)
