"""Messages of the fluid worker: a 2-D primitive to generalize, and what comes back (thesis 5.7.4 item 1).

A requester sends a :class:`GeneralizeRequest` on ``topics.FLUID_GENERALIZE``
with a reply subject of its own; a worker of the queue group
``topics.FLUID_QUEUE`` answers on that subject with a stream of
:data:`FluidReply` messages, told apart by ``kind``::

    accepted            a worker took the request (``worker`` names it)
    progress *          fraction of the simulation done, non-decreasing, in [0, 1]
    result | error      the generated path, or the reason there is none; always last

The protocol and the worker's side of it are described in
:mod:`services.fluid_worker.handlers`; :func:`shared.fluid_client.request_generalize`
is the requester's side.

Choices made here:

* The plane coordinates are whatever length unit the demonstration uses
  (metres in the platform, millimetres in the LASA benchmark); times are
  seconds. Obstacles and the obstacle mask are in the same plane coordinates.
* Points are ``[x, y]`` pairs, so a path reads like the CLI's JSON output.
  Every number must be finite; a ``NaN`` or an infinity is rejected here with
  the JSON path of the value (``xy.3.1``), before any simulation starts.
* ``settings`` overrides fields of the core's ``FluidSettings`` by name; the
  worker rejects an unknown name with ``field="settings.<name>"``. Left as a
  mapping here so that the message schema does not follow every tuning knob
  of the solver.
* An error reply carries the body of :meth:`shared.errors.AramisError.to_dict`
  (``error`` code, ``message``, ``field``, ``details``), so the requester can
  raise the same class again.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, ValidationInfo, field_validator

from shared.schemas.numbers import JsonFiniteFloat, JsonInt64

# Strict (shared.schemas.numbers): a coordinate is a JSON number, never true or "0.1"; NumPy's floats still pass.
FiniteFloat = JsonFiniteFloat
Point2 = tuple[FiniteFloat, FiniteFloat]

#: The grid sizes a request may ask for: the thesis' "at least 50 x 50 cells" (5.7.4), as the core enforces, up to
#: a size that still finishes within a reasonable request timeout.
MIN_GRID = 50
MAX_GRID = 400


class CircleObstacle(BaseModel):
    """A disc in plane coordinates."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["circle"] = "circle"
    x: FiniteFloat
    y: FiniteFloat
    r: FiniteFloat = Field(gt=0.0, description="radius, plane units")


class PolygonObstacle(BaseModel):
    """A simple polygon in plane coordinates (vertices in order, closed implicitly)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["polygon"] = "polygon"
    vertices: list[Point2] = Field(min_length=3)


Obstacle = Annotated[CircleObstacle | PolygonObstacle, Field(discriminator="kind")]


class ObstacleMaskSpec(BaseModel):
    """Obstacle cells on a regular grid (such as the virtual obstacles, thesis 5.7.5).

    ``cells[i][j]`` is true where the cell whose lower-left corner is
    ``origin + (i, j) * cell_size`` is an obstacle; shape ``(nx, ny)``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    origin: Point2
    cell_size: FiniteFloat = Field(gt=0.0, description="edge length of one cell, plane units")
    cells: list[list[bool]] = Field(min_length=1)

    @field_validator("cells")
    @classmethod
    def _rectangular(cls, cells: list[list[bool]]) -> list[list[bool]]:
        ny = len(cells[0])
        if ny == 0:
            raise ValueError("cells must have at least one column")
        for i, row in enumerate(cells):
            if len(row) != ny:
                raise ValueError(f"cells must be rectangular: row 0 has {ny} cells, row {i} has {len(row)}")
        return cells


