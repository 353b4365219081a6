"""The port constraint: an inserted instrument's shaft axis stays on its trocar point (thesis 3.3, 3.3.4).

"The axis of the shaft of each instrument must always be aligned with the
corresponding port" (thesis 3.3.4): once an instrument is inserted through an
incision, every motion is a rotation about the port point and a feed along the
shaft; any other motion displaces the port and harms the patient. The trocar
kinematics (:mod:`shared.kinematics.trocar`) produce joints that obey this, but a
joint-space motion (``move_jp``, a joint stream, the interpolation between two
Cartesian targets) need not. :class:`PortGuard` judges joint setpoints of one arm
against it; like :class:`~shared.safety.checks.SetpointGuard` it
answers ``None`` or a :class:`~shared.safety.checks.Rejection`
(code ``"port"``) and never raises for a bad setpoint.

Geometry (the instrument model of :mod:`shared.kinematics.trocar`): the shaft
leaves the flange F along ``z_F``; its axis is the line ``F + s z_F``. For the
port point P:

* ``sigma = (P - F) . z_F``: where the foot of P lies along the shaft, m from F;
* ``d = |(P - F) - sigma z_F|``: the distance of the shaft axis from P, m;
* ``depth = reach - sigma`` with ``reach = l + w + jaw_length`` (shaft, wrist
  and finger lengths): how far the instrument's distal end, straight, lies past
  the port along the shaft. The wrist and the fingers bend, so this is the
  farthest any part of the instrument reaches along the axis; it depends on the
  robot joints only (the roll turns the shaft about its own axis and leaves
  ``d`` and ``sigma`` alone), and it does not flip with the wrist.

Choices the thesis leaves open, and why:

* **Inserted** means ``depth > 0`` (the tip is below the port) and
  ``d < CAPTURE_RADIUS`` (2 cm). The state is derived from the joints alone, so
  it cannot be left "not inserted" by mistake: the constraint is lifted only
  while the instrument's tip is above its port (set-up), and it is back as soon
  as the tip goes below. A shaft axis more than 2 cm from the port point does
  not pass through the incision (trocar cannulas are 5 to 12 mm wide): an arm
  standing beside the port, with its tip lower than the port (an arm parked
  away from the patient), is not held by a port it is nowhere near. No operator
  flag: a setting that says "not inserted" while the instrument is in the body
  would switch off the one check that protects the patient, and nothing in the
  cell needs it (to insert or remove an instrument, move it along its axis; see
  the next point).
* **Never worse than now.** A segment of motion that starts inserted may not
  take the axis farther from the port than ``max(tolerance, d_start)``; one that
  starts not inserted, than ``tolerance``. So an arm that stands on its port
  stays within the tolerance; an instrument can be inserted only through the
  port (a tip that goes below the port beside it is refused); and an arm that
  stands off its port (a stop that ended past the tolerance, a controller that
  lagged) can still be moved back onto it, while no motion takes it farther.
* **The path between two setpoints.** Between consecutive setpoints ``q_a`` and
  ``q_b`` the controller moves along the straight joint-space segment (the
  controllers interpolate the 3 ms setpoints linearly). For the body point
  ``B(t) = F(t) + sigma(t) z(t)``, ``sigma`` going linearly from ``sigma_a`` to
  ``sigma_b``, ``d(t) <= |P - B(t)|`` and, for any C² curve,
  ``|B(t) - chord(t)| <= max|B''| / 8``, so along the whole segment

      d(t) <= max(d_a, d_b) + (R S² + 2 |sigma_b - sigma_a| S) / 8

  with ``S = sum |q_b - q_a|`` (all joints are revolute) and ``R`` a bound of
  the distance of any joint axis from the body points used. For a revolute
  chain the second derivative of a body point along a straight joint segment
  is bounded by ``R S²`` (each term ``w_k x (w_j x r)`` is at most ``|r|``), and
  the shaft direction turns at most ``S`` (so ``|z'| <= S``, ``|z''| <= S²``).
  Here ``R = sum(|a_i| + |d_i|) + max(|sigma_a|, |sigma_b|)`` (the chain's length
  out to the shaft point), 1.9 m for the MELFA arms. At the cell's velocity
  limits (all six joints at once, S = 0.025 rad per 3 ms step) the margin is
  0.15 mm; at a teleoperation's 0.2 rad/s on three joints it is below 1 um.
  What is guaranteed: no point of the segment lies farther from the port than
  the checked bound, exactly (up to rounding), not just the samples.
  Whether any point of a segment may be inserted is screened the same way:
  ``sigma`` along it stays above ``min(sigma_a, sigma_b) - (3R + d_a + R S) S² / 8``
  and ``d`` above ``(d_a + d_b - R S) / 2`` (the axis moves at most ``R S``);
  a segment that passes either screen is judged.
* **A move is judged on the grid it will be written on**: every 3 ms sample of
  its :class:`~services.robot_gateway.core.motion.JointMove` (the tick's
  ``t += period``, the last one at the move's end) and the segments between
  them, from the start, before it starts (:meth:`PortGuard.check_path`, NumPy
  batch form of the reference chain :func:`~shared.kinematics.chain.flange_pose_from_arm_joints`).
  The refusal names the time along the move and the distance.
* **Every tick** (:meth:`PortGuard.check_step`) judges the segment from the
  previous setpoint to the new one with the compiled chain
  (:class:`~shared.kinematics.compiled.ArmPoses`); the previous setpoint's
  numbers are kept, so it costs one forward chain per tick.
* **A planner asks for the bound itself** (:meth:`PortGuard.segment_bound`: the two ends' distances and
  the segment's bound, whether or not it can be inserted), to place the waypoints of a path about the port
  (:mod:`~services.robot_gateway.core.port_path`); it leaves the numbers the tick keeps alone.
* **Braking ahead for streams** (:meth:`PortGuard.check_stop`): a stream
  setpoint is also refused when the controlled stop that would follow it (the
  :class:`~services.robot_gateway.core.motion.StopProfile` from it and its
  velocity, which ends at ``q + v T / 2``) ends off the port, so the stop that a
  refusal starts was itself judged at its end. Its path is the straight
  joint-space segment to there, off its chord by at most ``R S² / 8`` with
  ``S = sum |v| T / 2`` (30 um at 0.2 rad/s on three joints, more at speed:
  that part is first order). A stop profile itself is not checked: it is the
  fastest stop the limits allow, and it keeps the direction it had, so an arm
  on its port ends where the braking look-ahead said.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.jit import njit
from shared.kinematics.chain import ArmKinematics, flange_pose_from_arm_joints
from shared.kinematics.compiled import ArmPoses, compiled_poses
from shared.kinematics.transforms import FloatArray
from shared.safety.checks import Rejection

__all__ = ["CAPTURE_RADIUS", "PathViolation", "PortGuard", "PortState"]

#: A shaft axis farther than this from its port point is not in the incision, m (module docstring).
CAPTURE_RADIUS = 0.02
#: A planned path keeps this much below the limit (m), so that the tick's compiled chain, which agrees
#: with the reference to ~1e-12, never refuses a sample the plan accepted.
PLAN_SLACK = 1e-9


def _shaft_step_py(
    q: FloatArray,
    q_ref: FloatArray,
    a: FloatArray,
    d: FloatArray,
    ca: FloatArray,
    sa: FloatArray,
    sign: FloatArray,
    offset: FloatArray,
    T0: FloatArray,
    E: FloatArray,
    shaft: float,
    wlen: float,
    P: FloatArray,
    T_0_F: FloatArray,
    T_0_V: FloatArray,
) -> tuple[float, float, float]:
    """``(d, sigma)`` of the joints ``q`` and ``S = sum |q - q_ref|``: one compiled call per tick.

    The flange pose is the compiled chain's (:mod:`shared.kinematics.compiled`), into the scratch arrays.
    """
    compiled_poses(q, 0.0, 0.0, 0.0, a, d, ca, sa, sign, offset, T0, E, shaft, wlen, T_0_F, T_0_V)
    r0, r1, r2 = P[0] - T_0_F[0, 3], P[1] - T_0_F[1, 3], P[2] - T_0_F[2, 3]
    z0, z1, z2 = T_0_F[0, 2], T_0_F[1, 2], T_0_F[2, 2]
    s = r0 * z0 + r1 * z1 + r2 * z2
    e0, e1, e2 = r0 - s * z0, r1 - s * z1, r2 - s * z2
    S = 0.0
    for i in range(q.shape[0]):
        S += abs(q[i] - q_ref[i])
    return math.sqrt(e0 * e0 + e1 * e1 + e2 * e2), s, S


_shaft_step = njit(_shaft_step_py)


def _shaft_rows_py(
    Q: FloatArray,
    a: FloatArray,
    d: FloatArray,
    ca: FloatArray,
    sa: FloatArray,
    sign: FloatArray,
    offset: FloatArray,
    T0: FloatArray,
    E: FloatArray,
    shaft: float,
    wlen: float,
    P: FloatArray,
    T_0_F: FloatArray,
    T_0_V: FloatArray,
    out: FloatArray,
) -> None:
    """``(d, sigma)`` of every row of ``Q`` (N, 6) into ``out`` (N, 2): the tick's own arithmetic, row by row."""
    for k in range(Q.shape[0]):
        dk, sk, _ = _shaft_step(Q[k], Q[k], a, d, ca, sa, sign, offset, T0, E, shaft, wlen, P, T_0_F, T_0_V)
        out[k, 0] = dk
        out[k, 1] = sk


