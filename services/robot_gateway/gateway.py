"""The gateway of one cell: every arm's runtime, the foot switches, the collision model and the bus (thesis 3.1).

:class:`Gateway` builds, from the cell configuration, one
:class:`~services.robot_gateway.arm.ArmRuntime` per manipulator with the
adapter its controller protocol names (``melfa-mxt``: MELFA MXT,
``kuka-rsi``: KUKA RSI; any other protocol, or every arm with
``simulation_only``: the "simulation only" robot of thesis 3.4.1, at the home
posture), the foot-switch box on the CAN bus and the whole-cell collision
model of thesis 3.2. ``start`` configures every device (the arms stay
DISABLED) and starts one control task per arm, a switch task and a publisher
task; ``stop`` brings every arm to a controlled stop, leaves the real-time
modes and shuts every interface down, so the service never exits with an arm
moving.

Choices the thesis and the issue leave open, and why:

* **One publisher task.** The control ticks never await: each tick appends
  its :class:`~shared.schemas.samples.ArmJointSample` data (and, when the
  operating state changed, the :class:`~shared.schemas.state.ArmState`) to an
  outbox, and one task turns them into messages and hands them to nats-py,
  whose ``publish`` only appends to the client's pending buffer. A bus that is
  slow or gone drops messages (counted in ``dropped``), never a tick; the
  outbox is bounded and drops the oldest first.
* **Samples go out every tick, in every state**: the recorder and the other
  services see a disabled arm standing as well as a moving one.
* **The emergency stop is edge triggered.** Its press stops every ENABLED or
  PAUSED arm (controlled stop) and puts each into FAULT once it stands still;
  a DISABLED arm is not moving and stays DISABLED. While it stays pressed
  ``enable`` and ``reset`` are refused. The switch adapter reports silence of
  the switch box as pressed (fail-safe; also before its first frame, at
  start), so a gateway whose switch box does not answer cannot move an arm;
  ``simulation_only`` has no switch box.
* **A controller that does not answer at start** faults its arm ("controller
  not reachable") instead of failing the service: the other arms stay
  usable, and ``reset`` tries the connection again.
* **Collision pairs are those of the arm that moves.** A check for one arm
  reports only pairs that involve one of its parts, so two other arms that
  already touch do not freeze the whole cell.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Sequence
from typing import Any, cast

import nats.errors
import numpy as np
from pydantic import BaseModel

from services.robot_gateway.adapters.base import SWITCH_NAMES, RobotInterface, Status
from services.robot_gateway.adapters.kuka import KukaRsiAdapter
from services.robot_gateway.adapters.melfa import MelfaAdapter
from services.robot_gateway.adapters.simulation import SimulationOnlyRobot
from services.robot_gateway.adapters.switches import CanSwitchAdapter
from services.robot_gateway.arm import ArmRuntime
from services.robot_gateway.core.checks import Rejection
from services.robot_gateway.settings import GatewaySettings
from shared import topics
from shared.bus import Bus
from shared.cell import ArmConfig, CellConfig, home_postures
from shared.collision.models import CellCollisionModel
from shared.errors import AramisError, HardwareError, NotFound
from shared.kinematics.transforms import FloatArray
from shared.schemas.samples import ArmJointSample, SwitchSample
from shared.schemas.state import ArmState

log = logging.getLogger("aramis.gateway")

#: Messages the outbox keeps while the publisher is behind (about 15 s of four arms at 3 ms).
OUTBOX_SIZE = 20_000
#: Time the path check of a move runs before it yields to the control ticks, s.
CHECK_SLICE = 0.001


class Gateway:
    """The robot gateway of ``cell`` (see the module docstring)."""

    def __init__(self, cell: CellConfig, settings: GatewaySettings, bus: Bus | None = None) -> None:
        self.cell = cell
        self.settings = settings
        self.bus = bus
        self.period = settings.robot_gateway_period
        self.collision_enabled = settings.robot_gateway_collision
        self.model = CellCollisionModel.from_cell(cell)
        homes = home_postures(cell)
        self.arms: dict[str, ArmRuntime] = {}
        for arm in cell.arms:
            if arm.name in homes:
                home: FloatArray | None = homes[arm.name][0]
                inst: FloatArray | None = homes[arm.name][1]
            else:
                home = None if arm.home is None else np.asarray(arm.home, dtype=np.float64)
                inst = None
            self.arms[arm.name] = ArmRuntime(
                arm,
                self._robot_adapter(arm, home),
                self,
                period=self.period,
                stream_timeout=settings.robot_gateway_stream_timeout,
                silent_cycles=settings.robot_gateway_silent_cycles,
                home=home,
                instrument_joints=inst,
            )
        self.switches: CanSwitchAdapter | None = None
        if not settings.robot_gateway_simulation_only:
            self.switches = CanSwitchAdapter.from_config("switches", cell.switches, cell.can)
        self.switch_states: dict[str, bool] = dict.fromkeys(SWITCH_NAMES, False)
        self.switch_status = Status.NO_REPLY
        self._switches_seen = False
        self.estop_pressed = False
        self.last_stop: str | None = None
        self._js_subjects = {name: topics.arm_measured_js(name) for name in self.arms}
        self._state_subjects = {name: topics.arm_state(name) for name in self.arms}
        self._outbox: deque[tuple[str, Any]] = deque(maxlen=OUTBOX_SIZE)
        self._wake = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        self.published = 0
        self.dropped = 0
        self.states: dict[str, ArmState] = {}

    def _robot_adapter(self, arm: ArmConfig, home: FloatArray | None) -> RobotInterface:
        protocol = arm.controller.protocol
        if not self.settings.robot_gateway_simulation_only:
            if protocol == "melfa-mxt":
                return MelfaAdapter.from_arm(arm)
            if protocol == "kuka-rsi":
                # joint_names is declared as a six-tuple there: the port's tuple[str, ...] in all but name.
                return cast(RobotInterface, KukaRsiAdapter.from_arm(arm))
        q0 = home if home is not None else np.zeros(6)
        return SimulationOnlyRobot(arm.name, q0)

    def arm(self, name: str) -> ArmRuntime:
        try:
            return self.arms[name]
        except KeyError:
            raise NotFound(f"no arm {name!r} (arms: {', '.join(self.arms)})", field="arm") from None

    # -- lifecycle -------------------------------------------------------------------------

    async def start(self) -> None:
        """Configure every device (arms stay DISABLED), then start the control, switch and publisher tasks."""
        await asyncio.gather(*(rt.configure() for rt in self.arms.values()))
        if self.switches is not None:
            try:
                await self.switches.configure()
                await self.switches.activate()
            except HardwareError as exc:
                log.error("foot switches not answering (%s): the emergency stop counts as pressed", exc)
        loop = asyncio.get_running_loop()
        for rt in self.arms.values():
            rt.start()
        if self.switches is not None:
            self._tasks.append(loop.create_task(self._run_switches(), name="switches"))
        if self.bus is not None:
            self._tasks.append(loop.create_task(self._run_publisher(), name="publisher"))

    async def stop(self) -> None:
        """Controlled stop of every arm, leave the real-time modes, shut every interface down."""
        results = await asyncio.gather(*(rt.close() for rt in self.arms.values()), return_exceptions=True)
        for name, result in zip(self.arms, results, strict=True):
            if isinstance(result, BaseException):
                log.error("%s: closing failed: %r", name, result)
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        if self.switches is not None:
            with contextlib.suppress(AramisError):
                await self.switches.shutdown()

    # -- what the arms ask of the cell ------------------------------------------------------

    def collides(self, arm: str, q: FloatArray) -> Rejection | None:
        """Whole-cell check of ``arm`` at ``q`` against the other arms' newest setpoints."""
        postures: dict[str, tuple[FloatArray, FloatArray | None]] = {
            name: (rt.q_set, rt.instrument_joints) for name, rt in self.arms.items()
        }
        postures[arm] = (q, self.arms[arm].instrument_joints)
        report = self.model.check(postures)
        if not report.collides:
            return None
        prefix = arm + "/"
        pairs = [p for p in report.pairs if p[0].startswith(prefix) or p[1].startswith(prefix)]
        if not pairs:
            return None
        a, b = pairs[0]
        more = f" (and {len(pairs) - 1} more pairs)" if len(pairs) > 1 else ""
        return Rejection("collision", f"{a} would hit {b}{more}", field="position")

    async def path_collides(self, arm: str, path: Sequence[FloatArray]) -> Rejection | None:
        """:meth:`collides` for each posture of ``path``, yielding to the control ticks every ~1 ms."""
        slice_start = time.perf_counter()
        for i, q in enumerate(path):
            rejection = self.collides(arm, q)
            if rejection is not None:
                return Rejection("collision", f"on the way to the target: {rejection.reason}", field="position")
            if time.perf_counter() - slice_start > CHECK_SLICE and i + 1 < len(path):
                await asyncio.sleep(0)
                slice_start = time.perf_counter()
        return None

    def stop_all(self, reason: str, *, fault: bool = False) -> None:
        """Controlled stop of every arm; with ``fault`` each goes to FAULT (``reason``) once it stands still."""
        log.warning("stopping all arms: %s", reason)
        self.last_stop = reason
        for rt in self.arms.values():
            rt.stop(fault=reason if fault else None)

    def emit_joints(self, arm: str, stamp: float, setpoint: FloatArray, measured: FloatArray) -> None:
        if self.bus is not None:
            self._outbox.append((arm, (stamp, setpoint, measured)))
            self._wake.set()

    def emit_state(self, state: ArmState) -> None:
        self.states[state.arm] = state
        if self.bus is not None:
            self._outbox.append((self._state_subjects[state.arm], state))
            self._wake.set()

    def _emit_switch(self, name: str, pressed: bool) -> None:
        if self.bus is not None:
            sample = SwitchSample(switch=name, stamp=time.time(), pressed=pressed)
            self._outbox.append((topics.switch_state(name), sample))
            self._wake.set()

    # -- tasks ------------------------------------------------------------------------------

    async def _run_switches(self) -> None:
        assert self.switches is not None
        loop = asyncio.get_running_loop()
        deadline = loop.time()
        while True:
            deadline += self.period
            await asyncio.sleep(max(deadline - loop.time(), 0.0))
            now = loop.time()
            if now - deadline > self.period:
                deadline = now
            try:
                self._switch_tick(now)
            except Exception:
                log.exception("switch tick failed")

    def _switch_tick(self, now: float) -> None:
        assert self.switches is not None
        reading = self.switches.read(now, self.period)
        self.switch_status = reading.status
        for name, pressed in reading.states.items():
            if pressed != self.switch_states.get(name) or not self._switches_seen:
                self.switch_states[name] = pressed
                self._emit_switch(name, pressed)
        self._switches_seen = True
        pressed = reading.states["emergency_stop"]
        if pressed and not self.estop_pressed:
            self.stop_all("emergency stop", fault=True)
        self.estop_pressed = pressed

    async def _run_publisher(self) -> None:
        assert self.bus is not None
        nc = self.bus.nc
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._outbox:
                key, item = self._outbox.popleft()
                if isinstance(item, BaseModel):
                    subject, model = key, item
                else:
                    stamp, setpoint, measured = item
                    subject = self._js_subjects[key]
                    model = ArmJointSample(arm=key, stamp=stamp, setpoint=setpoint.tolist(), measured=measured.tolist())
                try:
                    await nc.publish(subject, model.model_dump_json().encode())
                    self.published += 1
                except nats.errors.Error:
                    self.dropped += 1

    # -- state ------------------------------------------------------------------------------

    def switch_status_dict(self) -> dict[str, Any]:
        return {
            "states": dict(self.switch_states),
            "status": self.switch_status.name if self.switches is not None else "NOT_PRESENT",
            "emergency_stop": self.estop_pressed,
        }

    def status(self) -> dict[str, Any]:
        """The whole gateway for the API and the websocket (JSON-ready)."""
        return {
            "arms": [rt.status() for rt in self.arms.values()],
            "switches": self.switch_status_dict(),
            "collision": self.collision_enabled,
            "last_stop": self.last_stop,
        }
