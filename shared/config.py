"""Settings shared by every service (pydantic-settings).

One data directory holds everything a running system writes: the SQLite
store, the embedded NATS server's JetStream storage and the logs. Every field is read
from an ``ARAMIS_*`` environment variable, so a launcher sets the common ones
once for every process it starts; a service subclasses
:class:`ServiceSettings` and names its own fields after itself
(``frontend_port`` is ``ARAMIS_FRONTEND_PORT``).

Settings are built in a service's lifespan, never at import, so tests can
override them.
"""

from __future__ import annotations

import os
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_CELL = "aramis"


def default_data_dir() -> Path:
    """``$XDG_DATA_HOME/aramis`` or ``~/.local/share/aramis``."""
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "aramis"


class ServiceSettings(BaseSettings):
    """Fields every service reads; subclass to add a service's own ``<service>_*`` fields."""

    model_config = SettingsConfigDict(env_prefix="ARAMIS_", extra="ignore")

    data_dir: Path = Field(default_factory=default_data_dir, description="SQLite file, NATS storage and logs")
    nats_url: str | None = Field(
        default=None, description="NATS server to use; unset starts an embedded nats-server under data_dir"
    )
    database_url: str | None = Field(
        default=None, description="SQLAlchemy async URL; unset uses SQLite at data_dir/aramis.sqlite3"
    )
    cell: str = Field(default=DEFAULT_CELL, description="built-in cell name or path to a cell TOML file")
    log_level: str = Field(default="INFO")
    realtime_priority: int = Field(
        default=40,
        ge=0,
        le=99,
        description="SCHED_FIFO priority (1-99) for the control loops of the robot gateway and the simulated "
        "cell, where the system allows it (where it does not, they run with ordinary scheduling and the log "
        "says so); 0 = ordinary scheduling (shared.realtime, docs/decisions/0019-real-time-scheduling-where-"
        "permitted.md)",
    )

    @field_validator("data_dir")
    @classmethod
    def _absolute(cls, v: Path) -> Path:
        return v.expanduser().resolve()

    @field_validator("log_level")
    @classmethod
    def _level(cls, v: str) -> str:
        level = v.upper()
        if level not in {"DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"}:
            raise ValueError(f"log_level must be DEBUG, INFO, WARNING, ERROR or CRITICAL, got {v!r}")
        return level

    @property
    def sqlite_path(self) -> Path:
        return self.data_dir / "aramis.sqlite3"

    @property
    def nats_store_dir(self) -> Path:
        return self.data_dir / "nats"

    @property
    def log_dir(self) -> Path:
        return self.data_dir / "logs"

    @property
    def resolved_database_url(self) -> str:
        """The database URL in use: the configured one or the embedded SQLite file."""
        return self.database_url or f"sqlite+aiosqlite:///{self.sqlite_path}"

    def ensure_dirs(self) -> None:
        """Create the data directory layout (idempotent)."""
        for path in (self.data_dir, self.nats_store_dir, self.log_dir):
            path.mkdir(parents=True, exist_ok=True)
