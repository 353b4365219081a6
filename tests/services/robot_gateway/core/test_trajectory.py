"""The sampled trajectory, its shared clock, and the clock's ramps: judged by the setpoint guard itself.

Every test plays the players as the ticks do (one ``next()`` per tick) and hands each setpoint to a
:class:`~shared.safety.checks.SetpointGuard` with the cell's limits, as the tick does; a ramp that breaks a
limit is refused there. The trajectories are quintic rest-to-rest motions built here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_gateway.core.trajectory import (
    SampledTrajectory,
    TrajectoryClock,
    TrajectoryPlayer,
    landing_slope,
    ramp_lag,
    ramp_slope,
)
from shared.cell import load_cell
from shared.errors import InvalidInput
from shared.safety.checks import SetpointGuard

DT = 0.003
ARM = load_cell("aramis").arm("arm1")
V_MAX = np.asarray(ARM.max_joint_velocity)
A_MAX = np.asarray(ARM.max_joint_acceleration)
LIMITS = np.asarray(ARM.robot.joint_limits)


def quintic(q0: np.ndarray, q1: np.ndarray, duration: float, *, rest: float = 0.0) -> np.ndarray:
    """Rest-to-rest samples from ``q0`` to ``q1`` every DT (``rest`` s standing at each end)."""
    n = round(duration / DT)
    s = np.linspace(0.0, 1.0, n + 1)
    h = 10 * s**3 - 15 * s**4 + 6 * s**5
    Q = q0 + h[:, None] * (q1 - q0)
    pad = round(rest / DT)
    return np.vstack([np.repeat(Q[:1], pad, axis=0), Q, np.repeat(Q[-1:], pad, axis=0)])


def fast_quintic(seed: int, duration: float = 1.2, part: float = 0.7) -> np.ndarray:
    """A quintic of random direction at ``part`` of the limits (speed or acceleration, whichever binds)."""
    rng = np.random.default_rng(seed)
    d = rng.uniform(-1.0, 1.0, 6)
    # quintic peaks: v = 1.875 A / T, a = 5.7735 A / T²
    scale = part * min(
        np.min(V_MAX * duration / (1.875 * np.abs(d))), np.min(A_MAX * duration**2 / (5.7735 * np.abs(d)))
    )
    q0 = np.zeros(6)
    return quintic(q0, q0 + scale * d, duration)


class Ticks:
    """The ticks of one arm: each setpoint through the guard, as the tick writes it."""

    def __init__(self, player: TrajectoryPlayer) -> None:
        self.player = player
        self.guard = SetpointGuard(LIMITS, V_MAX, A_MAX, DT)
        self.q = player.trajectory.q[0].copy()
        self.v = np.zeros(6)
        self.written: list[np.ndarray] = []
        self.taus: list[float] = []

    def tick(self) -> None:
        q, _ = self.player.next()
        rejection = self.guard.check(q, self.q, self.v)
        assert rejection is None, f"tick {self.player.n} (tau {self.player.tau:.4f}): {rejection.reason}"
        self.v = (q - self.q) / DT
        self.q = q
        self.written.append(q)
        self.taus.append(self.player.tau)

    def hold(self) -> None:
        """The hold after the source ends: the same setpoint again."""
        assert self.guard.check(self.q.copy(), self.q, self.v) is None


def test_sample_k_is_played_exactly_at_tick_k() -> None:
    Q = fast_quintic(1)
    player = TrajectoryPlayer(SampledTrajectory(Q, DT), TrajectoryClock())
    ticks = Ticks(player)
    while not player.finished:
        ticks.tick()
    ticks.hold()
    assert player.n == Q.shape[0] - 1
    np.testing.assert_array_equal(np.array(ticks.written), Q[1:])
    assert player.t == pytest.approx((Q.shape[0] - 1) * DT)


def test_the_samples_and_the_time_scaled_path() -> None:
    Q = fast_quintic(2)
    I = np.linspace(0.0, 1.0, Q.shape[0])[:, None] * np.ones(4)
    traj = SampledTrajectory(Q, DT, I)
    assert traj.duration == pytest.approx((Q.shape[0] - 1) * DT)
    q, inst = traj.at(10.25)
    np.testing.assert_allclose(q, Q[10] + 0.25 * (Q[11] - Q[10]), rtol=0, atol=1e-15)
    assert inst is not None
    np.testing.assert_allclose(inst, I[10] + 0.25 * (I[11] - I[10]), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(traj.at(1e9)[0], Q[-1])
    np.testing.assert_array_equal(traj.at(-3.0)[0], Q[0])
    np.testing.assert_array_equal(traj.sample(7 * DT)[0], traj.at(7.0)[0])
    with pytest.raises(InvalidInput):
        SampledTrajectory(Q[:1], DT)
    with pytest.raises(InvalidInput):
        SampledTrajectory(Q, DT, I[:-1])


def test_the_lag_of_a_ramp_is_continuous_and_falls_with_its_slope() -> None:
    for rate in (0.0, 0.3, 0.97):
        rhos = np.geomspace(1e-3, 1.0, 3000)
        lags = np.array([ramp_lag(rate, r) for r in rhos])
        assert np.all(np.diff(lags) <= 1e-12)
        # no jump where the ramp's tick count changes (the slope (1 - rate) / m)
        for m in (1, 2, 5, 40):
            at = (1.0 - rate) / m
            assert abs(ramp_lag(rate, at * (1 - 1e-12)) - ramp_lag(rate, at * (1 + 1e-12))) < 1e-6
    # from rest by 1/m per tick: m - 1 ticks below full speed, (m - 1) / 2 samples behind
    assert ramp_lag(0.0, 1.0 / 9.0) == pytest.approx(4.0)


@pytest.mark.parametrize("tau", [0.0, 0.3, 12.75, 100.5])
def test_a_landing_slope_ends_the_ramp_on_a_sample(tau: float) -> None:
    rho_max = 0.02
    rho = landing_slope(tau, 0.0, rho_max)
    assert rho_max / 2.5 < rho <= rho_max
    end = tau - ramp_lag(0.0, rho)
    assert abs(end - round(end)) < 1e-9


def test_the_ramp_slope_comes_from_the_path_and_the_limits() -> None:
    Q = fast_quintic(3)
    traj = SampledTrajectory(Q, DT)
    mid = Q.shape[0] / 2  # the quintic's peak speed
    rho = ramp_slope(traj, A_MAX, mid, 1.0, 0.0)
    v, a = traj.window(mid - 50, mid + 50)
    # the acceleration a braking of that slope adds stays within RAMP_PART of every limit
    assert np.all(a + rho * v / DT <= 0.8 * A_MAX + 1e-9)
    assert rho < 0.1
    # standing still at the start: nothing limits the slope
    still = SampledTrajectory(np.zeros((100, 6)), DT)
    assert ramp_slope(still, A_MAX, 0.0, 1.0, 0.0) == 1.0


def play_with_pause(Q: np.ndarray, pause_at: int, stand: int, *, arms: int = 2) -> list[Ticks]:
    """Play ``arms`` copies of ``Q`` on one clock, pause at tick ``pause_at`` (braking as the run does), stand
    ``stand`` ticks at rest, resume, play to the end; the ticks of each arm."""
    clock = TrajectoryClock()
    players = [TrajectoryPlayer(SampledTrajectory(Q + 0.01 * i, DT), clock) for i in range(arms)]
    ticks = [Ticks(p) for p in players]
    lead = players[0]
    for _ in range(pause_at):
        for t in ticks:
            t.tick()
    clock.change(0.0, min(ramp_slope(p.trajectory, A_MAX, lead.tau, lead.rate, 0.0) for p in players))
    while not lead.at_rest and not lead.finished:
        for t in ticks:
            t.tick()
    for _ in range(stand):
        for t in ticks:
            t.tick()
    rho = landing_slope(
        lead.tau, lead.rate, min(ramp_slope(p.trajectory, A_MAX, lead.tau, lead.rate, 1.0) for p in players)
    )
    clock.change(1.0, rho, land=True)
    while not lead.finished:
        for t in ticks:
            t.tick()
    for t in ticks:
        t.hold()
    return ticks


@pytest.mark.parametrize("seed", range(6))
def test_pause_brakes_along_the_path_and_resume_plays_the_rest_exactly(seed: int) -> None:
    Q = fast_quintic(seed, part=0.7)
    rng = np.random.default_rng(100 + seed)
    pause_at = int(rng.integers(20, Q.shape[0] - 20))
    ticks = play_with_pause(Q, pause_at, stand=10)
    for i, t in enumerate(ticks):
        W = np.array(t.written)
        taus = np.array(t.taus)
        traj = t.player.trajectory
        # on the path: every setpoint is the trajectory at its clock (on the segment between two samples)
        for q, tau in zip(W, taus, strict=True):
            np.testing.assert_allclose(q, traj.at(float(tau))[0], rtol=0, atol=1e-12)
        # it stood still for the pause
        steps = np.max(np.abs(np.diff(W, axis=0)), axis=1)
        assert np.sum(steps == 0.0) >= 10
        # after the ramp up, the samples themselves, each once, to the last
        whole = np.flatnonzero(np.diff(taus) == 1.0)
        tail = whole[-1]
        k0 = int(taus[tail - 20])
        np.testing.assert_array_equal(W[tail - 20 :], traj.q[k0:] + 0.0)
        np.testing.assert_array_equal(W[-1], Q[-1] + 0.01 * i)
        assert taus[0] == 1.0 and math.isclose(taus[-1], Q.shape[0] - 1)
    # the two arms stayed on one clock
    np.testing.assert_array_equal(np.array(ticks[0].taus), np.array(ticks[1].taus))


def test_a_pause_during_the_ramp_up_and_a_second_resume() -> None:
    Q = fast_quintic(7, part=0.6)
    clock = TrajectoryClock()
    player = TrajectoryPlayer(SampledTrajectory(Q, DT), clock)
    t = Ticks(player)
    for _ in range(150):
        t.tick()
    clock.change(0.0, ramp_slope(player.trajectory, A_MAX, player.tau, player.rate, 0.0))
    while not player.at_rest:
        t.tick()
    rho = landing_slope(player.tau, 0.0, ramp_slope(player.trajectory, A_MAX, player.tau, 0.0, 1.0))
    clock.change(1.0, rho, land=True)
    for _ in range(5):
        t.tick()
    assert 0.0 < player.rate < 1.0
    clock.change(0.0, ramp_slope(player.trajectory, A_MAX, player.tau, player.rate, 0.0))
    while not player.at_rest:
        t.tick()
    rho = landing_slope(player.tau, 0.0, ramp_slope(player.trajectory, A_MAX, player.tau, 0.0, 1.0))
    clock.change(1.0, rho, land=True)
    while not player.finished:
        t.tick()
    t.hold()
    assert player.tau == Q.shape[0] - 1
    k = int(t.taus[-30])
    assert t.taus[-30] == float(k)
    np.testing.assert_array_equal(np.array(t.written[-30:]), Q[k:])


@pytest.mark.parametrize("part", [0.9, 1.0])
def test_pause_and_resume_anywhere_pass_the_guard_up_to_the_limits(part: float) -> None:
    """Trajectories at up to their speed or acceleration limits, paused at every 23rd tick: every braking and
    every ramp up (and the samples after it) pass the guard (``Ticks.tick`` asserts each step)."""
    for seed in range(8):
        Q = fast_quintic(seed, part=part)
        for pause_at in range(5, Q.shape[0] - 5, 23):
            ticks = play_with_pause(Q, pause_at, stand=3, arms=1)
            np.testing.assert_array_equal(ticks[0].written[-1], Q[-1])
