"""``aramis bench skill``: segmentation against the ground truth, rejection of invalid demonstrations, pipeline time.

Prints, after lines saying what ran (read by a program, keep the format)::

    segmentation: <n> demos <pct>% boundaries within 50 ms
    rejection: <k>/<n> invalid rejected with the right reason
    pipeline: 60 s demo <ms> ms

and before them a ``knowledge:`` line of its own: the knowledge base over ``--kb-demos`` (default 6, as in
thesis 6.2) valid demonstrations, its build time and the synchronization mapping it chose, with both
held-out errors.

All demonstrations come from
:func:`services.skill_learning.core.demonstration.knot_tying_demonstration`
(the built-in knot-tying task of thesis 5.6, three tracks at the gateway's
3 ms rate) and go through
:func:`services.skill_learning.core.pipeline.run_pipeline` (thesis 5.7.1-5.7.3)
with its default settings, as the REST submission does.

segmentation: the valid demonstrations of seeds 0 .. ``--demos`` - 1
(default 50). Each of the task's 15 tasklets has two boundaries, its start
and its end, as :attr:`GroundTruth.tasklets` gives them (a tasklet runs from
its predecessor's end event, 0 for a track's first, to its own end event;
a movement cluster counts from its start). Both are compared with the
primitive's ``t_start`` and ``t_end``; a boundary is within when
|found - true| <= 50 ms. A demonstration that is rejected, or a tasklet
without a primitive, counts all its boundaries as missed. ``pct`` is the
share of within boundaries over all demos, one decimal.

rejection: ``--rejection-seeds`` (default 10) seeds of each invalid variant.
A rejection is right when :class:`shared.errors.DemonstrationRejected` is
raised with ``field`` = :attr:`GroundTruth.defect_tasklet` and
``details["reason"]`` the one the variant implies:

* ``missing_gripper_close`` -> ``no_event`` at left.4: the left gripper never
  closes, so the tasklet that ends with that close finds no event at all;
* ``wrong_order`` -> ``only_earlier_event`` at left.4: the close exists but
  comes right after the winding, before left.3 ends, so the only matching
  event lies before where left.4 may end (tasklets in the wrong order);
* ``not_planar`` -> ``not_planar`` at right.2: the winding leaves its plane
  by a 6 mm wave, and the 2-D plane fit of feature extraction rejects it
  above its MSE threshold.

Any other outcome (accepted, another tasklet, another reason) counts as
wrong; the wrong ones are listed on their own lines before the result, as are the
boundaries off by more than 50 ms (signed: found - true).

pipeline: a valid demonstration of 60 s. The generated ones last about 17 s
with moves at a surgeon's speed; slowing the moves to fill a minute would
make them slower than the movement-cluster criterion (1.5 mm in 0.2 s) and
no longer a demonstration of the task, so the waits between moves are
stretched instead (``hesitation``, chosen so that the demonstration lasts
60 s to within a sample by secant steps). ``<ms>`` is the
median wall time of ``--runs`` (default 7) calls of ``run_pipeline`` on it
after one warm-up call, each from the raw tracks (detection, smoothing,
decomposition, features).

BLAS and the OpenMP runtime are pinned to one thread (environment before
NumPy loads, and threadpoolctl where installed), so timings do not depend on
the cores a shared machine happens to have free.
"""

from __future__ import annotations

# isort: off
from bench._threads import one_thread  # first: it pins the thread counts before NumPy loads
# isort: on

import argparse
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass

from services.skill_learning.core.builtin_tasks import knot_tying_task
from services.skill_learning.core.demonstration import (
    SAMPLE_PERIOD,
    Demonstration,
    Variant,
    knot_tying_demonstration,
)
from services.skill_learning.core.features import features_to_json
from services.skill_learning.core.knowledge import DemonstrationFeatures, knowledge_base
from services.skill_learning.core.pipeline import run_pipeline
from services.skill_learning.core.tasks import Task
from shared.errors import DemonstrationRejected

TOLERANCE = 0.05  # s, the tolerance for primitive boundaries (the segmentation line's 50 ms)
TARGET_DURATION = 60.0  # s
EXPECTED_REASON = {
    Variant.MISSING_GRIPPER_CLOSE: "no_event",
    Variant.WRONG_ORDER: "only_earlier_event",
    Variant.NOT_PLANAR: "not_planar",
}


@dataclass
class Segmentation:
    demos: int
    within: int
    boundaries: int
    rejected: list[str]
    missed: list[str]

    @property
    def pct(self) -> float:
        return 100.0 * self.within / self.boundaries if self.boundaries else 0.0


def segmentation(task: Task, seeds: Sequence[int]) -> Segmentation:
    within = total = 0
    rejected: list[str] = []
    missed: list[str] = []
    for seed in seeds:
        d = knot_tying_demonstration(seed)
        truth = {x.id: x for x in d.truth.tasklets}
        total += 2 * len(truth)
        try:
            found = {p.tasklet: p for p in run_pipeline(task, d.track_data()).primitives}
        except DemonstrationRejected as exc:
            rejected.append(f"seed {seed}: {exc.message}")
            continue
        for tid, tt in truth.items():
            p = found.get(tid)
            if p is None:
                missed.append(f"seed {seed} {tid}: no primitive")
                continue
            for which, got, want in (("start", p.t_start, tt.t_start), ("end", p.t_end, tt.t_end)):
                if abs(got - want) <= TOLERANCE:
                    within += 1
                else:
                    missed.append(f"seed {seed} {tid} {which}: {1e3 * (got - want):+.0f} ms")
    return Segmentation(len(seeds), within, total, rejected, missed)


