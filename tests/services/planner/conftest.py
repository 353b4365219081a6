"""A planner app on a private NATS server and a migrated store; no gateway unless a test brings one."""

from __future__ import annotations

import socket
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI

from services.planner.main import create_app
from services.planner.settings import PlannerSettings
from shared.bus import EmbeddedNats
from shared.store.migrate import aupgrade
from tests.store_engines import ENGINES, database_url


@dataclass
class Planner:
    app: FastAPI
    client: httpx.AsyncClient
    settings: PlannerSettings


def closed_port() -> int:
    """A port nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
    return port


@pytest.fixture(params=ENGINES)
async def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> AsyncIterator[str]:
    async for u in database_url(request.param, tmp_path):
        await aupgrade(u)
        yield u


async def planner_app(settings: PlannerSettings) -> AsyncIterator[Planner]:
    app = create_app(settings)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://planner") as client:
            yield Planner(app, client, settings)


@pytest.fixture
async def planner(tmp_path: Path, embedded_nats: EmbeddedNats, db_url: str) -> AsyncIterator[Planner]:
    settings = PlannerSettings(
        data_dir=tmp_path / "data",
        nats_url=embedded_nats.url,
        database_url=db_url,
        planner_gateway_url=f"http://127.0.0.1:{closed_port()}",
        planner_skill_learning_url=None,
        planner_schema_wait=10.0,
    )
    async for p in planner_app(settings):
        yield p
