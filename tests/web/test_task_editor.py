"""The task editor (web/js/views/tasks.js; thesis 5.6, fig. 5.5) in Chromium, against a running system.

Tasks are authored with the mouse (press, move, release: the gestures a person makes), never by calling the
page's code. What was stored is judged by the task API over REST; a problem or a refusal shown on the page is
compared with what the service answers for the same task.
"""

from __future__ import annotations

import json
import re
import time
import urllib.error
import urllib.request
from typing import Any

from playwright.sync_api import expect

from tests.system import System

TASKS = "/api/skill_learning/tasks"


def rest(system: System, method: str, path: str, body: Any = None) -> tuple[int, Any]:
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(system.url + path, data=data, method=method)
    if data is not None:
        req.add_header("content-type", "application/json")
    try:
        with urllib.request.urlopen(req, timeout=10) as response:
            text = response.read()
            return response.status, json.loads(text) if text else None
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read() or b"null")


def box_of(locator: Any) -> dict[str, float]:
    """The element's box. The editor redraws its timeline whenever a validation answers, so an element can
    be replaced between finding and measuring it (None); the new one is in the same place."""
    deadline = time.monotonic() + 10
    while (box := locator.bounding_box()) is None:
        assert time.monotonic() < deadline, f"{locator} has no box"
        time.sleep(0.05)
    return dict(box)


def drag(page: Any, source: Any, x: float, y: float) -> None:
    """Press on the middle of ``source``, move in steps to page point (x, y), release."""
    box = box_of(source)
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    page.mouse.move(x, y, steps=8)
    page.mouse.up()


def lane_point(page: Any, track: int, x: float) -> tuple[float, float]:
    """The page point ``x`` px into the timeline, in the middle of track ``track``'s lane."""
    lane = box_of(page.locator(f'#timeline [data-track="{track}"] rect.lane'))
    return lane["x"] + x, lane["y"] + lane["height"] / 2


def drop(page: Any, kind: str, track: int, x: float) -> None:
    drag(page, page.locator(f'#palette [data-palette-type="{kind}"]'), *lane_point(page, track, x))


def tasklet(page: Any, tid: str) -> Any:
    return page.locator(f'#timeline g.tasklet[data-tasklet="{tid}"]')


def name_the_task(page: Any, name: str) -> None:
    page.keyboard.press("Escape")  # nothing selected: the panel shows the task's own fields
    field = page.locator('#panel [data-form="task"] input[name="name"]')
    field.fill(name)
    field.press("Tab")  # the field commits on change
    expect(page.locator("#task-title")).to_have_text(name)


def new_task(page: Any, name: str, tracks: int) -> None:
    page.goto("/#/tasks")
    expect(page.locator("#validity")).not_to_have_text("checking…")
    name_the_task(page, name)
    for _ in range(tracks):
        page.locator("#add-track").click()
    expect(page.locator("#timeline g.track")).to_have_count(tracks)


