"""The cell's geometry for the browser's 3-D view (thesis 3.4.3): what the page needs to draw every arm itself.

``GET /api/cell/geometry`` answers, per arm, the robot's modified-DH table and joint convention
(:class:`shared.kinematics.robots.RobotModel`), its base pose ``T_0_R`` (thesis A.1, computed here from
the cell file's mount so that the page never repeats that conversion), the instrument's geometry
(thesis 3.3.4) and the collision model's boxes (thesis 3.2, :class:`shared.collision.models.ArmCollisionModel`:
the model's nominal boxes, the cell's overrides, the safety margin, the instrument parts); the ports, the
masters' mount poses and the world's tissue and thread.

The page runs the forward kinematics on these numbers for every state message the gateway pushes
(``web/js/cell3d/kinematics.js``; docs/decisions/0022-three-js-cell-view.md says why there and not in the
gateway); ``tests/web/test_cell_view.py`` holds it to :mod:`shared.kinematics` within 1e-9 m.
Every number comes from the same objects the gateway and the collision checker use, so a cell file's change
reaches the view without a second copy of any table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shared.cell import CellConfig
from shared.collision.models import FRAME_W, ArmCollisionModel
from shared.kinematics.transforms import FloatArray


def _rows(matrix: FloatArray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(matrix, dtype=np.float64)]


def _floats(values: Any) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]


def cell_geometry(cell: CellConfig) -> dict[str, Any]:
    """The JSON body of ``GET /api/cell/geometry`` (module docstring); SI units, poses as 4 x 4 row lists."""
    arms: list[dict[str, Any]] = []
    for arm in cell.arms:
        robot = arm.robot
        model = ArmCollisionModel.from_arm(arm)
        inst = arm.instrument
        arms.append(
            {
                "name": arm.name,
                "model": arm.model,
                "role": arm.role,
                "port": arm.port,
                "T_0_R": _rows(arm.T_0_R),
                "dh": {
                    "alpha": _floats(robot.alpha),
                    "a": _floats(robot.a),
                    "d": _floats(robot.d),
                    "joint_sign": _floats(robot.joint_sign),
                    "joint_offset": _floats(robot.joint_offset),
                },
                "joint_limits": _rows(robot.joint_limits),
                "instrument": None
                if inst is None
                else {
                    "kind": inst.kind,
                    "shaft_length": inst.shaft_length,
                    "wrist_length": inst.wrist_length,
                    "jaw_length": inst.jaw_length,
                    "jaw_limits": list(inst.jaw_limits),
                    "shaft_diameter": arm.collision.shaft_diameter,
                },
                "parts": [
                    {"name": p.name, "frame": p.frame, "lo": _floats(p.lo), "hi": _floats(p.hi)} for p in model.parts
                ],
            }
        )
    world = cell.world
    return {
        "cell": cell.name,
        "frame_w": FRAME_W,
        "arms": arms,
        "ports": [{"name": p.name, "position": list(p.position), "tolerance": p.tolerance} for p in cell.ports],
        "masters": [{"name": m.name, "T_0_P": _rows(m.mount.matrix())} for m in cell.masters],
        "tissue": None if world.tissue is None else {"point": world.tissue.point, "normal": world.tissue.normal},
        "thread": None
        if world.thread is None
        else {"anchor": world.thread.anchor, "free_end": world.thread.free_end, "length": world.thread.length},
    }
