"""The simulated controller's servo: it must respect the limits it is given, settle on a target without
overshooting it, and follow a feasible command on its path, all joints alike."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from services.device_sim import servo
from services.device_sim.servo import JointServo
from shared.kinematics.transforms import FloatArray

DT = 0.00711


def _servo(tau: float = 0.0) -> JointServo:
    return JointServo(
        np.zeros(3),
        np.tile([-2.0, 2.0], (3, 1)),
        v_max=np.array([1.0, 0.5, 2.0]),
        a_max=np.array([5.0, 5.0, 20.0]),
        tau=tau,
    )


def _run(s: JointServo, steps: int) -> tuple[np.ndarray, np.ndarray]:
    q = [s.q.copy()]
    for _ in range(steps):
        assert s.step(DT).ok
        q.append(s.q.copy())
    Q = np.array(q)
    V = np.diff(Q, axis=0) / DT
    return Q, V


@pytest.mark.parametrize("tau", [0.0, 0.03])
def test_velocity_and_acceleration_stay_within_the_limits(tau: float) -> None:
    s = _servo(tau)
    s.set_command(np.array([1.5, -1.0, 0.3]))
    Q, V = _run(s, 800)
    assert np.all(np.abs(V) <= s.v_max + 1e-9)
    A = np.diff(V, axis=0) / DT
    assert np.all(np.abs(A) <= s.a_max * (1 + 1e-9))
    np.testing.assert_allclose(Q[-1], [1.5, -1.0, 0.3], atol=1e-9)


@pytest.mark.parametrize("tau", [0.0, 0.03])
def test_a_stream_beyond_the_limits_is_followed_within_them(tau: float) -> None:
    # A command that changes every cycle (the velocity feed-forward's case) by jumps and at speeds no
    # joint can follow, then holds: the limits bind, and the joints still come to rest on the last command.
    rng = np.random.default_rng(5)
    s = _servo(tau)
    q = [s.q.copy()]
    command = np.zeros(3)
    for k in range(600):
        if k < 300:
            command = np.clip(command + rng.normal(0.0, 0.05, 3) + 0.02 * np.sign(np.sin(k / 40.0)), -1.5, 1.5)
            s.set_command(command)
        assert s.step(DT).ok
        q.append(s.q.copy())
    V = np.diff(np.array(q), axis=0) / DT
    assert np.all(np.abs(V) <= s.v_max + 1e-9)
    assert np.all(np.abs(np.diff(V, axis=0) / DT) <= s.a_max * (1 + 1e-9))
    assert np.max(np.abs(V[:300]) / s.v_max) > 0.99  # the velocity limit did bind
    np.testing.assert_allclose(q[-1], command, atol=1e-9)


@pytest.mark.parametrize("tau", [0.0, 0.02, 0.1])
def test_steps_of_every_size_settle_on_the_target_without_overshoot(tau: float) -> None:
    # From a step within one cycle's reach (a_max dt² is 0.25 mrad for joint 0) to one the length of the
    # joint range: every joint heads for its target without ever passing it or turning back, and lands.
    # The former braking speed, adt (sqrt(2 |e| / (a dt²) + 1/4) - 1/2), overshot steps of a few a dt² by
    # up to 4.5 %; this one is exact in whole cycles (services/device_sim/servo.py).
    for d in np.geomspace(1e-7, 1.5, 41):
        s = _servo(tau)
        target = d * np.array([1.0, -0.7, 0.4])
        s.set_command(target)
        steps = int((2.0 * d / 0.5 + 2.0 * np.sqrt(d / 5.0) + 40.0 * tau + 0.1) / DT)  # 40 tau: e^-40 of the step
        Q, V = _run(s, steps)
        towards = np.sign(target) * (Q - target)  # <= 0 until the target, 0 on it
        slack = 1e-12 * (1.0 + d)
        assert np.all(towards <= slack), f"step {d:.3g}: past the target by {np.max(towards):.3g}"
        assert np.all(np.sign(target) * np.diff(Q, axis=0) >= -slack), f"step {d:.3g}: turned back"
        assert np.all(np.abs(V) <= s.v_max + 1e-9)
        assert np.all(np.abs(np.diff(V, axis=0) / DT) <= s.a_max * (1 + 1e-9))
        if tau == 0.0:
            np.testing.assert_array_equal(Q[-1], target)  # landed to the bit
        else:  # the filter's own approach ends within a few ulp of the command
            np.testing.assert_allclose(Q[-1], target, rtol=0.0, atol=1e-14 * (1.0 + d))
        np.testing.assert_array_equal(Q[-1], Q[-2])  # at rest


#: Four joints with different limits (those of the ARAMIS arms' J1, J3 at its acceleration, J4, J6), rad/s, rad/s².
SYNC_V_MAX = np.radians([60.0, 60.0, 90.0, 120.0])
SYNC_A_MAX = np.radians([300.0, 150.0, 450.0, 600.0])

Path = Callable[[FloatArray], FloatArray]


def _trapezoid(T: float, t_acc: float) -> tuple[Path, float, float]:
    """Rest-to-rest profile from 0 to 1 in ``T`` s, accelerating for ``t_acc`` s (the gateway's move shape);
    the function and its largest velocity and acceleration."""
    a = 1.0 / (t_acc * (T - t_acc))

    def p(t: FloatArray) -> FloatArray:
        t = np.clip(t, 0.0, T)
        up = 0.5 * a * t**2
        cruise = 0.5 * a * t_acc**2 + a * t_acc * (t - t_acc)
        down = 1.0 - 0.5 * a * (T - t) ** 2
        return np.asarray(np.where(t < t_acc, up, np.where(t < T - t_acc, cruise, down)), dtype=np.float64)

    return p, a * t_acc, a


def _filter_bound(m2: FloatArray, tau: float) -> FloatArray:
    """How far the first-order filter's output may be from the command delayed by ``tau``, per joint.

    The filter, f_k = f_{k-1} + alpha (c_k - f_{k-1}) with alpha = dt / (tau + dt), started at rest on a
    command that stood there before t = 0, is the weighted mean f_k = sum_j alpha (1 - alpha)^j c(t_k - j dt)
    of past commands: delays of mean tau and variance tau (tau + dt). Taylor about t_k - tau, the first-order
    terms cancel on the mean and the rest is at most max|c''| / 2 (delay - tau)^2, so
    |f_k - c(t_k - tau)| <= max|c''| tau (tau + dt) / 2. A servo that follows the filtered command adds
    nothing: its joints stay within this of the delayed command path (1e-12: rounding).
    """
    return 0.5 * m2 * tau * (tau + DT) + 1e-12


def _follow(s: JointServo, c: Path, duration: float) -> tuple[FloatArray, FloatArray]:
    """The cycle times over ``duration`` s and the servo's joints after each cycle commanded ``c(t)``."""
    times = DT * np.arange(1, int(duration / DT), dtype=np.float64)
    Q = np.empty((times.size, s.n))
    for k, t in enumerate(times):
        s.set_command(c(np.asarray(t)))
        assert s.step(DT).ok
        Q[k] = s.q
    return times, Q


@pytest.mark.parametrize("tau", [0.0, 0.02])
def test_a_synchronized_command_within_the_limits_stays_synchronized(tau: float) -> None:
    # Scaled copies of one trapezoid: joint 1 at its acceleration limit, joint 0 at its velocity limit.
    # The former servo (per joint, at most the braking speed sqrt(2 a |e|) towards the command) lagged
    # each joint by its own v² / (2 a): up to 69 mrad here, where the bound is 1.2 mrad (tau 0.02).
    T, t_acc = 1.2, 0.2
    p, p_v, p_a = _trapezoid(T, t_acc)
    scale = np.array([1.0, -0.6, 0.9, 0.3]) * min(SYNC_V_MAX[0] / p_v, SYNC_A_MAX[1] / 0.6 / p_a)
    assert np.all(np.abs(scale) * p_v <= SYNC_V_MAX * (1 + 1e-12))
    assert np.all(np.abs(scale) * p_a <= SYNC_A_MAX * (1 + 1e-12))
    q0 = np.array([0.3, -0.5, 1.0, 0.1])
    s = JointServo(q0, np.tile([-3.0, 3.0], (4, 1)), SYNC_V_MAX, SYNC_A_MAX, tau=tau)
    times, Q = _follow(s, lambda t: q0 + scale * p(t), T + 40.0 * tau + 0.1)
    deviation = np.max(np.abs(Q - (q0 + scale * p(times - tau)[:, None])), axis=0)
    bound = _filter_bound(np.abs(scale) * p_a, tau)
    assert np.all(deviation <= bound), f"{deviation} > {bound}"
    # On one line in joint space: every joint at the same fraction of its way, to rounding.
    fraction = (Q - q0) / scale
    np.testing.assert_allclose(fraction, np.broadcast_to(fraction[:, :1], fraction.shape), rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(Q[-1], q0 + scale, rtol=0.0, atol=1e-12)


@pytest.mark.parametrize("tau", [0.0, 0.02])
def test_a_synchronized_command_sampled_unevenly_keeps_to_its_line_where_the_limits_bind(tau: float) -> None:
    # The gateway streams every 3 ms and the controller takes the newest setpoint each 7.11 ms cycle, so
    # its command is a smooth move sampled up to 3 ms late, a different lateness each cycle: per cycle, the
    # command's velocity jumps by up to 40 % and the filtered command asks for more than a_max. The joints
    # then fall behind or run ahead along the line (one scale for all moving joints), never off it. A
    # move planned at the limit leaves no margin to make up a lead in its deceleration, so the joints reach
    # the end with some speed left, pass the target (here up to 16 mrad with tau 0, 1.3 mrad with 0.02) and
    # come back, each on its own (services/device_sim/servo.py).
    rng = np.random.default_rng(3)
    T, t_acc = 1.2, 0.2
    p, p_v, p_a = _trapezoid(T, t_acc)
    scale = np.array([1.0, -0.6, 0.9, 0.3]) * min(SYNC_V_MAX[0] / p_v, SYNC_A_MAX[1] / 0.6 / p_a)
    q0 = np.array([0.3, -0.5, 1.0, 0.1])
    s = JointServo(q0, np.tile([-3.0, 3.0], (4, 1)), SYNC_V_MAX, SYNC_A_MAX, tau=tau)
    times, Q = _follow(s, lambda t: q0 + scale * p(t - rng.uniform(0.0, 0.003)), T + 40.0 * tau + 1.0)
    moving = times < T
    fraction = (Q[moving] - q0) / scale
    np.testing.assert_allclose(fraction, np.broadcast_to(fraction[:, :1], fraction.shape), rtol=0.0, atol=1e-12)
    # The limits did bind: the joints left the path's timing by more than rounding.
    assert np.max(np.abs(fraction[:, 0] - p(times[moving] - tau))) > 1e-5
    V = np.diff(np.vstack([q0, Q]), axis=0) / DT
    assert np.all(np.abs(V) <= SYNC_V_MAX + 1e-9)
    assert np.all(np.abs(np.diff(V, axis=0) / DT) <= SYNC_A_MAX * (1 + 1e-9))
    np.testing.assert_allclose(Q[-1], q0 + scale, rtol=0.0, atol=1e-9)


@pytest.mark.parametrize("tau", [0.0, 0.02])
def test_a_curved_joint_path_within_the_limits_is_followed_on_it(tau: float) -> None:
    # theta(t) = Theta (1 - cos(pi t / T)) / 2 drives a circle of radius R in joints 0 and 1 and two more
    # joints by sin(2 theta) and theta itself: each joint's largest |c''| from the derivatives' largest values.
    T, Theta, R = 1.6, 2.0, 0.3
    w = np.pi / T
    th_v, th_a = 0.5 * Theta * w, 0.5 * Theta * w**2  # max |theta'|, max |theta''|
    gain = np.array([R, R, 0.1, 0.25])
    m2 = gain * np.array([th_a + th_v**2, th_a + th_v**2, 2.0 * th_a + 4.0 * th_v**2, th_a])
    m1 = gain * np.array([th_v, th_v, 2.0 * th_v, th_v])
    assert np.all(m1 <= SYNC_V_MAX) and np.all(m2 <= SYNC_A_MAX)
    q0 = np.array([0.2, 0.4, -0.3, 0.5])

    def c(t: FloatArray) -> FloatArray:
        th = 0.5 * Theta * (1.0 - np.cos(w * np.clip(t, 0.0, T)))
        return np.asarray(q0 + gain * np.stack([np.sin(th), 1.0 - np.cos(th), np.sin(2.0 * th), th], axis=-1))

    s = JointServo(q0, np.tile([-3.0, 3.0], (4, 1)), SYNC_V_MAX, SYNC_A_MAX, tau=tau)
    times, Q = _follow(s, c, T + 40.0 * tau + 0.1)
    deviation = np.max(np.abs(Q - c(times - tau)), axis=0)
    bound = _filter_bound(m2, tau)
    assert np.all(deviation <= bound), f"{deviation} > {bound}"


def test_a_large_step_takes_at_least_distance_over_vmax() -> None:
    s = _servo()
    s.set_command(np.array([1.0, 1.0, 1.0]))
    Q, _ = _run(s, 600)
    # Joint 2 (v_max 0.5 rad/s) cannot cover 1 rad in under 2 s.
    reached = np.argmax(np.abs(Q[:, 1] - 1.0) < 1e-9)
    assert reached * DT >= 1.0 / 0.5


def test_the_filter_delays_the_response() -> None:
    fast, slow = _servo(0.0), _servo(0.1)
    for s in (fast, slow):
        s.set_command(np.array([0.02, 0.02, 0.02]))
    Qf, _ = _run(fast, 20)
    Qs, _ = _run(slow, 20)
    assert np.all(np.abs(Qs[-1]) < np.abs(Qf[-1]))


def test_leaving_the_joint_limits_stops_and_names_the_joint() -> None:
    s = _servo()
    s.set_command(np.array([0.0, 0.0, 3.0]))
    for _ in range(2000):
        r = s.step(DT)
        if not r.ok:
            break
    assert not r.ok and r.limit_joint == 2
    assert s.q[2] <= 2.0 and np.all(s.v == 0.0)


def test_reset_stands_still_and_forgets_the_command() -> None:
    s = _servo(0.05)
    s.set_command(np.array([1.0, 1.0, 1.0]))
    _run(s, 10)
    s.reset()
    here = s.q.copy()
    _run(s, 10)
    np.testing.assert_array_equal(s.q, here)


@pytest.mark.parametrize("kernel", ["compiled", "python"])
@pytest.mark.parametrize("tau", [0.0, 0.02])
def test_the_compiled_step_gives_the_reference_numbers_to_the_bit(
    tau: float, kernel: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    if kernel == "python":  # what a machine without numba runs
        monkeypatch.setattr(servo, "_step_compiled", servo._step_joints)
    # Two servos from the same seeded state, one stepped by the compiled kernel, one by the NumPy
    # reference: random commands (some far, some within one cycle's reach, some beyond the limits),
    # held (steps) or changed every cycle (streams, some feasible, some not, some with one joint held),
    # must leave both with identical positions, velocities, filter states and limit results.
    rng = np.random.default_rng(11)
    n = 6
    limits = np.tile([-2.0, 2.0], (n, 1))
    v_max, a_max = rng.uniform(0.5, 3.0, n), rng.uniform(2.0, 30.0, n)
    fast = JointServo(rng.uniform(-1, 1, n), limits, v_max, a_max, tau=tau)
    ref = JointServo(fast.q, limits, v_max, a_max, tau=tau)
    results = []
    target = fast.q.copy()
    drift = np.zeros(n)
    for k in range(6000):
        block = k // 50
        scale = (1e-6, 1e-3, 0.5, 2.5)[block % 4]  # within reach, near, far, beyond the limits
        if k % 50 == 0:
            target = np.clip(fast.q + rng.normal(0.0, scale, n), -2.4, 2.4)
            drift = rng.normal(0.0, 0.2 * scale, n) * (rng.uniform(size=n) < 0.8)
        elif block % 8 >= 4:  # a stream: the command moves every cycle, jitter on top
            target = np.clip(target + drift * DT + rng.normal(0.0, 1e-3 * scale, n) * (drift != 0), -2.4, 2.4)
        if k % 50 == 0 or block % 8 >= 4:
            fast.set_command(target)
            ref.set_command(target)
        a, b = fast.step(DT), ref.step_reference(DT)
        assert a == b
        results.append(a.ok)
        for name in ("q", "v", "filtered"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=f"{name} at step {k}")
        if not a.ok:  # the controller resets after a limit alarm; do the same to both
            fast.reset()
            ref.reset()
    assert any(results) and not all(results)  # both paths were taken
