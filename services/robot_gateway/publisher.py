"""The gateway's bus messages, built from the control process's samples and published (API process).

The control process (:mod:`services.robot_gateway.control`) hands over what its
ticks produced as plain parts, ``(kind, args)`` (see
:meth:`~services.robot_gateway.gateway.Gateway.take_samples`); here they become
the pydantic messages of :mod:`shared.schemas` and go to NATS, in the API
process, so that the quaternions, the validation and the JSON cost the control
ticks nothing.

* A sample that fails its schema (a non-finite value) is not published and the
  others go on: the arm's own checks decide about the motion. Counted in
  ``unpublishable``, logged the 1st, 2nd, 4th, ... time.
* nats-py's ``publish`` only appends to the client's pending buffer; a bus that
  is gone loses messages (``dropped``), never the publisher.
* The parts of a sample may be NumPy arrays or lists of Python floats (what a
  ``tolist`` of them gives): the messages are the same. Each arm's subjects are
  built once (:mod:`shared.topics` validates the name every time it builds one,
  ~3000 times a second here).
* **The full-rate samples skip pydantic.** ``js``, ``cp`` and ``cf`` (~3900
  messages a second from four arms) are written as JSON straight from their
  parts after the schema's checks in plain Python (lengths, finite numbers,
  stamps not negative, the pose's rotation checked by
  :func:`~shared.kinematics.transforms.pose_from_transform`), serialized by
  pydantic-core's ``to_json`` as the models are;
  a sample that fails one goes through its model, which names the error. A test
  holds both ways to the same messages. Building them through the models was
  ~45 % of this process's loop at rest (py-spy), the largest part of its 34 % of
  a core (docs/decisions/0030-an-idle-system.md).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Iterable
from functools import lru_cache
from typing import Any

import nats.errors
from pydantic import BaseModel, ValidationError
from pydantic_core import to_json

from services.robot_gateway.outputs import arm_poses, pose_children
from shared import topics
from shared.bus import Bus
from shared.errors import AramisError
from shared.kinematics.transforms import FloatArray, pose_from_transform
from shared.schemas.samples import ArmJointSample, ArmPoseSample, ForceSample, SwitchSample
from shared.schemas.state import ArmState, CommandRejection

log = logging.getLogger("aramis.gateway.publisher")

#: The cells have a handful of arms; a bad name raises each time (lru_cache keeps no exception).
_js_subject = lru_cache(maxsize=64)(topics.arm_measured_js)
_cp_subject = lru_cache(maxsize=64)(topics.arm_measured_cp)
_cf_subject = lru_cache(maxsize=64)(topics.arm_measured_cf)

Values = FloatArray | list[float]


def _list(x: FloatArray | list[Any]) -> list[Any]:
    return x if type(x) is list else x.tolist()  # type: ignore[union-attr]


def _joints(
    arm: str, stamp: float, setpoint: Values, measured: Values, instrument: Values | None, tick: int | None = None
) -> tuple[str, BaseModel]:
    if instrument is None:
        sample = ArmJointSample(arm=arm, stamp=stamp, setpoint=_list(setpoint), measured=_list(measured), tick=tick)
    else:
        # in the constructor, so that they are validated: set afterwards, an infinite wrist angle went out as null
        values = _list(instrument)
        sample = ArmJointSample(
            arm=arm,
            stamp=stamp,
            setpoint=_list(setpoint),
            measured=_list(measured),
            instrument=values[:3],
            jaw=values[3],
            tick=tick,
        )
    return _js_subject(arm), sample


def _pose(arm: str, stamp: float, T_0_V: FloatArray, T_0_F: FloatArray) -> tuple[str, BaseModel]:
    tip, flange = arm_poses(arm, T_0_V, T_0_F)
    return _cp_subject(arm), ArmPoseSample(arm=arm, stamp=stamp, tip=tip, flange=flange)


def _forces(arm: str, stamps: Values, forces: FloatArray | list[list[float]]) -> tuple[str, BaseModel]:
    return _cf_subject(arm), ForceSample(arm=arm, stamps=_list(stamps), force=_list(forces))


def _state(state: ArmState) -> tuple[str, BaseModel]:
    return topics.arm_state(state.arm), state


def _rejection(rejection: CommandRejection) -> tuple[str, BaseModel]:
    return topics.arm_rejection(rejection.arm), rejection


def _switch(sample: SwitchSample) -> tuple[str, BaseModel]:
    return topics.switch_state(sample.switch), sample


#: kind of a sample -> the function that makes its subject and message from its parts
BUILDERS: dict[str, Callable[..., tuple[str, BaseModel]]] = {
    "js": _joints,
    "cp": _pose,
    "cf": _forces,
    "state": _state,
    "rejection": _rejection,
    "switch": _switch,
}


_finite = math.isfinite


def _stamp_ok(t: Any) -> bool:
    return isinstance(t, float | int) and not isinstance(t, bool) and _finite(t) and t >= 0.0


def _fast_joints(
    arm: str, stamp: float, setpoint: Values, measured: Values, instrument: Values | None, tick: int | None = None
) -> bytes | None:
    sp, ms = _list(setpoint), _list(measured)
    if not (arm and _stamp_ok(stamp) and sp and len(sp) == len(ms) and all(map(_finite, sp + ms))):
        return None
    if tick is not None and not (type(tick) is int and tick >= 0):
        return None
    if instrument is None:
        inst: list[Any] = []
        jaw = 0.0
    else:
        values = _list(instrument)
        inst, jaw = values[:3], values[3]
        if not all(map(_finite, values[:4])):
            return None
    return to_json(
        {"arm": arm, "stamp": stamp, "setpoint": sp, "measured": ms, "instrument": inst, "jaw": jaw, "tick": tick}
    )


def _fast_pose(arm: str, stamp: float, T_0_V: FloatArray, T_0_F: FloatArray) -> bytes | None:
    if not (arm and _stamp_ok(stamp)):
        return None
    tp, tq = pose_from_transform(T_0_V, "T")
    fp, fq = pose_from_transform(T_0_F, "T")
    tip, flange = pose_children(arm)
    return to_json(
        {
            "arm": arm,
            "stamp": stamp,
            "tip": {"frame": "0", "child": tip, "position": tp, "orientation": tq},
            "flange": {"frame": "0", "child": flange, "position": fp, "orientation": fq},
        }
    )


def _fast_forces(arm: str, stamps: Values, forces: FloatArray | list[list[float]]) -> bytes | None:
    st, fs = _list(stamps), _list(forces)
    if not (arm and st and len(st) == len(fs) and all(map(_stamp_ok, st))):
        return None
    if not all(type(f) is list and len(f) == 3 and all(map(_finite, f)) for f in fs):
        return None
    return to_json({"arm": arm, "stamps": st, "force": fs})


#: kind of a full-rate sample -> (its subject, its JSON from its parts, None where a check fails)
FAST: dict[str, tuple[Callable[[str], str], Callable[..., bytes | None]]] = {
    "js": (_js_subject, _fast_joints),
    "cp": (_cp_subject, _fast_pose),
    "cf": (_cf_subject, _fast_forces),
}


def fast_payload(kind: str, args: tuple[Any, ...]) -> tuple[str, bytes] | None:
    """The subject and JSON of a full-rate sample without its model; None where the model must decide."""
    fast = FAST.get(kind)
    if fast is None:
        return None
    subject, build = fast
    try:
        payload = build(*args)
        return None if payload is None else (subject(args[0]), payload)
    except (ValueError, TypeError, IndexError, AramisError):
        return None  # a bad arm name, shape or pose: the model says which


def message(kind: str, args: tuple[Any, ...]) -> tuple[str, BaseModel]:
    """The subject and message of one sample of the control process (ValidationError if it fails its schema)."""
    return BUILDERS[kind](*args)


class Publisher:
    """Builds and publishes the control process's samples on ``bus`` (module docstring)."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.published = 0
        self.dropped = 0
        self.unpublishable = 0

    def build(self, kind: str, args: tuple[Any, ...]) -> tuple[str, bytes] | None:
        """The subject and payload of one sample; None (counted) for one that fails its schema."""
        fast = fast_payload(kind, args)
        if fast is not None:
            return fast
        try:
            subject, model = message(kind, args)
            return subject, model.model_dump_json().encode()
        except (ValidationError, AramisError) as exc:
            self.unpublishable += 1
            if self.unpublishable & (self.unpublishable - 1) == 0:  # 1st, 2nd, 4th, ...: no flood
                log.error("a %s sample not published (%d so far): %s", kind, self.unpublishable, exc)
            return None

    async def publish(self, samples: Iterable[tuple[str, tuple[Any, ...]]]) -> None:
        nc = self.bus.nc
        for kind, args in samples:
            built = self.build(kind, args)
            if built is None:
                continue
            try:
                await nc.publish(*built)
                self.published += 1
            except nats.errors.Error:
                self.dropped += 1
