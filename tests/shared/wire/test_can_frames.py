"""Golden bytes of the CAN frames (hand-written from the table in the module docstring)."""

from __future__ import annotations

import pytest

from shared.errors import InvalidInput
from shared.wire import can_frames as cf
from shared.wire.can_frames import (
    DriveControl,
    DriveFault,
    DriveStatus,
    Frame,
    GsvCommand,
    GsvRequest,
    GsvResponse,
    GsvValues,
)


def test_drive_command_golden() -> None:
    # 0, 1, -1 and 5000 units of 2e-4 rad, int16 little-endian; 5000 = 0x1388
    frame = cf.encode_drive_command(5, [0.0, 0.0002, -0.0002, 1.0])
    assert frame == Frame(0x205, bytes.fromhex("0000 0100 FFFF 8813"))
    assert cf.decode_drive_command(frame, 5) == pytest.approx((0.0, 0.0002, -0.0002, 1.0))


def test_drive_feedback_golden_and_range() -> None:
    frame = cf.encode_drive_feedback(5, [6.5534, -6.5536, 0.0, 4.5])
    # 32767, -32768, 0, 22500 = 0x57E4
    assert frame == Frame(0x185, bytes.fromhex("FF7F 0080 0000 E457"))
    assert cf.decode_drive_feedback(frame, 5)[3] == pytest.approx(4.5)
    with pytest.raises(InvalidInput, match="wire range"):
        cf.encode_drive_feedback(5, [6.56, 0, 0, 0])
    with pytest.raises(InvalidInput, match="not finite"):
        cf.encode_drive_command(5, [float("nan"), 0, 0, 0])
    with pytest.raises(InvalidInput, match="4 wheel"):
        cf.encode_drive_command(5, [0, 0, 0])


def test_drive_frames_reject_wrong_id_and_length() -> None:
    with pytest.raises(InvalidInput, match="expected id 0x205"):
        cf.decode_drive_command(Frame(0x206, bytes(8)), 5)
    with pytest.raises(InvalidInput, match="8 data bytes"):
        cf.decode_drive_command(Frame(0x205, bytes(7)), 5)
    with pytest.raises(InvalidInput, match="error frame"):
        cf.decode_drive_feedback(Frame(0x185, bytes(8), error=True), 5)
    with pytest.raises(InvalidInput, match="node id"):
        cf.encode_drive_command(128, [0, 0, 0, 0])


def test_drive_status_golden() -> None:
    limit = DriveStatus(DriveFault.LIMIT, 2, False)
    assert cf.encode_drive_status(5, limit) == Frame(0x085, bytes.fromhex("1286 02 02"))
    assert cf.decode_drive_status(Frame(0x085, bytes.fromhex("3081 FF 02")), 5) == DriveStatus(
        DriveFault.WATCHDOG, None, False
    )
    assert cf.decode_drive_status(Frame(0x085, bytes.fromhex("0000 FF 01")), 5) == DriveStatus(
        DriveFault.NONE, None, True
    )
    assert "wheel 2" in cf.describe_drive_status(limit) and "0x8612" in cf.describe_drive_status(limit)
    for bad, why in (("1111 FF 02", "unknown fault"), ("0000 FF 04", "reserved"), ("1286 02 00", "disagree")):
        with pytest.raises(InvalidInput, match=why):
            cf.decode_drive_status(Frame(0x085, bytes.fromhex(bad)), 5)


def test_drive_control_golden() -> None:
    assert cf.encode_drive_control(5, DriveControl.ENABLE) == Frame(0x605, b"\x01")
    assert cf.decode_drive_control(Frame(0x605, b"\x03"), 5) == DriveControl.RESET_FAULT
    with pytest.raises(InvalidInput, match="unknown command"):
        cf.decode_drive_control(Frame(0x605, b"\x09"), 5)
    with pytest.raises(InvalidInput, match="1 data bytes"):
        cf.decode_drive_control(Frame(0x605, b"\x01\x00"), 5)


