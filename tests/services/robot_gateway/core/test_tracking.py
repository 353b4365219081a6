"""TrackingFilter (servo_jp tracking) and the stream check of SetpointGuard.

Expected values come from the limits and the kinematics of a braking point
mass, never from the filter's own arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_gateway.core import motion
from services.robot_gateway.core.motion import SynchronizedTrackingFilter, TrackingFilter
from shared.errors import InvalidInput
from shared.safety.checks import SetpointGuard

DT = 0.003
V = np.radians([60, 60, 60, 90, 90, 120])
A = np.radians([300, 300, 300, 450, 450, 600])
LIMITS = np.tile([-3.0, 3.0], (6, 1))


def guard() -> SetpointGuard:
    return SetpointGuard(LIMITS, V, A, DT)


def run(f: TrackingFilter, targets: np.ndarray, g: SetpointGuard) -> np.ndarray:
    """Step through ``targets``, every sample judged by the guard; the positions."""
    q_prev, v_prev = f.q.copy(), f.v.copy()
    out = []
    for target in targets:
        q, v = f.step(target)
        rejection = g.check(q, q_prev, v_prev)
        assert rejection is None, rejection
        np.testing.assert_allclose(v, (q - q_prev) / DT, rtol=0, atol=1e-9)
        q_prev, v_prev = q, v
        out.append(q)
    return np.array(out)


def test_a_step_target_is_reached_exactly_and_in_about_the_time_optimal_time() -> None:
    f = TrackingFilter(np.zeros(6), V, A, DT)
    goal = np.array([0.5, -0.2, 0.0, 0.1, 0.3, -0.01])
    qs = run(f, np.tile(goal, (2000, 1)), guard())
    arrived = np.argmax(np.all(qs == goal, axis=1))
    assert np.all(qs[arrived:] == goal)  # lands bit for bit and stays
    assert np.all(f.v == 0.0)
    # Joint 1 alone: trapezoid, D/v + v/a (0.5 rad at 60 deg/s, 300 deg/s^2).
    t_opt = 0.5 / V[0] + V[0] / A[0]
    # The discrete profile may gain up to a cycle or two on the continuous one.
    assert t_opt - 2 * DT <= (arrived + 1) * DT <= t_opt + 0.05


def test_no_overshoot_on_a_fixed_target() -> None:
    f = TrackingFilter(np.zeros(6), V, A, DT)
    goal = np.full(6, 0.2)
    qs = run(f, np.tile(goal, (1500, 1)), guard())
    assert np.all(qs <= goal)


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_target_streams_always_pass_the_guard(
    seed: int, compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if compiled and not motion.COMPILED:
        pytest.skip("numba is not installed")
    monkeypatch.setattr(motion, "COMPILED", compiled)
    rng = np.random.default_rng(seed)
    f = TrackingFilter(np.zeros(6), V, A, DT)
    g = guard()
    # A random walk of targets plus jumps up to v_max * 50 ms, and a few sudden reversals.
    steps = rng.normal(scale=0.01, size=(3000, 6))
    jumps = (rng.random((3000, 1)) < 0.02) * rng.uniform(-1, 1, (3000, 6)) * V * 0.05
    targets = np.clip(np.cumsum(steps + jumps, axis=0), -2.0, 2.0)
    qs = run(f, targets, g)
    assert np.all(np.isfinite(qs))
    # It follows: after the stream stops the filter reaches the last target.
    run(f, np.tile(targets[-1], (3000, 1)), g)
    np.testing.assert_array_equal(f.q, targets[-1])


@pytest.mark.skipif(not motion.COMPILED, reason="numba is not installed")
@pytest.mark.parametrize("seed", [0, 1])
def test_the_compiled_step_equals_the_numpy_reference_bit_for_bit(seed: int) -> None:
    """Random limits, start velocities and targets from a nanometre to a radian away, moving now and
    then: landings, braking onto the target, overshoots of a target that reverses."""
    rng = np.random.default_rng(seed)
    for _ in range(200):
        v_max, a_max = rng.uniform(0.1, 3.0, 6), rng.uniform(0.5, 20.0, 6)
        q0 = rng.uniform(-2.0, 2.0, 6)
        compiled, reference = TrackingFilter(q0, v_max, a_max, DT), TrackingFilter(q0, v_max, a_max, DT)
        v0 = rng.uniform(-1.0, 1.0, 6) * v_max
        compiled.reset(q0, v0)
        reference.reset(q0, v0)
        goal = q0 + rng.choice([1e-9, 1e-5, 1e-3, 0.1, 1.0]) * rng.standard_normal(6)
        for k in range(60):
            if k % 15 == 14:
                goal = goal + 0.01 * rng.standard_normal(6)
            q_c, v_c = compiled.advance(goal)
            q_r, v_r = reference.advance_reference(goal)
            np.testing.assert_array_equal(q_c, q_r)
            np.testing.assert_array_equal(v_c, v_r)


def test_reset_takes_over_a_moving_setpoint() -> None:
    f = TrackingFilter(np.zeros(6), V, A, DT)
    v0 = 0.9 * V
    f.reset(np.full(6, 0.1), v0)
    g = guard()
    q, v = f.step(np.full(6, 0.1))  # the target is behind: brake, at most a_max dt per cycle
    assert g.check(q, np.full(6, 0.1), v0) is None
    np.testing.assert_allclose(v, v0 - A * DT, rtol=1e-9)


def test_bad_arguments() -> None:
    with pytest.raises(InvalidInput):
        TrackingFilter(np.zeros(6), -V, A, DT)
    with pytest.raises(InvalidInput):
        TrackingFilter(np.zeros(6), V, A, 0.0)
    f = TrackingFilter(np.zeros(6), V, A, DT)
    with pytest.raises(InvalidInput):
        f.step(np.zeros(5))
    with pytest.raises(InvalidInput):
        f.step(np.full(6, math.nan))


def test_stream_check_accepts_a_reachable_target_and_rejects_a_jump() -> None:
    g = guard()
    ref = np.zeros(6)
    near = ref.copy()
    near[0] = 0.9 * V[0] * 0.05
    assert g.check_stream(near, ref, 0.05) is None
    far = ref.copy()
    far[3] = 1.1 * V[3] * 0.05
    rejection = g.check_stream(far, ref, 0.05)
    assert rejection is not None and rejection.code == "velocity" and rejection.joint == 3
    beyond = ref.copy()
    beyond[1] = 3.01
    rejection = g.check_stream(beyond, ref, 100.0)
    assert rejection is not None and rejection.code == "joint_limit" and rejection.joint == 1
    rejection = g.check_stream([0.0] * 5, ref, 0.05)
    assert rejection is not None and rejection.code == "shape"


# -- the synchronized filter ---------------------------------------------------------------------------


def test_synchronized_a_step_target_is_reached_on_the_straight_line_in_the_slowest_joints_time() -> None:
    q0 = np.array([0.1, -0.3, 0.2, 0.0, 0.5, -1.0])
    goal = q0 + np.array([0.5, -0.2, 0.05, 0.3, 0.3, -0.01])
    f = SynchronizedTrackingFilter(q0, V, A, DT)
    qs = run(f, np.tile(goal, (2000, 1)), guard())
    arrived = int(np.argmax(np.all(qs == goal, axis=1)))
    assert np.all(qs[arrived:] == goal) and np.all(f.v == 0.0)
    # every sample on the segment from q0 to the goal, never past it
    lam = (qs - q0) / (goal - q0)
    np.testing.assert_allclose(lam, np.tile(lam[:, :1], (1, 6)), atol=1e-12)
    assert np.all((lam >= 0.0) & (lam <= 1.0))
    assert np.all(np.diff(lam[:, 0]) >= 0.0)
    # as long as the slowest joint alone needs: its trapezoid D/v + v/a, or triangle 2 sqrt(D/a)
    D = np.abs(goal - q0)
    t_joint = np.where(D <= V * V / A, 2.0 * np.sqrt(D / A), D / V + V / A)
    t_opt = float(np.max(t_joint))
    assert t_opt - 2 * DT <= (arrived + 1) * DT <= t_opt + 0.05


def test_synchronized_from_a_motion_along_the_line_it_brakes_onto_the_target_without_overshoot() -> None:
    q0 = np.zeros(6)
    goal = np.array([0.3, 0.2, -0.1, 0.25, 0.0, 0.4])
    f = SynchronizedTrackingFilter(q0, V, A, DT)
    # moving towards the goal at the speed the slowest joint allows
    line = goal - q0
    f.reset(q0, line * float(np.min(0.5 * V / np.where(line != 0.0, np.abs(line), np.inf))))
    qs = run(f, np.tile(goal, (2000, 1)), guard())
    lam = qs[:, 0] / goal[0]
    assert np.all(lam <= 1.0) and qs[-1].tolist() == goal.tolist()


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "numpy"])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_synchronized_random_target_streams_pass_the_guard_and_end_on_the_target(
    seed: int, compiled: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if compiled and not motion.COMPILED:
        pytest.skip("numba is not installed")
    monkeypatch.setattr(motion, "COMPILED", compiled)
    rng = np.random.default_rng(seed)
    f = SynchronizedTrackingFilter(np.zeros(6), V, A, DT)
    g = guard()
    steps = rng.normal(scale=0.01, size=(3000, 6))
    jumps = (rng.random((3000, 1)) < 0.02) * rng.uniform(-1, 1, (3000, 6)) * V * 0.05
    targets = np.clip(np.cumsum(steps + jumps, axis=0), -2.0, 2.0)
    qs = run(f, targets, g)
    assert np.all(np.isfinite(qs))
    run(f, np.tile(targets[-1], (3000, 1)), g)
    np.testing.assert_array_equal(f.q, targets[-1])


@pytest.mark.skipif(not motion.COMPILED, reason="numba is not installed")
@pytest.mark.parametrize("seed", [0, 1])
def test_synchronized_the_compiled_step_equals_the_numpy_reference_bit_for_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(200):
        v_max, a_max = rng.uniform(0.1, 3.0, 6), rng.uniform(0.5, 20.0, 6)
        q0 = rng.uniform(-2.0, 2.0, 6)
        compiled = SynchronizedTrackingFilter(q0, v_max, a_max, DT)
        reference = SynchronizedTrackingFilter(q0, v_max, a_max, DT)
        v0 = rng.uniform(-1.0, 1.0, 6) * v_max
        compiled.reset(q0, v0)
        reference.reset(q0, v0)
        goal = q0 + rng.choice([0.0, 1e-9, 1e-5, 1e-3, 0.1, 1.0]) * rng.standard_normal(6)
        there = rng.random(6) < 0.2
        goal[there] = q0[there]  # some joints already on their target
        for k in range(60):
            if k % 15 == 14:
                goal = goal + 0.01 * rng.standard_normal(6)
            q_c, v_c = compiled.advance(goal)
            q_r, v_r = reference.advance_reference(goal)
            np.testing.assert_array_equal(q_c, q_r)
            np.testing.assert_array_equal(v_c, v_r)


def test_synchronized_keeps_the_interface_and_its_checks() -> None:
    with pytest.raises(InvalidInput):
        SynchronizedTrackingFilter(np.zeros(6), -V, A, DT)
    f = SynchronizedTrackingFilter(np.zeros(6), V, A, DT)
    with pytest.raises(InvalidInput):
        f.step(np.zeros(5))
    q, v = f.step(np.zeros(6))
    assert np.all(q == 0.0) and np.all(v == 0.0)  # at rest on its target it stays
    f.reset(np.full(6, 0.1), 0.9 * V)
    q, v = f.step(np.full(6, 0.1))  # moving away from a target behind it: brakes, all together
    assert guard().check(q, np.full(6, 0.1), 0.9 * V) is None
    np.testing.assert_allclose(v / (0.9 * V), np.full(6, v[0] / (0.9 * V[0])), rtol=1e-12)
