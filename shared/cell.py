"""Cell configuration: which arms, instruments, ports and masters a cell has.

A cell is described in a TOML file (the built-in ones are ``shared/cells/*.toml``:
``aramis``, the four ceiling-mounted MELFA RV-6SL arms of thesis 2.3, and
``endopar``, the two floor-mounted KUKA KR6/2 arms and the camera arm of
thesis 2.2) and validated here; every error names the field it is about
(``arms[2].instrument.shaft_length: ...``).

Units are SI. Because people write these files, any angle field may instead be
given in degrees with a ``_deg`` suffix (``joint_limits_deg``,
``euler_zyx_deg``); it is converted on load, and giving both forms is an
error. Poses are in the basis frame 0 (thesis 3.3.3: Coin orientation, y up,
origin at the bottom of the operating table). A robot's ``mount`` is the pose
of its Coin-oriented mount frame R' (thesis A.1), so an upright floor robot has
the identity orientation and a ceiling robot is turned 180 degrees about x.

Each arm may carry a ``collision`` table (thesis 3.2): the safety margin of the
wrist box, per-link box overrides (``links.link3 = { lo = [...], hi = [...] }``,
in the link's DH frame) and the instrument's shaft and drive-box sizes. The
per-model default boxes live in ``cells/models/<model>.toml`` and are read by
:mod:`shared.collision.models`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import replace
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Self

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from shared.errors import ConfigError, NotFound
from shared.kinematics.calibration import base_from_mount
from shared.kinematics.chain import (
    DEFAULT_PORT_TOLERANCE,
    ArmKinematics,
    arm_joints_from_instrument_pose,
    straight_instrument_pose,
)
from shared.kinematics.phantom import PhantomGeometry
from shared.kinematics.robots import ROBOT_MODELS, Branch, RobotModel
from shared.kinematics.transforms import FloatArray, matrix_from_euler_zyx, transform_from
from shared.kinematics.trocar import InstrumentGeometry

CELLS_DIR = Path(__file__).parent / "cells"

#: An arm without ``max_joint_jerk`` gets ``max_joint_acceleration / DEFAULT_JERK_TIME`` (1/s³): its acceleration
#: builds up in 50 ms, which keeps the point-to-point moves within 2 % of the acceleration-limited duration on
#: average (services.robot_gateway.core.p2p has the numbers).
DEFAULT_JERK_TIME = 0.05


def _finite(values: list[float]) -> list[float]:
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise ValueError(f"element {i} is not finite")
    return values


Vec3 = Annotated[list[float], Field(min_length=3, max_length=3), AfterValidator(_finite)]
Vec6 = Annotated[list[float], Field(min_length=6, max_length=6), AfterValidator(_finite)]
Interval = Annotated[list[float], Field(min_length=2, max_length=2), AfterValidator(_finite)]
Name = Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_-]+$")]


def _degrees_to_radians(value: Any) -> Any:
    if isinstance(value, list):
        return [_degrees_to_radians(v) for v in value]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return math.radians(value)
    return value


class _Model(BaseModel):
    """Base: no unknown keys, and ``<field>_deg`` accepted for angle fields."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Fields that may be written in degrees as ``<name>_deg``.
    _angle_fields: ClassVar[frozenset[str]] = frozenset()

    @model_validator(mode="before")
    @classmethod
    def _accept_degrees(cls, data: Any) -> Any:
        if not isinstance(data, Mapping):
            return data
        out = dict(data)
        for key in list(out):
            if not key.endswith("_deg"):
                continue
            base = key[: -len("_deg")]
            if base not in cls._angle_fields:
                continue
            if base in out:
                raise ValueError(f"give either {base} or {key}, not both")
            out[base] = _degrees_to_radians(out.pop(key))
        return out


def _ordered(name: str, interval: list[float], *, allow_equal: bool = False) -> None:
    if interval[0] > interval[1] or (interval[0] == interval[1] and not allow_equal):
        relation = "<=" if allow_equal else "<"
        raise ValueError(f"{name} must be [lower, upper] with lower {relation} upper, got {interval}")


