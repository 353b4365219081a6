"""The SQL store's adapter: declarative base and async engine from settings.

SQLite through aiosqlite by default (a file in the data directory),
PostgreSQL through asyncpg in deployment (docs/architecture.md, "The
store"). The schema changes only through the Alembic history in
``migrations/``; the ORM models of the store subclass :class:`Base`.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import MetaData, event
from sqlalchemy.ext.asyncio import AsyncEngine, AsyncSession, async_sessionmaker, create_async_engine
from sqlalchemy.orm import DeclarativeBase

from shared.config import ServiceSettings

# Deterministic constraint names, so that migrations can drop and alter them on both engines.
NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    # Foreign keys are off by default in SQLite; WAL lets readers run beside the recorder.
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.close()


def engine_from_url(url: str, **kwargs: Any) -> AsyncEngine:
    """An async engine for ``url``; SQLite connections get foreign keys and WAL."""
    engine = create_async_engine(url, **kwargs)
    if engine.dialect.name == "sqlite":
        event.listen(engine.sync_engine, "connect", _sqlite_pragmas)
    return engine


def create_engine(settings: ServiceSettings, **kwargs: Any) -> AsyncEngine:
    """The engine for the configured store (SQLite under ``data_dir`` by default)."""
    if settings.database_url is None:
        settings.ensure_dirs()
    return engine_from_url(settings.resolved_database_url, **kwargs)


def session_factory(engine: AsyncEngine) -> async_sessionmaker[AsyncSession]:
    return async_sessionmaker(engine, expire_on_commit=False)
