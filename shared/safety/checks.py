"""The last check of a joint setpoint before it goes to the hardware (thesis 3.1, 3.5).

Every manipulator has its own control thread that sends new joint angles every
3 ms (thesis 3.5). Whatever produced a setpoint (a ``servo_jp`` from a client,
a sample of a :class:`~services.robot_gateway.core.motion.JointMove`, the
teleoperation mapping), :class:`SetpointGuard` judges it against the joint
limits and against the two previous setpoints, and answers ``None`` (send it) or
a :class:`Rejection` (do not send it, and say why). It never raises for a bad
setpoint: the control loop turns a rejection into an event at its edge
(docs/conventions.md, "Errors": hot loops return status codes).

Choices the thesis leaves open:

* The guard judges the *discrete* motion it is about to command: the velocity
  of one cycle ``(q - q_prev) / dt`` and the acceleration
  ``((q - q_prev) / dt - v_prev) / dt``, where ``v_prev`` is the velocity of the
  previous cycle as the caller commanded it (normally
  ``(q_prev - q_prevprev) / dt``). These are what the drives see, whatever
  continuous profile the samples came from. The profiles of
  :mod:`~services.robot_gateway.core.motion` are built so that their samples
  pass without any slack (see there); ``tolerance`` only absorbs floating-point
  rounding, relative to the limit: a value is accepted up to
  ``limit * (1 + tolerance)``.
* Joint limits are hard: no tolerance. A target exactly on a limit passes.
* Comparisons are written as "accept if within the limit", so that a NaN in
  ``q_prev`` or ``v_prev`` (a caller's bug) rejects the setpoint instead of
  slipping through every ``>`` test.
* Joints are named ``j1 .. jn`` in the human reason (as the controllers and the
  simulator name them) and by 0-based index in :attr:`Rejection.joint`.
  Positions are written in rad; the guard does not know which joints are
  prismatic.
* When several joints violate a check, the first one (lowest index) is
  reported: the reason stays short and the answer is deterministic.
* **A passing setpoint is judged on Python floats.** The gateway judges every
  arm's setpoint and stream target every 3 ms, and NumPy's calls on six numbers
  (~15 of them) cost more than the arithmetic: a setpoint that is plainly ``n``
  float64 numbers goes through the same operations in the same order on Python
  floats first (~4 us against ~14 us), and only one that fails a check there,
  or that is anything else, goes through the NumPy path, which names the
  failure. Both give the same answer (tested on seeded random setpoints about
  every limit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numpy.typing import ArrayLike

from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray

__all__ = ["Rejection", "SetpointGuard"]


@dataclass(frozen=True, slots=True)
class Rejection:
    """Why a setpoint (or a motion command) was not sent.

    ``code`` is one of ``"shape"``, ``"not_finite"``, ``"joint_limit"``,
    ``"velocity"``, ``"acceleration"``, ``"collision"``, ``"port"``
    (:mod:`~shared.safety.port`), ``"state"``;
    ``reason`` is a sentence naming the joint and the numbers; ``field`` the
    input at fault; ``joint`` the 0-based joint index when one joint is at fault.
    """

    code: str
    reason: str
    field: str = "position"
    joint: int | None = None

    def to_dict(self) -> dict[str, object]:
        """The JSON body of a rejected command."""
        return {"code": self.code, "reason": self.reason, "field": self.field, "joint": self.joint}


def _fmt_pair(value: float, limit: float) -> tuple[str, str]:
    """``value`` and ``limit`` with 3 significant digits, or more until they read differently."""
    for digits in range(3, 18):
        a, b = f"{value:.{digits}g}", f"{limit:.{digits}g}"
        if a != b:
            return a, b
    return f"{value!r}", f"{limit!r}"


def finite_vector(x: ArrayLike, n: int, name: str) -> FloatArray:
    """A finite float vector of shape (n,) (configuration, a planner's inputs), or InvalidInput naming ``name``."""
    try:
        arr = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be {n} numbers, got {x!r}", field=name) from exc
    if arr.shape != (n,):
        raise InvalidInput(f"Expected {name} with shape ({n},), got {arr.shape}", field=name)
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name} must be finite, got {arr.tolist()}", field=name)
    return arr


def _scalar(x: object, name: str) -> float:
    try:
        value = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"{name} must be a number, got {x!r}", field=name) from exc
    if not math.isfinite(value):
        raise InvalidInput(f"{name} must be finite, got {x!r}", field=name)
    return value


