"""``aramis bench knots``: the learned knot instantiated at new places through a whole ``aramis up`` (issue 18).

Prints, after lines of its own (two spaces in front), the line read by a program::

    instantiate: p50 <ms> ms p99 <ms> ms

One system (the embedded default: a NATS server, SQLite, the simulated cell, the gateway, skill learning, the
planner, one fluid worker) on free ports. The built-in knot task learns two generated demonstrations (seeds 0 and
1, through the pipeline as a user's upload goes), laid out for the cell's jaws' ends (``jaws`` of the generator:
the recorded tip is V, and the jaws' ends are where the story puts the thread; ``--layout tips``: the generator's
default, laid out for the recorded tips). Then ``--placements`` (default 100)
new places: anchors drawn uniformly on the tissue within ``--radius`` (default 15 mm) of where the demonstrations
tied the knot, each turned by a yaw drawn from +-20 degrees, the tracks planned ahead from the demonstrations'
starts. Each is one ``POST /api/skill_learning/tasks/<id>/skills`` through the frontend, timed from the request
to the answer:
the knowledge base, the instantiation with every 2-D primitive at the fluid worker over the bus, and the
planner's checks of every sample (inverse kinematics, limits, port, whole-cell collision). The first request,
which warms the fluid worker's compiled kernels, is made before and not counted.

Own lines: how many placements passed every check, the violations by check, and the service's own split of
each request (instantiation, checks).

Then, read by a program as well::

    knots: <S> of <n> tied
    failure: <reason> <count>        (one line per reason)

A placement that passed every check is executed in the world model in lockstep
(:mod:`services.device_sim.lockstep`), with the thread a rope (``ThreadConfig.model = "rope"``) stitched at the
place's anchor, its loose end where the assistant's track starts (the task's initial condition: the assistant
holds it), and judged by :func:`services.device_sim.lockstep.judge_knot`. The world, not the planner, gets each
placement's calibration error: every robot's mount moved by ``--calibration-mm`` (2 mm: the thesis' 1-3 mm of
absolute accuracy, 6.2) and turned by ``--calibration-deg`` (0.5 degrees: "usually do not exceed one degree",
3.3.6) in random directions, and ``--play`` rad of backlash on the instrument joints. A placement the checks
refused is not executed (a robot never moves on a failed check); its reason is "refused: " and the checks that
failed. ``--execute-refused K`` executes the first K refused placements in the world anyway, for a line of its
own on what the open-loop skill would have left (diagnosis only; the count above does not include them).

The rope runs from the needle (in the right gripper at its start) through the stitch at the anchor to the loose
end (in the assistant's); a knot or a throw of its two strands counts (the judge's module docstring).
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
from typing import Any

import httpx
import numpy as np

from services.device_sim.lockstep import JointTrack, KnotVerdict, execute_in_world, judge_knot, perturbed_cell
from services.device_sim.world import World
from services.skill_learning.core.demonstration import cell_jaws
from shared.cell import load_cell, parse_cell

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


LEARNED_FORCE = 1.0  # N: the knot task's tightening force (the generator's pull), the judge's lower bound
NEEDLE_STRAND = 0.08  # m: the needle's strand, from the stitch to the needle in the right gripper


def execute(skill: dict[str, Any], rng: np.random.Generator, args: argparse.Namespace) -> KnotVerdict:
    """One instantiated skill executed in the world model in lockstep and judged (module docstring)."""
    arm_of: dict[str, str] = skill["arms"]
    times = np.asarray(skill["preview_times"], dtype=np.float64)
    tracks = {p["arm"]: JointTrack.from_preview(times, p["joints"], p["instrument"]) for p in skill["preview"]}
    # The world's own cell, calibration error included; the thread laid into its jaws' ends at the start (the
    # planner's "tip" is V, jaw_length behind them, and the error moves them off the planned ones).
    cell = perturbed_cell(
        load_cell("aramis"), rng, translation=args.calibration_mm * 1e-3, rotation_deg=args.calibration_deg
    )
    first = World(cell)
    t0 = float(times[0])
    first.update(
        0.0,
        {name: tr.at(t0)[0] for name, tr in tracks.items()},
        {name: inst for name, tr in tracks.items() if (inst := tr.at(t0)[1]) is not None},
    )
    tips = {name: arm["tip"] for name, arm in first.state()["arms"].items() if arm["tip"] is not None}
    data = cell.model_dump()
    data["world"]["thread"] = {
        "model": "rope",
        "anchor": skill["place"]["anchor"],
        "free_end": tips[arm_of["assistant"]],  # the assistant holds the loose end
        "needle_end": tips[arm_of["right"]],  # the right gripper holds the needle
        "needle_length": NEEDLE_STRAND,
        "tension_resolution": 0.5,
    }
    cell = parse_cell(data)
    run = execute_in_world(World(cell), tracks, play=args.play)
    return judge_knot(run, learned_force=LEARNED_FORCE)


def run(n: int, radius: float, seed: int, args: argparse.Namespace) -> list[str]:
    from tests.services.skill_learning.skill_setup import learn_knot, learned_starts
    from tests.system import running_system

    rng = np.random.default_rng(seed + 1)
    outcomes: Counter[str] = Counter()
    diagnosis: Counter[str] = Counter()
    refused_run = 0

    lines: list[str] = []
    with tempfile.TemporaryDirectory(prefix="aramis-bench-knots-") as tmp:
        with running_system(Path(tmp), services=SERVICES, deadline=240.0) as system:
            with httpx.Client(base_url=system.url, timeout=120.0) as api:
                task = learn_knot(api, jaws=cell_jaws(load_cell("aramis")) if args.layout == "jaws" else None)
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
                    failed = sorted({v["check"] for v in skill["violations"]})
                    checks.update(failed)
                    if skill["feasible"]:
                        verdict = execute(skill, rng, args)
                        outcomes["tied" if verdict.tied else str(verdict.reason)] += 1
                    else:
                        outcomes["refused: " + ",".join(failed)] += 1
                        if refused_run < args.execute_refused:
                            refused_run += 1
                            verdict = execute(skill, rng, args)
                            diagnosis["tied" if verdict.tied else str(verdict.reason)] += 1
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
    if refused_run:
        lines.append(
            f"  knots: {refused_run} refused placements executed in the world anyway (not counted): "
            + ", ".join(f"{reason} {k}" for reason, k in sorted(diagnosis.items()))
        )
    lines.append(f"instantiate: p50 {np.percentile(ms, 50):.0f} ms p99 {np.percentile(ms, 99):.0f} ms")
    lines.append(f"knots: {outcomes['tied']} of {n} tied")
    for reason, k in sorted(outcomes.items()):
        if reason != "tied":
            lines.append(f"failure: {reason} {k}")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aramis bench knots", description=__doc__.split("\n\n")[0])
    parser.add_argument("--placements", type=int, default=100)
    parser.add_argument("--radius", type=float, default=0.015, help="m about the learned anchor")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--calibration-mm", type=float, default=2.0, help="mount displacement of each robot, mm")
    parser.add_argument("--calibration-deg", type=float, default=0.5, help="mount rotation of each robot, degrees")
    parser.add_argument("--play", type=float, default=0.01, help="backlash of the instrument joints, rad")
    parser.add_argument("--execute-refused", type=int, default=0, help="execute this many refused ones anyway")
    parser.add_argument(
        "--layout",
        choices=("jaws", "tips"),
        default="jaws",
        help="demonstrations laid out for the jaws' ends (default) or for the recorded tips (the generator's default)",
    )
    args = parser.parse_args(argv)
    with one_thread():
        out = run(args.placements, args.radius, args.seed, args)
    for line in out:
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
