"""Frontend app factory and lifespan (see the package docstring)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import httpx
import uvicorn
from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from services.frontend import api, proxy, ws, ws_proxy
from services.frontend.settings import FrontendSettings
from services.http import install_http
from shared import topics
from shared.bus import open_bus
from shared.cell import load_cell
from shared.health import HealthBoard, publish_heartbeats
from shared.schemas.health import ServiceHealth

SERVICE = "frontend"
log = logging.getLogger(__name__)
DESCRIPTION = (
    "The frontend's own routes. Each service behind it has its API under `/api/<service>/`, "
    "documented at `/api/<service>/docs` (e.g. [robot_gateway](/api/robot_gateway/docs), "
    "[skill_learning](/api/skill_learning/docs), [device_sim](/api/device_sim/docs))."
)


def create_app(settings: FrontendSettings | None = None) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings or FrontendSettings()
        cfg.ensure_dirs()
        app.state.settings = cfg
        app.state.cell = load_cell(cfg.cell)
        board = HealthBoard()
        app.state.health = board
        async with open_bus(cfg, name=SERVICE) as bus, httpx.AsyncClient(limits=proxy.LIMITS) as http:
            app.state.bus = bus
            app.state.http = http
            await bus.subscribe_model(topics.HEALTH_ALL, ServiceHealth, board.handle)
            beats = asyncio.create_task(publish_heartbeats(bus, SERVICE))
            try:
                yield
            finally:
                beats.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await beats

    app = FastAPI(
        title="ARAMIS",
        version="0.1.0",
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
        description=DESCRIPTION,
    )
    # The limits of the routes it forwards too: it buffers a proxied body (services.http.ROUTE_BODY_LIMITS).
    install_http(app, service=SERVICE)
    app.include_router(api.router)
    app.include_router(ws.router)
    app.include_router(ws_proxy.router)
    app.include_router(proxy.router)
    web_dir = (settings or FrontendSettings()).frontend_web_dir
    if web_dir.is_dir():
        app.mount("/", StaticFiles(directory=web_dir, html=True), name="web")
    return app


def main() -> None:
    settings = FrontendSettings()
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    uvicorn.run(
        create_app(settings),
        host=settings.frontend_host,
        port=settings.frontend_port,
        log_level=settings.log_level.lower(),
    )
