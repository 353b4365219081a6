"""Every sample of a plan through the gateway's own checks before anything moves (thesis 3.4.4, 3.2, 3.3.4).

The thesis: "a robot exceeding its speed limit because the user has scheduled too little time for its movement
... the user gets an error message, which recommends to extend the time between the corresponding key-frames",
and "all trajectories are processed by the inverse kinematics and collision detection unit ... If collisions
occur, it is not possible to execute the trajectory". :func:`check_plan` judges each arm's samples, in the order
the gateway writes them, with the objects the gateway judges its ticks with, built from the same cell file:

* ``ik``: a pose the trocar or the robot inverse kinematics cannot reach (its status names why);
* the :class:`~shared.safety.checks.SetpointGuard` of the arm (``joint_limit``, ``velocity``, ``acceleration``:
  the per-cycle differences at the gateway's period, from rest at sample 0 and with the hold after the last
  sample, :meth:`~shared.safety.checks.SetpointGuard.check_path`);
* ``instrument``: the instrument joints within their limits and the drives' speed (the gateway's channel would
  lag behind a faster plan rather than refuse it, so the planner refuses it: the plan would not be what runs);
* ``port``: :meth:`~shared.safety.port.PortGuard.check_path` on the whole path of an inserted instrument;
* ``collision``: the whole-cell :class:`~shared.collision.checker.CellChecker` with every arm of the plan at its own
  sample of the same time and the cell's other arms where they stand.

A violation names the arm, the segment (key-frames i to i + 1), the sample and its time, the check, and for a
speed or acceleration violation the duration the segment needs at least. That duration is the segment's, scaled by
the larger of the velocity ratio and the square root of the acceleration ratio over the segment (time scaling a
segment by ``f`` divides its velocities by ``f`` and accelerations by ``f²``), with 5 % margin: the TCB tangents of
the neighbouring key-frames change with the duration too, so it is a recommendation, and the next check says
whether it was enough. The first violation of each arm and check is reported; every check runs, so one answer
shows everything that is wrong.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from services.planner.core.plan import ArmLimits, ArmPlan, CellPlanner, Plan
from services.planner.schemas import Violation
from shared.collision.checker import CellChecker
from shared.kinematics.chain import ArmStatus
from shared.kinematics.transforms import FloatArray

__all__ = ["NEEDED_MARGIN", "check_plan"]

#: The margin on the recommended segment duration (module docstring).
NEEDED_MARGIN = 1.05

_IK_WORDS = {
    ArmStatus.INVALID: "no valid pose",
    ArmStatus.TOO_CLOSE_TO_PORT: "the tip too close to the port (the wrist would pass it)",
    ArmStatus.INSERTION: "the instrument inserted too far or not far enough",
    ArmStatus.INSTRUMENT_LIMIT: "an instrument joint outside its limits",
    ArmStatus.UNREACHABLE: "the flange pose out of the robot's reach",
    ArmStatus.JOINT_LIMIT: "a robot joint outside its limits",
}


def _needed(arm: ArmPlan, lim: ArmLimits, period: float, seg: int, inst: bool = False) -> float:
    """The duration segment ``seg`` needs at least to keep within the velocity and acceleration limits."""
    m = np.flatnonzero(arm.segment == seg)
    lo, hi = max(int(m[0]) - 1, 0), min(int(m[-1]) + 2, arm.q.shape[0])
    X = arm.instrument if inst else arm.q
    assert X is not None
    v_max = lim.instrument_v_max if inst else lim.guard.v_max
    a_max = lim.instrument_a_max if inst else lim.guard.a_max
    assert v_max is not None and a_max is not None
    P = np.vstack([X[lo:hi], X[hi - 1 : hi]])
    v = np.diff(P, axis=0) / period
    a = np.diff(np.vstack([np.zeros((1, X.shape[1])), v]), axis=0) / period
    rv = float(np.max(np.abs(v) / v_max))
    ra = float(np.max(np.abs(a) / a_max))
    d = float(arm.keyframe_times[seg + 1] - arm.keyframe_times[seg])
    return d * max(rv, np.sqrt(ra), 1.0) * NEEDED_MARGIN


def _violation(plan: Plan, arm: ArmPlan, check: str, index: int, message: str, **extra: object) -> Violation:
    index = min(index, plan.samples - 1)
    seg = int(arm.segment[index])
    return Violation(
        arm=arm.arm,
        check=check,
        segment=(seg, seg + 1),
        index=index,
        time=round(float(plan.times[index]), 9),
        message=f"{arm.arm}, key-frames {seg} to {seg + 1}, t = {plan.times[index]:.3f} s: {message}",
        **extra,  # type: ignore[arg-type]
    )


def _arm_checks(planner: CellPlanner, plan: Plan, arm: ArmPlan) -> list[Violation]:
    lim = planner.limits[arm.arm]
    out: list[Violation] = []
    if arm.ik_status is not None:
        bad = np.flatnonzero(arm.ik_status != ArmStatus.OK)
        if bad.size:
            k = int(bad[0])
            status = ArmStatus(int(arm.ik_status[k]))
            out.append(_violation(plan, arm, "ik", k, f"the tip pose cannot be reached: {_IK_WORDS[status]}"))
            return out  # the joints are NaN from there: nothing else can be judged
    found = lim.guard.check_path(arm.q[1:], arm.q[0])
    if found is not None:
        k, rejection = found
        index = k + 1
        extra: dict[str, object] = {"joint": rejection.joint}
        if rejection.code in ("velocity", "acceleration"):
            seg = int(arm.segment[min(index, plan.samples - 1)])
            needed = _needed(arm, lim, plan.period, seg)
            extra["needed_duration"] = round(needed, 3)
            msg = f"{rejection.reason}; give the segment at least {needed:.3f} s"
        else:
            msg = rejection.reason
        out.append(_violation(plan, arm, rejection.code, index, msg, **extra))
    if arm.instrument is not None and lim.instrument_limits is not None:
        out += _instrument_checks(plan, arm, lim)
    if lim.port is not None:
        violation = lim.port.check_path(arm.q, plan.times, plan.duration)
        if violation is not None:
            out.append(
                _violation(
                    plan,
                    arm,
                    "port",
                    violation.index,
                    f"the shaft leaves the port by {violation.distance * 1e3:.2f} mm",
                )
            )
    return out


_INSTRUMENT_NAMES = ("roll", "wrist", "yaw", "jaw")


def _instrument_checks(plan: Plan, arm: ArmPlan, lim: ArmLimits) -> list[Violation]:
    X = arm.instrument
    assert X is not None and lim.instrument_limits is not None and lim.instrument_v_max is not None
    lo, hi = lim.instrument_limits[:, 0], lim.instrument_limits[:, 1]
    out = (X < lo) | (X > hi)
    if out.any():
        k, j = (int(x) for x in np.argwhere(out)[0])
        return [
            _violation(
                plan,
                arm,
                "instrument",
                k,
                f"instrument {_INSTRUMENT_NAMES[j]} = {X[k, j]:.4g} rad is outside its limits "
                f"[{lo[j]:g}, {hi[j]:g}] rad",
                joint=j,
            )
        ]
    v = np.abs(np.diff(X, axis=0)) / plan.period
    fast = v > lim.instrument_v_max * (1 + 1e-6)
    if fast.any():
        k, j = (int(x) for x in np.argwhere(fast)[0])
        seg = int(arm.segment[k + 1])
        needed = _needed(arm, lim, plan.period, seg, inst=True)
        return [
            _violation(
                plan,
                arm,
                "instrument",
                k + 1,
                f"instrument {_INSTRUMENT_NAMES[j]} would turn at {v[k, j]:.4g} rad/s, above its drives' "
                f"{lim.instrument_v_max[j]:g} rad/s; give the segment at least {needed:.3f} s",
                joint=j,
                needed_duration=round(needed, 3),
            )
        ]
    return []


def _collisions(
    planner: CellPlanner,
    checker: CellChecker,
    plan: Plan,
    others: Mapping[str, tuple[FloatArray, FloatArray | None]],
) -> list[Violation]:
    names = checker.arm_names
    A = len(names)
    by_name = {a.arm: a for a in plan.arms}
    Q = np.zeros((plan.samples, A, 6))
    I = np.zeros((plan.samples, A, 2))
    for k, name in enumerate(names):
        arm = by_name.get(name)
        if arm is not None:
            Q[:, k] = arm.q
            if arm.instrument is not None:
                I[:, k] = arm.instrument[:, :2]
            elif name in others and others[name][1] is not None:
                I[:, k] = others[name][1][:2]  # type: ignore[index]
        elif name in others:
            Q[:, k] = others[name][0]
            inst = others[name][1]
            if inst is not None:
                I[:, k] = inst[:2]
        else:
            home = planner.home(name)
            Q[:, k], I[:, k] = home[0], home[1][:2]
    moving = [names.index(a.arm) for a in plan.arms if a.arm in names]
    single = moving[0] if len(moving) == 1 else None
    # a sample where nothing moved since the last one judged has the same answer
    changed = np.ones(plan.samples, dtype=bool)
    changed[1:] = np.any(Q[1:] != Q[:-1], axis=(1, 2)) | np.any(I[1:] != I[:-1], axis=(1, 2))
    found = checker.first_hit(Q, I, single, changed)
    if found is not None:
        k, pairs = found
        a, b = pairs[0]
        arm = by_name.get(a.split("/")[0]) or by_name.get(b.split("/")[0]) or plan.arms[0]
        more = f" (and {len(pairs) - 1} more pairs)" if len(pairs) > 1 else ""
        return [_violation(plan, arm, "collision", k, f"{a} would hit {b}{more}")]
    return []


def check_plan(
    planner: CellPlanner,
    plan: Plan,
    *,
    collision: bool = True,
    others: Mapping[str, tuple[FloatArray, FloatArray | None]] | None = None,
) -> list[Violation]:
    """Every violation of ``plan`` (module docstring); empty when it may run.

    others : arm -> (robot joints, instrument joints) of the cell's arms not in the plan (default: home)
    """
    out: list[Violation] = []
    for arm in plan.arms:
        out += _arm_checks(planner, plan, arm)
    ik_failed = any(v.check == "ik" for v in out)
    if collision and not ik_failed:
        out += _collisions(planner, planner.checker, plan, others or {})
    return out
