"""Streams of the trajectory store: which subject fills which stream, with which columns (thesis 3.4.1).

A data set holds one *stream* per recorded source and quantity, named after
its subject without the ``aramis.<service>.`` prefix: ``arm.arm1.measured_js``
is what ``aramis.gateway.arm.arm1.measured_js`` carried. Each stream has a
fixed list of value columns, fixed by its first sample (the number of joints
comes from the arm, not from this module):

=====================  ==============================  =========================================================
stream                 message                         columns
=====================  ==============================  =========================================================
arm.<a>.measured_js    :class:`ArmJointSample`          setpoint_0.., measured_0.., instrument_0.., jaw (rad, m)
arm.<a>.measured_cp    :class:`ArmPoseSample`           tip_x tip_y tip_z tip_qw tip_qx tip_qy tip_qz, flange_..
arm.<a>.measured_cf    :class:`ForceSample`             fx fy fz (N), one row per amplifier reading
arm.<a>.gripper        :class:`GripperSample`           closed (0 or 1)
arm.<a>.state          :class:`ArmState`                state (0 DISABLED 1 ENABLED 2 PAUSED 3 FAULT), is_homed, is_busy
master.<m>.pose        :class:`MasterPoseSample`        x y z qw qx qy qz (m, unit quaternion), button
master.<m>.force       :class:`MasterForceSample`       fx fy fz (N)
switch.<s>.state       :class:`SwitchSample`            pressed (0 or 1)
=====================  ==============================  =========================================================

Everything is stored as float64 so that one block format serves every
stream; booleans and enumerations become small integers. A message whose
columns differ from its stream's first sample (an arm that changed its
joint count mid-recording) is refused by :meth:`StreamBuffer.add`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from pydantic import BaseModel, TypeAdapter, ValidationError

from shared.errors import InvalidInput
from shared.schemas.geometry import Pose
from shared.schemas.samples import (
    ArmJointSample,
    ArmPoseSample,
    ForceSample,
    GripperSample,
    MasterForceSample,
    MasterPoseSample,
    SwitchSample,
)
from shared.schemas.state import ArmState, OperatingState
from shared.store.blocks import FloatArray

OPERATING_STATE_CODES: dict[OperatingState, int] = {
    OperatingState.DISABLED: 0,
    OperatingState.ENABLED: 1,
    OperatingState.PAUSED: 2,
    OperatingState.FAULT: 3,
}

# stamps, flat row-major values, column names
Rows = tuple[list[float], list[float], tuple[str, ...]]


def _pose_columns(prefix: str) -> tuple[str, ...]:
    return tuple(f"{prefix}{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz"))


def _pose_values(p: Pose) -> list[float]:
    return [*p.position, *p.orientation]


_TIP = _pose_columns("tip_")
_FLANGE = _pose_columns("flange_")
_POSE = _pose_columns("")
_FORCE = ("fx", "fy", "fz")


def _arm_js(m: BaseModel) -> Rows:
    assert isinstance(m, ArmJointSample)
    n, k = len(m.measured), len(m.instrument)
    cols = (
        *(f"setpoint_{i}" for i in range(n)),
        *(f"measured_{i}" for i in range(n)),
        *(f"instrument_{i}" for i in range(k)),
        "jaw",
    )
    return [m.stamp], [*m.setpoint, *m.measured, *m.instrument, m.jaw], cols


def _arm_cp(m: BaseModel) -> Rows:
    assert isinstance(m, ArmPoseSample)
    return [m.stamp], _pose_values(m.tip) + _pose_values(m.flange), _TIP + _FLANGE


def _arm_cf(m: BaseModel) -> Rows:
    assert isinstance(m, ForceSample)
    return list(m.stamps), [v for f in m.force for v in f], _FORCE


def _arm_gripper(m: BaseModel) -> Rows:
    assert isinstance(m, GripperSample)
    return [m.stamp], [float(m.closed)], ("closed",)


def _arm_state(m: BaseModel) -> Rows:
    assert isinstance(m, ArmState)
    return (
        [m.stamp],
        [float(OPERATING_STATE_CODES[m.state]), float(m.is_homed), float(m.is_busy)],
        ("state", "is_homed", "is_busy"),
    )


def _master_pose(m: BaseModel) -> Rows:
    assert isinstance(m, MasterPoseSample)
    return [m.stamp], [*_pose_values(m.pose), float(m.button)], (*_POSE, "button")


def _master_force(m: BaseModel) -> Rows:
    assert isinstance(m, MasterForceSample)
    return [m.stamp], list(m.force), _FORCE


def _switch(m: BaseModel) -> Rows:
    assert isinstance(m, SwitchSample)
    return [m.stamp], [float(m.pressed)], ("pressed",)


@dataclass(frozen=True)
class StreamKind:
    """How the messages of one (entity, quantity) pair become rows."""

    entity: str
    what: str
    message: type[BaseModel]
    rows: Callable[[BaseModel], Rows]

    @cached_property
    def many(self) -> TypeAdapter[list[BaseModel]]:
        """Validates a JSON array of messages in one call (one crossing into pydantic-core per batch)."""
        return TypeAdapter(list[self.message])  # type: ignore[name-defined]


KINDS: dict[tuple[str, str], StreamKind] = {
    (k.entity, k.what): k
    for k in (
        StreamKind("arm", "measured_js", ArmJointSample, _arm_js),
        StreamKind("arm", "measured_cp", ArmPoseSample, _arm_cp),
        StreamKind("arm", "measured_cf", ForceSample, _arm_cf),
        StreamKind("arm", "gripper", GripperSample, _arm_gripper),
        StreamKind("arm", "state", ArmState, _arm_state),
        StreamKind("master", "pose", MasterPoseSample, _master_pose),
        StreamKind("master", "force", MasterForceSample, _master_force),
        StreamKind("switch", "state", SwitchSample, _switch),
    )
}


def stream_of_subject(subject: str) -> tuple[str, StreamKind] | None:
    """``(stream key, kind)`` of a recorded subject, or ``None`` for a subject the store does not keep.

    ``aramis.gateway.arm.arm1.measured_js`` -> ``("arm.arm1.measured_js", <arm measured_js>)``.
    """
    tokens = subject.split(".")
    if len(tokens) != 5:
        return None
    kind = KINDS.get((tokens[2], tokens[4]))
    if kind is None:
        return None
    return ".".join(tokens[2:]), kind


def validate_stream_key(key: str, *, field_name: str = "stream") -> StreamKind:
    """The kind of a stream key such as ``arm.arm1.measured_js``; :class:`InvalidInput` naming the field if none."""
    tokens = key.split(".")
    kind = KINDS.get((tokens[0], tokens[2])) if len(tokens) == 3 and all(tokens) else None
    if kind is None:
        known = ", ".join(f"{e}.<id>.{w}" for e, w in KINDS)
        raise InvalidInput(f"Unknown stream {key!r}; streams are {known}", field=field_name, value=key)
    return kind


class RejectedSample(InvalidInput):
    """A message that cannot become rows of its stream (invalid payload, changed column layout)."""


@dataclass
class StreamBuffer:
    """Rows of one stream collected between two commits, with the stream sequences they came from."""

    key: str
    columns: tuple[str, ...] | None = None
    stamps: list[float] = field(default_factory=list)
    flat: list[float] = field(default_factory=list)
    seq_first: int = 0
    seq_last: int = 0

    def add(self, kind: StreamKind, data: bytes, seq: int) -> int:
        """Parse one message and append its rows; returns the number of rows (:class:`RejectedSample` if bad)."""
        try:
            message = kind.message.model_validate_json(data)
        except ValidationError as exc:
            raise RejectedSample(f"Not a valid {kind.message.__name__}: {exc}", field=self.key) from exc
        return self._append(kind, message, seq)

    def add_many(self, kind: StreamKind, data: list[bytes], seqs: list[int]) -> list[tuple[int, RejectedSample]]:
        """Parse messages in stream order and append their rows; returns ``(seq, error)`` of those refused.

        The whole batch is validated as one JSON array; only when that fails
        are the messages validated one by one, to refuse just the bad ones.
        """
        try:
            messages = kind.many.validate_json(b"[" + b",".join(data) + b"]")
        except ValidationError:
            refused: list[tuple[int, RejectedSample]] = []
            for one, seq in zip(data, seqs, strict=True):
                try:
                    self.add(kind, one, seq)
                except RejectedSample as exc:
                    refused.append((seq, exc))
            return refused
        refused = []
        for message, seq in zip(messages, seqs, strict=True):
            try:
                self._append(kind, message, seq)
            except RejectedSample as exc:
                refused.append((seq, exc))
        return refused

    def _append(self, kind: StreamKind, message: BaseModel, seq: int) -> int:
        stamps, flat, columns = kind.rows(message)
        if self.columns is None:
            self.columns = columns
        elif columns != self.columns:
            raise RejectedSample(
                f"Stream {self.key} has columns {list(self.columns)}, the message has {list(columns)}",
                field=self.key,
            )
        if not self.stamps:
            self.seq_first = seq
        self.seq_last = seq
        self.stamps.extend(stamps)
        self.flat.extend(flat)
        return len(stamps)

    @property
    def count(self) -> int:
        return len(self.stamps)

    def arrays(self) -> tuple[FloatArray, FloatArray]:
        """``t`` shape (N,) and ``values`` shape (N, C) of the buffered rows."""
        n_cols = len(self.columns or ())
        t = np.asarray(self.stamps, dtype=np.float64)
        values = np.asarray(self.flat, dtype=np.float64).reshape(t.shape[0], n_cols)
        return t, values

    def clear(self) -> None:
        self.stamps.clear()
        self.flat.clear()
