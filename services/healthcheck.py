"""``python -m services.healthcheck NAME``: exit 0 when service NAME of this host serves, 1 otherwise.

The container health check of docker-compose.yml (:mod:`services.topology`),
and the probe the launcher waits on (:func:`http_answers`): a service with an
HTTP API must answer its ready URL, at the address and port its environment
gives, with 200; a bus-only service (the fluid worker) must publish a
heartbeat from this host (its container's host name) within the interval
after which the health board counts it dead, so that a replica elsewhere
cannot vouch for a stuck one. The bus is imported only for that case: the
check runs every few seconds in every container.
"""

from __future__ import annotations

import asyncio
import os
import socket
import sys
import urllib.request
from collections.abc import Mapping, Sequence

from services.topology import ServiceSpec, local_placement, service

#: Seconds an HTTP probe waits for its answer.
TIMEOUT = 2.5


def http_answers(url: str, timeout: float = TIMEOUT) -> bool:
    """Whether ``url`` answers 200."""
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:
            return bool(response.status == 200)
    except (OSError, ValueError):
        return False


def http_ok(spec: ServiceSpec, environ: Mapping[str, str]) -> bool:
    """Whether ``spec``'s ready URL answers 200 where its environment places it."""
    url = local_placement(environ, (spec,)).url(spec)
    return url is not None and spec.ready is not None and http_answers(url + spec.ready)


async def heartbeat_seen(name: str, *, host: str, wait: float | None = None) -> bool:
    """Whether a heartbeat of ``name`` from ``host`` arrives within ``wait`` seconds (default: until the
    health board would count the service dead)."""
    from shared import topics
    from shared.bus import open_bus
    from shared.config import ServiceSettings
    from shared.health import HEARTBEAT_INTERVAL, STALE_AFTER
    from shared.schemas.health import ServiceHealth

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
            async with asyncio.timeout(STALE_AFTER * HEARTBEAT_INTERVAL if wait is None else wait):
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
        ok = http_ok(spec, os.environ)
    else:
        ok = asyncio.run(heartbeat_seen(spec.name, host=socket.gethostname()))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