def rejection(task: Task, seeds: Sequence[int]) -> tuple[int, int, list[str]]:
    right = total = 0
    wrong: list[str] = []
    for variant, reason in EXPECTED_REASON.items():
        for seed in seeds:
            d = knot_tying_demonstration(seed, variant=variant)
            total += 1
            where = f"{variant.value} seed {seed}"
            try:
                run_pipeline(task, d.track_data())
            except DemonstrationRejected as exc:
                got = exc.details.get("reason")
                if exc.field == d.truth.defect_tasklet and got == reason:
                    right += 1
                else:
                    wrong.append(
                        f"{where}: rejected at {exc.field} ({got}), expected {d.truth.defect_tasklet} ({reason})"
                    )
                continue
            wrong.append(f"{where}: accepted, expected a rejection at {d.truth.defect_tasklet} ({reason})")
    return right, total, wrong


def minute_demonstration(seed: int) -> tuple[Demonstration, float]:
    """A valid demonstration of 60 s and the hesitation that stretched it to that."""
    # secant steps: the schedule is affine in the hesitation up to which track ends last and the sample grid
    h0, h1 = 1.0, 2.0
    d0 = knot_tying_demonstration(seed, hesitation=h0).duration
    d = knot_tying_demonstration(seed, hesitation=h1)
    for _ in range(6):
        if abs(d.duration - TARGET_DURATION) < SAMPLE_PERIOD or d.duration == d0:
            break
        h0, h1, d0 = h1, h1 + (TARGET_DURATION - d.duration) * (h1 - h0) / (d.duration - d0), d.duration
        d = knot_tying_demonstration(seed, hesitation=h1)
    return d, h1


def pipeline_time(task: Task, d: Demonstration, runs: int) -> float:
    tracks = d.track_data()
    run_pipeline(task, tracks)  # warm-up: imports, caches
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        run_pipeline(task, tracks)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def knowledge(task: Task, demos: int) -> tuple[float, list[str]]:
    """The knowledge base over the valid demonstrations of seeds 0 .. demos - 1: its time (ms, one build, the
    synchronization networks trained leave-one-out) and per synchronized tasklet the mapping chosen."""
    sources = []
    for seed in range(demos):
        features = features_to_json(run_pipeline(task, knot_tying_demonstration(seed).track_data()).features)
        sources.append(DemonstrationFeatures(seed + 1, seed + 1, features))
    t0 = time.perf_counter()
    kb = knowledge_base(task, sources)
    ms = (time.perf_counter() - t0) * 1e3
    lines = []
    for tid, entry in kb["tasklets"].items():
        m = entry.get("mapping")
        if m is None:
            continue

        def mm(x: float | None) -> str:
            return "-" if x is None else f"{1e3 * x:.3f} mm"

        lines.append(f"{tid} {m['kind']} (held-out affine {mm(m['affine_error'])}, network {mm(m['network_error'])})")
    return ms, lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aramis bench skill", description=__doc__.splitlines()[0])
    parser.add_argument("--demos", type=int, default=50, help="valid demonstrations (seeds 0 .. N-1)")
    parser.add_argument("--rejection-seeds", type=int, default=10, help="seeds per invalid variant")
    parser.add_argument("--runs", type=int, default=7, help="timed pipeline runs (after one warm-up)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the 60 s demonstration")
    parser.add_argument("--kb-demos", type=int, default=6, help="demonstrations in the knowledge base (>= 1)")
    args = parser.parse_args(list(argv or []))
    if args.demos < 1 or args.rejection_seeds < 1 or args.runs < 1 or args.kb_demos < 1:
        parser.error("--demos, --rejection-seeds, --runs and --kb-demos must be at least 1")
    task = knot_tying_task()
    with one_thread():
        seg = segmentation(task, range(args.demos))
        right, total, wrong = rejection(task, range(args.rejection_seeds))
        d, h = minute_demonstration(args.seed)
        ms = pipeline_time(task, d, args.runs)
        kb_ms, mappings = knowledge(task, args.kb_demos)
    print(
        f"ran: {seg.demos} valid demos ({seg.boundaries} boundaries, start and end of every tasklet), "
        f"{total} invalid ({args.rejection_seeds} seeds x {len(EXPECTED_REASON)} variants), "
        f"pipeline on seed {args.seed} stretched to {d.duration:.3f} s (hesitation {h:.2f}), "
        f"median of {args.runs} runs"
    )
    for line in seg.rejected:
        print(f"valid demo rejected: {line}")
    for line in seg.missed:
        print(f"boundary off: {line}")
    for line in wrong:
        print(f"wrong rejection: {line}")
    print(f"knowledge: {args.kb_demos} demos {kb_ms:.0f} ms; synchronization mapping " + "; ".join(mappings))
    print(f"segmentation: {seg.demos} demos {seg.pct:.1f}% boundaries within 50 ms")
    print(f"rejection: {right}/{total} invalid rejected with the right reason")
    print(f"pipeline: 60 s demo {ms:.0f} ms")
    return 0
