"""REST routes of the trajectory store and the recorder: thin, validate, call the repository (thesis 3.4.1, 3.4.5)."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.ext.asyncio import AsyncSession

from services.skill_learning import repository
from services.skill_learning.recorder import Recorder
from shared.errors import InvalidInput, StateConflict
from shared.schemas.numbers import Id, JsonFiniteFloat, JsonInt32, Offset
from shared.schemas.samples import ActivityAnnotation, RecordingStart, RecordingStatus, RecordingStop
from shared.store.models import Annotation, Dataset, Stream

router = APIRouter(prefix="/api")

MAX_IMPORT_BYTES = 512 * 1024**2


async def get_session(request: Request) -> AsyncIterator[AsyncSession]:
    async with request.app.state.sessions() as session, session.begin():
        yield session


def get_recorder(request: Request) -> Recorder:
    recorder: Recorder = request.app.state.recorder
    return recorder


# scope="function": the transaction ends (commits) before the response starts. FastAPI's default ends a
# yield dependency after the response is sent, so a client that read right after a 204 could miss the delete,
# and a commit that failed would follow a success answer.
SessionDep = Annotated[AsyncSession, Depends(get_session, scope="function")]
RecorderDep = Annotated[Recorder, Depends(get_recorder)]


class StreamPublic(BaseModel):
    key: str
    columns: list[str]
    count: int
    t_first: float | None
    t_last: float | None


class DatasetPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    program: str
    operator: str
    cell: str
    notes: str
    started: float
    ended: float | None
    status: str
    streams: list[StreamPublic] = Field(default_factory=list)


class AnnotationPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    dataset_id: int
    t: float
    code: int
    label: str


class AnnotationCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    t: JsonFiniteFloat = Field(description="s since the Unix epoch, when the activity began")
    code: JsonInt32 = Field(description="stored in an INTEGER column: 32 bits")
    label: str = Field(default="", max_length=200)


class SamplesPublic(BaseModel):
    stream: str
    columns: list[str]
    t: list[float]
    values: list[list[float]]
    count: int
    total: int = Field(description="samples in the range before decimation and paging")
    next_t0: float | None = Field(description="t0 of the next page; null on the last page")


def _dataset(ds: Dataset, streams: list[Stream] | None = None) -> DatasetPublic:
    body = DatasetPublic.model_validate(ds)
    body.streams = [
        StreamPublic(key=s.key, columns=list(s.columns), count=s.count, t_first=s.t_first, t_last=s.t_last)
        for s in streams or []
    ]
    return body


@router.get("/datasets", summary="Recorded data sets")
async def list_datasets(
    session: SessionDep, offset: Offset = 0, limit: Annotated[int, Query(ge=1, le=1000)] = 100
) -> dict[str, Any]:
    rows, count = await repository.list_datasets(session, offset=offset, limit=limit)
    return {"data": [_dataset(r).model_dump() for r in rows], "count": count}


@router.get("/datasets/{dataset_id}", summary="One data set with its streams")
async def get_dataset(session: SessionDep, dataset_id: Id) -> DatasetPublic:
    ds = await repository.get_dataset(session, dataset_id=dataset_id)
    return _dataset(ds, await repository.dataset_streams(session, dataset_id=dataset_id))


@router.delete("/datasets/{dataset_id}", status_code=204, summary="Delete a data set and its samples")
async def delete_dataset(session: SessionDep, recorder: RecorderDep, dataset_id: Id) -> Response:
    if recorder.is_recording(dataset_id):
        raise StateConflict(f"Data set {dataset_id} is being recorded; stop the recording first", field="dataset_id")
    await repository.delete_dataset(session, dataset_id=dataset_id)
    return Response(status_code=204)


@router.get("/datasets/{dataset_id}/samples/{stream}", summary="Samples of one stream in a time range")
async def samples(
    session: SessionDep,
    dataset_id: Id,
    stream: str,
    t0: Annotated[float | None, Query(allow_inf_nan=False, description="from, s since the Unix epoch")] = None,
    t1: Annotated[float | None, Query(allow_inf_nan=False, description="to, s since the Unix epoch")] = None,
    max_points: Annotated[int | None, Query(ge=2, le=100_000, description="decimate to at most this many")] = None,
    mode: Literal["stride", "minmax"] = "stride",
    limit: Annotated[int, Query(ge=1, le=100_000)] = 10_000,
) -> SamplesPublic:
    series = await repository.read_samples(
        session, dataset_id=dataset_id, stream=stream, t0=t0, t1=t1, max_points=max_points, mode=mode, limit=limit
    )
    return SamplesPublic(
        stream=series.stream,
        columns=series.columns,
        t=series.t.tolist(),
        values=series.values.tolist(),
        count=int(series.t.shape[0]),
        total=series.total,
        next_t0=series.next_t0,
    )


@router.get("/datasets/{dataset_id}/annotations", summary="Activity annotations of a data set")
async def list_annotations(session: SessionDep, dataset_id: Id) -> dict[str, Any]:
    rows = await repository.list_annotations(session, dataset_id=dataset_id)
    return {"data": [AnnotationPublic.model_validate(r).model_dump() for r in rows], "count": len(rows)}


@router.post("/datasets/{dataset_id}/annotations", status_code=201, summary="Annotate a data set afterwards")
async def add_annotation(session: SessionDep, dataset_id: Id, body: AnnotationCreate) -> AnnotationPublic:
    row = await repository.add_annotation(session, dataset_id=dataset_id, t=body.t, code=body.code, label=body.label)
    return AnnotationPublic.model_validate(row)


@router.get("/datasets/{dataset_id}/export", summary="Export as NPZ (whole data set) or CSV (one stream)")
async def export(
    session: SessionDep,
    dataset_id: Id,
    format: Literal["npz", "csv"] = "npz",
    stream: str | None = None,
) -> Response:
    ds = await repository.get_dataset(session, dataset_id=dataset_id)
    if format == "csv":
        if stream is None:
            raise InvalidInput("CSV export is per stream; name one with ?stream=", field="stream")
        text = await repository.export_csv(session, dataset_id=dataset_id, stream=stream)
        disposition = f'attachment; filename="dataset-{ds.id}-{stream}.csv"'
        return Response(text, media_type="text/csv", headers={"Content-Disposition": disposition})
    data = await repository.export_npz(session, dataset_id=dataset_id)
    disposition = f'attachment; filename="dataset-{ds.id}.npz"'
    return Response(data, media_type="application/octet-stream", headers={"Content-Disposition": disposition})


@router.post("/datasets/import", status_code=201, summary="Import an NPZ export (request body) as a new data set")
async def import_dataset(
    request: Request, session: SessionDep, name: Annotated[str | None, Query(min_length=1, max_length=200)] = None
) -> DatasetPublic:
    data = await request.body()
    if not data:
        raise InvalidInput("The request body is empty; send the NPZ file as the body", field="file")
    if len(data) > MAX_IMPORT_BYTES:
        raise InvalidInput(f"The file is larger than {MAX_IMPORT_BYTES} bytes", field="file", size=len(data))
    ds = await repository.import_npz(session, data=data, name=name)
    return _dataset(ds, await repository.dataset_streams(session, dataset_id=ds.id))


@router.get("/recording", summary="Whether a recording runs, into which data set")
async def recording(recorder: RecorderDep) -> RecordingStatus:
    return recorder.status()


@router.post("/recording/start", summary="Start recording into a new data set")
async def start_recording(recorder: RecorderDep, body: RecordingStart) -> RecordingStatus:
    return await recorder.start_recording(body)


@router.post("/recording/stop", summary="Stop the recording; waits until its samples are stored")
async def stop_recording(recorder: RecorderDep, body: RecordingStop | None = None) -> RecordingStatus:
    return await recorder.stop_recording((body or RecordingStop()).wait)


@router.post("/recording/activity", status_code=201, summary="Set the current activity (annotation)")
async def activity(recorder: RecorderDep, body: ActivityAnnotation) -> AnnotationPublic:
    row: Annotation = await recorder.annotate(body)
    return AnnotationPublic.model_validate(row)
