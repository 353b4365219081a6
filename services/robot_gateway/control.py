"""The gateway's control process: every arm's tick and the device adapters, and nothing else (thesis 3.1, 3.5).

"Every robot is controlled by a dedicated thread" (thesis 3.1.2); ros2_control
runs its read/update/write loop in a real-time thread of its own and its API
outside it. Here the :class:`~services.robot_gateway.gateway.Gateway` (one
control task per arm every 3 ms, the foot-switch task, the collision model, the
adapters of the controllers, drives and amplifiers) runs in this process, and
the REST, websocket and NATS side in the API process (:mod:`services.robot_gateway.main`),
which starts it with one end of a socket pair (:mod:`services.robot_gateway.channel`)
and supervises it (:mod:`services.robot_gateway.client`).

What this process does, and what it never does:

* It parses no client JSON, touches no database, holds no bus connection and
  does no blocking I/O: commands arrive as validated Python values over the
  channel; the only sockets are the devices' and the channel's, all on the
  event loop.
* Each call runs as a task of its own (a ``move_jp`` plans for a while, a
  ``disable`` waits for its stop), so one command never holds up another or a
  tick; its reply is the arm's state after it, or the error the command raised,
  as the API process answers it.
* Every ``SAMPLE_FLUSH`` the samples the ticks produced go to the API process in
  one message, which publishes them; every ``1 / robot_gateway_status_rate`` the
  whole state goes there as a snapshot, from which the API answers its reads.
  While the API process does not keep up (the channel holds more than
  ``MAX_BACKLOG`` unsent bytes) samples and snapshots are dropped and counted,
  and the ticks go on; command replies are always sent.
* **The API process gone is a stop.** The end of the channel (the API process
  exited, crashed or was killed) stops every arm under control, leaves the
  real-time modes and shuts the devices down, then this process exits: nobody
  is left to command the arms or to see them. SIGTERM does the same; SIGINT is
  ignored (a Ctrl-C at the terminal reaches the whole process group, and the
  API process stops this one in order).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import logging
import signal
import socket
import sys
import time
from typing import Any

import numpy as np

from services.robot_gateway.channel import Channel, ChannelClosed
from services.robot_gateway.gateway import Gateway
from services.robot_gateway.settings import GatewaySettings
from services.robot_gateway.status import GatewayStatus
from services.robot_gateway.timing import timing_summary
from shared.cell import CellConfig
from shared.errors import AramisError
from shared.realtime import enter_realtime

log = logging.getLogger("aramis.gateway.control")

#: Seconds between two messages of samples to the API process.
SAMPLE_FLUSH = 0.005
#: Unsent bytes on the channel above which samples and snapshots are dropped (~4 s of samples).
MAX_BACKLOG = 8 * 1024 * 1024

#: The commands an arm takes over the channel (the CRTK commands of the REST API).
ARM_COMMANDS = frozenset(
    {
        "enable",
        "disable",
        "pause",
        "resume",
        "home",
        "reset",
        "hold",
        "servo_jp",
        "move_jp",
        "servo_cp",
        "move_cp",
        "jaw",
    }
)


#: The gateway's commands of planned trajectories (:mod:`services.robot_gateway.trajectory`).
TRAJECTORY_COMMANDS = frozenset(
    {
        "trajectory_start",
        "trajectory_list",
        "trajectory_get",
        "trajectory_record",
        "trajectory_pause",
        "trajectory_resume",
        "trajectory_abort",
    }
)


def error_reply(exc: AramisError) -> dict[str, Any]:
    """What the API process needs to answer ``exc`` as this process's gateway raised it."""
    return {
        "status_code": exc.status_code,
        "body": exc.to_dict(),
        "code": exc.code,
        "message": exc.message,
        "field": exc.field,
        "type": type(exc).__name__,
    }


