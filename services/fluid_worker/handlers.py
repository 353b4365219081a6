"""The fluid worker's NATS side: generalization requests served from a process pool (thesis 5.7.4 item 1, 6.4).

Protocol
--------
A requester publishes a :class:`~shared.schemas.fluid.GeneralizeRequest` on
``topics.FLUID_GENERALIZE`` with a reply subject of its own (an inbox). One
worker of the queue group ``topics.FLUID_QUEUE`` takes it and publishes on
that reply subject, in this order::

    {"kind": "accepted", "worker": W}                       at once, before the request is even parsed
    {"kind": "progress", "worker": W, "fraction": f} ...    0 or more, f non-decreasing in [0, 1]
    {"kind": "result", "worker": W, "t": [...], "xy": [[x, y], ...], "warnings": [...], "elapsed": s}
  | {"kind": "error", "worker": W, "error": {"error": code, "message": ..., "field": ..., "details": {...}}}

The last message is always a result or an error; nothing follows it. A
request that does not validate, or that the core rejects
(:class:`shared.errors.InvalidInput`), gets an ``invalid_input`` error whose
``field`` names the value at fault (``xy.3.1``, ``start``, ``settings.re``);
any other failure of the solver is an ``error`` reply too. Nothing a request
contains ends the worker. :mod:`shared.fluid_client` is the
requester's side.

Choices made here:

* The numeric work never runs on the event loop: each request runs in a
  :class:`concurrent.futures.ProcessPoolExecutor` of
  ``fluid_worker_processes`` processes (the "parallel grids" of thesis 6.4:
  one simulation per process, and more processes or more service instances
  serve more primitives at once). The pool's processes are spawned, not
  forked: the parent has the NATS client's tasks and threads running, and a
  fork would copy their locks in whatever state they are.
* Progress leaves a pool process through one ``multiprocessing`` queue per
  pool, handed to each process when it starts (a queue cannot travel as a
  task argument). A thread reads it and hands each ``(job, fraction)`` to the
  event loop; the process rate-limits to one message per
  ``fluid_worker_progress_interval``. When a job ends the process puts an
  end marker behind its last progress message, and the result is published
  only after that marker arrived, so progress never follows the result. All
  messages of one request leave through one sender task, in order.
* Load spreading: a worker holds one queue-group subscription per request it
  can take (its processes plus ``fluid_worker_backlog``), each limited to a
  single message (``UNSUB <sid> 1``), and opens a new one once a request's
  answer is ready, before the answer is sent (so whoever sends the next
  request on receiving it finds the worker subscribed). The server thus only
  routes a request to a worker that has room for it, instead of queueing it
  behind a busy worker while another one idles.
  When every worker is full, a requester gets NATS' "no responders" and asks
  again after a short back-off (the client does this). A request lost in the
  short window between a subscription's ``SUB`` and its ``UNSUB 1`` (two
  requests routed to one fresh subscription) is never accepted; the client
  sends it again when no ``accepted`` came within its accept timeout.
* A pool process that dies (a segfault, the OOM killer) breaks the pool: the
  requests it held get a ``hardware_error`` reply and the pool is built anew
  for the next ones.
* The pool's processes pin BLAS to ``fluid_worker_blas_threads`` threads
  (in their environment as they start, and through threadpoolctl where it is
  installed): several simulations side by side on a few cores run faster one
  thread each than fighting over all of them.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import itertools
import logging
import multiprocessing
import os
import signal
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, Any

import nats.errors
from nats.aio.msg import Msg
from nats.aio.subscription import Subscription
from pydantic import BaseModel, ValidationError

from shared import topics
from shared.bus import Bus
from shared.errors import AramisError, HardwareError, InvalidInput
from shared.schemas.fluid import (
    CircleObstacle,
    ErrorBody,
    FluidAccepted,
    FluidError,
    FluidProgress,
    FluidResult,
    GeneralizeRequest,
    error_from_validation,
    request_from_json,
)

if TYPE_CHECKING:
    from services.fluid_worker.core.generalize import FluidSettings, GeneralizedPath

log = logging.getLogger(__name__)

#: s the parent waits for a finished job's end marker before it publishes the result anyway
_END_MARKER_WAIT = 2.0
_BLAS_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")

#: A pool job: ``(job_id, request_json, progress_interval) -> outcome dict``; a module-level function (pickled by name).
Job = Callable[[int, str, float], dict[str, Any]]


# --- the request, as the core wants it (shared by the worker and the CLI) -------------------------------------------


def fluid_settings(overrides: dict[str, float | int | bool | str]) -> FluidSettings | None:
    """The core's ``FluidSettings`` with ``overrides`` applied; an unknown name is an error naming it."""
    if not overrides:
        return None
    from services.fluid_worker.core.generalize import FluidSettings

    known = {f.name for f in dataclasses.fields(FluidSettings)}
    for name in overrides:
        if name == "grid":
            raise InvalidInput("settings.grid: give the grid size as the request's grid", field="settings.grid")
        if name not in known:
            raise InvalidInput(
                f"settings.{name}: no such fluid setting; known: {', '.join(sorted(known - {'grid'}))}",
                field=f"settings.{name}",
            )
    try:
        return FluidSettings(**overrides)  # type: ignore[arg-type]
    except InvalidInput as exc:
        field = f"settings.{exc.field}" if exc.field else "settings"
        raise InvalidInput(exc.message, field=field, **exc.details) from exc
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"Invalid fluid settings: {exc}", field="settings") from exc


