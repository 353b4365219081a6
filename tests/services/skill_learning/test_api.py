"""Recording through the service and reading it back over REST, on SQLite and PostgreSQL (thesis 3.4.1, 3.4.5)."""

from __future__ import annotations

import asyncio
import contextlib
import io
import time
from collections import Counter
from pathlib import Path

import nats.js.errors
import numpy as np
import pytest
from sqlalchemy.exc import OperationalError

from services.skill_learning import feed
from services.skill_learning.main import create_app
from services.skill_learning.recorder import Recorder
from services.skill_learning.settings import SkillLearningSettings
from shared import topics
from shared.bus import Bus, EmbeddedNats
from shared.schemas.health import ServiceHealth
from shared.schemas.samples import RecordingStart, RecordingStatus, RecordingStop
from shared.store.models import RecorderCursor
from tests.services.skill_learning.conftest import Service

DEADLINE = 20.0


async def _stream_holds(service: Service, last_seq: int) -> None:
    end = time.monotonic() + DEADLINE
    while (await service.bus.js.stream_info(topics.RECORDING_STREAM)).state.last_seq < last_seq:
        assert time.monotonic() < end, "the stream never got every published message"
        await asyncio.sleep(0.01)


async def _record(service: Service, name: str, seconds: float) -> tuple[int, list[feed.FeedMessage]]:
    c = service.client
    r = await c.post("/api/recording/start", json={"name": name, "program": "2 arms: manual", "operator": "op"})
    assert r.status_code == 200, r.text
    before = (await service.bus.js.stream_info(topics.RECORDING_STREAM)).state.last_seq
    messages = list(feed.cell_messages(seconds, feed=feed.CellFeed(arms=("arm1", "arm2"), masters=("right",))))
    await feed.publish(service.bus, messages[: len(messages) // 2])
    r = await c.post("/api/recording/activity", json={"code": 3, "label": "knot"})
    assert r.status_code == 201, r.text
    await feed.publish(service.bus, messages[len(messages) // 2 :])
    await _stream_holds(service, before + len(messages))
    r = await c.post("/api/recording/stop", json={"wait": DEADLINE})
    assert r.status_code == 200, r.text
    status = RecordingStatus.model_validate(r.json())
    assert not status.recording and status.dataset_id is not None
    assert status.samples == sum(len(m.stamps) for m in messages)
    return status.dataset_id, messages


async def test_record_then_read_decimate_annotate_export_import_delete(service: Service) -> None:
    c = service.client
    ds_id, messages = await _record(service, "demo 1", 1.0)
    expected = Counter()
    for m in messages:
        expected[m.stream] += len(m.stamps)

    body = (await c.get(f"/api/datasets/{ds_id}")).json()
    assert body["name"] == "demo 1" and body["program"] == "2 arms: manual" and body["status"] == "complete"
    assert {s["key"]: s["count"] for s in body["streams"]} == dict(expected)
    listing = (await c.get("/api/datasets")).json()
    assert listing["count"] == 1 and listing["data"][0]["id"] == ds_id

    # one stream in full, checked against what was published
    js = [m for m in messages if m.stream == "arm.arm1.measured_js"]
    r = (await c.get(f"/api/datasets/{ds_id}/samples/arm.arm1.measured_js")).json()
    assert r["t"] == [m.stamps[0] for m in js]
    assert r["columns"][:2] == ["setpoint_0", "setpoint_1"] and r["columns"][-1] == "jaw"
    first = feed.ArmJointSample.model_validate_json(js[0].payload)
    assert r["values"][0] == [*first.setpoint, *first.measured, *first.instrument, first.jaw]

    # a time range is inclusive at both ends
    t0, t1 = js[10].stamps[0], js[20].stamps[0]
    r = (await c.get(f"/api/datasets/{ds_id}/samples/arm.arm1.measured_js", params={"t0": t0, "t1": t1})).json()
    assert r["count"] == 11 and r["t"][0] == t0 and r["t"][-1] == t1

    # decimated for a plot, and paged
    url = f"/api/datasets/{ds_id}/samples/master.right.pose"
    r = (await c.get(url, params={"max_points": 100, "mode": "minmax"})).json()
    assert r["count"] <= 100 and r["total"] == expected["master.right.pose"] and r["next_t0"] is None
    page = (await c.get(url, params={"limit": 300})).json()
    assert page["count"] == 300 and page["next_t0"] is not None
    rest = (await c.get(url, params={"t0": page["next_t0"]})).json()
    assert page["count"] + rest["count"] == expected["master.right.pose"]

    # forces: several readings per message, all kept
    cf = (await c.get(f"/api/datasets/{ds_id}/samples/arm.arm2.measured_cf")).json()
    assert cf["t"] == [s for m in messages if m.stream == "arm.arm2.measured_cf" for s in m.stamps]

    # annotations: the one set during recording, one added afterwards
    r = await c.post(f"/api/datasets/{ds_id}/annotations", json={"t": js[5].stamps[0], "code": 1, "label": "reach"})
    assert r.status_code == 201
    notes = (await c.get(f"/api/datasets/{ds_id}/annotations")).json()
    assert [(a["code"], a["label"]) for a in notes["data"]] == [(1, "reach"), (3, "knot")]

    # CSV of one stream
    csv = await c.get(f"/api/datasets/{ds_id}/export", params={"format": "csv", "stream": "arm.arm1.state"})
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    header, *rows = csv.text.splitlines()
    assert header == "t,state,is_homed,is_busy" and len(rows) == 1
    # full precision: the text parses back to exactly the published numbers
    assert [float(x) for x in rows[0].split(",")] == [messages[0].stamps[0], 1.0, 1.0, 0.0]
    # NPZ of the whole data set, imported back under another name
    npz = await c.get(f"/api/datasets/{ds_id}/export")
    archive = np.load(io.BytesIO(npz.content), allow_pickle=False)
    assert archive["master.right.pose/values"].shape == (expected["master.right.pose"], 8)
    r = await c.post("/api/datasets/import", params={"name": "demo 1 copy"}, content=npz.content)
    assert r.status_code == 201, r.text
    copy_id = r.json()["id"]
    assert {s["key"]: s["count"] for s in r.json()["streams"]} == dict(expected)
    a = (await c.get(f"/api/datasets/{ds_id}/samples/arm.arm1.measured_cp")).json()
    b = (await c.get(f"/api/datasets/{copy_id}/samples/arm.arm1.measured_cp")).json()
    assert a["t"] == b["t"] and a["values"] == b["values"]
    assert len((await c.get(f"/api/datasets/{copy_id}/annotations")).json()["data"]) == 2

    # delete
    assert (await c.delete(f"/api/datasets/{copy_id}")).status_code == 204
    assert (await c.get(f"/api/datasets/{copy_id}")).status_code == 404
    assert (await c.get("/api/datasets")).json()["count"] == 1


async def test_bad_input_is_a_4xx_naming_the_field_and_leaves_nothing(service: Service) -> None:
    c = service.client
    ds_id, _ = await _record(service, "demo 2", 0.3)
    r = await c.get("/api/datasets/999")
    assert r.status_code == 404 and r.json()["field"] == "dataset_id"
    r = await c.get("/api/datasets/999/samples/arm.arm1.measured_js")
    assert r.status_code == 404 and r.json()["field"] == "dataset_id"
    r = await c.get(f"/api/datasets/{ds_id}/samples/arm.arm1.measured_js", params={"t0": 10.0, "t1": 5.0})
    assert r.status_code == 422 and r.json()["field"] == "t1"
    r = await c.get(f"/api/datasets/{ds_id}/samples/nonsense")
    assert r.status_code == 422 and r.json()["field"] == "stream"
    r = await c.get(f"/api/datasets/{ds_id}/samples/arm.arm9.measured_js")
    assert r.status_code == 404 and r.json()["field"] == "stream"
    r = await c.get(f"/api/datasets/{ds_id}/samples/arm.arm1.measured_js", params={"max_points": 1})
    assert r.status_code == 422 and "max_points" in r.text
    r = await c.get(f"/api/datasets/{ds_id}/export", params={"format": "csv"})
    assert r.status_code == 422 and r.json()["field"] == "stream"
    r = await c.post("/api/recording/stop", json={})
    assert r.status_code == 409
    r = await c.post("/api/recording/activity", json={"code": 1})
    assert r.status_code == 409
    r = await c.post("/api/recording/start", json={"name": "demo 2"})
    assert r.status_code == 409 and r.json()["field"] == "name"
    r = await c.post("/api/recording/start", json={"name": ""})
    assert r.status_code == 422

    # malformed imports: not a zip, a zip without meta, a stream whose arrays lie about their shape
    good = (await c.get(f"/api/datasets/{ds_id}/export")).content
    archive = dict(np.load(io.BytesIO(good), allow_pickle=False))
    archive["arm.arm1.measured_js/values"] = archive["arm.arm1.measured_js/values"][:, :3]
    lying = io.BytesIO()
    np.savez(lying, **archive)
    no_meta = io.BytesIO()
    np.savez(no_meta, x=np.zeros(3))
    for content, field in [
        (b"not a file", "file"),
        (b"", "file"),
        (no_meta.getvalue(), "file"),
        (lying.getvalue(), "file.arm.arm1.measured_js/values"),
    ]:
        r = await c.post("/api/datasets/import", params={"name": "broken"}, content=content)
        assert r.status_code == 422 and r.json()["field"] == field, r.text
    r = await c.post("/api/datasets/import", content=good)  # the name inside the file is taken
    assert r.status_code == 409 and r.json()["field"] == "name"
    listing = (await c.get("/api/datasets")).json()
    assert [d["name"] for d in listing["data"]] == ["demo 2"]


async def test_the_gateway_starts_and_stops_recording_over_nats(service: Service) -> None:
    bus = service.bus
    status = await bus.request_model(topics.RECORDING_START, RecordingStart(name="online"), RecordingStatus, 5)
    assert status.ok and status.recording and status.name == "online"
    again = await bus.request_model(topics.RECORDING_START, RecordingStart(name="other"), RecordingStatus, 5)
    assert not again.ok and "running" in (again.error or "")
    messages = list(feed.cell_messages(0.2, feed=feed.CellFeed(arms=("arm1",), masters=())))
    before = status.dataset_id
    # The stream stores what the server received a moment later, so the count
    # to wait for comes from before the publish, not from the stream after it.
    last_seq = (await bus.js.stream_info(topics.RECORDING_STREAM)).state.last_seq
    await feed.publish(bus, messages)
    await _stream_holds(service, last_seq + len(messages))
    stopped = await bus.request_model(topics.RECORDING_STOP, RecordingStop(wait=10), RecordingStatus, 15)
    assert stopped.ok and not stopped.recording and stopped.dataset_id == before
    assert stopped.samples == sum(len(m.stamps) for m in messages)
    nothing = await bus.request_model(topics.RECORDING_STOP, RecordingStop(), RecordingStatus, 5)
    assert not nothing.ok and "No recording" in (nothing.error or "")


async def test_an_idle_recorder_reads_nothing_and_the_next_recording_gets_exactly_its_samples(
    service: Service,
) -> None:
    bus, c = service.bus, service.client
    recorder: Recorder = service.app.state.recorder
    durable = service.settings.skill_learning_consumer

    async def delivered() -> int:
        info = await bus.js.consumer_info(topics.RECORDING_STREAM, durable)
        return int(info.delivered.stream_seq or 0) if info.delivered is not None else 0

    # The cell publishes while nothing records: the stream keeps it, the recorder is not sent any of it.
    cell = feed.CellFeed(arms=("arm1", "arm2"), masters=("right",))
    idle = list(feed.cell_messages(0.3, feed=cell))
    first = (await bus.js.stream_info(topics.RECORDING_STREAM)).state.last_seq
    await feed.publish(bus, idle)
    await _stream_holds(service, first + len(idle))
    received = recorder.stats.received
    for _ in range(3):  # three of the recorder's idle rounds (0.1 s each) go by
        await asyncio.sleep(0.15)
        assert await delivered() <= first, "the idle recorder was sent messages no data set takes"
    assert recorder.stats.received == received
    # A recording after the idle traffic holds its own samples, none of the idle ones, none twice.
    dataset_id, messages = await _record(service, "after idle", 0.2)
    body = (await c.get(f"/api/datasets/{dataset_id}")).json()
    expected: Counter[str] = Counter()
    for m in messages:
        expected[m.stream] += len(m.stamps)
    assert body["status"] == "complete" and {s["key"]: s["count"] for s in body["streams"]} == dict(expected)
    assert await delivered() > first + len(idle), "the recording's samples were read from the stream"
    assert recorder.stats.duplicates == 0


async def test_a_recorder_set_up_with_no_data_set_open_starts_past_the_backlog(service: Service) -> None:
    """Set-up moves a stored cursor that lags the stream to its end when no data set is open (nothing read)."""
    bus = service.bus
    sessions = service.app.state.sessions
    other = "skill_learning_recorder_restarted"
    async with sessions() as session, session.begin():
        session.add(RecorderCursor(consumer=other, seq=0, updated=time.time()))
    backlog = list(feed.cell_messages(0.2, feed=feed.CellFeed(arms=("arm1",), masters=())))
    first = (await bus.js.stream_info(topics.RECORDING_STREAM)).state.last_seq
    await feed.publish(bus, backlog)
    await _stream_holds(service, first + len(backlog))
    last = (await bus.js.stream_info(topics.RECORDING_STREAM)).state.last_seq
    recorder = Recorder(bus, sessions, consumer=other)
    try:
        await recorder.setup()
        async with sessions() as session:
            cursor = await session.get(RecorderCursor, other)
        assert cursor is not None and cursor.seq >= last > 0
        info = await bus.js.consumer_info(topics.RECORDING_STREAM, other)
        assert info.config.opt_start_seq == cursor.seq + 1  # the backlog is not delivered
    finally:
        await recorder.close()
        with contextlib.suppress(nats.js.errors.NotFoundError):
            await bus.js.delete_consumer(topics.RECORDING_STREAM, other)


async def test_failed_commits_acknowledge_nothing_and_are_read_again_exactly_once(service: Service) -> None:
    c = service.client
    recorder = service.app.state.recorder
    r = await c.post("/api/recording/start", json={"name": "flaky store"})
    assert r.status_code == 200, r.text
    before = (await service.bus.js.stream_info(topics.RECORDING_STREAM)).state.last_seq
    real = recorder.sessions
    failures = 0

    def broken() -> object:
        nonlocal failures
        failures += 1
        raise OperationalError("INSERT INTO sample_blocks", {}, OSError("disk I/O error"))

    recorder.sessions = broken
    messages = list(feed.cell_messages(0.5, feed=feed.CellFeed(arms=("arm1",), masters=("right",))))
    try:
        await feed.publish(service.bus, messages[: len(messages) // 2])
        await _stream_holds(service, before + len(messages) // 2)
        end = time.monotonic() + DEADLINE
        while failures < 3:
            assert time.monotonic() < end, "the recorder never tried to commit"
            await asyncio.sleep(0.01)
        # each failure recreates the consumer: ask until one is there
        durable = service.settings.skill_learning_consumer
        while True:
            with contextlib.suppress(nats.js.errors.NotFoundError):
                consumer = await service.bus.js.consumer_info(topics.RECORDING_STREAM, durable)
                break
            assert time.monotonic() < end, "the recorder's consumer never came back"
            await asyncio.sleep(0.01)
        assert consumer.ack_floor is not None and (consumer.ack_floor.stream_seq or 0) <= before
    finally:
        recorder.sessions = real
    await feed.publish(service.bus, messages[len(messages) // 2 :])
    await _stream_holds(service, before + len(messages))
    r = await c.post("/api/recording/stop", json={"wait": DEADLINE})
    assert r.status_code == 200, r.text
    status = RecordingStatus.model_validate(r.json())
    assert status.samples == sum(len(m.stamps) for m in messages)
    expected: Counter[str] = Counter()
    for m in messages:
        expected[m.stream] += len(m.stamps)
    body = (await c.get(f"/api/datasets/{status.dataset_id}")).json()
    assert body["status"] == "complete" and {s["key"]: s["count"] for s in body["streams"]} == dict(expected)


async def test_a_dead_recorder_shows_in_the_service_health(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, embedded_nats: EmbeddedNats
) -> None:
    """A recorder loop that died must not leave the service reporting 'ok'."""

    async def broken_run(self: Recorder) -> None:
        raise RuntimeError("store unreachable")

    monkeypatch.setattr(Recorder, "run", broken_run)
    settings = SkillLearningSettings(
        data_dir=tmp_path, nats_url=embedded_nats.url, database_url=f"sqlite+aiosqlite:///{tmp_path / 's.sqlite3'}"
    )
    app = create_app(settings)
    beats: asyncio.Queue[ServiceHealth] = asyncio.Queue()
    async with app.router.lifespan_context(app):
        bus: Bus = app.state.bus

        async def collect(beat: ServiceHealth) -> None:
            await beats.put(beat)

        await bus.subscribe_model(topics.health("skill_learning"), ServiceHealth, collect)
        await bus.barrier()
        async with asyncio.timeout(10):
            while True:
                beat = await beats.get()
                if beat.status != "ok":
                    break
    assert "store unreachable" in beat.status


async def test_the_service_stops_while_the_cell_keeps_publishing(
    tmp_path: Path, embedded_nats: EmbeddedNats, gateway_bus: Bus
) -> None:
    """A cancel that arrives as messages do must end the recorder (asyncio.wait_for lost it on 3.11)."""
    settings = SkillLearningSettings(
        data_dir=tmp_path / "data",
        nats_url=embedded_nats.url,
        database_url=f"sqlite+aiosqlite:///{tmp_path / 'store.db'}",
        skill_learning_commit_interval=0.05,
    )
    messages = list(feed.cell_messages(3.0))
    for attempt in range(3):
        app = create_app(settings)
        publishing = asyncio.create_task(feed.publish(gateway_bus, messages, realtime=True))
        try:
            async with app.router.lifespan_context(app):
                await asyncio.sleep(0.5)  # the recorder is consuming the stream the cell fills
            # leaving the context stopped the service while messages kept arriving
        finally:
            publishing.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await publishing
        assert app.state.recorder is not None, f"attempt {attempt}: the service never started"


async def test_the_service_serves_the_built_in_knot_task_once(service: Service) -> None:
    from services.skill_learning.core.builtin_tasks import KNOT_NAME

    r = await service.client.get("/api/tasks")
    assert r.status_code == 200, r.text
    names = [t["name"] for t in r.json()["data"]]
    assert names.count(KNOT_NAME) == 1
    # a second start of the service on the same store seeds nothing new
    app = create_app(service.settings)
    async with app.router.lifespan_context(app):
        pass
    r = await service.client.get("/api/tasks")
    assert [t["name"] for t in r.json()["data"]].count(KNOT_NAME) == 1
    # and it is read-only: neither deleted nor replaced
    (knot,) = [t for t in r.json()["data"] if t["name"] == KNOT_NAME]
    assert knot["builtin"] == "knot"
    r = await service.client.delete(f"/api/tasks/{knot['id']}")
    assert r.status_code == 409 and "built-in" in r.json()["message"], r.text
    body = {k: v for k, v in knot.items() if k not in {"id", "created", "builtin"}}
    r = await service.client.put(f"/api/tasks/{knot['id']}", json={**body, "description": "edited"})
    assert r.status_code == 409, r.text
    assert (await service.client.get(f"/api/tasks/{knot['id']}")).json() == knot


async def test_the_service_serves_the_demonstration_routes(service: Service) -> None:
    r = await service.client.get("/api/demonstrations/999999")
    assert r.status_code == 404, r.text
    tasks = (await service.client.get("/api/tasks")).json()["data"]
    r = await service.client.get(f"/api/tasks/{tasks[0]['id']}/knowledge")
    assert r.status_code == 200, r.text
