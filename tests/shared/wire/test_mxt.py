"""MXTCMD codec against bytes written by hand from the strdef.h layout."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.errors import InvalidInput
from shared.wire import mxt

ZERO_UNION = b"\x00" * 40

# A MOVE with joint data, asking for FB_JOINT back in dat and FJOINT in dat1.
# 1.0f is 0x3f800000, 0.5f 0x3f000000, -0.25f 0xbe800000, 2.0f 0x40000000.
MOVE_JOINT = (
    b"\x01\x00"  # Command = MXT_CMD_MOVE
    + b"\x02\x00"  # SendType = MXT_TYP_JOINT
    + b"\x08\x00"  # RecvType = MXT_TYP_FB_JOINT
    + b"\x00\x00"  # reserve
    # dat: j1..j8
    + b"\x00\x00\x80\x3f"  # j1 = 1.0
    + b"\x00\x00\x00\x3f"  # j2 = 0.5
    + b"\x00\x00\x80\xbe"  # j3 = -0.25
    + b"\x00\x00\x00\x40"  # j4 = 2.0
    + b"\x00\x00\x00\x00" * 4  # j5..j8 = 0
    + b"\x00" * 8  # rest of the 40-byte union
    + b"\x00\x00"  # SendIOType = MXT_IO_NULL
    + b"\x02\x00"  # RecvIOType = MXT_IO_IN
    + b"\x10\x00"  # BitTop = 16
    + b"\xff\xff"  # BitMask = 0xffff
    + b"\x00\x00"  # IoData
    + b"\x34\x12"  # TCount = 0x1234
    + b"\x78\x56\x34\x12"  # CCount = 0x12345678
    + b"\x05\x00"  # RecvType1 = MXT_TYP_FJOINT
    + b"\x00\x00"  # reserve1
    + b"\x00\x00\x00\x00" * 10  # dat1 (zeros in a command)
    + b"\x00\x00\x00\x00"  # RecvType2 = NULL, reserve2
    + ZERO_UNION
    + b"\x00\x00\x00\x00"  # RecvType3 = NULL, reserve3
    + ZERO_UNION
)

# A reply whose dat holds a POSE (RecvType = POSE) and dat3 a PULSE.
POSE_REPLY = (
    b"\x01\x00"  # Command = MOVE
    + b"\x02\x00"  # SendType = JOINT
    + b"\x01\x00"  # RecvType = POSE
    + b"\x00\x00"
    + b"\x00\x00\xc8\x42"  # x = 100.0 mm (0x42c80000)
    + b"\x00\x00\x48\xc3"  # y = -200.0 mm (0xc3480000)
    + b"\x00\x00\x96\x43"  # z = 300.0 mm (0x43960000)
    + b"\x00\x00\x00\x00"  # a = 0
    + b"\x00\x00\x00\x3f"  # b = 0.5 rad
    + b"\x00\x00\x80\xbf"  # c = -1.0 rad
    + b"\x00\x00\x00\x00" * 2  # l1, l2
    + b"\x07\x00\x00\x00"  # sflg1 = 7
    + b"\x00\x00\x00\x00"  # sflg2 = 0
    + b"\x00\x00" * 5  # SendIOType .. IoData
    + b"\x01\x00"  # TCount = 1
    + b"\x02\x00\x00\x00"  # CCount = 2
    + b"\x00\x00\x00\x00"  # RecvType1 = NULL
    + ZERO_UNION
    + b"\x00\x00\x00\x00"  # RecvType2 = NULL
    + ZERO_UNION
    + b"\x09\x00\x00\x00"  # RecvType3 = FB_PULSE
    + b"\x01\x00\x00\x00"  # p1 = 1
    + b"\xff\xff\xff\xff"  # p2 = -1
    + b"\x00\x00\x00\x00" * 6  # p3..p8
    + b"\x00" * 8
)


def test_golden_vectors_have_the_size_of_mxtcmd() -> None:
    assert len(MOVE_JOINT) == 196
    assert len(POSE_REPLY) == 196
    assert mxt.MXT_SIZE == 196


def test_decode_move_joint() -> None:
    p = mxt.decode(MOVE_JOINT)
    assert p.command == 1 and p.send_type == 2 and p.recv_type == 8
    assert list(p.dat.values) == [1.0, 0.5, -0.25, 2.0, 0.0, 0.0, 0.0, 0.0]
    assert (p.send_io_type, p.recv_io_type, p.bit_top, p.bit_mask, p.io_data) == (0, 2, 16, 0xFFFF, 0)
    assert p.tcount == 0x1234
    assert p.ccount == 0x12345678
    assert (p.recv_type1, p.recv_type2, p.recv_type3) == (5, 0, 0)


def test_encode_move_joint_matches_hand_bytes() -> None:
    packet = mxt.MxtPacket(
        command=mxt.MXT_CMD_MOVE,
        send_type=mxt.MXT_TYP_JOINT,
        recv_type=mxt.MXT_TYP_FB_JOINT,
        dat=mxt.MxtData(values=np.array([1.0, 0.5, -0.25, 2.0, 0, 0, 0, 0])),
        recv_io_type=mxt.MXT_IO_IN,
        bit_top=16,
        bit_mask=0xFFFF,
        tcount=0x1234,
        ccount=0x12345678,
        recv_type1=mxt.MXT_TYP_FJOINT,
    )
    assert mxt.encode(packet) == MOVE_JOINT


def test_pose_reply_decodes_by_recv_type() -> None:
    p = mxt.decode(POSE_REPLY, reply=True)
    assert list(p.dat.values[:6]) == [100.0, -200.0, 300.0, 0.0, 0.5, -1.0]
    assert (p.dat.sflg1, p.dat.sflg2) == (7, 0)
    assert p.recv_type3 == mxt.MXT_TYP_FB_PULSE
    assert list(p.dat3.values) == [1, -1, 0, 0, 0, 0, 0, 0]
    assert mxt.encode(p, reply=True) == POSE_REPLY


def test_the_same_bytes_read_as_a_command_use_send_type() -> None:
    # As a command, dat is JOINT (SendType): the pose's x = 100.0f is read as j1.
    p = mxt.decode(POSE_REPLY)
    assert p.dat.values[0] == 100.0
    assert p.dat.sflg1 == 0


def test_round_trip_keeps_float32_values() -> None:
    q = [0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0.0, 0.0]
    packet = mxt.MxtPacket(command=mxt.MXT_CMD_MOVE, send_type=mxt.MXT_TYP_JOINT, dat=mxt.MxtData(values=q))
    back = mxt.decode(mxt.encode(packet))
    for a, b in zip(back.dat.values, q, strict=True):
        assert a == pytest.approx(b, abs=1e-7)
    assert back.command == mxt.MXT_CMD_MOVE


def test_encode_into_writes_a_reused_buffer() -> None:
    buf = bytearray(b"\xaa" * 196)
    packet = mxt.decode(MOVE_JOINT)
    mxt.encode_into(buf, packet)
    assert bytes(buf) == MOVE_JOINT


@pytest.mark.parametrize(("data", "word"), [(MOVE_JOINT[:100], "truncated"), (MOVE_JOINT + b"\x00", "oversized")])
def test_wrong_length_is_rejected(data: bytes, word: str) -> None:
    with pytest.raises(InvalidInput, match=word):
        mxt.decode(data)


def test_unknown_command_is_rejected() -> None:
    data = b"\x07\x00" + MOVE_JOINT[2:]  # Command = 7
    with pytest.raises(InvalidInput, match="Command") as err:
        mxt.decode(data)
    assert err.value.field == "Command"


def test_unknown_data_type_is_rejected() -> None:
    data = MOVE_JOINT[:2] + b"\x0c\x00" + MOVE_JOINT[4:]  # SendType = 12
    with pytest.raises(InvalidInput) as err:
        mxt.decode(data)
    assert err.value.field == "SendType"
    data = MOVE_JOINT[:64] + b"\x63\x00" + MOVE_JOINT[66:]  # RecvType1 = 99
    with pytest.raises(InvalidInput) as err:
        mxt.decode(data)
    assert err.value.field == "RecvType1"


def test_encode_checks_values() -> None:
    with pytest.raises(InvalidInput):
        mxt.encode(mxt.MxtPacket(command=3))
    with pytest.raises(InvalidInput):
        mxt.encode(mxt.MxtPacket(send_type=mxt.MXT_TYP_JOINT, dat=mxt.MxtData(values=[1.0] * 6)))
    with pytest.raises(InvalidInput):
        mxt.encode(mxt.MxtPacket(tcount=70000))


def test_nan_travels_and_is_left_to_the_receiver() -> None:
    packet = mxt.MxtPacket(
        command=mxt.MXT_CMD_MOVE, send_type=mxt.MXT_TYP_JOINT, dat=mxt.MxtData(values=[math.nan] + [0.0] * 7)
    )
    assert math.isnan(mxt.decode(mxt.encode(packet)).dat.values[0])


def test_update_command_into_writes_what_encode_into_writes() -> None:
    rng = np.random.default_rng(7)
    template = mxt.MxtPacket(
        command=mxt.MXT_CMD_MOVE,
        send_type=mxt.MXT_TYP_JOINT,
        recv_type=mxt.MXT_TYP_FB_JOINT,
        dat=mxt.MxtData(values=np.zeros(8)),
    )
    fast = bytearray(mxt.MXT_SIZE)
    mxt.encode_into(fast, template)
    for tcount in (1, 2, 0x7FFF, 0xFFFF, 0):
        values = np.concatenate([rng.uniform(-3.0, 3.0, 6), np.zeros(2)])
        mxt.update_command_into(fast, values, tcount)
        template.dat = mxt.MxtData(values=values)
        template.tcount = tcount
        assert bytes(fast) == mxt.encode(template)


def test_update_command_into_checks_as_encode_into_does() -> None:
    buf = bytearray(MOVE_JOINT)
    with pytest.raises(InvalidInput, match="8 values"):
        mxt.update_command_into(buf, [0.0] * 6, 1)
    with pytest.raises(InvalidInput, match="out of range"):
        mxt.update_command_into(buf, [0.0] * 8, 0x10000)


def test_decode_joint_reply_reads_what_decode_reads() -> None:
    rng = np.random.default_rng(8)
    for recv_type in sorted(mxt.JOINT_TYPES):
        values = rng.uniform(-3.0, 3.0, 8)
        packet = mxt.MxtPacket(
            command=mxt.MXT_CMD_MOVE,
            send_type=mxt.MXT_TYP_JOINT,
            recv_type=recv_type,
            dat=mxt.MxtData(values=values),
            tcount=0xBEEF,
            ccount=0x12345678,
            recv_type1=mxt.MXT_TYP_FB_PULSE,
            dat1=mxt.MxtData(values=[1, -2, 3, -4, 5, -6, 7, -8]),
        )
        data = mxt.encode(packet, reply=True)
        full = mxt.decode(data, reply=True)
        assert mxt.decode_joint_reply(data) == (full.tcount, full.ccount, tuple(full.dat.values))
    assert mxt.decode_joint_reply(POSE_REPLY) is None  # a valid reply with a pose in dat


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (MOVE_JOINT[:100], "length"),
        (MOVE_JOINT + b"\x00", "length"),
        (b"\x07\x00" + MOVE_JOINT[2:], "Command"),
        (MOVE_JOINT[:4] + b"\x0c\x00" + MOVE_JOINT[6:], "RecvType"),
        (MOVE_JOINT[:64] + b"\x63\x00" + MOVE_JOINT[66:], "RecvType1"),
        (MOVE_JOINT[:50] + b"\x05\x00" + MOVE_JOINT[52:], "RecvIOType"),
    ],
)
def test_decode_joint_reply_refuses_what_decode_refuses(data: bytes, field: str) -> None:
    with pytest.raises(InvalidInput) as fast:
        mxt.decode_joint_reply(data)
    with pytest.raises(InvalidInput) as full:
        mxt.decode(data, reply=True)
    assert fast.value.field == full.value.field == field
    assert fast.value.message == full.value.message