def test_author_a_two_track_task_by_drag_and_drop(page: Any, workbench: System) -> None:
    new_task(page, "hand-over", tracks=2)
    expect(page.locator('#timeline [data-track="0"]')).to_have_attribute("data-manipulator", "right")
    expect(page.locator('#timeline [data-track="1"]')).to_have_attribute("data-manipulator", "left")

    drop(page, "linear", 0, 120)
    expect(tasklet(page, "right.1")).to_have_attribute("data-type", "linear")
    drop(page, "2d", 0, 400)  # right of right.1: after it
    expect(tasklet(page, "right.2")).to_have_attribute("data-type", "2d")
    drop(page, "linear", 1, 120)
    expect(tasklet(page, "left.1")).to_be_visible()
    expect(page.locator("#validity")).to_have_attribute("data-state", "valid")

    # A relation: from the handle on left.1's top edge to right.2.
    target = box_of(tasklet(page, "right.2").locator("rect.body"))
    drag(page, page.locator('[data-connect="left.1"]'), target["x"] + 20, target["y"] + 17)
    relation = page.locator('#timeline g.relation[data-relation="0"]')
    expect(relation).to_have_attribute("data-type", "precedence")
    expect(relation).to_have_attribute("data-source", "left.1")
    expect(relation).to_have_attribute("data-target", "right.2")
    # Edited in the side panel (its type), deleted, and back by undo.
    relation.locator("circle.sym").click()
    kind = page.locator('#panel [data-form="relation"] select[name="type"]')
    kind.select_option("exclusion")
    expect(relation).to_have_attribute("data-type", "exclusion")
    page.locator("#delete-relation").click()
    expect(page.locator("#timeline g.relation")).to_have_count(0)
    page.locator("#undo").click()
    expect(relation).to_have_attribute("data-type", "exclusion")
    relation.locator("circle.sym").click()
    kind.select_option("precedence")
    expect(relation).to_have_attribute("data-type", "precedence")

    # A synchronized tasklet without its partner: a problem, drawn on that tasklet and no other.
    drop(page, "synchronized", 1, 700)
    expect(tasklet(page, "left.2")).to_have_attribute("data-problems", "1")
    expect(tasklet(page, "left.2")).to_have_class(re.compile(r"\bhas-problem\b"))
    for other in ("right.1", "right.2", "left.1"):
        expect(tasklet(page, other)).to_have_attribute("data-problems", "0")
    # The service's own word on the same task, shown in the list against that block.
    condition = {"gripper": "open", "holds": None}
    cluster = {"type": "movement_cluster", "extremum": None, "threshold_n": None, "ref": None}

    def item(tid: str, kind: str, partner: str | None = None) -> dict[str, Any]:
        return {"id": tid, "type": kind, "label": "", "event": cluster, "partner": partner}

    built = {
        "name": "hand-over",
        "description": "",
        "initial_condition": {"right": condition, "left": condition},
        "tracks": [
            {"manipulator": "right", "role": "dominant", "pre_programmed": False,
             "tasklets": [item("right.1", "linear"), item("right.2", "2d")]},
            {"manipulator": "left", "role": "subordinate", "pre_programmed": False,
             "tasklets": [item("left.1", "linear"), item("left.2", "synchronized")]},
        ],
        "relations": [{"type": "precedence", "source": "left.1", "target": "right.2"}],
    }  # fmt: skip
    status, verdict = rest(workbench, "POST", f"{TASKS}/validate", built)
    assert status == 200 and [p["code"] for p in verdict["problems"]] == ["partner_missing"], verdict
    row = page.locator('#problems li[data-block="left.2"]')
    expect(row).to_have_attribute("data-code", "partner_missing")
    expect(row.locator(".msg")).to_have_text(verdict["problems"][0]["message"])

    # Fixed in the side panel: the partner is right.2; the problem goes, from the block and the list.
    tasklet(page, "left.2").locator("rect.body").click()
    page.locator('#panel [data-form="tasklet"] select[name="partner"]').select_option("right.2")
    expect(tasklet(page, "left.2")).to_have_attribute("data-problems", "0")
    expect(page.locator("#validity")).to_have_attribute("data-state", "valid")
    expect(page.locator("#problems li")).to_have_text("none: the service accepts this task")

    page.locator("#save").click()
    expect(page.locator("#save-status")).to_have_text(re.compile(r"^created task \d+$"))
    task_id = int(page.locator("#save-status").inner_text().split()[-1])

    status, stored = rest(workbench, "GET", f"{TASKS}/{task_id}")
    assert status == 200
    assert stored["name"] == "hand-over" and stored["builtin"] is None
    assert [(t["manipulator"], t["role"]) for t in stored["tracks"]] == [("right", "dominant"), ("left", "subordinate")]
    assert [[(x["id"], x["type"], x["partner"]) for x in t["tasklets"]] for t in stored["tracks"]] == [
        [("right.1", "linear", None), ("right.2", "2d", None)],
        [("left.1", "linear", None), ("left.2", "synchronized", "right.2")],
    ]
    assert stored["relations"] == [{"type": "precedence", "source": "left.1", "target": "right.2"}]
    assert stored["initial_condition"] == {"right": condition, "left": condition}

    # A fresh page: find it in the list and open it.
    page.goto("/#/tasks")
    page.reload()
    entry = page.locator(f'#task-list li[data-task-id="{task_id}"]')
    expect(entry.locator(".name")).to_have_text("hand-over")
    entry.locator("a").click()
    expect(page).to_have_url(re.compile(rf"#/tasks/{task_id}$"))
    expect(page.locator("#task-title")).to_have_text("hand-over")
    expect(page.locator("#dirty")).to_have_text(f"stored as task {task_id}")
    expect(page.locator("#timeline g.tasklet")).to_have_count(4)
    expect(page.locator('#timeline g.relation[data-source="left.1"][data-target="right.2"]')).to_be_visible()
    expect(page.locator("#validity")).to_have_attribute("data-state", "valid")

    # An update of the stored task (PUT): a label, then Save.
    tasklet(page, "right.1").locator("rect.body").click()
    label = page.locator('#panel [data-form="tasklet"] input[name="label"]')
    label.fill("reach the needle")
    label.press("Tab")
    expect(page.locator("#dirty")).to_have_text("● unsaved changes")
    page.locator("#save").click()
    expect(page.locator("#save-status")).to_have_text(f"saved task {task_id}")
    _, updated = rest(workbench, "GET", f"{TASKS}/{task_id}")
    assert updated["tracks"][0]["tasklets"][0]["label"] == "reach the needle"
    assert updated["relations"] == stored["relations"]
    assert rest(workbench, "DELETE", f"{TASKS}/{task_id}")[0] == 204


