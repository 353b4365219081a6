"""The planner's tables: key-frame trajectories as tracks of several arms, and the runs of trajectories.

``keyframe_trajectories`` gains a description and an update time; its ``keyframes`` JSON holds the tracks
(one key-frame list per arm, ``services.planner.schemas.ArmTrack``) and ``arm`` the arms' names joined by
commas (for listing without reading the JSON). No code wrote the table before, so no rows are converted.
``keyframe_runs`` is one execution (or replay) of a trajectory: its outcome, the gateway's id of it, the
measured tracking error per arm and, when it was recorded, the data set.

Columns are added in place on both engines (no batch mode on SQLite, as in 0002).

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-21
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("keyframe_trajectories", sa.Column("description", sa.Text(), nullable=False, server_default=""))
    op.add_column("keyframe_trajectories", sa.Column("updated", sa.Float(), nullable=False, server_default="0"))
    op.create_table(
        "keyframe_runs",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("trajectory_id", sa.Integer(), nullable=True),
        sa.Column("kind", sa.String(20), nullable=False),
        sa.Column("state", sa.String(20), nullable=False),
        sa.Column("reason", sa.Text(), nullable=True),
        sa.Column("gateway_id", sa.String(64), nullable=True),
        sa.Column("arms", sa.JSON(), nullable=False),
        sa.Column("duration", sa.Float(), nullable=False),
        sa.Column("started", sa.Float(), nullable=False),
        sa.Column("ended", sa.Float(), nullable=True),
        sa.Column("tracking", sa.JSON(), nullable=False),
        sa.Column("dataset_id", sa.Integer(), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_keyframe_runs")),
        sa.ForeignKeyConstraint(
            ["trajectory_id"],
            ["keyframe_trajectories.id"],
            name=op.f("fk_keyframe_runs_trajectory_id_keyframe_trajectories"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["dataset_id"], ["datasets.id"], name=op.f("fk_keyframe_runs_dataset_id_datasets"), ondelete="SET NULL"
        ),
    )
    op.create_index(op.f("ix_keyframe_runs_trajectory_id"), "keyframe_runs", ["trajectory_id"])


def downgrade() -> None:
    op.drop_table("keyframe_runs")
    op.drop_column("keyframe_trajectories", "updated")
    op.drop_column("keyframe_trajectories", "description")
