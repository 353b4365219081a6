"""The planner's HTTP clients of the robot gateway and the skill-learning store (their REST APIs, one origin each).

Errors come back as :mod:`services.http_client` describes: a refusal of the gateway reaches the planner's client
with the gateway's words.
"""

from __future__ import annotations

from typing import Any

from services.http_client import ServiceClient


class GatewayClient(ServiceClient):
    """The robot gateway: arm states, moves, trajectories."""

    def __init__(self, base_url: str, *, timeout: float = 15.0) -> None:
        super().__init__("robot gateway", base_url, timeout=timeout)

    async def arms(self) -> list[dict[str, Any]]:
        data = await self.request("GET", "/arms")
        return list(data["data"] if isinstance(data, dict) else data)

    async def arm(self, arm: str) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("GET", f"/arms/{arm}")
        return result

    async def move_jp(self, arm: str, q: list[float]) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("POST", f"/arms/{arm}/move_jp", {"position": q})
        return result

    async def move_cp(self, arm: str, pose: dict[str, Any], jaw: float | None) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("POST", f"/arms/{arm}/move_cp", {"pose": pose, "jaw": jaw})
        return result

    async def start_trajectory(self, body: dict[str, Any]) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("POST", "/trajectories", body)
        return result

    async def trajectory(self, gateway_id: str) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("GET", f"/trajectories/{gateway_id}")
        return result

    async def record(self, gateway_id: str) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("GET", f"/trajectories/{gateway_id}/record")
        return result

    async def command(self, gateway_id: str, command: str) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("POST", f"/trajectories/{gateway_id}/{command}")
        return result


class StoreClient(ServiceClient):
    """The skill-learning service's data sets (the recorded trajectories a replay reads)."""

    def __init__(self, base_url: str, *, timeout: float = 30.0) -> None:
        super().__init__("skill learning service", base_url, timeout=timeout)

    async def dataset(self, dataset_id: int) -> dict[str, Any]:
        result: dict[str, Any] = await self.request("GET", f"/datasets/{dataset_id}")
        return result

    async def samples(
        self, dataset_id: int, stream: str, t0: float, t1: float
    ) -> tuple[list[float], list[list[float]], list[str]]:
        """Every sample of ``stream`` with ``t0 <= t <= t1`` (epoch s), page by page."""
        t: list[float] = []
        values: list[list[float]] = []
        columns: list[str] = []
        start: float | None = t0
        while start is not None:
            page = await self.request("GET", f"/datasets/{dataset_id}/samples/{stream}", t0=start, t1=t1, limit=100_000)
            columns = page["columns"]
            t += page["t"]
            values += page["values"]
            start = page["next_t0"]
        return t, values, columns
