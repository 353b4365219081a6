"""KUKA Robot Sensor Interface (RSI) XML datagrams, as they appear on the wire.

The EndoPAR KUKA arms (thesis 2.2) were driven through a serial server polled
every 20 ms (thesis 3.1.1). Current KUKA controllers offer the Robot Sensor
Interface instead, and the rebuilt cell uses it: every interpolation cycle
(4 ms) the controller sends one XML state datagram over UDP to the sensor
(the gateway) and expects one correction datagram back, echoing the cycle's
``IPOC`` stamp, before the next cycle::

    controller -> sensor
    <Rob Type="KUKA">
      <RIst X=".." Y=".." Z=".." A=".." B=".." C=".."/>   actual flange pose, mm / deg
      <RSol X=".." .../>                                   commanded flange pose
      <AIPos A1=".." ... A6=".."/>                         actual axis angles, deg
      <ASPos A1=".." ... A6=".."/>                         commanded axis angles, deg
      <Delay D="n"/>                                       consecutive late / missing replies
      <IPOC>n</IPOC>                                       the cycle's stamp
    </Rob>

    sensor -> controller
    <Sen Type="ImFree"><AK A1=".." ... A6=".."/><IPOC>n</IPOC></Sen>

Units are RSI's: millimetres and degrees; converting to SI is the adapter's
job. ``A, B, C`` of a pose are KUKA's Z-Y-X Euler angles.

Choices:

* ``AK`` carries *absolute* axis corrections, in degrees, relative to the
  axis angles at the moment RSI was switched on (RSI's ``#ABSOLUTE`` mode of
  the axis correction), not increments per cycle: a lost or late datagram
  then only delays the motion by one cycle instead of losing a step for good,
  and a repeated datagram does not move the robot twice.
* Only ``AIPos`` and ``IPOC`` are required in a state datagram (a controller's
  RSI configuration decides what it sends); ``AK`` and ``IPOC`` in a
  correction.
* Decoding uses :mod:`xml.etree` but refuses anything starting with ``<!``
  (``DOCTYPE``, ``ENTITY``, comments, CDATA) before parsing: without a DTD
  no entity can be declared, so entity expansion attacks cannot happen.
  Numbers must be plain decimals (no ``nan``, ``inf``, ``1_0``) and finite.
* Encoding is plain string formatting with 4 decimals (0.1 um, 2e-6 rad),
  fast enough for a reply inside the datagram callback.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

from shared.errors import InvalidInput

__all__ = [
    "AXES",
    "MAX_DATAGRAM",
    "POSE_KEYS",
    "RobState",
    "SenCorrection",
    "decode_correction",
    "decode_state",
    "encode_correction",
    "encode_state",
]

AXES: tuple[str, ...] = ("A1", "A2", "A3", "A4", "A5", "A6")
POSE_KEYS: tuple[str, ...] = ("X", "Y", "Z", "A", "B", "C")
#: Larger datagrams are refused unparsed; a full state datagram is about 500 bytes.
MAX_DATAGRAM = 4096
ROB_TYPE = "KUKA"
SEN_TYPE = "ImFree"
_MAX_IPOC = 2**63 - 1

_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_INTEGER = re.compile(r"\d+")


@dataclass(frozen=True, slots=True)
class RobState:
    """One controller -> sensor datagram. Angles in degrees, lengths in mm."""

    ipoc: int
    axes: tuple[float, ...]  # AIPos A1..A6, deg
    setpoint_axes: tuple[float, ...] | None = None  # ASPos A1..A6, deg
    pose: tuple[float, ...] | None = None  # RIst X Y Z mm, A B C deg
    setpoint_pose: tuple[float, ...] | None = None  # RSol
    delay: int = 0  # Delay D: consecutive cycles without a matching reply


@dataclass(frozen=True, slots=True)
class SenCorrection:
    """One sensor -> controller datagram: absolute axis corrections from the RSI start, deg."""

    ipoc: int
    axes: tuple[float, ...]  # AK A1..A6, deg


# --------------------------------------------------------------------------- encoding


def _check_values(values: Sequence[float], name: str, keys: tuple[str, ...]) -> None:
    if len(values) != 6:
        raise InvalidInput(f"Expected 6 values for {name}, got {len(values)}", field=name)
    for key, v in zip(keys, values, strict=True):
        if not math.isfinite(v):
            raise InvalidInput(f"{name}.{key} is not finite: {v}", field=f"{name}.{key}")


def _check_ipoc(ipoc: int) -> None:
    if not 0 <= ipoc <= _MAX_IPOC:
        raise InvalidInput(f"IPOC must be in [0, 2**63), got {ipoc}", field="IPOC")


def _element(tag: str, keys: tuple[str, ...], values: Sequence[float]) -> str:
    _check_values(values, tag, keys)
    a = values
    return (
        f'<{tag} {keys[0]}="{a[0]:.4f}" {keys[1]}="{a[1]:.4f}" {keys[2]}="{a[2]:.4f}" '
        f'{keys[3]}="{a[3]:.4f}" {keys[4]}="{a[4]:.4f}" {keys[5]}="{a[5]:.4f}"/>'
    )


def encode_state(state: RobState) -> bytes:
    """The controller's state datagram: RIst, RSol, AIPos, ASPos, Delay, IPOC (absent parts left out)."""
    _check_ipoc(state.ipoc)
    if state.delay < 0:
        raise InvalidInput(f"Delay must be >= 0, got {state.delay}", field="Delay")
    parts = ['<Rob Type="KUKA">']
    if state.pose is not None:
        parts.append(_element("RIst", POSE_KEYS, state.pose))
    if state.setpoint_pose is not None:
        parts.append(_element("RSol", POSE_KEYS, state.setpoint_pose))
    parts.append(_element("AIPos", AXES, state.axes))
    if state.setpoint_axes is not None:
        parts.append(_element("ASPos", AXES, state.setpoint_axes))
    parts.append(f'<Delay D="{state.delay}"/><IPOC>{state.ipoc}</IPOC></Rob>')
    return "".join(parts).encode("ascii")


