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

Choices the thesis leaves open, and why:

* **The gateway publishes nothing itself.** It runs in the control process
  (:mod:`services.robot_gateway.control`), which has no bus: each tick appends
  its samples (arrays, and the :class:`~shared.schemas.state.ArmState` when the
  operating state changed) to a bounded outbox (oldest dropped first, counted in
  ``dropped``), which the control process sends to the API process in batches;
  there :mod:`services.robot_gateway.publisher` builds the messages and hands
  them to NATS. The quaternions, the pydantic validation and the JSON never cost
  a control tick, and a slow or absent bus is never the control process's wait.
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
* **Poses and forces go out every tick** as arrays in the outbox; the
  publisher turns them into :class:`~shared.schemas.samples.ArmPoseSample`
  and :class:`~shared.schemas.samples.ForceSample` messages, so the
  quaternions and the pydantic validation never cost a control tick.
* **Instrument joints in measured_js.** The six robot joints stay in
  ``setpoint`` / ``measured`` of :class:`~shared.schemas.samples.ArmJointSample`
  (and in ``measured_js`` of the REST state); the instrument's roll, wrist,
  yaw go in its ``instrument`` field and the jaw in ``jaw``, as the schema
  defines them, and the REST state shows them under ``instrument``.
* **Streamed commands** (``topics.arm_command(arm)``, bodies in
  :mod:`services.robot_gateway.commands`) are parsed and validated in the API
  process, which subscribes to them, and applied here like the REST ones
  (:meth:`Gateway.apply_stream`). A refused one has nobody to answer to: it is
  published on ``topics.arm_rejection(arm)`` as a
  :class:`~shared.schemas.state.CommandRejection` (``source="stream"``),
  counted in the arm's status (``counters.stream_rejections``,
  ``last_stream_rejection``) and logged (the first and then every 100th of
  an arm); a message that failed validation in the API process comes here as
  its rejection (:meth:`Gateway.stream_refused`) to be counted the same way.
  A setpoint of a running stream or move that fails a check in the tick goes
  out the same way with ``source="tick"``.
* **Tare** (``POST /api/forces/tare``, the ``tare`` foot switch on its
  press) resets the force offset of one arm or of every arm with a force
  sensor. For every arm it is all or nothing: if one instrument is touched,
  no offset changes (the operator presses again when nothing touches).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Sequence
from typing import Any, cast

import numpy as np
from pydantic import ValidationError

from services.robot_gateway.adapters.base import RobotInterface, Status
from services.robot_gateway.adapters.kuka import KukaRsiAdapter
from services.robot_gateway.adapters.melfa import MelfaAdapter
from services.robot_gateway.adapters.simulation import SimulationOnlyRobot
from services.robot_gateway.adapters.switches import CanSwitchAdapter
from services.robot_gateway.arm import ArmRuntime, SetpointRejected
from services.robot_gateway.commands import StreamCommandModel, StreamHold, StreamServoCp, StreamServoJp
from services.robot_gateway.instrument import InstrumentChannel
from services.robot_gateway.settings import GatewaySettings
from services.robot_gateway.status import GatewayStatus, SwitchesStatus
from services.robot_gateway.trajectory import Trajectories
from shared.cell import ArmConfig, CellConfig, arm_kinematics, home_postures
from shared.collision.checker import CellChecker
from shared.collision.models import CellCollisionModel
from shared.errors import AramisError, HardwareError, InvalidInput, NotFound, StateConflict
from shared.kinematics.transforms import FloatArray
from shared.safety.checks import Rejection
from shared.schemas.samples import SwitchSample
from shared.schemas.state import ArmState, CommandRejection
from shared.wire.can_frames import SWITCH_NAMES

log = logging.getLogger("aramis.gateway")

#: Messages the outbox keeps while nobody takes them (about 15 s of four arms at 3 ms).
OUTBOX_SIZE = 20_000
#: Time the path check of a move runs before it yields to the control ticks, s.
CHECK_SLICE = 0.001

#: The emergency stop the switch box's status stands for: the fail-safe names why it counts as pressed.
_ESTOP_REASONS = {
    Status.NO_REPLY: "emergency stop (the foot-switch box is silent)",
    Status.DISCONNECTED: "emergency stop (the foot-switch box's CAN bus is off)",
    Status.NOT_ACTIVE: "emergency stop (the foot-switch box is not configured)",
}

#: What the outbox holds: the kind of message (a key of ``publisher.BUILDERS``) and its parts.
Sample = tuple[str, tuple[Any, ...]]