def test_gsv_commands_golden() -> None:
    n = 0x20
    assert cf.encode_gsv_command(n, GsvRequest(GsvCommand.STOP_TRANSMISSION)) == Frame(0x620, b"\x23")
    assert cf.encode_gsv_command(n, GsvRequest(GsvCommand.START_TRANSMISSION)) == Frame(0x620, b"\x24")
    # ME: "Setting channel 1 to zero: 0C 01"
    assert cf.encode_gsv_command(n, GsvRequest(GsvCommand.SET_ZERO, channel=0)) == Frame(0x620, b"\x0c\x01")
    assert cf.encode_gsv_command(n, GsvRequest(GsvCommand.SET_ZERO)) == Frame(0x620, b"\x0c\x00")
    # 1220 = 0x04C4, big-endian
    assert cf.encode_gsv_command(n, GsvRequest(GsvCommand.SET_FREQUENCY, rate=1220)) == Frame(0x620, b"\x12\x04\xc4")
    assert cf.decode_gsv_command(Frame(0x620, b"\x0c\x02"), n) == GsvRequest(GsvCommand.SET_ZERO, channel=1)
    assert cf.decode_gsv_command(Frame(0x620, b"\x12\x00\xc8"), n) == GsvRequest(GsvCommand.SET_FREQUENCY, rate=200)
    for bad, why in ((b"", "empty"), (b"\x99", "unknown code"), (b"\x0c", "expected 2"), (b"\x0c\x03", "channel")):
        with pytest.raises(InvalidInput, match=why):
            cf.decode_gsv_command(Frame(0x620, bad), n)
    with pytest.raises(InvalidInput, match="channel"):
        cf.encode_gsv_command(n, GsvRequest(GsvCommand.SET_ZERO, channel=2))


def test_gsv_response_golden() -> None:
    assert cf.encode_gsv_response(0x20, GsvResponse(GsvCommand.START_TRANSMISSION, True)) == Frame(
        0x5A0, b"\x3b\x24\x06"
    )
    assert cf.decode_gsv_response(Frame(0x5A0, b"\x3b\x12\x15"), 0x20) == GsvResponse(GsvCommand.SET_FREQUENCY, False)
    with pytest.raises(InvalidInput, match="prefix"):
        cf.decode_gsv_response(Frame(0x5A0, b"\x3c\x12\x06"), 0x20)
    with pytest.raises(InvalidInput, match="neither ACK nor NAK"):
        cf.decode_gsv_response(Frame(0x5A0, b"\x3b\x12\x00"), 0x20)


def test_gsv_values_golden() -> None:
    # -2 = 0xFFFE, 300 = 0x012C, high byte first (ME), then sequence and flags
    frame = cf.encode_gsv_values(0x20, GsvValues(-2, 300, 7, False, False))
    assert frame == Frame(0x1A0, bytes.fromhex("FFFE 012C 07 00"))
    v = cf.decode_gsv_values(Frame(0x1A0, bytes.fromhex("7FFF 8000 FF 03")), 0x20)
    assert (v.x, v.y, v.sequence, v.saturated_x, v.saturated_y) == (32767, -32768, 255, True, True)
    with pytest.raises(InvalidInput, match="6 data bytes"):
        cf.decode_gsv_values(Frame(0x1A0, bytes(8)), 0x20)
    with pytest.raises(InvalidInput, match="reserved"):
        cf.decode_gsv_values(Frame(0x1A0, bytes.fromhex("0000 0000 00 04")), 0x20)
    with pytest.raises(InvalidInput, match="outside int16"):
        cf.encode_gsv_values(0x20, GsvValues(40000, 0, 0, False, False))


def test_switch_state_golden() -> None:
    frame = cf.encode_switch_state(0x40, [True, False, True, False, False], 3)
    assert frame == Frame(0x1C0, b"\x05\x03")
    state = cf.decode_switch_state(Frame(0x1C0, b"\x12\xff"), 0x40, 5)
    assert [state.pressed(i) for i in range(5)] == [False, True, False, False, True]
    assert state.counter == 255
    with pytest.raises(InvalidInput, match="beyond"):
        cf.decode_switch_state(Frame(0x1C0, b"\x20\x00"), 0x40, 5)
    with pytest.raises(InvalidInput, match="2 data bytes"):
        cf.decode_switch_state(Frame(0x1C0, b"\x00"), 0x40, 5)


def test_bus_off_frame() -> None:
    frame = cf.encode_bus_off(5)
    assert frame == Frame(0x040, bytes.fromhex("00000000000000 05"), error=True)
    assert cf.decode_bus_off(frame) == 5
    assert cf.decode_bus_off(cf.encode_bus_off(None)) is None
    with pytest.raises(InvalidInput):
        cf.decode_bus_off(Frame(0x040, bytes(8)))
