"""The instrument's drive wheels and its joints, both ways (thesis 2.6, fig. 2.5).

Four wheels turn the shaft (roll), the wrist and the two fingers. The kinematics use
roll, wrist, yaw and jaw (:mod:`shared.kinematics.trocar`): the yaw of the gripper is
the mean of the two finger angles and the jaw opening their difference,
``yaw = (f1 + f2) / 2``, ``jaw = f1 - f2``; so finger 1 turns to ``yaw + jaw / 2`` and
finger 2 to ``yaw - jaw / 2``. Both sides of the drives' CAN frames need the map: the
gateway's instrument channel and the simulated drives with the world model.

The gateway converts one instrument's four values several times per 3 ms tick: a
single (4,) vector goes through Python floats (the same operations in the same
order, so the same numbers to the bit; ~1 us against ~4 us for NumPy's six calls
on four numbers), anything else through NumPy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from shared.kinematics.transforms import FloatArray


def instrument_joints_from_wheels(wheels: ArrayLike) -> FloatArray:
    """(..., 4) wheels roll, wrist, finger 1, finger 2 -> (..., 4) roll, wrist, yaw, jaw, rad."""
    w = np.asarray(wheels, dtype=np.float64)
    if w.shape == (4,):
        roll, wrist, f1, f2 = w.tolist()
        return np.array([roll, wrist, 0.5 * (f1 + f2), f1 - f2])
    out = np.empty_like(w)
    out[..., 0] = w[..., 0]
    out[..., 1] = w[..., 1]
    out[..., 2] = 0.5 * (w[..., 2] + w[..., 3])
    out[..., 3] = w[..., 2] - w[..., 3]
    return out


def wheels_from_instrument_joints(joints: ArrayLike) -> FloatArray:
    """(..., 4) roll, wrist, yaw, jaw -> (..., 4) wheels roll, wrist, finger 1, finger 2, rad."""
    j = np.asarray(joints, dtype=np.float64)
    if j.shape == (4,):
        roll, wrist, yaw, jaw = j.tolist()
        return np.array([roll, wrist, yaw + 0.5 * jaw, yaw - 0.5 * jaw])
    out = np.empty_like(j)
    out[..., 0] = j[..., 0]
    out[..., 1] = j[..., 1]
    out[..., 2] = j[..., 2] + 0.5 * j[..., 3]
    out[..., 3] = j[..., 2] - 0.5 * j[..., 3]
    return out


__all__ = ["instrument_joints_from_wheels", "wheels_from_instrument_joints"]
