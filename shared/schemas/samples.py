"""Sample messages the gateway and haptics publish, and the recording requests (thesis 3.4.1).

"During operation, all parameters of the system (postures, forces, switch
states etc.) can be recorded" (thesis 3.4.1): these are the messages that
carry them on the bus. They are published on the subjects of
:mod:`shared.topics` whether or not a recording runs; the recording stream
(``topics.RECORDING_STREAM``) captures them and the skill-learning recorder
files them into the trajectory store.

One message per sample and per source, with the source's own time stamp
(seconds since the Unix epoch), except for forces: a GSV3CAN amplifier sends
1220 values per second (thesis 2.2), more than one per control cycle, so the
gateway forwards the readings a control cycle collected in one
:class:`ForceSample` (``stamps`` and ``force`` of equal length). That keeps
the message rate of the cell at one message per source and cycle.

Choices made here:

* Joint values in rad (prismatic joints in m), poses as :class:`Pose` in
  frame ``"0"`` (the basis frame, thesis 3.3.3), forces in N.
* ``instrument`` are the instrument's own joints (shaft rotation, wrist,
  yaw; thesis 3.3.4) and ``jaw`` the jaw opening angle; the gripper state
  (closed or open, the event "gripper state changed" of thesis 5.7.1) is a
  message of its own, published when it changes.
* Every message names its source (``arm``, ``master``, ``switch``) as well as
  carrying it in the subject, so a message stands on its own in an export.
"""

from __future__ import annotations

from typing import Annotated, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from shared.schemas.geometry import FiniteVector, Pose
from shared.schemas.numbers import JsonFloat, JsonInt32

Stamp = Annotated[JsonFloat, Field(ge=0.0, allow_inf_nan=False, description="seconds since the Unix epoch")]
Vector3 = Annotated[FiniteVector, Field(min_length=3, max_length=3)]


class ArmJointSample(BaseModel):
    """Joints of one arm in one control cycle, on ``topics.arm_measured_js(arm)``."""

    model_config = ConfigDict(extra="forbid")

    arm: str = Field(min_length=1)
    stamp: Stamp
    setpoint: FiniteVector = Field(min_length=1, description="joint setpoint sent in this cycle, rad or m")
    measured: FiniteVector = Field(min_length=1, description="joint positions the controller reported, rad or m")
    instrument: FiniteVector = Field(default_factory=list, description="instrument joints (rotation, wrist, yaw), rad")
    jaw: float = Field(default=0.0, allow_inf_nan=False, description="jaw opening, rad")
    tick: int | None = Field(
        default=None,
        ge=0,
        description="the arm's control tick that wrote the setpoint: each tick advances the setpoint's source by one "
        "control period, whatever the stamps' jitter, so a replay goes by it",
    )

    @model_validator(mode="after")
    def _lengths(self) -> Self:
        if len(self.setpoint) != len(self.measured):
            raise ValueError(f"setpoint has {len(self.setpoint)} joints, measured {len(self.measured)}")
        return self


class ArmPoseSample(BaseModel):
    """Tip and flange pose of one arm in one control cycle, on ``topics.arm_measured_cp(arm)``."""

    model_config = ConfigDict(extra="forbid")

    arm: str = Field(min_length=1)
    stamp: Stamp
    tip: Pose = Field(description="instrument tip in frame 0")
    flange: Pose = Field(description="robot flange in frame 0")


class ForceSample(BaseModel):
    """Force readings of one arm's amplifier collected in one cycle, on ``topics.arm_measured_cf(arm)``."""

    model_config = ConfigDict(extra="forbid")

    arm: str = Field(min_length=1)
    stamps: list[Stamp] = Field(min_length=1, description="time of each reading")
    force: list[Vector3] = Field(min_length=1, description="force at the instrument tip per reading, N")

    @model_validator(mode="after")
    def _lengths(self) -> Self:
        if len(self.stamps) != len(self.force):
            raise ValueError(f"stamps has {len(self.stamps)} entries, force {len(self.force)}")
        return self


class GripperSample(BaseModel):
    """Gripper state of one arm's instrument, on ``topics.arm_gripper(arm)`` when it changes."""

    model_config = ConfigDict(extra="forbid")

    arm: str = Field(min_length=1)
    stamp: Stamp
    closed: bool


class SwitchSample(BaseModel):
    """State of one foot switch, on ``topics.switch_state(switch)`` when it changes."""

    model_config = ConfigDict(extra="forbid")

    switch: str = Field(min_length=1)
    stamp: Stamp
    pressed: bool


class MasterPoseSample(BaseModel):
    """Stylus pose of one master (PHANToM) at 1 kHz, on ``topics.master_pose(master)``."""

    model_config = ConfigDict(extra="forbid")

    master: str = Field(min_length=1)
    stamp: Stamp
    pose: Pose = Field(description="stylus pose in frame 0")
    button: bool = Field(default=False, description="stylus button pressed")


class MasterForceSample(BaseModel):
    """Force rendered on one master, on ``topics.master_force(master)``."""

    model_config = ConfigDict(extra="forbid")

    master: str = Field(min_length=1)
    stamp: Stamp
    force: Vector3 = Field(description="N, in frame 0")


# --- recording requests (NATS request/reply and REST bodies) --------------------------------------------------------


class RecordingStart(BaseModel):
    """Start a recording into a new data set (the "Write Data" box of the online GUI, thesis 3.4.1)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=200, description="name of the data set, unique")
    program: str = Field(default="", max_length=200, description="online-control program, e.g. '2 arms: manual'")
    operator: str = Field(default="", max_length=200)
    notes: str = Field(default="")


class RecordingStop(BaseModel):
    model_config = ConfigDict(extra="forbid")

    wait: JsonFloat = Field(default=10.0, ge=0.0, le=120.0, description="s to wait until every sample is stored")


class ActivityAnnotation(BaseModel):
    """The "Current Activity" box (thesis 3.4.1): an integer code with its label from ``stamp`` on."""

    model_config = ConfigDict(extra="forbid")

    code: JsonInt32 = Field(description="stored in an INTEGER column: 32 bits")
    label: str = Field(default="", max_length=200)
    stamp: Stamp | None = Field(default=None, description="when the activity began; unset means now")


class RecordingStatus(BaseModel):
    """Reply to the recording requests and body of ``GET /api/recording``."""

    model_config = ConfigDict(extra="forbid")

    ok: bool = True
    error: str | None = Field(default=None, description="why the request was refused")
    recording: bool = False
    dataset_id: int | None = None
    name: str | None = None
    samples: int = Field(default=0, description="samples stored in the data set so far")
