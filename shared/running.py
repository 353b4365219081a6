"""The running system's addresses, kept in its data directory: ``<data_dir>/system.json``.

``aramis up`` writes the file once every service answers and removes it when
it stops; ``aramis status`` prints it, and a client such as ``aramis fluid
generalize --bus`` finds the system's bus there when no ``ARAMIS_NATS_URL``
is set. The file names the launcher's process, so a file left behind by a
launcher that was killed is recognised as stale rather than trusted (its pid
no longer runs, or, where ``/proc`` tells, runs a process started later).
"""

from __future__ import annotations

import os
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from shared.errors import ConfigError

FILE_NAME = "system.json"


class RunningSystem(BaseModel):
    """Where a running system's parts answer."""

    model_config = ConfigDict(extra="forbid")

    pid: int = Field(ge=1, description="process id of the launcher (aramis up)")
    pid_start: int | None = Field(
        default=None, description="the launcher's start, clock ticks after boot (/proc), to tell a reused pid"
    )
    started: float = Field(ge=0.0, description="when every service answered, seconds since the Unix epoch")
    ui: str = Field(description="URL of the web UI (the frontend)")
    nats: str = Field(description="URL of the system's NATS server")
    services: dict[str, str | None] = Field(description="service -> its HTTP URL, None for a bus-only service")

    def line(self) -> str:
        """The one line ``aramis up`` prints when the system is ready."""
        parts = [f"UI {self.ui}"]
        parts += [f"{name} {url}" if url else f"{name} (bus only)" for name, url in self.services.items()]
        parts.append(f"NATS {self.nats}")
        return "ARAMIS ready: " + " | ".join(parts)


def system_file(data_dir: Path) -> Path:
    return data_dir / FILE_NAME


def write_running(data_dir: Path, system: RunningSystem) -> Path:
    """Write the file atomically (a reader never sees half of it)."""
    path = system_file(data_dir)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(system.model_dump_json(indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def remove_running(data_dir: Path, pid: int) -> None:
    """Remove the file if it is still the one launcher ``pid`` wrote."""
    path = system_file(data_dir)
    try:
        current = RunningSystem.model_validate_json(path.read_text(encoding="utf-8"))
    except (OSError, ValidationError):
        return
    if current.pid == pid:
        path.unlink(missing_ok=True)


def process_start(pid: int) -> int | None:
    """When process ``pid`` started, in clock ticks after boot (``/proc/<pid>/stat``); None where unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # Field 22; the command name (field 2) is in parentheses and may hold spaces.
    return int(stat[stat.rindex(")") + 2 :].split()[19])


def _alive(system: RunningSystem) -> bool:
    try:
        os.kill(system.pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, another user's
    return system.pid_start is None or process_start(system.pid) in {None, system.pid_start}


def read_running(data_dir: Path) -> RunningSystem:
    """The system running from ``data_dir``; :class:`ConfigError` saying why when none is."""
    path = system_file(data_dir)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(
            f"no running system in {data_dir} (no {FILE_NAME}; start one with ./dev up or aramis up)", field="data_dir"
        ) from None
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror}", field="data_dir") from exc
    try:
        system = RunningSystem.model_validate_json(text)
    except ValidationError as exc:
        raise ConfigError(f"{path} is not a system file: {exc.errors()[0]['msg']}", field="data_dir") from None
    if not _alive(system):
        raise ConfigError(
            f"no running system in {data_dir}: {path} names launcher pid {system.pid}, which is no longer running",
            field="data_dir",
        )
    return system
