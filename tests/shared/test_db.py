"""The store adapter opens both engines (SQLite default, PostgreSQL from a URL)."""

from __future__ import annotations

import os
import socket
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from sqlalchemy import text

from shared.config import ServiceSettings
from shared.db import create_engine, engine_from_url

PG_URL = os.environ.get("ARAMIS_TEST_POSTGRES_URL", "postgresql+asyncpg://postgres@127.0.0.1:5432/test")


def _pg_reachable() -> bool:
    parts = urlsplit(PG_URL)
    try:
        with socket.create_connection((parts.hostname or "127.0.0.1", parts.port or 5432), timeout=0.5):
            return True
    except OSError:
        return False


async def test_default_store_is_sqlite_in_the_data_dir_with_foreign_keys(tmp_path: Path) -> None:
    engine = create_engine(ServiceSettings(data_dir=tmp_path))
    try:
        async with engine.connect() as conn:
            assert (await conn.execute(text("PRAGMA foreign_keys"))).scalar() == 1
            assert (await conn.execute(text("PRAGMA journal_mode"))).scalar() == "wal"
    finally:
        await engine.dispose()
    assert (tmp_path / "aramis.sqlite3").exists()


@pytest.mark.skipif(not _pg_reachable(), reason=f"PostgreSQL not reachable at {PG_URL} (ARAMIS_TEST_POSTGRES_URL)")
async def test_postgresql_from_a_url() -> None:
    engine = engine_from_url(PG_URL)
    try:
        async with engine.connect() as conn:
            assert (await conn.execute(text("SELECT 1"))).scalar() == 1
            assert engine.dialect.name == "postgresql"
    finally:
        await engine.dispose()
