"""CAN frames of the instrument drives, GSV amplifiers and foot-switch box (thesis 2.3, 2.4, 2.6).

Every device on the cell's CAN bus is a node with a 7-bit node id (``shared.cell``:
``InstrumentConfig.drive_node``, ``ForceSensorConfig.can_node``,
``SwitchBoxConfig.can_node``). Identifiers are 11 bits and follow the CANopen
pattern ``function code + node id`` (CiA 301 predefined connection set), so that
every frame names the node it comes from or goes to and a bus analyser shows
familiar ids. Node ids must be unique on the bus; the function codes are then
unique per device.

==========  =====================  =========  =====================================================
COB-ID      name                   direction  data
==========  =====================  =========  =====================================================
0x080 + n   drive status (EMCY)    drive ->   u16 LE fault code, u8 wheel (0xFF: none), u8 flags
                                              (bit 0 enabled, bit 1 fault latched); 4 bytes
0x180 + n   drive feedback         drive ->   4 x int16 LE wheel positions, units of WHEEL_UNIT
0x200 + n   drive command          -> drive   4 x int16 LE wheel setpoints, units of WHEEL_UNIT
0x600 + n   drive control          -> drive   u8 DriveControl (enable, disable, reset fault)
0x180 + n   GSV measured values    amp ->     int16 BE x, int16 BE y, u8 sequence, u8 flags
                                              (bit 0 x saturated, bit 1 y saturated); 6 bytes
0x600 + n   GSV command            -> amp     u8 command code, parameters (see GsvCommand)
0x580 + n   GSV response           amp ->     0x3B, u8 command code, u8 0x06 (ACK) / 0x15 (NAK)
0x180 + n   switch-box state       box ->     u8 bit field (bit i = SWITCH_NAMES[i]), u8 counter
0x040 (E)   bus-off error frame    any        SocketCAN error frame, class CAN_ERR_BUSOFF; data[7]
                                              the node that went bus-off, 0 if unknown
==========  =====================  =========  =====================================================

Choices and why:

* Wheel angles travel as int16 in units of ``WHEEL_UNIT = 2e-4`` rad (range
  +-6.5534 rad, resolution 0.011 degrees). One unit of 1e-4 rad would cover only
  +-3.2767 rad, less than the default roll range of +-4.5 rad of
  ``InstrumentConfig.roll_limits``. An angle outside the int16 range is refused
  (:class:`InvalidInput`), never wrapped or clipped.
* Drive fault codes are CiA 301/402 emergency codes: ``0x8130`` life guard /
  heartbeat error (our command watchdog), ``0x8612`` reference limit (a command
  beyond a wheel limit).
* GSV amplifier (ME-Messsysteme GSV-3CAN, thesis 2.6). What follows ME's
  published GSV protocol: the command codes ``0x0C`` set zero, ``0x12`` set
  frequency, ``0x23`` stop transmission, ``0x24`` start transmission; a command is
  its code followed by its parameters in the CAN data; set zero takes the
  1-based channel (``0C 01`` zeroes channel 1); responses start with the prefix
  ``0x3B`` and repeat the command code; measured values are signed 16-bit,
  high byte first. What is this project's choice: the CANopen-style ids (ME
  uses freely configurable ids, by default 0x610/0x611/0x111); channel 0 of set
  zero meaning "all channels"; the set-frequency parameter as u16 big-endian
  values per second; the one-byte ACK (0x06) / NAK (0x15) status of a response;
  and the sequence counter and saturation flags appended to the two values, so
  that a receiver sees lost frames and clipped values. The axial channel is
  disabled (thesis 2.6), so a frame carries the two lateral channels only.
* The bus-off frame names its node in ``data[7]`` (SocketCAN leaves bytes 5..7
  of an error frame to the controller), so that on a shared bus only the
  adapter of that node reports the loss; 0 means the local controller itself.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

from shared.errors import InvalidInput

#: CANopen function codes (CiA 301 predefined connection set).
FC_EMCY = 0x080
FC_TPDO1 = 0x180
FC_RPDO1 = 0x200
FC_TSDO = 0x580
FC_RSDO = 0x600

#: SocketCAN error class of a controller that went bus-off (linux/can/error.h).
CAN_ERR_BUSOFF = 0x40

#: rad per count of a wheel angle on the wire (see the module docstring).
WHEEL_UNIT = 2e-4
INT16_MIN = -32768
INT16_MAX = 32767

NO_WHEEL = 0xFF

GSV_RESPONSE_PREFIX = 0x3B
GSV_ACK = 0x06
GSV_NAK = 0x15
#: Highest data rate of the GSV3CAN, values per second per channel (thesis 2.6).
GSV_MAX_RATE = 1220

#: The foot switches of the master console, in the order of their bits in the switch-box frame (thesis 2.4:
#: one is the emergency exit, the others are engaged by software).
SWITCH_NAMES: tuple[str, ...] = ("emergency_stop", "start_stop", "clutch", "tare", "skill")


@dataclass(frozen=True, slots=True)
class Frame:
    """One CAN frame, independent of the CAN library: 11-bit id, data, error-frame flag."""

    can_id: int
    data: bytes
    error: bool = False


class DriveControl(IntEnum):
    ENABLE = 0x01
    DISABLE = 0x02
    RESET_FAULT = 0x03


class DriveFault(IntEnum):
    NONE = 0x0000
    WATCHDOG = 0x8130  # CiA 301: life guard error or heartbeat error
    LIMIT = 0x8612  # CiA 402: reference limit


class GsvCommand(IntEnum):
    SET_ZERO = 0x0C
    SET_FREQUENCY = 0x12
    STOP_TRANSMISSION = 0x23
    START_TRANSMISSION = 0x24


@dataclass(frozen=True, slots=True)
class DriveStatus:
    fault: DriveFault
    wheel: int | None  # index of the wheel at fault, None if the fault concerns no wheel
    enabled: bool

    @property
    def faulted(self) -> bool:
        return self.fault != DriveFault.NONE


@dataclass(frozen=True, slots=True)
class GsvRequest:
    command: GsvCommand
    channel: int | None = None  # SET_ZERO: 0 = x, 1 = y, None = both
    rate: int | None = None  # SET_FREQUENCY: values per second


@dataclass(frozen=True, slots=True)
class GsvResponse:
    command: GsvCommand
    ok: bool


@dataclass(frozen=True, slots=True)
class GsvValues:
    x: int
    y: int
    sequence: int
    saturated_x: bool
    saturated_y: bool

    @property
    def saturated(self) -> bool:
        return self.saturated_x or self.saturated_y


@dataclass(frozen=True, slots=True)
class SwitchState:
    bits: int
    counter: int

    def pressed(self, index: int) -> bool:
        return bool(self.bits >> index & 1)


def cob_id(function: int, node: int) -> int:
    """The 11-bit id of ``function`` for ``node`` (1..127)."""
    _check_node(node)
    return function + node


def _check_node(node: int) -> None:
    if not 1 <= node <= 127:
        raise InvalidInput(f"CAN node id must be in 1..127, got {node}", field="node")


def _check(frame: Frame, function: int, node: int, length: int | None, what: str) -> None:
    if (
        frame.can_id == function + node
        and not frame.error
        and (length is None or len(frame.data) == length)
        and 1 <= node <= 127
    ):
        return  # a good frame (the gateway decodes ~5000 a second) passes without the messages below
    expected = cob_id(function, node)
    if frame.error:
        raise InvalidInput(f"{what}: got an error frame", field="frame")
    if frame.can_id != expected:
        raise InvalidInput(f"{what}: expected id 0x{expected:03X}, got 0x{frame.can_id:03X}", field="can_id")
    if length is not None and len(frame.data) != length:
        raise InvalidInput(f"{what}: expected {length} data bytes, got {len(frame.data)}", field="data")


def _wheel_counts(wheels: Sequence[float]) -> list[int]:
    if len(wheels) != 4:
        raise InvalidInput(f"Expected 4 wheel angles, got {len(wheels)}", field="wheels")
    counts = []
    for i, w in enumerate(wheels):
        if not math.isfinite(w):
            raise InvalidInput(f"wheel {i} is not finite", field="wheels")
        c = round(w / WHEEL_UNIT)
        if not INT16_MIN <= c <= INT16_MAX:
            raise InvalidInput(
                f"wheel {i} = {w:.4g} rad is outside the wire range "
                f"[{INT16_MIN * WHEEL_UNIT:.4g}, {INT16_MAX * WHEEL_UNIT:.4g}] rad",
                field="wheels",
            )
        counts.append(c)
    return counts


def _wheels(data: bytes) -> tuple[float, float, float, float]:
    a, b, c, d = struct.unpack("<4h", data)
    return (a * WHEEL_UNIT, b * WHEEL_UNIT, c * WHEEL_UNIT, d * WHEEL_UNIT)


def encode_drive_command(node: int, wheels: Sequence[float]) -> Frame:
    """Setpoints of the four wheels (roll, wrist, finger 1, finger 2), rad."""
    return Frame(cob_id(FC_RPDO1, node), struct.pack("<4h", *_wheel_counts(wheels)))


def decode_drive_command(frame: Frame, node: int) -> tuple[float, float, float, float]:
    _check(frame, FC_RPDO1, node, 8, "drive command")
    return _wheels(frame.data)


def encode_drive_feedback(node: int, wheels: Sequence[float]) -> Frame:
    """Measured positions of the four wheels, rad."""
    return Frame(cob_id(FC_TPDO1, node), struct.pack("<4h", *_wheel_counts(wheels)))


def decode_drive_feedback(frame: Frame, node: int) -> tuple[float, float, float, float]:
    _check(frame, FC_TPDO1, node, 8, "drive feedback")
    return _wheels(frame.data)


def encode_drive_status(node: int, status: DriveStatus) -> Frame:
    wheel = NO_WHEEL if status.wheel is None else status.wheel
    if not 0 <= wheel <= 3 and wheel != NO_WHEEL:
        raise InvalidInput(f"wheel index must be 0..3 or None, got {status.wheel}", field="wheel")
    flags = (1 if status.enabled else 0) | (2 if status.faulted else 0)
    return Frame(cob_id(FC_EMCY, node), struct.pack("<HBB", int(status.fault), wheel, flags))


def decode_drive_status(frame: Frame, node: int) -> DriveStatus:
    _check(frame, FC_EMCY, node, 4, "drive status")
    code, wheel, flags = struct.unpack("<HBB", frame.data)
    try:
        fault = DriveFault(code)
    except ValueError:
        raise InvalidInput(f"drive status: unknown fault code 0x{code:04X}", field="fault") from None
    if flags & ~0x03:
        raise InvalidInput(f"drive status: reserved flag bits set (0x{flags:02X})", field="flags")
    if bool(flags & 2) != (fault != DriveFault.NONE):
        raise InvalidInput("drive status: fault flag and fault code disagree", field="flags")
    if wheel != NO_WHEEL and wheel > 3:
        raise InvalidInput(f"drive status: wheel index {wheel} out of range", field="wheel")
    return DriveStatus(fault, None if wheel == NO_WHEEL else wheel, bool(flags & 1))


def describe_drive_status(status: DriveStatus) -> str:
    """Human-readable text of a drive fault, e.g. for ``InstrumentReading.fault``."""
    if not status.faulted:
        return "no fault"
    what = {DriveFault.WATCHDOG: "command watchdog expired", DriveFault.LIMIT: "command beyond the wheel limit"}
    where = "" if status.wheel is None else f" on wheel {status.wheel}"
    return f"{what[status.fault]}{where} (0x{int(status.fault):04X})"


def encode_drive_control(node: int, control: DriveControl) -> Frame:
    return Frame(cob_id(FC_RSDO, node), bytes([int(control)]))


def decode_drive_control(frame: Frame, node: int) -> DriveControl:
    _check(frame, FC_RSDO, node, 1, "drive control")
    try:
        return DriveControl(frame.data[0])
    except ValueError:
        raise InvalidInput(f"drive control: unknown command 0x{frame.data[0]:02X}", field="command") from None


def encode_gsv_command(node: int, request: GsvRequest) -> Frame:
    cmd = request.command
    if cmd == GsvCommand.SET_ZERO:
        if request.channel not in (None, 0, 1):
            raise InvalidInput(f"channel must be 0 (x), 1 (y) or None, got {request.channel}", field="channel")
        data = bytes([cmd, 0 if request.channel is None else request.channel + 1])
    elif cmd == GsvCommand.SET_FREQUENCY:
        if request.rate is None or not 1 <= request.rate <= 0xFFFF:
            raise InvalidInput(f"rate must be 1..65535 values/s, got {request.rate}", field="rate")
        data = struct.pack(">BH", cmd, request.rate)
    else:
        data = bytes([cmd])
    return Frame(cob_id(FC_RSDO, node), data)


def decode_gsv_command(frame: Frame, node: int) -> GsvRequest:
    _check(frame, FC_RSDO, node, None, "GSV command")
    if not frame.data:
        raise InvalidInput("GSV command: empty frame", field="data")
    try:
        cmd = GsvCommand(frame.data[0])
    except ValueError:
        raise InvalidInput(f"GSV command: unknown code 0x{frame.data[0]:02X}", field="command") from None
    lengths = {GsvCommand.SET_ZERO: 2, GsvCommand.SET_FREQUENCY: 3}
    length = lengths.get(cmd, 1)
    if len(frame.data) != length:
        raise InvalidInput(f"GSV command 0x{cmd:02X}: expected {length} bytes, got {len(frame.data)}", field="data")
    if cmd == GsvCommand.SET_ZERO:
        wire = frame.data[1]
        if wire > 2:
            raise InvalidInput(f"GSV set zero: channel {wire} does not exist", field="channel")
        return GsvRequest(cmd, channel=None if wire == 0 else wire - 1)
    if cmd == GsvCommand.SET_FREQUENCY:
        (rate,) = struct.unpack(">H", frame.data[1:])
        if rate == 0:
            raise InvalidInput("GSV set frequency: rate 0", field="rate")
        return GsvRequest(cmd, rate=rate)
    return GsvRequest(cmd)


def encode_gsv_response(node: int, response: GsvResponse) -> Frame:
    status = GSV_ACK if response.ok else GSV_NAK
    return Frame(cob_id(FC_TSDO, node), bytes([GSV_RESPONSE_PREFIX, response.command, status]))


def decode_gsv_response(frame: Frame, node: int) -> GsvResponse:
    _check(frame, FC_TSDO, node, 3, "GSV response")
    prefix, code, status = frame.data
    if prefix != GSV_RESPONSE_PREFIX:
        raise InvalidInput(f"GSV response: prefix 0x{prefix:02X}, expected 0x3B", field="data")
    try:
        cmd = GsvCommand(code)
    except ValueError:
        raise InvalidInput(f"GSV response: unknown code 0x{code:02X}", field="command") from None
    if status not in (GSV_ACK, GSV_NAK):
        raise InvalidInput(f"GSV response: status 0x{status:02X} is neither ACK nor NAK", field="status")
    return GsvResponse(cmd, status == GSV_ACK)


_GSV_VALUES = struct.Struct(">hhBB")


def encode_gsv_values(node: int, values: GsvValues) -> Frame:
    x, y = values.x, values.y
    if not (INT16_MIN <= x <= INT16_MAX and INT16_MIN <= y <= INT16_MAX):  # an amplifier sends 1220 a second
        name, v = ("x", x) if not INT16_MIN <= x <= INT16_MAX else ("y", y)
        raise InvalidInput(f"GSV value {name} = {v} is outside int16", field=name)
    flags = (1 if values.saturated_x else 0) | (2 if values.saturated_y else 0)
    return Frame(cob_id(FC_TPDO1, node), _GSV_VALUES.pack(x, y, values.sequence & 0xFF, flags))


def decode_gsv_values(frame: Frame, node: int) -> GsvValues:
    _check(frame, FC_TPDO1, node, 6, "GSV values")
    x, y, seq, flags = struct.unpack(">hhBB", frame.data)
    if flags & ~0x03:
        raise InvalidInput(f"GSV values: reserved flag bits set (0x{flags:02X})", field="flags")
    return GsvValues(x, y, seq, bool(flags & 1), bool(flags & 2))


def encode_switch_state(node: int, pressed: Sequence[bool], counter: int) -> Frame:
    """``pressed`` in the order of ``SWITCH_NAMES`` (at most 8 switches)."""
    if len(pressed) > 8:
        raise InvalidInput(f"at most 8 switches fit the bit field, got {len(pressed)}", field="pressed")
    bits = sum(1 << i for i, p in enumerate(pressed) if p)
    return Frame(cob_id(FC_TPDO1, node), bytes([bits, counter & 0xFF]))


def decode_switch_state(frame: Frame, node: int, count: int) -> SwitchState:
    """``count`` switches exist; a bit set beyond them is a malformed frame."""
    _check(frame, FC_TPDO1, node, 2, "switch state")
    bits, counter = frame.data
    if bits >> count:
        raise InvalidInput(f"switch state: bits set beyond the {count} switches (0x{bits:02X})", field="bits")
    return SwitchState(bits, counter)


def encode_bus_off(node: int | None) -> Frame:
    """The error frame of a node that went bus-off (``None``: the local controller)."""
    data = bytearray(8)
    if node is not None:
        _check_node(node)
        data[7] = node
    return Frame(CAN_ERR_BUSOFF, bytes(data), error=True)


def decode_bus_off(frame: Frame) -> int | None:
    """The node of a bus-off error frame (None: unknown / local); InvalidInput for other frames."""
    if not frame.error or not frame.can_id & CAN_ERR_BUSOFF:
        raise InvalidInput("not a bus-off error frame", field="frame")
    if len(frame.data) != 8:
        return None
    return frame.data[7] or None
