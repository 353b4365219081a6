"""The skills page in Chromium (issue 18, "Web"; thesis 5.7.4-5.7.6): a task's knowledge instantiated at a new place
from the page, its schedule and the planner's verdict shown, the preview posed, the skill executed with progress.

What the page does is judged by the services' own answers: the stored skill (``GET /api/skill_learning/skills/<id>``),
its preview joints against what the 3-D view draws, the arm's measured tip after the run, the refusal's field.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from playwright.sync_api import expect

from tests.services.skill_learning.skill_setup import learn_assistant_part, learn_knot
from tests.system import System, arm, ready


@pytest.fixture(scope="module")
def api(workbench: System) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=workbench.url, timeout=120.0) as client:
        yield client


@pytest.fixture(scope="module")
def tasks(api: httpx.Client) -> tuple[int, int]:
    """(the knot, the assistant's part of it), both learned from two generated demonstrations."""
    knot = learn_knot(api)
    return knot, learn_assistant_part(api, knot)


def open_skills(page: Any, workbench: System, task_id: int) -> None:
    page.goto(f"{workbench.url}/#/skills/{task_id}")
    expect(page.locator("#skill-task")).not_to_have_text(f"Task {task_id}", timeout=30_000)  # the task's name came


def test_a_skill_is_instantiated_previewed_and_executed_from_its_page(
    page: Any, workbench: System, api: httpx.Client, tasks: tuple[int, int]
) -> None:
    _, part = tasks
    ready(api, ("arm3",), timeout=90.0)
    # From the task editor: its "Instantiate…" opens the task's skills.
    page.goto(f"{workbench.url}/#/tasks/{part}")
    page.locator("#instantiate").click()
    expect(page).to_have_url(re.compile(rf"#/skills/{part}$"))
    expect(page.locator("#skill-task")).not_to_have_text(f"Task {part}", timeout=30_000)
    for name, value in (("anchor_x", "0.006"), ("anchor_y", "0.9"), ("anchor_z", "-0.004"), ("yaw_deg", "10")):
        page.fill(f'input[name="{name}"]', value)
    page.click('button[data-action="instantiate"]')
    expect(page.locator(".skill-note")).to_have_attribute("data-state", "feasible", timeout=60_000)
    skill = page.evaluate("() => window.__aramisSkills.skill")
    stored = api.get(f"/api/skill_learning/skills/{skill['id']}").json()
    assert stored["feasible"] and stored["place"]["anchor"] == [0.006, 0.9, -0.004]
    assert stored["place"]["yaw_deg"] == pytest.approx(10.0)
    for t in stored["tasklets"]:
        expect(page.locator(f'.skill-schedule tr[data-tasklet="{t["id"]}"]')).to_have_count(1)
    # The thread: held by the assistant's closed jaws at the start, released at the end (assistant.3 opens).
    (preview,) = stored["preview"]
    assert preview["instrument"][0][3] < 0.05 < preview["instrument"][-1][3]
    assert page.evaluate("() => window.__aramisSkills.thread") == ["arm3"]
    # The preview drawn at its last sample is the planner's last preview posture.
    n = len(stored["preview_times"])
    page.evaluate(
        "(i) => { const s = document.querySelector('.kf-scrub'); s.value = String(i);"
        " s.dispatchEvent(new Event('input')); }",
        n - 1,
    )
    drawn = page.evaluate("() => window.__aramisSkills.preview")
    assert drawn["index"] == n - 1
    assert page.evaluate("() => window.__aramisSkills.thread") == []
    np.testing.assert_allclose(drawn["arms"]["arm3"]["q"], preview["joints"][-1], atol=1e-9)
    # every message the page shows from here on, kept (a toast goes after 6 s): a run that never ends says why
    page.evaluate(
        """() => { window.__toastsSeen = [];
                   new MutationObserver((ms) => ms.forEach((m) => m.addedNodes.forEach((n) =>
                     window.__toastsSeen.push(n.textContent)))).observe(document.getElementById('toasts'),
                                                                        {childList: true}); }"""
    )
    page.click('button[data-action="execute"]')
    note = page.locator(".skill-run-note")
    try:
        expect(note).to_have_attribute("data-state", "done", timeout=int((stored["duration"] + 60.0) * 1000))
    except AssertionError as exc:
        seen_toasts = page.evaluate("() => window.__toastsSeen")
        raise AssertionError(f"the run did not end done; the page said: {seen_toasts}") from exc
    run = page.evaluate("() => window.__aramisSkills.run")
    seen = page.evaluate("() => window.__aramisSkills.runSeen")
    assert run["state"] == "done" and any(0.0 < s["t"] < run["duration"] for s in seen), seen
    assert api.get(f"/api/skill_learning/skills/{skill['id']}").json()["run"]["state"] == "done"
    last = stored["definition"]["tracks"][0]["keyframes"][-1]["pose"]["position"]
    assert np.linalg.norm(np.asarray(arm(api, "arm3")["measured_cp"]["tip"]["position"]) - last) < 1e-3
    expect(page.locator(f'.skill-list tr[data-skill="{skill["id"]}"] td').nth(6)).to_have_text(str(run["id"]))
    # The skill switch armed from the page with the form's place.
    page.click('button[data-action="arm"]')
    expect(page.locator(".skill-arm-note")).to_have_attribute("data-armed", str(part))
    armed = api.get("/api/skill_learning/skills/armed").json()["armed"]
    assert armed["task_id"] == part and armed["anchor"] == [0.006, 0.9, -0.004] and armed["yaw_deg"] == 10.0
    assert api.delete("/api/skill_learning/skills/armed").status_code == 204


def test_the_knot_planned_ahead_shows_its_violations_and_cannot_be_executed(
    page: Any, workbench: System, api: httpx.Client, tasks: tuple[int, int]
) -> None:
    knot, _ = tasks
    open_skills(page, workbench, knot)
    page.check('input[name="start"][value="learned"]')
    page.click('button[data-action="instantiate"]')
    expect(page.locator(".skill-note")).to_have_attribute("data-state", "infeasible", timeout=60_000)
    skill = page.evaluate("() => window.__aramisSkills.skill")
    assert not api.get(f"/api/skill_learning/skills/{skill['id']}").json()["feasible"]
    items = page.locator(".skill-violations li")
    expect(items).to_have_count(len(skill["violations"]))
    collision = next(v for v in skill["violations"] if v["check"] == "collision")
    expect(page.locator('.skill-violations li[data-check="collision"]').first).to_contain_text(collision["message"])
    named = [v["tasklet"] for v in skill["violations"] if v["tasklet"]]
    for tasklet in named:
        expect(page.locator(f'.skill-schedule tr[data-tasklet="{tasklet}"]').first).to_have_class("violated")
    expect(page.locator('button[data-action="execute"]')).to_be_disabled()
    # A refused field: the service's reason shown, the field marked, nothing stored.
    count = api.get(f"/api/skill_learning/tasks/{knot}/skills").json()["count"]
    page.fill('input[name="yaw_deg"]', "500")
    page.click('button[data-action="instantiate"]')
    expect(page.locator(".skill-note")).to_have_attribute("data-state", "refused")
    expect(page.locator(".skill-note")).to_contain_text("yaw_deg")
    expect(page.locator('input[name="yaw_deg"]')).to_have_attribute("aria-invalid", "true")
    assert api.get(f"/api/skill_learning/tasks/{knot}/skills").json()["count"] == count