class MountConfig(_Model):
    """Pose of a device's mount frame in the basis frame 0."""

    _angle_fields: ClassVar[frozenset[str]] = frozenset({"euler_zyx"})

    position: Vec3 = Field(description="m, basis frame")
    euler_zyx: Vec3 = Field(default=[0.0, 0.0, 0.0], description="Z-Y-X Euler angles, rad")

    def matrix(self) -> FloatArray:
        return transform_from(matrix_from_euler_zyx(*self.euler_zyx), np.asarray(self.position))


class ControllerConfig(_Model):
    """Where the arm's controller listens (the simulator or the real machine)."""

    protocol: Literal["melfa-mxt", "kuka-rsi", "staubli-val3"]
    host: str = "127.0.0.1"
    port: int = Field(ge=1, le=65535, description="command / data-link port")
    realtime_port: int | None = Field(default=None, ge=1, le=65535, description="real-time (UDP) port")
    program_port: int | None = Field(
        default=None, ge=1, le=65535, description="KUKA: TCP program server that starts and stops RSI"
    )


Vec2 = Annotated[list[float], Field(min_length=2, max_length=2), AfterValidator(_finite)]
CanNode = Annotated[int, Field(ge=1, le=127, description="CAN node id")]


class CanBusConfig(_Model):
    """The CAN bus of the instrument drives, force amplifiers and foot switches (thesis 2.3).

    ``interface`` and ``channel`` are passed to :func:`can.Bus` unchanged, so any
    python-can interface works (``socketcan`` / ``can0`` in a lab). The default,
    ``udp_multicast``, is python-can's bus that crosses process boundaries on one
    machine without a kernel module: every node is a member of one IPv4 multicast
    group on the loopback host, and every frame reaches every other node, as on a
    real bus.

    On ``udp_multicast`` the frames stay on this machine: ``hop_limit`` (the
    multicast TTL) is 0 unless ``options`` set it. python-can's default of 1 sends
    every frame out of the interface of the default route as well, which makes
    every send slower (see docs/decisions/0004-udp-multicast-stays-on-this-host.md).
    A cell whose simulators run on another machine sets ``options: {hop_limit: 1}``.
    """

    interface: str = "udp_multicast"
    channel: str = "239.74.163.2"
    port: int = Field(default=43113, ge=1, le=65535, description="UDP port of the udp_multicast interface")
    bitrate: int = Field(default=1_000_000, gt=0, description="bit/s, for interfaces that take one")
    options: dict[str, str | int | float | bool] = Field(default_factory=dict, description="extra can.Bus kwargs")

    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`can.Bus`."""
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface == "udp_multicast":
            kwargs["port"] = self.port
            kwargs["hop_limit"] = 0  # this machine only (see the class docstring); options may override
        else:
            kwargs["bitrate"] = self.bitrate
        kwargs.update(self.options)
        return kwargs


class ForceSensorConfig(_Model):
    """Strain gauges on the shaft and their GSV3CAN amplifier (thesis 2.6, 3.3.5).

    ``max_force`` is the force limit: a tared force in frame 0 above it, while
    the arm is enabled, stops the arm under control and latches a FAULT that
    names the force (:mod:`services.robot_gateway.instrument`). The thesis
    sets no limit; the default of 6 N is chosen from its numbers:

    * the GSV3CAN digitises 16 bits (thesis 2.6), which with the default gain
      of 2.5e-4 N per count is +-8.19 N per bridge: a limit must lie below
      that to be measurable in every direction, with room for the force the
      tip gains while the arm brakes, so that the force a fault names is a
      reading and not a saturated value;
    * the PHANToM masters display at most 8.5 N (thesis 2.5), and the
      evaluation fed forces back amplified by two (thesis 4.1): a force above
      about 4 to 8 N is one the surgeon no longer feels in proportion, while
      the forces of suturing and knot tying the system was built to reflect
      (thesis 2.6, 4.1) stay well below that.

    ``None`` switches the check off (a sensor used for recording only).

    ``silent_timeout`` is the force limit's watchdog: while the arm is enabled
    and the limit is on, an amplifier whose newest value is older than this
    stops the arm under control and latches a FAULT, because a force nobody
    measures is a force nobody limits. The default of 0.1 s: a tip pressing at
    a brisk 5 cm/s into the cell's tissue (300 N/m) gains 1.5 N in it, within
    the 2.19 N between the 6 N limit and the 8.19 N the 16-bit amplifier can
    still read; it is also the switch box's fail-safe on the same CAN bus. The
    amplifier sends a value every 0.8 ms (1220 per second).
    """

    _angle_fields: ClassVar[frozenset[str]] = frozenset({"gauge_mount_angle"})

    can_node: CanNode
    gain: Vec2 = Field(default=[2.5e-4, 2.5e-4], description="N per count of the x and y bridges")
    gauge_mount_angle: float = Field(default=0.0, description="x bridge about the shaft at zero roll, rad")
    gauge_distance: float = Field(default=0.03, gt=0, description="gauges before the wrist joint along the shaft, m")
    rate: float = Field(default=1220.0, gt=0, le=1220.0, description="values per second per channel")
    max_force: float | None = Field(
        default=6.0, gt=0, allow_inf_nan=False, description="N: a larger tared force stops the arm, faults it (above)"
    )
    silent_timeout: float = Field(
        default=0.1,
        gt=0,
        le=10.0,
        allow_inf_nan=False,
        description="s: an amplifier silent for longer stops an enabled arm whose force limit is on (above)",
    )


class InstrumentConfig(_Model):
    """A minimally invasive instrument on an arm's flange (thesis 3.3.1)."""

    _angle_fields: ClassVar[frozenset[str]] = frozenset({"roll_limits", "wrist_limits", "yaw_limits", "jaw_limits"})

    kind: str = Field(min_length=1, description="e.g. needle_driver, grasper, scissors, endoscope")
    shaft_length: float = Field(gt=0, description="l: flange to wrist joint L, m")
    wrist_length: float = Field(gt=0, description="w: wrist joint L to finger pivot V, m")
    jaw_length: float = Field(default=0.01, ge=0, description="finger length beyond V, m")
    roll_limits: Interval = Field(default=[-4.5, 4.5])
    wrist_limits: Interval = Field(default=[-1.57, 1.57])
    yaw_limits: Interval = Field(default=[-1.57, 1.57])
    jaw_limits: Interval = Field(default=[0.0, 1.4])
    min_insertion: float = Field(default=0.0, ge=0)
    flange_roll_share: float = Field(default=0.0, ge=0.0, le=1.0)
    drive_node: CanNode | None = Field(default=None, description="CAN node of the four drive wheels")
    max_wheel_velocity: float = Field(default=6.0, gt=0, description="rad/s of each drive wheel")
    force_sensor: ForceSensorConfig | None = None

    @model_validator(mode="after")
    def _limits(self) -> Self:
        for name in ("roll_limits", "wrist_limits", "yaw_limits", "jaw_limits"):
            # A rigid instrument (an endoscope) has zero-width wrist, yaw and jaw ranges.
            _ordered(name, getattr(self, name), allow_equal=True)
        if self.min_insertion >= self.shaft_length:
            raise ValueError("min_insertion must be shorter than shaft_length")
        # The kinematics' own checks (e.g. jaw_limits >= 0) at load time, so that the
        # error carries the instrument's place in the file.
        try:
            self.geometry()
        except ConfigError as exc:
            raise ValueError(exc.message) from exc
        return self

    def geometry(self) -> InstrumentGeometry:
        return InstrumentGeometry(
            shaft_length=self.shaft_length,
            wrist_length=self.wrist_length,
            jaw_length=self.jaw_length,
            roll_limits=(self.roll_limits[0], self.roll_limits[1]),
            wrist_limits=(self.wrist_limits[0], self.wrist_limits[1]),
            yaw_limits=(self.yaw_limits[0], self.yaw_limits[1]),
            jaw_limits=(self.jaw_limits[0], self.jaw_limits[1]),
            min_insertion=self.min_insertion,
            flange_roll_share=self.flange_roll_share,
        )


