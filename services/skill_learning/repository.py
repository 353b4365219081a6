"""Keyword-only async functions on the trajectory store; routes never build queries (thesis 3.4.1, 3.4.5).

The read path is what plots and replay (teach-in, thesis 3.4.5) use:
:func:`read_samples` selects the blocks of one stream that overlap a time
range through the ``(stream_id, t0)`` index, bounded below by
``t0 - max_block_span`` so the scan starts at the first block that can
overlap, decodes them, cuts the range and decimates.
"""

from __future__ import annotations

import io
import json
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import func, insert, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.ext.asyncio import AsyncSession

from shared.errors import InvalidInput, NotFound, StateConflict
from shared.store.blocks import (
    DecimationMode,
    FloatArray,
    concatenate_blocks,
    decimate,
    decode_block,
    encode_block,
    select_range,
)
from shared.store.models import Annotation, Dataset, SampleBlock, Stream
from shared.store.streams import validate_stream_key

EXPORT_FORMAT = "aramis-dataset-npz/1"
IMPORT_BLOCK = 4096  # samples per block when an import is written


@dataclass
class Series:
    """Samples of one stream in a time range: ``t`` shape (N,), ``values`` shape (N, C)."""

    stream: str
    columns: list[str]
    t: FloatArray
    values: FloatArray
    total: int  # samples in the range before decimation and paging
    next_t0: float | None  # where the next page starts, None on the last one


async def list_datasets(session: AsyncSession, *, offset: int = 0, limit: int = 100) -> tuple[list[Dataset], int]:
    count = int((await session.scalar(select(func.count()).select_from(Dataset))) or 0)
    rows = await session.scalars(select(Dataset).order_by(Dataset.id).offset(offset).limit(limit))
    return list(rows.all()), count


async def get_dataset(session: AsyncSession, *, dataset_id: int) -> Dataset:
    row = await session.get(Dataset, dataset_id)
    if row is None:
        raise NotFound(f"No data set with id {dataset_id}", field="dataset_id", value=dataset_id)
    return row


async def dataset_streams(session: AsyncSession, *, dataset_id: int) -> list[Stream]:
    rows = await session.scalars(select(Stream).where(Stream.dataset_id == dataset_id).order_by(Stream.key))
    return list(rows.all())


async def delete_dataset(session: AsyncSession, *, dataset_id: int) -> None:
    row = await get_dataset(session, dataset_id=dataset_id)
    if row.status == "recording":
        raise StateConflict(f"Data set {dataset_id} is being recorded; stop the recording first", field="dataset_id")
    await session.delete(row)


async def _stream(session: AsyncSession, *, dataset_id: int, stream: str) -> Stream:
    validate_stream_key(stream)
    await get_dataset(session, dataset_id=dataset_id)
    row = await session.scalar(select(Stream).where(Stream.dataset_id == dataset_id, Stream.key == stream))
    if row is None:
        raise NotFound(f"Data set {dataset_id} has no stream {stream!r}", field="stream", value=stream)
    return row


async def read_samples(
    session: AsyncSession,
    *,
    dataset_id: int,
    stream: str,
    t0: float | None = None,
    t1: float | None = None,
    max_points: int | None = None,
    mode: DecimationMode = "stride",
    limit: int = 100_000,
) -> Series:
    """The samples of ``stream`` with ``t0 <= t <= t1`` (whole stream when unset), decimated and paged.

    ``max_points`` decimates for plots (:func:`shared.store.blocks.decimate`);
    without it at most ``limit`` samples come back and ``next_t0`` says where
    the next page starts.
    """
    if t0 is not None and t1 is not None and t1 < t0:
        raise InvalidInput(f"Expected t1 >= t0, got t0={t0} and t1={t1}", field="t1", t0=t0, t1=t1)
    if limit < 1:
        raise InvalidInput(f"Expected limit >= 1, got {limit}", field="limit")
    row = await _stream(session, dataset_id=dataset_id, stream=stream)
    n_cols = len(row.columns)
    lo = row.t_first if t0 is None else t0
    hi = row.t_last if t1 is None else t1
    if lo is None or hi is None:
        return Series(stream, list(row.columns), np.empty(0), np.empty((0, n_cols)), 0, None)
    query = (
        select(SampleBlock.data, SampleBlock.count)
        .where(
            SampleBlock.stream_id == row.id,
            SampleBlock.t0 >= lo - row.max_block_span,
            SampleBlock.t0 <= hi,
            SampleBlock.t1 >= lo,
        )
        .order_by(SampleBlock.t0)
    )
    parts = [decode_block(data, count, n_cols) for data, count in (await session.execute(query)).all()]
    t, values = select_range(*concatenate_blocks(parts, n_cols), lo, hi)
    total = int(t.shape[0])
    if max_points is not None:
        t, values = decimate(t, values, max_points, mode)
    next_t0 = None
    if t.shape[0] > limit:
        next_t0 = float(t[limit])
        t, values = t[:limit], values[:limit]
    return Series(stream, list(row.columns), t, values, total, next_t0)


