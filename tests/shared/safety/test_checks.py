"""SetpointGuard: shape, finite, joint limits, per-cycle velocity and acceleration; expectations by hand."""

from __future__ import annotations

import numpy as np
import pytest

from shared.errors import InvalidInput
from shared.safety.checks import Rejection, SetpointGuard

DT = 0.01  # a round period keeps the hand arithmetic readable
LIMITS = [[-1.0, 1.0], [-2.0, 2.0], [-2.62, 2.62]]
V_MAX = [1.0, 2.0, 3.0]
A_MAX = [10.0, 20.0, 30.0]
ZERO = np.zeros(3)


@pytest.fixture
def guard() -> SetpointGuard:
    return SetpointGuard(LIMITS, V_MAX, A_MAX, DT)


def test_attributes(guard: SetpointGuard) -> None:
    assert guard.n == 3
    assert guard.dt == DT
    np.testing.assert_array_equal(guard.limits, LIMITS)
    np.testing.assert_array_equal(guard.v_max, V_MAX)
    np.testing.assert_array_equal(guard.a_max, A_MAX)


def test_a_small_step_from_rest_passes(guard: SetpointGuard) -> None:
    # 0.0005 rad in 0.01 s: 0.05 rad/s, from rest 5 rad/s² (limits 1 and 10)
    assert guard.check([0.0005, 0.0, 0.0], ZERO, ZERO) is None