class PortConfig(_Model):
    """A trocar port: the fixed point every instrument shaft passes (thesis 3.3.4).

    ``tolerance`` is per port, not per cell: it is how far the incision lets a shaft
    axis pass from the port point, which depends on the port (its trocar, its place
    in the body wall), and one instrument passes each port. The robot gateway keeps
    the shaft axis of an inserted instrument within it on every setpoint
    (:mod:`shared.safety.port`).
    """

    name: Name
    position: Vec3 = Field(description="m, basis frame")
    tolerance: float = Field(
        default=DEFAULT_PORT_TOLERANCE,
        gt=0,
        le=0.05,
        description="how far the shaft axis of an inserted instrument may pass from the port point, m",
    )


class BranchConfig(_Model):
    shoulder: Literal[-1, 1]
    elbow: Literal[-1, 1]
    wrist: Literal[-1, 1]

    def branch(self) -> Branch:
        return Branch(self.shoulder, self.elbow, self.wrist)


class LinkBoxConfig(_Model):
    """An axis-aligned box in a link's DH frame (thesis 3.2), m."""

    lo: Vec3 = Field(description="lower corner in the link frame, m")
    hi: Vec3 = Field(description="upper corner in the link frame, m")

    @model_validator(mode="after")
    def _ordered_corners(self) -> Self:
        for k, axis in enumerate("xyz"):
            if not self.lo[k] < self.hi[k]:
                raise ValueError(f"lo.{axis} = {self.lo[k]} must be below hi.{axis} = {self.hi[k]}")
        return self


