"""Service heartbeats: every service announces itself on ``topics.health(name)``.

The frontend reads them to show which services are alive.
A service counts as alive while its last heartbeat is younger than
``STALE_AFTER`` heartbeat intervals.
"""

from __future__ import annotations

import asyncio
import os
import socket
import time
from collections.abc import Callable

from shared import topics
from shared.bus import Bus
from shared.schemas.health import ServiceHealth

HEARTBEAT_INTERVAL = 1.0
STALE_AFTER = 3.0


async def publish_heartbeats(
    bus: Bus,
    service: str,
    *,
    interval: float = HEARTBEAT_INTERVAL,
    status: Callable[[], str] | None = None,
) -> None:
    """Publish a heartbeat every ``interval`` seconds until cancelled."""
    started = time.time()
    host = socket.gethostname()
    subject = topics.health(service)
    while True:
        beat = ServiceHealth(
            service=service,
            pid=os.getpid(),
            host=host,
            started=started,
            stamp=time.time(),
            status=status() if status is not None else "ok",
        )
        await bus.publish_model(subject, beat)
        await asyncio.sleep(interval)


class HealthBoard:
    """The latest heartbeat of every service seen on the bus."""

    def __init__(self, *, interval: float = HEARTBEAT_INTERVAL) -> None:
        self.interval = interval
        self._latest: dict[str, ServiceHealth] = {}
        self.changed = asyncio.Event()

    async def handle(self, beat: ServiceHealth) -> None:
        previous = self._latest.get(beat.service)
        self._latest[beat.service] = beat
        if previous is None or previous.status != beat.status or previous.pid != beat.pid:
            self.changed.set()

    def snapshot(self, now: float | None = None) -> list[dict[str, object]]:
        """One entry per service, sorted by name, with ``alive`` computed from the heartbeat age."""
        t = time.time() if now is None else now
        out: list[dict[str, object]] = []
        for name in sorted(self._latest):
            beat = self._latest[name]
            age = max(0.0, t - beat.stamp)
            out.append({**beat.model_dump(), "age": age, "alive": age < STALE_AFTER * self.interval})
        return out
