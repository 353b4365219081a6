"""Crash test: kill -9 the recorder mid-recording, restart it, and find every published sample exactly once.

The recorder runs as the real service process (``python -m services.skill_learning``)
against a private nats-server with JetStream; the cell's traffic comes from
:mod:`services.skill_learning.feed` on the gateway's subjects. Every wait is on
a condition with a deadline.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from pathlib import Path

from sqlalchemy import func, select

from services.skill_learning import feed
from services.skill_learning.repository import dataset_streams, read_samples
from shared import topics
from shared.bus import Bus, CommsTimeout
from shared.db import engine_from_url, session_factory
from shared.schemas.samples import RecordingStart, RecordingStatus, RecordingStop
from shared.store.models import Stream

DEADLINE = 30.0
REPO = Path(__file__).resolve().parents[3]


async def _until(what: str, check: Callable[[], Awaitable[bool]]) -> None:
    end = time.monotonic() + DEADLINE
    while not await check():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        await asyncio.sleep(0.02)


def _start(env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("ab") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "services.skill_learning"], cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT
        )


async def test_kill_9_between_commits_loses_and_doubles_nothing(tmp_path: Path, gateway_bus: Bus) -> None:
    bus = gateway_bus
    db = tmp_path / "store.sqlite3"
    url = f"sqlite+aiosqlite:///{db}"
    env = dict(os.environ)
    env.update(
        ARAMIS_NATS_URL=bus.url,
        ARAMIS_DATA_DIR=str(tmp_path / "data"),
        ARAMIS_DATABASE_URL=url,
        ARAMIS_SKILL_LEARNING_PORT="0",
        ARAMIS_SKILL_LEARNING_COMMIT_INTERVAL="0.02",
        ARAMIS_SKILL_LEARNING_COMMIT_MAX="300",
        ARAMIS_LOG_LEVEL="WARNING",
    )
    log = tmp_path / "recorder.log"
    engine = engine_from_url(url)
    sessions = session_factory(engine)

    async def answering() -> bool:
        try:
            await bus.request_model(topics.RECORDING_STATUS, RecordingStop(), RecordingStatus, 0.5)
        except CommsTimeout:
            return False
        return True

    async def stored() -> int:
        async with sessions() as s:
            return int((await s.scalar(select(func.coalesce(func.sum(Stream.count), 0)))) or 0)

    proc = _start(env, log)
    try:
        await _until("the recorder to answer", answering)
        started = await bus.request_model(topics.RECORDING_START, RecordingStart(name="crash"), RecordingStatus, 5)
        assert started.ok, started.error
        messages = list(feed.cell_messages(3.0, seed=7))
        n = len(messages)
        total = sum(len(m.stamps) for m in messages)
        base = (await bus.js.stream_info(topics.RECORDING_STREAM)).state.last_seq

        await feed.publish(bus, messages[: n // 3])

        async def some_committed() -> bool:
            return await stored() > 0

        await _until("a first commit", some_committed)
        await feed.publish(bus, messages[n // 3 : 2 * n // 3])
        proc.send_signal(signal.SIGKILL)  # while it is still working through the second third
        assert proc.wait(timeout=DEADLINE) == -signal.SIGKILL
        at_kill = await stored()
        assert 0 < at_kill < total

        await feed.publish(bus, messages[2 * n // 3 :])  # published while no recorder runs

        async def stream_has_all() -> bool:
            return (await bus.js.stream_info(topics.RECORDING_STREAM)).state.last_seq >= base + n

        await _until("the stream to hold every message", stream_has_all)
        proc = _start(env, log)
        await _until("the restarted recorder to answer", answering)
        stopped = await bus.request_model(topics.RECORDING_STOP, RecordingStop(wait=DEADLINE), RecordingStatus, 40)
        assert stopped.ok, stopped.error
        assert stopped.samples == total, log.read_text()[-2000:]

        expected: dict[str, Counter[float]] = {}
        for m in messages:
            expected.setdefault(m.stream, Counter()).update(m.stamps)
        async with sessions() as s:
            assert stopped.dataset_id is not None
            got: dict[str, Counter[float]] = {}
            for st in await dataset_streams(s, dataset_id=stopped.dataset_id):
                series = await read_samples(s, dataset_id=stopped.dataset_id, stream=st.key, limit=10**9)
                got[st.key] = Counter(series.t.tolist())
        assert got == expected  # every sample, exactly once
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=DEADLINE)
        await engine.dispose()
