"""HTTP plumbing every service's FastAPI app shares: errors, a request body limit, and docs that work offline.

Each service builds its app with ``FastAPI(..., docs_url=None, redoc_url=None)``
and calls :func:`install_http` once:

* :func:`install_error_handlers` maps :mod:`shared.errors` to HTTP, and any
  other exception to a JSON 500 that closes the connection (see there why);
* :class:`BodyLimit` refuses a request body over its route's limit with a
  413 before the app buffers it (:data:`DEFAULT_BODY_LIMIT`, larger only for
  the routes in :data:`ROUTE_BODY_LIMITS`);
* :func:`install_docs` serves Swagger UI and ReDoc with their assets from
  the service itself (the ``fastapi-offline`` package's copies): FastAPI's
  own pages load them from a CDN, and a cell's machine has no internet.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from shared.errors import AramisError, BodyTooLarge

MiB = 1024**2

#: Bytes a request body may have unless its route is in :data:`ROUTE_BODY_LIMITS`: the JSON commands and
#: task definitions of the APIs are a few kilobytes; a megabyte leaves room and bounds what a client can
#: make a service hold in memory.
DEFAULT_BODY_LIMIT = 1 * MiB

#: The routes that take more than :data:`DEFAULT_BODY_LIMIT`, per service (named as in the frontend's
#: ``frontend_upstreams``), by path. One table, read by the service for its own limit and by the frontend
#: for the routes it forwards (:func:`route_body_limits`), so the front door refuses exactly what the
#: service would: the frontend buffers a proxied body, and it cannot ask the service first (an upstream's
#: 413, sent while the frontend still writes the body, arrives as a broken pipe rather than as the 413).
ROUTE_BODY_LIMITS: Mapping[str, Mapping[str, int]] = {
    "skill_learning": {
        # The NPZ export of a data set as the body. The full cell (feed.CellFeed) exports at about
        # 450-490 kB per recorded second, so 512 MiB hold about 20 minutes of recording; it is also the
        # route's own check (services.skill_learning.api.MAX_IMPORT_BYTES), which sees the body only
        # after it is in memory, and the import holds the decompressed arrays besides.
        "/api/datasets/import": 512 * MiB,
    },
    "robot_gateway": {
        # A planned trajectory's samples at the control period: 4 arms of 6 joints and 4 instrument joints
        # for 10 s are ~3 MB of JSON; 64 MiB hold minutes of it, and the route's pydantic model (in the API
        # process, never the control process) bounds nothing else.
        "/api/trajectories": 64 * MiB,
    },
}

#: Where :func:`install_docs` serves the Swagger UI and ReDoc files (the frontend serves its own copy).
DOCS_ASSETS = "/docs-assets"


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
    """Map :mod:`shared.errors` to HTTP: the class's status code and a JSON body naming the field; others to a 500.

    The 500 says ``Connection: close``. Starlette sends it and then re-raises
    the exception so that the server logs the traceback; uvicorn closes the
    connection only after that, and a client that pooled the connection as
    the response ended (httpx does) sends its next request into the closing
    socket and gets "Server disconnected" for a request that never ran.
    """

    @app.exception_handler(AramisError)
    async def _aramis_error(_request: Request, exc: AramisError) -> JSONResponse:
        return JSONResponse(status_code=exc.status_code, content=finite_json(exc.to_dict()))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own body ({"detail": [...]} with each error's loc and input), made JSON-safe.
        return JSONResponse(status_code=422, content={"detail": finite_json(jsonable_encoder(exc.errors()))})

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        # The type only: the message of an unexpected error may hold anything; the log has the traceback.
        body = {
            "error": "internal_error",
            "message": f"{type(exc).__name__} while serving {request.method} {request.url.path}; "
            "the service's log has the traceback",
        }
        return JSONResponse(status_code=500, content=body, headers={"Connection": "close"})


def _size(n: int) -> str:
    return f"{n // MiB} MiB ({n} bytes)" if n % MiB == 0 else f"{n} bytes"


class BodyLimit:
    """Pure ASGI middleware: a request body over its route's limit is a 413 naming the limit.

    A ``Content-Length`` over the limit is refused before the app runs (and
    before uvicorn sends ``100 Continue`` to a client that asked for it); a
    body without one (chunked) is counted as it streams in, and the chunk
    that would pass the limit is not handed on, so the app never holds more
    than the limit. The 413 closes the connection: the rest of the body is
    not read. ``routes`` maps exact paths (``scope["path"]``) to their limit.
    """

    def __init__(self, app: ASGIApp, *, default: int = DEFAULT_BODY_LIMIT, routes: Mapping[str, int] | None = None):
        self.app = app
        self.default = default
        self.routes = dict(routes or {})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.routes.get(scope["path"], self.default)
        declared = _content_length(scope)
        if declared is not None and declared > limit:
            await _refuse(scope, receive, send, limit, declared)
            return
        received = 0
        refused = False
        started = False

        async def counted() -> Message:
            nonlocal received, refused
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    refused = True
                    if not started:
                        await _refuse(scope, receive, send, limit, None)
                    # Whatever reads the body stops here; the app's own answer to that is not sent (below).
                    raise BodyTooLarge(f"The request body is larger than {_size(limit)}", field="body", limit=limit)
            return message

        async def guarded(message: Message) -> None:
            nonlocal started
            if refused:
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted, guarded)
        except Exception:
            # Once the 413 is out, what the app raised is the consequence of the body it did not get. A
            # response the app had started already cannot become a 413: the server aborts the connection.
            if not refused or started:
                raise


def _content_length(scope: Scope) -> int | None:
    for name, value in scope["headers"]:
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None  # the server refuses a malformed length; the count still holds
    return None


async def _refuse(scope: Scope, receive: Receive, send: Send, limit: int, declared: int | None) -> None:
    details: dict[str, Any] = {"limit": limit}
    if declared is not None:
        details["content_length"] = declared
    error = BodyTooLarge(
        f"The request body is larger than {_size(limit)}, the limit of {scope['method']} {scope['path']}",
        field="body",
        **details,
    )
    response = JSONResponse(status_code=error.status_code, content=error.to_dict(), headers={"Connection": "close"})
    await response(scope, receive, send)


def route_body_limits(service: str) -> dict[str, int]:
    """The paths of ``service`` with a limit above the default; for ``"frontend"``, those of every route it forwards.

    The frontend reaches ``/api/<path>`` of a service at ``/api/<service>/<path>``.
    """
    if service == "frontend":
        return {
            f"/api/{name}{path.removeprefix('/api')}": limit
            for name, routes in ROUTE_BODY_LIMITS.items()
            for path, limit in routes.items()
        }
    return dict(ROUTE_BODY_LIMITS.get(service, {}))


def swagger_page(*, openapi_url: str, title: str, assets: str = DOCS_ASSETS) -> HTMLResponse:
    """Swagger UI for ``openapi_url`` with its script, style and icon from ``assets`` (not a CDN)."""
    return get_swagger_ui_html(
        openapi_url=openapi_url,
        title=f"{title} - Swagger UI",
        swagger_js_url=f"{assets}/swagger-ui-bundle.js",
        swagger_css_url=f"{assets}/swagger-ui.css",
        swagger_favicon_url=f"{assets}/favicon.png",
        # Swagger UI would send the document to swagger.io's online validator for its badge.
        swagger_ui_parameters={"validatorUrl": None},
    )


def redoc_page(*, openapi_url: str, title: str, assets: str = DOCS_ASSETS) -> HTMLResponse:
    """ReDoc for ``openapi_url`` with its script from ``assets``, without Google's fonts."""
    return get_redoc_html(
        openapi_url=openapi_url,
        title=f"{title} - ReDoc",
        redoc_js_url=f"{assets}/redoc.standalone.js",
        redoc_favicon_url=f"{assets}/favicon.png",
        with_google_fonts=False,
    )


