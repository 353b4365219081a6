"""``aramis up``: start the whole system, one process per service.

The embedded default (docs/architecture.md, "Services and processes"): when no NATS URL is configured
the launcher starts a local nats-server with JetStream under the data
directory, then every service of :data:`services.topology.SERVICES` as
``python -m services.<name>``, in order, with the bus URL, the data
directory, its port and (for the frontend) the other services' addresses in
its environment, each logging to ``<data_dir>/logs``. A port comes from
``ARAMIS_<SERVICE>_PORT`` when set, so a second system on the same machine
needs other ports, another data directory (the embedded NATS server locks
its storage) and another cell file (the simulated controllers' and the CAN
bus's ports). A port that something holds already stops the launcher before
anything starts.

Once every service answers (its ready URL, and a heartbeat from the very
process the launcher started on the frontend's health board, so that a
service of another system never counts) the launcher prints one line with
the UI's URL, each service's URL and the NATS URL, and writes it to
``<data_dir>/system.json`` (:mod:`shared.running`) for ``aramis status`` and
the command-line clients.

Ctrl-C or SIGTERM stops the services, then the bus. If a service dies, or
does not answer within :data:`READY_TIMEOUT`, the launcher stops the rest
and exits non-zero: a half-running surgical cell is worse than a stopped one.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TextIO

from services.healthcheck import http_answers
from services.topology import FRONTEND, SERVICES, Placement, ServiceSpec, local_placement, service_env
from shared.bus import EmbeddedNats
from shared.config import ServiceSettings
from shared.running import RunningSystem, process_start, remove_running, write_running

__all__ = ["READY_TIMEOUT", "SERVICES", "STOP_TIMEOUT", "ServiceSpec", "up"]

log = logging.getLogger("aramis.up")

STOP_TIMEOUT = 10.0
#: Seconds from a service's start until it must answer (the fluid worker starts a process pool).
READY_TIMEOUT = 60.0


class _Running:
    def __init__(self, spec: ServiceSpec, proc: subprocess.Popen[bytes], log_path: Path) -> None:
        self.spec = spec
        self.proc = proc
        self.log_path = log_path


def _start(spec: ServiceSpec, env: dict[str, str], log_dir: Path) -> _Running:
    log_path = log_dir / f"{spec.name}.log"
    with log_path.open("ab") as out:
        proc = subprocess.Popen(
            spec.command(sys.executable),
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
    log.info("started %s (pid %d), log %s", spec.name, proc.pid, log_path)
    return _Running(spec, proc, log_path)


def _heartbeats(placement: Placement, services: tuple[ServiceSpec, ...]) -> dict[str, int] | None:
    """Service -> pid of the heartbeats the frontend's health board shows alive; None without a board."""
    frontend = next((s for s in services if s.name == FRONTEND), None)
    url = placement.url(frontend) if frontend is not None else None
    if url is None:
        return None
    try:
        with urllib.request.urlopen(f"{url}/api/health", timeout=1.0) as response:
            health = json.loads(response.read())
    except (OSError, ValueError):
        return {}
    entries = health.get("data", []) if isinstance(health, dict) else []
    return {str(e["service"]): int(e["pid"]) for e in entries if isinstance(e, dict) and e.get("alive")}


def _not_answering(
    running: list[_Running], placement: Placement, services: tuple[ServiceSpec, ...], *, board: bool
) -> list[str]:
    """The services of ``running`` that do not answer yet.

    An HTTP service answers its ready URL; with ``board``, every service must
    also have a live heartbeat from the very process the launcher started,
    so that another system's service on the same port or bus never counts.
    """
    beats = _heartbeats(placement, services) if board else None
    waiting = []
    for r in running:
        url = placement.url(r.spec)
        ok = url is None or r.spec.ready is None or http_answers(url + r.spec.ready, timeout=1.0)
        if ok and beats is not None:
            ok = beats.get(r.spec.name) == r.proc.pid
        if not ok:
            waiting.append(r.spec.name)
    return waiting


