"""The recorder: from the recording stream into the trajectory store, losing nothing (thesis 3.4.1, 3.4.5).

"During operation, all parameters of the system (postures, forces, switch
states etc.) can be recorded" into a named data set, started from the online
GUI with "Write Data" (thesis 3.4.1). Here the gateway and haptics publish
their samples on plain NATS subjects; the JetStream stream
``topics.RECORDING_STREAM`` keeps them, and this recorder reads the stream
through a durable pull consumer and files the samples of a running recording
into sample blocks (:mod:`shared.store.blocks`).

How nothing is lost and nothing is stored twice:

* A data set is a range of the stream: the stream's last sequence number at
  start (``seq_start``, exclusive) and at stop (``seq_end``, inclusive), both
  written to the database when the request is served. Which message belongs
  to which data set is therefore a property of the stream, not of the moment
  the recorder happened to see it.
* The recorder collects messages and commits them every
  ``commit_interval`` seconds (or ``commit_max`` messages) in one transaction
  that also advances ``recorder_cursors.seq``, the last stream sequence it
  has handled. Only after the commit does it acknowledge (AckAll) the last
  message, so JetStream's ack floor never runs ahead of the database.
  One commit is in flight at a time, as a task, while the loop takes and
  parses the next messages into fresh buffers; it writes and acknowledges
  only the snapshot it took, and when it fails the rows taken since are
  dropped too (the consumer restarts from the cursor).
* On start, and after a failed commit, the recorder recreates its durable
  consumer to deliver from ``cursor + 1``. A crash between commit and ack
  therefore redelivers nothing already stored, and a crash before the commit
  redelivers everything not stored. (Keeping the old consumer would not do:
  an AckAll of a new message would acknowledge its pending redeliveries
  unseen; see docs/decisions/0012-recorder-resumes-from-its-cursor.md.)
  Within one run messages arrive in stream order, so a sequence at or below
  the last one seen is a redelivery and is skipped.
* The stream keeps messages by age and size (``max_age``, ``max_bytes``), not
  by interest, so recreating the consumer cannot drop a message; a recorder
  that stays down longer than the stream keeps messages loses the oldest,
  and says so in its log when it comes back.
* **Idle, it reads nothing.** A message belongs to no data set unless one is
  open, so while none is (started and not yet stored) the recorder sends no
  pull requests, and the start of a recording moves the cursor to its
  ``seq_start`` in the transaction that opens the data set, then recreates the
  consumer from there. The same holds at set-up: with no data set open, the
  cursor moves to the stream's last sequence instead of reading the backlog.
  Reading the cell's ~3900 messages a second only to skip them took 14.5 % of
  a core in this process and a share of nats-server's 20 % in an idle system
  (docs/decisions/0030-an-idle-system.md).
* A message that does not validate, or does not fit its stream's columns, is
  counted in ``rejected`` and logged; it cannot block the stream.

Publishers that need their last messages in a data set make sure the stream
holds them (a JetStream publish acknowledgement, or checking the stream's
last sequence) before they ask to stop: stop takes the stream's last sequence
at that moment.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from dataclasses import dataclass, field
from typing import Any

import nats.errors
import nats.js.errors
from nats.aio.msg import Msg
from nats.js.api import AckPolicy, ConsumerConfig, DeliverPolicy, RetentionPolicy, StorageType, StreamConfig
from sqlalchemy import insert, select, update
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.ext.asyncio import AsyncSession, async_sessionmaker

from shared import topics
from shared.bus import Bus
from shared.errors import StateConflict
from shared.schemas.samples import ActivityAnnotation, RecordingStart, RecordingStatus
from shared.store.blocks import encode_block
from shared.store.models import Annotation, Dataset, RecorderCursor, SampleBlock, Stream
from shared.store.streams import StreamBuffer, StreamKind, stream_of_subject

log = logging.getLogger(__name__)

_IDLE_FETCH = 0.1  # s the loop waits for messages before it looks at stop and the commit deadline again
_PULL_EXPIRES = 1.0  # s a pull request waits on the server for messages


@dataclass
class _OpenDataset:
    id: int
    name: str
    seq_start: int
    seq_end: int | None
    done: asyncio.Event = field(default_factory=asyncio.Event)


@dataclass
class _StreamState:
    dataset_id: int
    key: str
    buffer: StreamBuffer
    id: int | None = None
    count: int = 0
    t_first: float | None = None
    t_last: float | None = None
    max_block_span: float = 0.0


@dataclass
class _Snapshot:
    """What one commit writes: the rows up to stream sequence ``seen`` and the message to AckAll after it."""

    seen: int
    last: Msg | None
    finished: list[_OpenDataset]
    parts: list[tuple[_StreamState, StreamBuffer]]


@dataclass
class RecorderStats:
    received: int = 0
    duplicates: int = 0
    rejected: int = 0
    commits: int = 0
    samples: int = 0


class Recorder:
    """Reads the recording stream and writes running recordings to the store (see the module docstring)."""

    def __init__(
        self,
        bus: Bus,
        sessions: async_sessionmaker[AsyncSession],
        *,
        stream: str = topics.RECORDING_STREAM,
        consumer: str = "skill_learning_recorder",
        subjects: tuple[str, ...] = topics.RECORDING_SUBJECTS,
        cell: str = "",
        fetch_batch: int = 4000,
        commit_interval: float = 0.5,
        commit_max: int = 50_000,
        ack_wait: float = 60.0,
        max_age: float = 24 * 3600.0,
        max_bytes: int = 8 * 1024**3,
        storage: StorageType = StorageType.FILE,
    ) -> None:
        self.bus = bus
        self.sessions = sessions
        self.stream = stream
        self.consumer = consumer
        self.subjects = subjects
        self.cell = cell
        self.fetch_batch = fetch_batch
        self.commit_interval = commit_interval
        self.commit_max = commit_max
        self.ack_wait = ack_wait
        self.max_age = max_age
        self.max_bytes = max_bytes
        self.storage = storage
        self.stats = RecorderStats()
        self._lock = asyncio.Lock()
        self._open: dict[int, _OpenDataset] = {}
        self._streams: dict[tuple[int, str], _StreamState] = {}
        self._cursor = 0
        self._seen = 0
        self._last_msg: Msg | None = None
        self._pending = 0
        self._first_pending: float | None = None
        self._sub: Any = None
        self._inbox = ""
        self._arrived: list[Msg] = []
        self._arrival = asyncio.Event()
        self._owed = 0  # messages the open pull requests may still deliver
        self._subjects: dict[str, tuple[str, StreamKind] | None] = {}
        self._raw: dict[tuple[int, str], tuple[StreamKind, list[bytes], list[int]]] = {}
        self._writing: asyncio.Task[None] | None = None  # the commit in flight

    # --- set-up -----------------------------------------------------------------------------------------------------

    async def setup(self) -> None:
        """Create the stream if missing, load the open data sets and the cursor, and (re)create the consumer."""
        await self._ensure_stream()
        async with self.sessions() as session, session.begin():
            cursor = await session.get(RecorderCursor, self.consumer)
            if cursor is None:
                info = await self.bus.js.stream_info(self.stream)
                # A fresh store: nothing before now can belong to a data set, since none was started.
                cursor = RecorderCursor(consumer=self.consumer, seq=info.state.last_seq, updated=time.time())
                session.add(cursor)
            open_rows = [
                (ds, ds.seq_start)
                for ds in (await session.scalars(select(Dataset).where(Dataset.status == "recording"))).all()
                if ds.seq_start is not None
            ]
            if not open_rows:
                # nothing before now can belong to a data set: skip the backlog (module docstring)
                info = await self.bus.js.stream_info(self.stream)
                if info.state.last_seq > cursor.seq:
                    cursor.seq, cursor.updated = info.state.last_seq, time.time()
            self._cursor = self._seen = cursor.seq
            for ds, seq_start in open_rows:
                self._open[ds.id] = _OpenDataset(ds.id, ds.name, seq_start, ds.seq_end)
                for st in (await session.scalars(select(Stream).where(Stream.dataset_id == ds.id))).all():
                    self._streams[(ds.id, st.key)] = _StreamState(
                        ds.id,
                        st.key,
                        StreamBuffer(st.key, columns=tuple(st.columns)),
                        id=st.id,
                        count=st.count,
                        t_first=st.t_first,
                        t_last=st.t_last,
                        max_block_span=st.max_block_span,
                    )
        await self._reset_consumer()

    async def _ensure_stream(self) -> None:
        js = self.bus.js
        try:
            info = await js.stream_info(self.stream)
        except nats.js.errors.NotFoundError:
            await js.add_stream(
                StreamConfig(
                    name=self.stream,
                    subjects=list(self.subjects),
                    retention=RetentionPolicy.LIMITS,
                    storage=self.storage,
                    max_age=self.max_age,
                    max_bytes=self.max_bytes,
                )
            )
            log.info("created JetStream stream %s for %s", self.stream, ", ".join(self.subjects))
            return
        missing = [s for s in self.subjects if s not in (info.config.subjects or [])]
        if missing:
            log.warning("stream %s does not capture %s; adding them", self.stream, ", ".join(missing))
            config = info.config
            config.subjects = [*(config.subjects or []), *missing]
            await js.update_stream(config)

    async def _reset_consumer(self) -> None:
        """Deliver from ``cursor + 1`` on a fresh durable consumer (see the module docstring)."""
        js = self.bus.js
        await self._unsubscribe()
        with contextlib.suppress(nats.js.errors.NotFoundError):
            await js.delete_consumer(self.stream, self.consumer)
        info = await js.stream_info(self.stream)
        if info.state.messages and info.state.first_seq > self._cursor + 1:
            log.error(
                "stream %s no longer holds messages %d..%d (kept by age/size); they are lost",
                self.stream,
                self._cursor + 1,
                info.state.first_seq - 1,
            )
        await js.add_consumer(
            self.stream,
            ConsumerConfig(
                durable_name=self.consumer,
                deliver_policy=DeliverPolicy.BY_START_SEQUENCE,
                opt_start_seq=self._cursor + 1,
                ack_policy=AckPolicy.ALL,
                ack_wait=self.ack_wait,
                max_ack_pending=-1,
                max_waiting=16,
            ),
        )
        # Pull requests go out by hand and the messages land in a plain subscription: nats-py's fetch() awaits
        # each message with its own timeout task, which costs more than the rest of the recorder per message.
        inbox = self.bus.nc.new_inbox()
        sub = await self.bus.nc.subscribe(inbox, cb=self._on_delivery, pending_msgs_limit=-1)
        # All at once, with no await between: until here ``_sub`` is None and the loop neither pulls (a request
        # from the old inbox would have the new consumer deliver into nowhere, and a later AckAll would
        # acknowledge those messages unseen) nor takes what the old subscription left behind.
        self._inbox, self._sub = inbox, sub
        self._seen = self._cursor
        self._last_msg = None
        self._arrived = []
        self._owed = 0

    async def _unsubscribe(self) -> None:
        sub, self._sub = self._sub, None
        if sub is not None:
            with contextlib.suppress(Exception):
                await sub.unsubscribe()

    async def _on_delivery(self, msg: Msg) -> None:
        if not msg.data and msg.headers and msg.headers.get("Status"):
            # 404 no messages, 408 request expired, 409 consumer changed: this pull request is over, and the
            # server says how many of its messages it will not send; without that count, assume none is owed
            left = msg.headers.get("Nats-Pending-Messages", "")
            self._owed = max(0, self._owed - int(left)) if left.isdigit() else 0
            self._arrival.set()
            return
        self._arrived.append(msg)
        self._owed -= 1
        self._arrival.set()

    async def _request_more(self) -> None:
        body = json.dumps({"batch": self.fetch_batch, "expires": int(_PULL_EXPIRES * 1e9)}).encode()
        self._owed += self.fetch_batch
        await self.bus.nc.publish(f"$JS.API.CONSUMER.MSG.NEXT.{self.stream}.{self.consumer}", body, reply=self._inbox)

    # --- the loop ---------------------------------------------------------------------------------------------------

    async def run(self) -> None:
        """Consume until cancelled; commit what is pending before returning on cancel."""
        try:
            while True:
                await self._step()
        except asyncio.CancelledError:
            with contextlib.suppress(Exception):
                async with self._lock:
                    await self._commit()
            raise

    async def _step(self) -> None:
        await self._collect_commit()
        if self._sub is None:
            # a failed commit is recreating the consumer (see _reset_consumer)
            await asyncio.sleep(_IDLE_FETCH / 10)
            return
        if self._open and self._owed < self.fetch_batch:
            # a second request waits behind the one being served, so the server never idles between batches;
            # one consumer serves its requests in turn, so messages still arrive in stream order. With no data
            # set open nothing is pulled: start_recording moves the cursor past what came meanwhile.
            await self._request_more()
        if not self._arrived:
            now = time.monotonic()
            timeout = _IDLE_FETCH
            if self._first_pending is not None and self._writing is None:
                timeout = min(timeout, max(0.001, self._first_pending + self.commit_interval - now))
            self._arrival.clear()
            # asyncio.timeout, not wait_for: on Python 3.11 wait_for swallows a cancel that
            # arrives as the event is set, and with messages arriving all the time the
            # service's shutdown then waits for this loop forever
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(timeout):
                    await self._arrival.wait()
        async with self._lock:
            msgs, self._arrived = self._arrived, []
            self._take_all(msgs)
            self._parse()
            if self._writing is not None and self._pending >= self.commit_max:
                # the store is slower than the stream: wait for it rather than buffer without bound
                await self._collect_commit(wait=True)
            if self._writing is None and self._due():
                # written while the next messages are taken and parsed (zlib and sqlite run outside the GIL)
                self._writing = asyncio.create_task(self._write(self._snapshot()))

    async def _collect_commit(self, *, wait: bool = False) -> None:
        """Finish the commit in flight, if it is done (or ``wait``); its unexpected errors surface here."""
        task = self._writing
        if task is None or not (wait or task.done()):
            return
        try:
            await asyncio.shield(task)
        finally:
            if task.done():
                self._writing = None
        task.result()

    def _take_all(self, msgs: list[Msg]) -> None:
        seen = self._seen
        stats = self.stats
        ds: _OpenDataset | None = None
        for msg in msgs:
            seq = _stream_sequence(msg.reply)
            if seq <= seen:
                stats.duplicates += 1
                continue
            seen = seq
            self._last_msg = msg
            self._pending += 1
            stats.received += 1
            if ds is None or not (ds.seq_start < seq and (ds.seq_end is None or seq <= ds.seq_end)):
                for ds in self._open.values():
                    if ds.seq_start < seq and (ds.seq_end is None or seq <= ds.seq_end):
                        break
                else:
                    ds = None
                    continue
            subject = msg.subject
            try:
                found = self._subjects[subject]
            except KeyError:
                found = self._subjects[subject] = stream_of_subject(subject)
            if found is None:
                continue
            key, kind = found
            self._add(ds.id, key, kind, msg.data, seq)
        if self._first_pending is None and seen > self._seen:
            self._first_pending = time.monotonic()
        self._seen = seen

    def _add(self, dataset_id: int, key: str, kind: StreamKind, data: bytes, seq: int) -> None:
        raw = self._raw.get((dataset_id, key))
        if raw is None:
            raw = self._raw[(dataset_id, key)] = (kind, [], [])
        raw[1].append(data)
        raw[2].append(seq)

    def _parse(self) -> None:
        """Turn the raw messages of this round into rows, one validation call per stream."""
        for (dataset_id, key), (kind, data, seqs) in self._raw.items():
            state = self._streams.get((dataset_id, key))
            if state is None:
                state = self._streams[(dataset_id, key)] = _StreamState(dataset_id, key, StreamBuffer(key))
            for seq, exc in state.buffer.add_many(kind, data, seqs):
                self.stats.rejected += 1
                if self.stats.rejected <= 10 or self.stats.rejected % 1000 == 0:
                    log.warning("rejected sample %d on %s (%d so far): %s", seq, key, self.stats.rejected, exc.message)
        self._raw.clear()

    def _due(self) -> bool:
        if self._pending >= self.commit_max:
            return True
        if self._first_pending is not None and time.monotonic() - self._first_pending >= self.commit_interval:
            return True
        return any(ds.seq_end is not None and self._seen >= ds.seq_end for ds in self._open.values())

    async def _commit(self) -> None:
        """Write the buffered rows and the cursor in one transaction, then acknowledge (caller holds the lock)."""
        await self._collect_commit(wait=True)
        await self._write(self._snapshot())

    def _snapshot(self) -> _Snapshot:
        """Take what is buffered up to ``_seen`` out of the buffers, which go on filling from the next message."""
        seen = self._seen
        finished = [ds for ds in self._open.values() if ds.seq_end is not None and seen >= ds.seq_end]
        parts: list[tuple[_StreamState, StreamBuffer]] = []
        for state in self._streams.values():
            buf = state.buffer
            if buf.count:
                parts.append((state, buf))
                state.buffer = StreamBuffer(state.key, columns=buf.columns)
        last, self._last_msg = self._last_msg, None
        self._pending = 0
        self._first_pending = None
        return _Snapshot(seen, last, finished, parts)

    async def _write(self, snap: _Snapshot) -> None:
        """Commit a snapshot with the cursor at its last sequence, then AckAll its last message.

        On failure everything not committed is dropped, the rows taken since the snapshot too, and the consumer
        restarts from the cursor, so the store neither misses nor doubles a message.
        """
        seen, finished = snap.seen, snap.finished
        if seen == self._cursor and not finished and not snap.parts:
            return
        # on the loop: in a worker thread each numpy and zlib call would wait for the GIL behind the parsing
        encoded = _encode([buf for _, buf in snap.parts])
        updates: list[tuple[_StreamState, int, int, float, float, float]] = []
        try:
            # a handful of statements per commit, whatever the number of streams: each round trip to the
            # driver's thread costs a GIL hand-over while the loop is busy parsing
            async with self.sessions() as session, session.begin():
                created = {
                    id(state): Stream(
                        dataset_id=state.dataset_id, key=state.key, columns=list(buf.columns or ()), count=0
                    )
                    for state, buf in snap.parts
                    if state.id is None
                }
                if created:
                    session.add_all(created.values())
                    await session.flush()
                blocks: list[dict[str, Any]] = []
                for (state, buf), (n, t0, t1, data) in zip(snap.parts, encoded, strict=True):
                    stream_id = state.id if state.id is not None else created[id(state)].id
                    blocks.append(
                        {
                            "stream_id": stream_id,
                            "t0": t0,
                            "t1": t1,
                            "count": n,
                            "seq_first": buf.seq_first,
                            "seq_last": buf.seq_last,
                            "data": data,
                        }
                    )
                    updates.append((state, stream_id, n, t0, t1, t1 - t0))
                if blocks:
                    await session.execute(insert(SampleBlock), blocks)
                    await session.execute(
                        update(Stream),
                        [
                            {
                                "id": stream_id,
                                "count": state.count + n,
                                "t_first": t0 if state.t_first is None else min(state.t_first, t0),
                                "t_last": t1 if state.t_last is None else max(state.t_last, t1),
                                "max_block_span": max(state.max_block_span, span),
                            }
                            for state, stream_id, n, t0, t1, span in updates
                        ],
                    )
                await session.execute(
                    update(RecorderCursor)
                    .where(RecorderCursor.consumer == self.consumer)
                    .values(seq=seen, updated=time.time())
                )
                for ds in finished:
                    await session.execute(update(Dataset).where(Dataset.id == ds.id).values(status="complete"))
        except (SQLAlchemyError, OSError) as exc:
            log.error(
                "commit of samples up to stream sequence %d failed, re-reading from %d: %s", seen, self._cursor, exc
            )
            self._rollback()
            await self._reset_consumer()
            return
        for state, stream_id, n, t0, t1, span in updates:
            state.id = stream_id
            state.count += n
            state.t_first = t0 if state.t_first is None else min(state.t_first, t0)
            state.t_last = t1 if state.t_last is None else max(state.t_last, t1)
            state.max_block_span = max(state.max_block_span, span)
            self.stats.samples += n
        self.stats.commits += 1
        self._cursor = seen
        if snap.last is not None:
            with contextlib.suppress(nats.errors.Error):
                await snap.last.ack()
        for ds in finished:
            ds.done.set()
            del self._open[ds.id]
            for key in [k for k in self._streams if k[0] == ds.id]:
                del self._streams[key]

    def _rollback(self) -> None:
        for key, state in list(self._streams.items()):
            state.buffer.clear()
            if state.id is None:
                del self._streams[key]
        self._raw.clear()
        self._pending = 0
        self._first_pending = None

    async def flush(self) -> None:
        """Commit what is buffered now (tests and shutdown)."""
        async with self._lock:
            await self._commit()

    # --- requests ---------------------------------------------------------------------------------------------------

    def _active(self) -> _OpenDataset | None:
        for ds in self._open.values():
            if ds.seq_end is None:
                return ds
        return None

    async def start_recording(self, request: RecordingStart) -> RecordingStatus:
        """Open a data set that takes every message the stream gets from now on (409 while one runs)."""
        async with self._lock:
            active = self._active()
            if active is not None:
                raise StateConflict(
                    f"Recording {active.name!r} is running; stop it first", field="name", dataset_id=active.id
                )
            info = await self.bus.js.stream_info(self.stream)
            seq_start = info.state.last_seq
            # Idle (no data set open, none still being stored): nothing up to seq_start belongs to a data set,
            # so the cursor moves there with the new data set's row, once the commit in flight is in.
            skip = not self._open
            if skip:
                await self._collect_commit(wait=True)
                skip = not self._open and seq_start > self._cursor
            try:
                async with self.sessions() as session, session.begin():
                    if skip:
                        await session.execute(
                            update(RecorderCursor)
                            .where(RecorderCursor.consumer == self.consumer)
                            .values(seq=seq_start, updated=time.time())
                        )
                    row = Dataset(
                        name=request.name,
                        program=request.program,
                        operator=request.operator,
                        cell=self.cell,
                        notes=request.notes,
                        started=time.time(),
                        status="recording",
                        seq_start=seq_start,
                    )
                    session.add(row)
                    await session.flush()
                    dataset_id = row.id
            except IntegrityError as exc:
                raise StateConflict(
                    f"A data set named {request.name!r} exists already", field="name", value=request.name
                ) from exc
            if skip:
                self._cursor = seq_start
                self._pending, self._first_pending = 0, None
                await self._reset_consumer()
            self._open[dataset_id] = _OpenDataset(dataset_id, request.name, seq_start, None)
            log.info("recording %r (data set %d) from stream sequence %d", request.name, dataset_id, seq_start + 1)
        return self.status()

    async def stop_recording(self, wait: float = 10.0) -> RecordingStatus:
        """Close the running data set at the stream's last sequence; wait up to ``wait`` s until it is stored."""
        async with self._lock:
            active = self._active()
            if active is None:
                raise StateConflict("No recording is running", field="recording")
            info = await self.bus.js.stream_info(self.stream)
            active.seq_end = info.state.last_seq
            async with self.sessions() as session, session.begin():
                await session.execute(
                    update(Dataset).where(Dataset.id == active.id).values(ended=time.time(), seq_end=active.seq_end)
                )
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(active.done.wait(), timeout=wait)
        status = self.status()
        status.dataset_id, status.name = active.id, active.name
        status.samples = await self._stored_samples(active.id)
        return status

    async def annotate(self, annotation: ActivityAnnotation) -> Annotation:
        """Store the current activity in the running data set (thesis 3.4.1; 409 when none runs)."""
        active = self._active()
        if active is None:
            raise StateConflict("No recording is running to annotate", field="recording")
        async with self.sessions() as session, session.begin():
            row = Annotation(
                dataset_id=active.id,
                t=annotation.stamp if annotation.stamp is not None else time.time(),
                code=annotation.code,
                label=annotation.label,
            )
            session.add(row)
        return row

    def status(self) -> RecordingStatus:
        active = self._active()
        if active is None:
            return RecordingStatus(recording=False)
        samples = sum(s.count for s in self._streams.values() if s.dataset_id == active.id)
        return RecordingStatus(recording=True, dataset_id=active.id, name=active.name, samples=samples)

    async def _stored_samples(self, dataset_id: int) -> int:
        async with self.sessions() as session:
            counts = await session.scalars(select(Stream.count).where(Stream.dataset_id == dataset_id))
            return int(sum(counts.all()))

    def is_recording(self, dataset_id: int) -> bool:
        """Whether ``dataset_id`` is still being written (running, or stopped with samples not yet stored)."""
        return dataset_id in self._open

    async def close(self) -> None:
        await self._unsubscribe()


def _encode(buffers: list[StreamBuffer]) -> list[tuple[int, float, float, bytes]]:
    """``(count, t0, t1, block)`` per buffer."""
    out = []
    for buf in buffers:
        t, values = buf.arrays()
        out.append((int(t.shape[0]), float(t.min()), float(t.max()), encode_block(t, values)))
    return out


def _stream_sequence(reply: str) -> int:
    """The stream sequence in a JetStream delivery's reply subject (ADR-15 v1 and v2 forms).

    ``$JS.ACK.<stream>.<consumer>.<delivered>.<sseq>.<cseq>.<ts>.<pending>`` or
    ``$JS.ACK.<domain>.<account hash>.<stream>.<consumer>.<delivered>.<sseq>...``.
    """
    tokens = reply.split(".")
    if len(tokens) == 9:
        return int(tokens[5])
    if len(tokens) >= 12:
        return int(tokens[7])
    raise ValueError(f"not a JetStream delivery reply subject: {reply!r}")
