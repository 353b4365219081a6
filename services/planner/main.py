"""Planner app factory and lifespan (see the package docstring)."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import uvicorn
from fastapi import FastAPI

from services.http import install_http
from services.planner import api
from services.planner.clients import GatewayClient, StoreClient
from services.planner.core.plan import CellPlanner
from services.planner.executor import Executor
from services.planner.settings import PlannerSettings
from shared.bus import open_bus
from shared.cell import load_cell
from shared.db import create_engine, session_factory
from shared.health import publish_heartbeats
from shared.store.migrate import await_head

SERVICE = "planner"
log = logging.getLogger(__name__)


def create_app(settings: PlannerSettings | None = None) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings or PlannerSettings()
        cfg.ensure_dirs()
        app.state.settings = cfg
        # the skill-learning service (or compose's migrate job) owns the migrations: wait for them
        await await_head(cfg.resolved_database_url, cfg.planner_schema_wait)
        planner = await asyncio.to_thread(CellPlanner, load_cell(cfg.cell), cfg.planner_period)
        app.state.planner = planner
        engine = create_engine(cfg)
        sessions = session_factory(engine)
        app.state.sessions = sessions
        gateway = GatewayClient(cfg.planner_gateway_url)
        store = StoreClient(cfg.planner_skill_learning_url) if cfg.planner_skill_learning_url else None
        try:
            async with open_bus(cfg, name=SERVICE) as bus:
                executor = Executor(planner, gateway, store, sessions, bus=bus, poll_interval=cfg.planner_poll_interval)
                app.state.executor = executor
                beats = asyncio.create_task(publish_heartbeats(bus, SERVICE), name="heartbeats")
                try:
                    yield
                finally:
                    beats.cancel()
                    await executor.close()
                    try:
                        await beats
                    except asyncio.CancelledError:
                        pass
        finally:
            await gateway.close()
            if store is not None:
                await store.close()
            await engine.dispose()

    app = FastAPI(title="ARAMIS planner", version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None)
    install_http(app, service=SERVICE)
    app.include_router(api.router)
    return app


def main() -> None:
    settings = PlannerSettings()
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    uvicorn.run(
        create_app(settings),
        host=settings.planner_host,
        port=settings.planner_port,
        log_level=settings.log_level.lower(),
    )
