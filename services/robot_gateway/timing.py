"""How late an arm's control ticks start, and how long an accepted stream target waits for its write (thesis 3.5).

The control task (:meth:`~services.robot_gateway.arm.ArmRuntime.run`) ticks on
absolute deadlines; :class:`TickTiming` keeps, in rings allocated once, each
tick's lateness against its deadline and each accepted ``servo_jp`` target's
latency (accepted, checks done, to the first write tracking it). ``GET
/api/timing`` shows their quantiles since the last ``DELETE /api/timing``
(:meth:`TickTiming.reset`), within the rings; the benchmarks read them.

Recording costs two array stores per tick: nothing is summarised on the tick path.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shared.kinematics.transforms import FloatArray

#: Ticks whose lateness is kept (about 98 s at 3 ms: a benchmark's minute and its warm-up).
LATENESS_WINDOW = 1 << 15


def timing_summary(late: FloatArray, lat: FloatArray, late_ticks: int) -> dict[str, Any]:
    """The quantiles ``GET /api/timing`` shows of tick lateness ``late`` and setpoint latency ``lat`` (s)."""

    def q(x: FloatArray, p: float) -> float | None:
        return float(np.quantile(x, p)) if x.size else None

    return {
        "ticks": int(late.size),
        "late_ticks": late_ticks,
        "lateness_p50": q(late, 0.5) or 0.0,
        "lateness_p99": q(late, 0.99) or 0.0,
        "lateness_max": float(late.max()) if late.size else 0.0,
        "setpoint_latency_p50": q(lat, 0.5),
        "setpoint_latency_p99": q(lat, 0.99),
        "setpoint_latency_max": float(lat.max()) if lat.size else None,
        "setpoints": int(lat.size),
    }


class TickTiming:
    """Lateness of the ticks and latency of the accepted stream targets of one arm (module docstring)."""

    def __init__(self, period: float) -> None:
        self.period = float(period)
        self.ticks = 0
        self.late_ticks = 0  # ticks more than a period late: after each the deadline grid restarts
        self.setpoints = 0
        self._lateness = np.zeros(LATENESS_WINDOW)
        self._latency = np.zeros(LATENESS_WINDOW)
        self._window_from = (0, 0)  # ticks, setpoints where the window of summary() starts

    def tick(self, late: float) -> bool:
        """Record a tick that started ``late`` s after its deadline; whether it was more than a period late."""
        self._lateness[self.ticks % LATENESS_WINDOW] = late
        self.ticks += 1
        if late > self.period:
            self.late_ticks += 1
            return True
        return False

    def setpoint(self, latency: float) -> None:
        """Record an accepted stream target whose first write came ``latency`` s after it was accepted."""
        self._latency[self.setpoints % LATENESS_WINDOW] = latency
        self.setpoints += 1

    def lateness(self) -> FloatArray:
        """Lateness of the newest ticks (up to ``LATENESS_WINDOW``), s, oldest first."""
        return _newest(self._lateness, self.ticks)

    def setpoint_latency(self) -> FloatArray:
        """Accepted servo_jp target to its first write, s, for the newest targets (oldest first)."""
        return _newest(self._latency, self.setpoints)

    def reset(self) -> None:
        """Start the window of :meth:`window` now (``DELETE /api/timing``)."""
        self._window_from = (self.ticks, self.setpoints)

    def window(self) -> tuple[FloatArray, FloatArray]:
        """:meth:`lateness` and :meth:`setpoint_latency` since :meth:`reset` (within the rings)."""
        ticks0, setpoints0 = self._window_from
        late = self.lateness()
        lat = self.setpoint_latency()
        late = late[max(0, late.size - (self.ticks - ticks0)) :]
        return late, lat[max(0, lat.size - (self.setpoints - setpoints0)) :]

    def summary(self) -> dict[str, Any]:
        """Quantiles of :meth:`window` (``GET /api/timing``)."""
        late, lat = self.window()
        return timing_summary(late, lat, self.late_ticks)


def _newest(ring: FloatArray, count: int) -> FloatArray:
    n = min(count, LATENESS_WINDOW)
    idx = np.arange(count - n, count) % LATENESS_WINDOW
    return ring[idx].copy()
