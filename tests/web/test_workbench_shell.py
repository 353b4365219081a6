"""The workbench's shell in Chromium: the navigation, views chosen by the URL, the status view live."""

from __future__ import annotations

import re
from typing import Any

from playwright.sync_api import expect

from tests.system import System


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
