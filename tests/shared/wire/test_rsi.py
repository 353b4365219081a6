"""KUKA RSI XML codec: golden datagrams written by hand, and every way a datagram can be wrong."""

from __future__ import annotations

import math

import pytest

from shared.errors import InvalidInput
from shared.wire.rsi import RobState, SenCorrection, decode_correction, decode_state, encode_correction, encode_state

STATE_XML = (
    b'<Rob Type="KUKA">'
    b'<RIst X="445.0000" Y="0.0000" Z="790.5000" A="180.0000" B="0.0000" C="-180.0000"/>'
    b'<RSol X="445.0000" Y="0.0000" Z="790.0000" A="180.0000" B="0.0000" C="-180.0000"/>'
    b'<AIPos A1="0.0000" A2="-90.0000" A3="90.0000" A4="0.0000" A5="90.0000" A6="0.0000"/>'
    b'<ASPos A1="0.1000" A2="-90.0000" A3="90.0000" A4="0.0000" A5="90.0000" A6="0.0000"/>'
    b'<Delay D="3"/><IPOC>435413237</IPOC></Rob>'
)
STATE = RobState(
    ipoc=435413237,
    axes=(0.0, -90.0, 90.0, 0.0, 90.0, 0.0),
    setpoint_axes=(0.1, -90.0, 90.0, 0.0, 90.0, 0.0),
    pose=(445.0, 0.0, 790.5, 180.0, 0.0, -180.0),
    setpoint_pose=(445.0, 0.0, 790.0, 180.0, 0.0, -180.0),
    delay=3,
)
CORRECTION_XML = (
    b'<Sen Type="ImFree"><AK A1="1.2500" A2="-0.5000" A3="0.0000" A4="0.0000" A5="0.0000" A6="10.0000"/>'
    b"<IPOC>42</IPOC></Sen>"
)
CORRECTION = SenCorrection(ipoc=42, axes=(1.25, -0.5, 0.0, 0.0, 0.0, 10.0))


def test_state_encodes_to_the_golden_datagram() -> None:
    assert encode_state(STATE) == STATE_XML


def test_state_decodes_from_the_golden_datagram() -> None:
    assert decode_state(STATE_XML) == STATE


def test_state_with_whitespace_and_declaration_as_a_controller_may_send_it() -> None:
    xml = (
        '<?xml version="1.0"?>\n<Rob Type="KUKA">\n  <AIPos A1="1" A2="2" A3="3.5" A4="-4" A5="5e1" A6=".5" />\n'
        "  <IPOC> 7 </IPOC>\n</Rob>\n"
    )
    state = decode_state(xml)
    assert state.ipoc == 7
    assert state.axes == (1.0, 2.0, 3.5, -4.0, 50.0, 0.5)
    assert state.pose is None and state.setpoint_axes is None and state.delay == 0


def test_state_without_optional_parts_encodes_only_aipos_delay_ipoc() -> None:
    xml = encode_state(RobState(ipoc=1, axes=(0.0,) * 6))
    assert xml == (
        b'<Rob Type="KUKA"><AIPos A1="0.0000" A2="0.0000" A3="0.0000" A4="0.0000" A5="0.0000" A6="0.0000"/>'
        b'<Delay D="0"/><IPOC>1</IPOC></Rob>'
    )


def test_correction_golden_both_ways() -> None:
    assert encode_correction(CORRECTION) == CORRECTION_XML
    assert decode_correction(CORRECTION_XML) == CORRECTION


