"""``aramis up``: start the whole system, one process per service.

The embedded default (ARCHITECTURE.md): when no NATS URL is configured the
launcher starts a local nats-server with JetStream under the data directory,
then every service as ``python -m services.<name>`` with the bus URL and the
data directory in its environment, each logging to ``<data_dir>/logs``.
Ctrl-C or SIGTERM stops the services, then the bus. If a service dies the
launcher stops the rest and exits non-zero: a half-running surgical cell is
worse than a stopped one.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

from shared.bus import EmbeddedNats
from shared.config import ServiceSettings

log = logging.getLogger("aramis.up")


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    module: str
    #: ``(env var of the port, default port, path)`` of an HTTP URL that answers once the
    #: service is ready; the next service starts only then.
    ready: tuple[str, int, str] | None = None


#: The services ``aramis up`` starts, in order.
SERVICES: tuple[ServiceSpec, ...] = (
    # The simulated cell first, and ready: its controllers listen before the gateway dials them.
    ServiceSpec("device_sim", "services.device_sim", ready=("ARAMIS_DEVICE_SIM_PORT", 8090, "/api/status")),
    ServiceSpec("robot_gateway", "services.robot_gateway"),
    ServiceSpec("frontend", "services.frontend"),
    ServiceSpec("skill_learning", "services.skill_learning"),
    ServiceSpec("fluid_worker", "services.fluid_worker"),
)

STOP_TIMEOUT = 10.0
READY_TIMEOUT = 30.0


class _Running:
    def __init__(self, spec: ServiceSpec, proc: subprocess.Popen[bytes], log_path: Path) -> None:
        self.spec = spec
        self.proc = proc
        self.log_path = log_path


def _start(spec: ServiceSpec, env: dict[str, str], log_dir: Path) -> _Running:
    log_path = log_dir / f"{spec.name}.log"
    with log_path.open("ab") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", spec.module],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    log.info("started %s (pid %d), log %s", spec.name, proc.pid, log_path)
    return _Running(spec, proc, log_path)


def _wait_ready(r: _Running, ready: tuple[str, int, str], env: dict[str, str], stop: threading.Event) -> bool:
    """Wait until the service answers its ready URL; False if it died or took longer than READY_TIMEOUT."""
    var, default, path = ready
    url = f"http://127.0.0.1:{env.get(var, default)}{path}"
    deadline = time.monotonic() + READY_TIMEOUT
    while not stop.is_set():
        if r.proc.poll() is not None:
            log.error("%s exited with code %s before it was ready; see %s", r.spec.name, r.proc.returncode, r.log_path)
            return False
        try:
            with urllib.request.urlopen(url, timeout=1.0):
                return True
        except OSError:
            pass
        if time.monotonic() > deadline:
            log.error("%s not ready after %.0f s (%s); see %s", r.spec.name, READY_TIMEOUT, url, r.log_path)
            return False
        stop.wait(0.1)
    return False


def _stop(running: list[_Running]) -> None:
    for r in reversed(running):
        if r.proc.poll() is None:
            r.proc.terminate()
    deadline = time.monotonic() + STOP_TIMEOUT
    for r in reversed(running):
        try:
            r.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop within %.0f s; killing it", r.spec.name, STOP_TIMEOUT)
            r.proc.kill()
            r.proc.wait()


def up(
    settings: ServiceSettings, *, services: tuple[ServiceSpec, ...] = SERVICES, extra_env: dict[str, str] | None = None
) -> int:
    """Run the system until interrupted; returns the process exit code."""
    settings.ensure_dirs()
    stop = threading.Event()

    def _on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    nats: EmbeddedNats | None = None
    running: list[_Running] = []
    code = 0
    try:
        url = settings.nats_url
        if url is None:
            nats = EmbeddedNats(store_dir=settings.nats_store_dir, log_dir=settings.log_dir)
            nats.start()
            url = nats.url
            log.info("embedded nats-server at %s, storage %s", url, settings.nats_store_dir)
        env = dict(os.environ)
        env.update(extra_env or {})
        env["ARAMIS_NATS_URL"] = url
        env["ARAMIS_DATA_DIR"] = str(settings.data_dir)
        env["ARAMIS_CELL"] = settings.cell
        for spec in services:
            running.append(_start(spec, env, settings.log_dir))
            if spec.ready is not None and not _wait_ready(running[-1], spec.ready, env, stop):
                code = 0 if stop.is_set() else 1  # Ctrl-C while waiting is a clean stop
                break
        while code == 0 and not stop.wait(0.2):
            dead = [r for r in running if r.proc.poll() is not None]
            if dead:
                for r in dead:
                    log.error("%s exited with code %s; see %s", r.spec.name, r.proc.returncode, r.log_path)
                code = 1
                break
    finally:
        _stop(running)
        if nats is not None:
            nats.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    log.info("stopped")
    return code
