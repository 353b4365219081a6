"""Skill-learning settings (``ARAMIS_SKILL_LEARNING_*``)."""

from __future__ import annotations

from pydantic import Field

from shared import topics
from shared.config import ServiceSettings


class SkillLearningSettings(ServiceSettings):
    skill_learning_host: str = Field(default="127.0.0.1")
    skill_learning_port: int = Field(default=8084, ge=0, le=65535, description="0 lets the system pick a port")
    skill_learning_stream: str = Field(default=topics.RECORDING_STREAM, min_length=1, description="JetStream stream")
    skill_learning_consumer: str = Field(default="skill_learning_recorder", min_length=1, description="durable name")
    skill_learning_stream_max_age: float = Field(
        default=24 * 3600.0, gt=0, description="s the stream keeps a message; a recorder down longer loses it"
    )
    skill_learning_stream_max_bytes: int = Field(
        default=8 * 1024**3, gt=0, description="bytes the stream keeps (over an hour of the full-rate cell)"
    )
    skill_learning_fetch_batch: int = Field(default=4000, ge=1, description="messages per JetStream fetch")
    skill_learning_commit_interval: float = Field(
        default=0.5, gt=0, description="s between commits while samples arrive"
    )
    skill_learning_commit_max: int = Field(default=50_000, ge=1, description="messages that force a commit")
    skill_learning_ack_wait: float = Field(default=60.0, gt=0, description="s before JetStream redelivers")
    skill_learning_planner_url: str | None = Field(
        default="http://127.0.0.1:8086",
        description="the planner's REST API, which checks and executes skills (the launcher sets it); null: no skills",
    )
    skill_learning_fluid_timeout: float = Field(
        default=60.0, gt=0, description="s a 2-D primitive may take at the fluid workers, the queue's wait included"
    )