class ControlServer:
    """The gateway of this process behind its end of the channel (module docstring)."""

    def __init__(self, gateway: Gateway, channel: Channel, *, status_rate: float) -> None:
        self.gateway = gateway
        self.channel = channel
        self.status_period = 1.0 / status_rate
        self.dropped_samples = 0
        self.dropped_status = 0
        self._calls: set[asyncio.Task[None]] = set()
        self._stopping = asyncio.Event()

    def request_stop(self) -> None:
        self._stopping.set()

    async def run(self) -> None:
        """Serve until the channel closes, a ``shutdown`` call or SIGTERM; then stop the gateway."""
        receiver = asyncio.create_task(self._receive(), name="control-receive")
        pump = asyncio.create_task(self._pump(), name="control-pump")
        stopping = asyncio.create_task(self._stopping.wait(), name="control-stopping")
        try:
            await asyncio.wait({receiver, pump, stopping}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            # The arms first, whatever ended the wait: nothing below may keep them from their stop.
            for task in (receiver, pump, stopping):
                task.cancel()
            await self.gateway.stop()
            for call in list(self._calls):
                call.cancel()
            for task in (receiver, pump, stopping):
                with contextlib.suppress(asyncio.CancelledError, ChannelClosed):
                    await task

    # -- API -> control -------------------------------------------------------------------

    async def _receive(self) -> None:
        try:
            while True:
                message = await self.channel.receive()
                kind = message[0]
                if kind == "call":
                    _, call_id, target, method, args = message
                    self._spawn(self._call(call_id, target, method, args))
                elif kind == "cast":
                    _, target, method, args = message
                    self._spawn(self._cast(target, method, args))
                else:
                    log.error("unknown message %r from the API process", kind)
        except ChannelClosed as exc:
            if not self._stopping.is_set():
                log.error("the API process is gone (%s): stopping every arm", exc)

    def _spawn(self, coro: Any) -> None:
        task = asyncio.create_task(coro)
        self._calls.add(task)
        task.add_done_callback(self._calls.discard)

    async def _call(self, call_id: int, target: str, method: str, args: tuple[Any, ...]) -> None:
        try:
            value = await self.dispatch(target, method, args)
            reply: tuple[Any, ...] = ("reply", call_id, True, value)
        except AramisError as exc:
            error = error_reply(exc)
            if target in self.gateway.arms:
                # a refusal changes the arm's state too (its last rejection): the API's next read shows it
                error["arm_status"] = self.gateway.arms[target].status()
            reply = ("reply", call_id, False, error)
        except Exception as exc:  # a bug in one command must not end the process
            log.exception("command %s.%s failed", target or "gateway", method)
            reply = ("reply", call_id, False, error_reply(AramisError(f"internal error: {exc!r}")))
        with contextlib.suppress(ChannelClosed):
            self.channel.send(reply)

    async def _cast(self, target: str, method: str, args: tuple[Any, ...]) -> None:
        try:
            await self.dispatch(target, method, args)
        except AramisError as exc:
            log.warning("%s.%s refused: %s", target or "gateway", method, exc.message)
        except Exception:
            log.exception("command %s.%s failed", target or "gateway", method)

    async def dispatch(self, target: str, method: str, args: tuple[Any, ...]) -> Any:
        """Run ``method`` of the arm ``target`` (of the gateway for ``""``); the arm's state after it."""
        gw = self.gateway
        if target:
            if method not in ARM_COMMANDS:
                raise AramisError(f"no arm command {method!r}")
            rt = gw.arm(target)
            positional, keywords = args
            await getattr(rt, method)(*positional, **keywords)
            return rt.status()
        if method == "apply_stream":
            await gw.apply_stream(*args)
            return None
        if method == "stream_refused":
            gw.stream_refused(*args)
            return None
        if method == "stop_all":
            gw.stop_all(*args)
            return gw.status()
        if method == "tare":
            return gw.tare(*args)
        if method == "set_collision":
            (gw.collision_enabled,) = args
            return gw.status()
        if method == "status":
            return self.status()
        if method == "timing":
            out = {name: rt.timing.summary() for name, rt in gw.arms.items()}
            windows = [rt.timing.window() for rt in gw.arms.values()]
            out["all"] = timing_summary(
                np.concatenate([w[0] for w in windows]),
                np.concatenate([w[1] for w in windows]),
                sum(rt.late_ticks for rt in gw.arms.values()),
            )
            return out
        if method == "reset_timing":
            for rt in gw.arms.values():
                rt.timing.reset()
            return None
        if method in TRAJECTORY_COMMANDS:
            return await self._trajectory(method, args)
        if method == "shutdown":
            self.request_stop()
            return None
        raise AramisError(f"no gateway command {method!r}")

    async def _trajectory(self, method: str, args: tuple[Any, ...]) -> Any:
        book = self.gateway.trajectories
        if method == "trajectory_start":
            return await book.start(*args)
        if method == "trajectory_list":
            return book.list()
        (run_id,) = args
        if method == "trajectory_get":
            return book.get(run_id).status()
        if method == "trajectory_record":
            return book.get(run_id).record()
        if method == "trajectory_pause":
            return book.pause(run_id)
        if method == "trajectory_resume":
            return book.resume(run_id)
        return book.abort(run_id)

    # -- control -> API -------------------------------------------------------------------

    def status(self) -> GatewayStatus:
        status = self.gateway.status()
        status.dropped = {
            "outbox": self.gateway.dropped,
            "samples": self.dropped_samples,
            "status": self.dropped_status,
        }
        return status

    async def _pump(self) -> None:
        try:
            await self._send_samples()
        except ChannelClosed:
            if not self._stopping.is_set():
                log.error("the API process is gone (the channel closed): stopping every arm")

    async def _send_samples(self) -> None:
        next_status = time.monotonic()
        while True:
            await asyncio.sleep(SAMPLE_FLUSH)
            samples = self.gateway.take_samples()
            busy = self.channel.backlog() > MAX_BACKLOG
            if samples:
                if busy:
                    self.dropped_samples += len(samples)
                else:
                    self.channel.send(("samples", samples))
            now = time.monotonic()
            if now >= next_status:
                next_status = now + self.status_period
                if busy:
                    self.dropped_status += 1
                else:
                    self.channel.send(("status", self.status()))


async def serve(sock: socket.socket) -> None:
    """The control process's life: the settings and the cell from the channel, the gateway, the channel."""
    channel = await Channel.open(sock)
    hello = await channel.receive()
    if hello[0] != "init":
        raise SystemExit(f"the API process sent {hello[0]!r} first, not 'init'")
    _, cell, settings = hello
    assert isinstance(cell, CellConfig) and isinstance(settings, GatewaySettings)
    logging.basicConfig(
        level=settings.log_level,
        format="%(asctime)s %(name)s[control] %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    # This process's own thread runs the event loop and with it every control cycle.
    enter_realtime(
        settings.realtime_priority,
        what="the robot gateway's control loop",
        requested="realtime_priority" in settings.model_fields_set,
    )
    gateway = Gateway(cell, settings)
    server = ControlServer(gateway, channel, status_rate=settings.robot_gateway_status_rate)
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGTERM, server.request_stop)
    try:
        await gateway.start()
    except BaseException:
        await gateway.stop()
        raise
    # Everything built so far lives as long as the process: a full pass of the garbage collector over it
    # stalled the loop ~60 ms (see services.device_sim.main), twenty control cycles.
    gc.freeze()
    channel.send(("ready", server.status()))
    try:
        await server.run()
    finally:
        await channel.close()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m services.robot_gateway.control")
    parser.add_argument("--fd", type=int, required=True, help="this process's end of the socket pair")
    args = parser.parse_args(argv)
    # The API process stops this one in order; a Ctrl-C reaches the whole process group.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sock = socket.socket(fileno=args.fd)
    asyncio.run(serve(sock))


if __name__ == "__main__":
    main()
