"""The status page in a real browser (headless Chromium) against a running system.

Skipped, with the reason, where no Chromium is installed (Debian: ``apt-get
install chromium``); set ``ARAMIS_CHROMIUM`` to use another binary.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.system import running_system

CHROMIUM = os.environ.get("ARAMIS_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium found (apt-get install chromium)")


def test_status_page_shows_live_services_and_the_cell(tmp_path: Path) -> None:
    with running_system(tmp_path, services={"frontend"}) as system:
        assert CHROMIUM is not None
        dom = subprocess.run(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                f"--user-data-dir={tmp_path / 'chromium'}",
                # Let the page's fetches and websocket run before the DOM is dumped.
                "--virtual-time-budget=5000",
                "--dump-dom",
                f"{system.url}/",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        ).stdout
    assert '<tr data-service="frontend">' in dom
    assert 'class="alive">ok<' in dom
    for arm in ("arm1", "arm2", "arm3", "arm4"):
        assert f"<td>{arm}</td>" in dom
    assert "<td>endoscope</td>" in dom
