"""JointMove and StopProfile: durations and samples by hand, and every 3 ms sample through the SetpointGuard."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_gateway.core.motion import JointMove, StopProfile
from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray
from shared.safety.checks import Rejection, SetpointGuard

DT = 0.003  # the gateway's control period (thesis 3.5)


def first_rejection(
    profile: JointMove | StopProfile,
    guard: SetpointGuard,
    v_before: FloatArray,
    *,
    profile_velocity: bool = False,
) -> Rejection | None:
    """Feed the samples at k * DT, past the end into rest, to the guard; the first rejection or None.

    ``v_prev`` is the discrete velocity of the previous step (``v_before`` before
    the first), or with ``profile_velocity`` the profile's own velocity there.
    """
    steps = math.ceil(profile.duration / DT) + 3
    q_prev, v_profile = profile.sample(0.0)
    v_prev = np.asarray(v_before, dtype=np.float64)
    for k in range(1, steps):
        q, v = profile.sample(k * DT)
        rejection = guard.check(q, q_prev, v_profile if profile_velocity else v_prev)
        if rejection is not None:
            return rejection
        v_prev = (q - q_prev) / DT
        q_prev, v_profile = q, v
    return None


# --- JointMove by hand -------------------------------------------------------------------------------------------


def test_trapezoid_single_joint() -> None:
    # D = 2 rad, v = 1 rad/s, a = 2 rad/s²: v²/a = 0.5 < D, so it cruises.
    # accelerating 0.5 s (0.25 rad), cruising 1.5 s (1.5 rad), braking 0.5 s (0.25 rad): 2.5 s
    move = JointMove([0.0], [2.0], [1.0], [2.0])
    assert move.duration == pytest.approx(2.5, rel=1e-12)
    q, v = move.sample(0.25)  # a t²/2 = 0.0625, a t = 0.5
    assert q == pytest.approx([0.0625], rel=1e-12)
    assert v == pytest.approx([0.5], rel=1e-12)
    q, v = move.sample(1.25)
    assert q == pytest.approx([1.0], rel=1e-12)
    assert v == pytest.approx([1.0], rel=1e-12)
    q, v = move.sample(2.25)
    assert q == pytest.approx([2.0 - 0.0625], rel=1e-12)
    assert v == pytest.approx([0.5], rel=1e-12)


def test_triangle_single_joint() -> None:
    # D = 0.18 rad < v²/a = 0.5: never reaches v_max. T = 2 sqrt(D/a) = 2 sqrt(0.09) = 0.6 s, peak 0.6 rad/s
    move = JointMove([1.0], [1.18], [1.0], [2.0])
    assert move.duration == pytest.approx(0.6, rel=1e-12)
    q, v = move.sample(0.3)
    assert q == pytest.approx([1.09], rel=1e-12)
    assert v == pytest.approx([0.6], rel=1e-12)
    q, v = move.sample(0.1)  # 2 * 0.01 / 2
    assert q == pytest.approx([1.01], rel=1e-12)
    assert v == pytest.approx([0.2], rel=1e-12)


def test_boundary_between_triangle_and_trapezoid() -> None:
    # D = v²/a = 0.5: both formulas give 1 s and the peak touches v_max
    move = JointMove([0.0], [0.5], [1.0], [2.0])
    assert move.duration == pytest.approx(1.0, rel=1e-12)
    assert move.sample(0.5)[1] == pytest.approx([1.0], rel=1e-12)


def test_negative_direction() -> None:
    move = JointMove([1.0], [-1.0], [1.0], [2.0])
    assert move.duration == pytest.approx(2.5, rel=1e-12)
    q, v = move.sample(0.25)
    assert q == pytest.approx([1.0 - 0.0625], rel=1e-12)
    assert v == pytest.approx([-0.5], rel=1e-12)


def test_the_slowest_joint_sets_the_duration_and_the_others_end_with_it() -> None:
    # j1: the trapezoid above, 2.5 s. j2: 0.18 rad alone takes 0.6 s; stretched to 2.5 s it is the gentlest
    # triangle, half the distance at half the time, peak 2 * 0.18 / 2.5 = 0.144 rad/s.
    # j3: 2.2 rad at 1 rad/s, a = 100 alone takes 2.2 + 0.01 s; in 2.5 s a triangle would peak at
    # 1.76 rad/s > v_max, so it cruises at 1 rad/s after t_acc = 2.5 - 2.2 = 0.3 s (a = 1/0.3 rad/s²).
    move = JointMove([0.0, 0.0, 0.0], [2.0, 0.18, 2.2], [1.0, 1.0, 1.0], [2.0, 2.0, 100.0])
    assert move.duration == pytest.approx(2.5, rel=1e-12)
    q, v = move.sample(1.25)
    assert q == pytest.approx([1.0, 0.09, 1.1], rel=1e-12)
    assert v == pytest.approx([1.0, 0.144, 1.0], rel=1e-12)
    q, v = move.sample(0.15)
    assert q[2] == pytest.approx(0.5 / 0.3 * 0.15**2, rel=1e-12)
    assert v[2] == pytest.approx(0.5, rel=1e-12)
    for t in (0.1, 0.7, 1.9, 2.45):
        q, v = move.sample(t)
        assert np.all(np.abs(v) <= np.array([1.0, 1.0, 1.0]) * (1 + 1e-12))
        assert np.all((q >= 0.0) & (q <= [2.0, 0.18, 2.2]))
    q, v = move.sample(2.5 - 1e-9)
    assert q == pytest.approx([2.0, 0.18, 2.2], abs=1e-8)


def test_endpoints_are_exact() -> None:
    q0 = np.array([0.1, -0.7, 1.3])
    q1 = np.array([-0.4, 0.2, 1.3 + 1e-9])
    move = JointMove(q0, q1, [1.0, 0.5, 2.0], [3.0, 1.0, 8.0])
    for t in (0.0, -1.0):
        q, v = move.sample(t)
        assert np.array_equal(q, q0)
        assert np.array_equal(v, np.zeros(3))
    for t in (move.duration, move.duration + 1.0):
        q, v = move.sample(t)
        assert np.array_equal(q, q1)
        assert np.array_equal(v, np.zeros(3))


def test_samples_are_new_arrays() -> None:
    q0 = np.array([0.0, 0.0])
    move = JointMove(q0, [1.0, 1.0], [1.0, 1.0], [1.0, 1.0])
    q, _ = move.sample(0.0)
    q[0] = 5.0
    assert move.sample(0.0)[0][0] == 0.0
    q0[0] = 5.0  # the move kept its own copy
    assert move.sample(0.0)[0][0] == 0.0


def test_zero_length_move() -> None:
    move = JointMove([0.3, -0.2], [0.3, -0.2], [1.0, 1.0], [1.0, 1.0])
    assert move.duration == 0.0
    for t in (0.0, 1.0):
        q, v = move.sample(t)
        assert np.array_equal(q, [0.3, -0.2])
        assert np.array_equal(v, [0.0, 0.0])


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (([0.0, 0.0], [1.0], [1.0, 1.0], [1.0, 1.0]), "q1"),
        (([0.0], [np.nan], [1.0], [1.0]), "q1"),
        (([0.0], [1.0], [0.0], [1.0]), "v_max"),
        (([0.0], [1.0], [1.0], [-1.0]), "a_max"),
        (([[0.0]], [1.0], [1.0], [1.0]), "q0"),
    ],
)
def test_bad_moves_raise(args: tuple[object, ...], field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        JointMove(*args)  # type: ignore[arg-type]
    assert info.value.field == field


# --- JointMove through the guard ---------------------------------------------------------------------------------


def test_first_step_from_rest_is_half_the_acceleration() -> None:
    # a t²/2 at t = 3 ms from rest: a discrete velocity a dt / 2 and acceleration a / 2
    move = JointMove([0.0], [2.0], [1.0], [2.0])
    q, _ = move.sample(DT)
    assert q == pytest.approx([0.5 * 2.0 * DT**2], rel=1e-12)


def random_case(rng: np.random.Generator) -> tuple[SetpointGuard, FloatArray, FloatArray]:
    n = int(rng.integers(1, 8))
    limits = np.column_stack([rng.uniform(-3.0, -0.5, n), rng.uniform(0.5, 3.0, n)])
    v_max = rng.uniform(0.8, 3.0, n)
    a_max = rng.uniform(0.5, 40.0, n)
    guard = SetpointGuard(limits, v_max, a_max, DT)
    q0 = rng.uniform(limits[:, 0], limits[:, 1])
    q1 = rng.uniform(limits[:, 0], limits[:, 1])
    kind = rng.integers(0, 6, n)
    q1 = np.where(kind == 0, q0, q1)  # a joint that does not move
    q1 = np.where(kind == 1, q0 + rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-12, -4, n), q1)  # tiny
    q1 = np.where(kind == 2, limits[:, 1], q1)  # onto the upper limit
    q1 = np.clip(q1, limits[:, 0], limits[:, 1])
    return guard, q0, q1


@pytest.mark.parametrize("seed", range(24))
def test_every_sample_of_a_random_move_passes_the_guard(seed: int) -> None:
    guard, q0, q1 = random_case(np.random.default_rng(seed))
    move = JointMove(q0, q1, guard.v_max, guard.a_max)
    zero = np.zeros(guard.n)
    assert first_rejection(move, guard, zero) is None
    assert first_rejection(move, guard, zero, profile_velocity=True) is None


@pytest.mark.parametrize(
    ("q1", "v_max", "a_max"),
    [
        ([1e-9, 0.0], [1.0, 1.0], [2.0, 2.0]),  # the longest joint moves a nanoradian
        ([0.0, 0.0], [1.0, 1.0], [2.0, 2.0]),  # nothing moves
        ([2.0, 2.0 + 1e-12], [1.0, 1.0], [2.0, 2.0]),  # two joints almost equally slow
        ([0.5, -0.5], [1.0, 1.0], [2.0, 2.0]),  # exactly on the triangle/trapezoid boundary
        ([DT * 1e-3, 2.0], [3.0, 3.0], [40.0, 40.0]),  # a move shorter than one cycle beside a long one
    ],
)
def test_edge_moves_pass_the_guard(q1: list[float], v_max: list[float], a_max: list[float]) -> None:
    guard = SetpointGuard([[-3.0, 3.0]] * 2, v_max, a_max, DT)
    move = JointMove([0.0, 0.0], q1, v_max, a_max)
    assert first_rejection(move, guard, np.zeros(2)) is None


def test_the_guard_check_is_not_vacuous() -> None:
    # The move uses its limits in full: a guard 1 % tighter rejects it.
    v_max, a_max = np.array([1.0]), np.array([2.0])
    move = JointMove([0.0], [2.0], v_max, a_max)
    tighter_a = SetpointGuard([[-3.0, 3.0]], v_max, 0.99 * a_max, DT)
    rejection = first_rejection(move, tighter_a, np.zeros(1))
    assert rejection is not None and rejection.code == "acceleration"
    tighter_v = SetpointGuard([[-3.0, 3.0]], 0.99 * v_max, a_max, DT)
    rejection = first_rejection(move, tighter_v, np.zeros(1))
    assert rejection is not None and rejection.code == "velocity"


# --- StopProfile -------------------------------------------------------------------------------------------------


def test_stop_by_hand() -> None:
    # j1 at 1 rad/s needs 1 / 2 = 0.5 s at 2 rad/s², j2 at 0.5 rad/s alone 0.25 s: the stop takes 0.5 s.
    # j1 brakes at a_max and travels v²/(2a) = 0.25 rad; j2 brakes at 1 rad/s² and travels 0.5 * 0.5 / 2 = 0.125 rad.
    stop = StopProfile([0.0, 1.0], [1.0, 0.5], [2.0, 2.0])
    assert stop.duration == pytest.approx(0.5, rel=1e-12)
    np.testing.assert_allclose(stop.q_final, [0.25, 1.125], rtol=1e-12)
    q, v = stop.sample(0.25)  # q + v t - (v / T) t² / 2
    np.testing.assert_allclose(q, [0.25 - 0.0625, 1.0 + 0.125 - 0.03125], rtol=1e-12)
    np.testing.assert_allclose(v, [0.5, 0.25], rtol=1e-12)
    q, v = stop.sample(0.0)
    assert np.array_equal(q, [0.0, 1.0])
    assert np.array_equal(v, [1.0, 0.5])
    for t in (0.5, 1.0):
        q, v = stop.sample(t)
        assert np.array_equal(q, stop.q_final)
        assert np.array_equal(v, [0.0, 0.0])


def test_stop_ends_at_rest_within_braking_distance() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        n = int(rng.integers(1, 8))
        v = rng.uniform(-2.0, 2.0, n)
        a = rng.uniform(0.5, 40.0, n)
        q = rng.uniform(-1.0, 1.0, n)
        stop = StopProfile(q, v, a)
        T = max(abs(v) / a)
        travel = stop.q_final - q
        assert stop.duration == pytest.approx(T, rel=1e-12)
        assert np.all(np.sign(travel) == np.sign(v))  # it never reverses
        shortest = v**2 / (2 * a)
        limiting = int(np.argmax(abs(v) / a))
        assert abs(travel[limiting]) == pytest.approx(shortest[limiting], rel=1e-12)
        assert np.all(np.abs(travel) >= shortest * (1 - 1e-12))  # nothing stops in less than its braking distance
        assert np.all(np.abs(travel) <= np.abs(v) * T / 2 * (1 + 1e-12))  # uniform braking over T
        assert np.array_equal(stop.sample(T)[1], np.zeros(n))


def test_stop_keeps_the_direction_of_motion() -> None:
    v0 = np.array([1.0, -0.5, 0.25])
    stop = StopProfile(np.zeros(3), v0, [2.0, 2.0, 2.0])
    for t in (0.1, 0.3, 0.45):
        _, v = stop.sample(t)
        np.testing.assert_allclose(v / np.linalg.norm(v), v0 / np.linalg.norm(v0), rtol=1e-12)


def test_stop_at_rest_is_immediate() -> None:
    stop = StopProfile([0.2, 0.3], [0.0, 0.0], [1.0, 1.0])
    assert stop.duration == 0.0
    assert np.array_equal(stop.q_final, [0.2, 0.3])
    assert np.array_equal(stop.sample(0.0)[0], [0.2, 0.3])


@pytest.mark.parametrize("seed", range(24))
def test_every_sample_of_a_random_stop_passes_the_guard(seed: int) -> None:
    rng = np.random.default_rng(1000 + seed)
    n = int(rng.integers(1, 8))
    v_max = rng.uniform(0.3, 3.0, n)
    a_max = rng.uniform(0.5, 40.0, n)
    v = rng.uniform(-1.0, 1.0, n) * v_max
    kind = rng.integers(0, 4, n)
    v = np.where(kind == 0, 0.0, v)
    v = np.where(kind == 1, np.sign(v) * 10.0 ** rng.uniform(-12, -4, n), v)
    q = rng.uniform(-1.0, 1.0, n)
    guard = SetpointGuard(np.column_stack([q - 5.0, q + 5.0]), v_max, a_max, DT)
    stop = StopProfile(q, v, a_max)
    # the arm was moving at v: that is the velocity of the cycle before the stop
    assert first_rejection(stop, guard, v) is None
    assert first_rejection(stop, guard, v, profile_velocity=True) is None


def test_a_stop_shorter_than_one_cycle_passes_the_guard() -> None:
    a_max = np.array([40.0, 40.0])
    v = np.array([0.05, -0.01])  # 1.25 ms to rest
    guard = SetpointGuard([[-1.0, 1.0]] * 2, [1.0, 1.0], a_max, DT)
    stop = StopProfile([0.0, 0.0], v, a_max)
    assert stop.duration < DT
    assert first_rejection(stop, guard, v) is None


def test_the_stop_check_is_not_vacuous() -> None:
    a_max = np.array([2.0])
    stop = StopProfile([0.0], [1.0], a_max)
    tighter = SetpointGuard([[-3.0, 3.0]], [1.0], 0.99 * a_max, DT)
    rejection = first_rejection(stop, tighter, np.array([1.0]))
    assert rejection is not None and rejection.code == "acceleration"


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (([0.0, 0.0], [1.0], [1.0, 1.0]), "v"),
        (([0.0], [np.inf], [1.0]), "v"),
        (([0.0], [1.0], [0.0]), "a_max"),
    ],
)
def test_bad_stops_raise(args: tuple[object, ...], field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        StopProfile(*args)  # type: ignore[arg-type]
    assert info.value.field == field


def test_a_stretched_move_ends_at_min_duration_within_every_limit() -> None:
    v_max, a_max = np.array([1.0, 2.0]), np.array([2.0, 5.0])
    q0, q1 = np.array([0.0, 1.0]), np.array([0.5, -1.0])
    short = JointMove(q0, q1, v_max, a_max)
    move = JointMove(q0, q1, v_max, a_max, min_duration=3.0 * short.duration)
    assert move.duration == pytest.approx(3.0 * short.duration)
    dt = 1e-3
    t = np.arange(0.0, move.duration + dt, dt)
    q = np.array([move.sample(float(x))[0] for x in t])
    np.testing.assert_allclose(q[0], q0)
    np.testing.assert_allclose(q[-1], q1)
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    assert np.all(np.abs(v) <= v_max * (1 + 1e-9))
    assert np.all(np.abs(a) <= a_max * (1 + 1e-6))
    # stretched, it is slower than the time-optimal move everywhere it can be compared
    assert np.max(np.abs(v[:, 1])) < 0.99 * v_max[1]
    # a min_duration below the time-optimal one changes nothing
    assert JointMove(q0, q1, v_max, a_max, min_duration=0.5 * short.duration).duration == short.duration


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_a_bad_min_duration_is_refused(bad: float) -> None:
    with pytest.raises(InvalidInput) as info:
        JointMove([0.0], [1.0], [1.0], [1.0], min_duration=bad)
    assert info.value.field == "min_duration"
