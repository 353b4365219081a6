"""HTTP plumbing every service's FastAPI app shares: the error-tree mapping."""

from __future__ import annotations

import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from shared.errors import AramisError


def finite_json(value: Any) -> Any:
    """``value`` with every non-finite float replaced by its name (``"nan"``, ``"inf"``, ``"-inf"``).

    JSON has no NaN or infinity, and Starlette's encoder refuses them: echoing a
    client's ``-inf`` back in a 422 must not turn it into a 500.
    """
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    return value


def install_error_handlers(app: FastAPI) -> None:
    """Map :mod:`shared.errors` to HTTP: the class's status code and a JSON body naming the field."""

    @app.exception_handler(AramisError)
    async def _aramis_error(_request: Request, exc: AramisError) -> JSONResponse:
        return JSONResponse(status_code=exc.status_code, content=finite_json(exc.to_dict()))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own body ({"detail": [...]} with each error's loc and input), made JSON-safe.
        return JSONResponse(status_code=422, content={"detail": finite_json(jsonable_encoder(exc.errors()))})
