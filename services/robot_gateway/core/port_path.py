"""move_cp about the port: a joint path that keeps the shaft on its port all the way (thesis 3.3, 3.3.4).

A ``move_cp`` of an inserted instrument turns the shaft about the port point and slides it along its axis
(thesis 3.3: the port is a fixed point of every motion through the abdominal wall). The straight
joint-space line of a :class:`~services.robot_gateway.core.motion.JointMove` to the target's joints leaves
the port for tilts above about 10 degrees (41 mm off at 30 degrees on the ARAMIS cell's arm1), and the
:class:`~shared.safety.port.PortGuard` then refuses the move. :func:`plan_port_path` plans
the path about the port instead:

1. The target is solved first (trocar and robot IK nearest the start, thesis 3.3.4, A.3), so that a target
   the chain cannot take is refused before anything else is done.
2. The poses in between are those of :class:`~shared.kinematics.port_motion.PortInterpolation` (the shaft
   axis turning about the port point, the depth linear, the rest of the orientation turning linearly),
   solved at waypoints ``s_i`` of the path parameter, each nearest the previous waypoint's joints and roll
   (``q_ref``, ``roll_hint``), so the joints follow one continuous solution.
3. The waypoints are placed by a step-size control on the port's own segment bound
   (:meth:`PortGuard.segment_bound`, the bound :meth:`PortGuard.check_step` judges a written step by): the
   straight joint-space segment between two waypoints keeps the axis within ``SEGMENT_FRACTION`` of the
   tolerance (of what is left of it after the two ends' own distance). The bound grows with the square of
   the joints' travel, so the next step is ``h sqrt(aim / bound)``, at most twice the last; a step
   whose bound is too large is solved again, shorter by the same rule.
4. The robot and instrument joints at the waypoints become a C² cubic spline in ``s``, and the motion
   along it the time-optimal profile within every joint's ``v_max`` and ``a_max`` (the cell's
   ``max_joint_velocity`` and ``max_joint_acceleration``, the instrument's wheel limits), from rest to rest
   (:mod:`~services.robot_gateway.core.path_profile`).
5. The profile is then sampled on the ticks' own 3 ms grid and judged as the ticks will judge it: the
   joint limits and the per-cycle velocity and acceleration of the
   :class:`~shared.safety.checks.SetpointGuard` (including the hold after the last
   sample), and :meth:`PortGuard.check_path`. A segment of the spline whose samples leave the port or a
   joint limit gets a waypoint in its middle; samples beyond a velocity or acceleration limit slow the
   whole profile by the excess. Then steps 4 and 5 again, up to ``MAX_ROUNDS`` times.

The result, :class:`PortPath`, is sampled like a JointMove (``duration``, ``sample(t) -> (q, v)``, ``q0``,
``q1``), and :attr:`PortPath.instrument` like the instrument's JointMove of a ``move_cp``, on the same
clock, so the tip goes where both take it together.

The start is at rest (as a JointMove's) and on its port (its shaft axis within the tolerance).

Refusals: a target or a pose on the way that the chain cannot take raises the chain's error
(:class:`~shared.errors.Unreachable`, :class:`~shared.errors.JointLimitViolation`, ...) with ``field =
"pose"`` and a message naming where along the path and the pose (V, the shaft's turn about the port, the
depth). Joints that still jump over a step of ``MIN_STEP`` of the path are looked at once more: where the
configuration nearest the previous waypoint leaves a joint limit there (the IK then took another
configuration of the arm), a :class:`~shared.errors.JointLimitViolation` naming the joint; otherwise a
:class:`~shared.errors.Singular` (the path passes a singular configuration). A start that is not on its
port raises :class:`~shared.errors.PlanningError` naming ``q0``.

Planning cost, measured on the ARAMIS cell's arm1 from its home (the straight instrument 7 cm past the
port) with the cell's limits and the wheels' (one solve ~0.7-1 ms on the development machine, which was
shared; CPU time of the whole plan, the best of five; the largest chunk is one solve and its bound). The
last two columns: the largest distance of the shaft axis from the port on the written 3 ms grid, and on
the JointMove's to the same joints::

    motion                        solves  waypoints  CPU ms  chunk ms  duration s  JointMove s  port    JointMove
    tilt  5 deg about x               11         11      12      1.0       0.274        0.266   4 nm      0.6 mm
    tilt 15 deg about x               30         30      31      1.4       0.509        0.496   6 nm      8.2 mm
    tilt 30 deg about x               60         60      60      1.4       0.861        0.835   5 nm     41.4 mm
    tilt 15 deg about z               25         25      30      1.5       0.510        0.503   8 nm      6.1 mm
    4 cm deeper                        5          5      12      1.6       0.284        0.281  25 nm      0.3 mm
    3 cm shallower                     4          4      11      1.9       0.242        0.239  53 nm      0.2 mm
    tilt 20 deg, 3 cm deeper          39         39      68      2.1       0.577        0.561   4 nm     14.9 mm

No step was solved twice (the step-size control aims at 70 % of the allowed bound), and no case needed a
second round of step 5.

**Why half the tolerance.** With ``SEGMENT_FRACTION`` below 1 the straight joint-space segments between
the waypoints keep the port by the port's own proof (the bound), whatever the spline does; the spline and
the ticks' samples are then checked on top. The bound is conservative by far: the spline between
waypoints whose segments were allowed 1 mm keeps the axis within nanometres of the port. The solves are
what the fraction buys (5 / 15 / 30 deg about x, the largest distance on the 3 ms grid): 15 / 42 / 85
solves at 0.25, 11 / 30 / 60 at 0.5, 8 / 22 / 43 at 1.0 (all within 16 nm); at 5 (segments allowed 10 mm,
no longer a proof) 4 / 10 / 20 solves and the spline still within 1.1 um (8 um for a 4 cm depth change),
and with no bound at all (one segment, then only step 5's repairs) 2 / 3 / 5 solves and 0.6 mm. So
about a third of the solves could go for a plan that rests on the 3 ms check alone; half the tolerance
keeps the proof, and the other half for the 3 ms grid's own segment term (up to 0.15 mm at the velocity
limits). The profile is 1-3 % slower than the JointMove along the straight line (the planning
margin, the grid of the phase plane, the longer way in joint space). A 30 deg tilt about z is refused: on
the way j5 reaches its limit (-120 deg) at 21.5 deg, and the target's nearest solution lies in another
configuration of the arm (the JointMove to it would leave the port by 48 cm).

**Stopping on the way.** A :class:`~services.robot_gateway.core.motion.StopProfile` goes straight on in
joint space; from a port path at speed that leaves the port (up to 3.7 mm on the 15 deg tilt, 4.3 mm on
the 30 deg one). :meth:`PortPath.stop` is the stop along the path instead (the fastest the limits allow,
:meth:`~services.robot_gateway.core.path_profile.PathProfile.stop`): within nanometres of the port, about
as long (0.22 s against 0.20 s at the most), its samples within the guard's limits.

Chunks: :func:`port_path_steps` is a generator that yields after every solve and every chunk of the
profile and the checks (each about a millisecond), and returns the path, so the control process runs it
between its ticks::

    steps = port_path_steps(kin, q0, instrument0, T_0_V, guard=guard, port=port)
    while True:
        try:
            next(steps)
        except StopIteration as done:
            path = done.value
            break
        await asyncio.sleep(0)

:func:`plan_port_path` runs it to its end in one go.
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from services.robot_gateway.core.path_profile import PathProfile, SplinePath, plan_profile, tick_times
from shared.errors import Infeasible, InvalidInput, JointLimitViolation, KinematicsError, PlanningError, Singular
from shared.kinematics.chain import (
    ArmKinematics,
    ArmSolution,
    arm_joints_from_instrument_pose,
    flange_pose_from_arm_joints,
)
from shared.kinematics.port_motion import PortInterpolation
from shared.kinematics.robots import all_joints_from_pose
from shared.kinematics.transforms import FloatArray
from shared.safety.checks import SetpointGuard, finite_vector
from shared.safety.port import PortGuard

__all__ = [
    "MAX_ROUNDS",
    "MIN_STEP",
    "SEGMENT_FRACTION",
    "InstrumentAlong",
    "PlanStats",
    "PortPath",
    "plan_port_path",
    "port_path_steps",
]

#: The part of the port's tolerance the straight segment between two waypoints may use (module docstring).
SEGMENT_FRACTION = 0.5
#: A step is aimed at this part of the allowed bound, so that few steps are solved twice.
_AIM = 0.7
#: The shortest step of the path parameter; joints that still jump over it are a discontinuity.
MIN_STEP = 1e-5
#: The most IK solves one plan may take.
MAX_SOLVES = 2000
#: Rounds of the 3 ms check and its repairs (module docstring, step 5).
MAX_ROUNDS = 12
#: Samples of the 3 ms grid judged between two yields.
_CHECK_CHUNK = 100
#: The first step is at least an eighth of this (the straight line to the target may be far off the way).
_FIRST_STEP = 0.1


@dataclass(frozen=True, slots=True)
class PlanStats:
    """What a plan cost: IK solves (all of them), steps solved again, waypoints, rounds of step 5, the
    slow-down of the profile (1: at the limits, less the planning margin), the 3 ms samples judged."""

    solves: int
    rejected: int
    waypoints: int
    rounds: int
    scale: float
    samples: int


class InstrumentAlong:
    """The instrument's joints along a :class:`PortPath` (roll, wrist, yaw, jaw), sampled like a JointMove."""

    __slots__ = ("_path",)

    def __init__(self, path: PortPath) -> None:
        self._path = path

    @property
    def duration(self) -> float:
        return self._path.duration

    @property
    def q0(self) -> FloatArray:
        return self._path.instrument0

    @property
    def q1(self) -> FloatArray:
        return self._path.instrument1

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """``(joints, velocities)`` (4,) each at ``t`` s from the start of the path."""
        return self._path.sample_instrument(t)


