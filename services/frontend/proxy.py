"""Reverse proxy: the browser reaches every service's REST API and its docs through one origin.

``/api/<service>/<path>`` is forwarded to ``<upstream>/api/<path>`` of the
service named in ``frontend_upstreams`` (docs/architecture.md, "Data flow":
the browser reaches every API through one origin); the frontend's own routes (``/api/health``,
``/api/cell``, ``/api/cells``) come first. ``/api/<service>/openapi.json`` is
the service's OpenAPI document as seen through this door (its ``/api`` paths,
``servers`` pointing here), and ``/api/<service>/docs`` and ``/redoc`` show it
with the frontend's own copy of the assets.

What the door refuses or reports, instead of passing it on or failing with a 500:

* a path that would not stay below the service's ``/api`` once it is
  forwarded (a ``.`` or ``..`` segment, a backslash, a control character):
  400 naming the path;
* a body over its route's limit: 413 (:class:`services.http.BodyLimit`, with
  the per-route limits of every service, since the body is buffered here);
* a service that cannot be reached or breaks off the exchange: 502, and one
  that does not answer in time (bounded, never a hang): 504, both naming it.

Nothing is retried: a POST to the robot gateway can move a robot, and one
that failed on the way may have arrived.
"""

from __future__ import annotations

import json
from typing import Any
from urllib.parse import quote

import httpx
from fastapi import APIRouter, Request, Response
from fastapi.responses import HTMLResponse, JSONResponse

from services.http import redoc_page, swagger_page
from shared.errors import InvalidPath, NotFound, UpstreamError, UpstreamTimeout

router = APIRouter(include_in_schema=False)

#: Hop-by-hop headers (RFC 9110 section 7.6.1) and those the client library recomputes.
_DROP = {
    "connection",
    "keep-alive",
    "proxy-connection",
    "transfer-encoding",
    "te",
    "trailer",
    "upgrade",
    "host",
    "content-length",
}
#: The frontend answered a client's ``Expect: 100-continue`` itself (it reads the whole body first).
_DROP_REQUEST = _DROP | {"expect"}
TIMEOUT = httpx.Timeout(30.0, connect=2.0)
#: The pool's connections to the services. An idle one is dropped after 2 s, well before uvicorn's keep-alive
#: timeout (5 s) closes it at the other end: a request sent as the service closes the connection is lost.
LIMITS = httpx.Limits(max_connections=100, max_keepalive_connections=20, keepalive_expiry=2.0)
#: Methods forwarded to a service (and so the operations its document keeps).
METHODS = ["GET", "POST", "PUT", "PATCH", "DELETE"]
#: Below ``/api/<service>/`` the frontend answers these itself, so the service's own routes there are unreachable.
_OWN = {"/openapi.json", "/docs", "/redoc"}
#: What ``quote`` leaves as it is in a forwarded path: RFC 3986's pchar and the separator. ``%`` is quoted, so
#: the service decodes the path once to what the frontend checked (``%252e`` arrives as ``%2e``, not ``.``).
_PATH_SAFE = "/:@!$&'()*+,;="


def _upstream(request: Request, service: str) -> str:
    upstreams: dict[str, str] = request.app.state.settings.frontend_upstreams
    base = upstreams.get(service)
    if base is None:
        raise NotFound(f"no service {service!r} behind /api (known: {', '.join(sorted(upstreams))})", field="service")
    return base.rstrip("/")


def _check_path(service: str, path: str) -> None:
    """:class:`InvalidPath` unless ``path`` (decoded) stays below the service's ``/api`` once forwarded."""
    reason = None
    if any(segment in {".", ".."} for segment in path.split("/")):
        reason = "a '.' or '..' segment"
    elif "\\" in path:
        reason = "a backslash"
    elif any(ord(c) < 0x20 or 0x7F <= ord(c) < 0xA0 for c in path):
        reason = "a control character"
    if reason is not None:
        raise InvalidPath(
            f"refused to forward the path {path!r} to service {service!r}: it holds {reason}", field="path", path=path
        )


def _transport_error(service: str, base: str, exc: httpx.HTTPError) -> UpstreamError:
    kind = type(exc).__name__
    if isinstance(exc, httpx.TimeoutException):
        return UpstreamTimeout(f"service {service!r} at {base} did not answer in time ({kind})", field="service")
    if isinstance(exc, httpx.ConnectError):
        return UpstreamError(f"service {service!r} at {base} is not reachable ({kind}: {exc})", field="service")
    return UpstreamError(f"service {service!r} at {base} broke off the exchange ({kind}: {exc})", field="service")


