"""``aramis up`` as a subprocess for end-to-end tests: start, wait until alive, stop."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEADLINE = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def get_json(url: str) -> dict[str, object] | None:
    """The JSON body at ``url``, or None when nothing answers."""
    try:
        with urllib.request.urlopen(url, timeout=1.0) as response:
            body: dict[str, object] = json.loads(response.read())
            return body
    except OSError:
        return None


@dataclass
class System:
    proc: subprocess.Popen[bytes]
    port: int
    console: Path
    health: dict[str, object]

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"


@contextmanager
def running_system(data_dir: Path, *, services: set[str]) -> Iterator[System]:
    """Run ``aramis up`` with the embedded default (no ARAMIS_* from the caller's environment)
    until every service in ``services`` reports alive; SIGINT on exit. The exit code is
    left in ``System.proc.returncode``."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARAMIS_")}
    console = data_dir / "console.log"
    with console.open("wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "up", "--data-dir", str(data_dir), "--port", str(port)],
            cwd=REPO,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        end = time.monotonic() + DEADLINE
        while True:
            health = get_json(f"http://127.0.0.1:{port}/api/health")
            entries = health["data"] if health else []
            alive = {e["service"] for e in entries if e["alive"]}  # type: ignore[attr-defined]
            if health is not None and services <= alive:
                break
            if proc.poll() is not None or time.monotonic() > end:
                raise AssertionError(f"services {services - alive} never came alive:\n{console.read_text()}")
            time.sleep(0.1)
        yield System(proc=proc, port=port, console=console, health=health)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise
