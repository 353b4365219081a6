"""``aramis bench knots``: the learned knot instantiated at new places through a whole ``aramis up`` (issue 18).

Prints, after lines of its own (two spaces in front), the line read by a program::

    instantiate: p50 <ms> ms p99 <ms> ms

One system (the embedded default: a NATS server, SQLite, the simulated cell, the gateway, skill learning, the
planner, one fluid worker) on free ports. The built-in knot task learns two generated demonstrations (seeds 0
and 1, through the pipeline as a user's upload goes). Then ``--placements`` (default 100) new places: anchors
drawn uniformly on the tissue within ``--radius`` (default 15 mm) of where the demonstrations tied the knot,
each turned by a yaw drawn from +-20 degrees, the tracks planned ahead from the demonstrations' starts. Each is
one ``POST /api/skill_learning/tasks/<id>/skills`` through the frontend, timed from the request to the answer:
the knowledge base, the instantiation with every 2-D primitive at the fluid worker over the bus, and the
planner's checks of every sample (inverse kinematics, limits, port, whole-cell collision). The first request,
which warms the fluid worker's compiled kernels, is made before and not counted.

Own lines: how many placements passed every check, the violations by check, and the service's own split of
each request (instantiation, checks).

Not printed: the issue's ``knots: S of 100 tied``. Judging a knot needs the suture in the world model (a
rope that winds, is grasped and pulled tight) executed in lockstep and the knot oracle (``shared/knots.py``)
on its curve; the world model's thread is a straight elastic string between its two ends, which cannot form
a knot, so no count of tied knots would mean anything.
"""

from __future__ import annotations

# isort: off
from bench._threads import one_thread  # first: it pins the thread counts before NumPy loads
# isort: on

import argparse
import math
import statistics
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import httpx
import numpy as np

SERVICES = {"device_sim", "robot_gateway", "frontend", "skill_learning", "planner", "fluid_worker"}
LEARNED_ANCHOR = np.array([0.0, 0.90, 0.0])  # the cell's thread anchor, where the generator ties its knot


def placements(n: int, radius: float, seed: int) -> list[dict[str, object]]:
    """``n`` places on the tissue (y = 0.90): uniform on the disc of ``radius`` about the learned anchor."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        r = radius * math.sqrt(rng.uniform())
        phi = rng.uniform(0.0, 2.0 * math.pi)
        anchor = LEARNED_ANCHOR + np.array([r * math.cos(phi), 0.0, r * math.sin(phi)])
        out.append({"anchor": anchor.round(6).tolist(), "yaw_deg": round(float(rng.uniform(-20.0, 20.0)), 3)})
    return out


def run(n: int, radius: float, seed: int) -> list[str]:
    from tests.services.skill_learning.skill_setup import learn_knot, learned_starts
    from tests.system import running_system

    lines: list[str] = []
    with tempfile.TemporaryDirectory(prefix="aramis-bench-knots-") as tmp:
        with running_system(Path(tmp), services=SERVICES, deadline=240.0) as system:
            with httpx.Client(base_url=system.url, timeout=120.0) as api:
                task = learn_knot(api)
                starts = learned_starts(api, task)
                url = f"/api/skill_learning/tasks/{task}/skills"
                warm = api.post(url, json={"starts": starts})
                if warm.status_code != 201:
                    raise SystemExit(f"the first instantiation failed: {warm.status_code} {warm.text}")
                wall: list[float] = []
                split: list[tuple[float, float]] = []
                feasible = 0
                checks: Counter[str] = Counter()
                for place in placements(n, radius, seed):
                    t0 = time.perf_counter()
                    r = api.post(url, json={**place, "starts": starts})
                    wall.append(time.perf_counter() - t0)
                    if r.status_code != 201:
                        raise SystemExit(f"instantiation at {place} failed: {r.status_code} {r.text}")
                    skill = r.json()
                    split.append((skill["timing"]["instantiate_s"], skill["timing"]["check_s"]))
                    feasible += bool(skill["feasible"])
                    checks.update({v["check"] for v in skill["violations"]})
    ms = np.asarray(wall) * 1e3
    lines.append(f"  instantiate: {n} places within {radius * 1e3:g} mm, yaw +-20 deg; {feasible} passed every check")
    lines.append(
        "  instantiate: placements failing each check: "
        + (", ".join(f"{c} {k}" for c, k in sorted(checks.items())) or "none")
    )
    inst = statistics.median(s for s, _ in split) * 1e3
    chk = statistics.median(c for _, c in split) * 1e3
    lines.append(
        f"  instantiate: median split: instantiation {inst:.0f} ms, planner checks {chk:.0f} ms; max {ms.max():.0f} ms"
    )
    lines.append(f"instantiate: p50 {np.percentile(ms, 50):.0f} ms p99 {np.percentile(ms, 99):.0f} ms")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aramis bench knots", description=__doc__.split("\n\n")[0])
    parser.add_argument("--placements", type=int, default=100)
    parser.add_argument("--radius", type=float, default=0.015, help="m about the learned anchor")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    with one_thread():
        out = run(args.placements, args.radius, args.seed)
    for line in out:
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
