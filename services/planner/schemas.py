"""The planner's request and answer bodies: key-frames, trajectories, plans, violations, runs (thesis 3.4.4).

A trajectory is one or more arms' key-frame lists on a common clock (times in s from the trajectory's start). A
key-frame is either a joint vector (the robot's joints, optionally the instrument's roll, wrist, yaw and jaw) or a
tip pose: the virtual instrument point V in the basis frame ``"0"`` with its jaw, as the gateway's ``move_cp``
takes it. Each arm's list is interpolated in one ``space``: ``"pose"`` (the tip through the port, then the trocar
and robot inverse kinematics at every sample) or ``"joint"``; a key-frame of the other kind is converted to it
(forward kinematics from joints to a pose, inverse kinematics from a pose to joints).
"""

from __future__ import annotations

from enum import StrEnum
from typing import Literal, Self

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from shared.schemas.geometry import FiniteVector, Pose
from shared.schemas.numbers import JsonFloat

#: The longest trajectory the planner samples, s: 20 000 samples per arm at 3 ms.
MAX_DURATION = 60.0
#: Key-frames per arm at most.
MAX_KEYFRAMES = 200


class Interpolation(StrEnum):
    """``tcb``: Hermite non-stop through every key-frame (eqs. 3.9-3.18); ``stop``: straight segments with the
    sigmoid acceleration and deceleration of eq. 3.8, at rest at each key-frame."""

    TCB = "tcb"
    STOP = "stop"


class Space(StrEnum):
    POSE = "pose"
    JOINT = "joint"


class Keyframe(BaseModel):
    """One key-frame of an arm: its time and either ``joints`` or ``pose``."""

    model_config = ConfigDict(extra="forbid")

    time: JsonFloat = Field(ge=0.0, le=MAX_DURATION, allow_inf_nan=False, description="s from the start")
    joints: FiniteVector | None = Field(default=None, min_length=6, max_length=6, description="robot joints, rad")
    instrument: FiniteVector | None = Field(
        default=None,
        min_length=4,
        max_length=4,
        description="with joints: roll, wrist, yaw, jaw of the instrument, rad",
    )
    pose: Pose | None = Field(default=None, description="tip (virtual instrument point V) in frame '0'")
    jaw: JsonFloat | None = Field(default=None, allow_inf_nan=False, description="with pose: jaw opening, rad")
    tension: JsonFloat = Field(default=0.0, ge=-1.0, le=1.0, allow_inf_nan=False, description="TCB tension")
    continuity: JsonFloat = Field(default=0.0, ge=-1.0, le=1.0, allow_inf_nan=False, description="TCB continuity")
    bias: JsonFloat = Field(default=0.0, ge=-1.0, le=1.0, allow_inf_nan=False, description="TCB bias")
    ease_in: JsonFloat | None = Field(
        default=None,
        gt=0.0,
        allow_inf_nan=False,
        description="stop mode: acceleration time ta of the segment that starts here, s (default: a third of it)",
    )
    ease_out: JsonFloat | None = Field(
        default=None,
        gt=0.0,
        allow_inf_nan=False,
        description="stop mode: deceleration time td of the segment that starts here, s (default: a third of it)",
    )
    steepness: JsonFloat = Field(
        default=6.0, gt=0.0, le=50.0, allow_inf_nan=False, description="stop mode: n of eq. 3.8 for that segment"
    )

    @model_validator(mode="after")
    def _one_kind(self) -> Self:
        if (self.joints is None) == (self.pose is None):
            raise ValueError("a key-frame has either joints or pose, not both and not neither")
        if self.instrument is not None and self.joints is None:
            raise ValueError("instrument joints go with joints; a pose key-frame takes jaw")
        if self.jaw is not None and self.pose is None:
            raise ValueError("jaw goes with pose; a joint key-frame takes instrument (its 4th value is the jaw)")
        if self.pose is not None and self.pose.frame != "0":
            raise ValueError(f"pose.frame must be '0' (the basis frame), got {self.pose.frame!r}")
        return self


class ArmTrack(BaseModel):
    """The key-frames of one arm, in time order."""

    model_config = ConfigDict(extra="forbid")

    arm: str = Field(min_length=1, max_length=64)
    space: Space = Field(default=Space.POSE, description="what is interpolated: the tip pose or the joints")
    keyframes: list[Keyframe] = Field(min_length=2, max_length=MAX_KEYFRAMES)