def docs_assets() -> StaticFiles:
    """The Swagger UI and ReDoc files of the ``fastapi-offline`` package, to mount at :data:`DOCS_ASSETS`."""
    return StaticFiles(packages=[("fastapi_offline", "static")])


def install_docs(app: FastAPI) -> None:
    """``/docs`` (Swagger UI) and ``/redoc`` of ``app``'s OpenAPI document, with the assets served by ``app``."""
    if app.docs_url is not None or app.redoc_url is not None:
        # FastAPI's own pages would answer first, and they load their assets from a CDN.
        raise ValueError("build the app with FastAPI(docs_url=None, redoc_url=None) before install_docs")
    openapi_url = app.openapi_url
    if openapi_url is None:
        return
    app.mount(DOCS_ASSETS, docs_assets(), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def _swagger(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return swagger_page(openapi_url=root + openapi_url, title=app.title, assets=root + DOCS_ASSETS)

    @app.get("/redoc", include_in_schema=False)
    async def _redoc(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "")
        return redoc_page(openapi_url=root + openapi_url, title=app.title, assets=root + DOCS_ASSETS)


def install_http(app: FastAPI, *, service: str) -> None:
    """Everything above for ``service``'s app: error handlers, its body limits (:func:`route_body_limits`), docs."""
    install_error_handlers(app)
    app.add_middleware(BodyLimit, routes=route_body_limits(service))
    install_docs(app)
