"""The times a replay gives a recorded joint stream's rows (services.planner.executor.tick_times)."""

from __future__ import annotations

import numpy as np

from services.planner.executor import tick_times

PERIOD = 0.003


def test_a_control_rate_stream_replays_one_period_per_row_whatever_its_jitter() -> None:
    rng = np.random.default_rng(3)
    n = 2000
    stamps = 100.0 + PERIOD * np.arange(n) + rng.uniform(0.0, 0.0014, n)  # each tick runs up to 1.4 ms late
    t = tick_times(stamps, PERIOD)
    assert np.allclose(np.diff(t), PERIOD, rtol=0, atol=1e-12)
    assert t[0] == stamps[0]


def test_samples_the_recorder_lost_count_as_their_ticks() -> None:
    ticks = np.r_[np.arange(100), np.arange(104, 200)]  # ticks 100..103 lost
    stamps = PERIOD * ticks + 0.0005 * (ticks % 2)
    t = tick_times(stamps, PERIOD)
    assert np.allclose(t, PERIOD * ticks, rtol=0, atol=1e-12)


def test_a_slower_stream_keeps_its_stamps() -> None:
    stamps = 0.01 * np.arange(50) + 0.001 * np.sin(np.arange(50))
    assert np.array_equal(tick_times(stamps, PERIOD), stamps)
    assert np.array_equal(tick_times(stamps[:1], PERIOD), stamps[:1])