class TrajectoryDefinition(BaseModel):
    """What is planned: the interpolation and every arm's key-frames."""

    model_config = ConfigDict(extra="forbid")

    interpolation: Interpolation = Interpolation.TCB
    tracks: list[ArmTrack] = Field(min_length=1, max_length=8)

    @field_validator("tracks")
    @classmethod
    def _distinct_arms(cls, tracks: list[ArmTrack]) -> list[ArmTrack]:
        seen: set[str] = set()
        for track in tracks:
            if track.arm in seen:
                raise ValueError(f"arm {track.arm!r} has two tracks; one track per arm")
            seen.add(track.arm)
        return tracks


class TrajectoryIn(TrajectoryDefinition):
    """A trajectory to store."""

    name: str = Field(min_length=1, max_length=200)
    description: str = Field(default="", max_length=4000)


class TrajectoryOut(TrajectoryIn):
    id: int
    created: float
    updated: float


class TrajectorySummary(BaseModel):
    id: int
    name: str
    description: str
    interpolation: Interpolation
    arms: list[str]
    keyframes: int
    duration: float
    updated: float


class TrajectoryList(BaseModel):
    data: list[TrajectorySummary]
    total: int


class Violation(BaseModel):
    """Why a planned trajectory may not run: where, which check, and what would let it."""

    arm: str
    check: str = Field(description="ik, joint_limit, velocity, acceleration, instrument, port, collision")
    segment: tuple[int, int] = Field(description="the key-frames before and after the sample (indices)")
    index: int = Field(description="the sample, at the gateway's period from the start")
    time: float = Field(description="s from the trajectory's start")
    message: str
    joint: int | None = None
    needed_duration: float | None = Field(
        default=None,
        description="velocity or acceleration: the segment's duration that would keep within the limits, s",
    )


class ArmPreview(BaseModel):
    arm: str
    joints: list[list[float]] = Field(description="robot joints at every preview time, rad")
    instrument: list[list[float]] | None = Field(description="roll, wrist, yaw, jaw at every preview time, rad")
    tip: list[list[float]] | None = Field(description="tip position in frame 0 at every preview time, m")
    keyframe_times: list[float]


class PlanOut(BaseModel):
    """A plan's outcome: feasible or not, its numbers, and the preview for the 3-D view."""

    feasible: bool
    duration: float
    period: float
    samples: int
    arms: list[str]
    violations: list[Violation]
    preview_times: list[float]
    preview: list[ArmPreview]
    peak_velocity: dict[str, float] = Field(description="per arm, the largest |joint velocity| / limit")
    peak_acceleration: dict[str, float] = Field(description="per arm, the largest |joint acceleration| / limit")


class RunRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    record: bool = Field(default=False, description="record the run as a data set")
    dataset_name: str | None = Field(default=None, max_length=200, description="the data set's name when recorded")


class ReplayRequest(RunRequest):
    dataset: int = Field(ge=1, description="the recorded data set whose joint trajectory is replayed")
    arms: list[str] | None = Field(default=None, description="the arms replayed; default: every arm it recorded")
    start: JsonFloat | None = Field(default=None, ge=0.0, allow_inf_nan=False, description="s into the data set")
    end: JsonFloat | None = Field(default=None, ge=0.0, allow_inf_nan=False, description="s into the data set")


class RunState(StrEnum):
    CHECKING = "checking"
    RUNNING = "running"
    PAUSED = "paused"
    DONE = "done"
    STOPPED = "stopped"
    FAILED = "failed"


class TrackingError(BaseModel):
    """How far the measured tip (or joints, for an arm without an instrument) was from the plan."""

    arm: str
    unit: Literal["mm", "rad"]
    p50: float
    p99: float
    max: float
    samples: int


class RunOut(BaseModel):
    id: int
    trajectory_id: int | None
    kind: Literal["trajectory", "replay"]
    state: RunState
    reason: str | None
    gateway_id: str | None
    started: float
    ended: float | None
    t: float = Field(description="s along the trajectory")
    duration: float
    arms: list[str]
    tracking: list[TrackingError]
    dataset_id: int | None


class RunList(BaseModel):
    data: list[RunOut]
