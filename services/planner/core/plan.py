"""From key-frames to the joint samples the gateway writes every cycle (thesis 3.4.4).

:class:`CellPlanner` holds what the planner knows of the cell (each arm's kinematics and limits); its
:meth:`~CellPlanner.plan` turns a :class:`~services.planner.schemas.TrajectoryDefinition` into one
:class:`ArmPlan` per arm, sampled at the gateway's control period on the trajectory's common clock
(:mod:`services.planner.core.feasibility` then judges the samples).

Choices, and why:

* **Samples on the gateway's tick grid.** Sample ``k`` is the plan at ``k * period`` (the tick that writes it),
  from 0 to the last key-frame of any arm; the last sample is the end of the trajectory itself (its final
  key-frames, at rest), one tick after the grid point before it. An arm whose key-frames start later or end
  earlier than another's holds its first or last key-frame there.
* **What is interpolated.** A ``pose`` track interpolates the tip position and the jaw (as one vector) with the
  track's mode, the orientation on SO(3) with the same timing (:mod:`~services.planner.core.orientation`), and
  solves the trocar and robot inverse kinematics at every sample (the batch solvers of
  :mod:`shared.kinematics.chain`), each sample's robot joints taken nearest the straight joint-space blend of
  the key-frames' own solutions (so the solver never changes branch or wraps a joint by a turn between
  samples) and its roll nearest the previous key-frame's. A ``joint`` track interpolates the robot joints and,
  when its key-frames give them, the instrument joints. A key-frame of the other kind is converted first:
  forward kinematics for a joint key-frame in a pose track (it needs the instrument joints), inverse
  kinematics (nearest the key-frame before it) for a pose key-frame in a joint track.
* **The jaw is clipped to its limits** after the interpolation (the non-stop spline overshoots a key-frame at a
  limit, a closed gripper, by a little): a gripper cannot close further than closed.
* **A straight instrument** (an endoscope: no wrist, no yaw, ranges under :data:`STRAIGHT_SPAN`) points along its
  shaft at every sample: its orientation is made from the interpolated tip position and the port, its roll
  about the shaft from the interpolated orientation. Interpolating the orientation on its own would bend it
  between straight key-frames, beyond a locked wrist.
* **Joint tracks of an inserted instrument lever the shaft** off the port between key-frames; the plan is made
  as asked and the port check says where it leaves the port. Tip poses are the way to move about the port.
* **Pinned start.** Executed, a plan starts where the arm stands: :meth:`CellPlanner.plan` takes each arm's
  current setpoint and puts it as sample 0 when the plan's own first sample is within
  :data:`START_TOLERANCE` of it (the inverse kinematics of the same pose nearest the same joints differ only
  by rounding), so the gateway, which starts a trajectory only at its first sample, takes it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from services.planner.core.interpolation import stop_and_go, tcb_hermite
from services.planner.core.orientation import orientation_stop_and_go, orientation_tcb
from services.planner.schemas import ArmTrack, Interpolation, Keyframe, Space, TrajectoryDefinition
from shared.cell import CellConfig, arm_kinematics, home_postures
from shared.collision.checker import CellChecker
from shared.collision.models import CellCollisionModel
from shared.errors import InvalidInput, KinematicsError, StateConflict
from shared.kinematics.chain import (
    ArmKinematics,
    arm_joints_along_path,
    arm_joints_from_instrument_pose,
    arm_joints_from_instrument_pose_batch,
    instrument_pose_from_arm_joints,
    nearest_turns,
)
from shared.kinematics.robots import pose_from_joints
from shared.kinematics.transforms import FloatArray, transform_from
from shared.safety.checks import SetpointGuard
from shared.safety.instrument import instrument_speed_limits
from shared.safety.port import PortGuard

__all__ = ["START_TOLERANCE", "ArmLimits", "ArmPlan", "CellPlanner", "Plan"]

#: How far (rad) an arm's setpoint may be from a plan's first sample for the plan to start there (module docstring).
START_TOLERANCE = 1e-6
#: Wrist and yaw ranges (rad) at most this wide make an instrument straight (module docstring).
STRAIGHT_SPAN = 0.05


@dataclass(frozen=True)
class ArmLimits:
    """The checks of one arm: the gateway's own guard and port objects, built from the same cell file."""

    guard: SetpointGuard
    port: PortGuard | None
    kin: ArmKinematics | None
    instrument_limits: FloatArray | None  # (4, 2) roll, wrist, yaw, jaw, rad
    instrument_v_max: FloatArray | None  # (4,) rad/s
    instrument_a_max: FloatArray | None  # (4,) rad/s²


