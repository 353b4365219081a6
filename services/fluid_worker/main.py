"""Fluid-worker service: the bus connection, the worker and its heartbeats (see :mod:`services.fluid_worker.handlers`).

``python -m services.fluid_worker`` runs one worker of the queue group until
SIGTERM or SIGINT. The worker has no HTTP API: it is reached through NATS
only (:mod:`shared.fluid_client`), and any number of instances may
run side by side, on one machine or several.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
from collections.abc import AsyncIterator

from services.fluid_worker import handlers
from services.fluid_worker.settings import FluidWorkerSettings
from shared.bus import Bus, open_bus
from shared.health import publish_heartbeats

SERVICE = "fluid_worker"
log = logging.getLogger(__name__)


@contextlib.asynccontextmanager
async def running_worker(bus: Bus, settings: FluidWorkerSettings) -> AsyncIterator[handlers.FluidWorker]:
    """A started worker on ``bus`` with its heartbeats, stopped (``settings.fluid_worker_stop_grace``) on exit."""
    worker = handlers.FluidWorker(
        bus,
        processes=settings.fluid_worker_processes,
        backlog=settings.fluid_worker_backlog,
        blas_threads=settings.fluid_worker_blas_threads,
        progress_interval=settings.fluid_worker_progress_interval,
        subject=settings.fluid_worker_subject,
    )
    await worker.start()  # the pool is up and the slots are open
    beats: asyncio.Task[None] | None = None
    try:
        # The worker counts as started only once the server routes requests to it (see shared.bus.barrier).
        await bus.barrier()
        beats = asyncio.create_task(publish_heartbeats(bus, SERVICE, status=worker.status), name="heartbeats")
        log.info("fluid worker %s serves %s with %d slot(s)", worker.id, worker.subject, worker.slots)
        yield worker
    finally:
        if beats is not None:
            beats.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await beats
        await worker.close(grace=settings.fluid_worker_stop_grace)


async def serve(settings: FluidWorkerSettings | None = None, *, stop: asyncio.Event | None = None) -> None:
    """Connect (or start the embedded bus), serve until ``stop`` is set, then stop cleanly."""
    cfg = settings or FluidWorkerSettings()
    done = stop or asyncio.Event()
    async with open_bus(cfg, name=SERVICE) as bus, running_worker(bus, cfg):
        await done.wait()


def main() -> None:
    settings = FluidWorkerSettings()
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")

    async def run() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        await serve(settings, stop=stop)

    asyncio.run(run())
