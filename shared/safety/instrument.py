"""The speed limits of an instrument's joints from its drives' wheel speed (thesis 3.3.2).

One rule for the gateway, which moves the instrument joints with them, and the planner, which refuses a plan
whose instrument samples the drives could not follow:

* **Velocity.** Each joint's velocity limit is the wheel speed ``max_wheel_velocity``, except the yaw's, which is
  half of it: the two finger wheels turn at ``yaw ± jaw / 2``
  (:func:`services.robot_gateway.adapters.base.wheels_from_instrument_joints`), so a yaw at full speed leaves the
  jaw half the wheel speed to close with.
* **Acceleration.** Full speed within :data:`INSTRUMENT_RAMP` seconds from standstill: the drives accelerate
  their wheels at up to ~500 rad/s² (small DC servos, thesis 2.6); 6 rad/s in 20 ms is 300 rad/s².
"""

from __future__ import annotations

import numpy as np

from shared.cell import InstrumentConfig
from shared.kinematics.transforms import FloatArray

__all__ = ["INSTRUMENT_RAMP", "instrument_speed_limits"]

#: Seconds from standstill to full wheel speed, the instrument joints' acceleration limit (module docstring).
INSTRUMENT_RAMP = 0.02


def instrument_speed_limits(cfg: InstrumentConfig) -> tuple[FloatArray, FloatArray]:
    """``(v_max, a_max)`` of the roll, wrist, yaw and jaw of the instrument ``cfg``, rad/s and rad/s²."""
    w = cfg.max_wheel_velocity
    v = np.array([w, w, 0.5 * w, w])
    return v, v / INSTRUMENT_RAMP