#: Robot parts whose box a cell may override: ``base`` (DH frame 0) and ``link1`` .. ``link6``.
LinkName = Annotated[str, Field(pattern=r"^(base|link[1-6])$")]


class CollisionConfig(_Model):
    """Collision model of one arm (thesis 3.2); defaults from ``cells/models/<model>.toml``."""

    safety_margin: float = Field(default=0.01, ge=0, le=0.5, description="growth of the wrist box, m")
    links: dict[LinkName, LinkBoxConfig] = Field(default_factory=dict, description="per-link box overrides")
    shaft_diameter: float = Field(default=0.008, gt=0, le=0.1, description="instrument shaft tube, m")
    adapter_size: Vec3 = Field(
        default=[0.07, 0.07, 0.1], description="drive box at the flange: x, y across, z along the shaft, m"
    )

    @field_validator("adapter_size")
    @classmethod
    def _positive_size(cls, v: list[float]) -> list[float]:
        if any(x <= 0 for x in v):
            raise ValueError("every entry must be positive")
        return v


class ArmConfig(_Model):
    """One manipulator: robot model, mount, limits, controller, instrument and port."""

    _angle_fields: ClassVar[frozenset[str]] = frozenset(
        {"joint_limits", "max_joint_velocity", "max_joint_acceleration", "max_joint_jerk", "home"}
    )

    name: Name
    model: str = Field(description=f"one of {sorted(ROBOT_MODELS)}")
    role: Literal["instrument", "camera", "assistant"] = "instrument"
    mount: MountConfig
    joint_limits: list[Interval] | None = Field(default=None, description="(6, 2) rad; default: the model's")
    max_joint_velocity: Vec6 = Field(description="rad/s per joint")
    max_joint_acceleration: Vec6 = Field(description="rad/s^2 per joint")
    max_joint_jerk: Vec6 | None = Field(
        default=None,
        description="rad/s^3 per joint, the point-to-point moves' jerk limit (services.robot_gateway.core.p2p); "
        "default: max_joint_acceleration / 0.05 s",
    )
    home: Vec6 | None = Field(default=None, description="joint angles of the home posture, rad")
    default_branch: BranchConfig | None = None
    controller: ControllerConfig
    instrument: InstrumentConfig | None = None
    port: str | None = Field(default=None, description="name of the port the instrument passes")
    collision: CollisionConfig = Field(default_factory=CollisionConfig, description="collision model (thesis 3.2)")

    @field_validator("model")
    @classmethod
    def _known_model(cls, v: str) -> str:
        if v not in ROBOT_MODELS:
            raise ValueError(f"unknown robot model {v!r}; known: {', '.join(sorted(ROBOT_MODELS))}")
        return v

    @field_validator("joint_limits")
    @classmethod
    def _six_limits(cls, v: list[list[float]] | None) -> list[list[float]] | None:
        if v is None:
            return v
        if len(v) != 6:
            raise ValueError(f"expected 6 [lower, upper] pairs, got {len(v)}")
        for i, pair in enumerate(v):
            _ordered(f"J{i + 1}", pair)
        return v

    @field_validator("max_joint_velocity", "max_joint_acceleration", "max_joint_jerk")
    @classmethod
    def _positive(cls, v: list[float] | None) -> list[float] | None:
        if v is not None and any(x <= 0 for x in v):
            raise ValueError("every entry must be positive")
        return v

    @model_validator(mode="after")
    def _instrument_role(self) -> Self:
        if self.instrument is not None and self.port is None:
            raise ValueError("an arm with an instrument needs the port it passes")
        return self

    @model_validator(mode="after")
    def _default_jerk(self) -> Self:
        # filled in, so that the configuration as loaded (``aramis cell show``) names the limit in force
        if self.max_joint_jerk is None:
            object.__setattr__(self, "max_joint_jerk", [a / DEFAULT_JERK_TIME for a in self.max_joint_acceleration])
        return self

    @cached_property
    def robot(self) -> RobotModel:
        """The kinematic model with this arm's limits and default branch."""
        model = ROBOT_MODELS[self.model]
        if self.joint_limits is not None:
            model = model.with_limits(np.asarray(self.joint_limits))
        if self.default_branch is not None:
            model = replace(model, default_branch=self.default_branch.branch())
        return model

    @cached_property
    def T_0_R(self) -> FloatArray:
        """Pose of the robot base frame R in the basis frame (thesis A.1)."""
        return base_from_mount(self.mount.matrix())


