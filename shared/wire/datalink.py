"""The MELFA "data link": ASCII commands over TCP (thesis 3.1.2, R-series protocol).

The thesis uses the data link to take the operation rights, switch the servos
and start the program that enters the real-time mode ("1;1;SRVON", sent with
``send`` and answered with ``recv``). Each request is one line::

    <robot>;<slot>;<COMMAND>[<arguments>]      e.g.  1;1;CNTLON   1;1;ERRORMES4010   1;1;RUNMXT;1

and each request gets exactly one reply line::

    QoK<data>            success (data may be empty)
    QeR<error number>    failure; ``<robot>;<slot>;ERRORMES<number>`` returns the text

Choices where this module is stricter or narrower than the R-series manual:

* Lines end with CR (``\\r``), as the controller's default terminator; a
  parser also accepts LF and CRLF.
* The command is the longest name of :data:`COMMANDS` the body starts with
  (``RUNMXT;1`` is ``RUN`` with the arguments ``MXT;1``, ``ERRORMES4010`` is
  ``ERRORMES`` with ``4010``); a body that starts with no known name keeps its
  leading letters as the command, so that a controller can answer "unknown
  command" instead of failing to parse.
* Command names are case-insensitive and returned in upper case; arguments
  are returned unchanged.
* The controller's other reply forms (lower-case ``Qok``/``Qer`` for
  continued data) are not used.
* Structured reply data is written as ``KEY=value`` fields separated by
  ``;`` (:func:`format_fields`); joint positions as ``J1;<deg>;J2;<deg>;...``
  in degrees like the controller's position displays, converted to and from
  radians here (:func:`format_joints`, :func:`parse_joints`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray

TERMINATOR = b"\r"
OK_PREFIX = "QoK"
ERROR_PREFIX = "QeR"

#: The commands the cell uses (a subset of the R-series data link).
COMMANDS: frozenset[str] = frozenset(
    {
        "CNTLON",  # take the operation rights
        "CNTLOFF",  # release them
        "SRVON",
        "SRVOFF",
        "STATE",  # servo, alarm, program and real-time state
        "DSTATE",  # joint positions
        "STOP",  # stop the running program
        "RSTALRM",  # reset a latched alarm
        "ERRORMES",  # text of an error number
        "RUN",  # RUN<program>;<mode>: start a program (the MXT program enters the real-time mode)
    }
)
_BY_LENGTH = sorted(COMMANDS, key=len, reverse=True)
_LETTERS = re.compile(r"[A-Za-z]+")
_MAX_LINE = 256


@dataclass(frozen=True, slots=True)
class Request:
    robot: int
    slot: int
    command: str  # upper case, e.g. "ERRORMES"
    args: str = ""  # e.g. "4010"

    def encode(self) -> bytes:
        return format_request(self.robot, self.slot, self.command, self.args)


@dataclass(frozen=True, slots=True)
class Reply:
    ok: bool
    data: str = ""  # the text after QoK
    error: int | None = None  # the number after QeR


def _text(line: bytes | str, name: str) -> str:
    if isinstance(line, bytes | bytearray):
        try:
            text = bytes(line).decode("ascii")
        except UnicodeDecodeError as exc:
            raise InvalidInput(f"{name} is not ASCII", field=name) from exc
    else:
        text = line
    text = text.rstrip("\r\n")
    if len(text) > _MAX_LINE:
        raise InvalidInput(f"{name} longer than {_MAX_LINE} characters", field=name)
    if "\r" in text or "\n" in text:
        raise InvalidInput(f"{name} holds more than one line", field=name)
    return text


def format_request(robot: int, slot: int, command: str, args: str = "") -> bytes:
    """``<robot>;<slot>;<COMMAND><args>\\r``."""
    name = command.upper()
    if not _LETTERS.fullmatch(name):
        raise InvalidInput(f"command must be letters only, got {command!r}", field="command")
    if any(c in args for c in "\r\n"):
        raise InvalidInput("arguments must not contain a line break", field="args")
    return f"{robot};{slot};{name}{args}".encode("ascii") + TERMINATOR


def parse_request(line: bytes | str) -> Request:
    """Parse one request line (terminator optional)."""
    text = _text(line, "request")
    parts = text.split(";", 2)
    if len(parts) != 3:
        raise InvalidInput(f"request {text!r} is not <robot>;<slot>;<command>", field="request")
    robot_s, slot_s, body = parts
    try:
        robot, slot = int(robot_s), int(slot_s)
    except ValueError as exc:
        raise InvalidInput(f"request {text!r}: robot and slot must be integers", field="request") from exc
    if robot < 0 or slot < 0:
        raise InvalidInput(f"request {text!r}: robot and slot must not be negative", field="request")
    upper = body.upper()
    for name in _BY_LENGTH:
        if upper.startswith(name):
            return Request(robot, slot, name, body[len(name) :])
    match = _LETTERS.match(body)
    if match is None:
        raise InvalidInput(f"request {text!r} has no command", field="command")
    return Request(robot, slot, match.group(0).upper(), body[match.end() :])


def format_ok(data: str = "") -> bytes:
    if any(c in data for c in "\r\n"):
        raise InvalidInput("reply data must not contain a line break", field="data")
    return (OK_PREFIX + data).encode("ascii") + TERMINATOR


def format_error(number: int) -> bytes:
    if number < 0:
        raise InvalidInput(f"error number must not be negative, got {number}", field="error")
    return f"{ERROR_PREFIX}{number}".encode("ascii") + TERMINATOR


def format_reply(reply: Reply) -> bytes:
    if reply.ok:
        return format_ok(reply.data)
    if reply.error is None:
        raise InvalidInput("an error reply needs its error number", field="error")
    return format_error(reply.error)


def parse_reply(line: bytes | str) -> Reply:
    """Parse one reply line: ``QoK<data>`` or ``QeR<number>``."""
    text = _text(line, "reply")
    if text.startswith(OK_PREFIX):
        return Reply(ok=True, data=text[len(OK_PREFIX) :])
    if text.startswith(ERROR_PREFIX):
        number = text[len(ERROR_PREFIX) :]
        if not number.isdigit():
            raise InvalidInput(f"error reply {text!r} has no error number", field="reply")
        return Reply(ok=False, error=int(number))
    raise InvalidInput(f"reply {text!r} starts with neither {OK_PREFIX} nor {ERROR_PREFIX}", field="reply")


def format_fields(fields: Mapping[str, object]) -> str:
    """``KEY=value;KEY=value`` (booleans as 0/1)."""
    out = []
    for key, value in fields.items():
        text = str(int(value)) if isinstance(value, bool) else str(value)
        if any(c in text for c in ";=\r\n") or any(c in key for c in ";=\r\n"):
            raise InvalidInput(f"field {key!r} holds a separator", field=key)
        out.append(f"{key}={text}")
    return ";".join(out)


def parse_fields(data: str) -> dict[str, str]:
    """Inverse of :func:`format_fields`."""
    fields: dict[str, str] = {}
    if not data:
        return fields
    for item in data.split(";"):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise InvalidInput(f"field {item!r} is not KEY=value", field="data")
        fields[key] = value
    return fields


def format_joints(q: FloatArray) -> str:
    """``J1;<deg>;J2;<deg>;...`` from joint angles in rad (6 decimals of a degree)."""
    return ";".join(f"J{i + 1};{math.degrees(float(v)):.6f}" for i, v in enumerate(q))


def parse_joints(data: str, n: int = 6) -> FloatArray:
    """Joint angles in rad from ``J1;<deg>;...``; exactly ``n`` joints in order."""
    items = data.split(";")
    if len(items) != 2 * n:
        raise InvalidInput(f"expected {n} joints in {data!r}", field="data")
    q = np.empty(n)
    for i in range(n):
        if items[2 * i] != f"J{i + 1}":
            raise InvalidInput(f"expected J{i + 1} at position {i} in {data!r}", field="data")
        try:
            v = float(items[2 * i + 1])
        except ValueError as exc:
            raise InvalidInput(f"J{i + 1} is not a number in {data!r}", field="data") from exc
        if not math.isfinite(v):
            raise InvalidInput(f"J{i + 1} is not finite in {data!r}", field="data")
        q[i] = math.radians(v)
    return q
