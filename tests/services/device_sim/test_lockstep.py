"""Planned joint tracks executed in the world model in lockstep, and the judge of the knot they leave."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from services.device_sim.lockstep import (
    UNSTABLE_STEPS,
    JointTrack,
    _Backlash,
    execute_in_world,
    judge_knot,
    perturbed_cell,
)
from services.device_sim.suture import Suture
from services.device_sim.world import World
from shared.cell import CellConfig, parse_cell
from shared.errors import InvalidInput
from shared.knots import UNKNOT
from tests.curves import open_trefoil
from tests.services.device_sim.test_world import ARAMIS, FREE_END, OPEN, UP, _joints, _rope_cell
from tests.shared.test_knots import _stitched_strands

TREFOIL = (1, -1, 1)
MARGIN = 2e-3  # m: each strand pulled out to its length less this (the throw takes more)


def _track(
    cell: CellConfig, arm: str, path: Callable[[float], tuple[np.ndarray, float]], duration: float
) -> JointTrack:
    """A straight instrument's joints through ``path(t) -> (tip, jaw)`` sampled every 20 ms (as the planner's
    preview is: the lockstep interpolates between samples)."""
    times = np.linspace(0.0, duration, round(duration / 0.02) + 1)
    q, inst = zip(*(_joints(cell, arm, path(t)[0], jaw=path(t)[1]) for t in times), strict=True)
    return JointTrack(times, np.array(q), np.array(inst))


def _grasp_and_pull(start: np.ndarray, end: np.ndarray, duration: float) -> Callable[[float], tuple[np.ndarray, float]]:
    """Open 2 mm above ``start``, close there (0.1 s), then pull straight to ``end`` until ``duration``."""

    def path(t: float) -> tuple[np.ndarray, float]:
        grip = start + 0.002 * UP
        if t < 0.05:
            return grip, OPEN
        if t < 0.1:
            return grip, 0.0
        f = min((t - 0.1) / (duration - 0.1), 1.0)
        return grip + f * (end - grip), 0.0

    return path


def _knotted_world(breaking_force: float) -> tuple[World, CellConfig]:
    """The cell's rope replaced by an overhand knot 15 mm across on 15 mm tails, settled onto the tissue, its first
    end in the stitch, its free end (the other tail) about at the cell's free end."""
    cell = _rope_cell(breaking_force=breaking_force)
    world = World(cell)
    assert world.rope is not None
    c = open_trefoil(2.5e-3, 15e-3)
    curve = np.column_stack([c[:, 0], c[:, 2], c[:, 1]])  # lying flat, its crossings 2.5 mm over each other
    curve += FREE_END + np.array([0.0, 0.003, 0.0]) - curve[-1]
    rope = Suture(curve, world.rope.params)
    rope.pin(0)
    for _ in range(300):  # let it settle onto the tissue
        rope.step(1e-3, tissue=([0.0, 0.90, 0.0], UP))
    world.rope = rope
    return world, cell


def _tightening(world: World, cell: CellConfig) -> dict[str, JointTrack]:
    """arm1 grasping the knotted rope's free end and drawing it along its tail by what the loose knot leaves
    between its ends, less what a tight one keeps (~4 mm) and its stretch, in 1.5 s."""
    rope = world.rope
    assert rope is not None
    free = rope.x[-1].copy()
    tail = (rope.x[-1] - rope.x[-2]) / np.linalg.norm(rope.x[-1] - rope.x[-2])
    slack = rope.length - float(np.linalg.norm(free - rope.x[0]))
    end = free + (slack - 3.5e-3) * tail
    return {"arm1": _track(cell, "arm1", _grasp_and_pull(free, end, 1.5), 1.5)}


def test_an_overhand_knot_pulled_tight_by_a_planned_motion_is_judged_tied() -> None:
    world, cell = _knotted_world(breaking_force=50.0)
    run = execute_in_world(world, _tightening(world, cell))
    verdict = judge_knot(run, learned_force=1.0)
    assert verdict.tied, verdict
    assert verdict.invariant is not None and verdict.invariant.alexander == TREFOIL
    assert 1.0 <= run.max_pull < 50.0
    assert world.state()["thread"]["holders"]["free"] == "arm1"


