"""RuckigMove: random state-to-state moves through the SetpointGuard at 3 ms, limits, endpoints, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_gateway.core.motion import JointMove
from services.robot_gateway.core.p2p import RuckigMove, continuable, default_jerk
from shared.cell import load_cell
from shared.errors import InvalidInput, JointLimitViolation
from shared.kinematics.transforms import FloatArray
from shared.safety.checks import SetpointGuard

DT = 0.003  # the gateway's control period (thesis 3.5)
ARM = load_cell("aramis").arm("arm1")
V = np.asarray(ARM.max_joint_velocity, dtype=np.float64)
A = np.asarray(ARM.max_joint_acceleration, dtype=np.float64)
J = np.asarray(ARM.max_joint_jerk, dtype=np.float64)
LIMITS = np.asarray(ARM.robot.joint_limits, dtype=np.float64)


def grid_samples(move: RuckigMove) -> FloatArray:
    """The positions the tick writes: ``sample(min(k dt, duration))`` until past the end, then two holds."""
    ts = []
    t = 0.0
    while t < move.duration:
        t += DT
        ts.append(min(t, move.duration))
    ts += [move.duration, move.duration]
    return np.array([move.q0, *[move.sample(t)[0] for t in ts]])


def random_state(rng: np.random.Generator, rest: bool) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    q0 = rng.uniform(LIMITS[:, 0], LIMITS[:, 1])
    q1 = rng.uniform(LIMITS[:, 0], LIMITS[:, 1])
    if rest:
        return q0, q1, np.zeros(6), np.zeros(6)
    return q0, q1, rng.uniform(-V, V), rng.uniform(-A, A)


@pytest.mark.parametrize("seed", [0, 1])
def test_random_moves_pass_the_guard_within_every_limit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    guard = SetpointGuard(np.c_[np.full(6, -100.0), np.full(6, 100.0)], V, A, DT)
    for i in range(100):
        q0, q1, v0, a0 = random_state(rng, rest=i % 4 == 0)
        move = RuckigMove(q0, q1, V, A, J, v0=v0, a0=a0)
        # what came before: the motion the move takes over from, at its continued acceleration
        Q = grid_samples(move)
        v_prev = move.v0 - 0.5 * DT * move.a0
        q_prev = Q[0]
        for q in Q[1:]:
            rejection = guard.check(q, q_prev, v_prev)
            assert rejection is None, (i, rejection)
            v_prev, q_prev = (q - q_prev) / DT, q
        Qh = np.vstack([Q[0] - (move.v0 - 0.5 * DT * move.a0) * DT, Q])
        vel = np.diff(Qh, axis=0) / DT
        acc = np.diff(vel, axis=0) / DT
        jerk = np.diff(acc, axis=0) / DT
        assert np.all(np.abs(vel[1:]) <= V * (1 + 1e-9))
        assert np.all(np.abs(acc) <= A * (1 + 1e-9))
        assert np.all(np.abs(jerk) <= J * (1 + 1e-6))  # finite differences of a C2 concatenation
        assert np.all(move.max_jerk() <= J)  # ruckig's analytic phases


def test_analytic_states_within_the_limits() -> None:
    rng = np.random.default_rng(5)
    for i in range(50):
        q0, q1, v0, a0 = random_state(rng, rest=i % 4 == 0)
        move = RuckigMove(q0, q1, V, A, J, v0=v0, a0=a0)
        for t in np.linspace(0.0, move.duration, 400):
            _, v, a = move.state(float(t))
            assert np.all(np.abs(v) <= V) and np.all(np.abs(a) <= A)


def test_exact_endpoints_and_clamped_time() -> None:
    rng = np.random.default_rng(2)
    for _ in range(30):
        q0, q1, v0, a0 = random_state(rng, rest=False)
        move = RuckigMove(q0, q1, V, A, J, v0=v0, a0=a0)
        for t in (0.0, -1.0):
            q, v = move.sample(t)
            assert np.array_equal(q, q0) and np.array_equal(v, v0)
        for t in (move.duration, move.duration + 1.0):
            q, v = move.sample(t)
            assert np.array_equal(q, q1) and np.array_equal(v, np.zeros(6))
        assert np.array_equal(move.q0, q0) and np.array_equal(move.q1, q1)


def test_all_joints_arrive_together() -> None:
    rng = np.random.default_rng(3)
    for i in range(50):
        q0, q1, v0, a0 = random_state(rng, rest=i % 2 == 0)
        move = RuckigMove(q0, q1, V, A, J, v0=v0, a0=a0)
        q, v = move.sample(move.duration - 0.01)
        # 10 ms before the end every joint still moves, none has arrived and waits
        assert np.all(np.abs(v) > 0.0), (i, v)
        assert np.all(q != q1)


def test_from_rest_a_straight_line_close_to_the_joint_move() -> None:
    rng = np.random.default_rng(4)
    ratios = []
    for _ in range(200):
        q0, q1, _, _ = random_state(rng, rest=True)
        move = RuckigMove(q0, q1, V, A, J)
        trapezoid = JointMove(q0, q1, V, A)
        ratio = move.duration / trapezoid.duration
        ratios.append(ratio)
        assert ratio >= 1.0  # the trapezoid is the time-optimal profile of the same v and a limits
        if np.max(np.abs(q1 - q0) / V) >= 0.5:  # the slowest joint's way at least half a second at full speed
            assert ratio <= 1.10
        d = q1 - q0
        for t in np.linspace(0.0, move.duration, 17):
            off = move.sample(float(t))[0] - q0
            s = float(off @ d / (d @ d))
            assert np.max(np.abs(off - s * d)) < 1e-9  # phase synchronized: on the line
    assert float(np.mean(ratios)) <= 1.10


def test_min_duration_stretches_and_stays_within_the_limits() -> None:
    guard = SetpointGuard(LIMITS, V, A, DT)
    q0 = np.zeros(6)
    q1 = np.full(6, 0.1)
    move = RuckigMove(q0, q1, V, A, J, v0=0.5 * V, min_duration=2.0)
    assert move.duration == pytest.approx(2.0, abs=1e-9)
    Q = grid_samples(move)
    q_prev, v_prev = Q[0], move.v0.copy()
    for q in Q[1:]:
        assert guard.check(q, q_prev, v_prev) is None
        v_prev, q_prev = (q - q_prev) / DT, q


def test_start_acceleration_continued_within_the_velocity_limit() -> None:
    # at full speed with full acceleration the speed would pass v_max by a²/2j: the acceleration is not continued
    a = continuable(V.copy(), A.copy(), V, A, J)
    assert np.all(a == 0.0)
    a = continuable(np.zeros(6), 2 * A, V, A, J)
    assert np.all(a == A)
    move = RuckigMove(np.zeros(6), np.full(6, 1.0), V, A, J, v0=V, a0=A)
    for t in np.linspace(0.0, move.duration, 500):
        assert np.all(np.abs(move.state(float(t))[1]) <= V)


def test_default_jerk() -> None:
    assert np.allclose(default_jerk(A), A / 0.05)
    assert np.allclose(J, A / 0.05)  # arm1 has no max_joint_jerk in its cell file


def test_joint_limit_of_the_profile_refused() -> None:
    # fast towards the upper limit of j1, the target behind: the profile would pass the limit
    q0 = LIMITS[:, 1] - 0.01
    v0 = V.copy()
    with pytest.raises(JointLimitViolation) as err:
        RuckigMove(q0, q0 - 0.5, V, A, J, v0=v0, limits=LIMITS)
    assert err.value.details["joint"] == 0 and err.value.field == "position"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"q1": [math.nan, 0, 0, 0, 0, 0]}, "q1"),
        ({"q1": [0.0] * 5}, "q1"),
        ({"v0": V * 1.01}, "v0"),
        ({"v0": [math.inf, 0, 0, 0, 0, 0]}, "v0"),
        ({"a0": -A * 1.5}, "a0"),
        ({"j_max": np.zeros(6)}, "j_max"),
        ({"min_duration": math.nan}, "min_duration"),
    ],
)
def test_bad_input_refused(kwargs: dict[str, object], field: str) -> None:
    args: dict[str, object] = {"q0": np.zeros(6), "q1": np.full(6, 0.2), "v_max": V, "a_max": A, "j_max": J}
    args.update(kwargs)
    q0, q1, v_max, a_max, j_max = (args.pop(k) for k in ("q0", "q1", "v_max", "a_max", "j_max"))
    with pytest.raises(InvalidInput) as err:
        RuckigMove(q0, q1, v_max, a_max, j_max, **args)  # type: ignore[arg-type]
    assert err.value.field == field


def test_a_ruckig_error_is_invalid_input_never_a_move() -> None:
    # finite, but beyond what ruckig's solver handles: its exception becomes InvalidInput naming the target
    with pytest.raises(InvalidInput, match="no point-to-point profile") as err:
        RuckigMove(np.zeros(6), np.full(6, 1e20), V, A, J)
    assert err.value.field == "target" and "\n" not in err.value.message


def test_nan_time_refused() -> None:
    move = RuckigMove(np.zeros(6), np.full(6, 0.2), V, A, J)
    with pytest.raises(InvalidInput):
        move.sample(math.nan)
