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
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from functools import lru_cache
from typing import Any

import nats.errors
from pydantic import BaseModel, ValidationError

from services.robot_gateway.outputs import arm_poses
from shared import topics
from shared.bus import Bus
from shared.errors import AramisError
from shared.kinematics.transforms import FloatArray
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
    sample = ArmJointSample(arm=arm, stamp=stamp, setpoint=_list(setpoint), measured=_list(measured), tick=tick)
    if instrument is not None:
        sample.instrument = _list(instrument[:3])
        sample.jaw = float(instrument[3])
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
