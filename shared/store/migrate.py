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
