"""Fixtures of the workbench's browser tests: one system per test module, a real Chromium page per test.

* ``workbench`` (module): ``aramis up`` with every service, on free ports (:func:`tests.system.running_system`);
  the tests of a module share it, so each test leaves the cell as it found it or says what it expects.
* ``page`` (function): a Playwright page in Debian's Chromium (``executable_path``; Playwright's own browser
  download is never used), 1400 x 900, at the workbench's origin. Every test saves a screenshot of how the
  page ended (``<tmp>/screens/<test>.png``; with ``ARAMIS_TEST_SCREENS=1``, also ``docs/screens/<test>.png``: the
  screens the documentation shows). A JavaScript error on the page fails the test that caused it.

Skipped, with the reason, where no Chromium is installed (``tests.web.browser``).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.system import REPO, System, running_system
from tests.web.browser import CHROMIUM

SCREENS = REPO / "docs" / "screens"
ALL_SERVICES = {"device_sim", "robot_gateway", "frontend", "skill_learning", "planner", "fluid_worker"}
#: Chromium's flags: no sandbox (the tests run as root in containers), WebGL on the CPU (SwiftShader: the
#: machines have no GPU; three.js needs WebGL), nothing reached for on the network by itself.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture(scope="module")
def workbench(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    if CHROMIUM is None:
        pytest.skip("no Chromium found (apt-get install chromium)")
    # All six services, started one after another on 2 cores beside other tests: more time than one service.
    with running_system(tmp_path_factory.mktemp("workbench"), services=ALL_SERVICES, deadline=180.0) as system:
        yield system


@pytest.fixture(scope="module")
def chromium() -> Iterator[Any]:
    # Per module, not per session: Playwright's sync API keeps an event loop running in this thread while
    # it is started, and an asyncio test after it could not run its own.
    if CHROMIUM is None:
        pytest.skip("no Chromium found (apt-get install chromium)")
    from playwright.sync_api import expect, sync_playwright

    # An expectation waits as long as an action does (the context's 20 s): its own 5 s default ran out on a
    # loaded machine (a CI run at load 7) while the page was still connecting or had not yet seen an arm enabled.
    expect.set_options(timeout=20_000)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


#: For the frame-rate test only (``unpaced_page``): headless Chromium's own frame pacing with a software
#: compositor gave the 3-D view 14-18 animation frames a second on an idle 2-core machine whatever the page
#: drew (a page that only clears its canvas got 40-55); without the frame-rate limit the page's
#: requestAnimationFrame loop runs as fast as the page draws, which is what that test measures (decision
#: 0022). Not for the other tests: an unpaced 3-D view then takes a core from the system under test.
UNPACED_ARGS = [*CHROMIUM_ARGS, "--disable-frame-rate-limit"]


def _screen_name(request: pytest.FixtureRequest) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.name)


@pytest.fixture
def page(chromium: Any, workbench: System, request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Any]:
    yield from _page(chromium, workbench, request, tmp_path)


@pytest.fixture
def unpaced_page(chromium: Any, workbench: System, request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Any]:
    """A page of a Chromium without its frame-rate limit (``UNPACED_ARGS``), started for the one test."""
    assert CHROMIUM is not None
    browser = chromium.browser_type.launch(executable_path=CHROMIUM, headless=True, args=UNPACED_ARGS)
    try:
        yield from _page(browser, workbench, request, tmp_path, shooter=chromium)
    finally:
        browser.close()


def _page(
    chromium: Any, workbench: System, request: pytest.FixtureRequest, tmp_path: Path, shooter: Any | None = None
) -> Iterator[Any]:
    """A page of ``chromium``; at its end a screenshot of it, or, with ``shooter`` (a paced browser), of the same
    URL opened there: Chromium 156 without its frame-rate limit never finished a screenshot of the WebGL view
    (20 s timeouts, also with the page's drawing loop stopped), though it does of a plain page."""
    context = chromium.new_context(viewport={"width": 1400, "height": 900}, base_url=workbench.url)
    context.set_default_timeout(20_000)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    try:
        yield pg
    finally:
        name = _screen_name(request)
        shots = tmp_path / "screens"
        shots.mkdir(exist_ok=True)
        try:
            if shooter is None:
                shot, shot_context = pg, None
            else:
                shot_context = shooter.new_context(viewport={"width": 1400, "height": 900}, base_url=workbench.url)
                shot = shot_context.new_page()
                shot.goto(pg.url)
                if "#/cell" in pg.url:
                    # the cell view asks the simulated world for its thread five times a second, so its network
                    # is never idle: its first drawn frame says it is there
                    shot.wait_for_function(
                        "() => window.__aramisCell && window.__aramisCell.stats.frames > 0", timeout=90_000
                    )
                else:
                    shot.wait_for_load_state("networkidle")
            try:
                shot.screenshot(path=str(shots / f"{name}.png"), full_page=True)
                if os.environ.get("ARAMIS_TEST_SCREENS") == "1":
                    SCREENS.mkdir(parents=True, exist_ok=True)
                    shot.screenshot(path=str(SCREENS / f"{name}.png"), full_page=True)
            finally:
                if shot_context is not None:
                    shot_context.close()
        finally:
            context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"