def _first_failing(ok: npt.NDArray[np.bool_]) -> int | None:
    """Index of the first False in ``ok``, None if all are True (the passing case, every cycle, costs one
    ``all``, without building an index array)."""
    if ok.all():
        return None
    return int(np.argmin(ok))


def _plain(x: object, n: int) -> bool:
    """``x`` is an (n,) float64 array: what the fast path of the checks takes as it is."""
    return type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (n,)


class SetpointGuard:
    """Checks one new setpoint against the previous two (per-cycle velocity and acceleration).

    limits : array, shape (n, 2)   lower and upper position limit per joint, rad
    v_max  : array, shape (n,)     velocity limit per joint, rad/s, > 0
    a_max  : array, shape (n,)     acceleration limit per joint, rad/s², > 0
    dt     : float                 control period, s (0.003 for the gateway)
    tolerance : float              relative slack on the velocity and acceleration limits, >= 0
    """

    __slots__ = (
        "_a_lim",
        "_fast",
        "_v_lim",
        "a_max",
        "dt",
        "limits",
        "n",
        "tolerance",
        "v_max",
    )

    def __init__(
        self, limits: ArrayLike, v_max: ArrayLike, a_max: ArrayLike, dt: float, *, tolerance: float = 1e-6
    ) -> None:
        try:
            lim = np.array(limits, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"limits must be an (n, 2) array of numbers, got {limits!r}", field="limits") from exc
        if lim.ndim != 2 or lim.shape[1] != 2 or lim.shape[0] < 1:
            raise InvalidInput(f"Expected limits with shape (n, 2), got {lim.shape}", field="limits")
        if not np.all(np.isfinite(lim)):
            raise InvalidInput("limits must be finite", field="limits")
        n = int(lim.shape[0])
        for j in range(n):
            if not lim[j, 0] <= lim[j, 1]:
                raise InvalidInput(
                    f"limits: j{j + 1} lower limit {lim[j, 0]:.6g} rad is above its upper limit {lim[j, 1]:.6g} rad",
                    field="limits",
                    joint=j,
                )
        v = finite_vector(v_max, n, "v_max")
        a = finite_vector(a_max, n, "a_max")
        if not np.all(v > 0.0):
            raise InvalidInput(f"v_max must be positive, got {v.tolist()}", field="v_max")
        if not np.all(a > 0.0):
            raise InvalidInput(f"a_max must be positive, got {a.tolist()}", field="a_max")
        dt_s = _scalar(dt, "dt")
        if not dt_s > 0.0:
            raise InvalidInput(f"dt must be a positive number of seconds, got {dt!r}", field="dt")
        tol = _scalar(tolerance, "tolerance")
        if not tol >= 0.0:
            raise InvalidInput(f"tolerance must not be negative, got {tolerance!r}", field="tolerance")
        for arr in (lim, v, a):
            arr.setflags(write=False)
        self.n: int = n
        self.dt: float = dt_s
        self.tolerance: float = tol
        self.limits: FloatArray = lim
        self.v_max: FloatArray = v
        self.a_max: FloatArray = a
        self._v_lim: FloatArray = v * (1.0 + self.tolerance)
        self._a_lim: FloatArray = a * (1.0 + self.tolerance)
        # per joint, as Python floats: lower, upper limit, velocity and acceleration bound, v_max
        self._fast: tuple[tuple[float, float, float, float, float], ...] = tuple(
            zip(
                lim[:, 0].tolist(),
                lim[:, 1].tolist(),
                self._v_lim.tolist(),
                self._a_lim.tolist(),
                v.tolist(),
                strict=True,
            )
        )

    def check_static(self, q: ArrayLike) -> Rejection | None:
        """Shape, finite and joint limits of ``q`` (a target of ``move_jp``); ``None`` if it passes."""
        arr, rejection = self._as_positions(q)
        if rejection is not None:
            return rejection
        assert arr is not None
        return self._check_limits(arr)

    def check_stream(self, q: ArrayLike, q_ref: FloatArray, horizon: float) -> Rejection | None:
        """A target of a tracked stream (``servo_jp``): static checks, then no joint farther from ``q_ref``
        than ``v_max * horizon`` (what a joint covers at full speed within ``horizon`` s: a larger step is a
        jump, not a stream). The per-cycle limits are the tracking filter's, judged by :meth:`check`.

        q_ref : array, shape (n,)   the current setpoint, rad
        """
        qs = self._floats(q)
        if qs is not None and _plain(q_ref, self.n) and self._within_limits(qs):
            h, slack = float(horizon), 1.0 + self.tolerance
            if all(abs(x - r) <= (j[4] * h) * slack for x, r, j in zip(qs, q_ref.tolist(), self._fast, strict=True)):
                return None
        return self._check_stream_arrays(q, q_ref, horizon)

    def _check_stream_arrays(self, q: ArrayLike, q_ref: FloatArray, horizon: float) -> Rejection | None:
        """:meth:`check_stream` on NumPy arrays: every input, and the rejection's words."""
        arr, rejection = self._as_positions(q)
        if rejection is not None:
            return rejection
        assert arr is not None
        rejection = self._check_limits(arr)
        if rejection is not None:
            return rejection
        ref = np.asarray(q_ref, dtype=np.float64)
        if ref.shape != (self.n,):
            raise InvalidInput(f"Expected q_ref with shape ({self.n},), got {ref.shape}", field="q_ref")
        reach = self.v_max * float(horizon)
        gap = np.abs(arr - ref)
        j = _first_failing(gap <= reach * (1.0 + self.tolerance))
        if j is not None:
            value, limit = _fmt_pair(float(gap[j]), float(reach[j]))
            return Rejection(
                "velocity",
                f"j{j + 1} is {value} rad from the current setpoint, more than the {limit} rad it covers at its "
                f"velocity limit within {float(horizon):g} s: a jump, not a stream (use move_jp)",
                joint=j,
            )
        return None

    def check(self, q: ArrayLike, q_prev: FloatArray, v_prev: FloatArray) -> Rejection | None:
        """Judge the setpoint ``q`` that follows ``q_prev``, commanded one cycle earlier with velocity ``v_prev``.

        q      : any object; a Rejection unless it is (n,) finite numbers
        q_prev : array, shape (n,)   the previous setpoint, rad
        v_prev : array, shape (n,)   the velocity of the previous cycle, rad/s
                                     (``(q_prev - q_prevprev) / dt``; zeros at rest)

        In this order: shape, finite, joint limits, velocity, acceleration; the
        first failure is returned, ``None`` if all pass.
        """
        qs = self._floats(q)
        if qs is not None and _plain(q_prev, self.n) and _plain(v_prev, self.n) and self._within_limits(qs):
            dt = self.dt
            for x, xp, vp, j in zip(qs, q_prev.tolist(), v_prev.tolist(), self._fast, strict=True):
                v = (x - xp) / dt
                if not (abs(v) <= j[2] and abs((v - vp) / dt) <= j[3]):
                    break
            else:
                return None
        return self._check_arrays(q, q_prev, v_prev)

    def check_path(
        self, Q: ArrayLike, q0: ArrayLike, v0: ArrayLike | None = None, *, hold: bool = True
    ) -> tuple[int, Rejection] | None:
        """The first setpoint of the sequence ``Q`` that :meth:`check` would refuse, written one per cycle after
        ``q0`` (moving at ``v0``, zeros: at rest), and its rejection; None if every one passes.

        Q    : (N, n) the setpoints in the order they are written, rad
        hold : judge also the hold after the last one (``Q[-1]`` again), as the tick writes it once the motion ends

        The same arithmetic as :meth:`check` on whole arrays (a planner judges thousands of setpoints at once);
        the failing one is judged by :meth:`check` itself, so the answer and its words are the same as the ticks'.
        The index is into ``Q`` (``N`` for the hold).
        """
        P = np.asarray(Q, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != self.n or P.shape[0] < 1:
            raise InvalidInput(f"Expected Q with shape (N, {self.n}), got {P.shape}", field="Q")
        start = np.asarray(q0, dtype=np.float64).reshape(1, self.n)
        steps = np.vstack([start, P, P[-1:]] if hold else [start, P])
        v = np.diff(steps, axis=0) / self.dt
        v_prev = np.vstack(
            [np.zeros((1, self.n)) if v0 is None else np.asarray(v0, dtype=np.float64).reshape(1, -1), v[:-1]]
        )
        acc = (v - v_prev) / self.dt
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        ok = (
            np.all((steps[1:] >= lo) & (steps[1:] <= hi), axis=1)
            & np.all(np.abs(v) <= self._v_lim, axis=1)
            & np.all(np.abs(acc) <= self._a_lim, axis=1)
        )
        while not ok.all():
            k = int(np.argmax(~ok))
            rejection = self._check_arrays(steps[k + 1], steps[k], v_prev[k])
            if rejection is not None:
                return k, rejection
            ok[k] = True  # the vector test was off by a rounding the scalar test does not make
        return None

    def _check_arrays(self, q: ArrayLike, q_prev: FloatArray, v_prev: FloatArray) -> Rejection | None:
        """:meth:`check` on NumPy arrays: every input, and the rejection's words."""
        arr, rejection = self._as_positions(q)
        if rejection is not None:
            return rejection
        assert arr is not None
        rejection = self._check_limits(arr)
        if rejection is not None:
            return rejection
        q_prev = np.asarray(q_prev, dtype=np.float64)
        v_prev = np.asarray(v_prev, dtype=np.float64)
        # A wrong q_prev / v_prev is the caller's bug, not a bad setpoint: raise, but never broadcast silently.
        if q_prev.shape != (self.n,):
            raise InvalidInput(f"Expected q_prev with shape ({self.n},), got {q_prev.shape}", field="q_prev")
        if v_prev.shape != (self.n,):
            raise InvalidInput(f"Expected v_prev with shape ({self.n},), got {v_prev.shape}", field="v_prev")
        v = (arr - q_prev) / self.dt
        j = _first_failing(np.abs(v) <= self._v_lim)
        if j is not None:
            value, limit = _fmt_pair(abs(float(v[j])), float(self.v_max[j]))
            return Rejection(
                "velocity",
                f"j{j + 1} would move at {value} rad/s in one cycle, above its limit {limit} rad/s",
                joint=j,
            )
        acc = (v - v_prev) / self.dt
        j = _first_failing(np.abs(acc) <= self._a_lim)
        if j is not None:
            value, limit = _fmt_pair(abs(float(acc[j])), float(self.a_max[j]))
            return Rejection(
                "acceleration",
                f"j{j + 1} would accelerate at {value} rad/s² in one cycle, above its limit {limit} rad/s²",
                joint=j,
            )
        return None

    def _floats(self, q: object) -> list[float] | None:
        """``q`` as ``n`` Python floats where it is plainly that (an (n,) float64 array, a list of floats);
        None for anything else, which the NumPy path judges."""
        if type(q) is np.ndarray:
            return q.tolist() if _plain(q, self.n) else None
        if type(q) is list and len(q) == self.n and all(type(x) is float for x in q):
            return q
        return None

    def _within_limits(self, qs: list[float]) -> bool:
        """Every value finite and within its joint's limits (the limits are finite: NaN and inf fail)."""
        return all(j[0] <= x <= j[1] for x, j in zip(qs, self._fast, strict=True))

    def _as_positions(self, q: object) -> tuple[FloatArray | None, Rejection | None]:
        try:
            raw = np.asarray(q)
        except Exception:  # any object may arrive from a client: the guard answers, it never raises
            return None, Rejection("shape", f"expected {self.n} joint positions, got {type(q).__name__}")
        if raw.dtype.kind not in "iuf":
            return None, Rejection(
                "shape", f"expected {self.n} joint positions as real numbers, got {raw.dtype} values"
            )
        if raw.shape != (self.n,):
            return None, Rejection("shape", f"expected {self.n} joint positions, got shape {raw.shape}")
        arr = raw.astype(np.float64, copy=False)
        j = _first_failing(np.isfinite(arr))
        if j is not None:
            return None, Rejection("not_finite", f"j{j + 1} = {arr[j]} is not a finite number", joint=j)
        return arr, None

    def _check_limits(self, q: FloatArray) -> Rejection | None:
        lo = self.limits[:, 0]
        hi = self.limits[:, 1]
        j = _first_failing((q >= lo) & (q <= hi))
        if j is None:
            return None
        if q[j] > hi[j]:
            value, limit = _fmt_pair(float(q[j]), float(hi[j]))
            return Rejection("joint_limit", f"j{j + 1} = {value} rad is above its upper limit {limit} rad", joint=j)
        value, limit = _fmt_pair(float(q[j]), float(lo[j]))
        return Rejection("joint_limit", f"j{j + 1} = {value} rad is below its lower limit {limit} rad", joint=j)
