"""A skill-learning app on a private NATS server and each store engine."""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import nats.js.errors
import pytest
from fastapi import FastAPI

from services.skill_learning.main import create_app
from services.skill_learning.settings import SkillLearningSettings
from shared import topics
from shared.bus import Bus, EmbeddedNats, _connect_client
from tests.store_engines import ENGINES, database_url


@dataclass
class Service:
    app: FastAPI
    client: httpx.AsyncClient
    bus: Bus  # a second connection, as the gateway would have
    settings: SkillLearningSettings


async def drop_stream(bus: Bus) -> None:
    with contextlib.suppress(nats.js.errors.NotFoundError):
        await bus.js.delete_stream(topics.RECORDING_STREAM)


@pytest.fixture(params=ENGINES)
async def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> AsyncIterator[str]:
    async for u in database_url(request.param, tmp_path):
        yield u


@pytest.fixture
async def gateway_bus(embedded_nats: EmbeddedNats) -> AsyncIterator[Bus]:
    nc = await _connect_client(embedded_nats.url, name="test-gateway", connect_timeout=5)
    bus = Bus(nc, url=embedded_nats.url)
    await drop_stream(bus)  # the recording stream's subjects overlap any other test's stream
    try:
        yield bus
    finally:
        await drop_stream(bus)
        await bus.close()


@pytest.fixture
async def service(tmp_path: Path, embedded_nats: EmbeddedNats, db_url: str, gateway_bus: Bus) -> AsyncIterator[Service]:
    settings = SkillLearningSettings(
        data_dir=tmp_path / "data",
        nats_url=embedded_nats.url,
        database_url=db_url,
        skill_learning_commit_interval=0.05,
        skill_learning_commit_max=500,
    )
    app = create_app(settings)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://skill") as client:
            yield Service(app, client, gateway_bus, settings)
