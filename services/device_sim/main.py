"""The simulated cell as a service: devices, control API and heartbeats (see :mod:`.host`)."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import uvicorn
from fastapi import FastAPI

from services.device_sim import api
from services.device_sim.host import SimulatedCell
from services.device_sim.settings import DeviceSimSettings
from services.http import install_http
from shared.bus import open_bus
from shared.cell import load_cell
from shared.health import publish_heartbeats
from shared.realtime import enter_realtime, yield_cpu

SERVICE = "device_sim"
log = logging.getLogger(__name__)


def create_app(settings: DeviceSimSettings | None = None) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings or DeviceSimSettings()
        cell = SimulatedCell(load_cell(cfg.cell), cfg, ephemeral=cfg.device_sim_ephemeral)
        await cell.start()
        app.state.cell = cell
        # Everything built so far lives as long as the process: keep it out of the garbage
        # collector's scans, whose full pass over it took ~60 ms here, longer than eight
        # controller cycles without an answer.
        gc.freeze()
        async with contextlib.AsyncExitStack() as stack:
            # On its own (``aramis sim`` without a bus) the cell runs without heartbeats.
            if cfg.nats_url is not None:
                bus = await stack.enter_async_context(open_bus(cfg, name=SERVICE))

                def status() -> str:
                    alarms = [n for n, d in cell.devices().items() if d.status().get("alarm")]
                    return f"alarm: {', '.join(alarms)}" if alarms else "ok"

                beats = asyncio.create_task(publish_heartbeats(bus, SERVICE, status=status), name="heartbeats")

                async def _stop_beats() -> None:
                    beats.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await beats

                stack.push_async_callback(_stop_beats)
            try:
                yield
            finally:
                await cell.stop()

    app = FastAPI(title="ARAMIS simulated cell", version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None)
    install_http(app, service=SERVICE)
    app.include_router(api.router)
    return app


def main() -> None:
    settings = DeviceSimSettings()
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    # The process's own thread runs the event loop and with it every control cycle; only the
    # service's entry point asks for it (an app served inside another process, a test, does not).
    enter_realtime(
        settings.realtime_priority,
        what="the simulated cell's controller loop",
        requested="realtime_priority" in settings.model_fields_set,
    )
    # Before the server starts its threads, which inherit the priority; the threads that exist already
    # (BLAS's) are lowered too (see DeviceSimSettings.device_sim_nice). The controllers judge the
    # gateway's cycles by the kernel's receive times, so a simulated controller that runs late does not
    # count a fresh MOVE as missed.
    yield_cpu(settings.device_sim_nice, what="the simulated cell")
    uvicorn.run(
        create_app(settings),
        host=settings.device_sim_host,
        port=settings.device_sim_port,
        log_level=settings.log_level.lower(),
    )