def stream_rejection(arm: str, exc: AramisError | ValidationError) -> CommandRejection:
    """The message that tells the bus why a streamed command of ``arm`` was refused."""
    if isinstance(exc, ValidationError):
        first = exc.errors()[0]
        field = ".".join(str(part) for part in first["loc"]) or None
        return CommandRejection(
            arm=arm,
            stamp=time.time(),
            source="stream",
            code="invalid",
            reason=f"invalid message: {first['msg']}",
            field=field,
        )
    if isinstance(exc, SetpointRejected):
        return CommandRejection.model_validate(
            {"arm": arm, "stamp": time.time(), "source": "stream", **exc.rejection.to_dict()}
        )
    return CommandRejection(
        arm=arm, stamp=time.time(), source="stream", code=exc.code, reason=exc.message, field=exc.field
    )


class Gateway:
    """The robot gateway of ``cell`` (see the module docstring)."""

    def __init__(self, cell: CellConfig, settings: GatewaySettings) -> None:
        self.cell = cell
        self.settings = settings
        self.period = settings.robot_gateway_period
        self.collision_enabled = settings.robot_gateway_collision
        self.model = CellCollisionModel.from_cell(cell)
        self.checker = CellChecker(self.model)
        self._check_q = np.zeros((len(self.checker.arm_names), 6))
        self._check_inst = np.zeros((len(self.checker.arm_names), 2))
        homes = home_postures(cell)
        self.arms: dict[str, ArmRuntime] = {}
        for arm in cell.arms:
            if arm.name in homes:
                home: FloatArray | None = homes[arm.name][0]
                inst: FloatArray | None = homes[arm.name][1]
            else:
                home = None if arm.home is None else np.asarray(arm.home, dtype=np.float64)
                inst = None
            channel = None
            if arm.instrument is not None and arm.port is not None:
                channel = InstrumentChannel(
                    arm,
                    arm_kinematics(cell, arm.name),
                    cell.can,
                    joints0=inst if inst is not None else np.zeros(4),
                    period=self.period,
                    silent_cycles=settings.robot_gateway_silent_cycles,
                    tare_max_force=settings.robot_gateway_tare_max_force,
                    simulation_only=settings.robot_gateway_simulation_only,
                )
            self.arms[arm.name] = ArmRuntime(
                arm,
                self._robot_adapter(arm, home),
                self,
                period=self.period,
                stream_timeout=settings.robot_gateway_stream_timeout,
                silent_cycles=settings.robot_gateway_silent_cycles,
                home=home,
                instrument_joints=inst,
                channel=channel,
            )
        self.switches: CanSwitchAdapter | None = None
        if not settings.robot_gateway_simulation_only:
            self.switches = CanSwitchAdapter.from_config("switches", cell.switches, cell.can)
        self.switch_states: dict[str, bool] = dict.fromkeys(SWITCH_NAMES, False)
        self.switch_status = Status.NO_REPLY
        self._switches_seen = False
        self._tare_pressed = False
        self.estop_pressed = False
        self.last_stop: str | None = None
        self.last_tare: str | None = None
        self._outbox: deque[Sample] = deque(maxlen=OUTBOX_SIZE)
        self._tasks: list[asyncio.Task[None]] = []
        self.dropped = 0  # samples the outbox lost while nobody took them
        self.states: dict[str, ArmState] = {}
        self.trajectories = Trajectories(self)  # planned multi-arm trajectories (services.robot_gateway.trajectory)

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
        """Whole-cell check of ``arm`` at ``q`` against the other arms' newest setpoints.

        Only the pairs with a part of ``arm`` are tested (:class:`~shared.collision.checker.CellChecker`):
        the other arms' pairs among themselves were tested with their own setpoints.
        """
        Q, I = self._check_q, self._check_inst
        names = self.checker.arm_names
        for k, name in enumerate(names):
            rt = self.arms[name]
            Q[k] = q if name == arm else rt.q_set
            inst = rt.instrument_joints
            if inst is not None:
                I[k] = inst[:2]
        pairs = self.checker.check(Q, I, names.index(arm))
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
            rt.stop(fault=reason if fault else None, why=reason)

    def _emit(self, kind: str, args: tuple[Any, ...]) -> None:
        if len(self._outbox) == OUTBOX_SIZE:
            self.dropped += 1
        self._outbox.append((kind, args))

    def emit_joints(
        self,
        arm: str,
        stamp: float,
        setpoint: FloatArray,
        measured: FloatArray,
        instrument: FloatArray | None = None,
        tick: int | None = None,
    ) -> None:
        self._emit("js", (arm, stamp, setpoint, measured, instrument, tick))

    def emit_pose(self, arm: str, stamp: float, T_0_V: FloatArray, T_0_F: FloatArray) -> None:
        self._emit("cp", (arm, stamp, T_0_V, T_0_F))

    def emit_forces(self, arm: str, stamps: FloatArray, forces: FloatArray) -> None:
        self._emit("cf", (arm, stamps, forces))

    def emit_state(self, state: ArmState) -> None:
        self.states[state.arm] = state
        self._emit("state", (state,))

    def emit_rejection(self, rejection: CommandRejection) -> None:
        self._emit("rejection", (rejection,))

    def _emit_switch(self, name: str, pressed: bool) -> None:
        self._emit("switch", (SwitchSample(switch=name, stamp=time.time(), pressed=pressed),))

    def take_samples(self) -> list[Sample]:
        """Every message the outbox holds, oldest first; the outbox is empty afterwards."""
        out = list(self._outbox)
        self._outbox.clear()
        return out

    # -- tasks ------------------------------------------------------------------------------

    async def _run_switches(self) -> None:
        assert self.switches is not None
        deadline = time.monotonic()  # the arms' clock (ArmRuntime.run)
        while True:
            deadline += self.period
            await asyncio.sleep(max(deadline - time.monotonic(), 0.0))
            now = time.monotonic()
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
            self.stop_all(_ESTOP_REASONS.get(reading.status, "emergency stop"), fault=True)
        self.estop_pressed = pressed
        tare = reading.states.get("tare", False)
        if tare and not self._tare_pressed:
            try:
                self.tare(None)
            except AramisError as exc:
                self.last_tare = f"refused: {exc.message}"
                log.warning("tare foot switch: %s", exc.message)
        self._tare_pressed = tare

    # -- streamed commands and tare ---------------------------------------------------------

    async def apply_stream(self, arm: str, command: StreamCommandModel) -> None:
        """Apply one validated message of ``topics.arm_command(arm)``; a refusal goes out on the bus."""
        rt = self.arm(arm)
        try:
            if isinstance(command, StreamServoJp):
                await rt.servo_jp(command.position)
            elif isinstance(command, StreamServoCp):
                await rt.servo_cp(command.matrix(), jaw=command.jaw)
            elif isinstance(command, StreamHold):
                await rt.hold()
        except AramisError as exc:
            self.stream_refused(arm, stream_rejection(arm, exc))

    def stream_refused(self, arm: str, rejection: CommandRejection) -> None:
        """Count, keep, log and publish the refusal of a streamed command of ``arm``."""
        rt = self.arm(arm)
        rt.stream_rejections += 1
        self.emit_rejection(rejection)
        rt.last_stream_rejection = rejection.reason
        if rt.stream_rejections % 100 == 1:
            log.warning("%s: streamed command refused (%d so far): %s", arm, rt.stream_rejections, rejection.reason)

    def tare(self, arm: str | None) -> list[dict[str, Any]]:
        """Reset the force offset of ``arm`` (every arm with a force sensor if None); StateConflict if refused."""
        if arm is not None:
            rt = self.arm(arm)
            if rt.channel is None or rt.channel.sensor is None:
                raise InvalidInput(f"arm {arm} has no force sensor", field="arm")
            targets = [rt]
        else:
            targets = [rt for rt in self.arms.values() if rt.channel is not None and rt.channel.force is not None]
            if not targets:
                raise StateConflict("no arm has a force sensor", field="arm")
        offsets = []
        for rt in targets:
            assert rt.channel is not None
            offsets.append(rt.channel.tare_candidate())
        out = []
        for rt, offset in zip(targets, offsets, strict=True):
            assert rt.channel is not None
            rt.channel.tare = offset
            out.append({"arm": rt.name, "tare": offset.tolist()})
        self.last_tare = "ok: " + ", ".join(rt.name for rt in targets)
        log.info("force offsets reset: %s", ", ".join(f"{o['arm']} {o['tare']}" for o in out))
        return out

    # -- state ------------------------------------------------------------------------------

    def switches_status(self) -> SwitchesStatus:
        return SwitchesStatus(
            states=dict(self.switch_states),
            status=self.switch_status.name if self.switches is not None else "NOT_PRESENT",
            emergency_stop=self.estop_pressed,
        )

    def status(self) -> GatewayStatus:
        """The whole gateway for the API and the websocket (:mod:`services.robot_gateway.status`)."""
        return GatewayStatus(
            arms=[rt.status() for rt in self.arms.values()],
            switches=self.switches_status(),
            collision=self.collision_enabled,
            last_stop=self.last_stop,
            last_tare=self.last_tare,
        )
