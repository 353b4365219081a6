"""Skill-learning app factory and lifespan (see the package docstring)."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import uvicorn
from fastapi import FastAPI

from services.http import install_http
from services.skill_learning import (
    api,
    demonstrations_api,
    handlers,
    skill_switch,
    skills_api,
    task_repository,
    tasks_api,
)
from services.skill_learning.recorder import Recorder
from services.skill_learning.settings import SkillLearningSettings
from services.skill_learning.skills import PlannerClient, SkillService
from shared.bus import open_bus
from shared.cell import load_cell
from shared.db import create_engine, session_factory
from shared.health import publish_heartbeats
from shared.store.migrate import aupgrade

SERVICE = "skill_learning"
log = logging.getLogger(__name__)


def create_app(settings: SkillLearningSettings | None = None) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings or SkillLearningSettings()
        cfg.ensure_dirs()
        app.state.settings = cfg
        await aupgrade(cfg.resolved_database_url)
        engine = create_engine(cfg)
        sessions = session_factory(engine)
        app.state.sessions = sessions
        try:
            # the built-in tasks (the knot of thesis 5.6), stored once and read-only: a user edits a copy
            async with sessions() as session, session.begin():
                await task_repository.seed_builtin_tasks(session)
            async with open_bus(cfg, name=SERVICE) as bus:
                app.state.bus = bus
                recorder = Recorder(
                    bus,
                    sessions,
                    stream=cfg.skill_learning_stream,
                    consumer=cfg.skill_learning_consumer,
                    cell=cfg.cell,
                    fetch_batch=cfg.skill_learning_fetch_batch,
                    commit_interval=cfg.skill_learning_commit_interval,
                    commit_max=cfg.skill_learning_commit_max,
                    ack_wait=cfg.skill_learning_ack_wait,
                    max_age=cfg.skill_learning_stream_max_age,
                    max_bytes=cfg.skill_learning_stream_max_bytes,
                )
                await recorder.setup()
                app.state.recorder = recorder
                planner = PlannerClient(cfg.skill_learning_planner_url) if cfg.skill_learning_planner_url else None
                if planner is not None:
                    app.state.skills = SkillService(
                        bus, planner, load_cell(cfg.cell), fluid_timeout=cfg.skill_learning_fluid_timeout
                    )
                    app.state.skill_switch = skill_switch.SkillSwitch(app.state.skills, sessions)
                    await app.state.skill_switch.subscribe(bus)
                await handlers.subscribe(bus, recorder)
                # The service counts as started only once the server routes its requests
                # (nats-py's flush may return before the subscriptions reach it; see shared.bus).
                await bus.barrier()
                run = asyncio.create_task(recorder.run(), name="recorder")

                def status() -> str:
                    # A recorder that stopped must not look healthy while the service still answers.
                    if not run.done():
                        return "ok"
                    if run.cancelled():
                        return "recorder cancelled"
                    exc = run.exception()
                    return f"recorder stopped: {exc!r}" if exc is not None else "recorder stopped"

                tasks = [run, asyncio.create_task(publish_heartbeats(bus, SERVICE, status=status), name="heartbeats")]
                try:
                    yield
                finally:
                    for task in tasks:
                        task.cancel()
                    for task in tasks:
                        try:
                            await task
                        except asyncio.CancelledError:
                            pass
                        except Exception:
                            # Already reported through the heartbeat status; shut down anyway.
                            log.exception("%s ended with an error", task.get_name())
                    await recorder.close()
                    if planner is not None:
                        await app.state.skill_switch.close()
                        await planner.close()
        finally:
            await engine.dispose()

    app = FastAPI(title="ARAMIS skill learning", version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None)
    install_http(app, service=SERVICE)
    app.include_router(api.router)
    app.include_router(tasks_api.router)
    app.include_router(demonstrations_api.router)
    app.include_router(skill_switch.router)  # before skills_api: /api/skills/armed is not a skill's id
    app.include_router(skills_api.router)
    return app


def main() -> None:
    settings = SkillLearningSettings()
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    uvicorn.run(
        create_app(settings),
        host=settings.skill_learning_host,
        port=settings.skill_learning_port,
        log_level=settings.log_level.lower(),
    )