def solve(request: GeneralizeRequest, *, progress: Callable[[float], None] | None = None) -> GeneralizedPath:
    """Generalize the request's primitive with the core (:func:`services.fluid_worker.core.generalize.generalize`).

    The one path from a request to the core, for the worker's processes and
    for ``aramis fluid generalize``. Raises :class:`InvalidInput` naming the
    field for input the core rejects.
    """
    import numpy as np

    from services.fluid_worker.core.generalize import Circle, ObstacleMask, Polygon, generalize

    obstacles: list[Circle | Polygon] = []
    for o in request.obstacles:
        if isinstance(o, CircleObstacle):
            obstacles.append(Circle(x=o.x, y=o.y, r=o.r))
        else:
            obstacles.append(Polygon(vertices=tuple((float(x), float(y)) for x, y in o.vertices)))
    mask = None
    if request.mask is not None:
        mask = ObstacleMask(
            origin=(float(request.mask.origin[0]), float(request.mask.origin[1])),
            cell_size=float(request.mask.cell_size),
            cells=np.asarray(request.mask.cells, dtype=bool),
        )
    return generalize(
        np.asarray(request.t, dtype=float),
        np.asarray(request.xy, dtype=float).reshape(-1, 2),
        np.asarray(request.start, dtype=float),
        obstacles=tuple(obstacles),
        mask=mask,
        grid=request.grid,
        rate=request.rate,
        settings=fluid_settings(request.settings),
        progress=progress,
    )


# --- inside a pool process -------------------------------------------------------------------------------------------

_progress_queue: Any = None  # this process's end of its pool's progress queue (set by init_process)
_thread_limits: Any = None  # keeps threadpoolctl's limits in force for the process's lifetime


@contextlib.contextmanager
def _blas_env(threads: int) -> Iterator[None]:
    """BLAS thread counts in the environment while pool processes are spawned (they read it as NumPy loads).

    A spawned process inherits the parent's environment at the moment it is
    started, and ``ProcessPoolExecutor`` starts its processes inside
    ``submit``; the parent's own value is restored right after.
    """
    saved = {var: os.environ.get(var) for var in _BLAS_ENV}
    os.environ.update({var: str(threads) for var in _BLAS_ENV})
    try:
        yield
    finally:
        for var, value in saved.items():
            if value is None:
                os.environ.pop(var, None)
            else:
                os.environ[var] = value


def init_process(progress_queue: Any, blas_threads: int) -> None:
    """Initializer of a pool process: its progress queue, BLAS threads pinned, the core imported once."""
    global _progress_queue, _thread_limits
    # Ctrl-C in a terminal reaches the whole process group; the worker stops its pool itself, after the
    # requests in flight, instead of every pool process dying with a KeyboardInterrupt.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _progress_queue = progress_queue
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        pass  # the environment set while spawning (``_blas_env``) did it as NumPy loaded
    else:
        _thread_limits = threadpool_limits(limits=blas_threads)
    import services.fluid_worker.core.generalize  # noqa: F401  (the import time belongs to start-up, not to a request)


def warm_up() -> int:
    """A no-op job: makes the pool start its processes (and run their initializer) before the first request."""
    return os.getpid()


