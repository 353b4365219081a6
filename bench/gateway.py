"""``aramis bench gateway``: four arms streaming servo_jp through the gateway, collision checking on.

Prints, after a line per arm (read by a program, keep the format)::

    stream: 4 arms 60 s missed_cycles <n> setpoint_latency p50 <us> us p99 <us> us
    tick_lateness: p99 <us> us max <us> us

The simulated cell runs as its own process (the service ``aramis sim``
starts, on free ports), the gateway in this one, as the service would: one
control task per arm every 3 ms, the whole-cell collision check on every
setpoint that moves, the full-rate state of every arm published on NATS (an
embedded nats-server of its own, as ``aramis up`` starts one; ``--no-bus``
leaves it out), on asyncio's event loop as the service (``--loop uvloop`` for
comparison), the simulator's MELFA controllers at 7.11 ms. All four
arms are enabled and homed; then a stream task per arm calls ``servo_jp``
every 3 ms with a slow sine of a few degrees around home for ``--seconds``.

* ``missed_cycles``: controller cycles in the real-time mode that got no
  fresh MOVE, summed over the four simulated controllers over the window.
* ``setpoint_latency``: from a ``servo_jp`` call returning (the setpoint
  accepted: checks done, the stream's target replaced) to the first adapter
  write after it, which carries the first setpoint tracking the new target
  (the adapter's ``write`` is wrapped to time-stamp it). That is the time a
  stream setpoint waits in the gateway; the checks themselves run in the call.
* ``tick_lateness``: how late each control tick started against its
  absolute 3 ms deadline (the arms' own lateness rings), over every arm.

Lines of its own before those: per arm (with ``write gaps>cycle``, the times
its adapter wrote nothing for longer than a controller cycle: only such a gap
can cost the controller a fresh MOVE), ``stalls`` (those gaps of every arm, in
all, split by :mod:`bench._stalls` into the time the loop's thread ran, waited
for a CPU, or neither), ``steal`` (/proc/stat), ``others`` (the CPU time the
processes of the machine that the bench did not start used meanwhile: they take
a CPU from the loop as the bench's own do), and ``tick_work`` (the time one
arm's tick takes, checks and kinematics included) and ``collision_check`` (each
whole-cell check, at the ticks and in the ``servo_jp`` calls), both over the
warm-up and the window.
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import gc
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench._stalls import Gaps, ThreadClock, cpu_times, gaps
from bench.sim import _controller_counts, _get, _start_sim
from services.robot_gateway.arm import ArmRuntime
from services.robot_gateway.gateway import Gateway
from services.robot_gateway.settings import GatewaySettings
from shared.bus import Bus, connect
from shared.cell import CellConfig, home_postures
from shared.config import ServiceSettings
from shared.realtime import enter_realtime
from shared.schemas.state import OperatingState

PERIOD = 0.003
CYCLE = 0.00711  # the simulated MELFA controllers' real-time cycle
WARMUP = 1.0
Sample = tuple[float, float, float]


def _nice(pid: int) -> str:
    try:
        return str(os.getpriority(os.PRIO_PROCESS, pid))
    except OSError:
        return "?"


def _timed(obj: Any, name: str, into: list[float]) -> None:
    """Wrap ``obj.name`` so that each call's duration (s) is appended to ``into``."""
    original = getattr(obj, name)

    def timed(*args: Any, **kwargs: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            into.append(time.perf_counter() - t0)

    setattr(obj, name, timed)


def _stamp_writes(rt: ArmRuntime, stamps: list[float], clock: ThreadClock, sched: list[Sample]) -> None:
    adapter = rt.adapter
    write = adapter.write

    def timed(t: float, dt: float, q: Any) -> Any:
        sample = clock.sample()
        stamps.append(sample[0])
        sched.append(sample)
        return write(t, dt, q)

    adapter.write = timed  # type: ignore[method-assign]


async def _stream(rt: ArmRuntime, q0: np.ndarray, phase: float, until: float, calls: list[float]) -> int:
    loop = asyncio.get_running_loop()
    amp = np.radians([1.0, 1.0, 1.0, 2.0, 2.0, 3.0])
    deadline = loop.time()
    rejected = 0
    while loop.time() < until:
        now = loop.time()
        try:
            await rt.servo_jp(q0 + amp * np.sin(2 * np.pi * 0.1 * now + phase))
            calls.append(time.perf_counter())
        except Exception:
            rejected += 1
        deadline += PERIOD
        await asyncio.sleep(max(0.0, deadline - loop.time()))
    return rejected


def _latencies(calls: list[float], writes: list[float]) -> np.ndarray:
    out = []
    for c in calls:
        i = bisect.bisect_right(writes, c)
        if i < len(writes):
            out.append(writes[i] - c)
    return np.asarray(out)


async def _run(seconds: float, collision: bool, with_bus: bool) -> None:
    with tempfile.TemporaryDirectory(prefix="aramis-bench-gateway-") as tmp:
        proc, url = _start_sim(Path(tmp), CYCLE)
        bus: Bus | None = None
        try:
            data = _get(f"{url}/cell")
            assert data is not None
            cell = CellConfig.model_validate(data)
            settings = GatewaySettings(data_dir=Path(tmp), nats_url=None, robot_gateway_collision=collision)
            if with_bus:
                bus = await connect(settings, name="robot_gateway")
            gateway = Gateway(cell, settings, bus)
            await gateway.start()
            arms = list(gateway.arms.values())
            for rt in arms:
                await rt.enable()
                await rt.home()
            end = time.monotonic() + 30.0
            while not all(rt.sm.is_homed and not rt.sm.is_busy for rt in arms):
                if time.monotonic() > end:
                    raise SystemExit("the arms did not home within 30 s")
                await asyncio.sleep(0.05)
            gc.freeze()  # as the service does after start-up
            homes = home_postures(cell)
            writes: dict[str, list[float]] = {rt.name: [] for rt in arms}
            calls: dict[str, list[float]] = {rt.name: [] for rt in arms}
            clock = ThreadClock()  # the loop's thread: the writes happen in its ticks
            sched: dict[str, list[Sample]] = {rt.name: [] for rt in arms}
            for rt in arms:
                _stamp_writes(rt, writes[rt.name], clock, sched[rt.name])
            tick_work: list[float] = []
            check_work: list[float] = []
            for rt in arms:
                _timed(rt, "tick", tick_work)
            _timed(gateway, "collides", check_work)
            loop = asyncio.get_running_loop()
            until = loop.time() + WARMUP + seconds
            tasks = [
                asyncio.create_task(_stream(rt, homes[rt.name][0], 1.7 * i, until, calls[rt.name]))
                for i, rt in enumerate(arms)
            ]
            await asyncio.sleep(WARMUP)
            # the scan of /proc (3 ms) outside the counted window, where it would hold up the ticks
            cpu0 = cpu_times()
            before = await asyncio.to_thread(_controller_counts, url)
            published0 = bus.nc.stats["out_msgs"] if bus is not None else 0
            ticks0 = {rt.name: rt.ticks for rt in arms}
            t_window = time.perf_counter()
            rejected = await asyncio.gather(*tasks)
            ends = {rt.name: (rt.lateness(), rt.ticks) for rt in arms}  # the lateness rings as the window ends
            published = (bus.nc.stats["out_msgs"] - published0) if bus is not None else None
            after = await asyncio.to_thread(_controller_counts, url)
            cpu1 = cpu_times()
            faulted = [rt.name for rt in arms if rt.sm.state is OperatingState.FAULT]
            reasons = {name: gateway.arms[name].sm.fault for name in faulted}
            # before the statistics, which hold the loop for a while: the arms leave the real-time mode under
            # control instead of meeting the switch box's and the controllers' fail-safes meanwhile
            await gateway.stop()
            lat_all, tick_all = [], []
            arm_gaps: dict[str, Gaps] = {}
            for rt, rej in zip(arms, rejected, strict=True):
                c = [x for x in calls[rt.name] if x >= t_window]
                lat = _latencies(c, writes[rt.name])
                lateness, ticks1 = ends[rt.name]  # the newest ticks: keep those of the window
                tick = lateness[max(0, lateness.size - (ticks1 - ticks0[rt.name])) :]
                lat_all.append(lat)
                tick_all.append(tick)
                d = after[rt.name] - before[rt.name]
                arm_gaps[rt.name] = gaps((x for x in sched[rt.name] if x[0] >= t_window), CYCLE)
                p50 = np.percentile(lat, 50) * 1e6 if lat.size else float("nan")
                print(
                    f"  {rt.name}: calls {len(c)} rejected {rej} controller cycles {d.cycles} missed {d.missed} "
                    f"{d.simulator_lateness()} "
                    f"latency p50 {p50:.0f} us ticks {tick.size} late>period {int(np.sum(tick > PERIOD))} "
                    f"write gaps>cycle {arm_gaps[rt.name].count}"
                )
            if clock.available:
                print(f"  stalls: one arm's writes: {sum(arm_gaps.values(), Gaps.NONE).describe(CYCLE)}")
            clock.close()
            if cpu0 is not None and cpu1 is not None:
                cpu = cpu1 - cpu0
                print(f"  steal: {1e3 * cpu.steal:.0f} ms of CPU time the hypervisor took during the window")
                print(
                    f"  others: {1e3 * cpu.others:.0f} ms of CPU time used by other processes of this machine during "
                    f"the window (this one and its children, the simulated cell at nice {_nice(proc.pid)}: "
                    f"{1e3 * cpu.ours:.0f} ms)"
                )
            if faulted:
                print(f"  faulted: {', '.join(f'{name} ({why})' for name, why in reasons.items())}")
                # what the simulated cell said meanwhile (its log goes with the temporary directory): each
                # message once, the first ten, since a faulted arm's devices repeat theirs
                seen: set[str] = set()
                for line in (Path(tmp) / "sim.log").read_text(errors="replace").splitlines():
                    message = line.split(" ", 2)[-1]
                    if message not in seen and len(seen) < 10:
                        seen.add(message)
                        print(f"  sim: {line}")
            if published is not None:
                print(f"  bus: {published} messages published on NATS during the window")
        finally:
            if bus is not None:
                await bus.close()
            proc.terminate()
            proc.wait(timeout=10)
    work = np.asarray(tick_work) * 1e6
    checks = np.asarray(check_work) * 1e6
    print(
        f"  tick_work: p50 {np.percentile(work, 50):.0f} us p99 {np.percentile(work, 99):.0f} us "
        f"(one arm's tick: feedback, guard, collision check, write, FK, forces)"
    )
    print(
        f"  collision_check: {checks.size} checks p50 {np.percentile(checks, 50):.0f} us "
        f"p99 {np.percentile(checks, 99):.0f} us (whole cell, one arm's pairs)"
    )
    missed = sum((after[n] - before[n]).missed for n in after)
    lat = np.concatenate(lat_all) * 1e6
    tick = np.concatenate(tick_all) * 1e6
    print(
        f"stream: {len(arms)} arms {seconds:g} s missed_cycles {missed} "
        f"setpoint_latency p50 {np.percentile(lat, 50):.0f} us p99 {np.percentile(lat, 99):.0f} us"
    )
    print(f"tick_lateness: p99 {np.percentile(tick, 99):.0f} us max {tick.max():.0f} us")


def _loop_factory(choice: str) -> tuple[str, Callable[[], asyncio.AbstractEventLoop] | None]:
    """The event loop to run the gateway on: asyncio's (the service's) or uvloop, for comparison."""
    if choice == "uvloop":
        try:
            import uvloop
        except ImportError:
            raise SystemExit("uvloop is not installed") from None
        return "uvloop", uvloop.new_event_loop
    return "asyncio", None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aramis bench gateway", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="measured streaming time")
    parser.add_argument("--no-collision", action="store_true", help="collision checking off (for comparison)")
    parser.add_argument("--no-bus", action="store_true", help="no NATS: nothing published (for comparison)")
    parser.add_argument(
        "--loop",
        choices=["asyncio", "uvloop"],
        default="asyncio",
        help="event loop: asyncio's, the one the service runs on (services.robot_gateway.main), or uvloop",
    )
    args = parser.parse_args(list(argv or []))
    # As the service's entry point does (shared.realtime); the simulated cell's process asks for its own.
    sched = enter_realtime(ServiceSettings().realtime_priority, what="the gateway's control loop (bench)")
    loop_name, factory = _loop_factory(args.loop)
    print(f"  scheduling: {sched.policy} priority {sched.priority} ({sched.reason}), event loop {loop_name}")
    with asyncio.Runner(loop_factory=factory) as runner:
        runner.run(_run(args.seconds, not args.no_collision, not args.no_bus))
    return 0
