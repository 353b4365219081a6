"""Skills: a task's knowledge instantiated at a place, checked by the planner, and its execution (thesis 5.7.4-5.7.6).

``skills`` holds one instantiation of a task: where (``place``), whether the planner found it feasible, the whole
answer of the instantiation (``body``: the tasklets' schedule, the key-frame trajectory, the violations, the
preview) and, once executed, the planner's trajectory and run. A skill is stored with its task and goes with it.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-21
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "skills",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("task_id", sa.Integer(), nullable=False),
        sa.Column("place", sa.JSON(), nullable=False),
        sa.Column("feasible", sa.Boolean(), nullable=False),
        sa.Column("duration", sa.Float(), nullable=False),
        sa.Column("body", sa.JSON(), nullable=False),
        sa.Column("trajectory_id", sa.Integer(), nullable=True),
        sa.Column("run_id", sa.Integer(), nullable=True),
        sa.Column("created", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_skills")),
        sa.ForeignKeyConstraint(["task_id"], ["tasks.id"], name=op.f("fk_skills_task_id_tasks"), ondelete="CASCADE"),
    )
    op.create_index(op.f("ix_skills_task_id"), "skills", ["task_id"])


def downgrade() -> None:
    op.drop_table("skills")
