"""Random commands through the gateway's REST API; what reaches the simulated controllers stays safe.

The simulated cell, the gateway and uvicorn run on an event loop in a thread
of their own; hypothesis drives them from the test thread with a plain
``httpx.Client``, so each example is a synchronous function and hypothesis
can shrink a failing command sequence. Commands: ``servo_jp`` and ``move_jp``
with small steps and huge jumps from the current setpoint, NaN, inf, huge
values, wrong lengths, strings, missing or extra fields, the colliding
posture of test_gateway.py and points on the way to it, and the state
commands, on two arms that can reach each other.

Properties:

(a) the API never answers 5xx;
(b) nothing that failed a check reaches a controller: every MOVE setpoint the
    simulated MELFA applied is finite and inside the cell file's joint limits,
    consecutive setpoints differ by at most the cell file's velocity limit
    times the 3 ms period, and no controller raised a joint-limit alarm.

The record of (b) is taken on the controller side of the wire: the
simulator's servo ``set_command`` is wrapped, so it sees exactly what the
MXT datagrams carried after decoding. The property can fail: sending
``limits[1, 1] + 0.01`` on J2 straight through a raw ``MelfaAdapter.write``
to the recorded controller puts a setpoint outside the limits into the
record (and the controller alarms), which ``assert_safe`` reports.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.device_sim.host import SimulatedCell
from services.device_sim.melfa import MelfaController, MelfaError
from services.device_sim.settings import DeviceSimSettings
from services.robot_gateway.main import create_app
from services.robot_gateway.settings import GatewaySettings
from shared.cell import CellConfig, arm_kinematics, home_postures, load_cell
from shared.kinematics.chain import arm_joints_from_instrument_pose, straight_instrument_pose

PERIOD = 0.003
ARMS = ("arm1", "arm2")
# Single precision on the MXT wire: a few ulps of a joint angle below pi.
WIRE = 1e-6
# A session's first setpoint may differ from the joints by this many cycles of motion at v_max.
FIRST_STEP_CYCLES = 10


class Recorder:
    """Every joint command one simulated controller applied, in order, with its step.

    A step is taken against the previous command of the same real-time
    session. The controller starts a session (RUN, SRVON, after an alarm or a
    servo-off) holding where its joints are, and the gateway's first setpoint
    of a session is where it last read them: the difference is the servo's
    motion between that reading and the start, not a commanded step. So the
    first command of a session is kept apart (``first_steps``) and held to a
    looser bound; a jump would still show there.
    """

    def __init__(self, ctl: MelfaController) -> None:
        self.received: list[np.ndarray] = []
        self.steps: list[np.ndarray] = []
        self.first_steps: list[np.ndarray] = []
        servo = ctl.servo
        original = servo.set_command
        original_reset = servo.reset
        fresh = [True]

        def set_command(q_cmd: np.ndarray) -> None:
            q = np.array(q_cmd, dtype=np.float64)
            self.received.append(q)
            (self.first_steps if fresh[0] else self.steps).append(np.abs(q - servo.command))
            fresh[0] = False
            original(q_cmd)

        def reset(q: np.ndarray | None = None) -> None:
            fresh[0] = True
            original_reset(q)

        servo.set_command = set_command  # type: ignore[method-assign]
        servo.reset = reset  # type: ignore[method-assign]


class Cell:
    """The simulated cell, the gateway and its API on a loop in a background thread."""

    def __init__(self, tmp_path: Path, nats_url: str) -> None:
        self.tmp_path = tmp_path
        self.nats_url = nats_url
        self.ready = threading.Event()
        self.error: BaseException | None = None
        self.url = ""
        self.sim: SimulatedCell | None = None
        self.recorders: dict[str, Recorder] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._main, name="gateway-under-fuzz", daemon=True)

    def start(self) -> None:
        self._thread.start()
        if not self.ready.wait(30.0) or self.error is not None:
            raise RuntimeError(f"the cell did not start: {self.error!r}")

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(30.0)
        assert not self._thread.is_alive(), "the gateway thread did not stop"

    def _main(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # reported to the test thread
            self.error = exc
            self.ready.set()

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        sim = SimulatedCell(load_cell("aramis"), DeviceSimSettings(data_dir=self.tmp_path), ephemeral=True)
        await sim.start()
        self.sim = sim
        try:
            for name, ctl in sim.controllers.items():
                assert isinstance(ctl, MelfaController)
                self.recorders[name] = Recorder(ctl)
            cfg = GatewaySettings(data_dir=self.tmp_path, nats_url=self.nats_url, robot_gateway_port=0)
            server = uvicorn.Server(
                uvicorn.Config(create_app(cfg, cell=sim.cell), host="127.0.0.1", port=0, log_level="warning")
            )
            task = asyncio.create_task(server.serve())
            while not server.started and not task.done():
                await asyncio.sleep(0.01)
            if task.done():
                task.result()
            self.url = f"http://127.0.0.1:{server.servers[0].sockets[0].getsockname()[1]}"
            self.ready.set()
            await self._stop.wait()
            server.should_exit = True
            await task
        finally:
            await sim.stop()


@pytest.fixture
def cell(tmp_path: Path, nats_url: str) -> Iterator[Cell]:
    c = Cell(tmp_path, nats_url)
    c.start()
    try:
        yield c
    finally:
        c.stop()


def colliding_arm1_posture(cell: CellConfig) -> np.ndarray:
    """arm1's joints with its instrument tip on arm2's tip at home (the two instruments cross)."""
    homes = home_postures(cell)
    k1, k2 = arm_kinematics(cell, "arm1"), arm_kinematics(cell, "arm2")
    T = straight_instrument_pose(k1)
    T[:3, 3] = straight_instrument_pose(k2)[:3, 3]
    return np.asarray(arm_joints_from_instrument_pose(k1, T, q_ref=homes["arm1"][0]).q)


FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 1e6, 0.0]),
)
# Steps from the current setpoint across scales: followed, too fast, beyond a limit.
STEP = st.one_of(st.floats(min_value=-3e-5, max_value=3e-5), st.floats(min_value=-10.0, max_value=10.0), st.just(0.0))

relative = st.fixed_dictionaries(
    {
        "kind": st.just("relative"),
        "arm": st.sampled_from(ARMS),
        "op": st.sampled_from(["servo_jp", "move_jp"]),
        "steps": st.lists(STEP, min_size=6, max_size=6),
    }
)
towards_collision = st.fixed_dictionaries(
    {
        "kind": st.just("towards_collision"),
        "op": st.sampled_from(["servo_jp", "move_jp"]),
        "fraction": st.floats(min_value=0.0, max_value=1.0),
    }
)
raw_body = st.one_of(
    st.fixed_dictionaries({"position": st.lists(FLOATS, min_size=0, max_size=9)}),
    st.fixed_dictionaries({"position": st.lists(st.one_of(FLOATS, st.text(max_size=3), st.none()), max_size=7)}),
    st.fixed_dictionaries({"position": st.one_of(st.text(max_size=5), st.integers(), st.none())}),
    st.fixed_dictionaries({"position": st.lists(FLOATS, min_size=6, max_size=6), "speed": FLOATS}),
    st.just({}),
    st.dictionaries(st.text(max_size=4), st.integers(), max_size=2),
)
absolute = st.fixed_dictionaries(
    {
        "kind": st.just("absolute"),
        "arm": st.sampled_from(ARMS),
        "op": st.sampled_from(["servo_jp", "move_jp"]),
        "body": raw_body,
    }
)
state = st.fixed_dictionaries(
    {
        "kind": st.just("state"),
        "arm": st.sampled_from(ARMS),
        "op": st.sampled_from(["enable", "enable", "home", "home", "hold", "pause", "resume", "disable", "reset"]),
    }
)
commands = st.lists(st.one_of(relative, towards_collision, absolute, state), min_size=1, max_size=8)


def assert_safe(cell_config: CellConfig, cell: Cell) -> None:
    """Property (b) over everything the controllers applied so far."""
    assert cell.sim is not None
    for name, rec in cell.recorders.items():
        arm = cell_config.arm(name)
        limits = np.asarray(arm.robot.joint_limits)
        step = np.asarray(arm.max_joint_velocity) * PERIOD
        received = list(rec.received)
        for i, q in enumerate(received):
            assert np.all(np.isfinite(q)), f"{name}: setpoint {i} not finite: {q}"
            assert np.all(q >= limits[:, 0] - WIRE) and np.all(q <= limits[:, 1] + WIRE), (
                f"{name}: setpoint {i} outside the joint limits: {q}"
            )
        if rec.steps:
            dq = np.asarray(rec.steps)
            worst = int(np.argmax(np.max(dq / step, axis=1)))
            assert np.all(dq <= step + WIRE), (
                f"{name}: a setpoint steps {dq[worst]} from the one before, beyond v_max dt {step}"
            )
        if rec.first_steps:
            # where the joints were read vs where they stood at the start: a few cycles of servo motion
            dq = np.asarray(rec.first_steps)
            assert np.all(dq <= FIRST_STEP_CYCLES * step + WIRE), (
                f"{name}: a session's first setpoint {np.max(dq, axis=0)} from the joints, a jump"
            )
        ctl = cell.sim.controllers[name]
        limit_alarms = [e for e in ctl.log.events("alarm") if e.message.startswith(str(int(MelfaError.JOINT_LIMIT)))]
        assert not limit_alarms, f"{name}: {limit_alarms}"


def test_random_commands_never_5xx_and_never_reach_a_controller_unchecked(cell: Cell) -> None:
    cell_config = load_cell("aramis")
    homes = home_postures(cell_config)
    collide = colliding_arm1_posture(cell_config)
    with httpx.Client(base_url=cell.url, timeout=10.0) as client:

        def recover() -> None:
            """Both arms ENABLED and homed, so that the commands reach the motion checks.

            The switch box reads as pressed until its first frames (and when a loaded host
            delays them past its timeout): wait for the release, then reset what it faulted.
            """
            deadline = time.monotonic() + 10.0
            while client.get("/api/switches").json()["emergency_stop"]:
                assert time.monotonic() < deadline, "the emergency stop stays pressed"
                time.sleep(0.01)
            for arm in ARMS:
                now = client.get(f"/api/arms/{arm}").json()
                if now["state"] == "FAULT":
                    client.post(f"/api/arms/{arm}/reset")
                if now["state"] == "PAUSED":
                    client.post(f"/api/arms/{arm}/resume")
                client.post(f"/api/arms/{arm}/enable")
                if not now["is_homed"]:
                    client.post(f"/api/arms/{arm}/home")
                    while client.get(f"/api/arms/{arm}").json()["is_busy"] and time.monotonic() < deadline:
                        time.sleep(0.01)

        def send(op: str, arm: str, body: Any) -> httpx.Response:
            # json.dumps writes NaN and Infinity as bare words, which the API's parser accepts.
            r = client.post(
                f"/api/arms/{arm}/{op}", content=json.dumps(body), headers={"content-type": "application/json"}
            )
            assert r.status_code < 500, f"{op} {arm} {body!r}: {r.status_code} {r.text}"
            if r.status_code < 300:
                # Property (c): an accepted joint command is finite and inside the cell file's limits
                # (a stream would otherwise head for it until the next example, unseen by (b)).
                q = np.asarray(body["position"], dtype=np.float64)
                limits = np.asarray(cell_config.arm(arm).robot.joint_limits)
                assert q.shape == (6,) and np.all(np.isfinite(q)), f"{op} {arm} accepted {body!r}"
                assert np.all(q >= limits[:, 0]) and np.all(q <= limits[:, 1]), f"{op} {arm} accepted {q}"
            return r

        @settings(
            max_examples=60,
            deadline=None,
            database=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
        )
        @given(commands)
        def run(sequence: list[dict[str, Any]]) -> None:
            recover()
            for cmd in sequence:
                kind = cmd["kind"]
                if kind == "state":
                    r = client.post(f"/api/arms/{cmd['arm']}/{cmd['op']}")
                    assert r.status_code < 500, f"{cmd}: {r.status_code} {r.text}"
                elif kind == "relative":
                    now = client.get(f"/api/arms/{cmd['arm']}").json()
                    q = np.asarray(now["setpoint_js"]) + np.asarray(cmd["steps"])
                    send(cmd["op"], cmd["arm"], {"position": q.tolist()})
                elif kind == "towards_collision":
                    h = homes["arm1"][0]
                    q = h + cmd["fraction"] * (collide - h)
                    send(cmd["op"], "arm1", {"position": q.tolist()})
                else:
                    send(cmd["op"], cmd["arm"], cmd["body"])
            assert_safe(cell_config, cell)

        run()
        for arm in ARMS:
            assert client.post(f"/api/arms/{arm}/hold").status_code < 500
    assert_safe(cell_config, cell)
    assert sum(len(r.received) for r in cell.recorders.values()) > 100, "the controllers received almost nothing"
