"""``python -m services.healthcheck NAME``: exit 0 when service NAME of this host serves, 1 otherwise.

The container health check of docker-compose.yml (:mod:`services.topology`):
a service with an HTTP API must answer its ready URL on this host with 200;
a bus-only service (the fluid worker) must have published a heartbeat from
this host (its container's host name) within the last few heartbeat
intervals, so that a replica elsewhere cannot vouch for a stuck one.
"""

from __future__ import annotations

import asyncio
import os
import socket
import sys
import urllib.request
from collections.abc import Sequence

from services.topology import ServiceSpec, service
from shared import topics
from shared.bus import open_bus
from shared.config import ServiceSettings
from shared.health import HEARTBEAT_INTERVAL, STALE_AFTER
from shared.schemas.health import ServiceHealth

TIMEOUT = 2.5


def http_ok(spec: ServiceSpec, environ: dict[str, str]) -> bool:
    """Whether ``spec``'s ready URL answers 200 on this host, at the port its environment gives."""
    port = environ.get(spec.port_var) or str(spec.port)
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}{spec.ready}", timeout=TIMEOUT) as response:
            return bool(response.status == 200)
    except OSError:
        return False


async def heartbeat_seen(name: str, *, host: str, wait: float = STALE_AFTER * HEARTBEAT_INTERVAL) -> bool:
    """Whether a heartbeat of ``name`` from ``host`` arrives within ``wait`` seconds."""
    seen = asyncio.Event()

    async def on_beat(beat: ServiceHealth) -> None:
        if beat.service == name and beat.host == host:
            seen.set()

    settings = ServiceSettings()
    if settings.nats_url is None:  # open_bus would start a bus of its own, where no service publishes
        print("no ARAMIS_NATS_URL: no bus to look for heartbeats on", file=sys.stderr)
        return False
    async with open_bus(settings, name=f"healthcheck-{name}") as bus:
        await bus.subscribe_model(topics.health(name), ServiceHealth, on_beat)
        try:
            async with asyncio.timeout(wait):
                await seen.wait()
        except TimeoutError:
            return False
    return True


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: python -m services.healthcheck SERVICE", file=sys.stderr)
        return 2
    try:
        spec = service(args[0])
    except KeyError as exc:
        print(exc.args[0], file=sys.stderr)
        return 2
    if spec.port is not None and spec.ready is not None:
        ok = http_ok(spec, dict(os.environ))
    else:
        ok = asyncio.run(heartbeat_seen(spec.name, host=socket.gethostname()))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
