"""Planner settings (``ARAMIS_PLANNER_*``)."""

from __future__ import annotations

from pydantic import Field

from shared.config import ServiceSettings


class PlannerSettings(ServiceSettings):
    planner_host: str = Field(default="127.0.0.1", description="address of the REST API")
    planner_port: int = Field(default=8086, ge=0, le=65535, description="API port; 0 picks one")
    planner_gateway_url: str = Field(
        default="http://127.0.0.1:8082", description="the robot gateway's REST API (the launcher sets it)"
    )
    planner_period: float = Field(
        default=0.003, gt=0.0005, le=0.1, description="the gateway's control period the plans are sampled at, s"
    )
    planner_preview_rate: float = Field(
        default=50.0, gt=0.0, le=1000.0, description="samples per second of a plan's preview for the 3-D view"
    )
    planner_poll_interval: float = Field(
        default=0.05, gt=0.0, le=5.0, description="s between the planner's reads of a running trajectory's state"
    )
    planner_schema_wait: float = Field(
        default=120.0, gt=0.0, description="s the planner waits at start for the store's schema to reach head"
    )
    planner_skill_learning_url: str | None = Field(
        default="http://127.0.0.1:8084", description="the skill-learning REST API, for replays of data sets"
    )