def test_the_same_pull_with_a_weak_thread_breaks_it_and_the_judge_says_so() -> None:
    world, cell = _knotted_world(breaking_force=0.5)
    run = execute_in_world(world, _tightening(world, cell))
    verdict = judge_knot(run, learned_force=0.2)
    assert not verdict.tied and verdict.reason == "thread broken"


def test_a_thread_that_runs_away_ends_the_run_and_is_judged_unstable() -> None:
    """The tied pull above from a thread whose particles are thrown at 50 m/s every step (as one squeezed between
    two instruments in collision was): each step needs more substeps than the rope allows, the run stops after
    UNSTABLE_STEPS of them, and the judge takes no knot from it."""
    world, cell = _knotted_world(breaking_force=50.0)
    rope = world.rope
    assert rope is not None
    tracks = _tightening(world, cell)
    runaway = rope.step

    def step(dt: float, **kw: Any) -> None:  # the particles keep being thrown, as the squeezed thread's were
        rope.v[1:-1] = [50.0, 0.0, 0.0]
        runaway(dt, **kw)

    rope.step = step  # type: ignore[method-assign]
    run = execute_in_world(world, tracks)
    assert rope.capped_steps == UNSTABLE_STEPS  # the run stopped there
    assert run.max_pull < 1.0  # before the pull tightened anything
    verdict = judge_knot(run, learned_force=1.0)
    assert not verdict.tied and verdict.reason == "thread unstable"


def test_a_thread_only_lifted_is_no_knot() -> None:
    cell = _rope_cell()
    world = World(cell)
    free = FREE_END + np.array([0.0, world.rope.params.radius, 0.0])  # type: ignore[union-attr]
    run = execute_in_world(world, {"arm1": _track(cell, "arm1", _grasp_and_pull(free, free + 0.03 * UP, 0.6), 0.6)})
    verdict = judge_knot(run, learned_force=1.0)
    assert not verdict.tied and verdict.reason == "no knot or throw"
    assert verdict.invariant is not None and verdict.invariant.alexander == UNKNOT
    assert world.state()["thread"]["holders"]["free"] == "arm1"  # it was grasped and lifted, only not knotted


def test_the_judge_needs_a_rope() -> None:
    world = World(ARAMIS)  # the string
    run = execute_in_world(world, {"arm1": _track(ARAMIS, "arm1", lambda t: (FREE_END + 0.01 * UP, OPEN), 0.1)})
    with pytest.raises(InvalidInput) as e:
        judge_knot(run, learned_force=1.0)
    assert e.value.field == "world.thread.model"


def test_a_perturbed_cell_turns_every_mount_about_its_port_and_moves_it_by_the_sizes_asked_and_nothing_else() -> None:
    rng = np.random.default_rng(3)
    moved = perturbed_cell(ARAMIS, rng, translation=0.002, rotation_deg=0.5)
    for a, b in zip(ARAMIS.arms, moved.arms, strict=True):
        Ta, Tb = a.mount.matrix(), b.mount.matrix()
        cos = (np.trace(Tb[:3, :3] @ Ta[:3, :3].T) - 1.0) / 2.0
        assert np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) == pytest.approx(0.5, rel=1e-6)
        # the turn pivots about the arm's port: what the robot put at its port moves by the translation alone
        port = next(p for p in ARAMIS.ports if p.name == a.port)
        at_port = Tb @ np.linalg.inv(Ta) @ np.append(port.position, 1.0)
        assert np.linalg.norm(at_port[:3] - port.position) == pytest.approx(0.002, rel=1e-6)
    data: dict[str, Any] = moved.model_dump()
    for arm, original in zip(data["arms"], ARAMIS.model_dump()["arms"], strict=True):
        arm["mount"] = original["mount"]
    assert parse_cell(data) == ARAMIS


def test_backlash_lags_by_its_play_after_each_reversal() -> None:
    lash = _Backlash(0.01)
    out = [float(lash(np.array([x]))[0]) for x in (0.0, 0.02, 0.05, 0.045, 0.04, 0.03, 0.035)]
    # up: the output trails by the play; back down: it stands until the input has crossed the band
    assert out == pytest.approx([0.0, 0.01, 0.04, 0.04, 0.04, 0.04, 0.04])


def test_tracks_are_checked() -> None:
    with pytest.raises(InvalidInput) as e:
        JointTrack(np.array([0.0, 0.0]), np.zeros((2, 6)), None)
    assert e.value.field == "times"
    with pytest.raises(InvalidInput) as e:
        JointTrack(np.array([0.0, 1.0]), np.zeros((2, 5)), None)
    assert e.value.field == "q"
    with pytest.raises(InvalidInput) as e:
        execute_in_world(World(ARAMIS), {})
    assert e.value.field == "tracks"