class GeneralizeRequest(BaseModel):
    """A demonstrated 2-D primitive and the situation to generate it in."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    t: list[FiniteFloat] = Field(min_length=3, description="time stamps of the demonstration, s, increasing")
    xy: list[Point2] = Field(min_length=3, description="demonstrated points in the plane, one per time stamp")
    start: Point2 = Field(description="where the generated path starts")
    obstacles: list[Obstacle] = Field(default_factory=list)
    mask: ObstacleMaskSpec | None = Field(default=None, description="obstacle cells, e.g. the virtual obstacles")
    grid: JsonInt64 = Field(
        default=50, ge=MIN_GRID, le=MAX_GRID, description="cells along the longer side of the domain"
    )
    rate: FiniteFloat | None = Field(default=None, gt=0.0, description="output samples per second; None: the core's")
    settings: dict[str, bool | JsonInt64 | FiniteFloat | str] = Field(
        default_factory=dict, description="overrides of the core's FluidSettings, by field name"
    )

    @field_validator("xy")
    @classmethod
    def _one_point_per_stamp(cls, xy: list[tuple[float, float]], info: ValidationInfo) -> list[tuple[float, float]]:
        t = info.data.get("t")
        if t is not None and len(t) != len(xy):
            raise ValueError(f"xy must have one point per time stamp: {len(t)} stamps, {len(xy)} points")
        return xy


class ErrorBody(BaseModel):
    """:meth:`shared.errors.AramisError.to_dict` on the wire."""

    model_config = ConfigDict(extra="forbid")

    error: str = Field(min_length=1, description="the error class's code, e.g. 'invalid_input'")
    message: str
    field: str | None = None
    details: dict[str, Any] = Field(default_factory=dict)


class FluidAccepted(BaseModel):
    """A worker took the request; everything after this comes from that worker."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["accepted"] = "accepted"
    worker: str = Field(min_length=1)


class FluidProgress(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: Literal["progress"] = "progress"
    worker: str = Field(min_length=1)
    fraction: FiniteFloat = Field(ge=0.0, le=1.0, description="share of the simulated time done")


class FluidResult(BaseModel):
    """The generated path (the core's ``GeneralizedPath``) and who computed it in how long."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["result"] = "result"
    worker: str = Field(min_length=1)
    t: list[FiniteFloat]
    xy: list[Point2]
    warnings: list[str] = Field(default_factory=list)
    elapsed: FiniteFloat = Field(ge=0.0, description="s the worker's process spent on the request")

    def to_json(self) -> dict[str, Any]:
        """``{"t": [...], "xy": [[x, y], ...], "warnings": [...]}``, as the core's ``GeneralizedPath.to_json``."""
        return {"t": list(self.t), "xy": [[x, y] for x, y in self.xy], "warnings": list(self.warnings)}


class FluidError(BaseModel):
    """Why a request produced no path; ``worker`` is empty when the request never reached a solver."""

    model_config = ConfigDict(extra="forbid")

    kind: Literal["error"] = "error"
    worker: str = ""
    error: ErrorBody


FluidReply = Annotated[FluidAccepted | FluidProgress | FluidResult | FluidError, Field(discriminator="kind")]
FLUID_REPLY: TypeAdapter[FluidAccepted | FluidProgress | FluidResult | FluidError] = TypeAdapter(FluidReply)


def field_path(loc: tuple[int | str, ...]) -> str:
    """A pydantic error location as a JSON path: ``("xy", 3, 1)`` -> ``"xy.3.1"``.

    The tag pydantic puts into the location of a discriminated union
    (``obstacles.0.circle.r``) is left out: it is not part of the document.
    """
    parts = list(loc)
    if len(parts) >= 3 and parts[0] == "obstacles" and parts[2] in ("circle", "polygon"):
        del parts[2]
    return ".".join(str(part) for part in parts) if parts else "request"


def error_from_validation(exc: ValidationError, *, what: str = "request") -> ErrorBody:
    """The first error of ``exc`` as an ``invalid_input`` body naming its field; all of them in ``details``."""
    errors = exc.errors(include_url=False, include_input=False)
    first = errors[0]
    field = field_path(tuple(first["loc"]))
    where = f"{field}: " if first["loc"] else ""
    message = f"Invalid {what}: {where}{first['msg']}"
    if len(errors) > 1:
        message += f" (and {len(errors) - 1} more)"
    problems = [{"field": field_path(tuple(e["loc"])), "message": e["msg"]} for e in errors]
    return ErrorBody(error="invalid_input", message=message, field=field, details={"errors": problems})


def request_from_json(data: bytes | str) -> GeneralizeRequest | ErrorBody:
    """Parse a request; the reason it is not one as an :class:`ErrorBody` instead of an exception."""
    try:
        return GeneralizeRequest.model_validate_json(data)
    except ValidationError as exc:
        return error_from_validation(exc)


__all__ = [
    "FLUID_REPLY",
    "MAX_GRID",
    "MIN_GRID",
    "CircleObstacle",
    "ErrorBody",
    "FluidAccepted",
    "FluidError",
    "FluidProgress",
    "FluidReply",
    "FluidResult",
    "GeneralizeRequest",
    "Obstacle",
    "ObstacleMaskSpec",
    "Point2",
    "PolygonObstacle",
    "error_from_validation",
    "field_path",
    "request_from_json",
]
