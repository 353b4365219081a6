"""A planned motion executed in the world model in lockstep, and the knot it leaves judged (issue 18; thesis 5.8, 6.2).

The real-time path (gateway, sockets, simulated controllers) runs at the wall clock; a hundred placements of a
knot would take half an hour that way. Here the world model alone is stepped through the planner's joint samples
as fast as it computes, with the same kinematics and the same rope (:mod:`services.device_sim.world`,
:mod:`services.device_sim.suture`): what the controllers would follow is what the world gets, without their lag.

Calibration error and instrument play (thesis 6.2: the failures of 5 of 15 knots) are applied to the *world*
only, never to the planner's model: :func:`perturbed_cell` moves each robot's mount by a translation and a
rotation of the given sizes in random directions, and ``play`` adds to each instrument joint an offset that
stays until that joint reverses (a backlash: the joint lags its command by up to ``play`` on every reversal).

The rotation turns the mount about the arm's port, not about the mount itself. The thesis calibrates every
robot against one reference robot in the workspace (3.3.6, eq. 3.7: "rotational errors usually do not exceed
one angular degree" is what that calibration removes) and reports what is left as the absolute accuracy at the
instruments, 1-3 mm (6.2). A fit to measurements taken at the work site is best there; its residual rotation
pivots about it. Turned about the mount instead, 2 mm and 0.5 degrees moved the jaws by 8-10 mm on average
(up to 13 mm: a 1.3 m lever) and put the shaft 8 mm off its port, not the accuracy the thesis reports; about
the port they move the jaws by 2.0-2.4 mm on average, at most 3.2 mm (20 draws per arm, decision 0029).

The judge (:func:`judge_knot`) decides by topology, then by what a surgeon checks:

1. the thread is not broken, and its simulation stayed stable: fewer than :data:`UNSTABLE_STEPS` steps needed
   more substeps than the rope's ``max_substeps`` (:mod:`services.device_sim.suture`). A thread that ran away
   proves nothing either way, and it costs: squeezed between two instruments in collision, one ran at 38 m/s
   and more for hundreds of steps, each of them 0.5-2.8 s. A legitimate pull comes close: the throw pulled down
   onto its stitch has 176 steps of 2 ms beyond the cap (up to 1001 substeps' worth) and still judges as it
   should; the run stops at the 400th (decision 0029);
2. it holds a knot or a throw. A *knot*: the whole thread closed through the tissue
   (:func:`shared.knots.closed_through_tissue`) is knotted (:func:`shared.knots.knot_invariant`: a square or
   granny knot, an overhand knot in one strand). A *throw*: the two strands of the stitch wrap a full turn about
   each other (:func:`shared.knots.throws`, from the Gauss integral of the open strands), which is what the
   thesis' knot-tying task ties (5.6: one winding about the other instrument's jaw, the loose end pulled
   through). Choice: a throw counts as tied. By the first invariant alone a single throw is the unknot (its
   strands untwist through the stitch; tests/shared/test_knots.py), so the thesis' 10 of 15 knots would count
   none; the strands' wrap tells a throw from strands merely laid across each other (half a turn).
   A thread with one strand (no needle's strand in the world) has no throw, only knots;
3. it was tightened: the largest pull of the run reached the learned force (between it and the breaking force,
   which 1. already bounds);
4. the loose end was grasped during the run by a gripper that did not hold it from the start (it was taken and
   pulled through, not only carried).

The first failing check is the reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.device_sim.world import World
from shared.cell import CellConfig, parse_cell
from shared.errors import InvalidInput
from shared.kinematics.transforms import (
    FloatArray,
    euler_zyx_from_matrix,
    matrix_from_axis_angle,
    matrix_from_euler_zyx,
)
from shared.knots import KnotInvariant, closed_through_tissue, knot_invariant, throws

#: Steps beyond the rope's substep cap after which a run stops and its thread counts as unstable (module docstring).
UNSTABLE_STEPS = 400

__all__ = ["JointTrack", "KnotVerdict", "LockstepRun", "execute_in_world", "judge_knot", "perturbed_cell"]


@dataclass(frozen=True)
class JointTrack:
    """One arm's planned motion: ``times`` (K,) s, robot joints ``q`` (K, 6) and instrument joints ``inst`` (K, 4)
    (roll, wrist, yaw, jaw) rad, or None for an instrument without drives."""

    times: FloatArray
    q: FloatArray
    inst: FloatArray | None

    def __post_init__(self) -> None:
        k = self.times.shape[0]
        if self.times.ndim != 1 or k < 1 or not np.all(np.diff(self.times) > 0.0):
            raise InvalidInput("times must be a rising (K,) array", field="times")
        if self.q.shape != (k, 6):
            raise InvalidInput(f"q must have shape ({k}, 6), got {self.q.shape}", field="q")
        if self.inst is not None and self.inst.shape != (k, 4):
            raise InvalidInput(f"inst must have shape ({k}, 4), got {self.inst.shape}", field="inst")

    @classmethod
    def from_preview(cls, times: npt.ArrayLike, joints: npt.ArrayLike, instrument: npt.ArrayLike | None) -> JointTrack:
        """From the planner's preview of one arm (``PlanOut.preview``)."""
        inst = None if instrument is None else np.asarray(instrument, dtype=np.float64)
        return cls(np.asarray(times, dtype=np.float64), np.asarray(joints, dtype=np.float64), inst)

    def at(self, t: float) -> tuple[FloatArray, FloatArray | None]:
        """The joints at ``t``, linear between samples, held before the first and after the last."""
        q = np.array([np.interp(t, self.times, self.q[:, j]) for j in range(6)])
        if self.inst is None:
            return q, None
        return q, np.array([np.interp(t, self.times, self.inst[:, j]) for j in range(4)])