def test_the_knot_template_is_read_only_and_copies_into_an_editable_task(page: Any, workbench: System) -> None:
    _, listed = rest(workbench, "GET", f"{TASKS}?limit=1000")
    (knot,) = [t for t in listed["data"] if t["builtin"] == "knot"]
    _, builtin = rest(workbench, "GET", f"{TASKS}/builtin/knot")
    count = sum(len(t["tasklets"]) for t in builtin["tracks"])

    page.goto("/#/tasks")
    page.locator(f'#task-list li[data-task-id="{knot["id"]}"] a').click()
    expect(page.locator("#readonly-banner")).to_be_visible()
    expect(page.locator("#timeline g.tasklet")).to_have_count(count)
    expect(page.locator("#timeline g.relation")).to_have_count(len(builtin["relations"]))
    expect(page.locator("#save")).to_be_disabled()
    expect(page.locator("#delete")).to_be_disabled()

    # Nothing changes it: a drop, a drag between tasklets, the Delete key, the panel's fields.
    drop(page, "linear", 0, 20)
    expect(page.locator("#timeline g.tasklet")).to_have_count(count)
    expect(page.locator("[data-connect]")).to_have_count(0)
    tasklet(page, "right.1").locator("rect.body").click()
    expect(page.locator('#panel [data-form="tasklet"] input[name="label"]')).to_be_disabled()
    page.keyboard.press("Delete")
    expect(tasklet(page, "right.1")).to_be_visible()
    assert rest(workbench, "GET", f"{TASKS}/{knot['id']}")[1]["tracks"] == builtin["tracks"]

    page.locator("#copy-template").click()
    expect(page.locator("#readonly-banner")).to_be_hidden()
    expect(page).not_to_have_url(re.compile(rf"#/tasks/{knot['id']}$"))
    copy_id = int(re.search(r"#/tasks/(\d+)$", page.url).group(1))  # type: ignore[union-attr]
    status, copied = rest(workbench, "GET", f"{TASKS}/{copy_id}")
    assert status == 200 and copied["builtin"] is None and copied["name"].startswith("knot tying (copy")
    assert copied["tracks"] == builtin["tracks"] and copied["relations"] == builtin["relations"]
    expect(page.locator("#task-title")).to_have_text(copied["name"])

    # The copy is editable, and can be deleted (a second click confirms).
    drop(page, "linear", 2, 20)
    expect(page.locator("#timeline g.tasklet")).to_have_count(count + 1)
    page.locator("#delete").click()
    page.locator("#delete").click()
    expect(page).to_have_url(re.compile(r"#/tasks$"))
    expect(page.locator(f'#task-list li[data-task-id="{copy_id}"]')).to_have_count(0)
    assert rest(workbench, "GET", f"{TASKS}/{copy_id}")[0] == 404


def block_order(page: Any, track: int) -> list[str]:
    ids: list[str] = page.locator(f'#timeline g.tasklet[data-tasklet^="{["right", "left"][track]}."]').evaluate_all(
        "els => els.map(e => [e.dataset.tasklet, e.getBBox().x]).sort((a, b) => a[1] - b[1]).map(p => p[0])"
    )
    return ids