def _ports_taken(placement: Placement, services: tuple[ServiceSpec, ...]) -> list[str]:
    """The services whose HTTP port something else holds already (a running system, say)."""
    taken = []
    for spec in services:
        if spec.port is None:
            continue
        host = placement.hosts[spec.name]
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as s:
            # As uvicorn binds: a port in TIME_WAIT from an earlier run is free.
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((host, placement.ports[spec.name]))
            except OSError:
                taken.append(f"{spec.name} {host}:{placement.ports[spec.name]} ({spec.port_var})")
    return taken


def _wait(
    running: list[_Running], ready: Callable[[], list[str]], stop: threading.Event, timeout: float = READY_TIMEOUT
) -> bool:
    """Wait until ``ready()`` (the services not answering yet) is empty; False if one died, on timeout or stop."""
    deadline = time.monotonic() + timeout
    while not stop.is_set():
        dead = [r for r in running if r.proc.poll() is not None]
        if dead:
            for r in dead:
                log.error("%s exited with code %s; see %s", r.spec.name, r.proc.returncode, r.log_path)
            return False
        waiting = ready()
        if not waiting:
            return True
        if time.monotonic() > deadline:
            logs = ", ".join(str(r.log_path) for r in running if r.spec.name in waiting)
            log.error("not answering after %.0f s: %s; see %s", timeout, ", ".join(waiting), logs)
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
    settings: ServiceSettings,
    *,
    services: tuple[ServiceSpec, ...] = SERVICES,
    extra_env: dict[str, str] | None = None,
    out: TextIO | None = None,
) -> int:
    """Run the system until interrupted; returns the process exit code. The ready line goes to ``out``
    (standard output by default)."""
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
        base = dict(os.environ)
        base.update(extra_env or {})
        placement = local_placement(base, services)
        taken = _ports_taken(placement, services)
        if taken:
            # Before anything starts: a service that cannot bind would only die later, and until then the
            # other system's service would answer in its place.
            log.error("ports taken (another system running? see aramis status): %s", "; ".join(taken))
            return 1
        url = settings.nats_url
        if url is None:
            nats = EmbeddedNats(store_dir=settings.nats_store_dir, log_dir=settings.log_dir)
            nats.start()
            url = nats.url
            log.info("embedded nats-server at %s, storage %s", url, settings.nats_store_dir)
        common = {
            **base,
            "ARAMIS_NATS_URL": url,
            "ARAMIS_DATA_DIR": str(settings.data_dir),
            "ARAMIS_CELL": settings.cell,
        }
        for spec in services:
            running.append(_start(spec, service_env(spec, placement, common, services=services), settings.log_dir))
            gate = functools.partial(_not_answering, running[-1:], placement, services, board=False)
            if spec.gate and not _wait(running, gate, stop):
                code = 0 if stop.is_set() else 1  # Ctrl-C while waiting is a clean stop
                break
        else:
            # Without the frontend's health board a bus-only service cannot be seen to serve: no ready line.
            board = any(s.name == FRONTEND for s in services)
            if board or all(s.port is not None for s in services):
                everything = functools.partial(_not_answering, running, placement, services, board=board)
                if _wait(running, everything, stop):
                    frontend = next((s for s in services if s.name == FRONTEND), None)
                    system = RunningSystem(
                        pid=os.getpid(),
                        pid_start=process_start(os.getpid()),
                        started=time.time(),
                        ui=f"{placement.url(frontend)}/" if frontend is not None else "",
                        nats=url,
                        services={s.name: placement.url(s) for s in services},
                    )
                    write_running(settings.data_dir, system)
                    print(system.line(), file=out or sys.stdout, flush=True)
                elif not stop.is_set():
                    code = 1
        while code == 0 and not stop.wait(0.2):
            dead = [r for r in running if r.proc.poll() is not None]
            if dead:
                for r in dead:
                    log.error("%s exited with code %s; see %s", r.spec.name, r.proc.returncode, r.log_path)
                code = 1
    finally:
        remove_running(settings.data_dir, os.getpid())
        _stop(running)
        if nats is not None:
            nats.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
    log.info("stopped")
    return code