_shaft_rows = njit(_shaft_rows_py)


@dataclass(frozen=True, slots=True)
class PortState:
    """Where the shaft axis stands relative to the port.

    distance : d, distance of the shaft axis from the port point, m
    depth    : how far the instrument's distal end lies past the port along the shaft, m (< 0: above it)
    inserted : ``depth > 0`` and ``distance < CAPTURE_RADIUS``
    """

    distance: float
    depth: float
    inserted: bool


@dataclass(frozen=True, slots=True)
class PathViolation:
    """The first segment of a path that leaves the port: its end's index and time, the distance bound, m."""

    index: int
    time: float
    distance: float
    rejection: Rejection


class PortGuard:
    """The port constraint of one arm (module docstring).

    kin  : the arm's chain; ``kin.port`` the port point, ``kin.port_tolerance`` the tolerance (m)
    name : the port's name, for the reasons
    """

    __slots__ = ("_a", "_args", "_b", "_kin", "_scratch", "name", "port", "radius", "reach", "tolerance")

    def __init__(self, kin: ArmKinematics, name: str = "port") -> None:
        g = kin.instrument
        self.name = name
        self.port: FloatArray = np.asarray(kin.port, dtype=np.float64).copy()
        self.tolerance = float(kin.port_tolerance)
        self.reach = float(g.shaft_length + g.wrist_length + g.jaw_length)
        robot = kin.robot
        self.radius = float(np.sum(np.abs(robot.a)) + np.sum(np.abs(robot.d)))
        self._kin = kin
        self._args = (*ArmPoses(kin).kernel_args, self.port)
        self._scratch = (np.empty((4, 4)), np.empty((4, 4)))
        _shaft_step(np.zeros(6), np.zeros(6), *self._args, *self._scratch)  # compile now, not in a tick
        _shaft_rows(np.zeros((1, 6)), *self._args, *self._scratch, np.empty((1, 2)))
        # the numbers of the two newest joint vectors judged: (q as bytes, d, sigma)
        self._a: tuple[bytes, float, float] | None = None
        self._b: tuple[bytes, float, float] | None = None

    # -- geometry ------------------------------------------------------------------------

    def shaft(self, q: FloatArray) -> tuple[float, float]:
        """``(d, sigma)`` of the robot joints ``q`` (6,) float64, finite (module docstring), m; compiled."""
        d, s, _ = self._step(q, q)
        return d, s

    def _step(self, q: FloatArray, q_ref: FloatArray) -> tuple[float, float, float]:
        d, s, S = _shaft_step(q, q_ref, *self._args, *self._scratch)
        return float(d), float(s), float(S)

    def shaft_batch(self, Q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(d (N,), sigma (N,))`` of robot joints ``Q`` (N, 6) through the reference chain (NumPy), m."""
        T = flange_pose_from_arm_joints(self._kin, Q)
        r = self.port - T[:, :3, 3]
        z = T[:, :3, 2]
        s = np.einsum("ij,ij->i", r, z)
        e = r - s[:, None] * z
        return np.sqrt(np.einsum("ij,ij->i", e, e)), s

    def shaft_rows(self, Q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(d (N,), sigma (N,))`` of robot joints ``Q`` (N, 6) through the tick's compiled chain, m: what the
        ticks will compute of each sample, at a tenth of :meth:`shaft_batch`'s cost for a planned path."""
        Qa = np.ascontiguousarray(Q, dtype=np.float64)
        out = np.empty((Qa.shape[0], 2))
        _shaft_rows(Qa, *self._args, *self._scratch, out)
        return out[:, 0], out[:, 1]

    def state(self, q: FloatArray) -> PortState:
        """Where the shaft axis of joints ``q`` (6,) stands (distance, depth, inserted)."""
        d, s = self.shaft(np.asarray(q, dtype=np.float64))
        return self._state(d, s)

    def _state(self, d: float, s: float) -> PortState:
        depth = self.reach - s
        return PortState(distance=d, depth=depth, inserted=depth > 0.0 and d < CAPTURE_RADIUS)

    def _inserted(self, d: float, s: float) -> bool:
        return s < self.reach and d < CAPTURE_RADIUS

    def _cached(self, q: FloatArray) -> tuple[float, float]:
        key = q.tobytes()
        for entry in (self._b, self._a):
            if entry is not None and entry[0] == key:
                return entry[1], entry[2]
        d, s = self.shaft(q)
        self._remember(key, d, s)
        return d, s

    def _remember(self, key: bytes, d: float, s: float) -> None:
        self._a, self._b = self._b, (key, d, s)

    # -- the segment rule ----------------------------------------------------------------

    def _bound(self, d_a: float, s_a: float, d_b: float, s_b: float, S: float) -> float:
        """The distance bound of the segment (module docstring), m."""
        R = self.radius + max(abs(s_a), abs(s_b))
        return max(d_a, d_b) + (R * S * S + 2.0 * abs(s_b - s_a) * S) / 8.0

    def _segment_rule(self, d_a: float, s_a: float, d_b: float, s_b: float, S: float) -> float | None:
        R = self.radius + max(abs(s_a), abs(s_b))
        s_low = min(s_a, s_b) - (3.0 * R + d_a + R * S) * S * S / 8.0
        d_low = 0.5 * (d_a + d_b - R * S)
        if not (s_low < self.reach and d_low < CAPTURE_RADIUS):
            return None  # no point of the segment can be inserted
        bound = self._bound(d_a, s_a, d_b, s_b, S)
        limit = max(self.tolerance, d_a) if self._inserted(d_a, s_a) else self.tolerance
        return bound if bound > limit else None

    def _reason(self, distance: float, what: str) -> str:
        return (
            f"{what} would take the shaft axis {distance * 1e3:.3g} mm from the port {self.name!r}, "
            f"more than its tolerance of {self.tolerance * 1e3:.3g} mm"
        )

    def segment_bound(self, q_a: FloatArray, q_b: FloatArray) -> tuple[float, float, float]:
        """``(d_a, d_b, bound)``: the distances of the shaft axis from the port at the joints ``q_a`` and
        ``q_b`` (both (6,), finite) and the bound of the distance along the straight joint-space segment
        between them (module docstring), m; whether or not the segment can be inserted. Compiled; the
        numbers :meth:`check_step` keeps are left alone, so a planner may call it between two ticks."""
        d_a, s_a = self.shaft(q_a)
        d_b, s_b, S = self._step(q_b, q_a)
        return d_a, d_b, self._bound(d_a, s_a, d_b, s_b, S)

    # -- checks --------------------------------------------------------------------------

    def check_step(self, q_a: FloatArray, q_b: FloatArray) -> Rejection | None:
        """The written step from the setpoint ``q_a`` to ``q_b`` (both (6,), finite); None if it keeps the rule."""
        d_a, s_a = self._cached(q_a)
        d_b, s_b, S = self._step(q_b, q_a)
        self._remember(q_b.tobytes(), d_b, s_b)
        bound = self._segment_rule(d_a, s_a, d_b, s_b, S)
        if bound is None:
            return None
        return Rejection("port", self._reason(bound, "this setpoint"))

    def check_stop(self, q_a: FloatArray, q_b: FloatArray, q_stop: FloatArray) -> Rejection | None:
        """The end ``q_stop`` of the controlled stop from the setpoint ``q_b`` that follows ``q_a``.

        The rule is the one of the segment from ``q_a`` (so an arm off its port may still brake
        towards it), judged at the stop's end (module docstring: first order in between).
        """
        d_a, s_a = self._cached(q_a)
        d, s = self.shaft(q_stop)
        if not self._inserted(d, s):
            return None
        limit = max(self.tolerance, d_a) if self._inserted(d_a, s_a) else self.tolerance
        if d <= limit:
            return None
        return Rejection("port", self._reason(d, "the controlled stop after this setpoint"))

    def check_target(self, q_ref: FloatArray, q: FloatArray) -> Rejection | None:
        """A target (a ``servo_jp`` stream's) ``q`` (6,) against the rule from the current setpoint ``q_ref``."""
        d_r, s_r = self._cached(q_ref)
        d, s = self.shaft(q)
        if not self._inserted(d, s):
            return None
        limit = max(self.tolerance, d_r) if self._inserted(d_r, s_r) else self.tolerance
        if d <= limit:
            return None
        return Rejection("port", self._reason(d, "the target"))

    def check_path(self, Q: FloatArray, times: FloatArray, duration: float) -> PathViolation | None:
        """The first segment of the sampled path ``Q`` (N, 6) that breaks the rule, or None.

        Q[0] is where the motion starts (the current setpoint), ``times`` (N,) the time of each
        sample along the motion (s, ``times[0] = 0``), ``duration`` the motion's, for the reason.
        """
        d, s = self.shaft_rows(Q)
        if Q.shape[0] < 2:
            return None
        S = np.sum(np.abs(np.diff(Q, axis=0)), axis=1)
        d_a, d_b, s_a, s_b = d[:-1], d[1:], s[:-1], s[1:]
        R = self.radius + np.maximum(np.abs(s_a), np.abs(s_b))
        s_low = np.minimum(s_a, s_b) - (3.0 * R + d_a + R * S) * S * S / 8.0
        d_low = 0.5 * (d_a + d_b - R * S)
        judged = (s_low < self.reach) & (d_low < CAPTURE_RADIUS)
        bound = np.maximum(d_a, d_b) + (R * S * S + 2.0 * np.abs(s_b - s_a) * S) / 8.0
        start_in = (s_a < self.reach) & (d_a < CAPTURE_RADIUS)
        limit = np.where(start_in, np.maximum(self.tolerance, d_a), self.tolerance)
        bad = judged & (bound > limit - PLAN_SLACK)
        if not bad.any():
            return None
        k = int(np.argmax(bad))
        t, dist = float(times[k + 1]), float(bound[k])
        reason = self._reason(dist, f"at t = {t:.3f} s of the {duration:.3f} s move, the path")
        return PathViolation(index=k + 1, time=t, distance=dist, rejection=Rejection("port", reason))
