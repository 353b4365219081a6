"""Trajectory store: data sets, streams, sample blocks, annotations, and the skill tables.

Hand-written for SQLite and PostgreSQL; mirrors shared/store/models.py (a test
compares the two). Constraint names follow shared.db.NAMING_CONVENTION.

Revision ID: 0001
Revises:
Create Date: 2025-01-01
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# SQLite only auto-increments an INTEGER PRIMARY KEY; PostgreSQL gets a 64-bit key.
BigId = sa.BigInteger().with_variant(sa.Integer(), "sqlite")


def _fk(table: str, column: str, referred: str, ondelete: str = "CASCADE") -> sa.ForeignKeyConstraint:
    return sa.ForeignKeyConstraint(
        [column], [f"{referred}.id"], name=op.f(f"fk_{table}_{column}_{referred}"), ondelete=ondelete
    )


def upgrade() -> None:
    op.create_table(
        "datasets",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("program", sa.String(200), nullable=False),
        sa.Column("operator", sa.String(200), nullable=False),
        sa.Column("cell", sa.String(200), nullable=False),
        sa.Column("notes", sa.Text(), nullable=False),
        sa.Column("started", sa.Float(), nullable=False),
        sa.Column("ended", sa.Float(), nullable=True),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("seq_start", sa.BigInteger(), nullable=True),
        sa.Column("seq_end", sa.BigInteger(), nullable=True),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_datasets")),
        sa.UniqueConstraint("name", name=op.f("uq_datasets_name")),
    )
    op.create_table(
        "streams",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("dataset_id", sa.Integer(), nullable=False),
        sa.Column("key", sa.String(200), nullable=False),
        sa.Column("columns", sa.JSON(), nullable=False),
        sa.Column("count", sa.BigInteger(), nullable=False),
        sa.Column("t_first", sa.Float(), nullable=True),
        sa.Column("t_last", sa.Float(), nullable=True),
        sa.Column("max_block_span", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_streams")),
        _fk("streams", "dataset_id", "datasets"),
        sa.UniqueConstraint("dataset_id", "key", name=op.f("uq_streams_dataset_key")),
    )
    op.create_index(op.f("ix_streams_dataset_id"), "streams", ["dataset_id"])
    op.create_table(
        "sample_blocks",
        sa.Column("id", BigId, nullable=False),
        sa.Column("stream_id", sa.Integer(), nullable=False),
        sa.Column("t0", sa.Float(), nullable=False),
        sa.Column("t1", sa.Float(), nullable=False),
        sa.Column("count", sa.Integer(), nullable=False),
        sa.Column("seq_first", sa.BigInteger(), nullable=False),
        sa.Column("seq_last", sa.BigInteger(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_sample_blocks")),
        _fk("sample_blocks", "stream_id", "streams"),
        sa.UniqueConstraint("stream_id", "seq_first", name=op.f("uq_sample_blocks_stream_seq")),
    )
    op.create_index(op.f("ix_sample_blocks_stream_t0"), "sample_blocks", ["stream_id", "t0"])
    op.create_table(
        "annotations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("dataset_id", sa.Integer(), nullable=False),
        sa.Column("t", sa.Float(), nullable=False),
        sa.Column("code", sa.Integer(), nullable=False),
        sa.Column("label", sa.String(200), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_annotations")),
        _fk("annotations", "dataset_id", "datasets"),
    )
    op.create_index(op.f("ix_annotations_dataset_t"), "annotations", ["dataset_id", "t"])
    op.create_table(
        "recorder_cursors",
        sa.Column("consumer", sa.String(200), nullable=False),
        sa.Column("seq", sa.BigInteger(), nullable=False),
        sa.Column("updated", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("consumer", name=op.f("pk_recorder_cursors")),
    )
    op.create_table(
        "tasks",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("description", sa.Text(), nullable=False),
        sa.Column("definition", sa.JSON(), nullable=False),
        sa.Column("created", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_tasks")),
        sa.UniqueConstraint("name", name=op.f("uq_tasks_name")),
    )
    op.create_table(
        "demonstrations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("task_id", sa.Integer(), nullable=False),
        sa.Column("dataset_id", sa.Integer(), nullable=False),
        sa.Column("t_start", sa.Float(), nullable=True),
        sa.Column("t_end", sa.Float(), nullable=True),
        sa.Column("status", sa.String(20), nullable=False),
        sa.Column("detail", sa.JSON(), nullable=False),
        sa.Column("created", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_demonstrations")),
        _fk("demonstrations", "task_id", "tasks"),
        _fk("demonstrations", "dataset_id", "datasets"),
    )
    op.create_index(op.f("ix_demonstrations_task_id"), "demonstrations", ["task_id"])
    op.create_index(op.f("ix_demonstrations_dataset_id"), "demonstrations", ["dataset_id"])
    op.create_table(
        "primitives",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("demonstration_id", sa.Integer(), nullable=True),
        sa.Column("dataset_id", sa.Integer(), nullable=False),
        sa.Column("stream", sa.String(200), nullable=False),
        sa.Column("t_start", sa.Float(), nullable=False),
        sa.Column("t_end", sa.Float(), nullable=False),
        sa.Column("track", sa.Integer(), nullable=False),
        sa.Column("tasklet", sa.String(200), nullable=False),
        sa.Column("features", sa.JSON(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_primitives")),
        _fk("primitives", "demonstration_id", "demonstrations"),
        _fk("primitives", "dataset_id", "datasets"),
    )
    op.create_index(op.f("ix_primitives_demonstration_id"), "primitives", ["demonstration_id"])
    op.create_index(op.f("ix_primitives_dataset_id"), "primitives", ["dataset_id"])
    op.create_table(
        "kb_entries",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("task_id", sa.Integer(), nullable=True),
        sa.Column("primitive_id", sa.Integer(), nullable=True),
        sa.Column("tasklet", sa.String(200), nullable=False),
        sa.Column("features", sa.JSON(), nullable=False),
        sa.Column("created", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_kb_entries")),
        _fk("kb_entries", "task_id", "tasks"),
        _fk("kb_entries", "primitive_id", "primitives", ondelete="SET NULL"),
    )
    op.create_index(op.f("ix_kb_entries_task_id"), "kb_entries", ["task_id"])
    op.create_index(op.f("ix_kb_entries_primitive_id"), "kb_entries", ["primitive_id"])
    op.create_table(
        "scenes",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("cell", sa.String(200), nullable=False),
        sa.Column("content", sa.JSON(), nullable=False),
        sa.Column("created", sa.Float(), nullable=False),
        sa.Column("updated", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_scenes")),
        sa.UniqueConstraint("name", name=op.f("uq_scenes_name")),
    )
    op.create_table(
        "keyframe_trajectories",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("scene_id", sa.Integer(), nullable=True),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("arm", sa.String(200), nullable=False),
        sa.Column("interpolation", sa.String(40), nullable=False),
        sa.Column("keyframes", sa.JSON(), nullable=False),
        sa.Column("created", sa.Float(), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_keyframe_trajectories")),
        _fk("keyframe_trajectories", "scene_id", "scenes"),
    )
    op.create_index(op.f("ix_keyframe_trajectories_scene_id"), "keyframe_trajectories", ["scene_id"])


def downgrade() -> None:
    for table in (
        "keyframe_trajectories",
        "scenes",
        "kb_entries",
        "primitives",
        "demonstrations",
        "tasks",
        "recorder_cursors",
        "annotations",
        "sample_blocks",
        "streams",
        "datasets",
    ):
        # dropping a table drops its indexes on both engines
        op.drop_table(table)