@dataclass
class ArmPlan:
    """One arm's samples: sample k is written at tick k of the trajectory.

    q          : (N, 6) robot joints, rad (NaN where the inverse kinematics failed)
    instrument : (N, 4) roll, wrist, yaw, jaw, rad; None: the instrument keeps its joints
    tip        : (N, 3) the planned tip position in frame 0, m; None for an arm without an instrument
    segment    : (N,) the key-frame before each sample
    ik_status  : (N,) the pose track's inverse-kinematics status per sample (0 = solved); None for a joint track
    """

    arm: str
    space: Space
    keyframe_times: FloatArray
    q: FloatArray
    instrument: FloatArray | None
    tip: FloatArray | None
    segment: np.ndarray
    ik_status: np.ndarray | None


@dataclass
class Plan:
    period: float
    times: FloatArray  # (N,) the plan time of each sample (the last one: the end, not on the grid)
    duration: float
    arms: list[ArmPlan]

    @property
    def samples(self) -> int:
        return int(self.times.shape[0])


def _instrument_limits(cell: CellConfig, arm: str) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    cfg = cell.arm(arm).instrument
    if cfg is None:
        return None
    lim = np.array([cfg.roll_limits, cfg.wrist_limits, cfg.yaw_limits, cfg.jaw_limits], dtype=np.float64)
    return (lim, *instrument_speed_limits(cfg))  # the gateway's own rule


