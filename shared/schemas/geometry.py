"""Poses and joint states on the wire (SI units, frames named)."""

from __future__ import annotations

import math
from typing import Annotated, Self

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from shared.kinematics.transforms import (
    FloatArray,
    matrix_from_quaternion,
    pose_from_transform,
    transform_from,
)
from shared.schemas.numbers import JsonFloat


def _finite(values: list[float]) -> list[float]:
    if all(map(math.isfinite, values)):  # the usual case, without a Python loop (every published sample)
        return values
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise ValueError(f"element {i} is not finite ({v})")
    return values


# Strict elements: a pose or joint vector in a request body must hold numbers, not ``true`` or ``"0.1"``
# (shared.schemas.numbers); NumPy's float scalars, from which the gateway builds its samples, still pass.
FiniteVector = Annotated[list[JsonFloat], AfterValidator(_finite)]


class Pose(BaseModel):
    """A rigid pose of frame ``child`` in frame ``frame``.

    ``orientation`` is a unit quaternion ``(w, x, y, z)``; inputs within 1e-6 of
    unit norm are normalized, others are rejected (a silently renormalized
    quaternion hides a client bug).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    frame: str = Field(min_length=1, description="frame the pose is expressed in, e.g. '0' (basis)")
    child: str = Field(default="", description="frame whose pose this is, e.g. 'arm1/tip'")
    position: FiniteVector = Field(min_length=3, max_length=3, description="m")
    orientation: FiniteVector = Field(
        default=[1.0, 0.0, 0.0, 0.0], min_length=4, max_length=4, description="unit quaternion (w, x, y, z)"
    )

    @model_validator(mode="after")
    def _unit_quaternion(self) -> Self:
        # runs again for every Pose a sample model takes: sum's order, without the generator
        w, x, y, z = self.orientation
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if abs(n - 1.0) > 1e-6:
            raise ValueError(f"orientation must be a unit quaternion (norm {n:.6g})")
        return self

    @classmethod
    def from_matrix(cls, T: FloatArray, *, frame: str, child: str = "") -> Pose:
        """From a 4x4 homogeneous transform ``T_frame_child``."""
        position, orientation = pose_from_transform(T, "T")
        return cls(frame=frame, child=child, position=position, orientation=orientation)

    def to_matrix(self) -> FloatArray:
        """The 4x4 homogeneous transform ``T_frame_child``."""
        R = matrix_from_quaternion(np.asarray(self.orientation))
        return transform_from(R, np.asarray(self.position))


class JointState(BaseModel):
    """Joint positions (rad or m), velocities and efforts of one mechanism, CRTK style."""

    model_config = ConfigDict(extra="forbid")

    name: list[str] = Field(description="joint names, one per position")
    position: FiniteVector
    velocity: FiniteVector | None = None
    effort: FiniteVector | None = None
    stamp: float = Field(ge=0.0, description="seconds since the Unix epoch")

    @model_validator(mode="after")
    def _lengths(self) -> Self:
        n = len(self.name)
        for field in ("position", "velocity", "effort"):
            values = getattr(self, field)
            if values is not None and len(values) != n:
                raise ValueError(f"{field} has {len(values)} values for {n} joint names")
        return self
