"""A JSON-over-HTTP client of another service's REST API (one origin), shared by the services that call each other.

An error body of the called service (``{"error", "message", "field", "details"}``, :mod:`services.http`) comes back
as the same class of :mod:`shared.errors` by its status, so a refusal reaches the caller's client with the called
service's words; a service that cannot be reached is an :class:`~shared.errors.UpstreamError` naming it. Nothing
is retried: a repeated POST could move an arm twice.
"""

from __future__ import annotations

from typing import Any

import httpx

from shared.errors import (
    AramisError,
    HardwareError,
    InvalidInput,
    NotFound,
    StateConflict,
    UpstreamError,
    UpstreamTimeout,
)

__all__ = ["ServiceClient"]

_BY_STATUS: dict[int, type[AramisError]] = {404: NotFound, 409: StateConflict, 422: InvalidInput, 503: HardwareError}


class ServiceClient:
    """JSON over HTTP to one service's ``/api``."""

    def __init__(self, name: str, base_url: str, *, timeout: float = 15.0) -> None:
        self.name = name
        self.base_url = base_url.rstrip("/")
        self._http = httpx.AsyncClient(base_url=self.base_url, timeout=timeout)

    async def close(self) -> None:
        await self._http.aclose()

    async def request(self, method: str, path: str, body: Any | None = None, **params: Any) -> Any:
        try:
            response = await self._http.request(
                method, f"/api{path}", json=body, params={k: v for k, v in params.items() if v is not None}
            )
        except httpx.TimeoutException as exc:
            raise UpstreamTimeout(
                f"the {self.name} at {self.base_url} did not answer in time", field=self.name
            ) from exc
        except httpx.HTTPError as exc:
            raise UpstreamError(
                f"the {self.name} at {self.base_url} cannot be reached: {exc}", field=self.name
            ) from exc
        if response.status_code < 400:
            return response.json() if response.content else None
        try:
            err = response.json()
        except ValueError:
            err = {"message": response.text[:500]}
        message = str(err.get("message") or err.get("detail") or response.reason_phrase)
        cls = _BY_STATUS.get(response.status_code, UpstreamError)
        raise cls(f"{self.name}: {message}", field=err.get("field"), **(err.get("details") or {}))
