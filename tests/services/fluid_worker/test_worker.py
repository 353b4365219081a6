"""The fluid worker on a real NATS server: protocol order, the queue group, bad requests, a dying process."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import time
import uuid
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.fluid_worker.handlers import FluidWorker, Job, run_job, solve
from services.fluid_worker.main import running_worker
from services.fluid_worker.settings import FluidWorkerSettings
from shared import topics
from shared.bus import Bus, _connect_client
from shared.errors import CommsTimeout, HardwareError, InvalidInput
from shared.fluid_client import request_generalize
from shared.schemas.fluid import FLUID_REPLY, FluidError, FluidProgress, FluidResult, GeneralizeRequest
from shared.schemas.health import ServiceHealth

GATE_ENV = "ARAMIS_TEST_FLUID_GATE"
DIE_AT_X = 12345.0


# --- jobs the pool processes run instead of run_job (module level: they are pickled by name) -------------------------


def gated_job(job_id: int, request_json: str, interval: float) -> dict[str, Any]:
    """run_job, once the file named by $ARAMIS_TEST_FLUID_GATE exists (the test decides when a request may finish)."""
    gate = Path(os.environ[GATE_ENV])
    deadline = time.monotonic() + 30.0
    while not gate.exists():
        if time.monotonic() > deadline:
            raise RuntimeError("the test never opened the gate")
        time.sleep(0.005)
    return run_job(job_id, request_json, interval)


def dying_job(job_id: int, request_json: str, interval: float) -> dict[str, Any]:
    """run_job, except that a request starting at x = DIE_AT_X kills the pool process."""
    if json.loads(request_json)["start"][0] == DIE_AT_X:
        os._exit(3)
    return run_job(job_id, request_json, interval)


# --- helpers ---------------------------------------------------------------------------------------------------------


def demo(n: int = 25, duration: float = 1.0) -> GeneralizeRequest:
    """A quarter circle of radius 0.05 m in ``duration`` s, starting 5 mm beside its own start."""
    t = [duration * i / (n - 1) for i in range(n)]
    xy = [(0.05 * math.cos(0.5 * math.pi * s / duration), 0.05 * math.sin(0.5 * math.pi * s / duration)) for s in t]
    return GeneralizeRequest(t=t, xy=xy, start=(0.045, 0.0), grid=50)


@pytest.fixture
def subject() -> str:
    # A subject of its own: the test server may be shared with other runs that start fluid workers.
    return f"{topics.FLUID_GENERALIZE}.test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
async def bus(nats_url: str) -> AsyncIterator[Bus]:
    nc = await _connect_client(nats_url, name="test-fluid-requester", connect_timeout=5)
    b = Bus(nc, url=nats_url)
    try:
        yield b
    finally:
        await b.close()


WorkerFactory = Callable[..., AbstractAsyncContextManager[FluidWorker]]


@pytest.fixture
def worker(nats_url: str, subject: str) -> WorkerFactory:
    """``async with worker(job=...) as w``: a worker with a NATS connection of its own, like a service instance."""

    @asynccontextmanager
    async def make(*, job: Job = run_job, processes: int = 1, backlog: int = 0) -> AsyncIterator[FluidWorker]:
        nc = await _connect_client(nats_url, name="test-fluid-worker", connect_timeout=5)
        b = Bus(nc, url=nats_url)
        w = FluidWorker(b, processes=processes, backlog=backlog, job=job, subject=subject, progress_interval=0.0)
        try:
            await w.start()
            await b.barrier()
            yield w
        finally:
            await w.close(grace=5.0)
            await b.close()

    return make


async def send(bus: Bus, subject: str, payload: bytes) -> asyncio.Queue[Any]:
    """Publish a raw request; its replies (parsed, or the raw message for a status) land in the returned queue."""
    inbox = bus.nc.new_inbox()
    replies: asyncio.Queue[Any] = asyncio.Queue()

    async def on_reply(msg: Any) -> None:
        if msg.headers and msg.headers.get("Status"):
            await replies.put(msg)
        else:
            await replies.put(FLUID_REPLY.validate_json(msg.data))

    await bus.nc.subscribe(inbox, cb=on_reply)
    await bus.nc.publish(subject, payload, reply=inbox)
    return replies


async def until_last(replies: asyncio.Queue[Any], timeout: float = 20.0) -> list[Any]:
    """Every reply up to and including the result or error."""
    out: list[Any] = []
    while not out or out[-1].kind not in ("result", "error"):
        out.append(await asyncio.wait_for(replies.get(), timeout))
    return out


# --- tests -----------------------------------------------------------------------------------------------------------


async def test_progress_arrives_in_order_before_the_result(
    bus: Bus, nats_url: str, subject: str, tmp_path: Path
) -> None:
    settings = FluidWorkerSettings(
        data_dir=tmp_path, nats_url=nats_url, fluid_worker_subject=subject, fluid_worker_progress_interval=0.001
    )
    beats: asyncio.Queue[ServiceHealth] = asyncio.Queue()

    async def on_beat(beat: ServiceHealth) -> None:
        if beat.pid == os.getpid():  # not another run's worker on a shared server
            await beats.put(beat)

    await bus.subscribe_model(topics.health("fluid_worker"), ServiceHealth, on_beat)
    await bus.barrier()
    request = demo()
    nc = await _connect_client(nats_url, name="test-fluid-service", connect_timeout=5)
    async with Bus(nc, url=nats_url) as service_bus, running_worker(service_bus, settings) as w:
        beat = await asyncio.wait_for(beats.get(), 5.0)
        assert beat.service == "fluid_worker" and beat.status == "ok"

        replies = await until_last(await send(bus, subject, request.model_dump_json().encode()))
        kinds = [r.kind for r in replies]
        assert kinds[0] == "accepted" and replies[0].worker == w.id
        assert kinds[-1] == "result", replies[-1]
        progress = [r.fraction for r in replies if isinstance(r, FluidProgress)]
        assert set(kinds[1:-1]) == {"progress"} and progress, kinds
        assert progress == sorted(progress) and 0.0 <= progress[0] and progress[-1] <= 1.0
        result = replies[-1]
        assert isinstance(result, FluidResult) and result.worker == w.id
        assert len(result.t) == len(result.xy) >= 2
        assert all(b > a for a, b in zip(result.t, result.t[1:], strict=False))
        # The core's own answer, computed here: the worker returns it unchanged.
        local = solve(request)
        assert np.allclose(result.t, local.t, rtol=0, atol=1e-12)
        assert np.allclose(result.xy, local.xy, rtol=0, atol=1e-12)
        assert result.warnings == list(local.warnings)
        assert math.dist(result.xy[0], request.start) < 1e-9

        # The client helper: the same protocol, progress to a callback, the result returned.
        seen: list[float] = []
        again = await request_generalize(bus, request, timeout=20.0, on_progress=seen.append, subject=subject)
        assert seen and seen == sorted(seen)
        assert again.xy == result.xy and again.to_json()["xy"] == [list(p) for p in result.xy]


async def test_two_workers_in_the_queue_group_share_requests(
    bus: Bus, subject: str, worker: WorkerFactory, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    gate = tmp_path / "gate"
    monkeypatch.setenv(GATE_ENV, str(gate))  # read by the pool processes, which inherit it when spawned
    payload = demo().model_dump_json().encode()
    async with contextlib.AsyncExitStack() as stack:
        a, b = await asyncio.gather(*(stack.enter_async_context(worker(job=gated_job)) for _ in range(2)))
        first = await send(bus, subject, payload)
        accepted_first = await asyncio.wait_for(first.get(), 10.0)
        # The first worker's only slot is taken until the gate opens: the server routes the next request elsewhere.
        second = await send(bus, subject, payload)
        accepted_second = await asyncio.wait_for(second.get(), 10.0)
        assert {accepted_first.worker, accepted_second.worker} == {a.id, b.id}
        # With both full the group has no free member: the server answers "no responders" at once ...
        refused = await asyncio.wait_for((await send(bus, subject, payload)).get(), 10.0)
        assert refused.headers["Status"] == "503"
        # ... and the client waits for a free worker (asking again) instead of failing.
        third = asyncio.create_task(request_generalize(bus, demo(), timeout=30.0, subject=subject))
        gate.touch()
        results = [(await until_last(q))[-1] for q in (first, second)]
        assert [r.kind for r in results] == ["result", "result"]
        assert results[0].worker == accepted_first.worker and results[1].worker == accepted_second.worker
        assert results[0].xy == results[1].xy  # the same request, the same answer from either worker
        served = await asyncio.wait_for(third, 30.0)
        assert served.worker in (a.id, b.id) and served.xy == results[0].xy


BAD_REQUESTS = [
    (b"this is not JSON", "request"),
    (b'{"t": [0, 1, 2], "xy": [[0, 0], [1, 0], [2, "a"]], "start": [0, 0]}', "xy.2.1"),
    (b'{"t": [0, 1, 2], "xy": [[0, 0], [1, 0], [2, NaN]], "start": [0, 0]}', "xy.2.1"),
    (b'{"t": [0, 1, 2], "xy": [[0, 0], [1, 0]], "start": [0, 0]}', "xy"),
    (b'{"t": [0, 1, 2], "xy": [[0, 0], [1, 0], [2, 0]]}', "start"),
    (
        b'{"t": [0, 1, 2], "xy": [[0, 0], [1, 0], [2, 0]], "start": [0, 0], '
        b'"obstacles": [{"kind": "circle", "x": 1, "y": 1, "r": -1}]}',
        "obstacles.0.r",
    ),
    (b'{"t": [0, 1, 2], "xy": [[0, 0], [1, 0], [2, 0]], "start": [0, 0], "settings": {"nope": 1}}', "settings.nope"),
]


async def test_bad_requests_get_errors_naming_the_field_and_the_worker_keeps_serving(
    bus: Bus, subject: str, worker: WorkerFactory
) -> None:
    async with worker(job=dying_job) as w:
        for payload, field in BAD_REQUESTS:
            replies = await until_last(await send(bus, subject, payload))
            assert [r.kind for r in replies] == ["accepted", "error"], payload
            error = replies[-1]
            assert isinstance(error, FluidError) and error.worker == w.id
            assert error.error.error == "invalid_input" and error.error.field == field, (payload, error.error)
            assert field in error.error.message or field == "request"
        # Input the core rejects (a path of zero length): the core's InvalidInput with its field, raised again here.
        still = GeneralizeRequest(t=[0.0, 0.5, 1.0], xy=[(0.01, 0.01)] * 3, start=(0.01, 0.01))
        with pytest.raises(InvalidInput) as rejected:
            await request_generalize(bus, still, timeout=20.0, subject=subject)
        assert rejected.value.field
        # A pool process that dies: an error for its request, a new pool for the next ones.
        fatal = demo().model_copy(update={"start": (DIE_AT_X, 0.0)})
        with pytest.raises(HardwareError, match="died"):
            await request_generalize(bus, fatal, timeout=20.0, subject=subject)
        assert w.pool.rebuilds == 1
        good = await request_generalize(bus, demo(), timeout=30.0, subject=subject)
        assert good.worker == w.id and len(good.xy) >= 2


async def test_no_worker_is_a_timeout_naming_the_subject(bus: Bus, subject: str) -> None:
    with pytest.raises(CommsTimeout, match="No fluid worker") as exc:
        await request_generalize(bus, demo(), timeout=0.3, subject=subject)
    assert exc.value.details["subject"] == subject
