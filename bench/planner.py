"""``aramis bench planner``: key-frame planning and its checks, the TCB splines, point-to-point moves, execution.

Prints, after lines of its own (read by a program, keep the format)::

    plan: 1000 trajectories 4 arms 8 key-frames 10 s p50 <ms> ms p99 <ms> ms
    tcb: max deviation from splines.KochanekBartels <m> m
    p2p: 10000 random state-to-state moves ruckig duration ratio <R> max jerk ratio <J>
    execute: 4 arms 10 s tracking_error p99 <mm> mm refused <n>

* ``plan``: random trajectories of the built-in cell's four arms, each arm's track eight tip-pose key-frames
  (the first its home posture, the others within ``--radius`` of it, straight instruments through the port,
  random jaw, random tension and bias in [-0.3, 0.3], continuity 0) over 10 s; one trajectory's time is its
  interpolation, the inverse kinematics of every sample and every check of
  :func:`services.planner.core.feasibility.check_plan` (guard, instrument, port, whole-cell collision), in this
  process, one after the other. Lines of its own: how many were feasible and the checks that refused the others.
* ``tcb``: positions of :func:`services.planner.core.interpolation.tcb_hermite` against
  ``splines.KochanekBartels`` (clamped at rest) on 2000 random key-frame sets, 2000 times each.
* ``p2p``: :func:`bench.p2p.run_p2p`.
* ``execute``: the simulated cell, an embedded nats-server and the robot gateway service, each its own process
  as in ``aramis up``; every arm enabled and homed; one feasible 10 s trajectory of all four arms (seeded), planned
  from where they stand, checked, played by the gateway; the tracking error (tip at the measured joints against
  the tip at the setpoint of the same tick, :func:`services.planner.executor.tracking_error`) over every tick of
  every arm, and the setpoints the gateway refused meanwhile (its ``rejection`` messages on the bus).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from services.planner.core.feasibility import check_plan
from services.planner.core.plan import CellPlanner, keyframe_from_posture
from services.planner.schemas import ArmTrack, Keyframe, Space, TrajectoryDefinition
from shared.cell import CellConfig, load_cell
from shared.schemas.geometry import Pose

PERIOD = 0.003


def straight_pose(planner: CellPlanner, arm: str, tip: np.ndarray) -> Pose:
    """A straight instrument of ``arm`` through its port with the virtual point V at ``tip`` (x_V along the shaft)."""
    kin = planner.limits[arm].kin
    assert kin is not None
    x = tip - kin.port
    x /= np.linalg.norm(x)
    y = np.cross([0.0, 1.0, 0.0], x)
    y /= np.linalg.norm(y)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, np.cross(x, y)], axis=1)
    T[:3, 3] = tip
    return Pose.from_matrix(T, frame="0")


def random_trajectory(
    planner: CellPlanner,
    rng: np.random.Generator,
    *,
    arms: Sequence[str] = ("arm1", "arm2", "arm3", "arm4"),
    keyframes: int = 8,
    duration: float = 10.0,
    radius: float = 0.006,
    start: dict[str, tuple[np.ndarray, np.ndarray | None]] | None = None,
) -> TrajectoryDefinition:
    tracks = []
    for arm in arms:
        q, inst = start[arm] if start is not None else planner.home(arm)
        assert inst is not None
        k0 = keyframe_from_posture(planner, arm, q, inst, 0.0, Space.POSE)
        assert k0.pose is not None
        home = np.asarray(k0.pose.position)
        lim = planner.limits[arm].instrument_limits
        jaw_hi = 0.0 if lim is None else min(0.6, float(lim[3, 1]))
        kfs = [k0]
        for i in range(1, keyframes):
            last = i == keyframes - 1
            tip = home if last else home + rng.uniform(-radius, radius, 3)
            # no continuity: C != 0 breaks the velocity at the key-frame, which the per-cycle acceleration check refuses
            T, B = rng.uniform(-0.3, 0.3, 2)
            C = 0.0
            kfs.append(
                Keyframe(
                    time=duration * i / (keyframes - 1),
                    pose=k0.pose if last else straight_pose(planner, arm, tip),
                    jaw=k0.jaw if last else float(rng.uniform(0.0, jaw_hi)),
                    tension=float(T),
                    continuity=float(C),
                    bias=float(B),
                )
            )
        tracks.append(ArmTrack(arm=arm, keyframes=kfs))
    return TrajectoryDefinition(tracks=tracks)


def run_plan(cell: CellConfig, n: int, seed: int) -> list[str]:
    planner = CellPlanner(cell, PERIOD)
    rng = np.random.default_rng(seed)
    definitions = [random_trajectory(planner, rng) for _ in range(n)]
    check_plan(planner, planner.plan(definitions[0]))  # compiled kernels loaded before the clock runs
    times = []
    refused: dict[str, int] = {}
    feasible = 0
    for d in definitions:
        t0 = time.perf_counter()
        violations = check_plan(planner, planner.plan(d))
        times.append(time.perf_counter() - t0)
        if violations:
            for check in {v.check for v in violations}:
                refused[check] = refused.get(check, 0) + 1
        else:
            feasible += 1
    ms = np.asarray(times) * 1e3
    lines = [
        f"  plan: {feasible} of {n} feasible; refused by {refused or 'nothing'}; "
        f"mean {ms.mean():.1f} ms max {ms.max():.1f} ms"
    ]
    lines.append(
        f"plan: {n} trajectories 4 arms 8 key-frames 10 s p50 {np.percentile(ms, 50):.1f} ms "
        f"p99 {np.percentile(ms, 99):.1f} ms"
    )
    return lines


def run_tcb(n: int, seed: int) -> list[str]:
    import splines

    from services.planner.core.interpolation import tcb_hermite

    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(n):
        k = int(rng.integers(3, 12))
        times = np.cumsum(rng.uniform(0.05, 3.0, k))
        points = rng.normal(scale=0.1, size=(k, 3))
        tcb = rng.uniform(-1.0, 1.0, (k, 3))
        ref = splines.KochanekBartels(
            list(points), grid=list(times), tcb=tcb[1:-1], endconditions=([0.0] * 3, [0.0] * 3)
        )
        t = np.linspace(times[0], times[-1], 2000)
        worst = max(worst, float(np.max(np.abs(tcb_hermite(times, points, tcb).evaluate(t)[0] - ref.evaluate(t)))))
    return [f"tcb: max deviation from splines.KochanekBartels {worst:.3g} m"]


async def _execute(seed: int, duration: float) -> list[str]:
    import tempfile
    from pathlib import Path

    import httpx

    from bench.gateway import CYCLE, _ready, start_gateway, stop_process
    from bench.sim import _start_sim
    from services.planner.executor import gateway_body, tick_errors
    from shared import topics
    from shared.bus import EmbeddedNats, _connect_client
    from shared.cell import home_postures

    lines: list[str] = []
    with tempfile.TemporaryDirectory(prefix="aramis-bench-planner-") as tmp_name:
        tmp = Path(tmp_name)
        sim, sim_url = _start_sim(tmp, CYCLE)
        gateway = None
        nats = EmbeddedNats(store_dir=tmp / "nats", log_dir=tmp / "nats-logs")
        nats.start()
        try:
            gateway, url, cell = await start_gateway(tmp, sim_url, nats.url)
            nc = await _connect_client(nats.url, name="bench-planner", connect_timeout=5)
            refused: list[dict[str, object]] = []

            async def on_rejection(msg: Any) -> None:
                refused.append(json.loads(msg.data))

            await nc.subscribe(topics.ARM_REJECTION_ALL, cb=on_rejection)
            planner = CellPlanner(cell, PERIOD)
            names = [a.name for a in cell.arms]
            async with httpx.AsyncClient(base_url=url, timeout=30.0) as client:
                homes = {name: home_postures(cell)[name][0] for name in names}
                await _ready(client, homes, time.monotonic() + 60.0)
                where: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
                for a in (await client.get("/api/arms")).json()["data"]:
                    inst = a.get("instrument")
                    where[a["arm"]] = (
                        np.asarray(a["setpoint_js"]),
                        None if inst is None else np.asarray(inst["setpoint_js"]),
                    )
                rng = np.random.default_rng(seed)
                draws = 0
                while True:  # the seeded draws until one passes every check
                    draws += 1
                    plan = planner.plan(random_trajectory(planner, rng, arms=names, duration=duration, start=where))
                    if not check_plan(planner, plan):
                        break
                    if draws == 50:
                        raise SystemExit("no feasible trajectory in 50 draws")
                lines.append(f"  execute: draw {draws} passed every check; {plan.times.shape[0]} samples per arm")
                refused.clear()
                r = await client.post("/api/trajectories", json=gateway_body(plan, "bench planner"))
                if r.status_code != 201:
                    raise SystemExit(f"the gateway refused the trajectory: {r.status_code} {r.text}")
                tid = r.json()["id"]
                end = time.monotonic() + duration + 60.0
                while (status := (await client.get(f"/api/trajectories/{tid}")).json())["state"] in (
                    "running",
                    "paused",
                ):
                    if time.monotonic() > end:
                        raise SystemExit(f"trajectory {tid} did not end: {status}")
                    await asyncio.sleep(0.1)
                await asyncio.sleep(0.2)  # rejection messages still on their way
                record = (await client.get(f"/api/trajectories/{tid}/record")).json()
            await nc.close()
        finally:
            stop_process(gateway)
            sim.terminate()
            sim.wait(timeout=10)
            nats.stop()
    errors = []
    for arm, rec in record["arms"].items():
        err, unit = tick_errors(planner, arm, rec)
        if unit != "mm":
            raise SystemExit(f"{arm}: no instrument tip to measure the tracking error at")
        errors.append(err)
        lines.append(
            f"  execute: {arm} {err.shape[0]} ticks tracking_error p50 {np.percentile(err, 50):.3f} mm "
            f"p99 {np.percentile(err, 99):.3f} mm max {err.max():.3f} mm"
        )
    every = np.concatenate(errors)
    reason = status.get("reason")
    lines.append(f"  execute: the trajectory ended {status['state']}" + (f": {reason}" if reason else ""))
    lines.append(
        f"execute: {len(record['arms'])} arms {duration:g} s tracking_error p99 {np.percentile(every, 99):.3f} mm "
        f"refused {len(refused)}"
    )
    return lines


def run_execute(seed: int, duration: float = 10.0) -> list[str]:
    return asyncio.run(_execute(seed, duration))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aramis bench planner", description=__doc__.split("\n\n")[0])
    parser.add_argument("--trajectories", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip", nargs="*", default=[], choices=["plan", "tcb", "p2p", "execute"])
    args = parser.parse_args(argv)
    cell = load_cell("aramis")
    out: list[str] = []
    if "plan" not in args.skip:
        out += run_plan(cell, args.trajectories, args.seed)
    if "tcb" not in args.skip:
        out += run_tcb(2000, args.seed)
    if "p2p" not in args.skip:
        from bench.p2p import run_p2p

        out += run_p2p(10000, args.seed)
    if "execute" not in args.skip:
        out += run_execute(args.seed)
    own = [line for line in out if line.startswith("  ")]
    for line in own + [line for line in out if not line.startswith("  ")]:
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
