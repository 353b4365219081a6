"""`aramis up` end to end: embedded bus, services as processes, clean stop."""

from __future__ import annotations

import io
import json
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.launcher import ServiceSpec, up
from services.topology import SERVICES, local_placement
from shared.bus import nats_reachable
from shared.cell import CanBusConfig, load_cell
from shared.config import ServiceSettings
from shared.errors import ConfigError
from shared.running import RunningSystem, process_start, read_running
from tests.system import REPO, get_json, holding, running_system


@pytest.fixture
def default_ports_taken() -> Iterator[None]:
    """Every fixed port of the embedded default taken, as a running ``./dev up`` takes them: the services'
    HTTP ports, the built-in cell's controller ports and its CAN bus's multicast port. Those still free are
    held for the test; the others are taken already (by a running system beside the suite, say)."""
    ports = [(socket.SOCK_STREAM, s.port) for s in SERVICES if s.port is not None]
    for arm in load_cell("aramis").arms:
        ports.append((socket.SOCK_STREAM, arm.controller.port))
        if arm.controller.realtime_port is not None:
            ports.append((socket.SOCK_DGRAM, arm.controller.realtime_port))
    ports.append((socket.SOCK_DGRAM, CanBusConfig().port))
    with holding(ports):
        yield


@pytest.mark.usefixtures("default_ports_taken")
def test_up_starts_the_embedded_system_and_stops_it_cleanly(tmp_path: Path) -> None:
    with running_system(tmp_path, services={"frontend", "skill_learning", "device_sim", "robot_gateway"}) as system:
        bus_url = str(system.health["bus"])
        # The embedded default: a nats-server of our own, not the one on 4222.
        assert bus_url.startswith("nats://127.0.0.1:") and not bus_url.endswith(":4222")
        assert nats_reachable(bus_url)
        assert (tmp_path / "logs" / "frontend.log").exists()
        assert (tmp_path / "nats").is_dir()
        # Every service's API from the one origin of the frontend.
        datasets = get_json(f"{system.url}/api/skill_learning/datasets")
        assert datasets is not None and datasets["count"] == 0
        # The simulated cell of the embedded default: the configured controllers, listening.
        sim = get_json(f"{system.url}/api/device_sim/status")
        assert sim is not None and sim["cell"] == "aramis"
        assert {"arm1.controller", "arm4.controller", "switches"} <= set(sim["devices"])  # type: ignore[arg-type]
        arm1 = next(a for a in system.cell["arms"] if a["name"] == "arm1")
        with socket.create_connection(("127.0.0.1", arm1["controller"]["port"]), timeout=2.0) as link:
            link.sendall(b"1;1;STATE\r")
            assert link.recv(256).startswith(b"QoK")
        # The gateway reached every simulated controller: its arms wait DISABLED, none in FAULT.
        arms = get_json(f"{system.url}/api/robot_gateway/arms")
        assert arms is not None and arms["count"] == 4
        assert {a["state"] for a in arms["data"]} == {"DISABLED"}  # type: ignore[attr-defined, index]
        assert {a["lifecycle"] for a in arms["data"]} == {"inactive"}  # type: ignore[attr-defined, index]
        assert read_running(tmp_path).ui == f"{system.url}/"
    assert system.proc.returncode == 0
    assert not nats_reachable(bus_url)
    assert get_json(f"{system.url}/api/health") is None
    # Stopped: the system file is gone and status says so.
    assert not (tmp_path / "system.json").exists()
    status = subprocess.run(
        [sys.executable, "-m", "services.cli", "status", "--data-dir", str(tmp_path)],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert status.returncode == 1 and "no running system" in status.stderr


def test_status_refuses_a_system_file_whose_launcher_is_gone(tmp_path: Path) -> None:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = RunningSystem(pid=dead.pid, started=0.0, ui="http://127.0.0.1:1/", nats="nats://127.0.0.1:1", services={})
    (tmp_path / "system.json").write_text(stale.model_dump_json())
    with pytest.raises(ConfigError, match="no longer running"):
        read_running(tmp_path)
    # A pid in use again, by a process that started after the launcher (after a reboot, say): stale too.
    me = process_start(os.getpid())
    if me is not None:
        reused = stale.model_copy(update={"pid": os.getpid(), "pid_start": me - 1})
        (tmp_path / "system.json").write_text(reused.model_dump_json())
        with pytest.raises(ConfigError, match="no longer running"):
            read_running(tmp_path)
        current = reused.model_copy(update={"pid_start": me})
        (tmp_path / "system.json").write_text(current.model_dump_json())
        assert read_running(tmp_path) == current


def test_up_starts_nothing_when_a_port_is_taken(tmp_path: Path, nats_url: str) -> None:
    settings = ServiceSettings(data_dir=tmp_path, nats_url=nats_url)
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        services = (ServiceSpec("sim", "services.no_such_service", port=port, ready="/", gate=True),)
        out = io.StringIO()
        assert up(settings, services=services, out=out) == 1
    assert out.getvalue() == ""
    assert not (tmp_path / "logs" / "sim.log").exists(), "nothing may start"


def test_placement_follows_the_hosts_and_ports_the_environment_sets() -> None:
    env = {"ARAMIS_FRONTEND_HOST": "0.0.0.0", "ARAMIS_ROBOT_GATEWAY_HOST": "127.0.0.2", "ARAMIS_DEVICE_SIM_HOST": "::"}
    env["ARAMIS_ROBOT_GATEWAY_PORT"] = "9082"
    placement = local_placement(env)
    frontend, gateway, sim = (
        next(s for s in SERVICES if s.name == n) for n in ("frontend", "robot_gateway", "device_sim")
    )
    assert placement.url(frontend) == "http://127.0.0.1:8080"
    assert placement.url(gateway) == "http://127.0.0.2:9082"
    assert placement.url(sim) == "http://[::1]:8090"
    with pytest.raises(ConfigError, match="ARAMIS_ROBOT_GATEWAY_PORT"):
        local_placement({"ARAMIS_ROBOT_GATEWAY_PORT": "eighty"})
    with pytest.raises(ConfigError, match="1-65535"):
        local_placement({"ARAMIS_ROBOT_GATEWAY_PORT": "70000"})


def test_up_stops_everything_when_a_service_dies(tmp_path: Path, nats_url: str) -> None:
    settings = ServiceSettings(data_dir=tmp_path, nats_url=nats_url)
    out = io.StringIO()
    code = up(settings, services=(ServiceSpec("broken", "services.no_such_service"),), out=out)
    assert code == 1
    # A bus-only service without the frontend's health board cannot be seen to serve: never called ready.
    assert out.getvalue() == "" and not (tmp_path / "system.json").exists()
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


def test_up_does_not_start_the_rest_when_a_service_never_gets_ready(tmp_path: Path, nats_url: str) -> None:
    settings = ServiceSettings(data_dir=tmp_path, nats_url=nats_url)
    services = (
        ServiceSpec("broken", "services.no_such_service", port=9, ready="/", gate=True),
        ServiceSpec("after", "services.no_such_service_either"),
    )
    out = io.StringIO()
    assert up(settings, services=services, out=out) == 1
    assert out.getvalue() == ""  # never ready, so no ready line
    assert "No module named" in (tmp_path / "logs" / "broken.log").read_text()
    assert not (tmp_path / "logs" / "after.log").exists()
