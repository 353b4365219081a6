"""The API process's side of the control process: start it, supervise it, call it, keep its state.

:class:`ControlClient` starts ``python -m services.robot_gateway.control`` with
one end of a socket pair (:mod:`services.robot_gateway.channel`), sends it the
cell and the settings, and waits until it has configured the devices. Then:

* :meth:`ControlClient.call` runs a command there and answers with its result
  (for an arm command, the arm's state after it) or raises the error the
  command raised there, as the same HTTP status and body
  (:func:`remote_error`). :meth:`ControlClient.cast` sends a command nobody
  waits for (a streamed setpoint).
* The snapshots the control process sends a fixed number of times per second,
  and the state in every command's reply, are kept in :attr:`ControlClient.snapshot`;
  reads (``GET /api/arms``, the websocket, the heartbeat) are answered from it
  and cost the control process nothing. A reply is newer than every snapshot
  sent before it (one ordered stream), so a read after a command sees the command.
* The samples go to :attr:`ControlClient.on_samples` (the bus publisher).
* **A control process that dies** (it crashed or was killed: the channel ends or
  the process exits) is reported: :attr:`ControlClient.failure` says how it
  ended, the health status shows it, and every command answers 503 until
  :meth:`ControlClient.start` runs it again (``POST /api/control/restart``): its
  arms come up DISABLED, as at any start, and nothing moves until they are
  enabled. Its arms had lost their writer: their controllers' own watchdogs
  stopped them (MELFA MXT, KUKA RSI), the instrument drives' watchdog theirs.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import socket
import sys
import time
from collections.abc import Awaitable, Callable
from functools import cache
from typing import Any

from services.robot_gateway.channel import Channel, ChannelClosed
from services.robot_gateway.settings import GatewaySettings
from services.robot_gateway.status import ArmStatus, GatewayStatus
from shared import errors
from shared.cell import CellConfig
from shared.errors import AramisError, HardwareError, NotFound, StateConflict

log = logging.getLogger("aramis.gateway.client")

#: Seconds the control process has to configure every device and say it is ready.
START_TIMEOUT = 60.0
#: Seconds the end of the channel may come before the control process's exit is seen.
EXIT_GRACE = 2.0
#: Seconds it has to stop every arm under control and exit when asked to.
STOP_TIMEOUT = 20.0

SampleSink = Callable[[list[tuple[str, tuple[Any, ...]]]], Awaitable[None]]

#: The error class an HTTP status stands for when the remote class is not one of shared.errors.
_BY_STATUS: dict[int, type[AramisError]] = {
    404: errors.NotFound,
    409: errors.StateConflict,
    422: errors.InvalidInput,
    503: errors.HardwareError,
}


class RemoteError(AramisError):
    """An error a command raised in the control process, with its status and body as they were there."""

    body: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return dict(self.body)


@cache
def _remote_class(type_name: str, status_code: int, code: str) -> type[RemoteError]:
    base = getattr(errors, type_name, None)
    if not (isinstance(base, type) and issubclass(base, AramisError) and base.status_code == status_code):
        base = _BY_STATUS.get(status_code, AramisError)
    # Also an instance of the shared class, so that ``except StateConflict`` means the same on both sides.
    return type(f"Remote{type_name}", (RemoteError, base), {"status_code": status_code, "code": code})


def remote_error(reply: dict[str, Any]) -> RemoteError:
    """The exception the API process raises for an error reply of the control process."""
    cls = _remote_class(reply["type"], reply["status_code"], reply["code"])
    exc = cls(reply["message"], field=reply["field"])
    exc.body = reply["body"]
    return exc


class ControlClient:
    """The control process of one gateway, as the API process sees it (module docstring)."""

    def __init__(self, cell: CellConfig, settings: GatewaySettings, *, on_samples: SampleSink | None = None) -> None:
        self.cell = cell
        self.settings = settings
        self.on_samples = on_samples
        self.snapshot: GatewayStatus | None = None
        self.failure: str | None = "not started"
        self.process: asyncio.subprocess.Process | None = None
        self.started: float | None = None
        self.restarts = 0
        self._channel: Channel | None = None
        self._pending: dict[int, asyncio.Future[Any]] = {}
        self._ids = itertools.count(1)
        self._tasks: list[asyncio.Task[None]] = []
        self._stopping = False

    @property
    def alive(self) -> bool:
        return self.failure is None

    # -- lifecycle ------------------------------------------------------------------------

    async def start(self) -> None:
        """Start the control process and wait until its devices are configured (arms DISABLED)."""
        if self.alive:
            raise StateConflict("the control process runs already", field="control")
        await self._reap()
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self.process = await asyncio.create_subprocess_exec(
                sys.executable,
                "-m",
                "services.robot_gateway.control",
                "--fd",
                str(child.fileno()),
                pass_fds=(child.fileno(),),
            )
        finally:
            child.close()  # the control process holds its own copy: its exit ends the stream
        channel = await Channel.open(parent)
        self._channel = channel
        self._stopping = False
        channel.send(("init", self.cell, self.settings))
        try:
            async with asyncio.timeout(START_TIMEOUT):
                ready = await channel.receive()
        except (ChannelClosed, TimeoutError) as exc:
            why = "did not start in time" if isinstance(exc, TimeoutError) else "exited while starting"
            await self._kill()
            self.failure = f"the control process {why}"
            raise HardwareError(self.failure, field="control") from exc
        if ready[0] != "ready":
            await self._kill()
            self.failure = f"the control process sent {ready[0]!r} instead of 'ready'"
            raise HardwareError(self.failure, field="control")
        self.snapshot = ready[1]
        self.failure = None
        self.started = time.time()
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._read(channel, self.process), name="control-read"),
            loop.create_task(self._watch(self.process), name="control-watch"),
        ]
        log.info("control process %d ready", self.process.pid)

    async def restart(self) -> None:
        """Start a new control process after the last one died (409 while one runs)."""
        if self.alive:
            raise StateConflict("the control process runs: nothing to restart", field="control")
        await self.start()
        self.restarts += 1

    async def stop(self) -> None:
        """Ask the control process to stop every arm under control and exit; kill it if it does not."""
        self._stopping = True
        if self.alive and self._channel is not None:
            with contextlib.suppress(AramisError, TimeoutError):
                async with asyncio.timeout(STOP_TIMEOUT):
                    await self.call("", "shutdown")
                    assert self.process is not None
                    await self.process.wait()
        await self._kill()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        self._gone("stopped")

    async def _kill(self) -> None:
        proc = self.process
        if proc is not None and proc.returncode is None:
            proc.terminate()  # the control process's SIGTERM is its orderly stop
            try:
                async with asyncio.timeout(STOP_TIMEOUT):
                    await proc.wait()
            except TimeoutError:
                log.error("control process %d did not stop: killed", proc.pid)
                proc.kill()
                await proc.wait()
        if self._channel is not None:
            await self._channel.close()

    async def _reap(self) -> None:
        for task in self._tasks:
            task.cancel()
        self._tasks.clear()
        await self._kill()

    def _gone(self, why: str) -> None:
        if self.failure is None:
            if not self._stopping:
                log.error("control process: %s; every motion command answers 503", why)
            self.failure = why
        for future in self._pending.values():
            if not future.done():
                future.set_exception(HardwareError(f"the control process {why}", field="control"))
        self._pending.clear()

    async def _watch(self, process: asyncio.subprocess.Process) -> None:
        code = await process.wait()
        self._gone(f"exited with code {code}")

    async def _read(self, channel: Channel, process: asyncio.subprocess.Process) -> None:
        try:
            while True:
                message = await channel.receive()
                kind = message[0]
                if kind == "samples":
                    if self.on_samples is not None:
                        await self.on_samples(message[1])
                elif kind == "status":
                    self.snapshot = message[1]
                elif kind == "reply":
                    _, call_id, ok, value = message
                    future = self._pending.pop(call_id, None)
                    if future is None or future.done():
                        continue
                    if ok:
                        future.set_result(value)
                    else:
                        if "arm_status" in value:
                            self._keep_arm(value["arm_status"])
                        future.set_exception(remote_error(value))
        except ChannelClosed:
            # The end of the stream comes with the process's exit, as a rule: report how it ended.
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(EXIT_GRACE):
                    await process.wait()
            if process.returncode is not None:
                self._gone(f"exited with code {process.returncode}")
            else:
                self._gone("closed the channel")

    # -- commands -------------------------------------------------------------------------

    def _require_alive(self) -> Channel:
        if not self.alive or self._channel is None:
            raise HardwareError(f"the control process is not running ({self.failure})", field="control")
        return self._channel

    async def call(self, target: str, method: str, *args: Any) -> Any:
        """Run ``method`` of the arm ``target`` (``""``: the gateway) in the control process; its result."""
        channel = self._require_alive()
        call_id = next(self._ids)
        future: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self._pending[call_id] = future
        try:
            channel.send(("call", call_id, target, method, args))
        except ChannelClosed:
            self._pending.pop(call_id, None)
            self._gone("closed the channel")
            raise HardwareError("the control process is not running", field="control") from None
        return await future

    async def arm_command(self, arm: str, method: str, *args: Any, **kwargs: Any) -> ArmStatus:
        """An arm's command (404 for an arm the cell does not have); the arm's state after it."""
        self.arm(arm)
        status: ArmStatus = await self.call(arm, method, args, kwargs)
        self._keep_arm(status)
        return status

    def cast(self, target: str, method: str, *args: Any) -> None:
        """Send a command nobody waits for; 503 when the control process is not running."""
        channel = self._require_alive()
        try:
            channel.send(("cast", target, method, args))
        except ChannelClosed:
            self._gone("closed the channel")
            raise HardwareError("the control process is not running", field="control") from None

    def _keep_arm(self, status: ArmStatus) -> None:
        arms = [] if self.snapshot is None else self.snapshot.arms
        for i, old in enumerate(arms):
            if old.arm == status.arm:
                arms[i] = status
                return

    def keep(self, status: GatewayStatus) -> None:
        """Take a whole state the control process answered with as the newest snapshot."""
        self.snapshot = status

    # -- state ----------------------------------------------------------------------------

    @property
    def arm_names(self) -> list[str]:
        return [arm.name for arm in self.cell.arms]

    def state(self) -> GatewayStatus:
        """The newest snapshot of the whole gateway; 503 while the control process does not run (it would be
        stale) or has not sent one yet."""
        self._require_alive()
        if self.snapshot is None:
            raise HardwareError("the control process has not reported its state yet", field="control")
        return self.snapshot

    def arms(self) -> list[ArmStatus]:
        """The newest state of every arm; 503 while the control process does not run (it would be stale)."""
        return self.state().arms

    def arm(self, name: str) -> ArmStatus:
        """The newest state of the arm ``name``; NotFound naming ``arm`` for one the cell does not have."""
        if name not in self.arm_names:
            raise NotFound(f"no arm {name!r} (arms: {', '.join(self.arm_names)})", field="arm")
        status = self.state().arm(name)
        if status is None:
            raise HardwareError(f"the control process has not reported arm {name}", field="arm")
        return status

    def faulted(self) -> list[str]:
        """The arms in FAULT (every arm while the control process does not run)."""
        if not self.alive or self.snapshot is None:
            return self.arm_names
        return [a.arm for a in self.snapshot.arms if a.state == "FAULT"]

    def public(self) -> dict[str, Any]:
        running = self.alive and self.process is not None
        return {
            "running": running,
            "pid": self.process.pid if running and self.process is not None else None,
            "started": self.started if running else None,
            "failure": self.failure,
            "restarts": self.restarts,
            "dropped": self.snapshot.dropped if running and self.snapshot is not None else {},
        }
