"""Service heartbeats, published on ``topics.health(service)``."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ServiceHealth(BaseModel):
    model_config = ConfigDict(extra="forbid")

    service: str = Field(min_length=1)
    pid: int = Field(ge=0)
    host: str = Field(default="", description="host name of the process (a container's own in compose)")
    started: float = Field(ge=0.0, description="process start, seconds since the Unix epoch")
    stamp: float = Field(ge=0.0, description="time of this heartbeat")
    status: str = Field(default="ok", description="'ok' or a short reason the service is degraded")
    detail: dict[str, str] = Field(default_factory=dict)
