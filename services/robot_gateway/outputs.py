"""What an arm's control tick hands out: joints, poses, forces and state changes, as arrays (thesis 3.4.1).

:class:`ArmOutputs` belongs to one :class:`~services.robot_gateway.arm.ArmRuntime`
and hands each tick's results to the cell (the
:class:`~services.robot_gateway.gateway.Gateway`'s outbox) through its
:class:`CellLink`. Nothing here builds a bus message or serializes anything:
the API process's :mod:`~services.robot_gateway.publisher` does that from the
arrays, off the control process.

Choices, and why:

* **measured_cp every 2nd tick, measured_cf every tick.** The flange and
  instrument FK cost ~160 us per arm on the development machine and building
  and serializing one ArmPoseSample ~230 us in the publisher, so with four
  arms a pose every 3 ms would take a third of a core: poses go out every
  ``CP_DECIMATION`` = 2 ticks (167 Hz, still above any display or recording
  need). The forces of each tick's amplifier values (~90 us) go out every
  tick, rotated with the newest flange pose (at most one tick old: at 1 rad/s
  the direction is off by 3 mrad).
* **State messages on change only**: the operating state, homed, busy and the
  fault; the full state goes out in the status snapshots.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Protocol

from services.robot_gateway.core.states import ArmStateMachine
from services.robot_gateway.instrument import InstrumentChannel
from shared.kinematics.transforms import FloatArray
from shared.safety.checks import Rejection
from shared.schemas.geometry import Pose
from shared.schemas.state import ArmState, CommandRejection

#: measured_cp is computed and handed out every this many ticks (see the module docstring).
CP_DECIMATION = 2


def pose_children(arm: str) -> tuple[str, str]:
    """The child frames of ``arm``'s tip and flange poses, as the bus and the REST state name them."""
    return f"{arm}/tip", f"{arm}/flange"


def arm_poses(arm: str, T_0_V: FloatArray, T_0_F: FloatArray) -> tuple[Pose, Pose]:
    """The tip and flange poses of ``arm`` in the basis frame (frame ``0``, children :func:`pose_children`)."""
    tip, flange = pose_children(arm)
    return Pose.from_matrix(T_0_V, frame="0", child=tip), Pose.from_matrix(T_0_F, frame="0", child=flange)


class CellLink(Protocol):
    """What an arm needs from the rest of the cell (the :class:`~services.robot_gateway.gateway.Gateway`)."""

    @property
    def collision_enabled(self) -> bool: ...

    @property
    def estop_pressed(self) -> bool: ...

    def collides(self, arm: str, q: FloatArray) -> Rejection | None: ...

    async def path_collides(self, arm: str, path: Sequence[FloatArray]) -> Rejection | None: ...

    def stop_all(self, reason: str, *, fault: bool = False) -> None: ...

    def emit_joints(
        self,
        arm: str,
        stamp: float,
        setpoint: FloatArray,
        measured: FloatArray,
        instrument: FloatArray | None = None,
        tick: int | None = None,
    ) -> None: ...

    def emit_pose(self, arm: str, stamp: float, T_0_V: FloatArray, T_0_F: FloatArray) -> None: ...

    def emit_forces(self, arm: str, stamps: FloatArray, forces: FloatArray) -> None: ...

    def emit_state(self, state: ArmState) -> None: ...

    def emit_rejection(self, rejection: CommandRejection) -> None: ...


class ArmOutputs:
    """The tick's joints, poses, forces and state changes of arm ``name``, handed to ``link`` (module docstring)."""

    def __init__(self, name: str, link: CellLink, channel: InstrumentChannel | None) -> None:
        self.name = name
        self.link = link
        self.channel = channel
        self.T_0_F: FloatArray | None = None  # newest flange pose (measured joints), frame 0
        self.T_0_V: FloatArray | None = None  # newest virtual instrument point pose
        self._published: tuple[object, ...] | None = None

    def poses_and_forces(self, tick: int, now: float, stamp: float, measured: FloatArray) -> bool:
        """The poses (every ``CP_DECIMATION`` ticks) and the forces of tick number ``tick``; whether forces came.

        now : ``time.monotonic()`` of the tick; stamp : its Unix time (the bus's clock)
        """
        ch = self.channel
        assert ch is not None
        if self.T_0_F is None or tick % CP_DECIMATION == 0:
            self.T_0_F, self.T_0_V = ch.poses(measured)
            self.link.emit_pose(self.name, stamp, self.T_0_V, self.T_0_F)
        assert self.T_0_F is not None
        forces = ch.forces(now, self.T_0_F)
        if forces is None:
            return False
        # Amplifier stamps are monotonic; the bus carries Unix time.
        self.link.emit_forces(self.name, forces[0] + (stamp - time.monotonic()), forces[1])
        return True

    def joints(self, stamp: float, setpoint: FloatArray, measured: FloatArray, tick: int | None = None) -> None:
        ch = self.channel
        self.link.emit_joints(self.name, stamp, setpoint, measured, None if ch is None else ch.measured, tick)

    def state(self, sm: ArmStateMachine) -> None:
        """Hand out the CRTK state if it changed since the last one handed out."""
        key = (sm.state, sm.is_homed, sm.is_busy, sm.fault)
        if key != self._published:
            self._published = key
            self.link.emit_state(sm.snapshot(time.time()))

    def rejection(self, rejection: Rejection, stamp: float) -> None:
        """Hand out a rejection of the tick's own (no caller hears of it)."""
        self.link.emit_rejection(
            CommandRejection.model_validate({"arm": self.name, "stamp": stamp, "source": "tick", **rejection.to_dict()})
        )