def test_encoding_rounds_to_four_decimals() -> None:
    xml = encode_correction(SenCorrection(ipoc=5, axes=(1.23456, -0.00004, 0.0, 0.0, 0.0, 0.0)))
    assert b'A1="1.2346"' in xml
    assert b'A2="-0.0000"' in xml


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (b"", "Sen"),
        (b'<Sen Type="ImFree"><AK A1="1" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>4', "Sen"),  # truncated
        (b'<Sen Type="ImFree"><AK A1="1"', "Sen"),  # truncated inside a tag
        (b"<Sen Type='ImFree'><AK/><IPOC>1</IPOC></Sen", "Sen"),
        (b'<Rob Type="KUKA"><AIPos A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Rob>', "Sen"),
        (b'<Sen Type="Other"><AK A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Sen>', "Sen.Type"),
        (b'<Sen Type="ImFree"><AK A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/></Sen>', "IPOC"),
        (b'<Sen Type="ImFree"><AK A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>-1</IPOC></Sen>', "IPOC"),
        (b'<Sen Type="ImFree"><AK A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1.5</IPOC></Sen>', "IPOC"),
        (b'<Sen Type="ImFree"><AK A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC></IPOC></Sen>', "IPOC"),
        (
            b'<Sen Type="ImFree"><AK A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC><IPOC>2</IPOC></Sen>',
            "IPOC",
        ),
        (b'<Sen Type="ImFree"><IPOC>1</IPOC></Sen>', "AK"),
        (b'<Sen Type="ImFree"><AK A1="0" A2="0" A3="0" A4="0" A5="0"/><IPOC>1</IPOC></Sen>', "AK.A6"),
        (b'<Sen Type="ImFree"><AK A1="x" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Sen>', "AK.A1"),
        (b'<Sen Type="ImFree"><AK A1="nan" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Sen>', "AK.A1"),
        (b'<Sen Type="ImFree"><AK A1="0" A2="inf" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Sen>', "AK.A2"),
        (b'<Sen Type="ImFree"><AK A1="0" A2="0" A3="1e999" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Sen>', "AK.A3"),
        (b'<Sen Type="ImFree"><AK A1="0" A2="0" A3="0" A4="1_0" A5="0" A6="0"/><IPOC>1</IPOC></Sen>', "AK.A4"),
        (b'<Sen Type="ImFree"><AK A1="0" A2="0" A3="0" A4="0" A5="" A6="0"/><IPOC>1</IPOC></Sen>', "AK.A5"),
    ],
)
def test_bad_corrections_are_refused_naming_the_field(data: bytes, field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        decode_correction(data)
    assert info.value.field == field


def test_doctype_and_entities_are_refused_before_parsing() -> None:
    bomb = (
        b'<?xml version="1.0"?><!DOCTYPE Sen [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;">]>'
        b'<Sen Type="ImFree"><AK A1="&b;" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Sen>'
    )
    with pytest.raises(InvalidInput, match="DOCTYPE"):
        decode_correction(bomb)
    # An entity that is not one of XML's five predefined ones cannot resolve without a DTD.
    with pytest.raises(InvalidInput, match="malformed"):
        decode_correction(b'<Sen Type="ImFree"><AK A1="&x;" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Sen>')


def test_oversized_datagram_is_refused() -> None:
    with pytest.raises(InvalidInput, match="exceeds"):
        decode_state(b'<Rob Type="KUKA">' + b" " * 5000 + b"</Rob>")


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (b'<Rob Type="KUKA"><Delay D="0"/><IPOC>1</IPOC></Rob>', "AIPos"),
        (b'<Rob Type="KUKA"><AIPos A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/></Rob>', "IPOC"),
        (b'<Rob Type="ABB"><AIPos A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Rob>', "Rob.Type"),
        (
            b'<Rob Type="KUKA"><AIPos A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/><Delay D="-2"/><IPOC>1</IPOC></Rob>',
            "Delay.D",
        ),
        (
            b'<Rob Type="KUKA"><RIst X="0" Y="0" Z="nan" A="0" B="0" C="0"/>'
            b'<AIPos A1="0" A2="0" A3="0" A4="0" A5="0" A6="0"/><IPOC>1</IPOC></Rob>',
            "RIst.Z",
        ),
        (STATE_XML[:-20], "Rob"),
    ],
)
def test_bad_states_are_refused_naming_the_field(data: bytes, field: str) -> None:
    with pytest.raises(InvalidInput) as info:
        decode_state(data)
    assert info.value.field == field


def test_encoder_refuses_what_the_decoder_would_refuse() -> None:
    with pytest.raises(InvalidInput) as info:
        encode_correction(SenCorrection(ipoc=1, axes=(0.0, math.nan, 0.0, 0.0, 0.0, 0.0)))
    assert info.value.field == "AK.A2"
    with pytest.raises(InvalidInput):
        encode_correction(SenCorrection(ipoc=1, axes=(0.0,) * 5))
    with pytest.raises(InvalidInput):
        encode_correction(SenCorrection(ipoc=-1, axes=(0.0,) * 6))
    with pytest.raises(InvalidInput):
        encode_state(RobState(ipoc=1, axes=(0.0,) * 6, pose=(0.0, 0.0, math.inf, 0.0, 0.0, 0.0)))
