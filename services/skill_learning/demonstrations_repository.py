"""Keyword-only async functions on ``demonstrations``, ``primitives`` and ``kb_entries`` (thesis 5.6, 5.7.2-5.7.3).

* A demonstration row is written for every submission: ``status`` ``accepted`` (``detail``: the events and
  the per-track sample offsets of the pipeline) or ``rejected`` (``detail``: the rejection's error body,
  ``{"error", "message", "field", "details"}``).
* An accepted demonstration has one ``primitives`` row per tasklet, a pointer into the data set: the
  ``dataset_id``, the ``stream`` of the track's poses, ``t_start`` / ``t_end`` and, in ``features``, the
  tasklet's features with ``sample_start`` / ``sample_end`` (indices into the stored stream, inclusive) and
  the primitive's end event. ``track`` is the index of the track in the task.
* Each primitive row has a ``kb_entries`` row for the task (the task-specific knowledge base, fig. 5.11),
  holding the tasklet's features; :func:`accepted_features` reads them back for
  :func:`~services.skill_learning.core.knowledge.knowledge_base`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.ext.asyncio import AsyncSession

from services.skill_learning.core.knowledge import DemonstrationFeatures
from shared.errors import NotFound
from shared.store.models import Demonstration, KnowledgeBaseEntry, Primitive

ACCEPTED = "accepted"
REJECTED = "rejected"


async def create_demonstration(
    session: AsyncSession,
    *,
    task_id: int,
    dataset_id: int,
    t_start: float | None,
    t_end: float | None,
    status: str,
    detail: Mapping[str, Any],
) -> Demonstration:
    row = Demonstration(
        task_id=task_id,
        dataset_id=dataset_id,
        t_start=t_start,
        t_end=t_end,
        status=status,
        detail=dict(detail),
        created=time.time(),
    )
    session.add(row)
    await session.flush()
    return row


async def add_primitives(
    session: AsyncSession,
    *,
    demonstration: Demonstration,
    task_id: int,
    primitives: Sequence[Mapping[str, Any]],
) -> list[Primitive]:
    """One primitive row and one kb entry per item of ``primitives``.

    Each item: ``tasklet``, ``track_index``, ``stream``, ``t_start``, ``t_end`` and ``features`` (JSON).
    """
    rows = [
        Primitive(
            demonstration_id=demonstration.id,
            dataset_id=demonstration.dataset_id,
            stream=str(p["stream"]),
            t_start=float(p["t_start"]),
            t_end=float(p["t_end"]),
            track=int(p["track_index"]),
            tasklet=str(p["tasklet"]),
            features=dict(p["features"]),
        )
        for p in primitives
    ]
    session.add_all(rows)
    await session.flush()
    now = time.time()
    session.add_all(
        [
            KnowledgeBaseEntry(task_id=task_id, primitive_id=r.id, tasklet=r.tasklet, features=r.features, created=now)
            for r in rows
        ]
    )
    await session.flush()
    return rows


async def get_demonstration(session: AsyncSession, *, demonstration_id: int) -> Demonstration:
    row = await session.get(Demonstration, demonstration_id)
    if row is None:
        raise NotFound(f"No demonstration with id {demonstration_id}", field="demonstration_id", value=demonstration_id)
    return row


async def demonstration_primitives(session: AsyncSession, *, demonstration_id: int) -> list[Primitive]:
    rows = await session.scalars(
        select(Primitive).where(Primitive.demonstration_id == demonstration_id).order_by(Primitive.id)
    )
    return list(rows.all())


async def accepted_features(session: AsyncSession, *, task_id: int) -> list[DemonstrationFeatures]:
    """The kb entries of every accepted demonstration of the task, grouped per demonstration, oldest first."""
    stmt = (
        select(KnowledgeBaseEntry, Primitive, Demonstration)
        .join(Primitive, KnowledgeBaseEntry.primitive_id == Primitive.id)
        .join(Demonstration, Primitive.demonstration_id == Demonstration.id)
        .where(KnowledgeBaseEntry.task_id == task_id, Demonstration.status == ACCEPTED)
        .order_by(Demonstration.id, KnowledgeBaseEntry.id)
    )
    grouped: dict[int, tuple[Demonstration, dict[str, Any], dict[str, str]]] = {}
    for entry, prim, demo in await session.execute(stmt):
        _, feats, streams = grouped.setdefault(demo.id, (demo, {}, {}))
        f = dict(entry.features)
        feats[entry.tasklet] = f
        streams[str(f.get("track", ""))] = prim.stream
    return [
        DemonstrationFeatures(
            demonstration_id=d.id,
            dataset_id=d.dataset_id,
            features=f,
            streams=s,
            offsets={str(k): int(v) for k, v in d.detail.get("offsets", {}).items()},  # stored with the row
        )
        for d, f, s in grouped.values()
    ]


__all__ = [
    "ACCEPTED",
    "REJECTED",
    "accepted_features",
    "add_primitives",
    "create_demonstration",
    "demonstration_primitives",
    "get_demonstration",
]
