"""ORM models of the trajectory store, the SQL database that replaces the thesis' MySQL (thesis 3.4.1, 3.4.5, 5.6).

The schema changes only through ``migrations/`` (revision 0001 creates these
tables, 0002 marks the built-in tasks, 0003 adds the planner's, 0004 the skills); the models
mirror it for queries. Times are float seconds since the Unix epoch, the stamps
every message carries, so a data set's start and its
samples compare without a conversion.

Tables:

* ``datasets``: one recording, "a name for the data set" (thesis 3.4.1) with
  the program, operator and cell it was made with. ``seq_start`` /
  ``seq_end`` are the recording stream's sequence numbers at start and stop:
  the samples of the data set are exactly the messages the stream numbered
  ``seq_start < seq <= seq_end``, which is what lets a restarted recorder
  resume a data set without losing or doubling a sample.
* ``streams``: one per data set and recorded quantity (see
  :mod:`shared.store.streams`), with its column names, sample count and time
  span; ``max_block_span`` bounds how far before a time a block overlapping it
  can start, so a time-range read is one index range scan.
* ``sample_blocks``: the samples, one row per stream and stretch of time
  holding a compressed float64 array (:mod:`shared.store.blocks`). The thesis
  kept one row per sample; at the cell's full rate a row per block is what
  holds up, and a read of a time range decodes a few blocks. ``seq_first``
  is unique per stream, so a block written twice is refused by the database.
* ``annotations``: the "Current Activity" box, an integer with its label from
  ``t`` on (thesis 3.4.1).
* ``recorder_cursors``: the last stream sequence the recorder committed,
  written in the same transaction as the blocks.
* ``tasks``, ``demonstrations``, ``primitives``, ``kb_entries``, ``scenes``:
  the skill pipeline's. ``keyframe_trajectories`` and ``keyframe_runs``: the
  planner's trajectories and their executions. ``skills``: a task instantiated at
  a place, with its planned trajectory and run (thesis 5.7.4-5.7.6).
  A task's ``builtin`` is the key of the built-in task it stores (``knot``),
  which makes the row read-only; null for a user's task. Primitives are
  "stored by pointers to the original trajectory" (thesis 5.6 step 4,
  5.7.2): a data set id, a stream and a time range of its samples.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
)
from sqlalchemy.orm import Mapped, mapped_column

from shared.db import Base

# SQLite only auto-increments an INTEGER PRIMARY KEY; PostgreSQL gets a 64-bit key.
BigId = BigInteger().with_variant(Integer(), "sqlite")


class Dataset(Base):
    __tablename__ = "datasets"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    program: Mapped[str] = mapped_column(String(200), default="")
    operator: Mapped[str] = mapped_column(String(200), default="")
    cell: Mapped[str] = mapped_column(String(200), default="")
    notes: Mapped[str] = mapped_column(Text, default="")
    started: Mapped[float] = mapped_column(Float)
    ended: Mapped[float | None] = mapped_column(Float, nullable=True)
    # "recording", "complete" or "imported"
    status: Mapped[str] = mapped_column(String(20), default="recording")
    seq_start: Mapped[int | None] = mapped_column(BigInteger, nullable=True)
    seq_end: Mapped[int | None] = mapped_column(BigInteger, nullable=True)


class Stream(Base):
    __tablename__ = "streams"
    __table_args__ = (UniqueConstraint("dataset_id", "key", name="uq_streams_dataset_key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"), index=True)
    key: Mapped[str] = mapped_column(String(200))
    columns: Mapped[list[str]] = mapped_column(JSON)
    count: Mapped[int] = mapped_column(BigInteger, default=0)
    t_first: Mapped[float | None] = mapped_column(Float, nullable=True)
    t_last: Mapped[float | None] = mapped_column(Float, nullable=True)
    max_block_span: Mapped[float] = mapped_column(Float, default=0.0)


class SampleBlock(Base):
    __tablename__ = "sample_blocks"
    __table_args__ = (
        UniqueConstraint("stream_id", "seq_first", name="uq_sample_blocks_stream_seq"),
        Index("ix_sample_blocks_stream_t0", "stream_id", "t0"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    stream_id: Mapped[int] = mapped_column(ForeignKey("streams.id", ondelete="CASCADE"))
    t0: Mapped[float] = mapped_column(Float)
    t1: Mapped[float] = mapped_column(Float)
    count: Mapped[int] = mapped_column(Integer)
    seq_first: Mapped[int] = mapped_column(BigInteger)
    seq_last: Mapped[int] = mapped_column(BigInteger)
    data: Mapped[bytes] = mapped_column(LargeBinary)


class Annotation(Base):
    __tablename__ = "annotations"
    __table_args__ = (Index("ix_annotations_dataset_t", "dataset_id", "t"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"))
    t: Mapped[float] = mapped_column(Float)
    code: Mapped[int] = mapped_column(Integer)
    label: Mapped[str] = mapped_column(String(200), default="")


class RecorderCursor(Base):
    __tablename__ = "recorder_cursors"

    consumer: Mapped[str] = mapped_column(String(200), primary_key=True)
    seq: Mapped[int] = mapped_column(BigInteger, default=0)
    updated: Mapped[float] = mapped_column(Float)


class Task(Base):
    """A task pattern: tracks of tasklets and events (thesis 5.6)."""

    __tablename__ = "tasks"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    description: Mapped[str] = mapped_column(Text, default="")
    definition: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created: Mapped[float] = mapped_column(Float)
    # The key in builtin_tasks() of the built-in this row stores; such a row is read-only. Unique, so two
    # racing seeders cannot store a built-in twice; null (any number of them) for a user's task.
    builtin: Mapped[str | None] = mapped_column(String(64), nullable=True, unique=True, index=True)


class Demonstration(Base):
    """A data set (or a time range of one) offered as an instance of a task (thesis 3.4.5, 5.6)."""

    __tablename__ = "demonstrations"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("tasks.id", ondelete="CASCADE"), index=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"), index=True)
    t_start: Mapped[float | None] = mapped_column(Float, nullable=True)
    t_end: Mapped[float | None] = mapped_column(Float, nullable=True)
    status: Mapped[str] = mapped_column(String(20), default="new")
    detail: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created: Mapped[float] = mapped_column(Float)


class Primitive(Base):
    """A segmented primitive, stored as a pointer into its original trajectory (thesis 5.6, 5.7.2)."""

    __tablename__ = "primitives"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    demonstration_id: Mapped[int | None] = mapped_column(
        ForeignKey("demonstrations.id", ondelete="CASCADE"), nullable=True, index=True
    )
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"), index=True)
    stream: Mapped[str] = mapped_column(String(200))
    t_start: Mapped[float] = mapped_column(Float)
    t_end: Mapped[float] = mapped_column(Float)
    track: Mapped[int] = mapped_column(Integer, default=0)
    tasklet: Mapped[str] = mapped_column(String(200), default="")
    features: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)


class KnowledgeBaseEntry(Base):
    """A primitive's features kept for instantiation (thesis 5.7.3, 5.7.4)."""

    __tablename__ = "kb_entries"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    task_id: Mapped[int | None] = mapped_column(ForeignKey("tasks.id", ondelete="CASCADE"), nullable=True, index=True)
    primitive_id: Mapped[int | None] = mapped_column(
        ForeignKey("primitives.id", ondelete="SET NULL"), nullable=True, index=True
    )
    tasklet: Mapped[str] = mapped_column(String(200), default="")
    features: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created: Mapped[float] = mapped_column(Float)


