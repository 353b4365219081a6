"""The gateway's state as the API shows it: one set of pydantic models, built where the state lives.

The control process builds these models from the arms themselves
(:meth:`~services.robot_gateway.arm.ArmRuntime.status`,
:meth:`~services.robot_gateway.gateway.Gateway.status`); the snapshots and the
command replies carry them over the channel as they are, and the API process
answers with them (``response_model``) and pushes them on ``/ws/state``. There is
no second, dictionary copy of the state to keep in step with the schema: a field
the arm does not fill, or fills with the wrong type, fails in the control
process's own tests.

Cost (timed by hand with ``timeit`` on the development machine, one arm with an
instrument): validating an :class:`ArmStatus` ~20 us, pickling it ~29 us against ~5 us
for the plain dictionary it replaced, unpickling ~36 us against ~9 us. At the
status rate (``robot_gateway_status_rate``, 50 Hz) and four arms that is ~1 % of a
core in each process, which buys one schema.
"""

from __future__ import annotations

from pydantic import BaseModel, Field

from shared.schemas.geometry import Pose


class RejectionStatus(BaseModel):
    """The newest setpoint or command an arm refused (:class:`~shared.safety.checks.Rejection`)."""

    code: str = Field(description="joint_limit, velocity, acceleration, collision, port, state, ...")
    reason: str
    field: str
    joint: int | None = None


class ArmCounters(BaseModel):
    ticks: int = Field(description="control ticks since the start")
    late_ticks: int = Field(description="ticks that started more than a period late")
    writes: int = Field(description="setpoints the controller interface took")
    write_errors: int
    stream_rejections: int = Field(default=0, description="streamed (NATS) commands refused")


class InstrumentStatus(BaseModel):
    joint_names: list[str] = Field(description="roll, wrist, yaw, jaw")
    measured_js: list[float] = Field(description="instrument joints from the drive wheels, rad")
    setpoint_js: list[float] = Field(description="instrument joint setpoint of the newest cycle, rad")
    target_js: list[float] = Field(description="where the instrument joints head, rad")
    drive: str | None = Field(description="lifecycle of the drive interface; null without drives")
    drive_status: str
    drive_fault: str | None
    force_sensor: bool
    tare: list[float] = Field(description="force offset in the gauge frame, N")


class MeasuredCp(BaseModel):
    tip: Pose = Field(description="virtual instrument point V (measured robot and instrument joints)")
    flange: Pose


class MeasuredCf(BaseModel):
    force: list[float] = Field(description="newest force at the instrument in frame '0', N (offset taken off)")
    frame: str
    age: float = Field(description="s since the newest amplifier value arrived")
    saturated: bool
    tare: list[float]


class PortStatus(BaseModel):
    port: str = Field(description="name of the port the instrument passes")
    inserted: bool = Field(description="the instrument's tip is below the port: the port constraint holds")
    distance: float = Field(description="distance of the shaft axis from the port point (measured joints), m")
    depth: float = Field(description="how far the straight instrument's tip lies past the port, m (< 0: above)")
    tolerance: float = Field(description="how far the shaft axis may pass from the port point while inserted, m")


class ArmStatus(BaseModel):
    """State of one arm: CRTK operating state, joints and the newest rejection."""

    arm: str
    state: str = Field(description="DISABLED, ENABLED, PAUSED or FAULT")
    is_homed: bool
    is_busy: bool
    fault: str | None = Field(description="why the arm is in FAULT, latched until reset")
    source: str = Field(description="where the setpoint comes from: hold, stream, move, trajectory or stop")
    joint_names: list[str]
    measured_js: list[float] = Field(description="joint positions the controller reported, rad")
    setpoint_js: list[float] = Field(description="joint setpoint of the newest cycle, rad")
    lifecycle: str = Field(description="lifecycle of the controller interface")
    reading_status: str = Field(description="status of the newest controller reading")
    last_rejection: RejectionStatus | None
    counters: ArmCounters
    last_stream_rejection: str | None = None
    instrument: InstrumentStatus | None = None
    measured_cp: MeasuredCp | None = None
    measured_cf: MeasuredCf | None = None
    port: PortStatus | None = Field(default=None, description="the port constraint; null without an instrument")
    trajectory: str | None = Field(default=None, description="id of the trajectory the arm plays; null otherwise")


class TrajectoryStatus(BaseModel):
    """A planned multi-arm trajectory the gateway plays (:mod:`services.robot_gateway.trajectory`)."""

    id: str = Field(description="t1, t2, ... in the order they started")
    label: str = Field(description="the client's text")
    state: str = Field(description="running, paused, done, stopped or failed")
    t: float = Field(description="where the run is along the trajectory (its clock), s")
    duration: float = Field(description="the trajectory's planned duration, s")
    period: float = Field(description="time between two samples: the control period, s")
    arms: list[str]
    reason: str | None = Field(description="why it stopped or failed, naming the arm")
    started: float = Field(description="Unix time it started")
    ended: float | None = Field(description="Unix time every arm of it stood still at its end; null before")


class SwitchesStatus(BaseModel):
    states: dict[str, bool] = Field(description="foot switch name -> pressed")
    status: str = Field(description="status of the switch box reading (NOT_PRESENT in simulation only)")
    emergency_stop: bool


class GatewayStatus(BaseModel):
    """The whole gateway: what ``/ws/state`` pushes (with the online control and the control process)."""

    arms: list[ArmStatus]
    switches: SwitchesStatus
    collision: bool = Field(description="setpoints are checked against the whole-cell collision model")
    last_stop: str | None = Field(default=None, description="the newest stop of every arm, and why")
    last_tare: str | None = Field(default=None, description="the newest force offset reset")
    dropped: dict[str, int] = Field(
        default_factory=dict,
        description="outbox: samples lost while nobody took them; samples, status: messages not sent while "
        "the API process did not keep up",
    )

    def arm(self, name: str) -> ArmStatus | None:
        """The state of the arm ``name``, None if the snapshot has none."""
        for status in self.arms:
            if status.arm == name:
                return status
        return None
