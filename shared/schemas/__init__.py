"""Pydantic models of the messages and API bodies every service shares.

SI units throughout; every pose names its frame (docs/architecture.md, "Frames and units").
"""

from shared.schemas.geometry import JointState, Pose
from shared.schemas.health import ServiceHealth
from shared.schemas.state import ArmState, OperatingState

__all__ = ["ArmState", "JointState", "OperatingState", "Pose", "ServiceHealth"]