def run_job(job_id: int, request_json: str, interval: float) -> dict[str, Any]:
    """Run one request in a pool process; the outcome as a dict.

    ``{"ok": True, "t", "xy", "warnings", "elapsed"}`` or ``{"ok": False, "error": <AramisError.to_dict()>}``.
    Never raises for a bad request or a failing solver: the outcome is data,
    so the pool only breaks when the process itself dies.
    """
    queue = _progress_queue
    last_fraction = -1.0
    last_sent = -float("inf")

    def progress(fraction: float) -> None:
        nonlocal last_fraction, last_sent
        f = min(max(float(fraction), 0.0), 1.0)
        now = time.monotonic()
        # Non-decreasing by construction; at most one message per interval, and the end always.
        if f > last_fraction and (now - last_sent >= interval or f >= 1.0):
            last_fraction, last_sent = f, now
            if queue is not None:
                queue.put((job_id, f))

    started = time.perf_counter()
    try:
        try:
            request = GeneralizeRequest.model_validate_json(request_json)
        except ValidationError as exc:
            return {"ok": False, "error": error_from_validation(exc).model_dump()}
        path = solve(request, progress=progress)
        return {
            "ok": True,
            "t": path.t.tolist(),
            "xy": path.xy.tolist(),
            "warnings": list(path.warnings),
            "elapsed": time.perf_counter() - started,
        }
    except AramisError as exc:
        return {"ok": False, "error": exc.to_dict()}
    except Exception as exc:
        logging.getLogger(__name__).exception("The fluid solver failed on job %d", job_id)
        return {"ok": False, "error": {"error": "error", "message": f"The fluid solver failed: {exc!r}"}}
    finally:
        if queue is not None:
            queue.put((job_id, None))


# --- the pool, seen from the event loop ----------------------------------------------------------------------------


class _JobState:
    def __init__(self, on_progress: Callable[[float], None]) -> None:
        self.on_progress = on_progress
        self.ended = asyncio.Event()


class SolverPool:
    """A process pool running :data:`Job` functions, with their progress forwarded to the event loop.

    Built in :meth:`start` (on the running loop), closed with :meth:`close`.
    A pool broken by a dying process is replaced on the next :meth:`run`.
    """

    def __init__(self, processes: int, *, blas_threads: int = 1, progress_interval: float = 0.1) -> None:
        if processes < 1:
            raise InvalidInput(f"Expected at least one process, got {processes}", field="processes")
        self.processes = processes
        self.blas_threads = blas_threads
        self.progress_interval = progress_interval
        self._ctx = multiprocessing.get_context("spawn")
        self._jobs: dict[int, _JobState] = {}
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._executor: ProcessPoolExecutor | None = None
        self._queue: Any = None
        self._reader: threading.Thread | None = None
        self.rebuilds = 0

    async def start(self) -> None:
        """Start the processes and wait until each has imported the core."""
        self._loop = asyncio.get_running_loop()
        self._build()
        assert self._executor is not None
        executor = self._executor
        with _blas_env(self.blas_threads):
            warming = [self._loop.run_in_executor(executor, warm_up) for _ in range(self.processes)]
        await asyncio.gather(*warming)

    def _build(self) -> None:
        queue = self._ctx.Queue()
        self._queue = queue
        self._executor = ProcessPoolExecutor(
            max_workers=self.processes,
            mp_context=self._ctx,
            initializer=init_process,
            initargs=(queue, self.blas_threads),
        )
        self._reader = threading.Thread(target=self._read, args=(queue,), name="fluid-progress", daemon=True)
        self._reader.start()

    def _read(self, queue: Any) -> None:
        loop = self._loop
        assert loop is not None
        while True:
            try:
                item = queue.get()
            except (EOFError, OSError):
                return
            if item is None:
                return
            job_id, fraction = item
            try:
                loop.call_soon_threadsafe(self._deliver, job_id, fraction)
            except RuntimeError:  # the loop is closed
                return

    def _deliver(self, job_id: int, fraction: float | None) -> None:
        state = self._jobs.get(job_id)
        if state is None:
            return
        if fraction is None:
            state.ended.set()
        elif not state.ended.is_set():
            state.on_progress(fraction)

    async def run(self, job: Job, request_json: str, on_progress: Callable[[float], None]) -> dict[str, Any]:
        """Run ``job`` on a pool process; every progress report reaches ``on_progress`` before this returns."""
        loop = asyncio.get_running_loop()
        if self._executor is None:
            raise HardwareError("The fluid solver pool is closed")
        job_id = next(self._ids)
        state = _JobState(on_progress)
        self._jobs[job_id] = state
        executor = self._executor
        try:
            try:
                with _blas_env(self.blas_threads):  # a rebuilt pool starts its processes here
                    future = loop.run_in_executor(executor, job, job_id, request_json, self.progress_interval)
                outcome = await future
            except BrokenProcessPool as exc:
                await self._replace(executor)
                raise HardwareError("A fluid solver process died while it worked on this request") from exc
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(state.ended.wait(), _END_MARKER_WAIT)
            return outcome
        finally:
            del self._jobs[job_id]

    async def _replace(self, broken: ProcessPoolExecutor) -> None:
        if self._executor is not broken:
            return  # another request already replaced it
        log.error("A fluid solver process died; starting a new pool")
        executor, queue = self._executor, self._queue
        self._executor = self._queue = self._reader = None
        executor.shutdown(wait=False, cancel_futures=True)
        if queue is not None:
            # The dead process may have held the queue's lock: never wait on it. Its reader thread
            # (a daemon) is left behind, blocked on the abandoned queue.
            queue.cancel_join_thread()
            queue.close()
        self._build()
        self.rebuilds += 1

    def _shutdown(self) -> None:
        executor, queue, reader = self._executor, self._queue, self._reader
        self._executor = self._queue = self._reader = None
        if executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)
        if queue is not None:
            queue.put(None)  # ends the reader
            if reader is not None:
                reader.join(timeout=2.0)
            queue.close()
            queue.join_thread()

    async def close(self) -> None:
        """Stop the processes after the jobs they run; idempotent."""
        await asyncio.to_thread(self._shutdown)


