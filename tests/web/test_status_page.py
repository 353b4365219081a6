"""The status page in a real browser (headless Chromium) against a running system.

Skipped, with the reason, where no Chromium is installed (Debian: ``apt-get
install chromium``); set ``ARAMIS_CHROMIUM`` to use another binary.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = os.environ.get("ARAMIS_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium found (apt-get install chromium)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _up(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=1.0) as r:
            return b'"frontend"' in r.read()
    except OSError:
        return False


def test_status_page_shows_live_services_and_the_cell(tmp_path: Path) -> None:
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARAMIS_")}
    with (tmp_path / "console.log").open("wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "up", "--data-dir", str(tmp_path), "--port", str(port)],
            cwd=REPO,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        end = time.monotonic() + 60
        while not _up(f"http://127.0.0.1:{port}/api/health"):
            assert time.monotonic() < end and proc.poll() is None, (tmp_path / "console.log").read_text()
            time.sleep(0.1)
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
                f"http://127.0.0.1:{port}/",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        ).stdout
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    assert '<tr data-service="frontend">' in dom
    assert 'class="alive">ok<' in dom
    for arm in ("arm1", "arm2", "arm3", "arm4"):
        assert f"<td>{arm}</td>" in dom
    assert "<td>endoscope</td>" in dom
