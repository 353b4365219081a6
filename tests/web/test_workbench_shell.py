"""The workbench's shell in Chromium: the navigation, views chosen by the URL, the status view live."""

from __future__ import annotations

import re
from typing import Any

import httpx
from playwright.sync_api import expect

from tests.system import System
from tests.waiting import poll


def test_the_status_view_lists_live_services_and_the_cell(page: Any, workbench: System) -> None:
    page.goto("/")
    expect(page.locator("#nav a.current")).to_have_text("Status")
    expect(page.locator('tr[data-service="frontend"] td.alive')).to_have_text("ok")
    for arm in ("arm1", "arm2", "arm3", "arm4", "endoscope"):
        expect(page.locator("#arms td", has_text=arm).first).to_be_visible()
    expect(page.locator("#bus")).to_have_text(re.compile(r"^bus nats://127\.0\.0\.1:\d+$"))


def test_an_unknown_view_says_so(page: Any) -> None:
    page.goto("/#/nosuch")
    expect(page.locator("#view .error")).to_have_text('no view "nosuch"')
    page.locator("#nav a", has_text="Status").click()
    expect(page.locator('tr[data-service="frontend"]')).to_be_visible()


def test_a_faulted_arm_is_red_with_its_reason_and_recovers(page: Any, workbench: System) -> None:
    with httpx.Client(base_url=workbench.url, timeout=30.0) as api:
        assert api.post("/api/robot_gateway/arms/arm1/enable").status_code == 200
        page.goto("/#/status")
        row = page.locator('#arms tr[data-arm="arm1"]')
        expect(row.locator("td.state")).to_have_text(re.compile(r"^ENABLED"))
        expect(row.locator("td.state")).to_have_class(re.compile(r"\balive\b"))
        # The controller's own emergency stop, at the simulated device: the gateway latches FAULT.
        assert api.put("/api/device_sim/controllers/arm1/estop", json={"active": True}).status_code == 200
        fault = poll(lambda: api.get("/api/robot_gateway/arms/arm1").json()["fault"], "arm1 in FAULT", timeout=15.0)
        expect(row.locator("td.state")).to_have_text("FAULT")
        expect(row.locator("td.state")).to_have_class(re.compile(r"\bfault\b"))
        expect(row.locator("td.reason")).to_have_text(fault)
        expect(row.locator("td.reason")).to_have_class(re.compile(r"\bfault\b"))
        # The gateway's heartbeat names the faulted arm: in red, not in the colour of "ok".
        gateway = page.locator('#services tr[data-service="robot_gateway"] td').nth(1)
        expect(gateway).to_have_text(re.compile(r"^fault: .*arm1"))
        expect(gateway).to_have_class("fault")
        assert api.put("/api/device_sim/controllers/arm1/estop", json={"active": False}).status_code == 200
        poll(lambda: api.post("/api/robot_gateway/arms/arm1/reset").status_code == 200, "reset", timeout=15.0)
        expect(row.locator("td.state")).to_have_text(re.compile(r"^DISABLED"))
        expect(row.locator("td.reason")).not_to_have_class(re.compile(r"\bfault\b"))
        expect(page.locator('#services tr[data-service="robot_gateway"] td.alive')).to_have_text("ok")