# --- the worker ------------------------------------------------------------------------------------------------------


class _Replies:
    """The messages to one request's reply subject, sent in order by one task."""

    def __init__(self, bus: Bus, subject: str) -> None:
        self._bus = bus
        self._subject = subject
        self._queue: asyncio.Queue[BaseModel | None] = asyncio.Queue()
        self._task = asyncio.create_task(self._send(), name=f"fluid-replies {subject}")

    def put(self, message: BaseModel) -> None:
        self._queue.put_nowait(message)

    async def _send(self) -> None:
        while (message := await self._queue.get()) is not None:
            try:
                await self._bus.publish_model(self._subject, message)
            except nats.errors.MaxPayloadError:
                # A result too large for one message (a long path at a high rate): say so instead.
                size = len(message.model_dump_json())
                await self._bus.publish_model(
                    self._subject,
                    FluidError(
                        worker=getattr(message, "worker", ""),
                        error=ErrorBody(
                            error="invalid_input",
                            message=f"The generated path ({size} bytes of JSON) exceeds the bus' message size; "
                            "ask for a lower rate",
                            field="rate",
                            details={"bytes": size, "max_payload": self._bus.nc.max_payload},
                        ),
                    ),
                )
            except nats.errors.Error:
                log.exception("Could not send a reply on %s", self._subject)

    async def close(self) -> None:
        """Send what is queued, then stop."""
        self._queue.put_nowait(None)
        await self._task


def _error_reply(worker: str, body: dict[str, Any] | ErrorBody) -> FluidError:
    try:
        error = body if isinstance(body, ErrorBody) else ErrorBody.model_validate(body)
    except ValidationError:
        error = ErrorBody(error="error", message=f"The fluid solver failed: {body!r}")
    return FluidError(worker=worker, error=error)


