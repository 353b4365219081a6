"""The MELFA real-time datagram MXTCMD (thesis 3.1.2: "real-time commands ... via UDP").

A Mitsubishi controller with the Ethernet interface runs a program with the
``MXT`` instruction; while it runs, the controller takes one UDP datagram per
cycle and answers each with one datagram of the same layout. The layout is the
``MXTCMD`` structure of Mitsubishi's public ``strdef.h`` sample header, 196
bytes, little-endian, natural C alignment::

    offset  field
    0       u16 Command        MXT_CMD_NULL / MOVE / END
    2       u16 SendType       type of the command data in ``dat``
    4       u16 RecvType       type of the monitor data the reply puts in ``dat``
    6       u16 reserve        (alignment of the union)
    8       40  dat            JOINT: 8 f32 j1..j8 rad; POSE: 8 f32 x,y,z mm, a,b,c rad,
                               l1,l2 + u32 sflg1, sflg2; PULSE and currents: 8 i32
    48      u16 SendIOType, RecvIOType, BitTop, BitMask, IoData, TCount
    60      u32 CCount
    64      u16 RecvType1, u16 reserve1, 40 dat1
    108     u16 RecvType2, u16 reserve2, 40 dat2
    152     u16 RecvType3, u16 reserve3, 40 dat3
    196

The union ``dat`` is read by ``SendType`` in a command and by ``RecvType`` in
a reply (the controller echoes the header and fills ``dat`` with the monitor
data), so :func:`decode` and :func:`encode_into` take ``reply``. ``dat1`` ..
``dat3`` are always read by ``RecvType1`` .. ``RecvType3``. Units are the
wire's (rad, mm, pulses); the union's unused bytes are written as zeros and
ignored on decode.

Encoding writes into a buffer allocated once (``encode_into``), so a control
loop sends one datagram per cycle without building new objects.

The streaming side's two hot paths have a narrower form each, with the bytes
and the checks of the general one (the tests hold them to it):

* :func:`update_command_into` rewrites only ``dat`` and ``TCount`` of a command
  :func:`encode_into` wrote before: every other field of a stream of MOVE/JOINT
  commands stays what it was (~1 us against ~6 us for the whole datagram);
* :func:`decode_joint_reply` reads only ``TCount``, ``CCount`` and the joints of a
  reply, after the checks of :func:`decode` (~1.5 us against ~8 us for a whole
  :class:`MxtPacket` with its four unions).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray

MXT_SIZE = 196

MXT_CMD_NULL = 0  # no command this cycle (monitor only)
MXT_CMD_MOVE = 1  # the command data is valid
MXT_CMD_END = 255  # leave the real-time mode (the MXT instruction returns)
COMMANDS = frozenset({MXT_CMD_NULL, MXT_CMD_MOVE, MXT_CMD_END})

MXT_TYP_NULL = 0
MXT_TYP_POSE = 1  # XYZ (command value)
MXT_TYP_JOINT = 2  # joints (command value)
MXT_TYP_PULSE = 3  # motor pulses (command value)
MXT_TYP_FPOSE = 4  # XYZ after the controller's filter
MXT_TYP_FJOINT = 5  # joints after the filter
MXT_TYP_FPULSE = 6  # pulses after the filter
MXT_TYP_FB_POSE = 7  # XYZ from the encoder feedback
MXT_TYP_FB_JOINT = 8  # joints from the encoder feedback
MXT_TYP_FB_PULSE = 9  # pulses from the encoder feedback
MXT_TYP_CMDCUR = 10  # current command, % of rated
MXT_TYP_FBKCUR = 11  # current feedback, % of rated

JOINT_TYPES = frozenset({MXT_TYP_JOINT, MXT_TYP_FJOINT, MXT_TYP_FB_JOINT})
POSE_TYPES = frozenset({MXT_TYP_POSE, MXT_TYP_FPOSE, MXT_TYP_FB_POSE})
INT_TYPES = frozenset({MXT_TYP_PULSE, MXT_TYP_FPULSE, MXT_TYP_FB_PULSE, MXT_TYP_CMDCUR, MXT_TYP_FBKCUR})
DATA_TYPES = frozenset({MXT_TYP_NULL}) | JOINT_TYPES | POSE_TYPES | INT_TYPES

MXT_IO_NULL = 0
MXT_IO_OUT = 1  # output signals
MXT_IO_IN = 2  # input signals
IO_TYPES = frozenset({MXT_IO_NULL, MXT_IO_OUT, MXT_IO_IN})

_HEAD = struct.Struct("<4H")  # Command, SendType, RecvType, reserve
_MID = struct.Struct("<6HI")  # SendIOType .. TCount, CCount
_MON = struct.Struct("<2H")  # RecvTypeN, reserveN
_FLOAT8 = struct.Struct("<8f8x")  # JOINT: 32 bytes used of 40
_POSE = struct.Struct("<8f2I")
_INT8 = struct.Struct("<8i8x")
_EMPTY = struct.Struct("<40x")

_DAT = 8
_MID_AT = 48
_TCOUNT_AT = _MID_AT + 10  # after SendIOType, RecvIOType, BitTop, BitMask, IoData
_TCOUNT = struct.Struct("<H")
_JOINTS = struct.Struct("<8f")  # the used 32 bytes of a JOINT union (the rest stays zero)
_MON_AT = (64, 108, 152)  # RecvType1..3; the union follows 4 bytes later
# Every field outside the unions at once, for decode (the layout above: head, dat, mid, three monitors).
_FIXED = struct.Struct("<4H40x6HI2H40x2H40x2H40x")


def _union(data_type: int) -> struct.Struct:
    if data_type in JOINT_TYPES:
        return _FLOAT8
    if data_type in POSE_TYPES:
        return _POSE
    if data_type in INT_TYPES:
        return _INT8
    return _EMPTY


def _zeros() -> tuple[float, ...]:
    return (0.0,) * 8


@dataclass(slots=True)
class MxtData:
    """One 40-byte data union: 8 values (f32 for joint and pose types, i32 otherwise) and the pose flags.

    ``values`` may be any sequence of 8 numbers (a reused NumPy array in a control loop).
    """

    values: Sequence[float] | FloatArray = field(default_factory=_zeros)
    sflg1: int = 0  # structural flags, POSE types only
    sflg2: int = 0


@dataclass(slots=True)
class MxtPacket:
    """One MXTCMD datagram, field by field (see the module docstring)."""

    command: int = MXT_CMD_NULL
    send_type: int = MXT_TYP_NULL
    recv_type: int = MXT_TYP_NULL
    dat: MxtData = field(default_factory=MxtData)
    send_io_type: int = MXT_IO_NULL
    recv_io_type: int = MXT_IO_NULL
    bit_top: int = 0
    bit_mask: int = 0
    io_data: int = 0
    tcount: int = 0  # u16
    ccount: int = 0  # u32
    recv_type1: int = MXT_TYP_NULL
    dat1: MxtData = field(default_factory=MxtData)
    recv_type2: int = MXT_TYP_NULL
    dat2: MxtData = field(default_factory=MxtData)
    recv_type3: int = MXT_TYP_NULL
    dat3: MxtData = field(default_factory=MxtData)

    def dat_type(self, *, reply: bool = False) -> int:
        """The type that governs ``dat``: ``recv_type`` in a reply, ``send_type`` in a command."""
        return self.recv_type if reply else self.send_type


# Placeholder of a packet under construction in decode, replaced before decode returns.
_NO_DATA = MxtData()


def _check_types(packet: MxtPacket) -> None:
    # One membership test per field on the fast path; the message is built only on failure.
    if packet.command not in COMMANDS:
        raise InvalidInput(f"unknown MXT Command {packet.command}", field="Command")
    if not (
        packet.send_type in DATA_TYPES
        and packet.recv_type in DATA_TYPES
        and packet.recv_type1 in DATA_TYPES
        and packet.recv_type2 in DATA_TYPES
        and packet.recv_type3 in DATA_TYPES
        and packet.send_io_type in IO_TYPES
        and packet.recv_io_type in IO_TYPES
    ):
        _raise_type(packet)


def _raise_type(packet: MxtPacket) -> None:
    for name, value in (
        ("SendType", packet.send_type),
        ("RecvType", packet.recv_type),
        ("RecvType1", packet.recv_type1),
        ("RecvType2", packet.recv_type2),
        ("RecvType3", packet.recv_type3),
    ):
        if value not in DATA_TYPES:
            raise InvalidInput(f"unknown MXT data type {name}={value}", field=name)
    for name, value in (("SendIOType", packet.send_io_type), ("RecvIOType", packet.recv_io_type)):
        if value not in IO_TYPES:
            raise InvalidInput(f"unknown MXT IO type {name}={value}", field=name)


def _pack_union(buf: bytearray, offset: int, data_type: int, data: MxtData, name: str) -> None:
    layout = _union(data_type)
    if layout is _EMPTY:
        layout.pack_into(buf, offset)
        return
    if len(data.values) != 8:
        raise InvalidInput(f"Expected 8 values in {name}, got {len(data.values)}", field=name)
    if layout is _POSE:
        layout.pack_into(buf, offset, *data.values, data.sflg1, data.sflg2)
    else:
        layout.pack_into(buf, offset, *data.values)


def encode_into(buf: bytearray, packet: MxtPacket, *, reply: bool = False) -> None:
    """Write ``packet`` into ``buf[:196]`` (``reply``: ``dat`` holds the RecvType data)."""
    if len(buf) < MXT_SIZE:
        raise InvalidInput(f"Expected a buffer of at least {MXT_SIZE} bytes, got {len(buf)}", field="buf")
    _check_types(packet)
    try:
        _HEAD.pack_into(buf, 0, packet.command, packet.send_type, packet.recv_type, 0)
        _pack_union(buf, _DAT, packet.dat_type(reply=reply), packet.dat, "dat")
        _MID.pack_into(
            buf,
            _MID_AT,
            packet.send_io_type,
            packet.recv_io_type,
            packet.bit_top,
            packet.bit_mask,
            packet.io_data,
            packet.tcount,
            packet.ccount,
        )
        _MON.pack_into(buf, 64, packet.recv_type1, 0)
        _pack_union(buf, 68, packet.recv_type1, packet.dat1, "dat1")
        _MON.pack_into(buf, 108, packet.recv_type2, 0)
        _pack_union(buf, 112, packet.recv_type2, packet.dat2, "dat2")
        _MON.pack_into(buf, 152, packet.recv_type3, 0)
        _pack_union(buf, 156, packet.recv_type3, packet.dat3, "dat3")
    except struct.error as exc:
        raise InvalidInput(f"MXT field out of range: {exc}") from exc


def update_command_into(buf: bytearray, values: Sequence[float] | FloatArray, tcount: int) -> None:
    """Rewrite ``dat`` (8 f32, a JOINT-type command's) and ``TCount`` of the command in ``buf[:196]``.

    ``buf`` holds what :func:`encode_into` wrote for a command whose ``SendType`` is a joint type; the result
    is what it would write for the same packet with these ``values`` and ``tcount`` (module docstring).
    """
    if len(values) != 8:
        raise InvalidInput(f"Expected 8 values in dat, got {len(values)}", field="dat")
    try:
        _JOINTS.pack_into(buf, _DAT, *values)
        _TCOUNT.pack_into(buf, _TCOUNT_AT, tcount)
    except struct.error as exc:
        raise InvalidInput(f"MXT field out of range: {exc}") from exc


def encode(packet: MxtPacket, *, reply: bool = False) -> bytes:
    """The 196 bytes of ``packet``."""
    buf = bytearray(MXT_SIZE)
    encode_into(buf, packet, reply=reply)
    return bytes(buf)


def _unpack_union(data: bytes | bytearray | memoryview, offset: int, data_type: int) -> MxtData:
    layout = _union(data_type)
    if layout is _EMPTY:
        return MxtData()  # a fresh one: a caller may fill a decoded packet's data in
    fields = layout.unpack_from(data, offset)
    if layout is _POSE:
        return MxtData(values=tuple(fields[:8]), sflg1=fields[8], sflg2=fields[9])
    return MxtData(values=tuple(fields))


def decode(data: bytes | bytearray | memoryview, *, reply: bool = False) -> MxtPacket:
    """Parse one datagram; :class:`InvalidInput` names what is wrong (length, Command, a type)."""
    n = len(data)
    if n < MXT_SIZE:
        raise InvalidInput(f"truncated MXT datagram: {n} bytes, expected {MXT_SIZE}", field="length")
    if n > MXT_SIZE:
        raise InvalidInput(f"oversized MXT datagram: {n} bytes, expected {MXT_SIZE}", field="length")
    (
        command,
        send_type,
        recv_type,
        _,
        send_io,
        recv_io,
        bit_top,
        bit_mask,
        io_data,
        tcount,
        ccount,
        type1,
        _,
        type2,
        _,
        type3,
        _,
    ) = _FIXED.unpack_from(data, 0)
    packet = MxtPacket(
        command=command,
        send_type=send_type,
        recv_type=recv_type,
        dat=_NO_DATA,
        send_io_type=send_io,
        recv_io_type=recv_io,
        bit_top=bit_top,
        bit_mask=bit_mask,
        io_data=io_data,
        tcount=tcount,
        ccount=ccount,
        recv_type1=type1,
        dat1=_NO_DATA,
        recv_type2=type2,
        dat2=_NO_DATA,
        recv_type3=type3,
        dat3=_NO_DATA,
    )
    _check_types(packet)
    packet.dat = _unpack_union(data, _DAT, recv_type if reply else send_type)
    packet.dat1 = _unpack_union(data, _MON_AT[0] + 4, type1)
    packet.dat2 = _unpack_union(data, _MON_AT[1] + 4, type2)
    packet.dat3 = _unpack_union(data, _MON_AT[2] + 4, type3)
    return packet


def decode_joint_reply(data: bytes | bytearray | memoryview) -> tuple[int, int, tuple[float, ...]] | None:
    """``(TCount, CCount, dat's 8 values)`` of a reply whose ``RecvType`` is a joint type, None for one of
    another type; :class:`InvalidInput` for what :func:`decode` refuses, with its words (module docstring)."""
    if len(data) != MXT_SIZE:
        decode(data, reply=True)  # raises, naming the length
    fields = _FIXED.unpack_from(data, 0)
    if not (
        fields[0] in COMMANDS
        and fields[1] in DATA_TYPES
        and fields[2] in DATA_TYPES
        and fields[11] in DATA_TYPES
        and fields[13] in DATA_TYPES
        and fields[15] in DATA_TYPES
        and fields[4] in IO_TYPES
        and fields[5] in IO_TYPES
    ):
        packet = decode(data, reply=True)  # raises, naming the field
        return (packet.tcount, packet.ccount, tuple(packet.dat.values)) if packet.recv_type in JOINT_TYPES else None
    if fields[2] not in JOINT_TYPES:
        return None
    return fields[9], fields[10], _JOINTS.unpack_from(data, _DAT)