class PortPath:
    """A planned move about the port: robot joints (6) and instrument joints (4) on one profile.

    ``sample(t)`` gives the robot's ``(q, v)``, ``sample_instrument(t)`` the instrument's, both at ``t`` s from
    the start clamped to ``[0, duration]``; ``q0`` and ``q1`` (the robot's start and end), ``instrument0``
    and ``instrument1``; ``knots`` (n + 1,) and ``waypoints`` (n + 1, 10) the solved path; ``stats``.
    """

    __slots__ = ("_profile", "duration", "instrument", "instrument0", "instrument1", "q0", "q1", "stats")

    def __init__(self, profile: PathProfile, stats: PlanStats) -> None:
        self._profile = profile
        self.duration = profile.duration
        self.q0: FloatArray = profile.y0[:6]
        self.q1: FloatArray = profile.y1[:6]
        self.instrument0: FloatArray = profile.y0[6:]
        self.instrument1: FloatArray = profile.y1[6:]
        self.instrument = InstrumentAlong(self)
        self.stats = stats

    @property
    def knots(self) -> FloatArray:
        return self._profile.path.knots

    @property
    def waypoints(self) -> FloatArray:
        return self._profile.path.values

    def sample(self, t: float) -> tuple[FloatArray, FloatArray]:
        """The robot joints ``(q, v)`` (6,) each at ``t``; ``q0`` at ``t <= 0``, ``q1`` from ``duration`` on."""
        y, v = self._profile.sample(t)
        return y[:6], v[:6]

    def sample_instrument(self, t: float) -> tuple[FloatArray, FloatArray]:
        """The instrument joints ``(joints, velocities)`` (4,) each at ``t`` (roll, wrist, yaw, jaw)."""
        y, v = self._profile.sample(t)
        return y[6:], v[6:]

    def sample_joints(self, t: float) -> tuple[FloatArray, FloatArray]:
        """The robot joints (6,) and the instrument joints (4,) at ``t``, from one evaluation (a tick's)."""
        y, _ = self._profile.sample(t)
        return y[:6], y[6:]

    def sample_batch(self, times: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Robot (N, 6) and instrument (N, 4) joints at ``times`` (N,), each clamped as :meth:`sample`."""
        Y = self._profile.sample_batch(np.asarray(times, dtype=np.float64))
        return Y[:, :6], Y[:, 6:]

    def parameter(self, t: float) -> float:
        """The path parameter ``s`` in ``[0, 1]`` at ``t``."""
        return self._profile.parameter(float(t))[0]

    @property
    def q_final(self) -> FloatArray:
        """Where the robot comes to rest (``q1``; the name of a StopProfile's end)."""
        return self.q1

    def stop(self, t: float) -> PortPath:
        """The controlled stop along the path from where it is at ``t`` s (the last sample written): the
        fastest one the limits allow that keeps to the path, so the shaft stays on its port while it brakes
        (module docstring). A :class:`PortPath` itself, from the sample at ``t`` to rest, its clock from 0;
        ~1 ms to build (a Python loop over the profile's nodes ahead)."""
        return PortPath(self._profile.stop(float(t)), self.stats)


@dataclass
class _Waypoint:
    s: float
    y: FloatArray  # (10,) robot and instrument joints
    roll: float  # the trocar's total shaft roll gamma_M, the next solve's hint


def _where(interp: PortInterpolation, s: float, T_0_V: FloatArray) -> str:
    V = T_0_V[:3, 3]
    depth = interp.depth0 + s * (interp.depth1 - interp.depth0)
    return (
        f"{100.0 * s:.0f}% of the way (V at [{V[0]:.4f}, {V[1]:.4f}, {V[2]:.4f}] m, the shaft turned "
        f"{math.degrees(interp.swing_at(s)):.1f} deg about the port, the wrist {depth * 1e3:.1f} mm past it)"
    )


def _solve(kin: ArmKinematics, interp: PortInterpolation, s: float, prev: _Waypoint) -> tuple[_Waypoint, ArmSolution]:
    """The waypoint at ``s``, nearest ``prev``; the chain's error naming the pose on the way."""
    T = interp.pose(s)
    try:
        sol: ArmSolution = arm_joints_from_instrument_pose(
            kin, T, jaw=interp.jaw(s), q_ref=prev.y[:6], roll_hint=prev.roll
        )
    except (KinematicsError, InvalidInput) as exc:
        raise type(exc)(
            f"pose: the path to the target passes a pose the arm cannot take at {_where(interp, s, T)}: {exc.message}",
            field="pose",
            fraction=s,
            **exc.details,
        ) from exc
    y = np.concatenate([sol.q, sol.instrument_joints])
    return _Waypoint(s, y, float(sol.trocar.gamma_m)), sol


def _jump(
    kin: ArmKinematics, interp: PortInterpolation, s: float, prev: _Waypoint, sol: ArmSolution
) -> KinematicsError:
    """Why the joints jump from ``prev`` to ``sol`` (at ``s``) however short the step: the configuration nearest
    ``prev`` leaves a joint limit there (the IK then took another one), or the path passes a singularity."""
    q_prev = prev.y[:6]
    where = _where(interp, s, interp.pose(s))
    best: tuple[float, FloatArray] | None = None
    for _, q in all_joints_from_pose(kin.robot, sol.T_R_F, check_limits=False):
        q = q + 2.0 * np.pi * np.rint((q_prev - q) / (2.0 * np.pi))
        gap = float(np.sum(np.abs(q - q_prev)))
        if best is None or gap < best[0]:
            best = (gap, q)
    limits = np.asarray(kin.robot.joint_limits, dtype=np.float64)
    if best is not None:
        q = best[1]
        out = np.flatnonzero((q < limits[:, 0]) | (q > limits[:, 1]))
        if out.size:
            j = int(out[0])
            side, limit = ("upper", limits[j, 1]) if q[j] > limits[j, 1] else ("lower", limits[j, 0])
            return JointLimitViolation(
                f"pose: the path to the target passes a pose the arm cannot take at {where}: j{j + 1} would have to "
                f"go to {q[j]:.6g} rad, beyond its {side} limit {limit:.6g} rad (the arm's configuration would "
                "have to change on the way)",
                field="pose",
                joint=j,
                fraction=s,
            )
    return Singular(
        f"pose: the joints jump at {where}, however short the step: the path passes a singular configuration",
        field="pose",
        fraction=s,
    )


def port_path_steps(
    kin: ArmKinematics,
    q0: ArrayLike,
    instrument0: ArrayLike,
    T_0_V: ArrayLike,
    *,
    guard: SetpointGuard,
    port: PortGuard,
    jaw: float | None = None,
    instrument_v_max: ArrayLike | None = None,
    instrument_a_max: ArrayLike | None = None,
) -> Generator[None, None, PortPath]:
    """Plan the move about the port from the robot joints ``q0`` (6,) and instrument joints ``instrument0``
    (4,: roll, wrist, yaw, jaw), at rest, to the virtual instrument pose ``T_0_V`` (4, 4) in frame 0.

    guard : the arm's setpoint guard (joint limits, ``v_max``, ``a_max``, its ``dt`` the tick's period)
    port  : the arm's port guard (``kin``'s port and tolerance)
    jaw   : the jaw opening at the target, rad (default: the start's)
    instrument_v_max, instrument_a_max : (4,) limits of the instrument joints (default: none)

    A generator: it yields after every solve and every chunk of the checks, and returns the
    :class:`PortPath` (module docstring); :func:`plan_port_path` runs it to its end.
    """
    q_start = finite_vector(q0, 6, "q0")
    inst_start = finite_vector(instrument0, 4, "instrument0")
    if (instrument_v_max is None) != (instrument_a_max is None):
        raise InvalidInput("give both instrument_v_max and instrument_a_max, or neither", field="instrument_v_max")
    v_max = np.asarray(guard.v_max, dtype=np.float64)
    a_max = np.asarray(guard.a_max, dtype=np.float64)
    if instrument_v_max is not None and instrument_a_max is not None:
        iv = finite_vector(instrument_v_max, 4, "instrument_v_max")
        ia = finite_vector(instrument_a_max, 4, "instrument_a_max")
        if not (np.all(iv > 0.0) and np.all(ia > 0.0)):
            raise InvalidInput("instrument_v_max and instrument_a_max must be positive", field="instrument_v_max")
        v_lim, a_lim = np.concatenate([v_max, iv]), np.concatenate([a_max, ia])
    else:
        # without limits of their own the instrument joints do not bound the profile
        v_lim, a_lim = np.concatenate([v_max, np.full(4, np.inf)]), np.concatenate([a_max, np.full(4, np.inf)])
    tol = port.tolerance
    state = port.state(q_start)
    if not state.inserted or state.distance >= tol:
        raise PlanningError(
            f"q0: the start is not on its port {port.name!r} (shaft axis {state.distance * 1e3:.3g} mm from it, "
            f"{'inserted' if state.inserted else 'not inserted'}, tolerance {tol * 1e3:.3g} mm): a move about "
            "the port starts on it",
            field="q0",
        )

    # 1. the target
    T_target = np.array(T_0_V, dtype=np.float64)
    jaw_target = float(inst_start[3]) if jaw is None else float(jaw)
    g = kin.instrument
    roll_hint = float(inst_start[0]) / (1.0 - g.flange_roll_share) if g.flange_roll_share < 1.0 else None
    try:
        target = arm_joints_from_instrument_pose(kin, T_target, jaw=jaw_target, q_ref=q_start, roll_hint=roll_hint)
    except (KinematicsError, InvalidInput) as exc:
        raise type(exc)(f"pose: {exc.message}", field="jaw" if exc.field == "jaw" else "pose", **exc.details) from exc
    solves = 1
    yield

    # 2. the poses about the port
    interp = PortInterpolation.between(
        flange_pose_from_arm_joints(kin, q_start), inst_start, target.trocar, T_target, kin.port, g
    )
    start_roll = float(target.trocar.gamma_m) if roll_hint is None else roll_hint
    first = _Waypoint(0.0, np.concatenate([q_start, inst_start]), start_roll)
    yield

    # 3. waypoints by the segment bound
    def allowed(d_a: float, d_b: float) -> float:
        near = max(d_a, d_b)
        return near + SEGMENT_FRACTION * max(tol - near, 0.0)

    d_a, d_b, bound = port.segment_bound(q_start, target.q)
    excess = bound - max(d_a, d_b)
    # the bound grows with the square of the step: aim the first one by the straight line's (none: one step)
    h = 1.0
    if excess > 0.0:
        h = min(1.0, max(_FIRST_STEP / 8.0, math.sqrt(_AIM * SEGMENT_FRACTION * tol / excess)))
    points = [first]
    rejected = 0
    s = 0.0
    while s < 1.0:
        s_try = 1.0 if s + 1.1 * h >= 1.0 else s + h
        prev = points[-1]
        wp, sol = _solve(kin, interp, s_try, prev)
        solves += 1
        yield
        d_a, d_b, bound = port.segment_bound(prev.y[:6], wp.y[:6])
        limit = allowed(d_a, d_b)
        excess = bound - max(d_a, d_b)
        room = limit - max(d_a, d_b)
        ratio = math.sqrt(_AIM * room / excess) if excess > 0.0 else 2.0
        if bound > limit:
            rejected += 1
            h = (s_try - s) * min(0.5, ratio)
            if h < MIN_STEP:
                raise _jump(kin, interp, s_try, prev, sol)
        else:
            points.append(wp)
            h = (s_try - s) * min(2.0, ratio)
            s = s_try
        if solves >= MAX_SOLVES:
            raise Infeasible(
                f"pose: the path about the port needs more than {MAX_SOLVES} solves "
                f"(at {_where(interp, s, interp.pose(s))})",
                field="pose",
                fraction=s,
            )

    # 4. and 5. spline, profile, and the ticks' checks
    dt = guard.dt
    limits = np.asarray(guard.limits, dtype=np.float64)
    scale = 1.0
    samples = 0
    for rounds in range(1, MAX_ROUNDS + 1):
        spline = SplinePath(np.array([p.s for p in points]), np.array([p.y for p in points]))
        yield
        profile = yield from plan_profile(spline, v_lim, a_lim, scale=scale)
        times = tick_times(profile.duration, dt)
        Y = np.vstack([profile.y0, profile.sample_batch(np.minimum(times, profile.duration))])
        samples += times.shape[0]
        yield
        refine: set[int] = set()
        # the joint limits (hard, no slack, as the guard's)
        off = np.any((Y[:, :6] < limits[:, 0]) | (Y[:, :6] > limits[:, 1]), axis=1)
        t_all = np.concatenate([[0.0], times])
        for row in np.flatnonzero(off):
            refine.add(spline.segment(profile.parameter(float(t_all[row]))[0]))
        # the per-cycle velocity and acceleration, from rest and into the hold after the last sample
        steps = np.diff(np.vstack([Y, Y[-1:]]), axis=0) / dt
        acc = np.diff(np.vstack([np.zeros((1, 10)), steps]), axis=0) / dt
        over = max(float(np.max(np.abs(steps) / v_lim)), float(np.max(np.abs(acc) / a_lim)))
        # the port, on the whole path, in chunks
        for start in range(0, times.shape[0], _CHECK_CHUNK):
            stop = min(start + _CHECK_CHUNK, times.shape[0])
            violation = port.check_path(Y[start : stop + 1, :6], t_all[start : stop + 1], profile.duration)
            if violation is not None:
                end = start + violation.index
                for t in (t_all[end - 1], t_all[end]):
                    refine.add(spline.segment(profile.parameter(float(t))[0]))
            yield
        if not refine and over <= 1.0:
            return PortPath(
                profile,
                PlanStats(
                    solves=solves,
                    rejected=rejected,
                    waypoints=len(points),
                    rounds=rounds,
                    scale=scale,
                    samples=samples,
                ),
            )
        if over > 1.0:
            scale *= 0.99 / over
        # a waypoint in the middle of every segment that failed, nearest its left end
        for i in sorted(refine, reverse=True):
            left, right = points[i], points[i + 1]
            wp, _ = _solve(kin, interp, 0.5 * (left.s + right.s), left)
            solves += 1
            points.insert(i + 1, wp)
            yield
    raise Infeasible(
        f"pose: no path about the port passed the checks of the ticks after {MAX_ROUNDS} rounds "
        f"({len(points)} waypoints, {solves} solves)",
        field="pose",
    )


def plan_port_path(
    kin: ArmKinematics,
    q0: ArrayLike,
    instrument0: ArrayLike,
    T_0_V: ArrayLike,
    *,
    guard: SetpointGuard,
    port: PortGuard,
    jaw: float | None = None,
    instrument_v_max: ArrayLike | None = None,
    instrument_a_max: ArrayLike | None = None,
) -> PortPath:
    """:func:`port_path_steps` run to its end, in one go."""
    steps = port_path_steps(
        kin,
        q0,
        instrument0,
        T_0_V,
        guard=guard,
        port=port,
        jaw=jaw,
        instrument_v_max=instrument_v_max,
        instrument_a_max=instrument_a_max,
    )
    while True:
        try:
            next(steps)
        except StopIteration as done:
            path: PortPath = done.value
            return path
