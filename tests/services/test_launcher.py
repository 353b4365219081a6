"""`aramis up` end to end: embedded bus, services as processes, clean stop."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from services.launcher import ServiceSpec, up
from shared.bus import nats_reachable
from shared.config import ServiceSettings
from tests.system import REPO, get_json, running_system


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
        with socket.create_connection(("127.0.0.1", 10001), timeout=2.0) as link:
            link.sendall(b"1;1;STATE\r")
            assert link.recv(256).startswith(b"QoK")
        # The gateway reached every simulated controller: its arms wait DISABLED, none in FAULT.
        arms = get_json(f"{system.url}/api/robot_gateway/arms")
        assert arms is not None and arms["count"] == 4
        assert {a["state"] for a in arms["data"]} == {"DISABLED"}  # type: ignore[attr-defined, index]
        assert {a["lifecycle"] for a in arms["data"]} == {"inactive"}  # type: ignore[attr-defined, index]
    assert system.proc.returncode == 0
    assert not nats_reachable(bus_url)
    assert get_json(f"{system.url}/api/health") is None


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


def test_up_does_not_start_the_rest_when_a_service_never_gets_ready(tmp_path: Path, nats_url: str) -> None:
    settings = ServiceSettings(data_dir=tmp_path, nats_url=nats_url)
    services = (
        ServiceSpec("broken", "services.no_such_service", ready=("ARAMIS_NO_SUCH_PORT", 9, "/")),
        ServiceSpec("after", "services.no_such_service_either"),
    )
    assert up(settings, services=services) == 1
    assert "No module named" in (tmp_path / "logs" / "broken.log").read_text()
    assert not (tmp_path / "logs" / "after.log").exists()
