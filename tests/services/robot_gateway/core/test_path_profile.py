"""The spline path and its time parameterization: SciPy's spline as the oracle, the setpoint guard as the judge.

Expected durations come from JointMove (the time-optimal synchronized trapezoid, its own tests) and the
limits, never from the profile's arithmetic.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import TypeVar

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from services.robot_gateway.core.motion import JointMove
from services.robot_gateway.core.path_profile import (
    PLAN_MARGIN,
    PathProfile,
    SplinePath,
    plan_profile,
    tick_times,
)
from shared.errors import InvalidInput
from shared.safety.checks import SetpointGuard

DT = 0.003
V = np.radians([60, 60, 60, 90, 90, 120])
A = np.radians([300, 300, 300, 450, 450, 600])
LIMITS = np.tile([-6.0, 6.0], (6, 1))

T = TypeVar("T")


def drain(steps: Generator[None, None, T]) -> T:
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value  # type: ignore[no-any-return]


def written(profile: PathProfile) -> np.ndarray:
    """The setpoints the tick writes: the start, the samples at min(t, duration), and the hold after them."""
    times = tick_times(profile.duration, DT)
    Y = profile.sample_batch(np.minimum(times, profile.duration))
    return np.vstack([profile.y0, Y, Y[-1:]])


def assert_guard_passes(Q: np.ndarray, v_max: np.ndarray = V, a_max: np.ndarray = A) -> None:
    """Every setpoint of ``Q`` after the first, from rest, passes the gateway's setpoint guard."""
    guard = SetpointGuard(np.tile([-1e3, 1e3], (Q.shape[1], 1)), v_max, a_max, DT)
    q_prev, v_prev = Q[0], np.zeros(Q.shape[1])
    for k, q in enumerate(Q[1:], start=1):
        rejection = guard.check(q, q_prev, v_prev)
        assert rejection is None, (k, rejection)
        v_prev, q_prev = (q - q_prev) / DT, q


@pytest.mark.parametrize("n", [2, 3, 4, 7, 15])
def test_the_spline_is_scipys_not_a_knot_spline(n: int) -> None:
    rng = np.random.default_rng(n)
    s = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.05, 0.95, n - 2)]))
    Y = rng.normal(size=(n, 3))
    ours = SplinePath(s, Y)
    theirs = CubicSpline(s, Y, bc_type="not-a-knot")
    x = np.linspace(0.0, 1.0, 301)
    y, dy, ddy = ours.derivatives(x)
    np.testing.assert_allclose(y, theirs(x), atol=1e-10)
    np.testing.assert_allclose(dy, theirs(x, 1), atol=1e-9)
    np.testing.assert_allclose(ddy, theirs(x, 2), atol=1e-7)
    for xi in x[::37]:
        one, d_one = ours.at(float(xi))
        np.testing.assert_allclose(one, theirs(xi), atol=1e-10)
        np.testing.assert_allclose(d_one, theirs(xi, 1), atol=1e-9)


def test_a_straight_path_takes_the_time_optimal_trapezoids_duration() -> None:
    """Along the straight line the phase-plane profile is the slowest joint's trapezoid, at the limits less
    the planning margin: JointMove's duration, stretched by no more than that margin."""
    q0 = np.array([0.1, -0.4, 1.2, 0.0, 0.3, -1.0])
    for step in ([0.8, 0.2, -0.3, 0.5, 0.1, 1.5], [0.02, 0.0, 0.01, 0.0, 0.0, 0.0]):
        q1 = q0 + np.array(step)
        straight = SplinePath(np.array([0.0, 1.0]), np.vstack([q0, q1]))
        profile = drain(plan_profile(straight, V, A))
        optimal = JointMove(q0, q1, V, A).duration
        assert optimal * (1.0 - 1e-9) <= profile.duration <= optimal / (1.0 - PLAN_MARGIN) + 1e-9
        assert_guard_passes(written(profile))


def curved(rng: np.random.Generator, n: int) -> SplinePath:
    s = np.linspace(0.0, 1.0, n)
    base = rng.uniform(-1.0, 1.0, 6)
    swing = rng.uniform(-1.5, 1.5, 6)
    wobble = rng.uniform(-0.3, 0.3, (6,))
    Y = base + np.outer(s, swing) + np.outer(np.sin(3.0 * np.pi * s), wobble)
    return SplinePath(s, Y)