class MasterConfig(_Model):
    """A PHANToM master device at the console (thesis 2.4, 2.5)."""

    _angle_fields: ClassVar[frozenset[str]] = frozenset({"joint_limits"})

    name: Name
    model: Literal["phantom_premium_1_5"] = "phantom_premium_1_5"
    upside_down: bool = True
    mount: MountConfig = Field(description="T_0_P: the device frame P in the basis frame")
    joint_limits: list[Interval] | None = None
    offset: Vec3 = Field(default=[0.0, 0.0, 0.0], description="instrument starting-point offset, basis frame, m")
    scale: float = Field(default=1.0, gt=0, description="motion scale from stylus to instrument")
    max_force: float = Field(default=8.5, gt=0, description="N (thesis 2.5)")

    @cached_property
    def geometry(self) -> PhantomGeometry:
        if self.joint_limits is None:
            return PhantomGeometry(upside_down=self.upside_down)
        return PhantomGeometry(upside_down=self.upside_down, joint_limits=np.asarray(self.joint_limits))


class SwitchBoxConfig(_Model):
    """The foot switches of the master console (thesis 2.4), a node on the CAN bus."""

    can_node: CanNode = 0x40
    period: float = Field(default=0.02, gt=0, le=1.0, description="s between state frames")
    timeout: float = Field(default=0.1, gt=0, le=5.0, description="s of silence after which e-stop is assumed")


class TissueConfig(_Model):
    """A flat tissue surface: linear spring-damper normal force, Coulomb friction (world model)."""

    point: Vec3 = Field(default=[0.0, 0.90, 0.0], description="a point of the surface, basis frame, m")
    normal: Vec3 = Field(default=[0.0, 1.0, 0.0], description="outward normal, basis frame")
    stiffness: float = Field(default=300.0, gt=0, description="N/m")
    damping: float = Field(default=3.0, ge=0, description="N s/m")
    friction: float = Field(default=0.3, ge=0, description="Coulomb coefficient")


