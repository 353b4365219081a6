"""The MELFA data-link line protocol."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shared.errors import InvalidInput
from shared.wire import datalink


def test_parse_requests_from_the_thesis_and_the_manual() -> None:
    assert datalink.parse_request(b"1;1;SRVON") == datalink.Request(1, 1, "SRVON", "")
    assert datalink.parse_request("1;1;CNTLON\r") == datalink.Request(1, 1, "CNTLON", "")
    assert datalink.parse_request(b"1;1;ERRORMES4010\r\n") == datalink.Request(1, 1, "ERRORMES", "4010")
    assert datalink.parse_request(b"2;3;runMXT;1") == datalink.Request(2, 3, "RUN", "MXT;1")


def test_longest_known_name_wins() -> None:
    # DSTATE is not STATE with a leading D, nor CNTLOFF CNTLON's cousin.
    assert datalink.parse_request(b"1;1;DSTATE").command == "DSTATE"
    assert datalink.parse_request(b"1;1;CNTLOFF").command == "CNTLOFF"


def test_unknown_command_keeps_its_letters() -> None:
    assert datalink.parse_request(b"1;1;FOO12") == datalink.Request(1, 1, "FOO", "12")


@pytest.mark.parametrize(
    "line", [b"", b"1;SRVON", b"a;1;SRVON", b"1;1;", b"1;1;123", b"-1;1;SRVON", b"1;1;SRV\rON", b"1;1;\xff"]
)
def test_malformed_requests_are_rejected(line: bytes) -> None:
    with pytest.raises(InvalidInput):
        datalink.parse_request(line)


def test_format_request() -> None:
    assert datalink.format_request(1, 1, "srvon") == b"1;1;SRVON\r"
    assert datalink.format_request(1, 1, "ERRORMES", "4010") == b"1;1;ERRORMES4010\r"
    with pytest.raises(InvalidInput):
        datalink.format_request(1, 1, "SRV ON")
    with pytest.raises(InvalidInput):
        datalink.format_request(1, 1, "RUN", "X\r1;1;SRVOFF")


def test_replies() -> None:
    assert datalink.format_ok() == b"QoK\r"
    assert datalink.format_ok("J1;0.0") == b"QoKJ1;0.0\r"
    assert datalink.format_error(4010) == b"QeR4010\r"
    assert datalink.parse_reply(b"QoK\r") == datalink.Reply(ok=True, data="")
    assert datalink.parse_reply(b"QoKabc") == datalink.Reply(ok=True, data="abc")
    assert datalink.parse_reply(b"QeR4010\r") == datalink.Reply(ok=False, error=4010)
    assert datalink.format_reply(datalink.Reply(ok=False, error=12)) == b"QeR12\r"


@pytest.mark.parametrize("line", [b"", b"OK", b"QeR", b"QeRabc", b"qok"])
def test_malformed_replies_are_rejected(line: bytes) -> None:
    with pytest.raises(InvalidInput):
        datalink.parse_reply(line)


def test_fields_round_trip() -> None:
    text = datalink.format_fields({"SRV": True, "ERR": "0000", "PRG": ""})
    assert text == "SRV=1;ERR=0000;PRG="
    assert datalink.parse_fields(text) == {"SRV": "1", "ERR": "0000", "PRG": ""}
    with pytest.raises(InvalidInput):
        datalink.parse_fields("SRV")
    with pytest.raises(InvalidInput):
        datalink.format_fields({"A": "x;y"})


def test_joints_are_degrees_on_the_wire() -> None:
    q = np.array([math.pi / 2, -math.pi / 4, 0.0, 0.1, -0.2, math.pi])
    text = datalink.format_joints(q)
    assert text.startswith("J1;90.000000;J2;-45.000000;J3;0.000000;")
    assert datalink.parse_joints(text) == pytest.approx(q, abs=1e-7)
    with pytest.raises(InvalidInput):
        datalink.parse_joints("J1;0;J2;0")
    with pytest.raises(InvalidInput):
        datalink.parse_joints(text.replace("J3", "J9"))
    with pytest.raises(InvalidInput):
        datalink.parse_joints(text.replace("90.000000", "nan"))