async def _exchange(client: httpx.AsyncClient, upstream_request: httpx.Request) -> tuple[httpx.Response, bytes]:
    """The response and its body (as sent: not decoded); a connection that carried a 5xx is not used again.

    A service that fails with a 500 may close the connection just after it
    (uvicorn does, once it has logged the traceback), and a connection httpx
    took back into its pool meanwhile fails the next request sent on it;
    that request may be a POST, which must not be retried. So the body is
    read from the stream itself (``aiter_raw`` would give the connection
    back as the body ends) and, after a 5xx, the connection's socket is
    closed first: the pool then finds it closed as it takes it back and drops it.
    """
    response = await client.send(upstream_request, stream=True)
    try:
        stream = response.stream
        assert isinstance(stream, httpx.AsyncByteStream)
        body = b"".join([chunk async for chunk in stream])
        if response.status_code >= 500:
            network_stream = response.extensions.get("network_stream")
            if network_stream is not None:
                await network_stream.aclose()
    finally:
        await response.aclose()
    return response, body


async def _send(
    request: Request, service: str, base: str, upstream_request: httpx.Request
) -> tuple[httpx.Response, bytes]:
    try:
        return await _exchange(request.app.state.http, upstream_request)
    except httpx.HTTPError as exc:
        raise _transport_error(service, base, exc) from exc


def front_door_openapi(document: dict[str, Any], service: str) -> dict[str, Any]:
    """``document`` (a service's OpenAPI) as reached through the frontend at ``/api/<service>``.

    The paths lose their ``/api`` prefix and ``servers`` points at the
    frontend's prefix for the service, so that Swagger UI's requests go
    through the proxy; paths the frontend does not forward (outside ``/api``,
    or shadowed by its own docs routes) and methods it does not forward are left out.
    """
    forwarded = {m.lower() for m in METHODS}
    methods = forwarded | {"head", "options", "trace"}
    paths: dict[str, Any] = {}
    for path, item in (document.get("paths") or {}).items():
        if not isinstance(item, dict) or not path.startswith("/api/") or path.removeprefix("/api") in _OWN:
            continue
        kept = {k: v for k, v in item.items() if k in forwarded or k not in methods}
        if any(k in forwarded for k in kept):
            paths[path.removeprefix("/api")] = kept
    return {**document, "paths": paths, "servers": [{"url": f"/api/{service}"}]}


@router.get("/api/{service}/openapi.json")
async def openapi(service: str, request: Request) -> JSONResponse:
    base = _upstream(request, service)
    client: httpx.AsyncClient = request.app.state.http
    response, body = await _send(
        request, service, base, client.build_request("GET", f"{base}/openapi.json", timeout=TIMEOUT)
    )
    try:
        if response.status_code != 200:
            raise ValueError(f"status {response.status_code}")
        document = json.loads(body)
        if not isinstance(document, dict):
            raise ValueError("not a JSON object")
    except ValueError as exc:
        raise UpstreamError(f"service {service!r} at {base} has no OpenAPI document ({exc})", field="service") from exc
    return JSONResponse(front_door_openapi(document, service))


@router.get("/api/{service}/docs")
async def docs(service: str, request: Request) -> HTMLResponse:
    _upstream(request, service)
    return swagger_page(openapi_url=f"/api/{service}/openapi.json", title=f"ARAMIS {service}")


@router.get("/api/{service}/redoc")
async def redoc(service: str, request: Request) -> HTMLResponse:
    _upstream(request, service)
    return redoc_page(openapi_url=f"/api/{service}/openapi.json", title=f"ARAMIS {service}")


@router.api_route("/api/{service}/{path:path}", methods=METHODS)
async def forward(service: str, path: str, request: Request) -> Response:
    base = _upstream(request, service)
    _check_path(service, path)
    client: httpx.AsyncClient = request.app.state.http
    listed = {t.strip().lower() for t in request.headers.get("connection", "").split(",")}
    # Pairs, not a dict: a header the client sent twice goes on twice.
    headers = [(k, v) for k, v in request.headers.items() if k.lower() not in _DROP_REQUEST | listed]
    try:
        # The query as the client encoded it; the path encoded once more (see _PATH_SAFE).
        url = httpx.URL(f"{base}/api/{quote(path, safe=_PATH_SAFE)}")
        if query := request.scope["query_string"]:
            url = url.copy_with(query=query)  # an empty one would still add the '?'
        upstream_request = client.build_request(
            request.method, url, content=await request.body(), headers=headers, timeout=TIMEOUT
        )
    except httpx.InvalidURL as exc:
        raise InvalidPath(
            f"refused to forward {request.url.path!r} to service {service!r}: {exc}", field="path"
        ) from exc
    response, body = await _send(request, service, base, upstream_request)
    out = Response(content=body, status_code=response.status_code)  # it sets the content-length
    listed = {t.strip().lower() for t in response.headers.get("connection", "").split(",")}
    # Raw, so that repeated headers (set-cookie) stay apart; the body is as sent, so content-encoding stays.
    out.raw_headers.extend(
        (k.lower(), v) for k, v in response.headers.raw if k.decode("latin-1").lower() not in _DROP | listed
    )
    return out