@pytest.mark.parametrize("seed", range(6))
def test_profiles_of_curved_paths_pass_the_guard_and_end_exactly(seed: int) -> None:
    rng = np.random.default_rng(seed)
    path = curved(rng, int(rng.integers(4, 30)))
    profile = drain(plan_profile(path, V, A))
    Q = written(profile)
    assert_guard_passes(Q)
    np.testing.assert_array_equal(profile.sample(0.0)[0], path.values[0])
    np.testing.assert_array_equal(profile.sample(profile.duration)[0], path.values[-1])
    np.testing.assert_array_equal(Q[-1], path.values[-1])
    # the samples lie on the spline
    y, _, _ = path.derivatives(np.array([profile.parameter(t)[0] for t in tick_times(profile.duration, DT)]))
    np.testing.assert_allclose(y, Q[1:-1], atol=1e-12)
    # some joint uses most of a limit (the profile is not needlessly slow)
    v = np.abs(np.diff(Q, axis=0)) / DT
    acc = np.abs(np.diff(v, axis=0)) / DT
    assert max(float(np.max(v / V)), float(np.max(acc / A))) > 0.9


@pytest.mark.parametrize("seed", range(3))
def test_a_stop_along_the_path_stays_on_it_and_passes_the_guard(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    path = curved(rng, 12)
    profile = drain(plan_profile(path, V, A))
    times = tick_times(profile.duration, DT)
    fastest = 0.0
    for k in range(1, times.shape[0] - 1, 7):
        t = float(times[k])
        stop = profile.stop(t)
        q_here, _ = profile.sample(t)
        np.testing.assert_array_equal(stop.y0, q_here)
        prev = profile.sample(float(times[k - 1]))[0]
        # the guard sees the stop continue the written samples: from the previous one through this one
        S = np.vstack([prev, q_here, stop.sample_batch(np.minimum(tick_times(stop.duration, DT), stop.duration))])
        S = np.vstack([S, S[-1:]])
        guard = SetpointGuard(np.tile([-1e3, 1e3], (6, 1)), V, A, DT)
        v_prev = (q_here - prev) / DT
        q_prev = q_here
        for q in S[2:]:
            assert guard.check(q, q_prev, v_prev) is None
            v_prev, q_prev = (q - q_prev) / DT, q
        # on the path: every sample is the spline at some s ahead of the stop's start
        s0 = profile.parameter(t)[0]
        for tau in np.linspace(0.0, stop.duration, 9):
            s, _ = stop.parameter(float(tau))
            assert s >= s0 - 1e-15
            np.testing.assert_allclose(stop.sample(float(tau))[0], path.at(s)[0], atol=1e-12)
        assert stop.parameter(stop.duration)[1] == 0.0
        speed = float(np.max(np.abs(profile.sample(t)[1]) / A))
        fastest = max(fastest, speed)
        # no slower than braking the fastest joint at a tenth of its limit: it brakes hard
        assert stop.duration <= 10.0 * speed + 2 * DT
    assert fastest > 0.05  # stops were tried at speed


def test_a_path_along_which_nothing_moves_is_short_and_still() -> None:
    q = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    path = SplinePath(np.array([0.0, 0.5, 1.0]), np.vstack([q, q, q]))
    profile = drain(plan_profile(path, V, A))
    assert profile.duration < 0.01
    np.testing.assert_array_equal(written(profile), np.tile(q, (written(profile).shape[0], 1)))


def test_bad_input() -> None:
    with pytest.raises(InvalidInput):
        SplinePath(np.array([0.0, 0.0, 1.0]), np.zeros((3, 2)))
    with pytest.raises(InvalidInput):
        SplinePath(np.array([0.0, 1.0]), np.zeros((3, 2)))
    with pytest.raises(InvalidInput):
        SplinePath(np.array([0.0, 1.0]), np.array([[0.0, np.nan], [1.0, 1.0]]))
    path = SplinePath(np.array([0.0, 1.0]), np.zeros((2, 6)))
    with pytest.raises(InvalidInput):
        drain(plan_profile(path, -V, A))
    with pytest.raises(InvalidInput):
        drain(plan_profile(path, V[:5], A))


def test_tick_times_are_the_ticks_sums() -> None:
    t, out = 0.0, []
    while t < 0.1:
        t += DT
        out.append(t)
    np.testing.assert_array_equal(tick_times(0.1, DT), out)
    assert tick_times(0.0, DT).tolist() == [DT]