@dataclass
class LockstepRun:
    """What :func:`execute_in_world` left: the world at the end, the run's largest pull on the thread (N), and the
    arms that grasped the loose end after the first update."""

    world: World
    max_pull: float
    duration: float
    loose_end_taken_by: frozenset[str] = frozenset()


def perturbed_cell(
    cell: CellConfig, rng: np.random.Generator, *, translation: float, rotation_deg: float
) -> CellConfig:
    """``cell`` with each robot's mount moved by ``translation`` m and turned by ``rotation_deg`` degrees about the
    arm's port (the world's own port; a mount without a port turns about itself), each in a random direction: the
    error left by the calibration of the arms' bases (module docstring)."""
    data = cell.model_dump()
    ports = {p.name: np.asarray(p.position, dtype=np.float64) for p in cell.ports}
    for arm in data["arms"]:
        mount = arm["mount"]
        position = np.asarray(mount["position"], dtype=np.float64)
        pivot = ports.get(arm.get("port") or "", position)
        d = rng.normal(size=3)
        axis = rng.normal(size=3)
        turn = matrix_from_axis_angle(axis / np.linalg.norm(axis), math.radians(rotation_deg))
        moved = pivot + turn @ (position - pivot) + translation * d / np.linalg.norm(d)
        mount["position"] = moved.tolist()
        R = turn @ matrix_from_euler_zyx(*mount["euler_zyx"])
        mount["euler_zyx"] = [float(a) for a in euler_zyx_from_matrix(R)]
    return parse_cell(data)


class _Backlash:
    """Per-joint play: the output lags the input by up to ``play`` after each reversal (module docstring)."""

    def __init__(self, play: float) -> None:
        self.play = play
        self.out: FloatArray | None = None

    def __call__(self, x: FloatArray) -> FloatArray:
        if self.out is None:
            self.out = x.copy()
        else:
            # the output moves only when the input leaves the band of width ``play`` about it
            self.out = np.clip(self.out, x - self.play, x + self.play)
        return self.out.copy()


