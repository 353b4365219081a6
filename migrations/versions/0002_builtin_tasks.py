"""Built-in tasks are marked: ``tasks.builtin``, the key of the built-in a row stores (null for a user's task).

The service refuses to change or delete a marked row. A row stored by an
earlier seeding is marked when the service next seeds, if it still equals
the built-in (see ``services.skill_learning.task_repository``); the data
migration is left to the code that knows the built-ins.

No batch mode on SQLite: rebuilding ``tasks`` would drop the table that
``demonstrations`` and ``kb_entries`` reference, and with foreign keys on
that deletes their rows. A nullable column and an index are added in place
on both engines.

Revision ID: 0002
Revises: 0001
Create Date: 2025-01-02
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("tasks", sa.Column("builtin", sa.String(64), nullable=True))
    op.create_index(op.f("ix_tasks_builtin"), "tasks", ["builtin"], unique=True)


def downgrade() -> None:
    op.drop_index(op.f("ix_tasks_builtin"), table_name="tasks")
    # SQLite (3.35 on) drops a column in place once no index uses it.
    op.drop_column("tasks", "builtin")
