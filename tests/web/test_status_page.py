"""The status page in a real browser (headless Chromium) against a running system."""

from __future__ import annotations

from pathlib import Path

from tests.system import running_system
from tests.web.browser import dump_dom, needs_chromium

pytestmark = needs_chromium


def test_status_page_shows_live_services_and_the_cell(tmp_path: Path) -> None:
    with running_system(tmp_path, services={"frontend"}) as system:
        # Let the page's fetches and websocket run before the DOM is dumped.
        dom = dump_dom(f"{system.url}/", tmp_path / "chromium")
    assert '<tr data-service="frontend">' in dom
    assert 'class="alive">ok<' in dom
    for arm in ("arm1", "arm2", "arm3", "arm4"):
        assert f"<td>{arm}</td>" in dom
    assert "<td>endoscope</td>" in dom