def execute_in_world(
    world: World,
    tracks: Mapping[str, JointTrack],
    *,
    dt: float = 2e-3,
    play: float = 0.0,
    settle: float = 0.2,
) -> LockstepRun:
    """Step ``world`` through ``tracks`` every ``dt`` s from their first time to their last, then ``settle`` s
    holding the last samples; instrument joints through ``play`` rad of backlash (module docstring). A rope that
    needs more than its ``max_substeps`` in :data:`UNSTABLE_STEPS` steps ends the run there. A jaw closed
    at the first update within the capture radius of the thread holds it from the start (the world counts the first
    update as closing): the task's initial condition "holds the thread end"."""
    if not tracks:
        raise InvalidInput("no tracks to execute", field="tracks")
    if not (dt > 0.0 and math.isfinite(dt)):
        raise InvalidInput(f"dt must be a positive number, got {dt!r}", field="dt")
    t0 = min(float(tr.times[0]) for tr in tracks.values())
    t1 = max(float(tr.times[-1]) for tr in tracks.values()) + settle
    lash = {name: _Backlash(play) for name in tracks}
    max_pull = 0.0
    takers: set[str] = set()
    at_start: str | None = None
    steps = math.ceil((t1 - t0) / dt)
    for k in range(steps + 1):
        t = t0 + k * dt
        arm_joints: dict[str, FloatArray] = {}
        inst_joints: dict[str, FloatArray] = {}
        for name, track in tracks.items():
            q, inst = track.at(t)
            arm_joints[name] = q
            if inst is not None:
                inst_joints[name] = lash[name](inst) if play > 0.0 else inst
        world.update(t - t0, arm_joints, inst_joints)
        if world.rope is not None and world.rope.capped_steps >= UNSTABLE_STEPS:
            break  # the thread ran away: nothing after this tells (the judge says "thread unstable")
        if world.rope is not None:
            max_pull = max(max_pull, world.rope.pull_tension())
            holder = world.free_end_holder()
            if k == 0:
                at_start = holder
            elif holder is not None and holder != at_start:
                takers.add(holder)
    return LockstepRun(world=world, max_pull=max_pull, duration=t1 - t0, loose_end_taken_by=frozenset(takers))


@dataclass(frozen=True)
class KnotVerdict:
    """The judge's answer: ``tied``, else the first ``reason`` that failed; the knot invariant of the closed thread
    and the full wraps of its strands about each other (``throws``, None with one strand), where they were taken."""

    tied: bool
    reason: str | None
    invariant: KnotInvariant | None
    throws: int | None = None


def judge_knot(run: LockstepRun, *, learned_force: float) -> KnotVerdict:
    """Whether ``run`` left a tied knot or throw (module docstring: the checks in order)."""
    world = run.world
    rope = world.rope
    if rope is None:
        raise InvalidInput("the world's thread is not a rope: no knot can be judged", field="world.thread.model")
    if rope.broken:
        return KnotVerdict(False, "thread broken", None)
    if rope.capped_steps >= UNSTABLE_STEPS:
        return KnotVerdict(False, "thread unstable", None)
    state = world.state()
    tissue = state["tissue"]
    point, normal = (tissue["point"], tissue["normal"]) if tissue is not None else (rope.x[0], [0.0, 1.0, 0.0])
    try:
        invariant = knot_invariant(closed_through_tissue(rope.x, point, normal))
        wraps = throws(rope.x, world.stitch) if world.stitch[0] > 0 else None
    except InvalidInput as exc:  # strands so close that no projection decides: say so, do not abort a count
        return KnotVerdict(False, f"undecided: {exc.message}", None)
    if not invariant.knotted and not wraps:
        return KnotVerdict(False, "no knot or throw", invariant, wraps)
    if run.max_pull < learned_force:
        return KnotVerdict(False, "not tightened", invariant, wraps)
    if not run.loose_end_taken_by:
        return KnotVerdict(False, "loose end not grasped", invariant, wraps)
    return KnotVerdict(True, None, invariant, wraps)