def test_undo_and_redo_cover_every_edit(page: Any, workbench: System) -> None:
    new_task(page, "undo practice", tracks=1)
    drop(page, "linear", 0, 120)
    drop(page, "force", 0, 400)
    expect(tasklet(page, "right.2")).to_have_attribute("data-type", "force")
    assert block_order(page, 0) == ["right.1", "right.2"]

    # Move right.2 before right.1.
    first = box_of(tasklet(page, "right.1").locator("rect.body"))
    drag(page, tasklet(page, "right.2").locator("rect.body"), first["x"] + 5, first["y"] + 17)
    expect(tasklet(page, "right.2")).to_have_count(1)
    assert block_order(page, 0) == ["right.2", "right.1"]

    # Resize right.1 by its right edge.
    body = tasklet(page, "right.1").locator("rect.body")
    width = float(body.get_attribute("width") or 0)
    box = box_of(body)
    page.mouse.move(box["x"] + box["width"] - 2, box["y"] + 17)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] + 100, box["y"] + 17, steps=6)
    page.mouse.up()
    expect(body).not_to_have_attribute("width", str(width))
    wider = float(body.get_attribute("width") or 0)
    assert wider > width + 60

    # A field in the side panel.
    tasklet(page, "right.1").locator("rect.body").click()
    label = page.locator('#panel [data-form="tasklet"] input[name="label"]')
    label.fill("reach the thread")
    label.press("Tab")
    expect(tasklet(page, "right.1").locator("text.label")).to_have_text("reach the thread")

    # Delete right.2 with the Delete key (the focus off the field first: a click on the timeline's blank).
    tasklet(page, "right.2").locator("rect.body").click()
    page.keyboard.press("Delete")
    expect(tasklet(page, "right.2")).to_have_count(0)

    page.keyboard.press("Control+z")
    expect(tasklet(page, "right.2")).to_have_count(1)
    page.keyboard.press("Control+z")
    expect(tasklet(page, "right.1").locator("text.label")).to_have_text("—")
    page.locator("#undo").click()
    expect(body).to_have_attribute("width", str(width).removesuffix(".0"))
    page.locator("#undo").click()
    assert block_order(page, 0) == ["right.1", "right.2"]
    page.keyboard.press("Control+z")
    expect(tasklet(page, "right.2")).to_have_count(0)
    page.keyboard.press("Control+z")
    expect(tasklet(page, "right.1")).to_have_count(0)
    page.keyboard.press("Control+z")
    expect(page.locator("#timeline g.track")).to_have_count(0)

    page.keyboard.press("Control+Shift+z")
    expect(page.locator("#timeline g.track")).to_have_count(1)
    page.locator("#redo").click()
    page.locator("#redo").click()
    expect(tasklet(page, "right.2")).to_have_count(1)
    page.keyboard.press("Control+Shift+z")
    assert block_order(page, 0) == ["right.2", "right.1"]
    page.keyboard.press("Control+Shift+z")
    page.keyboard.press("Control+Shift+z")
    expect(tasklet(page, "right.1").locator("text.label")).to_have_text("reach the thread")
    page.keyboard.press("Control+Shift+z")
    expect(tasklet(page, "right.2")).to_have_count(0)
    expect(page.locator("#redo")).to_be_disabled()


def test_a_refused_save_shows_the_services_reason(page: Any, workbench: System) -> None:
    one_track = {
        "name": "taken name",
        "initial_condition": {"right": {"gripper": "open"}},
        "tracks": [{"manipulator": "right", "role": "dominant", "tasklets": [
            {"id": "right.1", "type": "linear", "event": {"type": "movement_cluster"}}]}],
    }  # fmt: skip
    status, taken = rest(workbench, "POST", TASKS, one_track)
    assert status == 201
    try:
        new_task(page, "taken name", tracks=1)
        drop(page, "linear", 0, 120)
        expect(page.locator("#validity")).to_have_attribute("data-state", "valid")
        page.locator("#save").click()
        status, refusal = rest(workbench, "POST", TASKS, one_track)
        assert status == 409 and str(taken["id"]) in refusal["message"]
        expect(page.locator("#save-status")).to_have_text(f"not saved: {refusal['message']} (field name)")
        expect(page.locator("#save-status")).to_have_attribute("data-kind", "error")

        # An invalid task: the service refuses it with its first problem, and every problem is on its block.
        name_the_task(page, "two dominant hands")
        page.locator("#add-track").click()  # "left", subordinate
        page.locator('#timeline [data-track="1"] rect.head').click()
        page.locator('#panel [data-form="track"] select[name="role"]').select_option("dominant")
        expect(page.locator('#timeline [data-track="1"]')).to_have_class(re.compile(r"\bhas-problem\b"))
        page.locator("#save").click()
        status, invalid = rest(
            workbench,
            "POST",
            TASKS,
            {
                **one_track,
                "name": "two dominant hands",
                "initial_condition": {"right": {"gripper": "open"}, "left": {"gripper": "open"}},
                "tracks": [*one_track["tracks"], {"manipulator": "left", "role": "dominant", "tasklets": []}],
            },
        )
        assert status == 422
        expect(page.locator("#save-status")).to_have_text(f"not saved: {invalid['message']} (field {invalid['field']})")
        _, listed = rest(workbench, "GET", f"{TASKS}?limit=1000")
        assert "two dominant hands" not in [t["name"] for t in listed["data"]]
    finally:
        rest(workbench, "DELETE", f"{TASKS}/{taken['id']}")