@pytest.mark.parametrize(
    "q",
    [
        [0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
        [[0.0, 0.0, 0.0]],
        0.0,
        "abc",
        None,
        object(),
        [0.0, [1.0, 2.0], 0.0],
        [0.0, None, 0.0],
        [1j, 0.0, 0.0],
        [True, False, True],
        {"a": 1},
    ],
)
def test_anything_but_n_numbers_is_a_shape_rejection(guard: SetpointGuard, q: object) -> None:
    rejection = guard.check(q, ZERO, ZERO)  # type: ignore[arg-type]
    assert rejection is not None
    assert rejection.code == "shape"
    assert rejection.field == "position"
    assert guard.check_static(q) == rejection  # type: ignore[arg-type]


def test_shape_reason_names_the_expected_count(guard: SetpointGuard) -> None:
    rejection = guard.check([0.0, 0.0], ZERO, ZERO)
    assert rejection is not None
    assert "3" in rejection.reason
    assert "(2,)" in rejection.reason


def test_integers_are_numbers(guard: SetpointGuard) -> None:
    assert guard.check_static([0, 1, -2]) is None


@pytest.mark.parametrize(("value", "joint"), [(float("nan"), 1), (float("inf"), 2), (-float("inf"), 0)])
def test_non_finite_is_rejected_with_its_joint(guard: SetpointGuard, value: float, joint: int) -> None:
    q = [0.0, 0.0, 0.0]
    q[joint] = value
    rejection = guard.check(q, ZERO, ZERO)
    assert rejection is not None
    assert rejection.code == "not_finite"
    assert rejection.joint == joint
    assert f"j{joint + 1}" in rejection.reason


def test_above_upper_limit(guard: SetpointGuard) -> None:
    rejection = guard.check_static([0.0, 0.0, 2.71])
    assert rejection == Rejection(
        "joint_limit", "j3 = 2.71 rad is above its upper limit 2.62 rad", field="position", joint=2
    )


def test_below_lower_limit(guard: SetpointGuard) -> None:
    rejection = guard.check_static([0.0, -2.5, 0.0])
    assert rejection is not None
    assert rejection.code == "joint_limit"
    assert rejection.joint == 1
    assert rejection.reason == "j2 = -2.5 rad is below its lower limit -2 rad"


def test_reason_shows_enough_digits_to_tell_value_from_limit(guard: SetpointGuard) -> None:
    rejection = guard.check_static([0.0, 0.0, 2.6201])
    assert rejection is not None
    assert "2.6201" in rejection.reason
    assert "2.62 rad" in rejection.reason


def test_a_target_on_the_limit_passes(guard: SetpointGuard) -> None:
    assert guard.check_static([1.0, -2.0, 2.62]) is None


def test_the_first_violating_joint_is_reported(guard: SetpointGuard) -> None:
    rejection = guard.check_static([1.5, 2.5, 0.0])
    assert rejection is not None
    assert rejection.joint == 0


def test_check_static_ignores_velocity(guard: SetpointGuard) -> None:
    # a move_jp target far from where the arm is: only the limits matter
    assert guard.check_static([0.9, 1.9, 2.6]) is None


def test_limits_come_before_velocity(guard: SetpointGuard) -> None:
    rejection = guard.check([0.0, 0.0, 2.7], ZERO, ZERO)  # also 270 rad/s
    assert rejection is not None
    assert rejection.code == "joint_limit"


def test_too_fast(guard: SetpointGuard) -> None:
    # 0.011 rad in 0.01 s = 1.1 rad/s > 1 rad/s
    rejection = guard.check([0.011, 0.0, 0.0], ZERO, np.array([1.0, 0.0, 0.0]))
    assert rejection is not None
    assert rejection.code == "velocity"
    assert rejection.joint == 0
    assert "j1" in rejection.reason
    assert "1.1 rad/s" in rejection.reason
    assert "limit 1 rad/s" in rejection.reason


def test_velocity_comes_before_acceleration(guard: SetpointGuard) -> None:
    # from rest, 0.011 rad is 1.1 rad/s and 110 rad/s²: the velocity is reported
    rejection = guard.check([0.011, 0.0, 0.0], ZERO, ZERO)
    assert rejection is not None
    assert rejection.code == "velocity"


def test_velocity_on_the_limit_passes_within_tolerance(guard: SetpointGuard) -> None:
    v_prev = np.array([1.0, 0.0, 0.0])
    assert guard.check([0.01, 0.0, 0.0], ZERO, v_prev) is None
    assert guard.check([0.01 * (1 + 1e-7), 0.0, 0.0], ZERO, v_prev) is None
    rejection = guard.check([0.01 * (1 + 1e-5), 0.0, 0.0], ZERO, v_prev)
    assert rejection is not None
    assert rejection.code == "velocity"


def test_negative_velocity_is_judged_by_magnitude(guard: SetpointGuard) -> None:
    q_prev = np.array([0.0, 1.0, 0.0])
    # j2 moves -0.021 rad: 2.1 rad/s > 2 rad/s
    rejection = guard.check([0.0, 0.979, 0.0], q_prev, np.array([0.0, -2.0, 0.0]))
    assert rejection is not None
    assert (rejection.code, rejection.joint) == ("velocity", 1)


def test_too_much_acceleration(guard: SetpointGuard) -> None:
    # from rest, 0.0011 rad in one cycle: 0.11 rad/s, 11 rad/s² > 10 rad/s²
    rejection = guard.check([0.0011, 0.0, 0.0], ZERO, ZERO)
    assert rejection is not None
    assert rejection.code == "acceleration"
    assert rejection.joint == 0
    assert "11 rad/s²" in rejection.reason
    assert "limit 10 rad/s²" in rejection.reason
    # 0.0009 rad: 9 rad/s² passes
    assert guard.check([0.0009, 0.0, 0.0], ZERO, ZERO) is None


def test_too_much_deceleration(guard: SetpointGuard) -> None:
    # j3 at 3 rad/s brakes to 0.0289 rad per cycle = 2.89 rad/s: -11 rad/s² is fine (limit 30) ...
    v_prev = np.array([0.0, 0.0, 3.0])
    assert guard.check([0.0, 0.0, 0.0289], ZERO, v_prev) is None
    # ... stopping dead is -300 rad/s²
    rejection = guard.check([0.0, 0.0, 0.0], ZERO, v_prev)
    assert rejection is not None
    assert (rejection.code, rejection.joint) == ("acceleration", 2)


def test_nan_in_the_history_rejects_instead_of_passing(guard: SetpointGuard) -> None:
    nan = np.array([np.nan, 0.0, 0.0])
    rejection = guard.check(ZERO, nan, ZERO)
    assert rejection is not None
    assert (rejection.code, rejection.joint) == ("velocity", 0)
    rejection = guard.check(ZERO, ZERO, nan)
    assert rejection is not None
    assert (rejection.code, rejection.joint) == ("acceleration", 0)


def test_a_wrong_history_shape_is_a_caller_error(guard: SetpointGuard) -> None:
    with pytest.raises(InvalidInput):
        guard.check(ZERO, np.zeros(1), ZERO)
    with pytest.raises(InvalidInput):
        guard.check(ZERO, ZERO, np.zeros(4))


def test_tolerance_is_relative_to_the_limit() -> None:
    strict = SetpointGuard(LIMITS, V_MAX, A_MAX, DT, tolerance=0.0)
    loose = SetpointGuard(LIMITS, V_MAX, A_MAX, DT, tolerance=0.2)
    q = [0.00115, 0.0, 0.0]  # 11.5 rad/s² from rest
    assert strict.check(q, ZERO, ZERO) is not None
    assert loose.check(q, ZERO, ZERO) is None  # up to 12 rad/s²


def test_rejection_to_dict() -> None:
    rejection = Rejection("velocity", "j2 too fast", joint=1)
    assert rejection.to_dict() == {"code": "velocity", "reason": "j2 too fast", "field": "position", "joint": 1}
    assert Rejection("state", "x", field="state").to_dict()["joint"] is None


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"limits": [[0.0, 1.0, 2.0]] * 3}, "limits"),
        ({"limits": [0.0, 1.0, 2.0]}, "limits"),
        ({"limits": [[1.0, 0.0], [-2.0, 2.0], [-1.0, 1.0]]}, "limits"),
        ({"limits": [[np.nan, 1.0], [-2.0, 2.0], [-1.0, 1.0]]}, "limits"),
        ({"v_max": [1.0, 0.0, 1.0]}, "v_max"),
        ({"v_max": [1.0, 1.0]}, "v_max"),
        ({"a_max": [1.0, -1.0, 1.0]}, "a_max"),
        ({"a_max": [1.0, np.inf, 1.0]}, "a_max"),
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"tolerance": -1e-6}, "tolerance"),
    ],
)
def test_bad_configuration_raises(kwargs: dict[str, object], field: str) -> None:
    args: dict[str, object] = {"limits": LIMITS, "v_max": V_MAX, "a_max": A_MAX, "dt": DT} | kwargs
    with pytest.raises(InvalidInput) as info:
        SetpointGuard(**args)  # type: ignore[arg-type]
    assert info.value.field == field


