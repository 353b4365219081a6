"""The "simulation only" robot: no controller, the setpoint becomes the measured position.

The thesis' online-control dialog has a *Simulation only* check box (3.4.1):
the software runs its whole pipeline, kinematics, collision checks and the 3-D
view, while no robot moves. This adapter is that mode behind the same port as
the real controllers: ``write`` stores the setpoint and the next ``read``
reports it as measured, one cycle later, as a controller that follows
perfectly. Nothing is sent anywhere. It also serves arms whose controller
protocol has no simulator (the EndoPAR cell's Stäubli camera arm).
"""

from __future__ import annotations

import time

import numpy as np

from services.robot_gateway.adapters.base import JointReading, Lifecycle, Status
from shared.errors import StateConflict
from shared.kinematics.transforms import FloatArray


class SimulationOnlyRobot:
    """:class:`~services.robot_gateway.adapters.base.RobotInterface` without a controller."""

    def __init__(self, name: str, q0: FloatArray, joint_names: tuple[str, ...] | None = None) -> None:
        self.name = name
        q = np.asarray(q0, dtype=np.float64)
        self.joint_names = joint_names or tuple(f"j{i + 1}" for i in range(q.shape[0]))
        self._q = q.copy()
        self._pending: FloatArray | None = None
        self._reading = JointReading(position=q.copy())
        self._lifecycle = Lifecycle.UNCONFIGURED
        self._counter = 0

    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    async def configure(self) -> None:
        if self._lifecycle is Lifecycle.FINALIZED:
            raise StateConflict(f"{self.name}: the interface was shut down", field="lifecycle")
        self._lifecycle = Lifecycle.INACTIVE

    async def activate(self) -> None:
        if self._lifecycle is not Lifecycle.INACTIVE:
            raise StateConflict(f"{self.name}: activate needs INACTIVE, is {self._lifecycle}", field="lifecycle")
        self._pending = None
        self._lifecycle = Lifecycle.ACTIVE

    async def deactivate(self) -> None:
        if self._lifecycle is Lifecycle.ACTIVE:
            self._lifecycle = Lifecycle.INACTIVE
        self._pending = None

    async def shutdown(self) -> None:
        self._lifecycle = Lifecycle.FINALIZED

    async def reset_fault(self) -> None:
        """Nothing latches here."""

    def write(self, t: float, dt: float, q: FloatArray) -> Status:
        if self._lifecycle is not Lifecycle.ACTIVE:
            return Status.NOT_ACTIVE
        q = np.asarray(q, dtype=np.float64)
        if q.shape != self._q.shape or not np.all(np.isfinite(q)):
            return Status.INVALID
        self._pending = q.copy()
        return Status.OK

    def read(self, t: float, dt: float) -> JointReading:
        r = self._reading
        if self._pending is not None:
            self._q[:] = self._pending
            self._pending = None
            self._counter += 1
            r.fresh, r.missed, r.stamp, r.counter = True, 0, time.monotonic(), self._counter
        else:
            r.fresh = False
            r.missed = r.missed + 1 if self._lifecycle is Lifecycle.ACTIVE else 0
        r.position[:] = self._q
        # Standing still is a valid state for a perfect follower: OK whether or not it moved.
        r.status = Status.OK if self._lifecycle is not Lifecycle.UNCONFIGURED else Status.NOT_ACTIVE
        return r
