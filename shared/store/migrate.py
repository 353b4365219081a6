"""Run the store's Alembic history (``migrations/``) from code: the only way the schema changes.

The skill-learning service upgrades its database to head when it starts, so
the embedded default needs no separate step; deployments may run
``alembic upgrade head`` themselves first, which makes the service's upgrade a
no-op. ``migrations/env.py`` drives an async engine with ``asyncio.run``, so
the functions here are synchronous and the async forms run them in a worker
thread.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

from alembic import command
from alembic.config import Config

REPO_ROOT = Path(__file__).resolve().parents[2]
MIGRATIONS_DIR = REPO_ROOT / "migrations"


def alembic_config(url: str) -> Config:
    """An Alembic configuration for ``url`` that does not depend on the working directory."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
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