async def list_annotations(session: AsyncSession, *, dataset_id: int) -> list[Annotation]:
    await get_dataset(session, dataset_id=dataset_id)
    rows = await session.scalars(select(Annotation).where(Annotation.dataset_id == dataset_id).order_by(Annotation.t))
    return list(rows.all())


async def add_annotation(session: AsyncSession, *, dataset_id: int, t: float, code: int, label: str) -> Annotation:
    await get_dataset(session, dataset_id=dataset_id)
    row = Annotation(dataset_id=dataset_id, t=t, code=code, label=label)
    session.add(row)
    await session.flush()
    return row


# --- export and import ----------------------------------------------------------------------------------------------


async def export_csv(session: AsyncSession, *, dataset_id: int, stream: str) -> str:
    """One stream as CSV: a header ``t,<columns>`` and one line per sample (full precision)."""
    series = await read_samples(session, dataset_id=dataset_id, stream=stream, limit=2**62)
    out = io.StringIO()
    out.write(",".join(["t", *series.columns]) + "\n")
    if series.t.size:
        np.savetxt(out, np.column_stack([series.t, series.values]), delimiter=",", fmt="%.17g")
    return out.getvalue()


async def export_npz(session: AsyncSession, *, dataset_id: int) -> bytes:
    """The whole data set as one NPZ file: ``meta`` (JSON) and ``<stream>/t``, ``<stream>/values`` per stream.

    NPZ rather than Parquet: it needs no dependency beyond NumPy, keeps float64
    exactly, holds one array per column group, loads with ``numpy.load`` (and
    without pickles), and is what :func:`import_npz` reads back.
    """
    ds = await get_dataset(session, dataset_id=dataset_id)
    streams = await dataset_streams(session, dataset_id=dataset_id)
    annotations = await list_annotations(session, dataset_id=dataset_id)
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {
        "format": EXPORT_FORMAT,
        "dataset": {
            "name": ds.name,
            "program": ds.program,
            "operator": ds.operator,
            "cell": ds.cell,
            "notes": ds.notes,
            "started": ds.started,
            "ended": ds.ended,
        },
        "streams": {},
        "annotations": [{"t": a.t, "code": a.code, "label": a.label} for a in annotations],
    }
    for st in streams:
        series = await read_samples(session, dataset_id=dataset_id, stream=st.key, limit=2**62)
        meta["streams"][st.key] = {"columns": list(st.columns)}
        arrays[f"{st.key}/t"] = series.t
        arrays[f"{st.key}/values"] = series.values
    arrays["meta"] = np.array(json.dumps(meta))
    out = io.BytesIO()
    np.savez_compressed(out, **arrays)  # type: ignore[arg-type]
    return out.getvalue()


@dataclass
class ParsedImport:
    meta: dict[str, Any]
    streams: dict[str, tuple[list[str], FloatArray, FloatArray]]