def test_configuration_arrays_are_read_only(guard: SetpointGuard) -> None:
    with pytest.raises(ValueError):
        guard.v_max[0] = 100.0


def _near_the_bounds(rng: np.random.Generator, guard: SetpointGuard, n: int) -> list[tuple[np.ndarray, ...]]:
    """Setpoints, previous setpoints and velocities that pass or fail each check by a little."""
    lo, hi = guard.limits[:, 0], guard.limits[:, 1]
    cases: list[tuple[np.ndarray, ...]] = []
    for _ in range(n):
        q_prev = rng.uniform(lo, hi)
        v_prev = rng.uniform(-1.0, 1.0, guard.n) * guard.v_max
        # a velocity about its limit, an acceleration about its limit, a position about a joint limit
        v = v_prev + rng.uniform(-1.02, 1.02, guard.n) * guard.a_max * guard.dt
        v = np.clip(v, -1.02 * guard.v_max, 1.02 * guard.v_max)
        q = q_prev + v * guard.dt
        if rng.random() < 0.3:
            j = rng.integers(guard.n)
            q[j] = (hi if rng.random() < 0.5 else lo)[j] + rng.normal(0.0, 1e-6)
        if rng.random() < 0.05:
            q[rng.integers(guard.n)] = rng.choice([np.nan, np.inf, -np.inf])
        if rng.random() < 0.05:
            v_prev[rng.integers(guard.n)] = np.nan
        cases.append((q, q_prev, v_prev))
    return cases


def test_the_float_path_answers_as_the_array_path(guard: SetpointGuard) -> None:
    rng = np.random.default_rng(11)
    answers = set()
    for q, q_prev, v_prev in _near_the_bounds(rng, guard, 4000):
        expected = guard._check_arrays(q, q_prev, v_prev)
        assert guard.check(q, q_prev, v_prev) == expected
        assert guard.check(q.tolist(), q_prev, v_prev) == expected
        answers.add(None if expected is None else expected.code)
        horizon = float(rng.uniform(0.01, 0.2))
        target = q_prev + rng.uniform(-1.05, 1.05, guard.n) * guard.v_max * horizon
        expected = guard._check_stream_arrays(target, q_prev, horizon)
        assert guard.check_stream(target, q_prev, horizon) == expected
        assert guard.check_stream(target.tolist(), q_prev, horizon) == expected
        answers.add(None if expected is None else "stream " + expected.code)
    # every kind of answer came up, so both paths were compared on each
    assert answers >= {None, "velocity", "acceleration", "joint_limit", "not_finite", "stream velocity"}


@pytest.mark.parametrize("seed", range(30))
def test_check_path_finds_what_checking_one_setpoint_per_cycle_finds(seed: int) -> None:
    # random smooth-ish paths about the limits: the batch answer is the loop's, index and words
    rng = np.random.default_rng(seed)
    guard = SetpointGuard([[-3.0, 3.0]] * 6, [2.0] * 6, [8.0] * 6, 0.003)
    acc = rng.uniform(-8.3, 8.3, (60, 6)) * rng.uniform(0.2, 1.0)
    Q = np.cumsum(np.cumsum(acc * 0.003, axis=0) * 0.003, axis=0) * rng.uniform(0.5, 40.0) + rng.uniform(-2.9, 2.9, 6)
    q0 = Q[0] - rng.uniform(-1e-4, 1e-4, 6)
    expected = None
    q_prev, v_prev = q0, np.zeros(6)
    for k, q in enumerate([*Q, Q[-1]]):
        rejection = guard.check(q, q_prev, v_prev)
        if rejection is not None:
            expected = (k, rejection)
            break
        v_prev, q_prev = (q - q_prev) / 0.003, q
    assert guard.check_path(Q, q0) == expected


def test_check_path_judges_the_hold_after_the_last_setpoint() -> None:
    guard = SetpointGuard([[-3.0, 3.0]], [2.0], [8.0], 0.003)
    moving = np.array([[0.0], [0.003], [0.006]])  # 1 rad/s at the end: stopping in one cycle is 333 rad/s²
    assert guard.check_path(moving, [-0.003], [1.0], hold=False) is None
    found = guard.check_path(moving, [-0.003], [1.0])
    assert found is not None and found[0] == 3 and found[1].code == "acceleration"
