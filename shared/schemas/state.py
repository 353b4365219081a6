"""CRTK operating states of a manipulator (ARCHITECTURE.md, CRTK vocabulary)."""

from __future__ import annotations

from enum import StrEnum

from pydantic import BaseModel, ConfigDict, Field


class OperatingState(StrEnum):
    DISABLED = "DISABLED"
    ENABLED = "ENABLED"
    PAUSED = "PAUSED"
    FAULT = "FAULT"


class ArmState(BaseModel):
    """Operating state of one arm as published by the gateway."""

    model_config = ConfigDict(extra="forbid")

    arm: str = Field(min_length=1)
    state: OperatingState
    is_homed: bool = False
    is_busy: bool = False
    fault: str | None = Field(default=None, description="why the arm is in FAULT, latched until reset")
    stamp: float = Field(ge=0.0)