class Scene(Base):
    """A scene of the simulation environment (thesis 3.4.3)."""

    __tablename__ = "scenes"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(200), unique=True)
    cell: Mapped[str] = mapped_column(String(200), default="")
    content: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created: Mapped[float] = mapped_column(Float)
    updated: Mapped[float] = mapped_column(Float)


class KeyframeTrajectory(Base):
    """A planned trajectory: every arm's key-frames and their interpolation (thesis 3.4.4).

    ``keyframes`` holds the tracks (one key-frame list per arm, ``services.planner.schemas.ArmTrack``),
    ``arm`` the arms' names joined by commas.
    """

    __tablename__ = "keyframe_trajectories"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    scene_id: Mapped[int | None] = mapped_column(ForeignKey("scenes.id", ondelete="CASCADE"), nullable=True, index=True)
    name: Mapped[str] = mapped_column(String(200))
    arm: Mapped[str] = mapped_column(String(200), default="")
    interpolation: Mapped[str] = mapped_column(String(40), default="sigmoid")
    keyframes: Mapped[list[Any]] = mapped_column(JSON, default=list)
    created: Mapped[float] = mapped_column(Float)
    description: Mapped[str] = mapped_column(Text, default="", server_default="")
    updated: Mapped[float] = mapped_column(Float, default=0.0, server_default="0")


class KeyframeRun(Base):
    """One execution of a key-frame trajectory, or a replay of a data set, on the arms (thesis 3.4.4, 3.4.5)."""

    __tablename__ = "keyframe_runs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    trajectory_id: Mapped[int | None] = mapped_column(
        ForeignKey("keyframe_trajectories.id", ondelete="SET NULL"), nullable=True, index=True
    )
    kind: Mapped[str] = mapped_column(String(20))  # "trajectory" or "replay"
    state: Mapped[str] = mapped_column(String(20))
    reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    gateway_id: Mapped[str | None] = mapped_column(String(64), nullable=True)
    arms: Mapped[list[str]] = mapped_column(JSON, default=list)
    duration: Mapped[float] = mapped_column(Float)
    started: Mapped[float] = mapped_column(Float)
    ended: Mapped[float | None] = mapped_column(Float, nullable=True)
    tracking: Mapped[list[Any]] = mapped_column(JSON, default=list)
    dataset_id: Mapped[int | None] = mapped_column(ForeignKey("datasets.id", ondelete="SET NULL"), nullable=True)


class Skill(Base):
    """A task's knowledge instantiated at a place and checked by the planner (thesis 5.7.4-5.7.6).

    ``body`` is the instantiation's whole answer (what skill learning's ``GET /api/skills/{id}`` answers, without
    the run); ``trajectory_id`` and ``run_id`` are the planner's, once the skill was executed.
    """

    __tablename__ = "skills"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    task_id: Mapped[int] = mapped_column(ForeignKey("tasks.id", ondelete="CASCADE"), index=True)
    place: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    feasible: Mapped[bool] = mapped_column(Boolean)
    duration: Mapped[float] = mapped_column(Float)
    body: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    trajectory_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    run_id: Mapped[int | None] = mapped_column(Integer, nullable=True)
    created: Mapped[float] = mapped_column(Float)
