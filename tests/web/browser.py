"""Headless Chromium for the browser tests: the binary, and a page's DOM once its scripts have run.

Skipped, with the reason, where no Chromium is installed (Debian: ``apt-get
install chromium``); ``ARAMIS_CHROMIUM`` points the tests at another binary.
The flags keep Chromium off the network it would reach for by itself (the
machines the suite runs on may have none).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

CHROMIUM = os.environ.get("ARAMIS_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="no Chromium found (apt-get install chromium)")


def dump_dom(url: str, profile: Path, *, budget_ms: int = 5000, timeout: float = 90.0) -> str:
    """The DOM of ``url`` after ``budget_ms`` of virtual time (the page's fetches and scripts run first)."""
    assert CHROMIUM is not None
    return subprocess.run(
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
            f"--user-data-dir={profile}",
            f"--virtual-time-budget={budget_ms}",
            "--dump-dom",
            url,
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
    ).stdout