def encode_correction(correction: SenCorrection) -> bytes:
    """The sensor's correction datagram ``<Sen Type="ImFree"><AK .../><IPOC>n</IPOC></Sen>``."""
    _check_ipoc(correction.ipoc)
    ak = _element("AK", AXES, correction.axes)
    return f'<Sen Type="ImFree">{ak}<IPOC>{correction.ipoc}</IPOC></Sen>'.encode("ascii")


# --------------------------------------------------------------------------- decoding


def _parse(data: bytes | str, root_tag: str, type_: str) -> ET.Element:
    raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    if not raw.strip():
        raise InvalidInput(f"empty {root_tag} datagram", field=root_tag)
    if len(raw) > MAX_DATAGRAM:
        raise InvalidInput(f"{root_tag} datagram of {len(raw)} bytes exceeds {MAX_DATAGRAM}", field=root_tag)
    if b"<!" in raw:
        raise InvalidInput(f"{root_tag} datagram contains a DOCTYPE, ENTITY, comment or CDATA: refused", field=root_tag)
    try:
        root = ET.fromstring(raw)
    except ET.ParseError as exc:
        raise InvalidInput(f"{root_tag} datagram is malformed or truncated XML: {exc}", field=root_tag) from exc
    if root.tag != root_tag:
        raise InvalidInput(f"expected a <{root_tag}> datagram, got <{root.tag}>", field=root_tag)
    if root.get("Type") != type_:
        raise InvalidInput(f'<{root_tag}> must have Type="{type_}", got {root.get("Type")!r}', field=f"{root_tag}.Type")
    return root


def _number(text: str | None, where: str) -> float:
    if text is None:
        raise InvalidInput(f"{where} is missing", field=where)
    s = text.strip()
    if not _NUMBER.fullmatch(s):
        raise InvalidInput(f"{where} is not a number: {text!r}", field=where)
    v = float(s)
    if not math.isfinite(v):
        raise InvalidInput(f"{where} is not finite: {text!r}", field=where)
    return v


def _integer(text: str | None, where: str) -> int:
    if text is None:
        raise InvalidInput(f"{where} is missing", field=where)
    s = text.strip()
    if not _INTEGER.fullmatch(s):
        raise InvalidInput(f"{where} is not a non-negative integer: {text!r}", field=where)
    n = int(s)
    if n > _MAX_IPOC:
        raise InvalidInput(f"{where} is out of range: {s}", field=where)
    return n


def _single(root: ET.Element, tag: str, *, required: bool) -> ET.Element | None:
    found = root.findall(tag)
    if len(found) > 1:
        raise InvalidInput(f"<{tag}> appears {len(found)} times", field=tag)
    if not found:
        if required:
            raise InvalidInput(f"<{root.tag}> datagram has no <{tag}>", field=tag)
        return None
    return found[0]


def _values(root: ET.Element, tag: str, keys: tuple[str, ...], *, required: bool) -> tuple[float, ...] | None:
    el = _single(root, tag, required=required)
    if el is None:
        return None
    return tuple(_number(el.get(k), f"{tag}.{k}") for k in keys)


def _ipoc(root: ET.Element) -> int:
    el = _single(root, "IPOC", required=True)
    assert el is not None
    return _integer(el.text, "IPOC")


def decode_state(data: bytes | str) -> RobState:
    """Parse a controller state datagram; :class:`InvalidInput` names what is wrong."""
    root = _parse(data, "Rob", ROB_TYPE)
    axes = _values(root, "AIPos", AXES, required=True)
    assert axes is not None
    delay_el = _single(root, "Delay", required=False)
    return RobState(
        ipoc=_ipoc(root),
        axes=axes,
        setpoint_axes=_values(root, "ASPos", AXES, required=False),
        pose=_values(root, "RIst", POSE_KEYS, required=False),
        setpoint_pose=_values(root, "RSol", POSE_KEYS, required=False),
        delay=0 if delay_el is None else _integer(delay_el.get("D"), "Delay.D"),
    )


def decode_correction(data: bytes | str) -> SenCorrection:
    """Parse a sensor correction datagram; :class:`InvalidInput` names what is wrong."""
    root = _parse(data, "Sen", SEN_TYPE)
    axes = _values(root, "AK", AXES, required=True)
    assert axes is not None
    return SenCorrection(ipoc=_ipoc(root), axes=axes)
