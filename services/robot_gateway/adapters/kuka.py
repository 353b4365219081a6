"""The KUKA KR C adapter: Robot Sensor Interface axis corrections (EndoPAR cell, thesis 2.2).

The thesis drove its KUKA arms through a serial server polled every 20 ms
(thesis 3.1.1); current KUKA controllers offer the Robot Sensor Interface
(RSI), which this adapter speaks (:mod:`shared.wire.rsi`). The adapter is the
*sensor* of RSI: it binds a UDP port, the controller sends it a state
datagram every interpolation cycle (4 ms) and expects, before the next
cycle, a correction datagram that echoes the datagram's ``IPOC``.

The gateway's control loop and the controller run on different clocks (a
3 ms write cadence against a 4 ms RSI cycle), so the two are decoupled:
``write`` only stores the newest setpoint, and the datagram callback answers
every state datagram at once with that setpoint, converted to the absolute
axis correction ``AK = q_set - q_ref`` in degrees, where ``q_ref`` are the
axes of the first state datagram after ``RSI_ON`` (the controller's
reference). Before the first ``write`` the setpoint is ``q_ref``: the robot
holds still.

Choices:

* The adapter binds its own UDP port (the cell's ``controller.host`` /
  ``port``; port 0 picks a free one, see :attr:`KukaRsiAdapter.sensor_address`)
  and tells the controller where it listens with the program server's
  ``SENSOR <ip> <port>`` command during ``configure``. A real KR C reads this
  from the RSI ETHERNET object's configuration file; sending it keeps one
  source of truth (the cell file) and makes ephemeral ports work in tests.
* The program server (TCP, one ASCII line per command, see
  :mod:`services.device_sim.kuka`) starts and stops RSI. Its unsolicited
  ``EVENT stopped <reason>`` line latches the alarm: ``read`` reports
  ``FAULT`` with the reason and the interface drops to ``INACTIVE`` until
  :meth:`KukaRsiAdapter.reset_fault`. A closed program connection (controller
  reboot, pulled cable) is ``DISCONNECTED`` and the interface falls back to
  ``UNCONFIGURED``; ``configure`` and ``activate`` bring it back.
* State datagrams are accepted from any address and answered to the address
  they came from, as RSI sensors do; malformed ones are counted in
  ``rejected`` and left unanswered (the controller counts them late).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from typing import Any

import numpy as np

from services.robot_gateway.adapters.base import JointReading, Lifecycle, Status
from shared.cell import ArmConfig
from shared.errors import CommsTimeout, ConfigError, DeviceFault, HardwareError, StateConflict
from shared.kinematics.transforms import FloatArray
from shared.wire.rsi import AXES, SenCorrection, decode_state, encode_correction

_WILDCARD_HOSTS = {"", "0.0.0.0"}


class _SensorSocket(asyncio.DatagramProtocol):
    def __init__(self, owner: KukaRsiAdapter) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.owner._on_state(data, addr)


class KukaRsiAdapter:
    """:class:`~services.robot_gateway.adapters.base.RobotInterface` for a KR C with RSI."""

    def __init__(
        self,
        name: str,
        *,
        program_port: int,
        program_host: str = "127.0.0.1",
        sensor_host: str = "127.0.0.1",
        sensor_port: int = 0,
        joint_names: tuple[str, ...] = AXES,
        timeout: float = 1.0,
    ) -> None:
        if len(joint_names) != 6:
            raise ConfigError(f"a KUKA arm has 6 axes, got {len(joint_names)} joint names", field="joint_names")
        self.name = name
        self.joint_names = joint_names
        self.timeout = timeout
        self._program = (program_host, int(program_port))
        self._sensor_bind = (sensor_host, int(sensor_port))
        self._lifecycle = Lifecycle.UNCONFIGURED
        self._reading = JointReading(position=np.zeros(6))
        self._fresh = False
        self._setpoint = np.zeros(6)
        self._q_ref: FloatArray | None = None
        self._session = False  # RSI was switched on by us: answer every state datagram
        self._first = asyncio.Event()
        self._alarm: str | None = None
        self._lost = False  # the program connection closed under us
        self._udp: asyncio.DatagramTransport | None = None
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._reader_task: asyncio.Task[None] | None = None
        self._replies: asyncio.Queue[str | None] = asyncio.Queue()
        self._lock = asyncio.Lock()
        self.replies_sent = 0
        self.rejected = 0  # state datagrams that did not parse

    @classmethod
    def from_arm(cls, arm: ArmConfig, **overrides: Any) -> KukaRsiAdapter:
        """The adapter of one arm: listen on ``controller.host:port``, program server at ``program_port``."""
        c = arm.controller
        if c.protocol != "kuka-rsi" or c.program_port is None:
            raise ConfigError(f"arm {arm.name!r} needs a kuka-rsi controller with a program_port", field="controller")
        kwargs: dict[str, Any] = {
            "program_host": c.host,
            "program_port": c.program_port,
            "sensor_host": c.host,
            "sensor_port": c.port,
        }
        kwargs.update(overrides)
        return cls(arm.name, **kwargs)

    # ------------------------------------------------------------------ properties

    @property
    def lifecycle(self) -> Lifecycle:
        return self._lifecycle

    @property
    def sensor_address(self) -> tuple[str, int] | None:
        """Where the adapter listens for state datagrams (bound in :meth:`configure`)."""
        if self._udp is None:
            return None
        host, port = self._udp.get_extra_info("sockname")[:2]
        return (str(host), int(port))

    @property
    def alarm(self) -> str | None:
        return self._alarm

    # ------------------------------------------------------------------ lifecycle

    async def configure(self) -> None:
        """Bind the sensor port, connect to the program server, check STATE, tell it where to stream."""
        if self._lifecycle is Lifecycle.FINALIZED:
            raise StateConflict(f"{self.name}: the interface was shut down", field="lifecycle")
        if self._lifecycle is Lifecycle.ACTIVE:
            raise StateConflict(f"{self.name}: configure needs UNCONFIGURED or INACTIVE, is ACTIVE", field="lifecycle")
        if self._lifecycle is Lifecycle.INACTIVE and self._writer is not None:
            return
        loop = asyncio.get_running_loop()
        if self._udp is None:
            try:
                self._udp, _ = await loop.create_datagram_endpoint(
                    lambda: _SensorSocket(self), local_addr=self._sensor_bind
                )
            except OSError as exc:
                raise HardwareError(f"{self.name}: cannot bind the RSI port {self._sensor_bind}: {exc}") from exc
        await self._connect()
        state, fields = await self._state()
        if state == "running":
            # Left running by an earlier session: start from a clean INACTIVE.
            await self._command("RSI_OFF")
        self._alarm = fields.get("alarm") if state == "stopped" else None
        sensor = self.sensor_address
        assert sensor is not None and self._writer is not None
        host = sensor[0]
        if host in _WILDCARD_HOSTS:
            host = str(self._writer.get_extra_info("sockname")[0])
        await self._command(f"SENSOR {host} {sensor[1]}")
        self._lost = False
        self._lifecycle = Lifecycle.INACTIVE

    async def activate(self) -> None:
        """RSI_ON, then wait for the first state datagram; its axes become the correction reference."""
        if self._lifecycle is not Lifecycle.INACTIVE:
            raise StateConflict(f"{self.name}: activate needs INACTIVE, is {self._lifecycle}", field="lifecycle")
        if self._alarm is not None:
            raise StateConflict(f"{self.name}: controller stopped ({self._alarm}); reset_fault first", field="alarm")
        self._q_ref = None
        self._first.clear()
        self._session = True
        try:
            await self._command("RSI_ON")
            async with asyncio.timeout(self.timeout):
                await self._first.wait()
        except TimeoutError as exc:
            with contextlib.suppress(HardwareError):
                await self._end_session()
            raise CommsTimeout(f"{self.name}: no RSI state datagram within {self.timeout} s of RSI_ON") from exc
        except BaseException:
            self._session = False
            raise
        self._fresh = False
        # the first datagram answered RSI_ON: silence counts from here, not from before the fault
        self._reading.missed = 0
        self._lifecycle = Lifecycle.ACTIVE

    async def deactivate(self) -> None:
        """RSI_OFF: the robot stops where it is."""
        if self._lifecycle is Lifecycle.ACTIVE:
            self._lifecycle = Lifecycle.INACTIVE
        await self._end_session()

    async def shutdown(self) -> None:
        if self._lifecycle is Lifecycle.FINALIZED:
            return
        with contextlib.suppress(HardwareError):
            await self.deactivate()
        await self._disconnect()
        if self._udp is not None:
            self._udp.close()
            self._udp = None
        self._lifecycle = Lifecycle.FINALIZED

    async def reset_fault(self) -> None:
        """Acknowledge an RSI stop on the controller (RESET); leaves the interface INACTIVE."""
        if self._writer is None:
            raise StateConflict(f"{self.name}: not connected; configure first", field="lifecycle")
        await self._command("RESET")
        self._alarm = None
        if self._lifecycle is Lifecycle.ACTIVE:
            self._lifecycle = Lifecycle.INACTIVE
        await self._end_session()

    async def _end_session(self) -> None:
        was_on = self._session
        self._session = False
        self._q_ref = None
        if was_on and self._writer is not None:
            await self._command("RSI_OFF")

    # ------------------------------------------------------------------ loop contract

    def read(self, t: float, dt: float) -> JointReading:
        r = self._reading
        r.fresh = self._fresh
        self._fresh = False
        r.missed = 0 if r.fresh else r.missed + 1
        r.alarm = self._alarm
        if self._lost:
            r.status = Status.DISCONNECTED
        elif self._alarm is not None:
            r.status = Status.FAULT
        elif self._lifecycle is not Lifecycle.ACTIVE:
            r.status = Status.NOT_ACTIVE
        else:
            r.status = Status.OK if r.fresh else Status.NO_REPLY
        return r

    def write(self, t: float, dt: float, q: FloatArray) -> Status:
        """Store the setpoint (rad); the next state datagram is answered with it."""
        if self._lost:
            return Status.DISCONNECTED
        if self._lifecycle is not Lifecycle.ACTIVE:
            return Status.NOT_ACTIVE
        if not isinstance(q, np.ndarray) or q.shape != (6,) or not np.all(np.isfinite(q)):
            return Status.INVALID
        self._setpoint[:] = q
        return Status.OK

    # ------------------------------------------------------------------ RSI datagrams

    def _on_state(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        try:
            state = decode_state(data)
        except ValueError:
            self.rejected += 1
            return
        r = self._reading
        for i in range(6):
            r.position[i] = math.radians(state.axes[i])
        r.stamp = time.monotonic()
        r.counter = state.ipoc
        self._fresh = True
        if not self._session or self._udp is None:
            return
        if self._q_ref is None:
            self._q_ref = r.position.copy()
            self._setpoint[:] = self._q_ref
            self._first.set()
        ak = np.degrees(self._setpoint - self._q_ref)
        self._udp.sendto(encode_correction(SenCorrection(state.ipoc, tuple(ak.tolist()))), addr)
        self.replies_sent += 1

    # ------------------------------------------------------------------ program server

    async def _connect(self) -> None:
        await self._disconnect()
        try:
            async with asyncio.timeout(self.timeout):
                reader, writer = await asyncio.open_connection(*self._program)
        except TimeoutError as exc:
            raise CommsTimeout(f"{self.name}: program server {self._program} did not answer") from exc
        except OSError as exc:
            raise HardwareError(f"{self.name}: cannot reach the program server {self._program}: {exc}") from exc
        self._reader, self._writer = reader, writer
        self._replies = asyncio.Queue()
        self._reader_task = asyncio.get_running_loop().create_task(self._read_lines(reader, self._replies))

    async def _disconnect(self) -> None:
        task, self._reader_task = self._reader_task, None
        writer, self._writer = self._writer, None
        self._reader = None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if writer is not None:
            writer.close()
            with contextlib.suppress(ConnectionError, OSError):
                await writer.wait_closed()

    async def _read_lines(self, reader: asyncio.StreamReader, replies: asyncio.Queue[str | None]) -> None:
        try:
            while True:
                raw = await reader.readline()
                if not raw:
                    break
                line = raw.decode("ascii", "replace").strip()
                if line.startswith("EVENT "):
                    self._on_event(line[len("EVENT ") :])
                else:
                    replies.put_nowait(line)
        except (ConnectionError, OSError):
            pass
        replies.put_nowait(None)
        if asyncio.current_task() is self._reader_task:
            self._on_lost()

    def _on_event(self, event: str) -> None:
        kind, _, reason = event.partition(" ")
        if kind == "stopped":
            self._alarm = reason or "RSI stopped"
            self._session = False
            self._q_ref = None
            if self._lifecycle is Lifecycle.ACTIVE:
                self._lifecycle = Lifecycle.INACTIVE

    def _on_lost(self) -> None:
        self._lost = True
        self._session = False
        self._q_ref = None
        self._reader_task = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._lifecycle is not Lifecycle.FINALIZED:
            self._lifecycle = Lifecycle.UNCONFIGURED

    async def _command(self, line: str) -> str:
        """Send one command line, return the reply after ``OK``; ``ERR`` raises :class:`DeviceFault`."""
        async with self._lock:
            writer = self._writer
            if writer is None:
                raise HardwareError(f"{self.name}: not connected to the program server")
            try:
                writer.write((line + "\n").encode("ascii"))
                await writer.drain()
                async with asyncio.timeout(self.timeout):
                    reply = await self._replies.get()
            except TimeoutError as exc:
                raise CommsTimeout(f"{self.name}: no reply to {line.split()[0]} within {self.timeout} s") from exc
            except (ConnectionError, OSError) as exc:
                raise HardwareError(f"{self.name}: program connection failed: {exc}") from exc
        if reply is None:
            raise HardwareError(f"{self.name}: program connection closed during {line.split()[0]}")
        if reply.startswith("ERR"):
            raise DeviceFault(f"{self.name}: {line.split()[0]} refused: {reply[3:].strip()}", command=line)
        if not reply.startswith("OK"):
            raise HardwareError(f"{self.name}: unexpected reply {reply[:60]!r} to {line.split()[0]}")
        return reply[2:].strip()

    async def _state(self) -> tuple[str, dict[str, str]]:
        body = await self._command("STATE")
        head, _, alarm = body.partition(" alarm=")
        fields = dict(item.split("=", 1) for item in head.split() if "=" in item)
        fields["alarm"] = alarm
        state = fields.get("state", "")
        if state not in {"idle", "running", "stopped"}:
            raise HardwareError(f"{self.name}: STATE reply without a known state: {body[:60]!r}")
        axes = fields.get("axes", "").split(",")
        if len(axes) == 6:
            with contextlib.suppress(ValueError):
                self._reading.position[:] = np.radians([float(a) for a in axes])
        return state, fields