class ThreadConfig(_Model):
    """A suture thread stitched through the tissue at ``anchor``; its free end can be grasped."""

    anchor: Vec3 = Field(default=[0.0, 0.90, 0.0], description="where the thread leaves the tissue, m")
    free_end: Vec3 = Field(default=[0.02, 0.90, 0.0], description="rest position of the free end, m")
    length: float = Field(default=0.12, gt=0, description="anchor to free end, m")
    stiffness: float = Field(default=400.0, gt=0, description="axial stiffness when taut, N/m")
    capture_radius: float = Field(default=0.004, gt=0, description="a closing gripper this close grasps it, m")
    model: Literal["string", "rope"] = Field(
        default="string",
        description="string: a straight elastic string between its ends; rope: a chain of particles that can be "
        "knotted (services.device_sim.suture)",
    )
    needle_end: Vec3 | None = Field(
        default=None,
        description="rope: where the needle's strand ends (the needle, held by a gripper); none: one strand only",
    )
    needle_length: float = Field(default=0.1, gt=0, description="rope: the needle's strand, stitch to needle, m")
    stitch_width: float = Field(
        default=0.005, gt=0, description="rope with a needle's strand: the stitch's exits apart, about the anchor, m"
    )
    stitch_depth: float = Field(default=0.002, gt=0, description="rope with a needle's strand: under the tissue, m")
    segment: float = Field(default=1e-3, gt=0, description="rope: rest length of a segment, m")
    radius: float = Field(default=0.15e-3, gt=0, description="rope: half the thread's thickness, m")
    axial_stiffness: float = Field(default=100.0, gt=0, description="rope: EA, N")
    breaking_force: float = Field(default=10.0, gt=0, description="rope: the pull that breaks it, N")
    tension_resolution: float = Field(
        default=0.5,
        gt=0,
        description="rope: a jaw moves at most this tension's worth of strain per substep, N (finer costs CPU)",
    )

    @model_validator(mode="after")
    def _thinner_than_a_segment(self) -> Self:
        if self.model == "rope" and not 2.0 * self.radius < self.segment:
            raise ValueError(f"radius: the rope's thickness {2 * self.radius} m must be below its segment length")
        return self


class WorldConfig(_Model):
    tissue: TissueConfig | None = Field(default_factory=TissueConfig)
    thread: ThreadConfig | None = Field(default_factory=ThreadConfig)
    port_stiffness: float = Field(
        default=1000.0,
        gt=0,
        description="lateral stiffness of the body wall at a port, N/m: the simulated wall pushes an "
        "inserted shaft back towards the port point with this times its distance (services.device_sim.world)",
    )


