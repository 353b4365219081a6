"""The store adapter opens both engines (SQLite default, PostgreSQL from a URL)."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import text

from shared.config import ServiceSettings
from shared.db import create_engine, engine_from_url
from tests.store_engines import PG_SKIP, PG_URL


async def test_default_store_is_sqlite_in_the_data_dir_with_foreign_keys(tmp_path: Path) -> None:
    engine = create_engine(ServiceSettings(data_dir=tmp_path))
    try:
        async with engine.connect() as conn:
            assert (await conn.execute(text("PRAGMA foreign_keys"))).scalar() == 1
            assert (await conn.execute(text("PRAGMA journal_mode"))).scalar() == "wal"
    finally:
        await engine.dispose()
    assert (tmp_path / "aramis.sqlite3").exists()


@PG_SKIP
async def test_postgresql_from_a_url() -> None:
    engine = engine_from_url(PG_URL)
    try:
        async with engine.connect() as conn:
            assert (await conn.execute(text("SELECT 1"))).scalar() == 1
            assert engine.dialect.name == "postgresql"
    finally:
        await engine.dispose()
