"""The key-frame interpolation of thesis 3.4.4 against the ``splines`` package and against its own definitions."""

from __future__ import annotations

import numpy as np
import pytest
import splines

from services.planner.core.interpolation import sigmoid_fraction, stop_and_go, tcb_hermite, tcb_tangents
from shared.errors import InvalidInput


def _random_keyframes(rng: np.random.Generator, k: int, d: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    times = np.cumsum(rng.uniform(0.2, 2.0, k)) - 0.2
    points = rng.normal(size=(k, d))
    tcb = rng.uniform(-1.0, 1.0, (k, 3))
    return times, points, tcb


@pytest.mark.parametrize("seed", range(40))
def test_tcb_positions_equal_splines_kochanek_bartels(seed: int) -> None:
    rng = np.random.default_rng(seed)
    k = int(rng.integers(3, 10))
    times, points, tcb = _random_keyframes(rng, k)
    ours = tcb_hermite(times, points, tcb)
    # the package's KB spline on the key-frame times, clamped at rest at both ends
    ref = splines.KochanekBartels(list(points), grid=list(times), tcb=tcb[1:-1], endconditions=([0.0] * 3, [0.0] * 3))
    t = np.linspace(times[0], times[-1], 2001)
    pos, vel, _ = ours.evaluate(t)
    assert np.max(np.abs(pos - np.asarray(ref.evaluate(t)))) <= 1e-12
    assert np.max(np.abs(vel - np.asarray(ref.evaluate(t, 1)))) <= 1e-9 * max(1.0, float(np.max(np.abs(vel))))


def test_tcb_zero_is_catmull_rom() -> None:
    rng = np.random.default_rng(7)
    times, points, _ = _random_keyframes(rng, 6)
    ours = tcb_hermite(times, points, np.zeros((6, 3)))
    ref = splines.CatmullRom(list(points), grid=list(times), endconditions=([0.0] * 3, [0.0] * 3))
    t = np.linspace(times[0], times[-1], 999)
    assert np.max(np.abs(ours.evaluate(t)[0] - np.asarray(ref.evaluate(t)))) <= 1e-12


def test_two_keyframes_are_the_cubic_from_rest_to_rest() -> None:
    ours = tcb_hermite([1.0, 3.0], [[0.0], [2.0]])
    t = np.linspace(1.0, 3.0, 101)
    s = (t - 1.0) / 2.0
    assert np.max(np.abs(ours.evaluate(t)[0][:, 0] - 2.0 * (3 * s**2 - 2 * s**3))) <= 1e-14


@pytest.mark.parametrize("seed", range(10))
def test_keyframes_are_met_exactly_and_the_ends_are_at_rest(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    times, points, tcb = _random_keyframes(rng, 7)
    curve = tcb_hermite(times, points, tcb)
    pos, vel, _ = curve.evaluate(times)
    assert np.array_equal(pos, points)  # bit for bit, at their times
    assert np.array_equal(vel[[0, -1]], np.zeros((2, 3)))


def test_velocity_and_acceleration_are_the_derivatives_of_the_position() -> None:
    rng = np.random.default_rng(3)
    times, points, tcb = _random_keyframes(rng, 5)
    tcb[:, 1] = 0.0  # continuous tangents
    curve = tcb_hermite(times, points, tcb)
    t = np.linspace(times[0] + 1e-3, times[-1] - 1e-3, 400)
    h = 1e-6
    _p1, v, a = curve.evaluate(t)
    p2, v2, _ = curve.evaluate(t + h)
    p0, v0, _ = curve.evaluate(t - h)
    assert np.max(np.abs((p2 - p0) / (2 * h) - v)) <= 1e-6
    assert np.max(np.abs((v2 - v0) / (2 * h) - a)) <= 1e-4


def test_continuity_is_the_only_parameter_that_breaks_the_velocity() -> None:
    times = np.array([0.0, 1.0, 2.5, 3.0])
    points = np.array([[0.0], [1.0], [0.2], [0.4]])
    for tcb_row, jumps in (([0.5, 0.0, -0.4], False), ([0.0, 0.6, 0.0], True)):
        tcb = np.zeros((4, 3))
        tcb[1] = tcb_row
        incoming, outgoing = tcb_tangents(times, points, tcb)
        assert (not np.allclose(incoming[1], outgoing[1])) == jumps


def test_times_that_do_not_increase_are_refused_naming_the_keyframe() -> None:
    with pytest.raises(InvalidInput) as exc:
        tcb_hermite([0.0, 1.0, 1.0], np.zeros((3, 2)))
    assert exc.value.field == "keyframes.2.time"


def test_sigmoid_fraction_starts_and_stops_at_rest_and_travels_the_whole_segment() -> None:
    T, ta, td, n = 2.0, 0.5, 0.7, 6.0
    t = np.linspace(0.0, T, 200_001)
    frac, rate = sigmoid_fraction(t, T, ta, td, n)
    assert frac[0] == 0.0 and frac[-1] == 1.0
    assert rate[0] == pytest.approx(0.0, abs=1e-15) and rate[-1] == pytest.approx(0.0, abs=1e-15)
    # the rate is the derivative of the fraction; the area under it is the whole segment (thesis: ta vc / 2 each)
    assert np.trapezoid(rate, t) == pytest.approx(1.0, abs=1e-9)
    assert np.max(np.abs(np.gradient(frac, t) - rate)) <= 1e-4
    vc = 1.0 / (T - 0.5 * (ta + td))
    cruise = (t > ta + 1e-3) & (t < T - td - 1e-3)
    assert np.allclose(rate[cruise], vc)
    assert frac[np.searchsorted(t, ta)] == pytest.approx(0.5 * ta * vc, abs=1e-5)
    assert np.all(np.diff(frac) >= 0.0)


def test_sigmoid_parameters_that_do_not_fit_the_segment_are_refused() -> None:
    with pytest.raises(InvalidInput):
        sigmoid_fraction([0.5], 1.0, 0.6, 0.6)


def test_stop_and_go_stops_at_every_keyframe_on_straight_segments() -> None:
    times = np.array([0.0, 1.0, 2.0, 4.0])
    points = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], [0.0, 0.0]])
    d = np.diff(times)
    t = np.linspace(0.0, 4.0, 4001)
    pos, vel, seg = stop_and_go(times, points, t, d / 3, d / 3, np.full(3, 6.0))
    at = np.searchsorted(t, times)
    assert np.array_equal(pos[at], points)
    assert np.max(np.abs(vel[at])) <= 1e-12
    # on segment 1 (from (1, 0) to (1, 2)) only y moves
    on1 = seg[:, 0] == 1
    assert np.all(pos[on1, 0] == 1.0)