def test_the_knot_task_is_drawn_as_its_tracks_events_and_relations_say(page: Any, workbench: System) -> None:
    _, listed = rest(workbench, "GET", f"{TASKS}?limit=1000")
    (knot,) = [t for t in listed["data"] if t["builtin"] == "knot"]
    page.goto(f"/#/tasks/{knot['id']}")
    expect(page.locator("#validity")).to_have_attribute("data-state", "valid")
    for k, track in enumerate(knot["tracks"]):
        expect(page.locator(f'#timeline g.track[data-track="{k}"]')).to_have_attribute(
            "data-manipulator", track["manipulator"]
        )
        for t in track["tasklets"]:
            expect(tasklet(page, t["id"])).to_have_attribute("data-type", t["type"])
            expect(page.locator(f'#timeline [data-event-of="{t["id"]}"]')).to_have_attribute(
                "data-type", t["event"]["type"]
            )
    for r, rel in enumerate(knot["relations"]):
        drawn = page.locator(f'#timeline g.relation[data-relation="{r}"]')
        for attr in ("type", "source", "target"):
            expect(drawn).to_have_attribute(f"data-{attr}", rel[attr])

    # Where the blocks are follows the task's order: a < b ends a before b starts, a = b and a synchronized
    # tasklet's partner share start and end.
    def span(tid: str) -> tuple[float, float]:
        box = box_of(tasklet(page, tid).locator("rect.body"))
        return box["x"], box["x"] + box["width"]

    for rel in knot["relations"]:
        a, b = span(rel["source"]), span(rel["target"])
        if rel["type"] == "precedence":
            assert a[1] <= b[0] + 0.5, rel
        elif rel["type"] == "synchronization":
            assert abs(a[0] - b[0]) < 0.5 and abs(a[1] - b[1]) < 0.5, rel
    for track in knot["tracks"]:
        for t in track["tasklets"]:
            if t["partner"]:
                assert span(t["id"]) == span(t["partner"])

    tasklet(page, "left.2").locator("rect.body").click()
    partner = page.locator('#panel [data-form="tasklet"] select[name="partner"]')
    expect(partner).to_have_value("right.2")
    expect(partner).to_be_disabled()


def test_render_task_timeline_draws_spans_and_marks_for_other_views(page: Any, workbench: System) -> None:
    _, knot = rest(workbench, "GET", f"{TASKS}/builtin/knot")
    page.goto("/#/status")
    spans = [
        {"tasklet": "left.1", "t_start": 10.0, "t_end": 13.0},
        {"tasklet": "right.1", "t_start": 13.0, "t_end": 14.5},
    ]
    page.evaluate(
        """async ([task, spans]) => {
          const { renderTaskTimeline } = await import("/js/timeline/render.js");
          const box = document.createElement("div");
          box.id = "drawn";
          document.body.append(box); // beside the view: the router owns #view
          window.drawn = renderTaskTimeline(box, task, { spans });
        }""",
        [knot, spans],
    )
    left, right = (page.locator(f'#drawn g.tasklet[data-tasklet="{t}"] rect.body') for t in ("left.1", "right.1"))
    expect(right).to_be_visible()
    lx, lw, rx, rw = (float(r.get_attribute(a) or "nan") for r in (left, right) for a in ("x", "width"))
    # 3 s and 1.5 s, the second starting where the first ends: on one time axis.
    assert abs(rw / lw - 0.5) < 0.01
    assert abs(rx - (lx + lw)) < 0.01
    expect(page.locator("#drawn g.tasklet")).to_have_count(2)
    # Styled in a view other than the editor's: the drawing brings its stylesheet (an unstyled lane is black).
    expect(page.locator("#drawn rect.lane").first).not_to_have_css("fill", "rgb(0, 0, 0)")
    others = [t["id"] for tr in knot["tracks"] for t in tr["tasklets"] if t["id"] not in ("left.1", "right.1")]
    expect(page.locator("#drawn .timeline-missing")).to_have_text(f"no primitive: {', '.join(others)}")

    # A rejection's reason on the tasklet it names, the task drawn in its order.
    page.evaluate(
        """([task, problems]) => window.drawn.update(task, { problems })""",
        [knot, [{"tasklets": ["right.2"], "message": "no turning point"}]],
    )
    marked = page.locator('#drawn g.tasklet[data-tasklet="right.2"]')
    expect(marked).to_have_attribute("data-problems", "1")
    expect(marked.locator("title").first).to_contain_text("no turning point")
    expect(page.locator("#drawn g.tasklet")).to_have_count(len(others) + 2)