class CellPlanner:
    """What the planner knows of a cell: each arm's kinematics and the gateway's checks of it."""

    def __init__(self, cell: CellConfig, period: float) -> None:
        self.cell = cell
        self.period = float(period)
        self.limits: dict[str, ArmLimits] = {}
        self.checker = CellChecker(CellCollisionModel.from_cell(cell))
        A = len(self.checker.arm_names)
        self.checker.first_hit(np.zeros((1, A, 6)), np.zeros((1, A, 2)))  # compiled (or loaded) now
        self._homes = home_postures(cell)
        for arm in cell.arms:
            kin = arm_kinematics(cell, arm.name) if arm.instrument is not None and arm.port is not None else None
            guard = SetpointGuard(
                arm.robot.joint_limits, arm.max_joint_velocity, arm.max_joint_acceleration, self.period
            )
            inst = _instrument_limits(cell, arm.name)
            self.limits[arm.name] = ArmLimits(
                guard=guard,
                port=None if kin is None else PortGuard(kin, arm.port or "port"),
                kin=kin,
                instrument_limits=None if inst is None else inst[0],
                instrument_v_max=None if inst is None else inst[1],
                instrument_a_max=None if inst is None else inst[2],
            )

    def home(self, arm: str) -> tuple[FloatArray, FloatArray]:
        """The arm's home posture (robot joints, instrument joints), where an arm the caller did not place stands."""
        if arm in self._homes:
            return self._homes[arm]
        cfg = self.cell.arm(arm)
        q = np.zeros(6) if cfg.home is None else np.asarray(cfg.home, dtype=np.float64)
        return q, np.zeros(4)

    def _straight(self, arm: str) -> bool:
        """The arm's instrument has no wrist (an endoscope): its orientation follows its shaft."""
        lim = self.limits[arm].instrument_limits
        return lim is not None and bool(np.all(lim[1:3, 1] - lim[1:3, 0] <= STRAIGHT_SPAN))

    def arm_limits(self, arm: str, field: str = "arm") -> ArmLimits:
        try:
            return self.limits[arm]
        except KeyError:
            raise InvalidInput(
                f"no arm {arm!r} in cell {self.cell.name!r} (arms: {', '.join(self.limits)})", field=field
            ) from None

    # -- key-frames --------------------------------------------------------------------------------

    def tip_of(self, arm: str, q: FloatArray, instrument: FloatArray) -> FloatArray:
        """``T_0_V`` (4, 4) of ``arm`` at robot joints ``q`` and instrument joints ``instrument``."""
        kin = self.arm_limits(arm).kin
        assert kin is not None
        return np.asarray(
            instrument_pose_from_arm_joints(kin, q, instrument[0], instrument[1], instrument[2]), dtype=np.float64
        )

    def _pose_keyframes(
        self, track: ArmTrack, where: str, first: FloatArray | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Each key-frame as (T_0_V, jaw) and the robot joints near it: (K, 4, 4), (K,), (K, 6); the first
        key-frame's joints by whole turns nearest ``first`` (where the arm stands) when given."""
        lim = self.arm_limits(track.arm, f"{where}.arm")
        if lim.kin is None:
            raise InvalidInput(f"arm {track.arm} carries no instrument: use a joint track", field=f"{where}.space")
        K = len(track.keyframes)
        T = np.empty((K, 4, 4))
        jaw = np.empty(K)
        near = np.full((K, 6), np.nan)
        prev_jaw = 0.0 if lim.instrument_limits is None else float(lim.instrument_limits[3, 0])
        for i, kf in enumerate(track.keyframes):
            if kf.pose is not None:
                T[i] = kf.pose.to_matrix()
                jaw[i] = prev_jaw if kf.jaw is None else float(kf.jaw)
            else:
                assert kf.joints is not None
                if kf.instrument is None:
                    raise InvalidInput(
                        f"{track.arm} key-frame {i}: a joint key-frame in a pose track needs the instrument joints",
                        field=f"{where}.keyframes.{i}.instrument",
                    )
                near[i] = kf.joints
                inst = np.asarray(kf.instrument, dtype=np.float64)
                T[i] = self.tip_of(track.arm, near[i], inst)
                jaw[i] = inst[3]
            prev_jaw = float(jaw[i])
        poses = [i for i, kf in enumerate(track.keyframes) if kf.pose is not None]
        if poses:
            # one batch for the pose key-frames; one that fails is solved alone for the reason it fails
            sol = arm_joints_from_instrument_pose_batch(lim.kin, T[poses], jaw=jaw[poses])
            for n, i in enumerate(poses):
                if not sol.valid[n]:
                    try:
                        arm_joints_from_instrument_pose(lim.kin, T[i], jaw=float(jaw[i]))
                    except (KinematicsError, InvalidInput) as exc:
                        raise InvalidInput(
                            f"{track.arm} key-frame {i}: {exc.message}", field=f"{where}.keyframes.{i}.pose"
                        ) from exc
                    raise InvalidInput(
                        f"{track.arm} key-frame {i}: the pose cannot be reached", field=f"{where}.keyframes.{i}.pose"
                    )
                near[i] = sol.q[n]
        if first is not None:
            near[0] = nearest_turns(near[0], first, lim.kin.robot.joint_limits)
        for i in range(1, K):  # whole turns as the key-frame before: the path never winds a joint round
            near[i] = nearest_turns(near[i], near[i - 1], lim.kin.robot.joint_limits)
        return T, jaw, near

    def _joint_keyframes(self, track: ArmTrack, where: str) -> tuple[FloatArray, FloatArray | None]:
        """Each key-frame's robot joints (K, 6) and instrument joints (K, 4) or None."""
        lim = self.arm_limits(track.arm, f"{where}.arm")
        K = len(track.keyframes)
        has_inst = [kf.instrument is not None or kf.pose is not None for kf in track.keyframes]
        if any(has_inst) and not all(has_inst):
            i = has_inst.index(False)
            raise InvalidInput(
                f"{track.arm} key-frame {i}: give the instrument joints on every key-frame of the track or on none",
                field=f"{where}.keyframes.{i}.instrument",
            )
        Q = np.empty((K, 6))
        inst = np.empty((K, 4)) if all(has_inst) else None
        prev_q: FloatArray | None = None
        prev_roll: float | None = None
        for i, kf in enumerate(track.keyframes):
            if kf.joints is not None:
                Q[i] = kf.joints
                if inst is not None:
                    assert kf.instrument is not None
                    inst[i] = kf.instrument
            else:
                assert kf.pose is not None
                if lim.kin is None:
                    raise InvalidInput(
                        f"arm {track.arm} carries no instrument: its key-frames are joints",
                        field=f"{where}.keyframes.{i}.pose",
                    )
                try:
                    sol = arm_joints_from_instrument_pose(
                        lim.kin, kf.pose.to_matrix(), jaw=kf.jaw, q_ref=prev_q, roll_hint=prev_roll
                    )
                except (KinematicsError, InvalidInput) as exc:
                    raise InvalidInput(
                        f"{track.arm} key-frame {i}: {exc.message}", field=f"{where}.keyframes.{i}.pose"
                    ) from exc
                Q[i] = sol.q
                assert inst is not None
                inst[i] = sol.instrument_joints
            prev_q = Q[i]
            prev_roll = None if inst is None else float(inst[i, 0])
        return Q, inst

    # -- sampling -----------------------------------------------------------------------------------

    def grid(self, duration: float) -> FloatArray:
        """The sample times of a trajectory of ``duration`` s: the tick grid, the end as the last sample."""
        n = math.ceil(duration / self.period - 1e-9)
        times = np.arange(n + 1, dtype=np.float64) * self.period
        times[-1] = duration
        return times

    def _interpolate(
        self, mode: Interpolation, track: ArmTrack, tk: FloatArray, values: FloatArray, times: FloatArray, where: str
    ) -> tuple[FloatArray, FloatArray | None]:
        """Values (K, d) through the key-frame times ``tk`` at ``times``; stop mode: also (segment, fraction)."""
        kfs = track.keyframes
        if mode is Interpolation.TCB:
            tcb = np.array([[k.tension, k.continuity, k.bias] for k in kfs])
            pos, _, _ = tcb_hermite(tk, values, tcb).evaluate(times)
            return pos, None
        d = np.diff(tk)
        ta = np.array([k.ease_in if k.ease_in is not None else dt / 3.0 for k, dt in zip(kfs[:-1], d, strict=True)])
        td = np.array([k.ease_out if k.ease_out is not None else dt / 3.0 for k, dt in zip(kfs[:-1], d, strict=True)])
        bad = np.flatnonzero(ta + td > d * (1 + 1e-12))
        if bad.size:
            i = int(bad[0])
            raise InvalidInput(
                f"{track.arm} key-frame {i}: ease_in + ease_out = {ta[i] + td[i]:g} s is longer than the segment "
                f"to the next key-frame ({d[i]:g} s)",
                field=f"{where}.keyframes.{i}.ease_in",
            )
        n = np.array([k.steepness for k in kfs[:-1]])
        pos, _, seg = stop_and_go(tk, values, times, ta, td, n)
        return pos, seg

    def plan(
        self, definition: TrajectoryDefinition, start: Mapping[str, tuple[FloatArray, FloatArray | None]] | None = None
    ) -> Plan:
        """Sample every track of ``definition`` (module docstring).

        start : arm -> (robot joints, instrument joints) where each arm stands, to pin sample 0 there;
                StateConflict naming the arm when its plan starts elsewhere.
        """
        duration = max(float(t.keyframes[-1].time) for t in definition.tracks)
        if duration <= 0.0:
            raise InvalidInput("the trajectory lasts no time: its last key-frame must be after 0 s", field="tracks")
        times = self.grid(duration)
        arms: list[ArmPlan] = []
        for a, track in enumerate(definition.tracks):
            where = f"tracks.{a}"
            tk = np.array([k.time for k in track.keyframes], dtype=np.float64)
            steps = np.diff(tk)
            if np.any(steps <= 0.0):
                i = int(np.argmax(steps <= 0.0)) + 1
                raise InvalidInput(
                    f"{track.arm} key-frame {i} at {tk[i]:g} s is not after key-frame {i - 1} at {tk[i - 1]:g} s",
                    field=f"{where}.keyframes.{i}.time",
                )
            if np.any(steps < self.period):
                i = int(np.argmax(steps < self.period)) + 1
                raise InvalidInput(
                    f"{track.arm} key-frames {i - 1} and {i} are {steps[i - 1] * 1e3:.2f} ms apart, less than one "
                    f"control period ({self.period * 1e3:g} ms)",
                    field=f"{where}.keyframes.{i}.time",
                )
            segment = np.clip(np.searchsorted(tk, times, side="right") - 1, 0, tk.shape[0] - 2)
            lim = self.arm_limits(track.arm, f"{where}.arm")
            if track.space is Space.POSE:
                first = None if start is None or track.arm not in start else start[track.arm][0]
                arms.append(self._plan_pose(definition.interpolation, track, tk, times, segment, lim, where, first))
            else:
                arms.append(self._plan_joints(definition.interpolation, track, tk, times, segment, lim, where))
        plan = Plan(self.period, times, duration, arms)
        if start is not None:
            self.pin(plan, start)
        return plan

    def _plan_pose(
        self,
        mode: Interpolation,
        track: ArmTrack,
        tk: FloatArray,
        times: FloatArray,
        segment: np.ndarray,
        lim: ArmLimits,
        where: str,
        first: FloatArray | None = None,
    ) -> ArmPlan:
        T, jaw, near = self._pose_keyframes(track, where, first)
        assert lim.kin is not None
        values = np.concatenate([T[:, :3, 3], jaw[:, None]], axis=1)
        pos, seg = self._interpolate(mode, track, tk, values, times, where)
        if mode is Interpolation.TCB:
            tcb = np.array([[k.tension, k.continuity, k.bias] for k in track.keyframes])
            R = orientation_tcb(tk, T[:, :3, :3], times, tcb)
        else:
            assert seg is not None
            R = orientation_stop_and_go(T[:, :3, :3], seg[:, 0], seg[:, 1])
        if self._straight(track.arm):
            R = _straight_along_shaft(R, pos[:, :3], lim.kin.port)
        jaw = pos[:, 3]
        if lim.instrument_limits is not None:
            # a closed gripper stays closed: the spline's overshoot past a jaw limit is cut off
            jaw = np.clip(jaw, lim.instrument_limits[3, 0], lim.instrument_limits[3, 1])
        poses = transform_from(R, pos[:, :3])
        # near: the key-frames' own solutions blended in joint space, for the branch and the wrap of each sample
        tt = np.clip(times, tk[0], tk[-1])
        frac = ((tt - tk[segment]) / (tk[segment + 1] - tk[segment]))[:, None]
        q_ref = near[segment] + frac * (near[segment + 1] - near[segment])
        sol = arm_joints_along_path(lim.kin, poses, q_ref)
        inst = sol.instrument.copy()
        inst[:, 3] = np.where(sol.valid, jaw, np.nan)  # the jaw opens about V: the pose does not depend on it
        # the roll continuous along the path: the trocar's roll is defined up to whole turns
        ok = sol.valid
        if ok.any():
            roll = inst[ok, 0]
            inst[ok, 0] = np.unwrap(roll)
        return ArmPlan(
            arm=track.arm,
            space=Space.POSE,
            keyframe_times=tk,
            q=sol.q,
            instrument=inst,
            tip=pos[:, :3],
            segment=segment,
            ik_status=sol.status,
        )

    def _plan_joints(
        self,
        mode: Interpolation,
        track: ArmTrack,
        tk: FloatArray,
        times: FloatArray,
        segment: np.ndarray,
        lim: ArmLimits,
        where: str,
    ) -> ArmPlan:
        Q, inst = self._joint_keyframes(track, where)
        values = Q if inst is None else np.concatenate([Q, inst], axis=1)
        pos, _ = self._interpolate(mode, track, tk, values, times, where)
        q = pos[:, :6].copy()
        instrument = None if inst is None else pos[:, 6:].copy()
        tip = None
        if lim.kin is not None:
            T_0_F = lim.kin.T_0_R @ pose_from_joints(lim.kin.robot, q)
            if instrument is not None:
                T = instrument_pose_from_arm_joints(lim.kin, q, instrument[:, 0], instrument[:, 1], instrument[:, 2])
                tip = np.asarray(T[:, :3, 3])
            else:
                tip = np.asarray(T_0_F[:, :3, 3])
        return ArmPlan(
            arm=track.arm,
            space=Space.JOINT,
            keyframe_times=tk,
            q=q,
            instrument=instrument,
            tip=tip,
            segment=segment,
            ik_status=None,
        )

    def pin(self, plan: Plan, start: Mapping[str, tuple[FloatArray, FloatArray | None]]) -> None:
        for arm in plan.arms:
            if arm.arm not in start:
                continue
            q0, inst0 = start[arm.arm]
            gap = float(np.max(np.abs(arm.q[0] - q0))) if np.all(np.isfinite(arm.q[0])) else math.inf
            if not gap <= START_TOLERANCE:
                raise StateConflict(
                    f"{arm.arm} stands {gap:.4g} rad from the trajectory's first key-frame; move it there first "
                    "(POST .../approach)",
                    field=f"{arm.arm}.start",
                )
            arm.q[0] = q0
            if arm.instrument is not None and inst0 is not None:
                igap = float(np.max(np.abs(arm.instrument[0] - inst0)))
                if not igap <= 1e-3:
                    raise StateConflict(
                        f"{arm.arm}'s instrument stands {igap:.4g} rad from the trajectory's first key-frame; "
                        "move it there first (POST .../approach)",
                        field=f"{arm.arm}.start",
                    )
                arm.instrument[0] = inst0


def _straight_along_shaft(R: FloatArray, tip: FloatArray, port: FloatArray) -> FloatArray:
    """Orientations (N, 3, 3) of a straight instrument: x_V along the shaft from the port to ``tip``, the roll
    about it (y_V) taken from the interpolated ``R`` projected onto the plane normal to the shaft."""
    x = tip - port
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = R[:, :, 1] - np.sum(R[:, :, 1] * x, axis=1, keepdims=True) * x
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    out: FloatArray = np.stack([x, y, np.cross(x, y)], axis=2)
    return out


def keyframe_from_posture(
    planner: CellPlanner, arm: str, q: FloatArray, instrument: FloatArray | None, time: float, space: Space
) -> Keyframe:
    """Teach-in: the key-frame at ``time`` of the arm's current posture, as the track's ``space`` wants it."""
    from shared.schemas.geometry import Pose

    lim = planner.arm_limits(arm)
    if space is Space.POSE:
        if lim.kin is None or instrument is None:
            raise InvalidInput(f"arm {arm} carries no instrument: its key-frames are joints", field="space")
        T = planner.tip_of(arm, q, instrument)
        return Keyframe(time=time, pose=Pose.from_matrix(T, frame="0", child=f"{arm}/tip"), jaw=float(instrument[3]))
    return Keyframe(
        time=time,
        joints=[float(x) for x in q],
        instrument=None if instrument is None else [float(x) for x in instrument],
    )
