"""CRTK operating states of a manipulator (docs/conventions.md, "CRTK vocabulary")."""

from __future__ import annotations

from enum import StrEnum
from typing import Literal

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


class CommandRejection(BaseModel):
    """A setpoint or streamed command the gateway refused, published where no one else hears of it.

    ``source`` ``"tick"``: a setpoint of a running stream or move failed a check in the
    control tick (the arm stops under control; a collision stops all arms).
    ``source`` ``"stream"``: a message on the arm's command subject was refused when it
    arrived (invalid, a state refusal or a failed check); nothing moved on it. Refusals
    of REST commands are answered by their HTTP response instead.
    """

    model_config = ConfigDict(extra="forbid")

    arm: str = Field(min_length=1)
    stamp: float = Field(ge=0.0)
    source: Literal["tick", "stream"]
    code: str = Field(description="joint_limit, velocity, acceleration, collision, not_finite, shape, state, invalid")
    reason: str
    field: str | None = None
    joint: int | None = Field(default=None, ge=0)
