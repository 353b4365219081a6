"""``aramis up`` as a subprocess for end-to-end tests: start, wait until alive, stop.

The system a test starts binds only free ports: every service's HTTP port
(``ARAMIS_<SERVICE>_PORT``) and, through a cell file written for the test
(:func:`free_port_cell`), every simulated controller's ports and the CAN
bus's multicast port. So a test system runs beside ``./dev up`` on the same
machine without either one seeing the other's devices.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
import tomllib
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import tomli_w

from services.topology import SERVICES
from shared.cell import CELLS_DIR

REPO = Path(__file__).resolve().parents[1]
DEADLINE = 60.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _free_port_pair(held: list[socket.socket]) -> int:
    """A port free for both TCP and UDP, held (in ``held``) until the caller closes the sockets, so that
    the ports picked for one cell are all different."""
    while True:
        tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        tcp.bind(("127.0.0.1", 0))
        port: int = tcp.getsockname()[1]
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            udp.bind(("", port))
        except OSError:
            tcp.close()
            udp.close()
            continue
        held += [tcp, udp]
        return port


def free_port_cell(directory: Path, cell: str = "aramis") -> tuple[Path, dict[str, Any]]:
    """The built-in ``cell`` written to ``directory`` with every port it names moved to a free one.

    Returns the file and its data. Controller ports (data link, real time,
    program) and the CAN bus's udp_multicast port are free for TCP and UDP
    alike when picked.
    """
    data: dict[str, Any] = tomllib.loads((CELLS_DIR / f"{cell}.toml").read_text(encoding="utf-8"))
    held: list[socket.socket] = []
    try:
        for arm in data["arms"]:
            controller = arm["controller"]
            for key in ("port", "realtime_port", "program_port"):
                if key in controller or (key == "realtime_port" and controller["protocol"] == "melfa-mxt"):
                    controller[key] = _free_port_pair(held)
        data.setdefault("can", {})["port"] = _free_port_pair(held)
    finally:
        for s in held:
            s.close()
    path = directory / f"{cell}-free-ports.toml"
    path.write_bytes(tomli_w.dumps(data).encode("utf-8"))
    return path, data


@contextmanager
def holding(ports: list[tuple[int, int]]) -> Iterator[list[tuple[int, int]]]:
    """Bind each ``(socket type, port)`` that is free on 127.0.0.1 and hold it: a port a test must not use.

    Yields the ones held; those already taken are taken by something else, which is the point. UDP ports are
    bound without SO_REUSEADDR, so a multicast listener (python-can's udp_multicast) cannot join them.
    """
    held: list[tuple[int, int]] = []
    with contextlib.ExitStack() as stack:
        for kind, port in ports:
            s = stack.enter_context(socket.socket(socket.AF_INET, kind))
            try:
                s.bind(("" if kind == socket.SOCK_DGRAM else "127.0.0.1", port))
            except OSError:
                continue
            if kind == socket.SOCK_STREAM:
                s.listen()
            held.append((kind, port))
        yield held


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
    #: The cell the system runs (with its free ports) and each service's port.
    cell: dict[str, Any] = field(default_factory=dict)
    ports: dict[str, int] = field(default_factory=dict)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"


@contextmanager
def running_system(data_dir: Path, *, services: set[str], deadline: float = DEADLINE) -> Iterator[System]:
    """Run ``aramis up`` with the embedded default (no ARAMIS_* from the caller's environment) on free
    ports until it says it is ready and every service in ``services`` reports alive; SIGINT on exit.
    The exit code is left in ``System.proc.returncode``."""
    ports = {s.name: free_port() for s in SERVICES if s.port is not None}
    port = ports["frontend"]
    cell_file, cell = free_port_cell(data_dir)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARAMIS_")}
    env.update({s.port_var: str(ports[s.name]) for s in SERVICES if s.port is not None})
    console = data_dir / "console.log"
    with console.open("wb") as out:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "services.cli",
                "up",
                "--data-dir",
                str(data_dir),
                "--port",
                str(port),
                "--cell",
                str(cell_file),
            ],
            cwd=REPO,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    try:
        end = time.monotonic() + deadline
        while True:
            health = get_json(f"http://127.0.0.1:{port}/api/health")
            entries = health["data"] if health else []
            alive = {e["service"] for e in entries if e["alive"]}  # type: ignore[attr-defined]
            # The launcher's own word that every service answers: the system file it writes then.
            if health is not None and services <= alive and (data_dir / "system.json").exists():
                break
            if proc.poll() is not None or time.monotonic() > end:
                raise AssertionError(f"services {services - alive} never came alive:\n{console.read_text()}")
            time.sleep(0.1)
        yield System(proc=proc, port=port, console=console, health=health, cell=cell, ports=ports)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise


def arm(api: httpx.Client, name: str) -> dict[str, Any]:
    """The gateway's state of arm ``name``, through the frontend."""
    state: dict[str, Any] = api.get(f"/api/robot_gateway/arms/{name}").json()
    return state


def ready(api: httpx.Client, arms: tuple[str, ...], timeout: float = 60.0) -> None:
    """``arms`` ENABLED, homed and at rest, through the frontend; a fault left by a test is reset first."""
    from tests.waiting import poll

    def settled() -> bool:
        ok = True
        for name in arms:
            a = arm(api, name)
            if a["state"] == "FAULT":
                api.post(f"/api/robot_gateway/arms/{name}/reset")
                ok = False
            elif a["state"] == "DISABLED":
                api.post(f"/api/robot_gateway/arms/{name}/enable")
                ok = False
            elif a["state"] == "ENABLED" and not a["is_homed"] and not a["is_busy"]:
                api.post(f"/api/robot_gateway/arms/{name}/home")
                ok = False
            elif not (a["state"] == "ENABLED" and a["is_homed"] and not a["is_busy"] and a["source"] == "hold"):
                ok = False
        return ok

    poll(settled, f"{', '.join(arms)} enabled, homed and at rest", timeout=timeout, interval=0.2)
