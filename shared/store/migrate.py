"""Run the store's Alembic history (``migrations/``) from code: the only way the schema changes.

The skill-learning service upgrades its database to head when it starts, so
the embedded default needs no separate step; deployments may run
``alembic upgrade head`` themselves first, which makes the service's upgrade a
no-op. ``migrations/env.py`` drives an async engine with ``asyncio.run``, so
the functions here are synchronous and the async forms run them in a worker
thread.

The history lives in the repository's ``migrations/``; an installed (not
editable) copy, such as the Docker image's, names the folder in
``ARAMIS_MIGRATIONS_DIR``.
"""

from __future__ import annotations

import asyncio
import os
from pathlib import Path

from alembic import command
from alembic.config import Config

REPO_ROOT = Path(__file__).resolve().parents[2]
MIGRATIONS_DIR = REPO_ROOT / "migrations"
MIGRATIONS_DIR_ENV = "ARAMIS_MIGRATIONS_DIR"


def migrations_dir() -> Path:
    """The Alembic history: ``$ARAMIS_MIGRATIONS_DIR``, or the repository's ``migrations/``."""
    return Path(os.environ.get(MIGRATIONS_DIR_ENV) or MIGRATIONS_DIR)


def alembic_config(url: str) -> Config:
    """An Alembic configuration for ``url`` that does not depend on the working directory."""
    cfg = Config()
    cfg.set_main_option("script_location", str(migrations_dir()))
    cfg.set_main_option("path_separator", "os")
    # '%' would start an interpolation in the ini-style options
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    return cfg


def upgrade(url: str, revision: str = "head") -> None:
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str = "base") -> None:
    command.downgrade(alembic_config(url), revision)


async def aupgrade(url: str, revision: str = "head") -> None:
    await asyncio.to_thread(upgrade, url, revision)


async def adowngrade(url: str, revision: str = "base") -> None:
    await asyncio.to_thread(downgrade, url, revision)


def current_and_head(url: str) -> tuple[str | None, str | None]:
    """The database's revision and the history's head (None: no revision yet, an empty history)."""
    from alembic.script import ScriptDirectory

    head = ScriptDirectory.from_config(alembic_config(url)).get_current_head()
    return _current_async(url), head


def _current_async(url: str) -> str | None:
    from alembic.runtime.migration import MigrationContext
    from sqlalchemy.ext.asyncio import create_async_engine

    async def read() -> str | None:
        engine = create_async_engine(url)
        try:
            async with engine.connect() as conn:
                return await conn.run_sync(lambda c: MigrationContext.configure(c).get_current_revision())
        finally:
            await engine.dispose()

    return asyncio.run(read())


async def await_head(url: str, timeout: float, interval: float = 0.5) -> None:
    """Until the database is at the history's head (another service migrates it); TimeoutError after ``timeout``.

    A service that uses the store but does not own its migrations (the planner) starts beside the one that
    does (skill learning, or compose's migrate job) and must not upgrade it concurrently.
    """
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while True:
        try:
            current, head = await asyncio.to_thread(current_and_head, url)
        except Exception:  # the file or the server is not there yet
            current, head = None, "?"
        if current is not None and current == head:
            return
        if loop.time() >= deadline:
            raise TimeoutError(f"the store is at revision {current!r}, not at {head!r}, after {timeout:g} s")
        await asyncio.sleep(interval)
