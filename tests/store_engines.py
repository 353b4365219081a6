"""Both store engines for tests: a SQLite file, and a fresh PostgreSQL database when one is reachable.

The PostgreSQL server is named by ``ARAMIS_TEST_POSTGRES_URL`` (default
``postgresql+asyncpg://postgres@127.0.0.1:5432/test``); every test gets its
own database, created from that server's ``postgres`` database and dropped
afterwards, so migrations run from empty. Where no server answers, the
PostgreSQL variants are skipped with the reason.
"""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import AsyncIterator
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

import asyncpg
import pytest

PG_URL = os.environ.get("ARAMIS_TEST_POSTGRES_URL", "postgresql+asyncpg://postgres@127.0.0.1:5432/test")


def pg_reachable() -> bool:
    parts = urlsplit(PG_URL)
    try:
        with socket.create_connection((parts.hostname or "127.0.0.1", parts.port or 5432), timeout=0.5):
            return True
    except OSError:
        return False


PG_SKIP = pytest.mark.skipif(
    not pg_reachable(), reason=f"PostgreSQL not reachable at {PG_URL} (set ARAMIS_TEST_POSTGRES_URL)"
)
ENGINES = [pytest.param("sqlite", id="sqlite"), pytest.param("postgresql", id="postgresql", marks=PG_SKIP)]


def _with_db(url: str, db: str) -> str:
    parts = urlsplit(url)
    return urlunsplit(parts._replace(path=f"/{db}"))


async def database_url(engine: str, tmp_path: Path) -> AsyncIterator[str]:
    """Yield an empty database's SQLAlchemy URL on ``engine``; dropped afterwards."""
    if engine == "sqlite":
        yield f"sqlite+aiosqlite:///{tmp_path / 'store.sqlite3'}"
        return
    admin = _with_db(PG_URL, "postgres").replace("postgresql+asyncpg://", "postgresql://")
    name = f"aramis_test_{uuid.uuid4().hex[:12]}"
    conn = await asyncpg.connect(admin)
    try:
        await conn.execute(f'CREATE DATABASE "{name}"')
    finally:
        await conn.close()
    try:
        yield _with_db(PG_URL, name)
    finally:
        conn = await asyncpg.connect(admin)
        try:
            await conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        finally:
            await conn.close()
