"""A stand-in for what the gateway and haptics publish, at the cell's rates (thesis 2.2, 3.4.1, 3.5).

The recorder's crash test and ``aramis bench recording`` need the traffic of
a whole cell, masters included, without starting the simulated cell, the
gateway or a haptics service (which is not built yet). This module emits the
messages those publish, on the same subjects (:mod:`shared.topics`) and with
the same payloads (:mod:`shared.schemas.samples`):

* every arm at the controller rate (``arm_period``, default 3.5 ms, the fast
  MELFA cycle; thesis 3.5): one :class:`ArmJointSample` and one
  :class:`ArmPoseSample` per cycle, plus one :class:`ForceSample` with the
  amplifier readings of that cycle at ``force_rate`` (1220 values/s, the
  GSV3CAN amplifier of thesis 2.2; a reading is taken as a full force vector,
  which over-counts a two-axis amplifier);
* every master at 1 kHz: a :class:`MasterPoseSample` and, with
  ``master_forces``, the :class:`MasterForceSample` rendered on it;
* gripper and foot-switch changes every few seconds, and one
  :class:`ArmState` per arm at the start.

The motion is smooth and seeded (sines of random phase, rotations about a
fixed axis per source), so compression and decimation see realistic data and
a run is reproducible. ``stamps`` of every sample are unique per stream,
which is what the crash test counts.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel

from shared import topics
from shared.bus import Bus
from shared.schemas.geometry import Pose
from shared.schemas.samples import (
    ArmJointSample,
    ArmPoseSample,
    ForceSample,
    GripperSample,
    MasterForceSample,
    MasterPoseSample,
    SwitchSample,
)
from shared.schemas.state import ArmState, OperatingState
from shared.store.streams import stream_of_subject

ARM_PERIOD = 0.0035  # s, MELFA fast cycle (thesis 3.5)
MASTER_RATE = 1000.0  # Hz, PHANToM acquisition (thesis 3.4.1)
FORCE_RATE = 1220.0  # values/s of a GSV3CAN amplifier (thesis 2.2)


@dataclass(frozen=True)
class CellFeed:
    """Sources and rates of the full cell: four arms, two masters, four amplifiers, two foot switches."""

    arms: tuple[str, ...] = ("arm1", "arm2", "arm3", "arm4")
    masters: tuple[str, ...] = ("right", "left")
    switches: tuple[str, ...] = ("start_stop", "clutch")
    arm_period: float = ARM_PERIOD
    master_rate: float = MASTER_RATE
    force_rate: float = FORCE_RATE
    master_forces: bool = True
    gripper_period: float = 2.0
    switch_period: float = 5.0


@dataclass(frozen=True)
class FeedMessage:
    """One message: where it goes, its JSON, and the stream and stamps of the samples it carries."""

    t: float
    subject: str
    payload: bytes
    stream: str
    stamps: tuple[float, ...]


def _quat(axis: np.ndarray, angle: float) -> list[float]:
    s = math.sin(angle / 2)
    return [math.cos(angle / 2), float(axis[0] * s), float(axis[1] * s), float(axis[2] * s)]


def _message(t: float, subject: str, model: BaseModel, stamps: Sequence[float]) -> FeedMessage:
    found = stream_of_subject(subject)
    assert found is not None, subject
    return FeedMessage(t, subject, model.model_dump_json().encode(), found[0], tuple(stamps))


def cell_messages(
    duration: float, *, feed: CellFeed | None = None, start: float | None = None, seed: int = 0
) -> Iterator[FeedMessage]:
    """The messages of ``duration`` seconds of the cell from ``start`` (default now), in time order."""
    cfg = feed or CellFeed()
    t_start = time.time() if start is None else start
    rng = np.random.default_rng(seed)
    events: list[tuple[float, int, str, str, int]] = []  # t, tie-break, kind, source, index
    order = 0

    def add(t: float, kind: str, source: str, index: int) -> None:
        nonlocal order
        events.append((t, order, kind, source, index))
        order += 1

    n_arm = int(duration / cfg.arm_period)
    n_master = int(duration * cfg.master_rate)
    for name in cfg.arms:
        add(0.0, "state", name, 0)
        for k in range(n_arm):
            add(k * cfg.arm_period, "arm", name, k)
        for k in range(1, int(duration / cfg.gripper_period) + 1):
            add(k * cfg.gripper_period - 1e-4, "gripper", name, k)
    for name in cfg.masters:
        for k in range(n_master):
            add(k / cfg.master_rate, "master", name, k)
    for name in cfg.switches:
        for k in range(1, int(duration / cfg.switch_period) + 1):
            add(k * cfg.switch_period - 2e-4, "switch", name, k)
    events.sort()

    phase = {name: rng.uniform(0, 2 * np.pi, size=8) for name in (*cfg.arms, *cfg.masters)}
    axis = {}
    for name in (*cfg.arms, *cfg.masters):
        a = rng.normal(size=3)
        axis[name] = a / np.linalg.norm(a)
    q_home = np.array([0.0, 0.3, 1.2, 0.0, 0.8, 0.0])
    force_dt = 1.0 / cfg.force_rate

    for rel, _, kind, name, k in events:
        t = t_start + rel
        if kind == "arm":
            ph = phase[name]
            q = [float(q_home[i] + 0.2 * math.sin(2 * math.pi * 0.3 * rel + ph[i])) for i in range(6)]
            measured = [v - 0.001 for v in q]
            instrument = [0.5 * math.sin(rel + ph[6]), 0.3 * math.sin(0.7 * rel + ph[7]), 0.1 * math.cos(rel)]
            jaw = 0.4 + 0.3 * math.sin(0.5 * rel)
            yield _message(
                t,
                topics.arm_measured_js(name),
                ArmJointSample(arm=name, stamp=t, setpoint=q, measured=measured, instrument=instrument, jaw=jaw),
                [t],
            )
            angle = 0.5 * math.sin(0.4 * rel + ph[0])
            tip = Pose(
                frame="0",
                child=f"{name}/tip",
                position=[0.05 * math.sin(rel + ph[1]), 1.0 + 0.02 * math.cos(rel), 0.03 * math.sin(0.5 * rel)],
                orientation=_quat(axis[name], angle),
            )
            flange = Pose(
                frame="0",
                child=f"{name}/flange",
                position=[0.3 + 0.05 * math.sin(rel + ph[1]), 1.5, 0.2 * math.cos(0.5 * rel)],
                orientation=_quat(axis[name], angle + 0.1),
            )
            yield _message(
                t, topics.arm_measured_cp(name), ArmPoseSample(arm=name, stamp=t, tip=tip, flange=flange), [t]
            )
            # the amplifier readings that fell into this control cycle
            lo = math.ceil(k * cfg.arm_period / force_dt - 1e-9)
            hi = math.ceil((k + 1) * cfg.arm_period / force_dt - 1e-9)
            if hi > lo:
                stamps = [t_start + j * force_dt for j in range(lo, hi)]
                force = [
                    [0.5 * math.sin(3 * (s - t_start) + ph[2]), 0.4 * math.cos(2 * (s - t_start)), 0.1] for s in stamps
                ]
                yield _message(
                    t, topics.arm_measured_cf(name), ForceSample(arm=name, stamps=stamps, force=force), stamps
                )
        elif kind == "master":
            ph = phase[name]
            pose = Pose(
                frame="0",
                child=f"{name}/stylus",
                position=[0.04 * math.sin(rel + ph[3]), 0.93 + 0.02 * math.sin(0.8 * rel), 0.05 * math.cos(rel)],
                orientation=_quat(axis[name], 0.6 * math.sin(0.5 * rel + ph[4])),
            )
            yield _message(
                t,
                topics.master_pose(name),
                MasterPoseSample(master=name, stamp=t, pose=pose, button=(k // 1500) % 2 == 1),
                [t],
            )
            if cfg.master_forces:
                f = [0.2 * math.sin(2 * rel + ph[5]), 0.1 * math.cos(rel), 0.0]
                yield _message(t, topics.master_force(name), MasterForceSample(master=name, stamp=t, force=f), [t])
        elif kind == "gripper":
            yield _message(t, topics.arm_gripper(name), GripperSample(arm=name, stamp=t, closed=k % 2 == 1), [t])
        elif kind == "switch":
            yield _message(t, topics.switch_state(name), SwitchSample(switch=name, stamp=t, pressed=k % 2 == 1), [t])
        else:
            yield _message(
                t,
                topics.arm_state(name),
                ArmState(arm=name, state=OperatingState.ENABLED, is_homed=True, stamp=t),
                [t],
            )


async def publish(bus: Bus, messages: Sequence[FeedMessage], *, realtime: bool = False, chunk: int = 2000) -> None:
    """Publish ``messages`` on plain NATS, as the gateway does; ``realtime`` paces them by their time stamps.

    Ends with a barrier, so the server has every message when it returns.
    """
    if not messages:
        return
    t0_wall = time.monotonic()
    t0 = messages[0].t
    nc = bus.nc
    for i, m in enumerate(messages):
        await nc.publish(m.subject, m.payload)
        if realtime:
            ahead = (m.t - t0) - (time.monotonic() - t0_wall)
            if ahead > 0.002:
                await asyncio.sleep(ahead)
        elif i % chunk == chunk - 1:
            await nc.flush()  # bounds the client's pending buffer
    await bus.barrier(timeout=10.0)
