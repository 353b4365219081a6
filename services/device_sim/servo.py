"""The simulated controller's joint servo: command filter, following with velocity feed-forward, limits.

A robot controller does not jump to a real-time setpoint: it passes the
command through its own filter (MELFA: the "filter time" of the MXT
instruction, thesis 3.1.2; KUKA RSI likewise smooths corrections) and the
drives follow it with a position loop and velocity feed-forward, within
their velocity and acceleration limits. This model runs once per controller
cycle of ``dt``:

1. the command goes through a first-order filter with time constant ``tau``
   (``tau = 0`` passes it through), the same on every joint;
2. each joint follows the filtered command: the filter's velocity over the
   cycle is fed forward, and what remains of the error (to where the filter
   was a cycle ago: the feed-forward covers its last step) is closed within
   the cycle (gain ``1 / dt``). Where one cycle can do it within the
   limits and the next can go on at the command's velocity, the joint lands
   on the filtered command exactly: a command whose filtered form keeps to
   ``v_max`` and ``a_max`` is followed to the bit, with the filter's lag as
   the only lag, the same linear dynamics on every joint, so a synchronized
   joint-space command stays synchronized;
3. only a command beyond the limits (a jump, a step, a move at the limits
   sampled unevenly) meets them, in two ways:

   * a command that changed since the last cycle is a path to follow. The
     error's correction is limited to each joint's braking speed onto the
     path in whole cycles (in a frame moving with the command, so that the
     joint does not pass it), the velocity to ``v_max``, its change per cycle
     to ``a_max dt``; where one joint would exceed one of these, every
     moving joint's correction, velocity or change is scaled by the same
     factor, so the arm keeps to the joint-space path and its timing gives;
   * a command held since the last cycle (a step, the end of a move, a cycle
     without a new command) is a target to stop on, each joint on its own as
     the former servo did: it never moves away from the target and never
     faster than the speed from which it can brake onto it in whole cycles,
     so it settles there without overshoot or limit cycle, and lands;
4. the result is checked against the joint limits: a joint outside them
   stops the servo (the caller raises the controller's alarm), the joint
   stays where it was.

Units are the caller's (rad, rad/s, rad/s^2 for revolute joints).

Why. The former servo moved each joint towards the filtered command at
``min(|e| / dt, v_brake(|e|), v_max)``, the braking speed ``~ sqrt(2 a |e|)``
towards a target assumed to stop now: a joint following a moving command
lagged it by ``~ v^2 / (2 a)``, which differs joint by joint, so a joint-space
line was not followed on the line. In the 4 degree move about its port of
tests/services/robot_gateway/test_port.py, whose setpoints pass at most
0.557 mm from the port point, the simulated shaft passed 5.06 mm from it (two
runs); now 0.558 mm (three runs: the filtered command's own distance). In
tests/services/device_sim/test_servo.py a trapezoid at the joints' limits
lagged by up to 69 mrad; now it is within the filter's bound of the delayed
command (1.18249 mrad against the bound's 1.18290 with ``tau`` 20 ms).

Choices, and the numbers behind them:

* Gain ``1 / dt``. A slower position loop would add a lag of its own, the
  same on every joint, that the command filter ``tau`` already stands for;
  one cycle makes the measured joints the filtered command (FB_JOINT equals
  FJOINT) wherever the command is feasible, which the tests hold to the bit.
* One scale for all moving joints. The gateway streams every 3 ms, the MELFA
  takes the newest setpoint every 7.11 ms: each cycle's command step varies
  (0.83 to 1.38 times its five-cycle mean on J2 in the port move), and the
  filtered command asks up to 0.087 rad/s of velocity change in a cycle
  where ``a_max dt`` is 0.037. Limited joint by joint, the fastest joint
  fell behind alone: 1.0 and 3.6 mm from the port in that move; with one
  scale, the joints fall behind or run ahead along the line (0.56 mm).
* Exact braking speed (:func:`_braking_speed`, the gateway's formula). The
  textbook ``adt (sqrt(2 |e| / (a dt^2) + 1/4) - 1/2)`` of the former servo is a
  little fast between whole cycles and overshot steps of a few ``a dt^2`` by
  up to 4.5 %; this one overshoots none (400 random four-joint steps, every
  size from 1e-7 to 2 rad: 1.3e-15 relative, rounding).
* Steps stay joint by joint. One scale for a held command would hold back a
  joint that must brake at its full rate for another and make it pass its
  target; so the held case is the former per-joint law, made exact.

What it costs in behaviour: a move planned at a joint's acceleration limit
leaves no margin to make up a lead taken where the unevenly sampled command
asked for more, so the joints reach its end with some speed left, pass the
target and come back, each on its own (in the test of such a move: up to
1.3 mrad past with ``tau`` 20 ms, 16 mrad with ``tau`` 0). A command that stops
abruptly at speed is passed by up to ``v^2 / (2 a)`` less the filter's lead,
as a real drive would; the former servo, always braking, never passed one.

Cost: every simulated controller and instrument drive steps its servo each cycle,
some 1500 times a second in the ARAMIS cell. The NumPy form (:meth:`JointServo.step_reference`,
the reference) spends ~78 us of NumPy call overhead on six joints (45 us before the feed-forward);
:meth:`JointServo.step` runs the same operations in the same order joint by joint as one compiled
function (:mod:`shared.jit`; plain Python without numba), one pass over the joints per common
scale, 0.95 us (0.86 us before, the same process alternating both, held command), with the same
results to the bit (tests/services/device_sim/test_servo.py;
docs/decisions/0015-a-cheaper-simulated-cell.md, docs/decisions/0017-a-servo-that-follows-a-feasible-command.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from shared.jit import njit
from shared.kinematics.transforms import FloatArray


@dataclass(frozen=True, slots=True)
class StepResult:
    ok: bool
    limit_joint: int = -1  # index of the first joint that left its limits, -1 if none


_OK = StepResult(ok=True)


def _braking_speed(dist: Any, adt: Any, dt: float) -> Any:
    """Fastest speed from which a joint stops within ``dist``, slowing by ``adt`` per cycle of ``dt``.

    With ``u = dist / (adt dt)`` and ``m = floor((sqrt(8u + 1) - 1) / 2)`` the stop takes ``m + 1`` cycles at
    ``v, v - adt, ..., v - m adt``, whose distances add up to ``dist`` (the gateway's
    ``services.robot_gateway.core.motion.braking_speed``, the same formula). Scalars (the compiled step) or
    arrays (the reference) alike, the same operations either way. ``u <= 1`` gives ``dist / dt``: one cycle.
    """
    u = dist / (adt * dt)
    m = np.floor((np.sqrt(8.0 * u + 1.0) - 1.0) * 0.5)
    return adt * (u + 0.5 * m * (m + 1.0)) / (m + 1.0)


_braking = njit(_braking_speed)


def _step_joints(
    q: FloatArray,
    v: FloatArray,
    filtered: FloatArray,
    command: FloatArray,
    previous: FloatArray,
    limits: FloatArray,
    v_max: FloatArray,
    a_max: FloatArray,
    scratch: FloatArray,
    tau: float,
    dt: float,
) -> int:
    """One cycle of :meth:`JointServo.step_reference` joint by joint, in place; -1 or the first joint outside.

    Each line is the reference's array operation for one joint, in its order, so the results are the same
    floating-point numbers (``np.minimum``, ``np.maximum``, ``np.clip``, ``np.sign`` and ``np.where`` of
    finite values written out; a minimum over the joints is exact in any order). The common scales need
    the whole arm, hence one pass over the joints per scale. ``scratch`` (4, n) holds the filter's previous
    output, then the wanted, then the new velocities (row 0), each joint's braking speed onto the path, then
    its landing velocity (row 1), whether it lands (row 2) and its new position (row 3).
    """
    n = q.shape[0]
    alpha = dt / (tau + dt) if tau > 0.0 else 1.0
    scale_u = 1.0
    for i in range(n):
        before = filtered[i]
        f = before + alpha * (command[i] - before) if tau > 0.0 else command[i]
        filtered[i] = f
        ar = abs(before - q[i])
        brake = _braking(ar, a_max[i] * dt, dt)
        if command[i] != previous[i] and ar > 0.0:
            scale_u = min(scale_u, brake / max(ar / dt, brake))
        scratch[0, i] = before
        scratch[1, i] = brake
    scale_v = 1.0
    for i in range(n):
        c = command[i]
        f = filtered[i]
        adt = a_max[i] * dt
        v_ff = (f - scratch[0, i]) / dt
        r = scratch[0, i] - q[i]
        v_land = (f - q[i]) / dt
        land = abs(v_land - v_ff) <= adt and abs(v_land - v[i]) <= adt and abs(v_land) <= v_max[i]
        if c == previous[i]:
            sign_r = 1.0 if r > 0.0 else (-1.0 if r < 0.0 else 0.0)
            v_want = v_ff + sign_r * min(abs(r) / dt, scratch[1, i])
            ec = c - q[i]
            s = 1.0 if ec > 0.0 else (-1.0 if ec < 0.0 else 0.0)
            guard = _braking(abs(ec), adt, dt)
            toward = s * v_want
            if not toward > 0.0:  # np.maximum(toward, 0.0)
                toward = 0.0
            v_want = s * min(toward, guard)
            land = land and s * v_land >= 0.0 and abs(v_land) <= guard
        else:
            v_want = v_ff + scale_u * (r / dt)
            scale_v = min(scale_v, v_max[i] / max(abs(v_want), v_max[i]))
        scratch[0, i] = v_want
        scratch[1, i] = v_land
        scratch[2, i] = 1.0 if land else 0.0
    scale_a = 1.0
    for i in range(n):
        v_want = scratch[0, i]
        if command[i] != previous[i]:
            v_want = scale_v * v_want
        adt = a_max[i] * dt
        dv = min(max(v_want, -v_max[i]), v_max[i]) - v[i]
        if command[i] != previous[i]:
            scale_a = min(scale_a, adt / max(abs(dv), adt))
        scratch[0, i] = dv
    synchronous = scale_u == 1.0 and scale_v == 1.0 and scale_a == 1.0
    outside = -1
    for i in range(n):
        moving = command[i] != previous[i]
        dv = scratch[0, i]
        if moving:
            dv = scale_a * dv
        adt = a_max[i] * dt
        vn = v[i] + min(max(dv, -adt), adt)
        qn = q[i] + vn * dt
        if scratch[2, i] != 0.0 and (synchronous or not moving):
            qn = filtered[i]
            vn = scratch[1, i]
        if outside < 0 and (qn < limits[i, 0] or qn > limits[i, 1]):
            outside = i
        scratch[0, i] = vn
        scratch[3, i] = qn
    for i in range(n):
        previous[i] = command[i]
    if outside >= 0:
        for i in range(n):
            v[i] = 0.0
        return outside
    for i in range(n):
        q[i] = scratch[3, i]
        v[i] = scratch[0, i]
    return -1


_step_compiled = njit(_step_joints)
_warm = False


def _compile() -> None:
    """Compile (or load from numba's cache) the step for the arrays a servo holds, once per process: at the
    first servo's construction, not in a controller's first cycle, which it would hold up for a second."""
    global _warm
    if not _warm:
        one, two = np.zeros(1), np.zeros((1, 2))
        _step_compiled(
            one.copy(),
            one.copy(),
            one.copy(),
            one.copy(),
            one.copy(),
            two,
            one + 1,
            one + 1,
            np.zeros((4, 1)),
            0.0,
            1.0,
        )
        _warm = True


class JointServo:
    """Joint servo with a command filter and velocity feed-forward (see the module docstring)."""

    def __init__(
        self,
        q0: FloatArray,
        limits: FloatArray,
        v_max: FloatArray,
        a_max: FloatArray,
        *,
        tau: float = 0.0,
    ) -> None:
        q = np.asarray(q0, dtype=np.float64)
        self.n = q.shape[0]
        self.limits = np.asarray(limits, dtype=np.float64).reshape(self.n, 2)
        self.v_max = np.broadcast_to(np.asarray(v_max, dtype=np.float64), (self.n,)).copy()
        self.a_max = np.broadcast_to(np.asarray(a_max, dtype=np.float64), (self.n,)).copy()
        if tau < 0:
            raise ValueError("tau must be >= 0")
        self.tau = tau
        self.q = q.copy()  # measured joint positions
        self.v = np.zeros(self.n)
        self.filtered = q.copy()  # output of the command filter
        self.command = q.copy()  # last command received
        self._previous = q.copy()  # the command the previous step saw: unchanged since, it is held
        # The compiled step's new positions and velocities (rows), kept until every joint is within its limits:
        # one array, not two, since each array argument costs the call some 0.1 us of unboxing.
        self._scratch = np.empty((4, self.n))
        # a copy: a read-only view (a frozen config's array) would be another signature, compiled in a cycle
        self.limits = np.array(self.limits, order="C")
        _compile()

    def reset(self, q: FloatArray | None = None) -> None:
        """Stand still at ``q`` (default: where the joints are); the filter forgets old commands."""
        if q is not None:
            self.q[:] = q
        self.v[:] = 0.0
        self.filtered[:] = self.q
        self.command[:] = self.q
        self._previous[:] = self.q

    def set_command(self, q_cmd: FloatArray) -> None:
        self.command[:] = q_cmd

    def step(self, dt: float) -> StepResult:
        """Advance one controller cycle of ``dt`` seconds towards the current command (compiled; see the
        module docstring: the same results as :meth:`step_reference`)."""
        j = _step_compiled(
            self.q,
            self.v,
            self.filtered,
            self.command,
            self._previous,
            self.limits,
            self.v_max,
            self.a_max,
            self._scratch,
            float(self.tau),
            float(dt),
        )
        return _OK if j < 0 else StepResult(ok=False, limit_joint=int(j))

    def step_reference(self, dt: float) -> StepResult:
        """:meth:`step` in NumPy, the reference: advance one controller cycle of ``dt`` seconds."""
        before = self.filtered.copy()
        if self.tau > 0.0:
            alpha = dt / (self.tau + dt)
            self.filtered += alpha * (self.command - self.filtered)
        else:
            self.filtered[:] = self.command
        f = self.filtered
        adt = self.a_max * dt
        held = self.command == self._previous
        moving = ~held
        # Follow the filtered command: its velocity fed forward, and what remains of the error (to where the
        # command was, since the feed-forward covers its last step) closed within one cycle, or, where a
        # joint could then no longer brake onto the path, at the fraction of it that every joint can.
        v_ff = (f - before) / dt
        r = before - self.q
        ar = np.abs(r)
        brake = _braking_speed(ar, adt, dt)
        ratio = np.divide(brake, np.maximum(ar / dt, brake), out=np.ones_like(ar), where=moving & (ar > 0.0))
        scale_u = np.min(ratio, initial=1.0)
        v_want = np.where(moving, v_ff + scale_u * (r / dt), v_ff + np.sign(r) * np.minimum(ar / dt, brake))
        # Land on the filtered command when one cycle can do it within the limits and the next can go on
        # at the command's velocity: a feasible command is followed exactly.
        v_land = (f - self.q) / dt
        land = (np.abs(v_land - v_ff) <= adt) & (np.abs(v_land - self.v) <= adt) & (np.abs(v_land) <= self.v_max)
        # A command held since the last cycle is a target to stop on: never move away from it, never
        # faster than the joint can brake onto it (the filter only approaches it, from one side).
        ec = self.command - self.q
        s = np.sign(ec)
        guard = _braking_speed(np.abs(ec), adt, dt)
        v_want = np.where(held, s * np.minimum(np.maximum(s * v_want, 0.0), guard), v_want)
        land &= moving | ((s * v_land >= 0.0) & (np.abs(v_land) <= guard))
        # Where a moving command asks for more than a limit allows, all its moving joints slow alike: the
        # joint-space path is kept, its timing gives.
        scale_v = np.min(np.where(moving, self.v_max / np.maximum(np.abs(v_want), self.v_max), 1.0), initial=1.0)
        v_want = np.where(moving, scale_v * v_want, v_want)
        dv = np.clip(v_want, -self.v_max, self.v_max) - self.v
        scale_a = np.min(np.where(moving, adt / np.maximum(np.abs(dv), adt), 1.0), initial=1.0)
        dv = np.where(moving, scale_a * dv, dv)
        v_new = self.v + np.clip(dv, -adt, adt)
        q_new = self.q + v_new * dt
        land &= held | (scale_u == 1.0 and scale_v == 1.0 and scale_a == 1.0)
        q_new = np.where(land, f, q_new)
        v_new = np.where(land, v_land, v_new)
        self._previous[:] = self.command
        outside = (q_new < self.limits[:, 0]) | (q_new > self.limits[:, 1])
        if np.any(outside):
            self.v[:] = 0.0
            return StepResult(ok=False, limit_joint=int(np.argmax(outside)))
        self.q[:] = q_new
        self.v[:] = v_new
        return StepResult(ok=True)
