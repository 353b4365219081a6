"""``aramis bench kinematics``: batch IK against the per-pose loop, and trocar chain accuracy.

Prints (read by a program, keep the format)::

    batch_ik: 62500 poses <ms> ms vs per-pose loop <ms> ms = <ratio>x
    trocar: <n> targets max_tip_err <m> m max_port_err <m> m

Both timings run in this process on the same poses: reachable MELFA RV-6SL
flange poses from random joints within limits, solved with the model's
default branch (poses that branch cannot reach within limits are replaced,
so both paths solve every pose). The batch time is the best of several runs;
the per-pose loop runs once over all poses. The trocar line pushes random instrument poses
through the port of the ARAMIS cell's arm1 through trocar kinematics and the
robot IK, then back through robot FK and instrument FK, and reports the worst
error of the instrument tip (the end of the closed jaws, ``jaw_length`` beyond
the finger pivot V) and the worst distance of the port from the shaft axis.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np

from shared.cell import arm_kinematics, load_cell
from shared.kinematics.chain import (
    arm_joints_from_instrument_pose_batch,
    flange_pose_from_arm_joints,
    instrument_pose_from_arm_joints,
    sample_instrument_poses,
)
from shared.kinematics.robots import MELFA_RV6SL, joints_from_pose, joints_from_pose_batch, pose_from_joints
from shared.kinematics.trocar import tip_point_from_pose

N_POSES = 62_500


def _reachable_poses(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` flange poses that the default branch reaches within limits, so both paths do the same work."""
    model = MELFA_RV6SL
    lo, hi = model.joint_limits.T
    kept: list[np.ndarray] = []
    count = 0
    while count < n:
        T = pose_from_joints(model, rng.uniform(lo, hi, size=(n, 6)))
        T = T[joints_from_pose_batch(model, T).valid]
        kept.append(T)
        count += T.shape[0]
    return np.concatenate(kept)[:n]


def bench_batch_ik(rng: np.random.Generator, repeats: int) -> tuple[float, float]:
    T = _reachable_poses(N_POSES, rng)
    joints_from_pose_batch(MELFA_RV6SL, T[:1000])  # warm-up
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = joints_from_pose_batch(MELFA_RV6SL, T)
        best = min(best, time.perf_counter() - t0)
        if not np.all(result.valid):
            raise RuntimeError("batch IK rejected a pose it solved before")
    t0 = time.perf_counter()
    for i in range(N_POSES):
        joints_from_pose(MELFA_RV6SL, T[i])
    loop = time.perf_counter() - t0
    return best * 1e3, loop * 1e3


def bench_trocar(rng: np.random.Generator, n: int) -> tuple[int, float, float]:
    k = arm_kinematics(load_cell("aramis"), "arm1")
    g = k.instrument
    T_0_V = sample_instrument_poses(k, n, rng)
    sol = arm_joints_from_instrument_pose_batch(k, T_0_V)
    ok = sol.valid
    inst = sol.instrument[ok]
    back = instrument_pose_from_arm_joints(k, sol.q[ok], inst[:, 0], inst[:, 1], inst[:, 2])
    # the tip of the closed jaws, so that an orientation error shows at the jaw's lever
    tip_err = float(np.max(np.linalg.norm(tip_point_from_pose(back, g) - tip_point_from_pose(T_0_V[ok], g), axis=1)))
    F = flange_pose_from_arm_joints(k, sol.q[ok])
    d = k.port - F[:, :3, 3]
    z = F[:, :3, 2]
    port_err = float(np.max(np.linalg.norm(d - np.sum(d * z, axis=1)[:, None] * z, axis=1)))
    return int(ok.sum()), tip_err, port_err


def main(argv: Sequence[str] = ()) -> int:
    parser = argparse.ArgumentParser(prog="aramis bench kinematics")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--trocar-targets", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args(list(argv))
    rng = np.random.default_rng(args.seed)
    batch_ms, loop_ms = bench_batch_ik(rng, args.repeats)
    print(f"batch_ik: MELFA RV-6SL, default branch, best of {args.repeats} batch runs, one loop over the same poses")
    print(f"batch_ik: {N_POSES} poses {batch_ms:.1f} ms vs per-pose loop {loop_ms:.0f} ms = {loop_ms / batch_ms:.0f}x")
    n, tip, port = bench_trocar(rng, args.trocar_targets)
    print(f"trocar: {args.trocar_targets} poses sampled through arm1's port, {n} reachable within all limits")
    print(f"trocar: {n} targets max_tip_err {tip:.2e} m max_port_err {port:.2e} m")
    return 0
