"""Instrument poses between two poses about the port: the motions the port allows (thesis 3.3, 3.3.4).

Once the instrument is inserted, "the port point is a fixed point of every motion through the abdominal
wall" (thesis 3.3): the shaft may only turn about the port point and slide along its own axis. A
straight line between two virtual instrument poses ``T_0_V`` does not stay such a motion, and neither does
the straight joint-space line between their joints. :class:`PortInterpolation` gives the poses in between
in port coordinates, every one of them with its shaft through the port:

* the *shaft frame* S is the flange frame turned by the roll wheel (``T_0_S = T_0_F Rz(roll)``, thesis
  3.3.4: its ``z`` is the shaft ``x_M``, and ``instrument_pose_from_joints(T_0_S, 0, wrist, yaw)`` is the
  instrument's pose); its axis ``u = z_S`` turns about the port point along the great circle from the
  start's to the target's (the slerp of the shaft axis, a rotation about ``n = u_0 x u_1``), and the rest
  of its orientation, the turn about the shaft, goes linearly in angle (``R_0S(s) = Rot(n, s theta) R_0S0
  Rz(s phi)``);
* the insertion depth ``|P L|`` of the wrist joint goes linearly, ``L = P + depth u``, ``F = L - l u``;
* the instrument's wrist, yaw and jaw go linearly.

``s`` in ``[0, 1]`` is the path parameter. At ``s = 1`` the pose is the target itself, bit for bit.

Choices, and why:

* **The shaft frame, not V, is interpolated.** The shaft is what the port holds; with a bent wrist the
  direction from the port to V is not the shaft's, and turning it would swing the shaft by up to the
  wrist's angle about the port in a way the operator did not ask for.
* **The start's shaft goes through the port.** A start whose axis passes a little off the port (within
  the tolerance: a controller that lagged) is taken with its axis turned onto the line from the port to
  its wrist joint, so that every pose of the path is on the port and the path leaves the offset behind at
  once rather than carrying it along.
* **The turn about the shaft** is taken the way the roll wheel's target is (the target's trocar solution
  is the one nearest the start's roll): the angle ``phi`` is the ``2 pi`` equivalent nearest to the change
  of the total shaft roll ``gamma_M`` (the wheel's ``gamma'_M = (1 - flange_roll_share) gamma_M``), so a roll
  of more than half a turn goes the way the target says, not the short way. With the whole roll on the
  flange (``flange_roll_share = 1``) the wheel does not turn and the short way is taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray, matrix_from_axis_angle, rot_z, transform_from
from shared.kinematics.trocar import InstrumentGeometry, TrocarSolution, instrument_pose_from_joints

__all__ = ["PortInterpolation"]

#: Below this sine of the angle between the two shaft axes the swing is none (and its axis undefined).
_PARALLEL = 1e-12


def _rotation_onto(a: FloatArray, b: FloatArray) -> FloatArray:
    """The least rotation (3, 3) that turns the unit vector ``a`` onto the unit vector ``b`` (not opposite)."""
    c = np.cross(a, b)
    s = float(np.linalg.norm(c))
    if s < _PARALLEL:
        return np.eye(3)
    return matrix_from_axis_angle(c, math.atan2(s, float(np.dot(a, b))))


@dataclass(frozen=True)
class PortInterpolation:
    """Poses of the virtual instrument from a start to a target, about the port (module docstring).

    Build it with :meth:`between`.
    """

    port: FloatArray
    geometry: InstrumentGeometry
    R_0S0: FloatArray
    axis: FloatArray
    swing: float
    twist: float
    depth0: float
    depth1: float
    joints0: FloatArray
    joints1: FloatArray
    target: FloatArray

    @classmethod
    def between(
        cls,
        T_0_F0: FloatArray,
        instrument0: FloatArray,
        target: TrocarSolution,
        T_0_V1: FloatArray,
        port: FloatArray,
        geometry: InstrumentGeometry,
    ) -> PortInterpolation:
        """From the flange pose ``T_0_F0`` (4, 4) and the instrument joints ``instrument0`` (4,: roll, wrist,
        yaw, jaw) of the start to the target pose ``T_0_V1`` (4, 4) and its trocar solution ``target``.

        The start's wrist joint must lie past the port along the shaft (InvalidInput otherwise).
        """
        P = np.asarray(port, dtype=np.float64)
        inst0 = np.asarray(instrument0, dtype=np.float64)
        z0 = T_0_F0[:3, 2]
        L0 = T_0_F0[:3, 3] + geometry.shaft_length * z0
        r = L0 - P
        depth0 = float(np.linalg.norm(r))
        if not float(np.dot(r, z0)) > 0.0:
            raise InvalidInput(
                "the start's wrist joint is not past the port along the shaft: no motion about the port starts there",
                field="q0",
            )
        u0 = r / depth0
        R_0S0 = _rotation_onto(z0, u0) @ T_0_F0[:3, :3] @ rot_z(inst0[0])
        R_0S1 = target.T_0_F[:3, :3] @ rot_z(float(target.roll))
        u1 = R_0S1[:, 2]
        c = np.cross(u0, u1)
        sin = float(np.linalg.norm(c))
        axis = c / sin if sin >= _PARALLEL else np.array([1.0, 0.0, 0.0])
        swing = math.atan2(sin, float(np.dot(u0, u1))) if sin >= _PARALLEL else 0.0
        rest = (matrix_from_axis_angle(axis, swing) @ R_0S0).T @ R_0S1  # a turn about z
        twist = math.atan2(rest[1, 0], rest[0, 0])
        share = geometry.flange_roll_share
        if share < 1.0:
            # the total shaft roll gamma_M changes by what the wheel's share (1 - share) of it says
            roll_change = float(target.gamma_m) - float(inst0[0]) / (1.0 - share)
            twist += 2.0 * math.pi * round((roll_change - twist) / (2.0 * math.pi))
        joints1 = np.array([float(target.wrist), float(target.yaw), float(target.jaw)])
        return cls(
            port=P.copy(),
            geometry=geometry,
            R_0S0=R_0S0,
            axis=axis,
            swing=swing,
            twist=twist,
            depth0=depth0,
            depth1=float(target.insertion),
            joints0=inst0[1:].copy(),
            joints1=joints1,
            target=np.array(T_0_V1, dtype=np.float64),
        )

    def shaft_frame(self, s: float) -> FloatArray:
        """``T_0_S`` (4, 4) at ``s``: the flange frame turned by the roll wheel (module docstring)."""
        R = matrix_from_axis_angle(self.axis, s * self.swing) @ self.R_0S0 @ rot_z(s * self.twist)
        depth = self.depth0 + s * (self.depth1 - self.depth0)
        return transform_from(R, self.port + (depth - self.geometry.shaft_length) * R[:, 2])

    def joints(self, s: float) -> FloatArray:
        """Wrist, yaw and jaw (3,) at ``s``, rad."""
        out: FloatArray = self.joints0 + s * (self.joints1 - self.joints0)
        return out

    def pose(self, s: float) -> FloatArray:
        """``T_0_V`` (4, 4) at ``s`` in ``[0, 1]``; the target itself at ``s = 1``."""
        if s >= 1.0:
            return self.target.copy()
        wrist, yaw, _ = self.joints(s)
        out: FloatArray = instrument_pose_from_joints(self.shaft_frame(s), 0.0, wrist, yaw, self.geometry)
        return out

    def jaw(self, s: float) -> float:
        """The jaw opening at ``s``, rad."""
        return float(self.joints(s)[2]) if s < 1.0 else float(self.joints1[2])

    def swing_at(self, s: float) -> float:
        """How far the shaft has turned about the port at ``s``, rad."""
        return s * self.swing
