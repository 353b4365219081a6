"""``aramis bench gateway``: four arms streaming servo_jp through the gateway service, quiet and under load.

Prints, after lines of its own (read by a program, keep the format)::

    stream: 4 arms 60 s missed_cycles <n> setpoint_latency p50 <us> us p99 <us> us
    tick_lateness: p99 <us> us max <us> us
    load: 4 arms 60 s missed_cycles <n> faults <n> estops <n> setpoint_latency p99 <us> us
    sim_cpu: <x> % of one core

Everything runs as in ``aramis up``, each in its own process: an embedded
nats-server, the simulated cell (``aramis sim``'s service, free ports, the
MELFA controllers at 7.11 ms), and the robot gateway service
(``python -m services.robot_gateway``: its API process and its control process).
All four arms are enabled and homed over REST; then this process streams
``servo_jp`` to each arm over NATS every 3 ms (``topics.arm_command``), a slow
sine of the roll about the instrument's shaft (joint 6), which keeps every
instrument on its port. Two windows of ``--seconds`` each:

* ``stream``: the stream alone.
* ``load``: the stream while another process sends the gateway 20 requests/s
  with 2 MB bodies (``move_jp``, refused for their size) and 200 small GETs/s
  (``/api/arms``).

The numbers:

* ``missed_cycles``: controller cycles of the window that got no fresh MOVE,
  summed over the four simulated controllers: the real-time cycles without one,
  plus, for a controller that left the real-time mode during the window (its
  arm faulted), every cycle of the window it did not run (``seconds / 7.11 ms``
  less the cycles it ran), so that a fault never reads as fewer misses.
* ``setpoint_latency``: from the control process accepting a streamed
  ``servo_jp`` (checks done, the stream's target replaced) to its first write
  after it, which carries the first setpoint tracking the new target; over every
  accepted target of every arm in the window (``GET /api/timing``, ``all``).
* ``tick_lateness``: how late each control tick started against its absolute
  3 ms deadline, over every tick of every arm in the window.
* ``faults``: arms in FAULT at the end of the window (each window starts with
  every arm enabled at its home posture: one that faulted before is reset,
  enabled and moved home first); ``estops``: presses of
  the emergency stop the gateway saw (its ``aramis.gateway.switch.emergency_stop.state``
  messages with ``pressed``) during the window; nobody presses it here, so each
  is the switch box's fail-safe taking silence for a press.
* ``sim_cpu``: CPU time of the simulated cell's process over both windows, as
  a percentage of one core's time.

Lines of its own before those: per arm and window, the accepted targets and the
controller counts; per window, ``cpu``: the CPU time of the gateway's API
process, of its control process and of the simulated cell over the window, each
in per cent of one core (``/proc/<pid>/stat``, user + system of all its
threads), and the machine's load average at the window's end; ``steal``
(/proc/stat) and ``others`` (CPU time of the machine's processes that the bench
did not start), which take CPUs from the gateway as the bench's own processes do.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import tomli_w

from bench._stalls import cpu_times
from bench.sim import REPO, _controller_counts, _free_port, _get, _start_sim, cpu_percent, cpu_sample
from shared import topics
from shared.bus import EmbeddedNats, _connect_client
from shared.cell import CellConfig, home_postures

PERIOD = 0.003
CYCLE = 0.00711  # the simulated MELFA controllers' real-time cycle
WARMUP = 1.0
#: Load: requests per second with a 2 MB body, and small GETs per second (issue's figures).
BIG_RATE = 20.0
GET_RATE = 200.0
BIG_BODY = b'{"position": [' + b"0.0, " * 400_000 + b"0.0]}"


def _proc_cpu(pid: int) -> float:
    """CPU seconds (user + system) of process ``pid`` so far."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _tree(pid: int) -> list[int]:
    """``pid`` and its descendants."""
    out = [pid]
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    except OSError:
        return out
    for child in children:
        out += _tree(int(child))
    return out