def parse_npz(data: bytes) -> ParsedImport:
    """Validate an export file completely before anything is written; :class:`InvalidInput` names the fault."""
    try:
        archive = np.load(io.BytesIO(data), allow_pickle=False)
        files = {name: archive[name] for name in archive.files}
    except Exception as exc:  # zipfile, numpy and OS errors all mean the same here: not our file
        raise InvalidInput(f"Not an NPZ data set export: {exc}", field="file") from exc
    if "meta" not in files:
        raise InvalidInput("The file has no 'meta' entry", field="file")
    try:
        meta = json.loads(str(files["meta"]))
    except ValueError as exc:
        raise InvalidInput(f"'meta' is not JSON: {exc}", field="file.meta") from exc
    if not isinstance(meta, dict) or meta.get("format") != EXPORT_FORMAT:
        raise InvalidInput(f"Expected meta.format {EXPORT_FORMAT!r}", field="file.meta.format")
    if not isinstance(meta.get("dataset"), dict) or not isinstance(meta.get("streams"), dict):
        raise InvalidInput("meta needs 'dataset' and 'streams' objects", field="file.meta")
    streams: dict[str, tuple[list[str], FloatArray, FloatArray]] = {}
    for key, info in meta["streams"].items():
        validate_stream_key(key, field_name=f"file.meta.streams.{key}")
        columns = info.get("columns") if isinstance(info, dict) else None
        if not isinstance(columns, list) or not all(isinstance(c, str) for c in columns):
            raise InvalidInput(f"Stream {key} needs a list of column names", field=f"file.meta.streams.{key}.columns")
        t, values = files.get(f"{key}/t"), files.get(f"{key}/values")
        if t is None or values is None:
            raise InvalidInput(f"Stream {key} has no arrays '{key}/t' and '{key}/values'", field=f"file.{key}")
        if t.dtype.kind != "f" or values.dtype.kind != "f":
            raise InvalidInput(f"Stream {key} arrays must be floats", field=f"file.{key}")
        if t.ndim != 1 or values.shape != (t.shape[0], len(columns)):
            raise InvalidInput(
                f"Expected {key}/values with shape ({t.shape[0]}, {len(columns)}), got {values.shape}",
                field=f"file.{key}/values",
            )
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(values))):
            raise InvalidInput(f"Stream {key} holds NaN or infinite values", field=f"file.{key}")
        if t.size > 1 and np.any(np.diff(t) < 0):
            raise InvalidInput(f"Stream {key} time stamps are not sorted", field=f"file.{key}/t")
        streams[key] = (columns, t.astype(np.float64), values.astype(np.float64))
    for i, a in enumerate(meta.get("annotations", [])):
        if not (isinstance(a, dict) and isinstance(a.get("t"), (int, float)) and isinstance(a.get("code"), int)):
            raise InvalidInput(
                "Each annotation needs a number 't' and an integer 'code'", field=f"file.annotations.{i}"
            )
    return ParsedImport(meta, streams)


async def import_npz(session: AsyncSession, *, data: bytes, name: str | None = None) -> Dataset:
    """Create a data set from an export file, in the caller's transaction (nothing is left on failure)."""
    parsed = parse_npz(data)
    info = parsed.meta["dataset"]
    ds_name = name or info.get("name")
    if not isinstance(ds_name, str) or not ds_name:
        raise InvalidInput("The import needs a data set name", field="name")
    started = info.get("started")
    ds = Dataset(
        name=ds_name,
        program=str(info.get("program", "")),
        operator=str(info.get("operator", "")),
        cell=str(info.get("cell", "")),
        notes=str(info.get("notes", "")),
        started=float(started) if isinstance(started, (int, float)) else time.time(),
        ended=info.get("ended") if isinstance(info.get("ended"), (int, float)) else None,
        status="imported",
    )
    session.add(ds)
    try:
        await session.flush()
    except IntegrityError as exc:
        raise StateConflict(f"A data set named {ds_name!r} exists already", field="name", value=ds_name) from exc
    for key, (columns, t, values) in parsed.streams.items():
        st = Stream(dataset_id=ds.id, key=key, columns=columns, count=int(t.shape[0]))
        session.add(st)
        await session.flush()
        blocks = []
        span = 0.0
        for i, lo in enumerate(range(0, t.shape[0], IMPORT_BLOCK)):
            bt, bv = t[lo : lo + IMPORT_BLOCK], values[lo : lo + IMPORT_BLOCK]
            span = max(span, float(bt[-1] - bt[0]))
            blocks.append(
                {
                    "stream_id": st.id,
                    "t0": float(bt[0]),
                    "t1": float(bt[-1]),
                    "count": int(bt.shape[0]),
                    "seq_first": i,
                    "seq_last": i,
                    "data": encode_block(bt, bv),
                }
            )
        if blocks:
            await session.execute(insert(SampleBlock), blocks)
            st.t_first, st.t_last, st.max_block_span = float(t[0]), float(t[-1]), span
    for a in parsed.meta.get("annotations", []):
        session.add(Annotation(dataset_id=ds.id, t=float(a["t"]), code=int(a["code"]), label=str(a.get("label", ""))))
    await session.flush()
    return ds
