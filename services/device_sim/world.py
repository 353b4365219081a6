"""World model of the simulated cell: instrument poses, tissue contact and a suture thread.

The device simulators move the arms (controller joints) and the instrument drive wheels;
this module turns those joints into what the instruments touch and what the strain
gauges on their shafts feel (thesis 2.6, 3.3.5), so that the force path (amplifier
counts, tare, rotation into the PHANToM frame) and the skill tests run against forces
that obey simple physics. It is pure logic: NumPy, no I/O, no clock; the caller passes
the simulation time.

Geometry
--------
For every arm that carries an instrument, :meth:`World.update` runs the forward chain of
:mod:`shared.kinematics.chain` (robot FK ``T_0_F = T_0_R T_R_F``, then the instrument FK
of :mod:`shared.kinematics.trocar` with roll, wrist and yaw) and takes

* the *tip* ``p = V + jaw_length x_V``, the end of the closed end effector
  (:func:`~shared.kinematics.trocar.tip_point_from_pose`): the single contact and grasp
  point of the instrument;
* the two *jaw tips* ``V + jaw_length (cos(jaw/2) x_V -+ sin(jaw/2) z_V)``, the fingers
  turned by ``+-jaw/2`` about ``y_V`` (finger 1 is at ``yaw + jaw/2``), for display only.

The tip velocity ``v`` is the backward difference of the tip over the time since the
previous update. The first update of an arm sets its pose with ``v = 0``; an update at the
same time as the previous one keeps the previous velocity.

Tissue (``TissueConfig``)
-------------------------
A plane through ``point`` with unit outward normal ``n``, a linear spring-damper in the
normal direction and Coulomb friction on the surface (a Kelvin-Voigt contact, as used in
haptic rendering of soft tissue):

* penetration ``d = (point - p) . n``; no contact while ``d <= 0``;
* depth rate ``d' = -v . n``;
* normal force ``f_n = max(0, k d + c d')``: the damper adds to the spring while the tip
  goes in and subtracts while it comes out, but the tissue only pushes, it never pulls
  the tip back in (the clamp keeps the force continuous when ``c d'`` outweighs ``k d``);
* friction ``f_t = -mu f_n v_t / sqrt(|v_t|^2 + v_s^2)`` with the tangential velocity
  ``v_t = v - (v . n) n`` and ``v_s = FRICTION_SPEED``. Its magnitude stays below the
  Coulomb bound ``mu f_n`` and tends to it for ``|v_t| >> v_s``; the regularisation
  makes the force continuous through zero speed (no chattering between the two signs of
  a stick-slip law at the servo rate). Choice: no static friction (a resting tip feels
  none), because a stick state would need a memory of the sticking point that the force
  path does not need.

Gripper and thread (``ThreadConfig``)
-------------------------------------
A gripper is an instrument whose jaw can open past ``JAW_CLOSED`` (an endoscope, with a
zero jaw range, is not one). It is *closed* while ``jaw < JAW_CLOSED``.

The thread has two ends: the *anchor* end, where it leaves the tissue (``anchor``), and the
*free* end (resting at ``free_end``). On the closing transition (open in the previous
update, closed now) a gripper grasps the nearest end within ``capture_radius`` of its
tip; an already closed gripper that moves onto an end does not. A grasped end follows the
tip. Opening releases it where it is; it then rests on the tissue (projected onto the
plane along ``n``) and, if that is farther from the other end than the thread is long, it
is drawn back along the thread to exactly its length (the thread recoils; a resting end
that pulled on nothing would store tension forever). A resting end is fixed: the stitch
holds the anchor end, friction on the tissue the free one.

Choices made here:

* Both ends can be grasped, so two grippers can hold the thread between them (the
  anchor end is then out of its stitch); one gripper holds one end at most.
* Handover: a gripper that closes on an end another gripper holds takes it over (the
  other one stays closed, empty), so a thread can be passed from hand to hand.
* The thread is a straight elastic string: no tension while the ends are closer than its
  ``length`` (slack), ``T = stiffness (|e_free - e_anchor| - length)`` when taut. Each
  holding tip is pulled along the thread towards the other end with ``T``; a resting end
  feels the reaction, which is not modelled. The thread's own mass, its bending and its
  contact with the tissue are neglected.

The thread as a rope (``ThreadConfig.model = "rope"``)
----------------------------------------------------
With ``model = "rope"`` the thread is :class:`services.device_sim.suture.Suture`, a chain of particles that can be
knotted, instead of the string above (the string stays the default: the force path's tests and the live cell's
CPU were measured on it). At rest it lies on the tissue from the anchor (particle 0, pinned: the stitch) to the
free end, in a U where it is longer than the ends are apart. Every update:

* a gripper that closes within ``capture_radius`` of a particle grasps the nearest one (the stitch's excepted):
  anywhere along the thread, not only at its ends, since winding and pulling through need the middle; opening
  releases it, and a gripper closing on a particle another one holds takes it over;
* the rope steps ``dt`` (at most ``ROPE_MAX_STEP``) with the grasped particles moved to their tips, against every
  posed instrument's shaft (a capsule from the flange F to V, ``collision.shaft_diameter`` thick) and its jaw (V
  to the tip) where that jaw is closed and holds nothing (a holding one has the thread inside it); an open jaw
  that holds nothing is its two fingers, capsules of :data:`FINGER_RADIUS` from V to each jaw tip, so that a
  thread can lie between them and still wrap them (a thread wound about an open jaw caught on nothing before:
  no throw); and against the tissue plane; gravity is ``-9.81 m/s^2`` along frame 0's y;
* each holding tip is pulled by the rope's segments at its particle with their tension (the span's, module
  docstring of the suture), towards their other ends: the thread force of the gauges and :meth:`World.forces`.

With ``needle_end`` the rope has both strands of a stitch: from the needle (particle 0, for a gripper to hold)
down to the tissue at A, under it (``stitch_depth``) to B, ``stitch_width`` apart about the anchor, and from B the
free strand to the free (loose) end; everything from A to B is pinned (the tissue holds it), so a twist of the
strands about each other cannot slip round a single point. ``state()["thread"]`` then adds the particles
(``points``), ``broken``, which arm holds which particle (``held``), the pinned run (``stitch``) and the needle's
end and holder; ``holding`` of an arm is ``"free"`` at the free end, ``"needle"`` at the needle and ``"thread"``
between. The rope's cost
follows the jaws' travel (``tension_resolution``; 0.5 N in the live cell: about 40 substeps for a jaw at 20 mm/s
at 100 updates a second).

Port (the body wall)
--------------------
Each instrument passes its port (thesis 3.3.4), a point P of the body wall. The wall is an
elastic ring about P: with the shaft axis ``F + s z_F`` (``z_F`` the shaft, F the flange of
the simulated joints) and ``sigma = (P - F) . z_F``, the shaft is *in the wall* while the
port's foot lies on the instrument, ``0 <= sigma <= l + w + jaw_length`` (the straight
instrument's tip below the port), and then the wall pushes the shaft back towards P with

* ``f_port = k e``, ``e = (P - F) - sigma z_F`` (``|e| = d``, the axis' distance from P),

``k = world.port_stiffness`` of the cell file (N/m). The thesis gives no number for it.
Choice: 1000 N/m (1 N/mm), the order of what holds a port in the wall: 1 to 16 N of traction
displace a port from the abdominal wall (cutting and blunt trocars, Surgical Endoscopy 2007,
"Fixity of ports to the abdominal wall"), so a shaft a few millimetres off its port already
pushes with the force that tears the port loose, and at the 2 mm tolerance of the cells the
wall carries 2 N. The force acts at the port, proximal of the gauges, so it is reported
(:meth:`World.port_force`) and not added to the tip force the gauges read (below). The
distance ``d`` of every update is reported (:meth:`World.port_distance`, ``state()``), and the
largest ``d`` of an update with the shaft in the wall since :meth:`World.reset_port_max`
(:meth:`World.port_max_distance`), so a test can judge a whole motion by the simulator's own
numbers. It is sampled at the world's update rate (the simulated cell runs it at 100 Hz).

Forces and gauges
-----------------
:meth:`World.forces` is the sum of the contact and thread forces on each tip, in frame 0.
The strain gauges sit on the shaft ``gauge_distance`` before the wrist, inside the body:
what they carry is the force the distal part transmits, i.e. the tip force (the part
beyond the gauges is light and static), while the forces of the port on the shaft act
proximal of them and do not reach them. They measure the lateral components in the gauge
frame G, ``R_0_G = R_0_F Rz(gauge_mount_angle + roll)`` (:mod:`shared.kinematics.forces`),
so :meth:`World.gauge_forces` is ``(R_0_G^T f_0)[:2]``, exactly the reading that
:func:`~shared.kinematics.forces.basis_force_from_gauge` maps back to the lateral part
``f_0 - (f_0 . z_F) z_F``. Bending moments are not modelled (the thesis calibrates the
bridges as forces).

Cost: the chain of each arm that moved since the previous update runs as one compiled
function (:class:`shared.kinematics.compiled.ArmPoses`, the same chain without the
eccentricity correction: the world poses the physical flange), the rest is a handful of
3-vectors per arm. The reference chain batched over the arms cost ~0.6 ms of NumPy call
overhead per update at 100 updates a second; the compiled poses agree with it to 1e-12
(tests/shared/kinematics/test_compiled.py; docs/decisions/0014-a-cheaper-simulated-cell.md).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from services.device_sim.suture import Suture, SutureParams
from shared.cell import CellConfig, ForceSensorConfig, ThreadConfig, arm_kinematics
from shared.errors import ConfigError, InvalidInput
from shared.kinematics.chain import ArmKinematics
from shared.kinematics.compiled import ArmPoses
from shared.kinematics.robots import RobotModel
from shared.kinematics.transforms import FloatArray

__all__ = ["FRICTION_SPEED", "JAW_CLOSED", "THREAD_ENDS", "World"]

#: A gripper is closed while its jaw opening is below this, rad.
JAW_CLOSED = 0.05
#: Tangential speed of the friction regularisation ``v_s``, m/s: at 10 v_s friction reaches 99.5 % of mu N.
FRICTION_SPEED = 1e-3
#: Frame 0's up (thesis 3.3.3: Coin orientation, y up); the rope's gravity points the other way.
UP = np.array([0.0, 1.0, 0.0])
GRAVITY = 9.81
#: m: an open jaw's finger, to the rope (a 5 mm needle driver's fingers are about 2 mm wide where they meet the
#: thread); a closed one is the instrument's tube, of the shaft's radius.
FINGER_RADIUS = 1e-3
#: The longest time one update steps the rope, s: after a stall the thread catches up at this pace instead of
#: taking one step as long as the stall.
ROPE_MAX_STEP = 0.05
#: Names of the thread's ends, in the order of :attr:`World.thread_ends`.
THREAD_ENDS: tuple[str, str] = ("anchor", "free")


@dataclass
class _Arm:
    """Per-arm state; the arrays are allocated once and overwritten."""

    name: str
    kin: ArmKinematics
    sensor: ForceSensorConfig | None
    gripper: bool
    q: FloatArray = field(default_factory=lambda: np.zeros(6))
    joints: FloatArray = field(default_factory=lambda: np.zeros(4))  # roll, wrist, yaw, jaw
    has_q: bool = False
    has_joints: bool = False
    posed: bool = False
    T_0_F: FloatArray = field(default_factory=lambda: np.eye(4))
    T_0_V: FloatArray = field(default_factory=lambda: np.eye(4))
    tip: FloatArray = field(default_factory=lambda: np.zeros(3))
    velocity: FloatArray = field(default_factory=lambda: np.zeros(3))
    jaw_tips: FloatArray = field(default_factory=lambda: np.zeros((2, 3)))
    closed: bool = False
    holding: int | None = None  # index into THREAD_ENDS (string), or the held particle (rope)
    shaft_radius: float = 0.004  # the instrument's tube (collision.shaft_diameter / 2), m: what a rope wraps
    depth: float = 0.0
    contact: bool = False
    f_contact: FloatArray = field(default_factory=lambda: np.zeros(3))
    f_thread: FloatArray = field(default_factory=lambda: np.zeros(3))
    force: FloatArray = field(default_factory=lambda: np.zeros(3))
    gauge: FloatArray = field(default_factory=lambda: np.zeros(2))
    reach: float = 0.0  # l + w + jaw_length: the straight instrument's tip along the shaft, m
    port_distance: float = 0.0
    port_sigma: float = 0.0
    in_wall: bool = False
    port_force: FloatArray = field(default_factory=lambda: np.zeros(3))
    port_max: float = 0.0


@dataclass
class _Group:
    """Arms with the same robot parameters and instrument lengths, whose joints are compared as one."""

    arms: list[_Arm]
    # Inputs of the last forward chain: an arm standing still costs no kinematics.
    last: tuple[list[int], FloatArray, FloatArray] | None = None


def _robot_key(robot: RobotModel) -> tuple[bytes, ...]:
    return tuple(
        np.asarray(getattr(robot, k), dtype=np.float64).tobytes()
        for k in ("alpha", "a", "d", "joint_sign", "joint_offset")
    )


def _vector(value: ArrayLike, n: int, name: str) -> FloatArray:
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} is not a numeric array", field=name) from exc
    if v.shape != (n,):
        raise InvalidInput(f"Expected {name} with shape ({n},), got {v.shape}", field=name)
    if not np.all(np.isfinite(v)):
        raise InvalidInput(f"{name} contains NaN or infinite values", field=name)
    return v


def _vec(v: FloatArray) -> list[float]:
    return [float(x) for x in v]


class World:
    """Tissue, thread and instrument tips of one cell, advanced by :meth:`update` (module docstring).

    cell : the cell; every arm with an instrument takes part, ``cell.world`` gives the
           tissue and the thread (either may be ``None``: no contact, no thread)
    """

    def __init__(self, cell: CellConfig) -> None:
        self._arms: dict[str, _Arm] = {}
        groups: dict[tuple[Any, ...], list[_Arm]] = {}
        for cfg in cell.arms:
            if cfg.instrument is None:
                continue
            kin = arm_kinematics(cell, cfg.name)
            arm = _Arm(
                name=cfg.name,
                kin=kin,
                sensor=cfg.instrument.force_sensor,
                gripper=cfg.instrument.jaw_limits[1] > JAW_CLOSED,
                reach=kin.instrument.shaft_length + kin.instrument.wrist_length + kin.instrument.jaw_length,
                shaft_radius=0.5 * cfg.collision.shaft_diameter,
            )
            if cfg.instrument.drive_node is None:
                arm.has_joints = True  # nothing drives its joints: they stay at zero
            self._arms[cfg.name] = arm
            key = (_robot_key(kin.robot), kin.instrument.shaft_length, kin.instrument.wrist_length)
            groups.setdefault(key, []).append(arm)
        self._groups = [_Group(arms=arms) for arms in groups.values()]
        # the physical flange: an eccentricity is the gateway's correction, not a property of the world
        self._poses = {a.name: ArmPoses(dataclasses.replace(a.kin, eccentricity=None)) for a in self._arms.values()}

        tissue = cell.world.tissue
        self._tissue = tissue
        if tissue is not None:
            n = np.asarray(tissue.normal, dtype=np.float64)
            norm = float(np.linalg.norm(n))
            if norm < 1e-9:
                raise ConfigError("world.tissue.normal must not be zero", field="world.tissue.normal")
            self._n = n / norm
            self._p = np.asarray(tissue.point, dtype=np.float64)

        self._port_k = float(cell.world.port_stiffness)

        thread = cell.world.thread
        self._thread = thread
        #: (2, 3) positions of the thread's anchor and free ends, m, frame 0.
        self.thread_ends = np.zeros((2, 3))
        self._holder: list[str | None] = [None, None]
        self._tension = 0.0
        if thread is not None:
            self.thread_ends[0] = thread.anchor
            self.thread_ends[1] = thread.free_end
        #: The thread as a particle chain (``ThreadConfig.model == "rope"``), else None.
        self.rope: Suture | None = None
        #: The rope's particles where it leaves the tissue on either side of the stitch, everything between
        #: them pinned (the tissue holds it); (0, 0) for a rope of one strand, stitched at its first particle.
        self.stitch = (0, 0)
        self._needle_holder: str | None = None
        #: Particles from an end within which a grasp counts as holding that end: a jaw closing within the
        #: capture radius of the end takes the nearest particle, which may be one of these.
        self._end_particles = 0
        if thread is not None and thread.model == "rope":
            self.rope = self._lay_rope(thread)
            self._end_particles = math.ceil(thread.capture_radius / thread.segment)
        self._t: float | None = None

    def _lay_rope(self, thread: ThreadConfig) -> Suture:
        """The rope at rest: from its stitch (the anchor, pinned) to its free end, on the tissue, and with a
        ``needle_end`` the needle's strand first, from the needle to the stitch.

        Where the free strand is longer than its ends are apart it lies in a U: out from the anchor, across and
        back to the free end, both legs at right angles to the ends' line in the tissue plane (a straight thread
        longer than the gap would have to overlap itself). The needle's strand, where longer than the needle is
        from the stitch, rises from the stitch to a bend above their midpoint and comes down to the needle."""
        anchor = np.asarray(thread.anchor, dtype=np.float64)
        free = np.asarray(thread.free_end, dtype=np.float64)
        normal = self._n if self._tissue is not None else UP
        if float(np.linalg.norm(free - anchor)) < 1e-9:
            raise ConfigError("world.thread: the anchor and the free end coincide", field="world.thread.free_end")
        u = (free - anchor) / float(np.linalg.norm(free - anchor))
        # with a needle's strand the stitch goes in at A on the needle's side and comes out at B
        half = 0.5 * thread.stitch_width * u if thread.needle_end is not None else np.zeros(3)
        exit_a, exit_b = anchor - half, anchor + half
        d = float(np.linalg.norm(free - exit_b))
        if d < 1e-9:
            raise ConfigError("world.thread: the free end is at the stitch", field="world.thread.free_end")
        u = (free - exit_b) / d
        if thread.length <= d:
            curve = np.stack([exit_b, exit_b + thread.length * u])
        else:
            side = np.cross(normal, u)
            side /= float(np.linalg.norm(side))
            leg = 0.5 * (thread.length - d)
            curve = np.stack([exit_b, exit_b + leg * side, free + leg * side, free])
        if thread.needle_end is not None:
            deep = -(thread.stitch_depth + thread.radius) * normal  # the lift below brings it back by r
            needle = np.asarray(thread.needle_end, dtype=np.float64)
            span = float(np.linalg.norm(needle - exit_a))
            if span < 1e-9:
                raise ConfigError("world.thread: the needle is at the stitch", field="world.thread.needle_end")
            if thread.needle_length <= span:
                strand = np.stack([exit_a + thread.needle_length * (needle - exit_a) / span, exit_a])
            else:
                rise = math.sqrt((0.5 * thread.needle_length) ** 2 - (0.5 * span) ** 2)
                e = (needle - exit_a) / span
                up = normal - float(normal @ e) * e  # the bend's way: up, square to the line (equal legs)
                up_norm = float(np.linalg.norm(up))
                up = up / up_norm if up_norm > 1e-9 else np.cross(e, [1.0, 0.0, 0.0])
                strand = np.stack([needle, 0.5 * (needle + exit_a) + rise * up / float(np.linalg.norm(up)), exit_a])
            stitch = np.stack([exit_a + deep, exit_b + deep])
            curve = np.vstack([strand, stitch, curve])
        lift = thread.radius * normal  # lying on the tissue, not in it
        try:
            params = SutureParams(
                segment=thread.segment,
                radius=thread.radius,
                axial_stiffness=thread.axial_stiffness,
                breaking_force=thread.breaking_force,
                tension_resolution=thread.tension_resolution,
                gravity=(0.0, -GRAVITY, 0.0),
            )
        except InvalidInput as exc:
            raise ConfigError(f"world.thread: {exc.message}", field=f"world.thread.{exc.field}") from exc
        rope = Suture(curve + lift, params)
        if thread.needle_end is None:
            self.stitch = (0, 0)
        else:
            # the particles where the thread leaves the tissue, and all of it between them, under the tissue
            first = rope.nearest(exit_a + lift)[0]
            last = rope.nearest(exit_b + lift)[0]
            self.stitch = (first, last)
        for i in range(self.stitch[0], self.stitch[1] + 1):
            rope.pin(i)  # the tissue holds the stitch
        return rope

    def update(
        self,
        t: float,
        arm_joints: Mapping[str, ArrayLike],
        instrument_joints: Mapping[str, ArrayLike],
    ) -> None:
        """Advance the world to time ``t`` (s) with the newest joints.

        arm_joints        : arm name -> (6,) controller joints q, rad
        instrument_joints : arm name -> (4,) roll, wrist, yaw, jaw, rad
        An arm missing from a dict keeps its previous joints; an arm is posed once it has
        had both. An instrument without drives (``drive_node`` unset: a rigid endoscope)
        starts with zero instrument joints, so its arm joints alone pose it.
        Raises :class:`InvalidInput` for an unknown arm, a bad shape, a non-finite value or a
        time before the previous update; a refused update changes nothing.
        """
        if not math.isfinite(t):
            raise InvalidInput("t is not finite", field="t")
        if self._t is not None and t < self._t:
            raise InvalidInput(f"t = {t} is before the previous update at {self._t}", field="t")
        dt = None if self._t is None else t - self._t
        # All inputs are checked before any is taken, so a refused update changes nothing.
        qs = [(self._arm(n, "arm_joints"), _vector(v, 6, f"arm_joints[{n}]")) for n, v in arm_joints.items()]
        js = [
            (self._arm(n, "instrument_joints"), _vector(v, 4, f"instrument_joints[{n}]"))
            for n, v in instrument_joints.items()
        ]
        for arm, q in qs:
            arm.q[:] = q
            arm.has_q = True
        for arm, j in js:
            arm.joints[:] = j
            arm.has_joints = True
        self._t = t

        self._forward(dt)
        if self.rope is None:
            self._grip()
            self._thread_forces()
        else:
            self._rope_update(dt)
        for arm in self._arms.values():
            self._contact(arm)
            np.add(arm.f_contact, arm.f_thread, out=arm.force)
            if arm.sensor is not None and arm.posed:
                # f_G = R_0_G^T f_0 with R_0_G = R_0_F Rz(mount + roll): first into F, then turn by -(mount + roll).
                f_F = arm.T_0_F[:3, :3].T @ arm.force
                a = arm.sensor.gauge_mount_angle + arm.joints[0]
                c, s = math.cos(a), math.sin(a)
                arm.gauge[0] = c * f_F[0] + s * f_F[1]
                arm.gauge[1] = -s * f_F[0] + c * f_F[1]

    def _arm(self, name: str, where: str) -> _Arm:
        arm = self._arms.get(name)
        if arm is None:
            raise InvalidInput(
                f"{where}: no instrument arm {name!r} (arms: {', '.join(self._arms)})", field=where, arm=name
            )
        return arm

    def _forward(self, dt: float | None) -> None:
        for group in self._groups:
            idx = [i for i, a in enumerate(group.arms) if a.has_q and a.has_joints]
            if not idx:
                continue
            arms = [group.arms[i] for i in idx]
            Q = np.stack([a.q for a in arms])
            J = np.stack([a.joints for a in arms])
            if (
                group.last is not None
                and group.last[0] == idx
                and np.array_equal(group.last[1], Q)
                and np.array_equal(group.last[2], J)
            ):
                for arm in arms:
                    arm.velocity[:] = 0.0  # the same pose as at the previous update
                continue
            group.last = (idx, Q, J)
            for arm in arms:
                T_0_F, T_0_V = self._poses[arm.name].poses(arm.q, arm.joints[0], arm.joints[1], arm.joints[2])
                arm.T_0_F[:] = T_0_F
                arm.T_0_V[:] = T_0_V
                L = arm.kin.instrument.jaw_length
                V, x, z = T_0_V[:3, 3], T_0_V[:3, 0], T_0_V[:3, 2]
                tip = V + L * x
                if arm.posed and dt is not None and dt > 0.0:
                    np.subtract(tip, arm.tip, out=arm.velocity)
                    arm.velocity /= dt
                elif not arm.posed:
                    arm.velocity[:] = 0.0
                arm.tip[:] = tip
                half = 0.5 * arm.joints[3]
                c, s = math.cos(half), math.sin(half)
                arm.jaw_tips[0] = V + L * (c * x - s * z)
                arm.jaw_tips[1] = V + L * (c * x + s * z)
                arm.posed = True
                self._port(arm)

    def _port(self, arm: _Arm) -> None:
        """The shaft against the body wall at its port (module docstring)."""
        F, z = arm.T_0_F[:3, 3], arm.T_0_F[:3, 2]
        r = arm.kin.port - F
        sigma = float(np.dot(r, z))
        e = r - sigma * z
        d = float(np.linalg.norm(e))
        arm.port_distance = d
        arm.port_sigma = sigma
        arm.in_wall = 0.0 <= sigma <= arm.reach
        if arm.in_wall:
            np.multiply(e, self._port_k, out=arm.port_force)
            arm.port_max = max(arm.port_max, d)
        else:
            arm.port_force[:] = 0.0

    # ------------------------------------------------------------------ gripper and thread

    def _follow(self) -> None:
        for end, holder in enumerate(self._holder):
            if holder is not None:
                self.thread_ends[end] = self._arms[holder].tip

    def _grip(self) -> None:
        self._follow()  # a release below measures the thread from where the other end is now
        posed = [a for a in self._arms.values() if a.posed and a.gripper]
        closing: list[_Arm] = []
        for arm in posed:
            closed = bool(arm.joints[3] < JAW_CLOSED)
            if arm.closed and not closed and arm.holding is not None:
                self._release(arm)
            elif closed and not arm.closed:
                closing.append(arm)
            arm.closed = closed
        if self._thread is None:
            return
        r = self._thread.capture_radius
        for arm in closing:
            dist = np.linalg.norm(self.thread_ends - arm.tip, axis=1)
            end = int(np.argmin(dist))
            if dist[end] > r:
                continue
            previous = self._holder[end]
            if previous is not None:
                self._arms[previous].holding = None  # handover: the other gripper stays closed, empty
            self._holder[end] = arm.name
            arm.holding = end
        self._follow()

    def _release(self, arm: _Arm) -> None:
        assert arm.holding is not None and self._thread is not None
        end = arm.holding
        arm.holding = None
        self._holder[end] = None
        p = arm.tip.copy()
        if self._tissue is not None:
            p -= float(np.dot(p - self._p, self._n)) * self._n
        other = self.thread_ends[1 - end]
        u = p - other
        dist = float(np.linalg.norm(u))
        if dist > self._thread.length:
            p = other + u * (self._thread.length / dist)
        self.thread_ends[end] = p

    def _thread_forces(self) -> None:
        for arm in self._arms.values():
            arm.f_thread[:] = 0.0
        self._tension = 0.0
        if self._thread is None:
            return
        u = self.thread_ends[1] - self.thread_ends[0]  # anchor end -> free end
        dist = float(np.linalg.norm(u))
        excess = dist - self._thread.length
        if excess <= 0.0:
            return
        self._tension = self._thread.stiffness * excess
        u /= dist
        # The holder of the free end is pulled towards the anchor end (-u), that of the anchor end the other way.
        for end, sign in ((0, 1.0), (1, -1.0)):
            holder = self._holder[end]
            if holder is not None:
                self._arms[holder].f_thread[:] = (sign * self._tension) * u

    # ------------------------------------------------------------------ the rope

    def _rope_update(self, dt: float | None) -> None:
        """Grasp and release, step the rope with the jaws and the instruments' shafts, and its forces on the tips."""
        rope = self.rope
        assert rope is not None and self._thread is not None
        last = len(rope.x) - 1
        closing: list[_Arm] = []
        for arm in self._arms.values():
            if not (arm.posed and arm.gripper):
                continue
            closed = bool(arm.joints[3] < JAW_CLOSED)
            if arm.closed and not closed and arm.holding is not None:
                rope.release(arm.holding)
                arm.holding = None
            elif closed and not arm.closed:
                closing.append(arm)
            arm.closed = closed
        for arm in closing:
            d = np.linalg.norm(rope.x - arm.tip, axis=1)
            d[self.stitch[0] : self.stitch[1] + 1] = np.inf  # the tissue holds those
            i = int(np.argmin(d))
            dist = float(d[i])
            if dist > self._thread.capture_radius:
                continue
            for other in self._arms.values():
                if other.holding == i:
                    other.holding = None  # handover: the other gripper stays closed, empty
            rope.grasp(i)
            arm.holding = i
        if dt is not None and dt > 0.0:
            grasped = {arm.holding: arm.tip for arm in self._arms.values() if arm.holding is not None}
            held_at = [arm.tip for arm in self._arms.values() if arm.holding is not None]
            capsules: list[tuple[ArrayLike, ArrayLike, float]] = []
            for arm in self._arms.values():
                if not arm.posed:
                    continue
                V = arm.T_0_V[:3, 3]
                capsules.append((arm.T_0_F[:3, 3], V, arm.shaft_radius))
                # A holding jaw has the thread inside it, an open one between its fingers, and a closed, empty
                # one at a held particle has just handed the thread over: it holds that particle's neighbours
                # as the new holder does (as a capsule it would push them a jaw's radius away: a broken thread).
                handed_over = any(float(np.linalg.norm(arm.tip - p)) <= self._thread.capture_radius for p in held_at)
                if arm.holding is None and (arm.closed or not arm.gripper) and not handed_over:
                    capsules.append((V, arm.tip, arm.shaft_radius))
                elif arm.holding is None and arm.gripper and not arm.closed:
                    # an open jaw: its two fingers, with the thread free to lie between them
                    capsules.append((V, arm.jaw_tips[0].copy(), FINGER_RADIUS))
                    capsules.append((V, arm.jaw_tips[1].copy(), FINGER_RADIUS))
            tissue = (self._p, self._n) if self._tissue is not None else None
            rope.step(min(dt, ROPE_MAX_STEP), grasped=grasped, capsules=capsules, tissue=tissue)
        self.thread_ends[0] = rope.x[self.stitch[1]]
        self.thread_ends[1] = rope.x[last]
        self._holder = [None, None]
        self._needle_holder = None
        self._tension = rope.pull_tension()
        for arm in self._arms.values():
            arm.f_thread[:] = 0.0
            held = arm.holding
            if held is None:
                continue
            if held >= last - self._end_particles:
                self._holder[1] = arm.name
            if held <= self._end_particles and self.stitch[0] > 0:
                self._needle_holder = arm.name
            # each segment at the held particle pulls the tip towards its other end with its tension
            for seg, far in ((held - 1, held - 1), (held, held + 1)):
                if 0 <= seg < last and rope.tension[seg] > 0.0:
                    u = rope.x[far] - rope.x[held]
                    arm.f_thread += rope.tension[seg] * u / float(np.linalg.norm(u))

    # ------------------------------------------------------------------ tissue

    def _contact(self, arm: _Arm) -> None:
        arm.f_contact[:] = 0.0
        arm.contact = False
        arm.depth = 0.0
        tissue = self._tissue
        if tissue is None or not arm.posed:
            return
        n = self._n
        d = float(np.dot(self._p - arm.tip, n))
        if d <= 0.0:
            return
        arm.depth = d
        arm.contact = True
        vn = float(np.dot(arm.velocity, n))
        f_n = max(0.0, tissue.stiffness * d - tissue.damping * vn)  # d' = -v . n
        v_t = arm.velocity - vn * n
        speed2 = float(np.dot(v_t, v_t))
        arm.f_contact[:] = f_n * n
        if speed2 > 0.0 and f_n > 0.0:
            arm.f_contact -= (tissue.friction * f_n / math.sqrt(speed2 + FRICTION_SPEED**2)) * v_t

    # ------------------------------------------------------------------ outputs

    def forces(self) -> dict[str, FloatArray]:
        """Force on each instrument tip, arm name -> (3,) N in frame 0 (zero for an arm not yet posed)."""
        return {name: arm.force.copy() for name, arm in self._arms.items()}

    def force(self, arm: str) -> FloatArray:
        """Force on the tip of ``arm``, (3,) N in frame 0; a view, valid until the next update."""
        return self._arm(arm, "arm").force

    def gauge_force(self, arm: str) -> FloatArray:
        """Lateral tip force of ``arm`` in its gauge frame, (2,) N; a view, valid until the next update.

        Raises :class:`InvalidInput` for an arm without a force sensor.
        """
        a = self._arm(arm, "arm")
        if a.sensor is None:
            raise InvalidInput(f"arm {arm!r} has no force sensor", field="arm", arm=arm)
        return a.gauge

    def gauge_forces(self) -> dict[str, FloatArray]:
        """Lateral tip force in each force sensor's gauge frame G, arm name -> (2,) N (arms with a sensor)."""
        return {name: arm.gauge.copy() for name, arm in self._arms.items() if arm.sensor is not None}

    def port_distance(self, arm: str) -> float:
        """Distance of the shaft axis of ``arm`` from its port point at the newest update, m."""
        return self._arm(arm, "arm").port_distance

    def port_inserted(self, arm: str) -> bool:
        """Whether the shaft of ``arm`` was in the wall (tip below its port) at the newest update."""
        return self._arm(arm, "arm").in_wall

    def port_force(self, arm: str) -> FloatArray:
        """Force of the wall on the shaft of ``arm`` at its port, (3,) N in frame 0; a view."""
        return self._arm(arm, "arm").port_force

    def port_max_distance(self, arm: str) -> float:
        """Largest port distance of ``arm`` with the shaft in the wall since :meth:`reset_port_max`, m."""
        return self._arm(arm, "arm").port_max

    def reset_port_max(self, arm: str | None = None) -> None:
        """Start the largest port distance of ``arm`` (every arm with None) again from the newest update."""
        arms = self._arms.values() if arm is None else [self._arm(arm, "arm")]
        for a in arms:
            a.port_max = a.port_distance if a.in_wall else 0.0

    def state(self) -> dict[str, Any]:
        """JSON-able snapshot: time, per-arm tip, jaw tips, gripper, contact and forces, and the thread."""
        arms: dict[str, Any] = {}
        for name, arm in self._arms.items():
            arms[name] = {
                "posed": arm.posed,
                "tip": _vec(arm.tip) if arm.posed else None,
                "jaw_tips": [_vec(p) for p in arm.jaw_tips] if arm.posed else None,
                "jaw": float(arm.joints[3]) if arm.has_joints else None,
                "gripper": None if not arm.gripper else ("closed" if arm.closed else "open"),
                "holding": self._holding(arm),
                "contact": arm.contact,
                "depth": arm.depth,
                "force": _vec(arm.force),
                "gauge_force": _vec(arm.gauge) if arm.sensor is not None else None,
                "port": {
                    "distance": arm.port_distance,
                    "inserted": arm.in_wall,
                    "force": _vec(arm.port_force),
                    "max_distance": arm.port_max,
                }
                if arm.posed
                else None,
            }
        out: dict[str, Any] = {"t": self._t, "arms": arms, "tissue": None, "thread": None}
        if self._tissue is not None:
            out["tissue"] = {"point": _vec(self._p), "normal": _vec(self._n)}
        if self._thread is not None:
            dist = float(np.linalg.norm(self.thread_ends[1] - self.thread_ends[0]))
            out["thread"] = {
                "ends": {e: _vec(self.thread_ends[i]) for i, e in enumerate(THREAD_ENDS)},
                "holders": {e: self._holder[i] for i, e in enumerate(THREAD_ENDS)},
                "length": self._thread.length,
                "distance": dist,
                "taut": dist > self._thread.length,
                "tension": self._tension,
                "model": self._thread.model,
            }
            if self.rope is not None:
                out["thread"]["taut"] = self._tension > 0.0
                out["thread"]["points"] = self.rope.x.tolist()
                out["thread"]["broken"] = self.rope.broken
                out["thread"]["held"] = {a.name: a.holding for a in self._arms.values() if a.holding is not None}
                out["thread"]["stitch"] = list(self.stitch)
                if self.stitch[0] > 0:
                    out["thread"]["needle"] = {"end": _vec(self.rope.x[0]), "holder": self._needle_holder}
        return out

    def free_end_holder(self) -> str | None:
        """The arm that holds the thread's free (loose) end, if one does."""
        return self._holder[1]

    def _holding(self, arm: _Arm) -> str | None:
        """What the arm holds: an end's name, or "thread" for a rope held between its ends."""
        if arm.holding is None:
            return None
        if self.rope is None:
            return THREAD_ENDS[arm.holding]
        if arm.holding >= len(self.rope.x) - 1 - self._end_particles:
            return "free"
        return "needle" if arm.holding <= self._end_particles and self.stitch[0] > 0 else "thread"
