"""The channel's per-cycle forces are the thesis 3.3.5 chain of shared.kinematics.forces.

A unit test of the channel's arithmetic: the amplifier readings come from a
stand-in adapter, the expected forces from the reference functions.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.robot_gateway.adapters.base import ForceReading
from services.robot_gateway.instrument import FORCE_RISE, InstrumentChannel
from shared.cell import CellConfig, arm_kinematics, home_postures, load_cell
from shared.kinematics.chain import ArmKinematics, flange_pose_from_arm_joints
from shared.kinematics.forces import basis_force_from_gauge, gauge_forces_from_counts


class _Amplifier:
    def __init__(self, counts: np.ndarray) -> None:
        self.counts = counts

    def read(self, t: float, dt: float) -> ForceReading:
        k = self.counts.shape[0]
        return ForceReading(counts=self.counts, stamps=np.linspace(0.0, 0.002, k), saturated=False)


def _channel(arm: str, cell: CellConfig | None = None, **kw: Any) -> tuple[InstrumentChannel, ArmKinematics]:
    """``arm``'s instrument channel at its home posture (the ARAMIS cell unless ``cell``), and its kinematics."""
    cell = cell or load_cell("aramis")
    kin = arm_kinematics(cell, arm)
    ch = InstrumentChannel(
        cell.arm(arm),
        kin,
        cell.can,
        joints0=home_postures(cell)[arm][1],
        period=0.003,
        silent_cycles=20,
        tare_max_force=1.0,
        **kw,
    )
    return ch, kin


def test_forces_follow_the_reference_chain() -> None:
    ch, kin = _channel("arm1")
    assert ch.sensor is not None
    rng = np.random.default_rng(2)
    for _ in range(50):
        counts = rng.integers(-32768, 32768, size=(4, 2)).astype(np.float64)
        ch.force = _Amplifier(counts)  # type: ignore[assignment]
        ch.tare = rng.normal(0.0, 0.3, 2)
        ch.measured = np.array([rng.uniform(-4, 4), 0.1, 0.0, 0.2])
        T_0_F = flange_pose_from_arm_joints(kin, rng.uniform(-1, 1, 6))
        out = ch.forces(0.0, T_0_F)
        assert out is not None
        f_G = gauge_forces_from_counts(counts, np.asarray(ch.sensor.gain), 0.0)
        expected = basis_force_from_gauge(
            f_G,
            T_0_F,
            shaft_roll=ch.measured[0],
            gauge_mount_angle=ch.sensor.gauge_mount_angle,
            tare=ch.tare,
        )
        np.testing.assert_allclose(out[1], expected, rtol=0, atol=1e-12)


async def test_the_force_limit_and_after_an_enable_above_it_a_force_that_may_only_fall() -> None:
    data = load_cell("aramis").model_dump()
    data["arms"][0]["instrument"]["force_sensor"]["max_force"] = 4.0  # keeps every force below 16-bit counts
    cell = CellConfig.model_validate(data)
    ch, kin = _channel("arm1", cell, simulation_only=True)
    assert ch.sensor is not None and ch.max_force == 4.0
    gain = ch.sensor.gain[0]
    T_0_F = flange_pose_from_arm_joints(kin, home_postures(cell)["arm1"][0])

    def reading(force: float) -> str | None:
        """One cycle of two readings on the x bridge, the larger ``force`` N (no tare: it is zero)."""
        ch.force = _Amplifier(np.array([[force / gain, 0.0], [0.5 * force / gain, 0.0]]))  # type: ignore[assignment]
        assert ch.forces(0.0, T_0_F) is not None
        return ch.force_limit()

    assert reading(3.9) is None
    assert reading(4.4) == "force limit: |F| = 4.40 N > 4.00 N"  # the largest of the cycle's readings
    # Enabled again with the force still above the limit: it may fall, and rise by FORCE_RISE of the limit.
    await ch.activate()
    assert reading(6.0) is None
    assert reading(6.0 + 0.9 * FORCE_RISE * 4.0) is None
    assert reading(5.0) is None
    why = reading(5.0 + 1.2 * FORCE_RISE * 4.0)
    assert why is not None and why.startswith(
        f"force limit: |F| = 5.48 N > {5.0 + FORCE_RISE * 4.0:.2f} N (above the 4 N"
    )
    # Once below the limit, the limit alone counts again.
    assert reading(3.0) is None
    assert reading(4.1) == "force limit: |F| = 4.10 N > 4.00 N"
    # A sensor for recording only: no limit.
    ch.max_force = None
    assert reading(7.0) is None


def test_forces_and_their_peak_are_numpys_to_the_bit() -> None:
    # the channel computes on Python floats: the same numbers as NumPy's array form of the same formula
    ch, kin = _channel("arm2")
    assert ch.sensor is not None
    gain, mount = np.asarray(ch.sensor.gain), ch.sensor.gauge_mount_angle
    rng = np.random.default_rng(3)
    for k in (1, 2, 4, 7, 40):
        counts = rng.integers(-32768, 32768, size=(k, 2)).astype(np.int32)
        ch.force = _Amplifier(counts)  # type: ignore[assignment]
        ch.tare = rng.normal(0.0, 0.3, 2)
        ch.measured = np.array([rng.uniform(-4, 4), 0.1, 0.0, 0.2])
        T_0_F = flange_pose_from_arm_joints(kin, rng.uniform(-1, 1, 6))
        out = ch.forces(0.0, T_0_F)
        assert out is not None
        f = gain * counts - ch.tare
        a = mount + ch.measured[0]
        R = T_0_F[:3, :3]
        gx, gy = np.cos(a) * R[:, 0] + np.sin(a) * R[:, 1], np.cos(a) * R[:, 1] - np.sin(a) * R[:, 0]
        f_0 = f[:, 0:1] * gx + f[:, 1:2] * gy
        assert np.array_equal(out[1], f_0)
        assert ch.force_peak == np.sqrt(np.max(np.einsum("ij,ij->i", f_0, f_0)))
        assert ch.force_newest is not None and np.array_equal(ch.force_newest, f_0[-1])
