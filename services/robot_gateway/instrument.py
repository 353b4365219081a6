"""The instrument of one arm at run time: its drive wheels, its force gauges and its kinematics (thesis 2.6, 3.3).

An :class:`InstrumentChannel` belongs to the :class:`~services.robot_gateway.arm.ArmRuntime`
of an arm that carries an instrument. The arm's control tick calls it once per
cycle, never awaiting:

* :meth:`InstrumentChannel.read` takes the newest wheel feedback of the drive
  node (CAN, :class:`~services.robot_gateway.adapters.instrument.CanInstrumentAdapter`)
  and turns it into the instrument joints roll, wrist, yaw, jaw
  (:func:`~shared.kinematics.wheels.instrument_joints_from_wheels`);
* :meth:`InstrumentChannel.poses` gives the flange pose ``T_0_F`` and the pose of
  the virtual instrument ``T_0_V`` from the measured robot and instrument joints
  (robot FK, then instrument FK, thesis 3.3.4);
* :meth:`InstrumentChannel.forces` turns the amplifier values that arrived since
  the last cycle into basis-frame forces (thesis 3.3.5: counts to gauge forces,
  offset off in the gauge frame, rotated by the flange and the shaft roll);
* :meth:`InstrumentChannel.step` moves the wheel setpoint towards the target
  and writes it.

Choices the thesis leaves open, and why:

* **Wheels are rate limited, not profiled.** Each cycle every wheel moves
  towards the wheels of the target by at most ``max_wheel_velocity * period``.
  The drives filter and limit again on their own (thesis 2.6: small DC
  servos); the gateway only keeps a jump (an ``open`` command, a servo_cp with
  a new roll) from reaching the drive as a step, which it would execute at its
  own limit. A ``move_cp`` (and ``home``) moves the instrument joints along a
  :class:`~services.robot_gateway.core.motion.JointMove` that ends together
  with the arm's (the arm's runtime sets the target every cycle), so the rate
  limit does not bind there.
* **Without a drive node, or in simulation only**, the instrument joints follow
  the setpoint: nothing reports anything else.
* **The force offset is the mean of the last 50 ms of gauge readings**
  (:func:`~shared.kinematics.forces.tare_offsets`), refused while any of them
  is above ``tare_max_force``: the thesis resets the offset "if no forces are
  exerted on the gauges" (3.3.5). It is kept in the gauge frame, where the
  drift it compensates belongs.
* **The amplifier transmits from the start**, not from ``enable``, so that the
  forces of a disabled arm (someone touching the instrument) are visible and a
  tare can be taken before the arm moves.
* **The force limit** (``ForceSensorConfig.max_force``, the cell file) is
  checked on the largest ``|f_0|`` of each cycle's readings, tared, in frame 0
  (:meth:`InstrumentChannel.force_limit`); the arm's tick stops the arm under
  control and latches a FAULT naming the force. An arm enabled again while the
  force is still above the limit (the tip stopped in the tissue) must be able
  to back out, and must not press on: from the enable the force may only fall.
  While the force has stayed above the limit since the enable, the allowed
  force is the least force since then plus ``FORCE_RISE`` of the limit (well
  above the gauges' noise, ~1 mN, and the drive wires' disturbance, ~20 mN at
  full finger speed), so a withdrawal goes on and a deeper press stops again;
  once the force has been at or below the limit, the limit alone counts.
* **A silent amplifier stops the arm too** (:meth:`InstrumentChannel.force_silence`):
  with the limit on, an enabled arm whose amplifier's newest value is older
  than ``ForceSensorConfig.silent_timeout`` (0.1 s) stops under control and
  latches a FAULT naming the silence; ``enable`` waits up to 0.5 s for the
  amplifier's values and refuses (503) while it stays silent. Without the watchdog a pulled amplifier cable would
  switch the limit off unnoticed.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from services.robot_gateway.adapters.base import Lifecycle, Status
from services.robot_gateway.adapters.force import CanForceAdapter
from services.robot_gateway.adapters.instrument import CanInstrumentAdapter
from services.robot_gateway.status import InstrumentStatus
from shared.cell import ArmConfig, CanBusConfig, ForceSensorConfig, InstrumentConfig
from shared.errors import AramisError, InvalidInput, KinematicsError, StateConflict
from shared.kinematics.chain import (
    ArmKinematics,
    ArmSolution,
    arm_joints_from_instrument_pose,
)
from shared.kinematics.compiled import ArmPoses
from shared.kinematics.forces import tare_offsets
from shared.kinematics.transforms import FloatArray
from shared.kinematics.wheels import instrument_joints_from_wheels, wheels_from_instrument_joints

log = logging.getLogger("aramis.gateway.instrument")

#: Gauge readings a tare averages over (ending at the newest), s.
TARE_WINDOW = 0.05
#: A tare is refused when the newest gauge reading is older than this (the amplifier stopped), s.
TARE_STALE = 0.5
#: Gauge readings kept for the tare (0.4 s at the amplifier's 1220 values/s).
GAUGE_RING = 512
#: After an enable above the force limit, the force may grow by this share of the limit before the arm
#: stops again (module docstring).
FORCE_RISE = 0.1
#: Names of the instrument joints, in the order of every (4,) instrument vector.
INSTRUMENT_JOINT_NAMES = ("roll", "wrist", "yaw", "jaw")


class InstrumentChannel:
    """Drive wheels, force gauges and kinematics of the instrument of ``arm`` (see the module docstring).

    kin      : the arm's chain (robot, base, instrument, port)
    joints0  : (4,) roll, wrist, yaw, jaw to start from (the home posture's), rad
    period   : control period, s
    """

    def __init__(
        self,
        arm: ArmConfig,
        kin: ArmKinematics,
        can: CanBusConfig,
        *,
        joints0: FloatArray,
        period: float,
        silent_cycles: int,
        tare_max_force: float,
        simulation_only: bool = False,
    ) -> None:
        assert arm.instrument is not None
        self.name = arm.name
        self.config: InstrumentConfig = arm.instrument
        self.kin = kin
        self._poses = ArmPoses(kin)
        self.period = float(period)
        self.silent_cycles = int(silent_cycles)
        self.tare_max_force = float(tare_max_force)
        inst = self.config
        self.limits: FloatArray = np.array(
            [inst.roll_limits, inst.wrist_limits, inst.yaw_limits, inst.jaw_limits], dtype=np.float64
        )
        self.drive: CanInstrumentAdapter | None = None
        self.force: CanForceAdapter | None = None
        self.sensor: ForceSensorConfig | None = inst.force_sensor
        if not simulation_only:
            if inst.drive_node is not None:
                self.drive = CanInstrumentAdapter.from_instrument(f"{arm.name}/drives", inst, can)
            if inst.force_sensor is not None:
                self.force = CanForceAdapter.from_config(f"{arm.name}/force", inst.force_sensor, can)
        j0 = np.clip(np.asarray(joints0, dtype=np.float64), self.limits[:, 0], self.limits[:, 1])
        self.target: FloatArray = j0.copy()
        self.wheels_set: FloatArray = wheels_from_instrument_joints(j0)
        self.joints_set: FloatArray = j0.copy()
        self.measured: FloatArray = j0.copy()
        self.wheel_step = inst.max_wheel_velocity * self.period
        self.status = Status.NO_REPLY
        # Forces: the newest basis-frame force and a ring of gauge readings for the tare.
        self.tare: FloatArray = np.zeros(2)
        self.force_newest: FloatArray | None = None
        self.force_stamp = 0.0
        self.saturated = False
        self._gauge = np.zeros((GAUGE_RING, 2))
        self._gauge_t = np.zeros(GAUGE_RING)
        self._gauge_n = 0
        # The force limit: the largest |f_0| of the newest readings and the least one since the enable.
        self.max_force: float | None = None if self.sensor is None else self.sensor.max_force
        self.force_peak = 0.0
        self._force_floor = math.inf
        if self.sensor is not None:
            self._gain = np.asarray(self.sensor.gain, dtype=np.float64)
            self._mount = float(self.sensor.gauge_mount_angle)

    # -- lifecycle -------------------------------------------------------------------------

    async def configure(self) -> None:
        """Connect the drive node and the amplifier; the amplifier starts transmitting (module docstring)."""
        if self.drive is not None and self.drive.lifecycle is Lifecycle.UNCONFIGURED:
            await self.drive.configure()
        if self.force is not None:
            if self.force.lifecycle is Lifecycle.UNCONFIGURED:
                await self.force.configure()
            await self.force.activate()

    async def activate(self) -> None:
        """Enable the drives at the measured wheels (the arm is being enabled)."""
        self.track_measured()
        self._force_floor = math.inf  # the force at the enable is where the limit starts (module docstring)
        if self.drive is not None:
            if self.drive.lifecycle is Lifecycle.UNCONFIGURED:
                await self.drive.configure()
            await self.drive.activate()

    async def deactivate(self) -> None:
        if self.drive is not None and self.drive.lifecycle is Lifecycle.ACTIVE:
            await self.drive.deactivate()

    async def reset(self) -> None:
        """Clear a latched drive fault (the drives stay disabled)."""
        if self.drive is None:
            return
        if self.drive.lifecycle is Lifecycle.UNCONFIGURED:
            await self.drive.configure()
        if self.drive.fault is not None or self.drive.lifecycle is Lifecycle.INACTIVE:
            await self.drive.reset_fault()

    async def shutdown(self) -> None:
        for adapter in (self.drive, self.force):
            if adapter is None:
                continue
            try:
                await adapter.shutdown()
            except AramisError as exc:
                log.warning("%s: shutdown: %s", adapter.name, exc)

    # -- the control tick ------------------------------------------------------------------

    def read(self, now: float, writing: bool) -> str | None:
        """The newest wheel feedback into :attr:`measured`; while ``writing``, why the arm must fault, if it must."""
        if self.drive is None:
            self.measured = self.joints_set.copy()
            self.status = Status.OK
            return None
        reading = self.drive.read(now, self.period)
        self.status = reading.status
        if reading.stamp > 0.0:
            self.measured = instrument_joints_from_wheels(reading.wheels)
        if not writing:
            return None
        if reading.status is Status.FAULT:
            return f"instrument drive fault: {reading.fault or 'fault'}"
        if reading.status is Status.DISCONNECTED:
            return "instrument drive disconnected (CAN bus-off)"
        if reading.status is Status.NOT_ACTIVE or self.drive.lifecycle is not Lifecycle.ACTIVE:
            return "instrument drive left the enabled state"
        if reading.missed >= self.silent_cycles:
            return f"instrument drive silent for {reading.missed} cycles"
        return None

    def step(self, now: float) -> Status:
        """Move the wheel setpoint towards the target's wheels (rate limited) and write it."""
        # on Python floats: np.clip's numbers for four values, at a fraction of its cost (every tick)
        step = self.wheel_step
        goal = wheels_from_instrument_joints(self.target).tolist()
        self.wheels_set = np.array(
            [w + min(max(g - w, -step), step) for g, w in zip(goal, self.wheels_set.tolist(), strict=True)]
        )
        self.joints_set = instrument_joints_from_wheels(self.wheels_set)
        if self.drive is None:
            return Status.OK
        return self.drive.write(now, self.period, self.wheels_set)

    @property
    def drive_active(self) -> bool:
        return self.drive is not None and self.drive.lifecycle is Lifecycle.ACTIVE

    def hold(self) -> None:
        """Stop where the setpoint is (the arm does not write, the drives are still enabled)."""
        self.target = self.joints_set.copy()

    def track_measured(self) -> None:
        """Setpoint and target where the instrument stands (while the arm does not write)."""
        self.joints_set = self.measured.copy()
        self.target = self.measured.copy()
        self.wheels_set = wheels_from_instrument_joints(self.joints_set)

    def poses(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(T_0_F, T_0_V)`` from the robot joints ``q`` (6,) and the measured instrument joints.

        The compiled chain of :class:`~shared.kinematics.compiled.ArmPoses` (the reference's
        poses to 1e-12, at a small part of its cost: this runs every other control cycle).
        """
        j = self.measured
        return self._poses.poses(q, float(j[0]), float(j[1]), float(j[2]))

    def forces(self, now: float, T_0_F: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """The readings since the previous cycle as ``(stamps (k,) monotonic s, f_0 (k, 3) N)``; None if none."""
        if self.force is None or self.sensor is None:
            return None
        reading = self.force.read(now, self.period)
        k = reading.counts.shape[0]
        if k == 0:
            return None
        # thesis 3.3.5 as in gauge_forces_from_counts and basis_force_from_gauge (the tests hold this
        # to them), without their validation: the counts come from the 16-bit decoder, the pose from FK
        f_G = self._gain * reading.counts
        self._remember(f_G, reading.stamps)
        a = self._mount + float(self.measured[0])
        c, s = float(np.cos(a)), float(np.sin(a))
        # The rest on Python floats, NumPy's operations in NumPy's order (f = f_G - tare, then
        # f_0[i] = f[i, 0] gx + f[i, 1] gy, |f_0[i]|^2 summed x, y, z): a cycle has ~4 readings, and
        # NumPy's ~15 calls on them cost ~3x the arithmetic.
        t0, t1 = self.tare.tolist()
        (r00, r01), (r10, r11), (r20, r21) = T_0_F[:3, :2].tolist()
        # R_0F Rz(mount + roll), its x and y columns
        gx0, gx1, gx2 = c * r00 + s * r01, c * r10 + s * r11, c * r20 + s * r21
        gy0, gy1, gy2 = c * r01 - s * r00, c * r11 - s * r10, c * r21 - s * r20
        rows = []
        squares = []
        for fx, fy in f_G.tolist():
            fx, fy = fx - t0, fy - t1
            x, y, z = fx * gx0 + fy * gy0, fx * gx1 + fy * gy1, fx * gx2 + fy * gy2
            rows.append((x, y, z))
            squares.append(x * x + y * y + z * z)
        f_0 = np.array(rows)
        peak = max(squares)
        if not math.isfinite(peak):
            peak = float(np.max(squares))  # NaN wins, as in NumPy's max (Python's max may drop it)
        self.force_peak = math.sqrt(peak)
        self.force_newest = f_0[-1].copy()
        self.force_stamp = float(reading.stamps[-1])
        self.saturated = bool(reading.saturated)
        return reading.stamps.copy(), f_0

    def force_limit(self) -> str | None:
        """Why the arm must stop for the newest readings' force (None if it need not); see the module docstring.

        Call once per cycle while the arm writes, after :meth:`forces` returned readings.
        """
        limit = self.max_force
        if limit is None:
            return None
        peak = self.force_peak
        self._force_floor = min(self._force_floor, peak)
        # Above the limit since the enable: no more than the least force since then, and a little.
        allowed = limit if self._force_floor <= limit else self._force_floor + FORCE_RISE * limit
        if peak <= allowed:
            return None
        why = f"force limit: |F| = {peak:.2f} N > {allowed:.2f} N"
        if allowed > limit:
            why += f" (above the {limit:g} N limit since the enable, where the force may only fall)"
        return why

    def force_silence(self, now: float) -> str | None:
        """Why the arm must stop because the force limit cannot be judged (None if it can; module docstring).

        The amplifier's newest value is older than the sensor's ``silent_timeout`` at ``now``
        (``time.monotonic()``): only while the limit is on and the amplifier is read.
        """
        if self.force is None or self.sensor is None or self.max_force is None:
            return None
        age = now - self.force_stamp
        if age <= self.sensor.silent_timeout:
            return None
        if self.force_newest is None:
            return "force sensor silent: no value from its amplifier yet; the force limit cannot be judged"
        return f"force sensor silent for {1e3 * age:.0f} ms; the force limit cannot be judged"

    def _remember(self, f_G: FloatArray, stamps: FloatArray) -> None:
        k = f_G.shape[0]
        if k >= GAUGE_RING:
            f_G, stamps, k = f_G[-GAUGE_RING:], stamps[-GAUGE_RING:], GAUGE_RING
        start = self._gauge_n % GAUGE_RING
        if start + k <= GAUGE_RING:  # the usual case: no wrap, a slice instead of an index array
            self._gauge[start : start + k] = f_G
            self._gauge_t[start : start + k] = stamps
        else:
            idx = (self._gauge_n + np.arange(k)) % GAUGE_RING
            self._gauge[idx] = f_G
            self._gauge_t[idx] = stamps
        self._gauge_n += k

    def tare_candidate(self) -> FloatArray:
        """The offset a tare would set now (mean of the last 50 ms of gauge readings); StateConflict if refused."""
        if self.sensor is None:
            raise StateConflict(f"arm {self.name}: the instrument has no force sensor", field="arm")
        n = min(self._gauge_n, GAUGE_RING)
        if n == 0:
            raise StateConflict(f"arm {self.name}: no force readings yet", field="arm")
        idx = (self._gauge_n - n + np.arange(n)) % GAUGE_RING
        t = self._gauge_t[idx]
        recent = idx[t >= t[-1] - TARE_WINDOW]
        if time.monotonic() - t[-1] > TARE_STALE:
            raise StateConflict(
                f"arm {self.name}: no force readings in the last {TARE_STALE:g} s "
                f"(the newest is {time.monotonic() - t[-1]:.3f} s old)",
                field="arm",
            )
        samples = self._gauge[recent] - self.tare
        try:
            tare_offsets(samples, max_force=self.tare_max_force)
        except StateConflict as exc:
            force = float(exc.details.get("force", np.nan))
            raise StateConflict(
                f"arm {self.name}: the instrument reads {force:.3g} N, more than {self.tare_max_force:g} N: "
                "something touches it; the force offset is not reset",
                field="arm",
                arm=self.name,
                force=force,
                max_force=self.tare_max_force,
                measured_cf=None if self.force_newest is None else self.force_newest.tolist(),
            ) from exc
        offset: FloatArray = np.mean(self._gauge[recent], axis=0)
        return offset

    # -- Cartesian commands ---------------------------------------------------------------

    def solve(self, T_0_V: FloatArray, q_ref: FloatArray, jaw: float | None) -> ArmSolution:
        """Robot and instrument joints for ``T_0_V`` nearest ``q_ref`` and the current roll; 422 naming the field."""
        if jaw is None:
            jaw = float(self.target[3])
        elif not self.limits[3, 0] <= jaw <= self.limits[3, 1]:
            raise InvalidInput(
                f"jaw = {jaw:.6g} rad is outside its limits [{self.limits[3, 0]:g}, {self.limits[3, 1]:g}] rad",
                field="jaw",
            )
        try:
            return arm_joints_from_instrument_pose(
                self.kin, T_0_V, q_ref=q_ref, jaw=jaw, roll_hint=float(self.joints_set[0])
            )
        except (KinematicsError, InvalidInput) as exc:
            raise type(exc)(f"pose: {exc.message}", field="pose", **exc.details) from exc

    def jaw_target(self, angle: float | None, open_: bool | None) -> float:
        """The jaw angle a jaw command asks for, within the jaw limits; InvalidInput otherwise."""
        lo, hi = float(self.limits[3, 0]), float(self.limits[3, 1])
        if (angle is None) == (open_ is None):
            raise InvalidInput("give either angle (rad) or open (true / false)", field="angle")
        if open_ is not None:
            return hi if open_ else lo
        assert angle is not None
        if not (np.isfinite(angle) and lo <= angle <= hi):
            raise InvalidInput(f"angle = {angle:.6g} rad is outside the jaw limits [{lo:g}, {hi:g}] rad", field="angle")
        return float(angle)

    def status_model(self) -> InstrumentStatus:
        """The instrument's part of the arm's status (:mod:`services.robot_gateway.status`)."""
        return InstrumentStatus(
            joint_names=list(INSTRUMENT_JOINT_NAMES),
            measured_js=self.measured.tolist(),
            setpoint_js=self.joints_set.tolist(),
            target_js=self.target.tolist(),
            drive=None if self.drive is None else self.drive.lifecycle.value,
            drive_status=self.status.name,
            drive_fault=None if self.drive is None else self.drive.fault,
            force_sensor=self.force is not None,
            tare=self.tare.tolist(),
        )
