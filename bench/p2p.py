"""``python -m bench.p2p``: the gateway's point-to-point moves from any state against a plain trapezoid.

Prints (read by a program, keep the format; the last line; the lines before it are indented by two spaces,
as ``bench/planner.py`` tells its own lines from the result lines)::

      p2p: duration ratio p50 <r> p99 <r> max <r>
      p2p: worst <r> from |v0|/v_max <x> distance <rad> rad jerk-limited <s> s trapezoid <s> s
    p2p: 10000 random state-to-state moves ruckig duration ratio <R> max jerk ratio <J>

Each move is a :class:`~services.robot_gateway.core.p2p.RuckigMove` on the ARAMIS
cell's arm1 (its velocity, acceleration and jerk limits, the jerk the cell's
default ``a_max / 0.05 s``): the start and the target uniform in the joint
ranges, a quarter of the moves from rest, the others from a velocity and an
acceleration uniform within the limits (continued as far as the velocity limit
allows, as the gateway does). ``R`` is the mean over the moves of its duration
over that of the plain second-order profile from the same state with the same
velocity and acceleration limits (ruckig with infinite jerk: the synchronized
trapezoid; from rest the gateway's JointMove's duration). ``J`` is the largest
jerk of any joint of any move over its ``j_max``, from ruckig's analytic
profile phases (the brake phase included). The joint limits are not imposed
(a state-to-state measure; the gateway refuses a move whose profile leaves
them). ``run_p2p`` returns the lines; ``bench/planner.py`` prints them with
its own.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np
import ruckig

from services.robot_gateway.core.p2p import PLAN_MARGIN, RuckigMove
from shared.cell import load_cell


def _trapezoid_duration(move: RuckigMove, v_max: np.ndarray, a_max: np.ndarray) -> float:
    """The infinite-jerk (acceleration-limited) synchronized profile's duration from the move's start state."""
    n = move.q0.shape[0]
    inp = ruckig.InputParameter(n)
    inp.current_position = move.q0.tolist()
    inp.current_velocity = move.v0.tolist()
    inp.current_acceleration = [0.0] * n
    inp.target_position = move.q1.tolist()
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    scale = 1.0 - PLAN_MARGIN  # the same limits the move is planned at
    inp.max_velocity = (v_max * scale).tolist()
    inp.max_acceleration = (a_max * scale).tolist()
    inp.max_jerk = [float("inf")] * n
    inp.synchronization = ruckig.Synchronization.Phase
    traj = ruckig.Trajectory(n)
    result = ruckig.Ruckig(n).calculate(inp, traj)
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise RuntimeError(f"the trapezoid reference failed: {result}")
    return float(traj.duration)


def run_p2p(n: int = 10000, seed: int = 0) -> list[str]:
    """The bench's lines (module docstring) for ``n`` random moves from ``seed``."""
    arm = load_cell("aramis").arm("arm1")
    v_max = np.asarray(arm.max_joint_velocity, dtype=np.float64)
    a_max = np.asarray(arm.max_joint_acceleration, dtype=np.float64)
    assert arm.max_joint_jerk is not None  # the cell fills in the default
    j_max = np.asarray(arm.max_joint_jerk, dtype=np.float64)
    lim = np.asarray(arm.robot.joint_limits, dtype=np.float64)
    rng = np.random.default_rng(seed)
    ratios = np.empty(n)
    worst_jerk = 0.0
    worst: tuple[float, float, float, float, float] | None = None
    for i in range(n):
        q0 = rng.uniform(lim[:, 0], lim[:, 1])
        q1 = rng.uniform(lim[:, 0], lim[:, 1])
        if i % 4 == 0:
            v0 = a0 = np.zeros(6)
        else:
            v0 = rng.uniform(-v_max, v_max)
            a0 = rng.uniform(-a_max, a_max)
        move = RuckigMove(q0, q1, v_max, a_max, j_max, v0=v0, a0=a0)
        ref = _trapezoid_duration(move, v_max, a_max)
        ratios[i] = move.duration / ref
        worst_jerk = max(worst_jerk, float(np.max(move.max_jerk() / j_max)))
        if worst is None or ratios[i] > worst[0]:
            speed = float(np.max(np.abs(v0) / v_max))
            worst = (float(ratios[i]), speed, float(np.max(np.abs(q1 - q0))), move.duration, ref)
    assert worst is not None
    p50, p99 = np.percentile(ratios, [50, 99])
    return [
        f"  p2p: duration ratio p50 {p50:.3f} p99 {p99:.3f} max {ratios.max():.3f}",
        f"  p2p: worst {worst[0]:.3f} from |v0|/v_max {worst[1]:.2f} distance {worst[2]:.3f} rad "
        f"jerk-limited {worst[3]:.3f} s trapezoid {worst[4]:.3f} s",
        f"p2p: {n} random state-to-state moves ruckig duration ratio {ratios.mean():.3f} "
        f"max jerk ratio {worst_jerk:.3f}",
    ]


def main(argv: Sequence[str] = ()) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.p2p", description=__doc__.splitlines()[0])
    parser.add_argument("--moves", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(list(argv))
    for line in run_p2p(args.moves, args.seed):
        print(line)
    return 0


if __name__ == "__main__":
    import sys

    raise SystemExit(main(sys.argv[1:]))
