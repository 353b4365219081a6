"""The Alembic history: empty -> head -> base on SQLite and PostgreSQL, and head matches the ORM models."""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect
from sqlalchemy.engine import Connection

from shared.db import Base, engine_from_url
from shared.store import migrate
from shared.store import models as _models  # noqa: F401
from tests.store_engines import ENGINES, database_url

TABLES = {
    "datasets",
    "streams",
    "sample_blocks",
    "annotations",
    "recorder_cursors",
    "tasks",
    "demonstrations",
    "primitives",
    "kb_entries",
    "scenes",
    "keyframe_trajectories",
    "keyframe_runs",
    "skills",
}


@pytest.fixture(params=ENGINES)
async def url(request: pytest.FixtureRequest, tmp_path: Path) -> AsyncIterator[str]:
    async for u in database_url(request.param, tmp_path):
        yield u


def _tables(conn: Connection) -> set[str]:
    return set(inspect(conn).get_table_names()) - {"alembic_version"}


def _diff(conn: Connection) -> list[object]:
    return list(compare_metadata(MigrationContext.configure(conn), Base.metadata))


async def test_upgrade_to_head_matches_the_models_and_downgrade_empties(url: str) -> None:
    await migrate.aupgrade(url)
    engine = engine_from_url(url)
    try:
        async with engine.connect() as conn:
            assert await conn.run_sync(_tables) == TABLES
            assert await conn.run_sync(_diff) == []
        await migrate.adowngrade(url)
        async with engine.connect() as conn:
            assert await conn.run_sync(_tables) == set()
        await migrate.aupgrade(url)  # and up again from empty
        async with engine.connect() as conn:
            assert await conn.run_sync(_tables) == TABLES
    finally:
        await engine.dispose()