def test_a_jaw_closed_on_the_thread_at_the_start_holds_it_and_one_closed_elsewhere_does_not() -> None:
    """The initial condition "holds the thread end": closed at the first update, within the capture radius."""
    cell = _rope_cell()
    free = FREE_END + np.array([0.0, 0.002, 0.0])

    def lift(start: np.ndarray) -> Callable[[float], tuple[np.ndarray, float]]:
        return lambda t: (start + min(t / 0.4, 1.0) * 0.02 * UP, 0.0)  # closed throughout

    world = World(cell)
    execute_in_world(world, {"arm1": _track(cell, "arm1", lift(free), 0.4)})
    assert world.rope is not None
    assert world.state()["thread"]["held"] == {"arm1": len(world.rope.x) - 1}
    np.testing.assert_allclose(world.rope.x[-1], free + 0.02 * UP, atol=1e-9)
    world = World(cell)
    execute_in_world(world, {"arm1": _track(cell, "arm1", lift(free + 0.01 * UP), 0.4)})  # 10 mm above it
    assert world.state()["thread"]["held"] == {}


def _thrown_world(half_twists: int) -> tuple[World, CellConfig, np.ndarray, np.ndarray]:
    """A stitch at the cell's anchor (5 mm wide, 2 mm deep, as the cell's) with its two strands twisted
    ``half_twists`` half turns about each other above it (tests/shared/test_knots.py's strands, the tissue
    y = 0.90), settled; the needle's strand first. Returns the world, its cell and the two ends (needle, loose)."""
    cell = _rope_cell(needle_end=[-0.03, 0.905, 0.0], needle_length=0.06, breaking_force=50.0)
    world = World(cell)
    assert world.rope is not None
    r = world.rope.params.radius
    s = _stitched_strands(half_twists)
    curve = np.column_stack([s[:, 0], 0.90 + s[:, 2] + r, s[:, 1]])
    rope = Suture(curve, world.rope.params)
    world.rope = rope
    world.stitch = (rope.nearest([-2.5e-3, 0.90 + r, 0.0])[0], rope.nearest([2.5e-3, 0.90 + r, 0.0])[0])
    for i in range(world.stitch[0], world.stitch[1] + 1):
        rope.pin(i)
    for _ in range(200):
        rope.step(1e-3, tissue=([0.0, 0.90, 0.0], UP))
    return world, cell, rope.x[0].copy(), rope.x[-1].copy()


def _pulled_out(world: World, end: int, margin: float) -> np.ndarray:
    """Where the end ``end`` (0 or -1) comes to lie pulled straight away from its exit until its strand, less
    ``margin``, runs straight from the exit."""
    rope = world.rope
    assert rope is not None
    exit_ = world.stitch[0] if end == 0 else world.stitch[1]
    strand = rope.x[: exit_ + 1] if end == 0 else rope.x[exit_:]
    length = float(np.linalg.norm(np.diff(strand, axis=0), axis=1).sum())
    u = (rope.x[end] - rope.x[exit_]) / np.linalg.norm(rope.x[end] - rope.x[exit_])
    return np.asarray(rope.x[exit_] + (length - margin) * u)


@pytest.mark.parametrize(("half_twists", "throws"), [(2, 1), (0, 0)])
def test_a_throw_pulled_down_onto_its_stitch_by_both_ends_is_judged_tied_and_untwisted_strands_are_not(
    half_twists: int, throws: int
) -> None:
    world, cell, needle, loose = _thrown_world(half_twists)
    tracks = {
        "arm1": _track(cell, "arm1", _grasp_and_pull(loose, _pulled_out(world, -1, MARGIN), 1.2), 1.2),
        "arm2": _track(cell, "arm2", _grasp_and_pull(needle, _pulled_out(world, 0, MARGIN), 1.2), 1.2),
    }
    run = execute_in_world(world, tracks)
    verdict = judge_knot(run, learned_force=1.0)
    assert verdict.throws == throws
    if throws:
        assert verdict.tied, verdict
        assert run.loose_end_taken_by == {"arm1"}
    else:
        assert not verdict.tied and verdict.reason == "no knot or throw"
