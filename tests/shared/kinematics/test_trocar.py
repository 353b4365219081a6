"""Tests for the trocar kinematics (shared/kinematics/trocar.py, thesis 3.3.4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from shared.errors import ConfigError, InvalidInput, InvalidPose, JointLimitViolation, Unreachable
from shared.kinematics.transforms import fixed_yzx_from_matrix
from shared.kinematics.trocar import (
    InstrumentGeometry,
    TrocarSolution,
    TrocarStatus,
    finger_angles_from_yaw_jaw,
    instrument_pose_from_joints,
    tip_point_from_pose,
    trocar_from_virtual,
    trocar_from_virtual_batch,
    virtual_from_stylus,
    wrist_angle_from_triangle,
    wrist_point_from_flange,
    yaw_jaw_from_finger_angles,
)

Array = NDArray[np.float64]

N = 10_000
L_SHAFT = 0.43
W_WRIST = 0.0091
GEOM = InstrumentGeometry(shaft_length=L_SHAFT, wrist_length=W_WRIST, min_insertion=0.02)


# --------------------------------------------------------------------------- independent helpers
# Elementary matrices written out here rather than taken from transforms.py, so the
# forward chain below is an independent statement of the instrument model.


def _rz(a: Array) -> Array:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*np.shape(a), 4, 4))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    R[..., 2, 2] = R[..., 3, 3] = 1.0
    return R


def _ry(a: Array) -> Array:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*np.shape(a), 4, 4))
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    R[..., 1, 1] = R[..., 3, 3] = 1.0
    return R


def _rx(a: Array) -> Array:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*np.shape(a), 4, 4))
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = c, -s, s, c
    R[..., 0, 0] = R[..., 3, 3] = 1.0
    return R


def _trans(x: float, y: float, z: float) -> Array:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _chain(T_0_F: Array, roll: Array, wrist: Array, yaw: Array, l: float, w: float) -> Array:
    """T_0_F Rz(roll) Tz(l) Ry(-pi/2) Rz(wrist) Tx(w) Ry(yaw), written literally."""
    return T_0_F @ _rz(roll) @ _trans(0, 0, l) @ _ry(np.asarray(-np.pi / 2)) @ _rz(wrist) @ _trans(w, 0, 0) @ _ry(yaw)


def _wrap(a: Array) -> Array:
    return np.asarray((a + np.pi) % (2 * np.pi) - np.pi)


def _signed_angle(a: Array, b: Array, axis: Array) -> Array:
    return np.asarray(np.arctan2(np.einsum("...i,...i", np.cross(a, b), axis), np.einsum("...i,...i", a, b)))


def _line_distance(point: Array, a: Array, b: Array) -> Array:
    u = (b - a) / np.linalg.norm(b - a, axis=-1, keepdims=True)
    r = point - a
    return np.asarray(np.linalg.norm(r - np.einsum("...i,...i", r, u)[..., None] * u, axis=-1))


def _targets(
    rng: np.random.Generator, n: int, geometry: InstrumentGeometry, *, flange_roll: bool = False
) -> dict[str, Array]:
    """Random reachable targets: port, shaft direction, depth and joints -> flange -> T_0_V."""
    l = geometry.shaft_length
    port = np.array([0.3, 1.1, 0.2]) + rng.uniform(-0.2, 0.2, (n, 3))
    a_f = rng.uniform(-np.pi, np.pi, n)
    b_f = np.arccos(rng.uniform(-1.0, 1.0, n))
    g_f = rng.uniform(-np.pi, np.pi, n) if flange_roll else np.zeros(n)
    R = (_rz(a_f) @ _ry(b_f) @ _rz(g_f))[..., :3, :3]
    z_f = R[..., :, 2]
    depth = rng.uniform(geometry.min_insertion, l, n)
    T_0_F = np.zeros((n, 4, 4))
    T_0_F[..., :3, :3] = R
    T_0_F[..., :3, 3] = port - (l - depth)[:, None] * z_f  # the port lies on the shaft at depth |P L|
    T_0_F[..., 3, 3] = 1.0
    roll = rng.uniform(-np.pi, np.pi, n)
    wrist = rng.uniform(*geometry.wrist_limits, n)
    yaw = rng.uniform(*geometry.yaw_limits, n)
    T_0_V = _chain(T_0_F, roll, wrist, yaw, l, geometry.wrist_length)
    return {
        "port": port,
        "T_0_F": T_0_F,
        "depth": depth,
        "roll": roll,
        "wrist": wrist,
        "yaw": yaw,
        "g_f": g_f,
        "T_0_V": T_0_V,
    }


def _assert_reproduces(sol: TrocarSolution, t: dict[str, Array], geometry: InstrumentGeometry) -> None:
    """Instrument FK of the solution gives T_0_V back and the shaft passes the port."""
    T_fk = _chain(sol.T_0_F, sol.roll, sol.wrist, sol.yaw, geometry.shaft_length, geometry.wrist_length)
    assert np.max(np.linalg.norm(T_fk[..., :3, 3] - t["T_0_V"][..., :3, 3], axis=-1)) < 1e-9
    # |R1 - R2| entries are the rotation angle to first order
    assert np.max(np.abs(T_fk[..., :3, :3] - t["T_0_V"][..., :3, :3])) < 1e-9
    F = sol.T_0_F[..., :3, 3]
    L = F + geometry.shaft_length * sol.T_0_F[..., :3, 2]
    assert np.max(_line_distance(t["port"], F, L)) < 1e-9
    np.testing.assert_allclose(sol.wrist_point, L, atol=1e-12)
    # the port lies between flange and wrist joint
    along = np.einsum("...i,...i", t["port"] - F, sol.T_0_F[..., :3, 2])
    assert np.all((along > 0) & (along < geometry.shaft_length))


# --------------------------------------------------------------------------- forward kinematics


def test_forward_kinematics_zero_pose() -> None:
    T = instrument_pose_from_joints(np.eye(4), 0.0, 0.0, 0.0, GEOM)
    np.testing.assert_allclose(T[:3, 3], [0, 0, L_SHAFT + W_WRIST], atol=1e-15)
    np.testing.assert_allclose(T[:3, 0], [0, 0, 1], atol=1e-15)  # x_V along the shaft
    np.testing.assert_allclose(T[:3, 1], [0, 1, 0], atol=1e-15)  # y_V = y_F
    np.testing.assert_allclose(T[:3, 2], [-1, 0, 0], atol=1e-15)  # wrist axis = -x_F


def test_forward_kinematics_wrist_bends_about_minus_x_flange() -> None:
    # +90 deg about the wrist axis z_L turns x_L (the shaft, z_F) onto y_L (= y_F at zero roll).
    T = instrument_pose_from_joints(np.eye(4), 0.0, np.pi / 2, 0.0, GEOM)
    np.testing.assert_allclose(T[:3, 3], [0, W_WRIST, L_SHAFT], atol=1e-15)
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-15)


def test_forward_kinematics_matches_literal_chain() -> None:
    rng = np.random.default_rng(1)
    t = _targets(rng, 200, GEOM, flange_roll=True)
    T = instrument_pose_from_joints(t["T_0_F"], t["roll"], t["wrist"], t["yaw"], GEOM)
    np.testing.assert_allclose(T, t["T_0_V"], atol=1e-14)
    np.testing.assert_allclose(
        wrist_point_from_flange(t["T_0_F"], GEOM), (t["T_0_F"] @ _trans(0, 0, L_SHAFT))[..., :3, 3], atol=1e-14
    )
    tip = tip_point_from_pose(t["T_0_V"], GEOM)
    np.testing.assert_allclose(tip, (t["T_0_V"] @ _trans(GEOM.jaw_length, 0, 0))[..., :3, 3], atol=1e-14)


# --------------------------------------------------------------------------- inverse, round trips


def test_round_trip_10k_recovers_generating_joints() -> None:
    rng = np.random.default_rng(20240501)
    t = _targets(rng, N, GEOM)
    sol = trocar_from_virtual_batch(t["T_0_V"], t["port"], GEOM)
    assert sol.status.shape == (N,)
    assert np.all(sol.valid), np.unique(sol.status, return_counts=True)
    _assert_reproduces(sol, t, GEOM)
    np.testing.assert_allclose(sol.roll, t["roll"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(sol.wrist, t["wrist"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(sol.yaw, t["yaw"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(sol.gamma_f, 0.0, atol=0)
    np.testing.assert_allclose(sol.insertion, t["depth"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(sol.T_0_F, t["T_0_F"], atol=1e-9, rtol=0)
    # the wrist bends more than the virtual wrist angle, on the same side (fig. 3.14)
    assert np.all(np.abs(sol.beta_v) <= np.abs(sol.wrist) + 1e-12)
    assert np.all(np.sign(sol.beta_v) == np.sign(sol.wrist))


@pytest.mark.parametrize("share", [0.5, 1.0])
def test_round_trip_10k_with_flange_roll_share(share: float) -> None:
    geom = InstrumentGeometry(shaft_length=L_SHAFT, wrist_length=W_WRIST, min_insertion=0.02, flange_roll_share=share)
    rng = np.random.default_rng(7 + int(10 * share))
    t = _targets(rng, N, geom)
    sol = trocar_from_virtual_batch(t["T_0_V"], t["port"], geom)
    assert np.all(sol.valid)
    _assert_reproduces(sol, t, geom)
    np.testing.assert_allclose(sol.gamma_m, t["roll"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(sol.gamma_f, share * t["roll"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(sol.roll, (1 - share) * t["roll"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(sol.wrist, t["wrist"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(sol.yaw, t["yaw"], atol=1e-9, rtol=0)
    # the flange takes its part of the roll about its own z axis
    expected_F = t["T_0_F"] @ _rz(share * t["roll"])
    np.testing.assert_allclose(sol.T_0_F, expected_F, atol=1e-9, rtol=0)


def test_round_trip_with_rolled_generating_flange() -> None:
    # Flanges with a Z-Y-Z third angle: the recovered total roll absorbs it.
    rng = np.random.default_rng(3)
    t = _targets(rng, 2000, GEOM, flange_roll=True)
    sol = trocar_from_virtual_batch(t["T_0_V"], t["port"], GEOM)
    assert np.all(sol.valid)
    _assert_reproduces(sol, t, GEOM)
    assert np.max(np.abs(_wrap(sol.gamma_m - (t["roll"] + t["g_f"])))) < 1e-9
    assert np.all((sol.gamma_m > -np.pi) & (sol.gamma_m <= np.pi))


def test_roll_hint_picks_nearest_equivalent() -> None:
    rng = np.random.default_rng(4)
    t = _targets(rng, 500, GEOM)
    hint = t["roll"] + rng.choice([-2 * np.pi, 0.0, 2 * np.pi], 500) + rng.uniform(-0.5, 0.5, 500)
    geom = InstrumentGeometry(shaft_length=L_SHAFT, wrist_length=W_WRIST, roll_limits=(-10.0, 10.0))
    sol = trocar_from_virtual_batch(t["T_0_V"], t["port"], geom, roll_hint=hint)
    assert np.all(sol.valid)
    assert np.all(np.abs(sol.gamma_m - hint) <= np.pi)
    assert np.max(np.abs(_wrap(sol.gamma_m - t["roll"]))) < 1e-9
    _assert_reproduces(sol, t, geom)


def test_initial_frame_roll_does_not_change_alpha_beta() -> None:
    rng = np.random.default_rng(5)
    t = _targets(rng, 1000, GEOM)
    sol = trocar_from_virtual_batch(t["T_0_V"], t["port"], GEOM)
    R_0I = sol.T_0_I[..., :3, :3]
    # x_I along P -> V, y_I parallel to the xy0-plane, origin V
    dv = t["T_0_V"][..., :3, 3] - t["port"]
    np.testing.assert_allclose(R_0I[..., :, 0], dv / np.linalg.norm(dv, axis=-1, keepdims=True), atol=1e-14)
    np.testing.assert_allclose(R_0I[..., 2, 1], 0.0, atol=1e-15)
    np.testing.assert_allclose(sol.T_0_I[..., :3, 3], t["T_0_V"][..., :3, 3], atol=0)
    # the Y-Z-X angles of R_0I^T R_0V reproduce the relative rotation
    R_IV = np.swapaxes(R_0I, -1, -2) @ t["T_0_V"][..., :3, :3]
    rebuilt = (_rx(sol.gamma_v) @ _rz(sol.beta_v) @ _ry(sol.alpha_v))[..., :3, :3]
    np.testing.assert_allclose(rebuilt, R_IV, atol=1e-12)
    psi = rng.uniform(-np.pi, np.pi, 1000)
    R_0I_rolled = R_0I @ _rx(psi)[..., :3, :3]
    a2, b2, g2 = fixed_yzx_from_matrix(np.swapaxes(R_0I_rolled, -1, -2) @ t["T_0_V"][..., :3, :3])
    np.testing.assert_allclose(a2, sol.alpha_v, atol=1e-12)
    np.testing.assert_allclose(b2, sol.beta_v, atol=1e-12)
    assert np.max(np.abs(_wrap(g2 - (sol.gamma_v - psi)))) < 1e-12


def test_port_straight_below_and_vertical_shaft() -> None:
    # dxy = 0 for the initial frame, and z_F parallel to z_0 (alpha_F singular).
    port = np.array([0.1, 0.2, 0.3])
    for wrist, z_sign in [(0.0, 1.0), (0.0, -1.0), (0.7, 1.0), (-0.4, -1.0)]:
        R = np.eye(3) if z_sign > 0 else _rx(np.asarray(np.pi))[:3, :3]
        T_0_F = np.eye(4)
        T_0_F[:3, :3] = R
        T_0_F[:3, 3] = port - z_sign * (L_SHAFT - 0.1) * np.array([0, 0, 1.0])
        T_0_V = _chain(T_0_F, np.asarray(0.3), np.asarray(wrist), np.asarray(0.2), L_SHAFT, W_WRIST)
        sol = trocar_from_virtual(T_0_V, port, GEOM)
        t = {"T_0_V": T_0_V, "port": port}
        _assert_reproduces(sol, t, GEOM)
        assert abs(float(sol.wrist) - wrist) < 1e-12
        assert abs(float(sol.insertion) - 0.1) < 1e-12
        np.testing.assert_allclose(sol.T_0_F[:3, 2], [0, 0, z_sign], atol=1e-15)


# --------------------------------------------------------------------------- triangle


def test_triangle_equals_vector_form() -> None:
    rng = np.random.default_rng(6)
    n = 20_000
    w = rng.uniform(0.001, 0.05, n)
    d = w + rng.uniform(1e-6, 0.5, n)
    beta_v = rng.uniform(-np.pi / 2, np.pi / 2, n)
    beta_v[:10] = 0.0
    # the triangle in its plane: V at the origin, x_I = (1, 0), P behind V
    x_w = np.stack([np.cos(beta_v), np.sin(beta_v), np.zeros(n)], -1)
    P = np.stack([-d, np.zeros(n), np.zeros(n)], -1)
    L = -w[:, None] * x_w
    x_s = (L - P) / np.linalg.norm(L - P, axis=-1, keepdims=True)
    vector_form = _signed_angle(x_s, x_w, np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(wrist_angle_from_triangle(beta_v, d, w), vector_form, atol=1e-12, rtol=0)
    # the thesis' atan form where it is defined (beta4 > 0)
    b4 = np.abs(beta_v[10:])
    gamma4 = np.arctan((d - w)[10:] / (d + w)[10:] / np.tan(b4 / 2)) + np.pi / 2 - b4 / 2
    np.testing.assert_allclose(
        wrist_angle_from_triangle(beta_v[10:], d[10:], w[10:]), np.sign(beta_v[10:]) * (np.pi - gamma4), atol=1e-12
    )


def test_triangle_straight_wrist_is_zero() -> None:
    assert float(wrist_angle_from_triangle(0.0, 0.2, 0.01)) == 0.0
    assert float(wrist_angle_from_triangle(-0.0, 0.2, 0.01)) == 0.0
    # a straight wrist through the full pipeline
    T_0_V = np.eye(4)
    sol = trocar_from_virtual(T_0_V, np.array([-0.1, 0.0, 0.0]), GEOM)
    assert float(sol.beta_v) == 0.0 and abs(float(sol.wrist)) < 1e-15
    np.testing.assert_allclose(sol.wrist_point, [-W_WRIST, 0, 0], atol=1e-15)


def test_solution_wrist_equals_vector_form_from_points() -> None:
    rng = np.random.default_rng(8)
    t = _targets(rng, 1000, GEOM)
    sol = trocar_from_virtual_batch(t["T_0_V"], t["port"], GEOM)
    V = t["T_0_V"][..., :3, 3]
    L = sol.wrist_point
    x_s = (L - t["port"]) / np.linalg.norm(L - t["port"], axis=-1, keepdims=True)
    x_w = (V - L) / W_WRIST
    z_w = (t["T_0_V"] @ _ry(-sol.yaw))[..., :3, 2]
    np.testing.assert_allclose(sol.wrist, _signed_angle(x_s, x_w, z_w), atol=1e-9)


# --------------------------------------------------------------------------- batch vs single, bad rows


def test_batch_agrees_with_single() -> None:
    rng = np.random.default_rng(9)
    t = _targets(rng, 40, GEOM, flange_roll=True)
    batch = trocar_from_virtual_batch(t["T_0_V"], t["port"], GEOM, jaw=0.3)
    for i in range(40):
        one = trocar_from_virtual(t["T_0_V"][i], t["port"][i], GEOM, jaw=0.3)
        for name in ("T_0_F", "T_0_I", "alpha_v", "beta_v", "gamma_v", "roll", "wrist", "yaw", "gamma_m"):
            np.testing.assert_allclose(getattr(one, name), getattr(batch, name)[i], atol=1e-15, err_msg=name)
        np.testing.assert_allclose(one.wrist_point, batch.wrist_point[i], atol=1e-15)
        np.testing.assert_allclose(one.fingers, batch.fingers[i], atol=1e-15)
        assert bool(one.valid) and int(one.status) == TrocarStatus.OK


def test_batch_broadcasts_single_port_and_nd_batch() -> None:
    rng = np.random.default_rng(10)
    t = _targets(rng, 12, GEOM)
    port = np.array([0.3, 1.1, 0.2])
    T_0_F = t["T_0_F"].copy()
    T_0_F[..., :3, 3] += port - t["port"]  # move every target onto the one port
    T_0_V = _chain(T_0_F, t["roll"], t["wrist"], t["yaw"], L_SHAFT, W_WRIST)
    sol = trocar_from_virtual_batch(T_0_V.reshape(3, 4, 4, 4), port, GEOM)
    assert sol.T_0_F.shape == (3, 4, 4, 4) and sol.wrist_point.shape == (3, 4, 3) and sol.fingers.shape == (3, 4, 2)
    np.testing.assert_allclose(sol.T_0_F.reshape(12, 4, 4), T_0_F, atol=1e-9)


def test_bad_rows_are_flagged_and_do_not_contaminate() -> None:
    geom = InstrumentGeometry(
        shaft_length=L_SHAFT, wrist_length=W_WRIST, min_insertion=0.02, wrist_limits=(-1.0, 1.0), yaw_limits=(-1.2, 1.2)
    )
    rng = np.random.default_rng(11)
    t = _targets(rng, 200, geom)
    clean = trocar_from_virtual_batch(t["T_0_V"], t["port"], geom)
    assert np.all(clean.valid)

    T = t["T_0_V"].copy()
    port = t["port"].copy()
    expected = np.full(200, TrocarStatus.OK)
    T[3, 1, 2] = np.nan
    expected[3] = TrocarStatus.INVALID
    T[4, :3, :3] *= 1.01  # not a rotation
    expected[4] = TrocarStatus.INVALID
    port[5, 0] = np.inf
    expected[5] = TrocarStatus.INVALID
    T[6, :3, 3] = port[6] + 0.5 * W_WRIST * T[6, :3, 0]  # V inside the wrist length of the port
    expected[6] = TrocarStatus.TOO_CLOSE_TO_PORT
    T[7, :3, 3] = port[7]  # V on the port: d = 0
    expected[7] = TrocarStatus.TOO_CLOSE_TO_PORT

    def pose(depth: float, wrist: float, yaw: float, i: int) -> Array:
        T_0_F = t["T_0_F"][i].copy()
        T_0_F[:3, 3] = port[i] - (L_SHAFT - depth) * T_0_F[:3, 2]
        return _chain(T_0_F, np.asarray(0.1), np.asarray(wrist), np.asarray(yaw), L_SHAFT, W_WRIST)

    T[8] = pose(0.01, 0.2, 0.1, 8)  # shallower than min_insertion
    expected[8] = TrocarStatus.INSERTION
    T[9] = pose(L_SHAFT + 0.05, 0.2, 0.1, 9)  # port behind the flange
    expected[9] = TrocarStatus.INSERTION
    T[10] = pose(0.1, 1.2, 0.1, 10)  # wrist beyond +-1.0
    expected[10] = TrocarStatus.INSTRUMENT_LIMIT
    T[11] = pose(0.1, 0.2, -1.4, 11)  # yaw beyond +-1.2
    expected[11] = TrocarStatus.INSTRUMENT_LIMIT
    jaw = np.full(200, 0.2)
    jaw[12] = 1.5  # jaw beyond 1.4
    expected[12] = TrocarStatus.INSTRUMENT_LIMIT
    jaw[13] = np.nan
    expected[13] = TrocarStatus.INVALID

    sol = trocar_from_virtual_batch(T, port, geom, jaw=jaw)
    np.testing.assert_array_equal(sol.status, expected)
    np.testing.assert_array_equal(sol.valid, expected == TrocarStatus.OK)
    good = expected == TrocarStatus.OK
    for name in ("T_0_F", "roll", "wrist", "yaw", "gamma_m", "wrist_point", "insertion"):
        np.testing.assert_array_equal(getattr(sol, name)[good], getattr(clean, name)[good], err_msg=name)
    for i in (3, 4, 5, 6, 7, 13):
        assert np.all(np.isnan(sol.T_0_F[i])) and np.isnan(sol.wrist[i])
    # unreachable rows keep their numbers, which tell by how much they miss
    np.testing.assert_allclose(sol.insertion[[8, 9]], [0.01, L_SHAFT + 0.05], atol=1e-9)
    np.testing.assert_allclose(sol.wrist[10], 1.2, atol=1e-9)
    np.testing.assert_allclose(sol.yaw[11], -1.4, atol=1e-9)
    np.testing.assert_allclose(sol.fingers[12], sol.yaw[12] + np.array([0.75, -0.75]), atol=1e-15)


def test_batch_nan_port_in_single_port_invalidates_all_rows() -> None:
    rng = np.random.default_rng(12)
    t = _targets(rng, 5, GEOM)
    sol = trocar_from_virtual_batch(t["T_0_V"], [np.nan, 0.0, 0.0], GEOM)
    assert np.all(sol.status == TrocarStatus.INVALID)


# --------------------------------------------------------------------------- errors


def _one_target(seed: int = 13) -> tuple[Array, Array]:
    t = _targets(np.random.default_rng(seed), 1, GEOM)
    return t["T_0_V"][0], t["port"][0]


def test_single_rejects_bad_inputs_naming_them() -> None:
    T, P = _one_target()
    with pytest.raises(InvalidPose, match=r"Expected T_0_V with shape \(4, 4\), got \(3, 3\)") as e:
        trocar_from_virtual(np.eye(3), P, GEOM)
    assert e.value.field == "T_0_V"
    bad = T.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InvalidPose, match="T_0_V") as e:
        trocar_from_virtual(bad, P, GEOM)
    assert e.value.field == "T_0_V"
    bad = T.copy()
    bad[:3, :3] *= 2.0
    with pytest.raises(InvalidPose, match="T_0_V"):
        trocar_from_virtual(bad, P, GEOM)
    with pytest.raises(InvalidPose, match="port") as e:
        trocar_from_virtual(T, np.array([0.0, np.nan, 0.0]), GEOM)
    assert e.value.field == "port"
    with pytest.raises(InvalidPose, match=r"port with shape \(3,\)"):
        trocar_from_virtual(T, np.zeros(2), GEOM)
    with pytest.raises(InvalidInput, match="jaw") as ej:
        trocar_from_virtual(T, P, GEOM, jaw=float("nan"))
    assert ej.value.field == "jaw"
    with pytest.raises(InvalidPose, match="T_0_V"):
        trocar_from_virtual_batch(np.zeros((5, 3, 4)), P, GEOM)
    with pytest.raises(InvalidPose, match="port"):
        trocar_from_virtual_batch(np.broadcast_to(T, (5, 4, 4)), np.zeros((5, 2)), GEOM)
    with pytest.raises(InvalidInput, match="broadcast"):
        trocar_from_virtual_batch(np.broadcast_to(T, (5, 4, 4)), np.zeros((4, 3)), GEOM)


def test_single_raises_unreachable_and_limits() -> None:
    T, P = _one_target()
    near = T.copy()
    near[:3, 3] = P + 0.5 * W_WRIST * T[:3, 0]
    with pytest.raises(Unreachable, match="wrist length") as e:
        trocar_from_virtual(near, P, GEOM)
    assert e.value.field == "T_0_V" and e.value.details["distance"] == pytest.approx(0.5 * W_WRIST)

    far = T.copy()
    far[:3, 3] = P + 2.0 * T[:3, 0]  # V two metres beyond the port: shaft too short
    with pytest.raises(Unreachable, match="insertion depth") as e:
        trocar_from_virtual(far, P, GEOM)
    assert e.value.details["insertion"] > L_SHAFT

    geom = InstrumentGeometry(shaft_length=L_SHAFT, wrist_length=W_WRIST, wrist_limits=(-0.5, 0.5))
    T_0_F = np.eye(4)
    T_0_F[:3, 3] = P - (L_SHAFT - 0.1) * np.array([0, 0, 1.0])
    bent = _chain(T_0_F, np.asarray(0.0), np.asarray(0.8), np.asarray(0.0), L_SHAFT, W_WRIST)
    with pytest.raises(JointLimitViolation, match="'wrist'") as ew:
        trocar_from_virtual(bent, P, geom)
    assert ew.value.details["joint"] == "wrist" and ew.value.details["index"] == 1
    assert ew.value.details["value"] == pytest.approx(0.8)
    with pytest.raises(JointLimitViolation, match="'jaw'") as ejaw:
        trocar_from_virtual(T, P, GEOM, jaw=2.0)
    assert ejaw.value.field == "jaw"

    roll_geom = InstrumentGeometry(shaft_length=L_SHAFT, wrist_length=W_WRIST, roll_limits=(-1.0, 1.0))
    rolled = _chain(T_0_F, np.asarray(2.0), np.asarray(0.3), np.asarray(0.0), L_SHAFT, W_WRIST)
    with pytest.raises(JointLimitViolation, match="'roll'"):
        trocar_from_virtual(rolled, P, roll_geom)
    # the same roll done by the robot's last axis is fine
    flange_geom = InstrumentGeometry(
        shaft_length=L_SHAFT, wrist_length=W_WRIST, roll_limits=(-1.0, 1.0), flange_roll_share=1.0
    )
    sol = trocar_from_virtual(rolled, P, flange_geom)
    assert float(sol.roll) == 0.0 and float(sol.gamma_f) == pytest.approx(2.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"shaft_length": 0.0}, "shaft_length"),
        ({"wrist_length": -0.01}, "wrist_length"),
        ({"shaft_length": float("nan")}, "shaft_length"),
        ({"jaw_length": -1.0}, "jaw_length"),
        ({"wrist_limits": (1.0, -1.0)}, "wrist_limits"),
        ({"roll_limits": (0.0,)}, "roll_limits"),
        ({"yaw_limits": (0.0, float("inf"))}, "yaw_limits"),
        ({"jaw_limits": (-0.1, 1.0)}, "jaw_limits"),
        ({"min_insertion": 0.5}, "min_insertion"),
        ({"flange_roll_share": 1.5}, "flange_roll_share"),
    ],
)
def test_geometry_validation_names_field(kwargs: dict[str, object], field: str) -> None:
    args: dict[str, object] = {"shaft_length": 0.4, "wrist_length": 0.01, **kwargs}
    with pytest.raises(ConfigError, match=field) as e:
        InstrumentGeometry(**args)  # type: ignore[arg-type]
    assert e.value.field == field


def test_forward_kinematics_rejects_bad_inputs() -> None:
    with pytest.raises(InvalidPose, match="T_0_F"):
        instrument_pose_from_joints(np.zeros((4, 4)), 0.0, 0.0, 0.0, GEOM)
    with pytest.raises(InvalidInput, match="wrist") as e:
        instrument_pose_from_joints(np.eye(4), 0.0, float("nan"), 0.0, GEOM)
    assert e.value.field == "wrist"


# --------------------------------------------------------------------------- gripper


def test_finger_angles_round_trip_and_limits() -> None:
    rng = np.random.default_rng(14)
    yaw = rng.uniform(-1.5, 1.5, 100)
    jaw = rng.uniform(0.0, 1.4, 100)
    f1, f2 = finger_angles_from_yaw_jaw(yaw, jaw, GEOM)
    np.testing.assert_allclose(f1 - f2, jaw, atol=1e-15)
    np.testing.assert_allclose((f1 + f2) / 2, yaw, atol=1e-15)
    y2, j2 = yaw_jaw_from_finger_angles(f1, f2, GEOM)
    np.testing.assert_allclose(y2, yaw, atol=1e-15)
    np.testing.assert_allclose(j2, jaw, atol=1e-15)
    assert float(finger_angles_from_yaw_jaw(0.1, 0.4)[0]) == pytest.approx(0.3)
    with pytest.raises(JointLimitViolation, match="'jaw'"):
        yaw_jaw_from_finger_angles(0.0, 0.2, GEOM)  # crossed fingers: jaw < 0
    with pytest.raises(JointLimitViolation, match="'yaw'"):
        finger_angles_from_yaw_jaw(2.0, 0.1, GEOM)


# --------------------------------------------------------------------------- stylus


def _random_pose(rng: np.random.Generator) -> Array:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = rng.uniform(-0.3, 0.3, 3)
    return T


def test_stylus_axis_maps_onto_x_v() -> None:
    rng = np.random.default_rng(15)
    T_0_P = _random_pose(rng)
    T_P_Y = np.stack([_random_pose(rng) for _ in range(50)])
    T_0_V = virtual_from_stylus(T_P_Y, T_0_P)
    T_0_Y = T_0_P @ T_P_Y
    np.testing.assert_allclose(T_0_V[..., :3, 0], T_0_Y[..., :3, 2], atol=1e-15)  # x_V = z_Y
    np.testing.assert_allclose(T_0_V[..., :3, 1], T_0_Y[..., :3, 1], atol=1e-15)  # y_V = y_Y
    np.testing.assert_allclose(T_0_V[..., :3, 2], -T_0_Y[..., :3, 0], atol=1e-15)
    np.testing.assert_allclose(T_0_V[..., :3, 3], T_0_Y[..., :3, 3], atol=1e-15)


def test_stylus_offset_is_in_the_basis_frame_and_scale_about_centre() -> None:
    rng = np.random.default_rng(16)
    T_0_P = _random_pose(rng)
    offset = np.array([0.05, 1.0, -0.2])
    a = _random_pose(rng)
    b = a.copy()
    b[:3, :3] = _random_pose(rng)[:3, :3]  # the stylus turns about its tip
    Va = virtual_from_stylus(a, T_0_P, offset_0=offset)
    Vb = virtual_from_stylus(b, T_0_P, offset_0=offset)
    tip = (T_0_P @ a)[:3, 3]
    np.testing.assert_allclose(Va[:3, 3], tip + offset, atol=1e-15)
    np.testing.assert_allclose(Vb[:3, 3], Va[:3, 3], atol=1e-15)  # rotation alone does not move V
    centre = np.array([0.1, 0.0, 0.2])
    c = a.copy()
    c[:3, 3] += np.array([0.01, -0.02, 0.03])
    Sa = virtual_from_stylus(a, T_0_P, offset_0=offset, scale=0.25, centre_0=centre)
    Sc = virtual_from_stylus(c, T_0_P, offset_0=offset, scale=0.25, centre_0=centre)
    np.testing.assert_allclose(Sc[:3, 3] - Sa[:3, 3], 0.25 * T_0_P[:3, :3] @ [0.01, -0.02, 0.03], atol=1e-15)
    np.testing.assert_allclose(Sa[:3, 3], centre + 0.25 * (tip - centre) + offset, atol=1e-15)
    np.testing.assert_allclose(Sa[:3, :3], Va[:3, :3], atol=0)
    with pytest.raises(InvalidInput, match="scale"):
        virtual_from_stylus(a, T_0_P, scale=0.0)
    with pytest.raises(InvalidPose, match="T_P_Y"):
        virtual_from_stylus(np.eye(3), T_0_P)
    with pytest.raises(InvalidPose, match="offset_0"):
        virtual_from_stylus(a, T_0_P, offset_0=[0.0, math.nan, 0.0])


def test_stylus_to_flange_pipeline() -> None:
    # A stylus pose, mapped into the cell above a port, drives a reachable flange pose.
    T_0_P = np.eye(4)
    T_P_Y = np.eye(4)
    T_P_Y[:3, :3] = _ry(np.asarray(np.pi))[:3, :3] @ _rx(np.asarray(0.3))[:3, :3]  # stylus pointing down, tilted
    port = np.array([0.0, 0.0, 0.1])
    T_0_V = virtual_from_stylus(T_P_Y, T_0_P, offset_0=np.array([0.02, 0.01, 0.0]))
    sol = trocar_from_virtual(T_0_V, port, GEOM)
    _assert_reproduces(sol, {"T_0_V": T_0_V, "port": port}, GEOM)


def test_non_numeric_input_names_the_argument() -> None:
    T, P = _one_target()
    with pytest.raises(InvalidPose, match="T_0_V as real numbers") as e:
        trocar_from_virtual([[1.0, 2.0], [3.0]], P, GEOM)  # type: ignore[arg-type]
    assert e.value.field == "T_0_V"
    with pytest.raises(InvalidPose, match="port as real numbers") as e:
        trocar_from_virtual_batch(T, "abc", GEOM)
    assert e.value.field == "port"
    with pytest.raises(InvalidInput, match="roll as real numbers") as ei:
        instrument_pose_from_joints(np.eye(4), "r", 0.0, 0.0, GEOM)
    assert ei.value.field == "roll"


def _matrix_form(T_0_V: Array, port: Array, geometry: InstrumentGeometry) -> dict[str, Array]:
    """Thesis 3.3.4 step by step with rotation matrices (Euler products), as the module docstring states it."""
    V, R_0V = T_0_V[..., :3, 3], T_0_V[..., :3, :3]
    d = V - port
    R_0I = (_rz(np.arctan2(d[..., 1], d[..., 0])) @ _ry(-np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1]))))[
        ..., :3, :3
    ]
    alpha_v, beta_v, gamma_v = fixed_yzx_from_matrix(np.swapaxes(R_0I, -1, -2) @ R_0V)
    wrist = wrist_angle_from_triangle(beta_v, np.linalg.norm(d, axis=-1), geometry.wrist_length)
    R_0W = R_0V @ _ry(-alpha_v)[..., :3, :3]
    L = V - geometry.wrist_length * R_0W[..., :, 0]
    z_F = (L - port) / np.linalg.norm(L - port, axis=-1, keepdims=True)
    a_f = np.arctan2(z_F[..., 1], z_F[..., 0])
    b_f = np.arctan2(np.hypot(z_F[..., 0], z_F[..., 1]), z_F[..., 2])
    y_F0 = (_rz(a_f) @ _ry(b_f))[..., :3, 1]
    y_S = np.cross(R_0W[..., :, 2], z_F)
    y_S /= np.linalg.norm(y_S, axis=-1, keepdims=True)
    gamma_m = _signed_angle(y_F0, y_S, z_F)
    gamma_f = geometry.flange_roll_share * gamma_m
    R_0F = (_rz(a_f) @ _ry(b_f) @ _rz(gamma_f))[..., :3, :3]
    return {
        "alpha_v": alpha_v,
        "beta_v": beta_v,
        "gamma_v": gamma_v,
        "wrist": wrist,
        "gamma_m": gamma_m,
        "roll": gamma_m - gamma_f,
        "R_0F": R_0F,
        "F": L - geometry.shaft_length * z_F,
        "R_0I": R_0I,
    }


@pytest.mark.parametrize("share", [0.0, 0.4, 1.0])
def test_batch_kernel_equals_the_matrix_form(share: float) -> None:
    """The written-out kernel (cosines from vectors, products on entries) equals the Euler-matrix form."""
    g = InstrumentGeometry(shaft_length=L_SHAFT, wrist_length=W_WRIST, min_insertion=0.02, flange_roll_share=share)
    rng = np.random.default_rng(31)
    t = _targets(rng, N, g, flange_roll=True)
    # more rows than one kernel block, so the blocks are stitched together as well
    T = np.concatenate([t["T_0_V"]] * 2)
    port = np.concatenate([t["port"]] * 2)
    sol = trocar_from_virtual_batch(T, port, g)
    ref = _matrix_form(T, port, g)
    assert np.all(sol.valid)
    for name in ("alpha_v", "beta_v", "gamma_v", "wrist", "gamma_m", "roll"):
        assert np.max(np.abs(_wrap(getattr(sol, name) - ref[name]))) < 1e-12, name
    assert np.max(np.abs(sol.T_0_F[:, :3, :3] - ref["R_0F"])) < 1e-12
    assert np.max(np.abs(sol.T_0_F[:, :3, 3] - ref["F"])) < 1e-12
    assert np.max(np.abs(sol.T_0_I[:, :3, :3] - ref["R_0I"])) < 1e-12
    assert np.array_equal(sol.T_0_F[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (2 * N, 4)))
