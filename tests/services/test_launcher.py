"""`aramis up` end to end: embedded bus, services as processes, clean stop."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from services.launcher import ServiceSpec, up
from shared.bus import nats_reachable
from shared.config import ServiceSettings

REPO = Path(__file__).resolve().parents[2]
DEADLINE = 60.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _get_json(url: str) -> dict[str, object] | None:
    try:
        with urllib.request.urlopen(url, timeout=1.0) as response:
            body: dict[str, object] = json.loads(response.read())
            return body
    except OSError:
        return None


def test_up_starts_the_embedded_system_and_stops_it_cleanly(tmp_path: Path) -> None:
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARAMIS_")}
    console = tmp_path / "console.log"
    with console.open("wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "up", "--data-dir", str(tmp_path), "--port", str(port)],
            cwd=REPO,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        health = None
        alive: set[object] = set()
        end = time.monotonic() + DEADLINE
        while time.monotonic() < end and proc.poll() is None:
            health = _get_json(f"http://127.0.0.1:{port}/api/health")
            alive = {e["service"] for e in health["data"] if e["alive"]} if health else set()  # type: ignore[attr-defined]
            if {"frontend", "skill_learning"} <= alive:
                break
            time.sleep(0.1)
        assert health is not None, console.read_text()
        assert {"frontend", "skill_learning"} <= alive, (health, console.read_text())
        bus_url = str(health["bus"])
        # The embedded default: a nats-server of our own, not the one on 4222.
        assert bus_url.startswith("nats://127.0.0.1:") and not bus_url.endswith(":4222")
        assert nats_reachable(bus_url)
        assert (tmp_path / "logs" / "frontend.log").exists()
        # Every service's API from the one origin of the frontend.
        datasets = _get_json(f"http://127.0.0.1:{port}/api/skill_learning/datasets")
        assert datasets is not None and datasets["count"] == 0
        assert (tmp_path / "nats").is_dir()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert code == 0
    assert not nats_reachable(bus_url)
    assert _get_json(f"http://127.0.0.1:{port}/api/health") is None


def test_up_stops_everything_when_a_service_dies(tmp_path: Path, nats_url: str) -> None:
    settings = ServiceSettings(data_dir=tmp_path, nats_url=nats_url)
    code = up(settings, services=(ServiceSpec("broken", "services.no_such_service"),))
    assert code == 1
    assert "No module named" in (tmp_path / "logs" / "broken.log").read_text()


@pytest.mark.parametrize(
    ("argv", "needle"), [(["cell", "show", "nowhere"], "no built-in cell"), (["bench", "nope"], "unknown benchmark")]
)
def test_cli_reports_bad_arguments(argv: list[str], needle: str) -> None:
    out = subprocess.run([sys.executable, "-m", "services.cli", *argv], cwd=REPO, capture_output=True, text=True)
    assert out.returncode == 2
    assert needle in out.stderr


def test_cli_shows_a_validated_cell() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "cell", "show", "aramis"], cwd=REPO, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    cell = json.loads(out.stdout)
    assert cell["name"] == "aramis" and len(cell["arms"]) == 4