class FluidWorker:
    """One worker of the queue group: subscriptions, a :class:`SolverPool` and the replies.

    ``job`` is the function the pool runs (:func:`run_job`; tests give one of
    their own, module-level so that it pickles). ``slots`` is how many
    requests it takes at once: ``processes`` plus ``backlog``. The pool's
    processes are spawned, so a script that starts a worker needs the
    ``if __name__ == "__main__":`` guard around its entry point.
    """

    def __init__(
        self,
        bus: Bus,
        *,
        processes: int = 1,
        backlog: int = 0,
        blas_threads: int = 1,
        progress_interval: float = 0.1,
        job: Job = run_job,
        worker_id: str | None = None,
        subject: str = topics.FLUID_GENERALIZE,
    ) -> None:
        if backlog < 0:
            raise InvalidInput(f"Expected a backlog >= 0, got {backlog}", field="backlog")
        self.bus = bus
        self.id = worker_id or f"{os.uname().nodename}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
        self.pool = SolverPool(processes, blas_threads=blas_threads, progress_interval=progress_interval)
        self.slots = processes + backlog
        self.job = job
        self.subject = subject
        self.served = 0
        self._open: dict[int, Subscription] = {}
        self._slot_ids = itertools.count(1)
        self._tasks: set[asyncio.Task[None]] = set()
        self._closing = False

    @property
    def busy(self) -> int:
        """Requests taken and not yet answered."""
        return len(self._tasks)

    def status(self) -> str:
        """The heartbeat status: ``ok``, or why the worker takes no requests."""
        if self._closing:
            return "stopping"
        return "ok"

    async def start(self) -> None:
        """Start the pool, then join the queue group with one subscription per slot."""
        await self.pool.start()
        for _ in range(self.slots):
            await self._open_slot()

    async def _open_slot(self) -> None:
        slot = next(self._slot_ids)

        async def on_request(msg: Msg) -> None:
            self._open.pop(slot, None)
            task = asyncio.create_task(self._serve(msg), name=f"fluid request {slot}")
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

        sub = await self.bus.nc.subscribe(self.subject, queue=topics.FLUID_QUEUE, cb=on_request, max_msgs=1)
        self._open[slot] = sub
        with contextlib.suppress(nats.errors.BadSubscriptionError):
            await sub.unsubscribe(limit=1)  # the server stops routing to it after one request

    async def _serve(self, msg: Msg) -> None:
        reopened = False
        try:
            if not msg.reply:
                log.warning("Dropped a generalization request without a reply subject")
                return
            replies = _Replies(self.bus, msg.reply)
            try:
                replies.put(FluidAccepted(worker=self.id))
                last = await self._handle(msg.data, replies)
                # Room for the next request before the answer leaves: the new SUB reaches the server ahead of
                # the reply, so a requester that sends again as soon as it has its answer finds this worker.
                if not self._closing:
                    await self._reopen()
                    reopened = True
                replies.put(last)
            except asyncio.CancelledError:
                replies.put(
                    _error_reply(self.id, HardwareError("The fluid worker stopped before it finished").to_dict())
                )
                raise
            finally:
                await replies.close()
        finally:
            self.served += 1
            if not reopened and not self._closing:
                await self._reopen()

    async def _reopen(self) -> None:
        try:
            await self._open_slot()
        except nats.errors.Error:
            # A connection closing under us: nothing more to serve.
            log.warning("Could not rejoin the queue group", exc_info=True)

    async def _handle(self, data: bytes, replies: _Replies) -> FluidResult | FluidError:
        """Run one request; progress goes to ``replies``, the last message is returned."""
        parsed = request_from_json(data)
        if isinstance(parsed, ErrorBody):
            return FluidError(worker=self.id, error=parsed)

        def on_progress(fraction: float) -> None:
            replies.put(FluidProgress(worker=self.id, fraction=fraction))

        try:
            outcome = await self.pool.run(self.job, parsed.model_dump_json(), on_progress)
        except AramisError as exc:
            return _error_reply(self.id, exc.to_dict())
        except Exception as exc:
            log.exception("A generalization request failed outside the solver")
            return _error_reply(self.id, ErrorBody(error="error", message=f"The fluid worker failed: {exc!r}"))
        if not outcome.get("ok"):
            return _error_reply(self.id, outcome.get("error", {}))
        try:
            return FluidResult(
                worker=self.id,
                t=outcome["t"],
                xy=[tuple(p) for p in outcome["xy"]],
                warnings=outcome["warnings"],
                elapsed=outcome["elapsed"],
            )
        except ValidationError as exc:
            message = f"The fluid solver returned an invalid path: {exc.errors()[0]['msg']}"
            return _error_reply(self.id, ErrorBody(error="error", message=message))

    async def close(self, grace: float = 8.0) -> None:
        """Leave the queue group, give running requests ``grace`` seconds, then stop the pool."""
        self._closing = True
        for sub in list(self._open.values()):
            with contextlib.suppress(nats.errors.Error):
                await sub.unsubscribe()
        self._open.clear()
        if self._tasks:
            _done, pending = await asyncio.wait(set(self._tasks), timeout=grace)
            for task in pending:
                task.cancel()
            await asyncio.gather(*pending, return_exceptions=True)
        await self.pool.close()


__all__ = [
    "FluidWorker",
    "Job",
    "SolverPool",
    "fluid_settings",
    "init_process",
    "run_job",
    "solve",
]
