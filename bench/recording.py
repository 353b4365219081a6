"""``aramis bench recording``: recorder ingest rate for the full-rate cell, and a decimated plot read.

Prints (read by a program, keep the format)::

    ingest: <x>x real time lost <n>
    read: <ms> ms for 60 s decimated to 2000 points

Ingest: ``--seconds`` (default 10) of the full cell (:mod:`services.skill_learning.feed`:
four arms at the 3.5 ms controller cycle with joints, poses and force
readings at 1220 values/s, two masters at 1 kHz, grippers and foot switches)
are published on a private nats-server into the recording stream while a
recording is open; then the recorder starts and the time until the data
set is stored in SQLite is measured. ``<x>`` is recorded seconds per wall
second; ``lost`` is published samples minus stored samples. Publishing is not
timed (it is the gateway's work, not the recorder's). ``--master-forces``
adds the forces rendered on the masters at 1 kHz (not part of the full cell
above).

Read: 60 s of a master's 1 kHz pose stream written as the recorder writes
it (0.5 s blocks), then the best of five reads of the whole minute decimated
(min/max) to 2000 points through the repository, as a plot asks for it.
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from nats.js.api import StorageType
from sqlalchemy import insert

from services.skill_learning import feed
from services.skill_learning.recorder import Recorder
from services.skill_learning.repository import read_samples
from shared.bus import Bus, EmbeddedNats, _connect_client
from shared.db import engine_from_url, session_factory
from shared.schemas.samples import RecordingStart
from shared.store.blocks import encode_block
from shared.store.migrate import aupgrade
from shared.store.models import Dataset, SampleBlock, Stream


async def _ingest(root: Path, seconds: float, master_forces: bool) -> tuple[float, int]:
    url = f"sqlite+aiosqlite:///{root / 'ingest.sqlite3'}"
    await aupgrade(url)
    server = EmbeddedNats(root / "nats", root / "logs")
    await server.astart()
    engine = engine_from_url(url)
    try:
        nc = await _connect_client(server.url, name="bench", connect_timeout=5)
        bus = Bus(nc, url=server.url)
        recorder = Recorder(bus, session_factory(engine), storage=StorageType.FILE)
        await recorder.setup()
        messages = list(feed.cell_messages(seconds, feed=feed.CellFeed(master_forces=master_forces)))
        published = sum(len(m.stamps) for m in messages)
        await recorder.start_recording(RecordingStart(name="bench"))
        await feed.publish(bus, messages)
        while (await bus.js.stream_info(recorder.stream)).state.messages < len(messages):
            await asyncio.sleep(0.01)
        status = await recorder.stop_recording(wait=0)  # closes the data set at the stream's end
        assert status.dataset_id is not None
        t0 = time.perf_counter()
        task = asyncio.create_task(recorder.run())
        while recorder.is_recording(status.dataset_id):
            await asyncio.sleep(0.002)
        elapsed = time.perf_counter() - t0
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        stored = await recorder._stored_samples(status.dataset_id)
        await recorder.close()
        await bus.close()
        return seconds / elapsed, published - stored
    finally:
        await engine.dispose()
        await asyncio.to_thread(server.stop)


async def _read(root: Path) -> float:
    url = f"sqlite+aiosqlite:///{root / 'read.sqlite3'}"
    await aupgrade(url)
    engine = engine_from_url(url)
    sessions = session_factory(engine)
    rng = np.random.default_rng(0)
    start = 1.7e9
    t = start + np.arange(60_000, dtype=np.float64) * 1e-3
    values = np.column_stack(
        [np.sin(t - start + p) for p in rng.uniform(0, 6, size=3)] + [np.ones_like(t)] + [np.zeros((t.size, 4))]
    )
    try:
        async with sessions() as s, s.begin():
            ds = Dataset(name="read", started=start, status="complete")
            s.add(ds)
            await s.flush()
            st = Stream(dataset_id=ds.id, key="master.right.pose", columns=[f"c{i}" for i in range(8)], count=t.size)
            s.add(st)
            await s.flush()
            blocks = [
                {
                    "stream_id": st.id,
                    "t0": float(t[i]),
                    "t1": float(t[i + 499]),
                    "count": 500,
                    "seq_first": i,
                    "seq_last": i + 499,
                    "data": encode_block(t[i : i + 500], values[i : i + 500]),
                }
                for i in range(0, t.size, 500)
            ]
            await s.execute(insert(SampleBlock), blocks)
            st.t_first, st.t_last, st.max_block_span = float(t[0]), float(t[-1]), float(t[499] - t[0])
            dataset_id = ds.id
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            async with sessions() as s:
                series = await read_samples(
                    s,
                    dataset_id=dataset_id,
                    stream="master.right.pose",
                    t0=t[0],
                    t1=t[-1],
                    max_points=2000,
                    mode="minmax",
                )
            best = min(best, time.perf_counter() - t0)
            if series.total != t.size or series.t.shape[0] > 2000:
                raise RuntimeError("the read did not return the minute decimated to 2000 points")
        return best * 1e3
    finally:
        await engine.dispose()


async def _run(seconds: float, master_forces: bool) -> None:
    with tempfile.TemporaryDirectory(prefix="aramis-bench-recording-") as tmp:
        root = Path(tmp)
        ratio, lost = await _ingest(root, seconds, master_forces)
        print(f"ingest: {ratio:.1f}x real time lost {lost}")
        ms = await _read(root)
        print(f"read: {ms:.1f} ms for 60 s decimated to 2000 points")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aramis bench recording", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="recorded seconds of the cell")
    parser.add_argument("--master-forces", action="store_true", help="also record the masters' rendered forces")
    args = parser.parse_args(list(argv or []))
    asyncio.run(_run(args.seconds, args.master_forces))
    return 0