async def _load(url: str, until: float) -> tuple[int, int]:
    """20 big POSTs and 200 GETs per second at ``url`` until ``until`` (loop time); (posts, gets) answered."""
    loop = asyncio.get_running_loop()
    posts = gets = 0

    async def big() -> None:
        nonlocal posts
        async with httpx.AsyncClient(base_url=url, timeout=10.0) as c:
            deadline = loop.time()
            while loop.time() < until:
                try:
                    await c.post(
                        "/api/arms/arm1/move_jp", content=BIG_BODY, headers={"content-type": "application/json"}
                    )
                    posts += 1
                except httpx.TransportError:
                    posts += 1  # refused as it arrived: the server closed the connection first
                deadline += 1.0 / BIG_RATE
                await asyncio.sleep(max(0.0, deadline - loop.time()))

    async def small() -> None:
        nonlocal gets
        async with httpx.AsyncClient(base_url=url, timeout=10.0) as c:
            deadline = loop.time()
            while loop.time() < until:
                await c.get("/api/arms")
                gets += 1
                deadline += 1.0 / GET_RATE
                await asyncio.sleep(max(0.0, deadline - loop.time()))

    await asyncio.gather(big(), small())
    return posts, gets


def _load_main(url: str, seconds: float) -> None:
    async def run() -> None:
        until = asyncio.get_running_loop().time() + seconds
        posts, gets = await _load(url, until)
        print(f"  load: {posts} posts of {len(BIG_BODY) / 1e6:.1f} MB, {gets} GETs in {seconds:g} s", flush=True)

    asyncio.run(run())


async def _stream(nc: Any, arm: str, q0: np.ndarray, phase: float, until: float) -> int:
    loop = asyncio.get_running_loop()
    subject = topics.arm_command(arm)
    deadline = loop.time()
    sent = 0
    while loop.time() < until:
        q = q0.copy()
        q[5] += np.radians(3.0) * np.sin(2 * np.pi * 0.1 * loop.time() + phase)  # the roll about the shaft
        await nc.publish(subject, json.dumps({"command": "servo_jp", "position": q.tolist()}).encode())
        sent += 1
        deadline += PERIOD
        await asyncio.sleep(max(0.0, deadline - loop.time()))
    return sent


