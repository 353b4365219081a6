"""The setpoint sources of one arm (services/robot_gateway/sources.py) and its tick timing (timing.py), as units."""

from __future__ import annotations

import numpy as np
import pytest

from services.robot_gateway.core.motion import JointMove
from services.robot_gateway.sources import Motion, Source
from services.robot_gateway.timing import LATENESS_WINDOW, TickTiming

PERIOD = 0.003
V_MAX = np.full(2, 1.0)
A_MAX = np.full(2, 10.0)


def _motion(timeout: float = 0.05) -> Motion:
    return Motion(2, V_MAX, A_MAX, PERIOD, timeout)


def test_a_stream_is_tracked_within_the_limits_and_a_stale_one_stops_under_control() -> None:
    m = _motion()
    q, v = np.zeros(2), np.zeros(2)
    m.start_stream(np.array([0.2, -0.1]), stamp=0.0)
    assert m.source is Source.STREAM and not m.idle.is_set()
    now = 0.0
    for _ in range(10):
        now += PERIOD
        q_next, done = m.next(now, q, v)
        v_next = (q_next - q) / PERIOD
        assert not done
        assert np.all(np.abs(v_next) <= V_MAX + 1e-12)
        assert np.all(np.abs(v_next - v) <= A_MAX * PERIOD + 1e-12)
        q, v = q_next, v_next
    assert np.all(np.abs(v) > 0)  # moving towards the target
    # No new target for longer than the timeout: a stop from the moving setpoint, not a hold at once.
    q_next, done = m.next(now + 0.06, q, v)
    assert m.source is Source.STOP
    assert np.all(np.abs((q_next - q) / PERIOD - v) <= A_MAX * PERIOD + 1e-12)


def test_a_hold_that_would_brake_beyond_the_limit_becomes_a_stop_and_at_rest_stays_a_hold() -> None:
    m = _motion()
    q = np.array([0.1, 0.2])
    same, done = m.next(0.0, q, np.zeros(2))
    assert m.source is Source.HOLD and not done and np.array_equal(same, q)
    m.next(0.0, q, np.array([0.5, 0.0]))  # 0.5 rad/s to zero in one 3 ms cycle would be 167 rad/s²
    assert m.source is Source.STOP


def test_a_finished_move_reports_the_homing_and_the_instrument_end_a_stop_drops_them() -> None:
    m = _motion()
    move = JointMove(np.zeros(2), np.array([0.01, 0.0]), V_MAX, A_MAX)
    inst = JointMove(np.zeros(4), np.full(4, 0.001), np.full(4, 1.0), np.full(4, 50.0), min_duration=move.duration)
    m.start_move(move, move.q1, homing=True, instrument_move=inst)
    q, v, done = np.zeros(2), np.zeros(2), False
    ticks = 0
    while not done:
        q_next, done = m.next(0.0, q, v)
        sample = m.instrument_setpoint()
        assert sample is not None and sample.shape == (4,)
        q, v = q_next, (q_next - q) / PERIOD
        ticks += 1
    assert ticks == int(np.ceil(move.duration / PERIOD - 1e-9))
    np.testing.assert_allclose(q, move.q1)
    ended = m.finish()
    assert ended.source is Source.MOVE and ended.homing and ended.instrument is not None
    np.testing.assert_allclose(ended.instrument, inst.q1)
    assert m.source is Source.HOLD and m.idle.is_set() and m.instrument_setpoint() is None
    # A move stopped on the way: what it was is reported, its homing and instrument part are gone.
    m.start_move(move, move.q1, homing=True, instrument_move=inst)
    q_next, _ = m.next(0.0, np.zeros(2), np.zeros(2))
    stopped = m.stop(q_next, q_next / PERIOD)
    assert stopped.source is Source.MOVE and stopped.homing and stopped.had_instrument
    assert m.source is Source.STOP and not m.homing and m.instrument_setpoint() is None


def test_a_pause_suspends_a_move_with_its_target_and_nothing_else() -> None:
    m = _motion()
    assert m.suspend() is None
    move = JointMove(np.zeros(2), np.array([0.3, 0.0]), V_MAX, A_MAX)
    m.start_move(move, move.q1, homing=False, instrument_move=None)
    suspended = m.suspend()
    assert suspended is not None and suspended.instrument is None and not suspended.homing
    np.testing.assert_array_equal(suspended.target, move.q1)


def test_the_timing_window_starts_at_reset_and_counts_late_ticks() -> None:
    t = TickTiming(PERIOD)
    for late in (0.0001, 0.0002, 0.004):
        t.tick(late)
    assert t.late_ticks == 1 and t.ticks == 3
    t.reset()
    assert t.window()[0].size == 0
    assert t.tick(0.0005) is False and t.tick(0.01) is True
    t.setpoint(0.0007)
    late, lat = t.window()
    np.testing.assert_array_equal(late, [0.0005, 0.01])
    np.testing.assert_array_equal(lat, [0.0007])
    s = t.summary()
    assert s["ticks"] == 2 and s["late_ticks"] == 2 and s["setpoints"] == 1
    assert s["lateness_max"] == pytest.approx(0.01)


def test_the_rings_keep_the_newest_ticks_in_order_once_they_wrap() -> None:
    t = TickTiming(PERIOD)
    n = LATENESS_WINDOW + 5
    for i in range(n):
        t.tick(i * 1e-9)
    late = t.lateness()
    assert late.size == LATENESS_WINDOW
    assert late[0] == pytest.approx(5e-9) and late[-1] == pytest.approx((n - 1) * 1e-9)
    assert np.all(np.diff(late) > 0)