class CellConfig(_Model):
    """A whole cell. Names are unique; every reference resolves."""

    name: Name
    description: str = ""
    ports: list[PortConfig] = Field(default_factory=list)
    arms: list[ArmConfig] = Field(min_length=1)
    masters: list[MasterConfig] = Field(default_factory=list)
    can: CanBusConfig = Field(default_factory=CanBusConfig)
    switches: SwitchBoxConfig = Field(default_factory=SwitchBoxConfig)
    world: WorldConfig = Field(default_factory=WorldConfig)

    @model_validator(mode="after")
    def _references(self) -> Self:
        for kind, items in (("ports", self.ports), ("arms", self.arms), ("masters", self.masters)):
            seen: set[str] = set()
            for item in items:
                if item.name in seen:
                    raise ValueError(f"{kind}: duplicate name {item.name!r}")
                seen.add(item.name)
        ports = {p.name for p in self.ports}
        for i, arm in enumerate(self.arms):
            if arm.port is not None and arm.port not in ports:
                raise ValueError(f"arms[{i}].port: no port named {arm.port!r} (ports: {sorted(ports)})")
        # Drives, amplifiers and the switch box share one bus: their node ids must differ.
        nodes: dict[int, str] = {self.switches.can_node: "switches.can_node"}
        for i, arm in enumerate(self.arms):
            inst = arm.instrument
            if inst is None:
                continue
            for where, node in (
                (f"arms[{i}].instrument.drive_node", inst.drive_node),
                (
                    f"arms[{i}].instrument.force_sensor.can_node",
                    inst.force_sensor.can_node if inst.force_sensor else None,
                ),
            ):
                if node is None:
                    continue
                if node in nodes:
                    raise ValueError(f"{where}: CAN node {node} is already used by {nodes[node]}")
                nodes[node] = where
        return self

    def arm(self, name: str) -> ArmConfig:
        for arm in self.arms:
            if arm.name == name:
                return arm
        raise NotFound(f"cell {self.name!r} has no arm {name!r}", field="arm")

    def port(self, name: str) -> FloatArray:
        for port in self.ports:
            if port.name == name:
                return np.asarray(port.position, dtype=np.float64)
        raise NotFound(f"cell {self.name!r} has no port {name!r}", field="port")

    def master(self, name: str) -> MasterConfig:
        for master in self.masters:
            if master.name == name:
                return master
        raise NotFound(f"cell {self.name!r} has no master {name!r}", field="master")


def builtin_cells() -> list[str]:
    """Names of the cells shipped with the package."""
    return sorted(p.stem for p in CELLS_DIR.glob("*.toml"))


def _location(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def parse_cell(data: Mapping[str, Any], *, source: str = "<cell>") -> CellConfig:
    """Validate a parsed cell description; :class:`ConfigError` names the first bad field."""
    try:
        return CellConfig.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = _location(tuple(first["loc"])) or "<root>"
        problems = "; ".join(f"{_location(tuple(e['loc'])) or '<root>'}: {e['msg']}" for e in exc.errors())
        raise ConfigError(f"{source}: {problems}", field=where, errors=len(exc.errors())) from exc


def load_cell(name_or_path: str | Path) -> CellConfig:
    """Load a built-in cell by name (``aramis``, ``endopar``) or a TOML file by path."""
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        path = CELLS_DIR / f"{name_or_path}.toml"
        if not path.exists():
            raise ConfigError(
                f"no built-in cell {str(name_or_path)!r}; built-in: {', '.join(builtin_cells())}", field="cell"
            )
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read cell file {path}: {exc.strerror}", field="cell") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}", field="cell") from exc
    return parse_cell(data, source=str(path))


def arm_kinematics(cell: CellConfig, arm_name: str) -> ArmKinematics:
    """The kinematic chain of an instrument arm of ``cell`` (robot, base pose, instrument, port)."""
    arm = cell.arm(arm_name)
    if arm.instrument is None or arm.port is None:
        raise ConfigError(f"arm {arm_name!r} of cell {cell.name!r} carries no instrument", field="arm")
    port = next(p for p in cell.ports if p.name == arm.port)  # resolved by CellConfig's validation
    return ArmKinematics(
        robot=arm.robot,
        T_0_R=arm.T_0_R,
        instrument=arm.instrument.geometry(),
        port=np.asarray(port.position, dtype=np.float64),
        port_tolerance=port.tolerance,
    )


def home_postures(cell: CellConfig, *, depth: float = 0.07) -> dict[str, tuple[FloatArray, FloatArray]]:
    """Robot and instrument joints of every instrument arm with a straight instrument ``depth`` m inside its port.

    Returns arm name -> (q (6,), instrument joints (4,): roll, wrist, yaw, jaw).
    """
    out: dict[str, tuple[FloatArray, FloatArray]] = {}
    for arm in cell.arms:
        if arm.instrument is None:
            continue
        k = arm_kinematics(cell, arm.name)
        sol = arm_joints_from_instrument_pose(k, straight_instrument_pose(k, depth))
        out[arm.name] = (sol.q, sol.instrument_joints)
    return out