async def _window(
    name: str,
    seconds: float,
    nc: Any,
    client: httpx.AsyncClient,
    sim_url: str,
    homes: dict[str, np.ndarray],
    estops: list[float],
    load_url: str | None,
    pids: dict[str, int],
) -> dict[str, Any]:
    loop = asyncio.get_running_loop()
    until = loop.time() + WARMUP + seconds
    streams = [asyncio.create_task(_stream(nc, arm, q0, 1.7 * i, until)) for i, (arm, q0) in enumerate(homes.items())]
    await asyncio.sleep(WARMUP)
    load = None
    if load_url is not None:
        load = subprocess.Popen([sys.executable, "-m", "bench.gateway", "--load", load_url, "--seconds", str(seconds)])
    await client.delete("/api/timing")
    before = await asyncio.to_thread(_controller_counts, sim_url)
    t0 = time.time()
    cpu0 = {what: cpu_sample(pid) for what, pid in pids.items()}
    sent = await asyncio.gather(*streams)
    cpu1 = {what: cpu_sample(pid) for what, pid in pids.items()}
    timing = (await client.get("/api/timing")).json()
    after = await asyncio.to_thread(_controller_counts, sim_url)
    arms = (await client.get("/api/arms")).json()["data"]
    if load is not None:
        load.wait(timeout=30)
    for arm, n in zip(homes, sent, strict=True):
        d = after[arm] - before[arm]
        t = timing[arm]
        print(
            f"  {name} {arm}: sent {n} accepted {t['setpoints']} controller cycles {d.cycles} missed {d.missed} "
            f"{d.simulator_lateness()} ticks {t['ticks']} state {next(a['state'] for a in arms if a['arm'] == arm)}"
        )
    shares = " ".join(f"{what} {cpu_percent(cpu0[what], cpu1[what]):.1f} %" for what in pids)
    print(f"  {name} cpu: {shares} of one core; load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    faulted = {a["arm"]: a["fault"] for a in arms if a["state"] == "FAULT"}
    if faulted:
        print(f"  {name} faulted: {faulted}")
    expected = int(seconds / CYCLE)
    return {
        "missed": sum((after[n] - before[n]).missed + max(0, expected - (after[n] - before[n]).cycles) for n in after),
        "timing": timing["all"],
        "faults": len(faulted),
        "estops": sum(1 for t in estops if t >= t0),
    }


async def _ready(client: httpx.AsyncClient, homes: dict[str, np.ndarray], until: float) -> None:
    """Every arm ENABLED, homed and standing at its home posture: an arm a fault stopped (in the previous
    window) is reset once the emergency stop is released, enabled and moved home."""

    async def arm_state(arm: str) -> dict[str, Any]:
        state: dict[str, Any] = (await client.get(f"/api/arms/{arm}")).json()
        return state

    for arm, home in homes.items():
        while True:
            a = await arm_state(arm)
            at_home = bool(np.max(np.abs(np.asarray(a["setpoint_js"]) - home)) < 1e-6)
            if a["state"] == "ENABLED" and a["is_homed"] and not a["is_busy"] and a["source"] == "hold" and at_home:
                break
            if time.monotonic() > until:
                raise SystemExit(f"{arm} did not get ready: {a['state']} {a['fault']}")
            if a["state"] == "FAULT":
                await client.post(f"/api/arms/{arm}/reset")  # 409 while the emergency stop is pressed: again
            elif a["state"] == "DISABLED":
                await client.post(f"/api/arms/{arm}/enable")
            elif a["state"] == "ENABLED" and not a["is_busy"] and a["source"] == "hold":
                if not a["is_homed"]:
                    await client.post(f"/api/arms/{arm}/home")
                else:
                    await client.post(f"/api/arms/{arm}/move_jp", json={"position": home.tolist()})
            await asyncio.sleep(0.1)


async def start_gateway(tmp: Path, sim_url: str, nats_url: str) -> tuple[subprocess.Popen[bytes], str, CellConfig]:
    """The robot gateway service (``python -m services.robot_gateway``) of the simulated cell at ``sim_url``,
    on a free port, in a process of its own; its URL and the cell, once its control process answers."""
    data = _get(f"{sim_url}/cell")
    assert data is not None
    cell = CellConfig.model_validate(data)
    cell_file = tmp / "cell.toml"
    cell_file.write_bytes(tomli_w.dumps(cell.model_dump(mode="json", exclude_none=True)).encode())
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARAMIS_")}
    env.update(
        ARAMIS_DATA_DIR=str(tmp / "gateway"),
        ARAMIS_CELL=str(cell_file),
        ARAMIS_NATS_URL=nats_url,
        ARAMIS_ROBOT_GATEWAY_PORT=str(port),
        ARAMIS_LOG_LEVEL="WARNING",
    )
    if "ARAMIS_REALTIME_PRIORITY" in os.environ:
        env["ARAMIS_REALTIME_PRIORITY"] = os.environ["ARAMIS_REALTIME_PRIORITY"]
    log = (tmp / "gateway.log").open("wb")
    gateway = subprocess.Popen(
        [sys.executable, "-m", "services.robot_gateway"], cwd=REPO, env=env, stdout=log, stderr=log
    )
    url = f"http://127.0.0.1:{port}"
    end = time.monotonic() + 90.0
    while _get(f"{url}/api/control") is None:
        if gateway.poll() is not None or time.monotonic() > end:
            stop_process(gateway)
            raise SystemExit(f"the gateway did not start:\n{(tmp / 'gateway.log').read_text()}")
        await asyncio.sleep(0.2)
    return gateway, url, cell


def stop_process(proc: subprocess.Popen[bytes] | None) -> None:
    """SIGTERM, then SIGKILL after 30 s, for a process this bench started."""
    if proc is not None and proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


async def _run(seconds: float) -> None:
    with tempfile.TemporaryDirectory(prefix="aramis-bench-gateway-") as tmp_name:
        tmp = Path(tmp_name)
        sim, sim_url = _start_sim(tmp, CYCLE)
        gateway: subprocess.Popen[bytes] | None = None
        nats = EmbeddedNats(store_dir=tmp / "nats", log_dir=tmp / "nats-logs")
        nats.start()
        try:
            gateway, url, cell = await start_gateway(tmp, sim_url, nats.url)
            nc = await _connect_client(nats.url, name="bench-gateway", connect_timeout=5)
            estops: list[float] = []

            async def on_switch(msg: Any) -> None:
                if json.loads(msg.data).get("pressed"):
                    estops.append(time.time())

            await nc.subscribe(topics.switch_state("emergency_stop"), cb=on_switch)
            async with httpx.AsyncClient(base_url=url, timeout=30.0) as client:
                names = [a.name for a in cell.arms]
                homes = {name: home_postures(cell)[name][0] for name in names}
                await _ready(client, homes, time.monotonic() + 60.0)
                api_pid, control_pid = _tree(gateway.pid)[:2]  # the API process starts the control process
                pids = {"api": api_pid, "control": control_pid, "sim": sim.pid}
                cpu0 = cpu_times()
                sim_time = 0.0
                windows = []
                for name, load_url in (("stream", None), ("load", url)):
                    await _ready(client, homes, time.monotonic() + 60.0)
                    sim_before, wall_before = _proc_cpu(sim.pid), time.perf_counter()
                    windows.append(await _window(name, seconds, nc, client, sim_url, homes, estops, load_url, pids))
                    sim_time += time.perf_counter() - wall_before
                    sim_cpu_s = _proc_cpu(sim.pid) - sim_before
                    windows[-1]["sim_cpu_s"] = sim_cpu_s
                quiet, loaded = windows
                sim_cpu = (quiet["sim_cpu_s"] + loaded["sim_cpu_s"]) / sim_time
                cpu1 = cpu_times()
                gw_cpu = sum(_proc_cpu(p) for p in _tree(gateway.pid))
            await nc.close()
            if cpu0 is not None and cpu1 is not None:
                cpu = cpu1 - cpu0
                print(f"  steal: {1e3 * cpu.steal:.0f} ms of CPU time the hypervisor took during the windows")
                print(
                    f"  others: {1e3 * cpu.others:.0f} ms of CPU time used by processes of this machine the bench "
                    f"did not start, during the windows; the gateway's two processes {gw_cpu:.1f} s since their start"
                )
        finally:
            stop_process(gateway)
            sim.terminate()
            sim.wait(timeout=10)
            nats.stop()
    q = quiet["timing"]
    print(
        f"stream: {len(homes)} arms {seconds:g} s missed_cycles {quiet['missed']} "
        f"setpoint_latency p50 {1e6 * (q['setpoint_latency_p50'] or 0):.0f} us "
        f"p99 {1e6 * (q['setpoint_latency_p99'] or 0):.0f} us"
    )
    print(f"tick_lateness: p99 {1e6 * q['lateness_p99']:.0f} us max {1e6 * q['lateness_max']:.0f} us")
    ld = loaded["timing"]
    print(
        f"load: {len(homes)} arms {seconds:g} s missed_cycles {loaded['missed']} faults {loaded['faults']} "
        f"estops {loaded['estops']} setpoint_latency p99 {1e6 * (ld['setpoint_latency_p99'] or 0):.0f} us"
    )
    print(f"sim_cpu: {100 * sim_cpu:.1f} % of one core")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aramis bench gateway", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of each measured window")
    parser.add_argument("--load", metavar="URL", help=argparse.SUPPRESS)  # the load process of the 'load' window
    args = parser.parse_args(list(argv or []))
    if args.load:
        _load_main(args.load, args.seconds)
        return 0
    asyncio.run(_run(args.seconds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
