"""HTTP plumbing every service's FastAPI app shares: the error-tree mapping."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse

from shared.errors import AramisError


def install_error_handlers(app: FastAPI) -> None:
    """Map :mod:`shared.errors` to HTTP: the class's status code and a JSON body naming the field."""

    @app.exception_handler(AramisError)
    async def _aramis_error(_request: Request, exc: AramisError) -> JSONResponse:
        return JSONResponse(status_code=exc.status_code, content=exc.to_dict())
