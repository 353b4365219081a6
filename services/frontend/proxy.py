"""Reverse proxy: the browser reaches every service's REST API through one origin.

``/api/<service>/<path>`` is forwarded to ``<upstream>/api/<path>`` of the
service named in ``frontend_upstreams`` (ARCHITECTURE.md: "the browser
reaches all APIs from one origin"); the frontend's own routes (``/api/health``,
``/api/cell``, ``/api/cells``) come first. A service that does not answer is a
503 naming it, never a hang: the timeout is bounded.
"""

from __future__ import annotations

import httpx
from fastapi import APIRouter, Request, Response

from shared.errors import CommsTimeout, NotFound

router = APIRouter()

#: Hop-by-hop headers (RFC 9110 section 7.6.1) and those the client library recomputes.
_DROP = {"connection", "keep-alive", "transfer-encoding", "te", "trailer", "upgrade", "host", "content-length"}
TIMEOUT = httpx.Timeout(30.0, connect=2.0)


@router.api_route("/api/{service}/{path:path}", methods=["GET", "POST", "PUT", "PATCH", "DELETE"])
async def forward(service: str, path: str, request: Request) -> Response:
    upstreams: dict[str, str] = request.app.state.settings.frontend_upstreams
    base = upstreams.get(service)
    if base is None:
        raise NotFound(f"no service {service!r} behind /api (known: {', '.join(sorted(upstreams))})", field="service")
    client: httpx.AsyncClient = request.app.state.http
    headers = {k: v for k, v in request.headers.items() if k.lower() not in _DROP}
    try:
        upstream = await client.request(
            request.method,
            f"{base.rstrip('/')}/api/{path}",
            params=httpx.QueryParams(request.url.query),
            content=await request.body(),
            headers=headers,
            timeout=TIMEOUT,
        )
    except httpx.HTTPError as exc:
        raise CommsTimeout(f"service {service!r} at {base} did not answer: {exc}", field="service") from exc
    out_headers = {k: v for k, v in upstream.headers.items() if k.lower() not in _DROP | {"content-encoding"}}
    return Response(content=upstream.content, status_code=upstream.status_code, headers=out_headers)
