"""Online control and recordings in Chromium (issue 16, items 4 and 5; thesis 3.4.1, 3.4.5).

Every check is judged by the services' own answers over REST (the data set's streams and annotations, the
stored demonstration's primitives or rejection, the import's refusal), not by values the page computed.
The module shares one system; each test imports the data sets it needs under its own names and leaves the
arms as it found them.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from services.skill_learning.core.demonstration import Variant, knot_tying_demonstration
from services.skill_learning.demo_store import demonstration_npz
from tests.system import REPO, System

SL = "/api/skill_learning"
GW = "/api/robot_gateway"
HOMING = 60_000  # ms: online control answers once the program's arms stand homed (~10 s at most)
PIPELINE = 60_000  # ms: the demonstration pipeline on a loaded machine
SCREENS = REPO / "docs" / "screens"  # as tests/web/conftest.py writes them with ARAMIS_TEST_SCREENS=1


@pytest.fixture(scope="module")
def rest(workbench: System) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=workbench.url, timeout=60.0) as client:
        yield client


def _import(rest: httpx.Client, data: bytes, name: str) -> dict[str, Any]:
    r = rest.post(f"{SL}/datasets/import", params={"name": name}, content=data)
    assert r.status_code == 201, r.text
    body: dict[str, Any] = r.json()
    return body


def _knot(seed: int, variant: Variant = Variant.VALID) -> bytes:
    return demonstration_npz(knot_tying_demonstration(seed, variant=variant), name=f"knot {seed} {variant.value}")


def _knot_task(rest: httpx.Client) -> dict[str, Any]:
    tasks = rest.get(f"{SL}/tasks", params={"limit": 1000}).json()["data"]
    task: dict[str, Any] = next(t for t in tasks if t["builtin"] == "knot")
    return task


def _screen(page: Any, tmp_path: Path, name: str) -> None:
    """A screenshot of the page mid-test, beside the one the fixture takes at its end (tests/web/conftest.py)."""
    shots = tmp_path / "screens"
    shots.mkdir(exist_ok=True)
    page.screenshot(path=str(shots / f"{name}.png"), full_page=True)
    if os.environ.get("ARAMIS_TEST_SCREENS") == "1":
        SCREENS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SCREENS / f"{name}.png"), full_page=True)


def _reset(rest: httpx.Client, arm: str, seconds: float = 15.0) -> str:
    """Reset ``arm`` out of FAULT (refused while the e-stop that caused it still holds); its state."""
    end = time.monotonic() + seconds
    while (state := rest.get(f"{GW}/arms/{arm}").json()["state"]) == "FAULT" and time.monotonic() < end:
        rest.post(f"{GW}/arms/{arm}/reset")
        time.sleep(0.5)
    return str(state)


def _leave(rest: httpx.Client, arm: str, state: str) -> None:
    """Put ``arm`` back into ``state`` (DISABLED or ENABLED) after online control, whatever happened on the way."""
    if rest.get(f"{GW}/online").json()["running"]:
        rest.post(f"{GW}/online/stop", json={"wait": 10})
    now = _reset(rest, arm)
    if now != state:
        rest.post(f"{GW}/arms/{arm}/{'disable' if state == 'DISABLED' else 'enable'}")
    assert rest.get(f"{GW}/arms/{arm}").json()["state"] == state


def _start_online(page: Any, rest: httpx.Client, attempts: int = 2) -> str:
    """Press Start until online control runs; the data set's name.

    A simulated cell starved of CPU on a loaded machine faults on its own (its foot-switch box falls silent:
    an e-stop; a drive's command watchdog expires). The page shows that (the failed start per arm, or the
    running program in FAULT); the attempt is stopped, the arm reset, and Start tried again under a new name,
    since the failed attempt left its data set behind.
    """
    for attempt in range(1, attempts + 1):
        name = f"online session {attempt}"
        page.locator("#online-dataset").fill(name)
        page.locator("#online-start").click()
        outcome = page.locator(
            "#online-summary.ok, #online-summary.fault, #online-failure:not([hidden]), #online-error:not(:empty)"
        )
        expect(outcome).to_be_visible(timeout=HOMING)
        if page.locator("#online-summary.ok").count():
            expect(page.locator("#online-summary")).to_contain_text("running: arm1 alone")
            return name
        if page.locator("#online-summary.fault").count():
            expect(page.locator('#online-arms tr.bad[data-arm="arm1"] td.fault')).not_to_be_empty()
            page.locator("#online-stop").click()
            expect(page.locator("#online-summary")).to_have_text("not running", timeout=30_000)
        elif page.locator("#online-error:not(:empty)").count():  # refused: the arm was still in FAULT
            expect(page.locator("#online-error")).to_contain_text("arm1 is FAULT")
        else:
            expect(page.locator('#online-failure li[data-arm="arm1"]')).to_be_visible()
        _reset(rest, "arm1")
    raise AssertionError(
        f"online control did not start in {attempts} attempts: {page.locator('.running').inner_text()}"
    )


def test_online_control_writes_data_with_an_activity_and_the_recording_plots_it(
    page: Any, rest: httpx.Client, tmp_path: Path
) -> None:
    before = rest.get(f"{GW}/arms/arm1").json()["state"]
    try:
        page.goto("/#/online")
        expect(page.locator("#online-summary")).to_have_text("not running")
        page.locator("#online-program").select_option(label="arm1 alone")
        expect(page.locator('input[data-arm="arm1"]')).to_be_checked()
        expect(page.locator('input[data-arm="arm2"]')).not_to_be_checked()
        # Write data without a name is refused in the page, naming the field, before anything moves.
        page.locator("#opt-write-data").check()
        page.locator("#online-start").click()
        expect(page.locator("#online-error")).to_contain_text("dataset")
        assert rest.get(f"{GW}/online").json()["running"] is False
        name = _start_online(page, rest)
        expect(page.locator('#online-arms tr[data-arm="arm1"] td.state')).to_have_text("ENABLED")
        online = rest.get(f"{GW}/online").json()
        assert online["running"] and online["arms"] == ["arm1"] and online["recording"]["name"] == name
        dataset_id = online["recording"]["dataset_id"]

        page.locator("#activity-code").select_option(value="4")
        page.locator("#activity-label").fill("wind the thread, first loop")
        page.locator("#activity-set").click()
        expect(page.locator("#activity-current")).to_have_text("4 · wind the thread, first loop")
        expect(page.locator("#online-recording")).to_contain_text(re.compile(r"[1-9]\d* samples"))
        _screen(page, tmp_path, "online_control_recording")
        page.locator("#online-stop").click()
        expect(page.locator("#online-summary")).to_have_text("not running", timeout=30_000)
        assert rest.get(f"{GW}/online").json()["running"] is False

        ds = rest.get(f"{SL}/datasets/{dataset_id}").json()
        streams = {s["key"]: s for s in ds["streams"]}
        js = streams["arm.arm1.measured_js"]
        assert js["count"] > 10
        notes = rest.get(f"{SL}/datasets/{dataset_id}/annotations").json()["data"]
        assert [(a["code"], a["label"]) for a in notes] == [(4, "wind the thread, first loop")]
        note = notes[0]
        assert ds["started"] <= note["t"] <= ds["ended"]

        # The recording box links to the data set; its joints plot with the annotation on the time axis.
        page.locator("#online-recording a").click()
        expect(page.locator("#ds-title")).to_contain_text(name)
        expect(page.locator("#plot-stream")).to_have_value("arm.arm1.measured_js")
        chart = page.locator("#plot svg.chart")
        # one line per measured joint (a joint that holds still is a flat line: attached, zero height)
        measured = [c for c in js["columns"] if c.startswith("measured_")]
        expect(chart.locator("polyline.series")).to_have_count(len(measured))
        assert chart.locator("polyline.series").evaluate_all("els => els.map(e => e.dataset.series)") == measured
        assert float(chart.get_attribute("data-t0") or "nan") == js["t_first"]
        assert float(chart.get_attribute("data-t1") or "nan") == js["t_last"]
        mark = chart.locator('g.annotation[data-code="4"]')
        expect(mark).to_be_visible()
        expect(mark.locator("text")).to_have_text("4 · wind the thread, first loop")
        assert float(mark.get_attribute("data-t") or "nan") == note["t"]
        # where on the axis: the service's t between the stream's first and last sample
        frame = chart.locator("rect.frame").bounding_box()
        line = mark.locator("line").bounding_box()
        expected = frame["x"] + (note["t"] - js["t_first"]) / (js["t_last"] - js["t_first"]) * frame["width"]
        assert abs(line["x"] - expected) < 2.0, (line, frame, expected)

        # A zoom reads the range again: the page's count of samples in it is the service's.
        whole = int(page.locator("#plot").get_attribute("data-total") or "0")
        assert whole == js["count"]
        y = frame["y"] + frame["height"] / 2
        page.mouse.move(frame["x"] + frame["width"] * 0.3, y)
        page.mouse.down()
        page.mouse.move(frame["x"] + frame["width"] * 0.6, y, steps=5)
        page.mouse.up()
        expect(page.locator("#plot")).not_to_have_attribute("data-total", str(whole))
        t0 = float(chart.get_attribute("data-t0") or "nan")
        t1 = float(chart.get_attribute("data-t1") or "nan")
        assert js["t_first"] < t0 < t1 < js["t_last"]
        zoomed = rest.get(
            f"{SL}/datasets/{dataset_id}/samples/arm.arm1.measured_js", params={"t0": t0, "t1": t1}
        ).json()
        expect(page.locator("#plot")).to_have_attribute("data-total", str(zoomed["total"]))
        assert 0 < zoomed["total"] < whole
        # a double click reads the whole stream again, the annotation back on the axis
        chart.dblclick()
        expect(page.locator("#plot")).to_have_attribute("data-total", str(whole))
        assert float(chart.get_attribute("data-t0") or "nan") == js["t_first"]
        expect(mark).to_be_visible()

    finally:
        _leave(rest, "arm1", before)


def test_get_primitives_shows_each_tasklet_of_a_generated_knot_on_its_track(page: Any, rest: httpx.Client) -> None:
    ds = _import(rest, _knot(0), "knot demonstration 0")
    task = _knot_task(rest)
    page.goto(f"/#/recordings/{ds['id']}")
    expect(page.locator("#ds-title")).to_contain_text("knot demonstration 0")
    expect(page.locator("#prim-task")).to_have_value(str(task["id"]))
    # a time range typed in: a bad one is refused naming the field, a good one is read with the service's count
    page.locator("#plot-t1").fill("soon")
    page.locator("#plot-apply").click()
    expect(page.locator("#plot-error")).to_contain_text("to: expected a number of seconds")
    page.locator("#plot-t0").fill("2")
    page.locator("#plot-t1").fill("4.5")
    page.locator("#plot-apply").click()
    expect(page.locator("#plot-error")).to_be_empty()
    cp = "arm.arm1.measured_cp"
    ranged = rest.get(f"{SL}/datasets/{ds['id']}/samples/{cp}", params={"t0": 2.0, "t1": 4.5}).json()
    expect(page.locator("#plot")).to_have_attribute("data-total", str(ranged["total"]))
    # the tip's velocity: evenly taken samples (stride), three components and the speed
    page.locator("#plot-kind").select_option("tip-velocity")
    page.locator("#plot-whole").click()
    expect(page.locator("#plot svg.chart polyline.series")).to_have_count(4)
    expect(page.locator("#plot-state")).to_contain_text("stride")
    page.locator("#prim-start").click()
    expect(page.locator("#prim-state")).to_contain_text("running the pipeline")
    result = page.locator("#primitives")
    expect(result).to_have_attribute("data-status", "accepted", timeout=PIPELINE)
    demo = rest.get(f"{SL}/demonstrations/{result.get_attribute('data-demonstration')}").json()
    assert demo["status"] == "accepted" and demo["dataset_id"] == ds["id"] and demo["task_id"] == task["id"]
    tasklets = [k["id"] for tr in rest.get(f"{SL}/tasks/{task['id']}").json()["tracks"] for k in tr["tasklets"]]
    assert sorted(p["tasklet"] for p in demo["primitives"]) == sorted(tasklets)
    spans = result.locator("svg.spans g.span")
    expect(spans).to_have_count(len(tasklets))
    rows: dict[str, list[tuple[float, float]]] = {}
    for p in demo["primitives"]:
        span = result.locator(f'svg.spans g.span[data-tasklet="{p["tasklet"]}"][data-track="{p["track"]}"]')
        expect(span).to_be_visible()
        assert float(span.get_attribute("data-t-start") or "nan") == p["t_start"]
        assert float(span.get_attribute("data-t-end") or "nan") == p["t_end"]
        box = span.locator("rect").bounding_box()
        rows.setdefault(p["track"], []).append((p["t_start"], box["x"]))
        assert box["width"] > 1.0
    # within a track the blocks stand in the order of the service's times, on one row per track
    for track, xs in rows.items():
        by_time = [x for _, x in sorted(xs)]
        assert by_time == sorted(by_time), track
    tops = {
        track: {
            round(result.locator(f'g.span[data-track="{track}"] rect').nth(i).bounding_box()["y"]) for i in range(2)
        }
        for track in rows
    }
    assert all(len(ys) == 1 for ys in tops.values()) and len({next(iter(ys)) for ys in tops.values()}) == len(rows)
    expect(result.locator(f'a[href="#/tasks/{task["id"]}"]')).to_be_visible()


def test_an_invalid_demonstration_shows_the_reason_on_the_tasklet_it_names(page: Any, rest: httpx.Client) -> None:
    ds = _import(rest, _knot(1, Variant.MISSING_GRIPPER_CLOSE), "knot demonstration 1, no close")
    page.goto(f"/#/recordings/{ds['id']}")
    expect(page.locator("#ds-title")).to_contain_text("no close")
    page.locator("#prim-start").click()
    result = page.locator("#primitives")
    expect(result).to_have_attribute("data-status", "rejected", timeout=PIPELINE)
    demo = rest.get(f"{SL}/demonstrations/{result.get_attribute('data-demonstration')}").json()
    assert demo["status"] == "rejected" and demo["dataset_id"] == ds["id"]
    rejection = demo["rejection"]
    named = result.locator("svg.spans g.span.rejected")
    expect(named).to_have_count(1)
    expect(named).to_have_attribute("data-tasklet", rejection["field"])
    expect(named.locator("text.reason")).to_have_text(rejection["details"]["reason"])
    expect(result.locator("#prim-reason")).to_have_text(rejection["message"])
    expect(result.locator(".rejection strong")).to_have_text(f"rejected: tasklet {rejection['field']}")


def test_data_sets_are_searched_sorted_and_deleted(page: Any, rest: httpx.Client) -> None:
    doomed = _import(rest, _knot(0), "to be deleted")
    kept = _import(rest, _knot(0), "kept beside it")
    page.goto("/#/recordings")
    expect(page.locator(f'#datasets tr[data-dataset="{doomed["id"]}"]')).to_be_visible()
    page.locator("#ds-search").fill("to be del")
    expect(page.locator("#datasets tbody tr")).to_have_count(1)
    page.locator("#ds-search").fill("")
    page.locator('#datasets th[data-sort="name"]').click()
    listed = rest.get(f"{SL}/datasets", params={"limit": 1000}).json()["data"]
    names = page.locator("#datasets tbody td.name").all_text_contents()
    assert names == sorted((d["name"] for d in listed), key=str.lower)
    page.locator(f'#datasets tr[data-dataset="{doomed["id"]}"]').click()
    expect(page.locator("#ds-title")).to_contain_text("to be deleted")
    page.locator("#ds-delete").click()
    expect(page.locator("#ds-delete")).to_contain_text("for good?")
    assert rest.get(f"{SL}/datasets/{doomed['id']}").status_code == 200  # one press deletes nothing
    page.locator("#ds-delete").click()
    expect(page.locator(f'#datasets tr[data-dataset="{doomed["id"]}"]')).to_have_count(0)
    assert rest.get(f"{SL}/datasets/{doomed['id']}").status_code == 404
    assert rest.get(f"{SL}/datasets/{kept['id']}").status_code == 200


def _import_in_page(page: Any, filename: str, data: bytes, name: str) -> None:
    """Choose ``data`` as the file to import, name the data set and press Import, as a person would."""
    page.locator("#import-file").set_input_files(
        {"name": filename, "mimeType": "application/octet-stream", "buffer": data}
    )
    page.locator("#import-name").fill(name)
    page.locator("#import-start").click()


def test_a_refused_import_shows_the_services_reason_and_a_good_one_opens(page: Any, rest: httpx.Client) -> None:
    junk = b"this is not an NPZ export"
    refused = rest.post(f"{SL}/datasets/import", params={"name": "junk"}, content=junk)
    assert refused.status_code == 422
    page.goto("/#/recordings")
    page.locator("#import-start").click()
    expect(page.locator("#import-error")).to_have_text("file: choose an NPZ export to import")
    _import_in_page(page, "junk.npz", junk, "junk")
    expect(page.locator("#import-error")).to_contain_text(refused.json()["message"])
    # a name that is taken: the service's 409, named
    _import(rest, _knot(0), "taken name")
    good = _knot(0)
    _import_in_page(page, "knot.npz", good, "taken name")
    expect(page.locator("#import-error")).to_contain_text("A data set named 'taken name' exists already")
    _import_in_page(page, "knot.npz", good, "imported in the page")
    expect(page.locator("#ds-title")).to_contain_text("imported in the page")
    expect(page.locator("#import-state")).to_contain_text("imported imported in the page")
    listed = rest.get(f"{SL}/datasets", params={"limit": 1000}).json()["data"]
    mine = next(d for d in listed if d["name"] == "imported in the page")
    assert mine["status"] == "imported"
    ds = rest.get(f"{SL}/datasets/{mine['id']}").json()
    assert {s["key"] for s in ds["streams"]} == {
        f"arm.{a}.{q}" for a in ("arm1", "arm2", "arm3") for q in ("measured_cp", "gripper", "measured_cf")
    }
    # its export is the service's own file
    href = page.locator("#export-npz").get_attribute("href")
    exported = page.request.get(href)
    assert exported.ok and exported.body() == rest.get(f"{SL}/datasets/{mine['id']}/export").content
