"""Robot-gateway app factory and lifespan (see the package docstring)."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import uvicorn
from fastapi import FastAPI

from services.http import install_http
from services.robot_gateway import api
from services.robot_gateway.gateway import Gateway
from services.robot_gateway.settings import GatewaySettings
from shared.bus import open_bus
from shared.cell import CellConfig, load_cell
from shared.health import publish_heartbeats
from shared.realtime import enter_realtime
from shared.schemas.state import OperatingState

SERVICE = "robot_gateway"
log = logging.getLogger(__name__)


def create_app(settings: GatewaySettings | None = None, *, cell: CellConfig | None = None) -> FastAPI:
    """The app; ``cell`` overrides ``settings.cell`` (a simulated cell's configuration with its bound ports)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings or GatewaySettings()
        app.state.settings = cfg
        async with open_bus(cfg, name=SERVICE) as bus:
            gateway = Gateway(cell or load_cell(cfg.cell), cfg, bus)
            await gateway.start()
            app.state.gateway = gateway
            # Everything built so far lives as long as the process: a full pass of the garbage
            # collector over it stalled the loop ~60 ms (see services.device_sim.main), twenty
            # control cycles.
            gc.freeze()

            def status() -> str:
                faults = [name for name, rt in gateway.arms.items() if rt.state is OperatingState.FAULT]
                return f"fault: {', '.join(faults)}" if faults else "ok"

            beats = asyncio.create_task(publish_heartbeats(bus, SERVICE, status=status), name="heartbeats")
            try:
                yield
            finally:
                beats.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await beats
                # Before the bus closes: the arms stop under control whatever happens to NATS.
                await gateway.stop()

    app = FastAPI(title="ARAMIS robot gateway", version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None)
    install_http(app, service=SERVICE)
    app.include_router(api.router)
    app.include_router(api.ws_router)
    return app


def main() -> None:
    settings = GatewaySettings()
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    # The process's own thread runs the event loop and with it every control cycle; only the
    # service's entry point asks for it (an app served inside another process, a test, does not).
    enter_realtime(settings.realtime_priority, what="the robot gateway's control loop")
    uvicorn.run(
        create_app(settings),
        host=settings.robot_gateway_host,
        port=settings.robot_gateway_port,
        log_level=settings.log_level.lower(),
        # asyncio's loop, not uvloop (uvicorn's "auto" where it is installed): libuv's timers count whole
        # milliseconds from a clock read once per turn of the loop, so 3 ms ticks fire up to a millisecond
        # off, and on a loaded machine the arms missed far more cycles and faulted; see
        # docs/decisions/0003-asyncio-loop-for-the-gateway.md.
        loop="asyncio",
    )
