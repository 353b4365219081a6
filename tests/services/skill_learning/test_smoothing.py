"""Smoothing that keeps the event points, and resampling (thesis 5.7.1)."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest

from services.skill_learning.core.builtin_tasks import knot_tying_task
from services.skill_learning.core.decomposition import decompose, force_thresholds_from_task
from services.skill_learning.core.demonstration import SAMPLE_PERIOD, Demonstration, knot_tying_demonstration
from services.skill_learning.core.events import Event, TrackData, detect_events, sync_rules_from_task
from services.skill_learning.core.smoothing import (
    SmoothingSettings,
    arc_length,
    event_knots,
    resample_by_arc_length,
    resample_by_time,
    resample_primitive,
    smooth_events,
    smooth_track,
)
from services.skill_learning.core.tasks import EventType
from shared.errors import InvalidInput

DT = 0.003


def band_power(d: np.ndarray, lo: float = 8.0, hi: float = 12.0) -> float:
    """Power of (N, 3) samples DT apart in the band [lo, hi] Hz."""
    f = np.fft.rfftfreq(d.shape[0], DT)
    p = np.abs(np.fft.rfft(d, axis=0)) ** 2
    return float(p[(f >= lo) & (f <= hi)].sum())


# --- on known signals ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("f", "lo", "hi"), [(1.0, 0.98, 1.01), (10.0, 0.015, 0.035)])
def test_the_spline_is_a_low_pass_with_half_gain_at_the_cutoff(f: float, lo: float, hi: float) -> None:
    # H(f) = 1 / (1 + (f / 4 Hz)^4): 0.996 at 1 Hz, 0.025 at 10 Hz
    t = np.arange(0.0, 6.0, DT)
    x = np.column_stack([np.sin(2 * math.pi * f * t), np.zeros_like(t), np.zeros_like(t)])
    y = smooth_track(t, x, [])
    middle = (t > 1.0) & (t < 5.0)  # away from the ends, which are pinned
    gain = np.max(np.abs(y[middle, 0])) / 1.0
    assert lo <= gain <= hi


def test_event_points_are_kept_and_the_correction_stays_near_them() -> None:
    # a corner: along x, then along y; a plain smoothing spline cuts it, the pinned one goes through it
    t = np.arange(0.0, 4.0, DT)
    corner = int(np.searchsorted(t, 2.0))
    x = np.where(t < 2.0, 0.02 * t, 0.04)  # 20 mm/s
    y = np.where(t < 2.0, 0.0, 0.02 * (t - 2.0))
    xyz = np.column_stack([x, y, np.zeros_like(t)])
    plain = smooth_track(t, xyz, [])
    pinned = smooth_track(t, xyz, [corner])
    assert np.linalg.norm(plain[corner] - xyz[corner]) > 0.2e-3
    np.testing.assert_array_equal(pinned[corner], xyz[corner])
    np.testing.assert_array_equal(pinned[[0, -1]], xyz[[0, -1]])
    far = np.abs(t - t[corner]) > SmoothingSettings().pin_width + DT
    np.testing.assert_allclose(pinned[far], plain[far], atol=1e-15)
    assert not np.allclose(pinned[~far], plain[~far], atol=1e-6)


def test_two_close_knots_blend_without_overshoot() -> None:
    t = np.arange(0.0, 2.0, DT)
    xyz = np.zeros((t.size, 3))
    xyz[333, 0] = 1e-3  # two outliers 30 ms apart, both event points
    xyz[343, 0] = 2e-3
    out = smooth_track(t, xyz, [333, 343])
    assert out[333, 0] == 1e-3 and out[343, 0] == 2e-3
    between = out[333:344, 0]
    assert np.all(np.diff(between) >= -1e-12)  # monotone from one to the other
    assert np.max(out[:, 0]) <= 2e-3 + 1e-12


def test_bad_input_names_the_field() -> None:
    t = np.arange(0.0, 1.0, DT)
    with pytest.raises(InvalidInput) as err:
        smooth_track(t, np.zeros((t.size, 3)), [t.size])
    assert err.value.field == "knots"
    with pytest.raises(InvalidInput) as err:
        smooth_track(t, np.zeros((t.size - 1, 3)), [])
    assert err.value.field == "xyz"
    with pytest.raises(InvalidInput) as err:
        smooth_track(t[::-1], np.zeros((t.size, 3)), [])
    assert err.value.field == "t"
    with pytest.raises(InvalidInput) as err:
        SmoothingSettings(cutoff_hz=0.0)
    assert err.value.field == "cutoff_hz"
    with pytest.raises(InvalidInput) as err:
        resample_by_time(t, np.zeros((t.size, 3)), 1)
    assert err.value.field == "count"
    with pytest.raises(InvalidInput) as err:
        resample_primitive(t, np.zeros((t.size, 3)), 10, 10, 5)
    assert err.value.field == "start"


# --- resampling ----------------------------------------------------------------------------------------------------


def test_resampling_by_arc_length_spaces_points_equally_along_the_path() -> None:
    # a quarter circle of 10 mm traversed with a speed that varies threefold, with a rest in the middle
    t = np.arange(0.0, 3.0, DT)
    speed = 1.0 + 0.5 * np.sin(2 * math.pi * t / 3.0)
    speed[(t > 1.4) & (t < 1.7)] = 0.0
    u = np.concatenate([[0.0], np.cumsum(speed[:-1])])
    u /= u[-1]
    phi = 0.5 * math.pi * u
    pts = np.column_stack([0.01 * np.cos(phi), 0.01 * np.sin(phi), np.zeros_like(t)])
    r = resample_by_arc_length(t, pts, 51)
    chords = np.linalg.norm(np.diff(r.points, axis=0), axis=1)
    expected = 0.01 * (0.5 * math.pi) / 50  # the arc between neighbours; chord and arc differ by 1e-4 relative
    np.testing.assert_allclose(chords, expected, rtol=2e-3)
    np.testing.assert_array_equal(r.points[[0, -1]], pts[[0, -1]])
    assert r.s[-1] == pytest.approx(arc_length(pts)[-1])
    assert np.all(np.diff(r.t) > 0) and r.t[0] == t[0] and r.t[-1] == pytest.approx(t[-1])
    np.testing.assert_allclose(np.linalg.norm(r.points[:, :2], axis=1), 0.01, rtol=1e-6)


def test_resampling_by_time_keeps_the_clock() -> None:
    t = np.arange(0.0, 1.0, DT)
    pts = np.column_stack([t**2, np.zeros_like(t), np.zeros_like(t)])
    r = resample_by_time(t, pts, 11)
    np.testing.assert_allclose(np.diff(r.t), (t[-1] - t[0]) / 10)
    np.testing.assert_allclose(r.points[:, 0], r.t**2, atol=DT**2)


def test_a_path_that_does_not_move_resamples_to_its_point() -> None:
    t = np.arange(0.0, 1.0, DT)
    pts = np.tile([0.1, 0.9, 0.0], (t.size, 1))
    r = resample_by_arc_length(t, pts, 5)
    np.testing.assert_array_equal(r.points, np.tile([0.1, 0.9, 0.0], (5, 1)))


# --- on generated demonstrations -----------------------------------------------------------------------------------


@cache
def demo_and_events(seed: int) -> tuple[Demonstration, list[TrackData], list[Event]]:
    task = knot_tying_task()
    thr = force_thresholds_from_task(task)
    demo = knot_tying_demonstration(seed)
    tracks = demo.track_data(thr)
    return demo, tracks, detect_events(tracks, sync=sync_rules_from_task(task))


@pytest.mark.parametrize("seed", [0, 1])
def test_a_demonstration_keeps_its_events_loses_its_tremor_and_stays_on_the_clean_path(seed: int) -> None:
    demo, _tracks, events = demo_and_events(seed)
    for k in ("right", "left"):
        s = demo.tracks[k]
        assert np.allclose(np.diff(s.t), SAMPLE_PERIOD)
        knots = event_knots(events, k, s.t.size)
        mine = [e for e in events if e.track == k]
        assert {e.index for e in mine} <= set(knots.tolist())
        clusters = [e for e in mine if e.kind is EventType.MOVEMENT_CLUSTER]
        assert {e.detail["index_end"] for e in clusters} <= set(knots.tolist())
        out = smooth_events(s.t, s.xyz, events, k)
        np.testing.assert_array_equal(out[knots], s.xyz[knots])
        before, after = s.xyz - s.clean_xyz, out - s.clean_xyz
        # tremor (8-12 Hz) down by more than 20 dB in power
        assert band_power(after) < 0.01 * band_power(before)
        # closer to the clean path than the raw samples, and never far from it
        rms_before = math.sqrt(np.mean(np.sum(before**2, axis=1)))
        rms_after = math.sqrt(np.mean(np.sum(after**2, axis=1)))
        assert rms_after < 0.5 * rms_before
        assert np.max(np.linalg.norm(after, axis=1)) < 0.6e-3


def test_the_winding_resamples_as_a_2d_primitive_and_its_follower_by_time() -> None:
    demo, tracks, events = demo_and_events(0)
    d = decompose(knot_tying_task(), tracks, events)
    right, left = demo.tracks["right"], demo.tracks["left"]
    wind = d["right.2"]
    smooth_r = smooth_events(right.t, right.xyz, events, "right")
    r = resample_primitive(right.t, smooth_r, wind.start, wind.end, 200)
    np.testing.assert_array_equal(r.points[[0, -1]], right.xyz[[wind.start, wind.end]])  # event points
    chords = np.linalg.norm(np.diff(r.points, axis=0), axis=1)
    assert np.max(chords) / np.min(chords) < 1.01
    follow = d["left.2"]
    smooth_l = smooth_events(left.t, left.xyz, events, "left")
    q = resample_primitive(left.t, smooth_l, follow.start, follow.end, 100, by="time")
    np.testing.assert_allclose(np.diff(q.t), (follow.t_end - follow.t_start) / 99)
