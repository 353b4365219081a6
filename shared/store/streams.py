"""Streams of the trajectory store: which subject fills which stream, with which columns (thesis 3.4.1).

A data set holds one *stream* per recorded source and quantity, named after
its subject without the ``aramis.<service>.`` prefix: ``arm.arm1.measured_js``
is what ``aramis.gateway.arm.arm1.measured_js`` carried. Each stream has a
fixed list of value columns, fixed by its first sample (the number of joints
comes from the arm, not from this module):

=====================  ==============================  =========================================================
stream                 message                         columns
=====================  ==============================  =========================================================
arm.<a>.measured_js    :class:`ArmJointSample`          setpoint_0.., measured_0.., instrument_0.., jaw (rad, m), tick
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
from functools import cache, cached_property
from typing import Any

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ValidationError
from pydantic_core import SchemaValidator
from pydantic_core import core_schema as cs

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


@cache
def _arm_js_columns(n: int, k: int, tick: bool = False) -> tuple[str, ...]:
    return (
        *(f"setpoint_{i}" for i in range(n)),
        *(f"measured_{i}" for i in range(n)),
        *(f"instrument_{i}" for i in range(k)),
        "jaw",
        *(("tick",) if tick else ()),
    )


def _arm_js(m: BaseModel) -> Rows:
    assert isinstance(m, ArmJointSample)
    cols = _arm_js_columns(len(m.measured), len(m.instrument), m.tick is not None)
    values = [*m.setpoint, *m.measured, *m.instrument, m.jaw]
    if m.tick is not None:
        values.append(float(m.tick))  # exact as a float64 up to 2**53 ticks
    return [m.stamp], values, cols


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


# A batch of rows from the fast path: t shape (N,), values shape (N, C), column names
Batch = tuple[FloatArray, FloatArray, tuple[str, ...]]

# Wire shapes for the fast path: the payload exactly as the publishers write it (``model_dump_json``: every field
# present, floats as JSON numbers, booleans as JSON booleans), validated in pydantic-core without Python
# validators. Strict types make this a subset of what the models accept; the checks the models do in Python
# (unit quaternions, equal lengths) are done on the whole batch in NumPy. Anything else goes the model's way.
_F = cs.float_schema(strict=True, allow_inf_nan=False)
_STAMP = cs.float_schema(strict=True, allow_inf_nan=False, ge=0.0)
_NAME = cs.str_schema(strict=True, min_length=1)
_BOOL = cs.bool_schema(strict=True)


def _vector(min_length: int, max_length: int | None = None) -> cs.ListSchema:
    return cs.list_schema(_F, min_length=min_length, max_length=max_length, strict=True)


def _object(**fields: cs.CoreSchema) -> cs.TypedDictSchema:
    return cs.typed_dict_schema(
        {name: cs.typed_dict_field(schema, required=True) for name, schema in fields.items()},
        extra_behavior="forbid",
        strict=True,
    )


_WIRE_POSE = _object(frame=_NAME, child=cs.str_schema(strict=True), position=_vector(3, 3), orientation=_vector(4, 4))
_WIRE: dict[tuple[str, str], cs.TypedDictSchema] = {
    ("arm", "measured_js"): _object(
        arm=_NAME,
        stamp=_STAMP,
        setpoint=_vector(1),
        measured=_vector(1),
        instrument=_vector(0),
        jaw=_F,
        tick=cs.nullable_schema(cs.int_schema(strict=True, ge=0)),
    ),
    ("arm", "measured_cp"): _object(arm=_NAME, stamp=_STAMP, tip=_WIRE_POSE, flange=_WIRE_POSE),
    ("arm", "measured_cf"): _object(
        arm=_NAME,
        stamps=cs.list_schema(_STAMP, min_length=1, strict=True),
        force=cs.list_schema(_vector(3, 3), min_length=1, strict=True),
    ),
    ("arm", "gripper"): _object(arm=_NAME, stamp=_STAMP, closed=_BOOL),
    ("master", "pose"): _object(master=_NAME, stamp=_STAMP, pose=_WIRE_POSE, button=_BOOL),
    ("master", "force"): _object(master=_NAME, stamp=_STAMP, force=_vector(3, 3)),
    ("switch", "state"): _object(switch=_NAME, stamp=_STAMP, pressed=_BOOL),
}


def _unit(q: FloatArray) -> npt.NDArray[np.bool_]:
    """Per row of ``q`` (shape (N, 4)): the check of :class:`Pose`, with its rounding (left-to-right sum, sqrt)."""
    s = q[:, 0] * q[:, 0]
    s = s + q[:, 1] * q[:, 1]
    s = s + q[:, 2] * q[:, 2]
    s = s + q[:, 3] * q[:, 3]
    ok: npt.NDArray[np.bool_] = np.abs(np.sqrt(s) - 1.0) <= 1e-6
    return ok


def _table(rows: list[tuple[Any, ...]], columns: tuple[str, ...]) -> Batch:
    a = np.array(rows, dtype=np.float64)
    return a[:, 0], a[:, 1:], columns


def _fast_arm_js(objs: list[Any]) -> Batch | None:
    n = {len(o["setpoint"]) for o in objs}
    k = {len(o["instrument"]) for o in objs}
    ticked = {o["tick"] is not None for o in objs}
    if len(n) != 1 or len(k) != 1 or len(ticked) != 1 or {len(o["measured"]) for o in objs} != n:
        return None  # joint counts or the tick differ within the batch: message by message, as the model does it
    if ticked.pop():
        rows = [(o["stamp"], *o["setpoint"], *o["measured"], *o["instrument"], o["jaw"], o["tick"]) for o in objs]
        return _table(rows, _arm_js_columns(n.pop(), k.pop(), True))
    rows = [(o["stamp"], *o["setpoint"], *o["measured"], *o["instrument"], o["jaw"]) for o in objs]
    return _table(rows, _arm_js_columns(n.pop(), k.pop()))


def _fast_arm_cp(objs: list[Any]) -> Batch | None:
    rows = [
        (
            o["stamp"],
            *o["tip"]["position"],
            *o["tip"]["orientation"],
            *o["flange"]["position"],
            *o["flange"]["orientation"],
        )
        for o in objs
    ]
    batch = _table(rows, _TIP + _FLANGE)
    values = batch[1]
    return batch if bool(np.all(_unit(values[:, 3:7]) & _unit(values[:, 10:14]))) else None


def _fast_arm_cf(objs: list[Any]) -> Batch | None:
    if any(len(o["stamps"]) != len(o["force"]) for o in objs):
        return None
    t = np.array([s for o in objs for s in o["stamps"]], dtype=np.float64)
    values = np.array([f for o in objs for f in o["force"]], dtype=np.float64).reshape(t.shape[0], 3)
    return t, values, _FORCE


def _fast_arm_gripper(objs: list[Any]) -> Batch | None:
    return _table([(o["stamp"], o["closed"]) for o in objs], ("closed",))


def _fast_master_pose(objs: list[Any]) -> Batch | None:
    rows = [(o["stamp"], *o["pose"]["position"], *o["pose"]["orientation"], o["button"]) for o in objs]
    batch = _table(rows, (*_POSE, "button"))
    return batch if bool(np.all(_unit(batch[1][:, 3:7]))) else None


def _fast_master_force(objs: list[Any]) -> Batch | None:
    return _table([(o["stamp"], *o["force"]) for o in objs], _FORCE)


def _fast_switch(objs: list[Any]) -> Batch | None:
    return _table([(o["stamp"], o["pressed"]) for o in objs], ("pressed",))


_FAST: dict[tuple[str, str], Callable[[list[Any]], Batch | None]] = {
    ("arm", "measured_js"): _fast_arm_js,
    ("arm", "measured_cp"): _fast_arm_cp,
    ("arm", "measured_cf"): _fast_arm_cf,
    ("arm", "gripper"): _fast_arm_gripper,
    ("master", "pose"): _fast_master_pose,
    ("master", "force"): _fast_master_force,
    ("switch", "state"): _fast_switch,
}


@dataclass(frozen=True)
class StreamKind:
    """How the messages of one (entity, quantity) pair become rows."""

    entity: str
    what: str
    message: type[BaseModel]
    rows: Callable[[BaseModel], Rows]

    @cached_property
    def _wire(self) -> tuple[Callable[[bytes], Any], Callable[[list[Any]], Batch | None]] | None:
        schema = _WIRE.get((self.entity, self.what))
        if schema is None:
            return None
        return SchemaValidator(schema).validate_json, _FAST[(self.entity, self.what)]

    def fast_rows(self, data: list[bytes]) -> Batch | None:
        """Rows of a batch of payloads that are all certainly valid, else ``None`` (then the model decides).

        Each payload is parsed on its own (a joined array could pair the halves of two broken messages into
        two valid-looking ones). Whatever this accepts the model accepts, with the same rows.
        """
        wire = self._wire
        if wire is None or not data:
            return None
        validate, rows = wire
        try:
            objs = list(map(validate, data))
        except ValidationError:
            return None
        return rows(objs)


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


def stream_key(entity: str, name: str, what: str) -> str:
    """The stream key the recorder files ``entity`` ``name``'s ``what`` under, e.g. ``arm.arm1.measured_cp``."""
    return f"{entity}.{name}.{what}"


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
    """Rows of one stream collected between two commits, with the stream sequences they came from.

    Rows are kept as NumPy chunks in stream order; messages that went the model's way one by one collect in
    ``stamps``/``flat`` until the next chunk or :meth:`arrays` seals them.
    """

    key: str
    columns: tuple[str, ...] | None = None
    stamps: list[float] = field(default_factory=list)
    flat: list[float] = field(default_factory=list)
    seq_first: int = 0
    seq_last: int = 0
    _chunks: list[tuple[FloatArray, FloatArray]] = field(default_factory=list)
    _sealed: int = 0

    def add(self, kind: StreamKind, data: bytes, seq: int) -> int:
        """Parse one message and append its rows; returns the number of rows (:class:`RejectedSample` if bad)."""
        try:
            message = kind.message.model_validate_json(data)
        except ValidationError as exc:
            raise RejectedSample(f"Not a valid {kind.message.__name__}: {exc}", field=self.key) from exc
        return self._append(kind, message, seq)

    def add_many(self, kind: StreamKind, data: list[bytes], seqs: list[int]) -> list[tuple[int, RejectedSample]]:
        """Parse messages in stream order and append their rows; returns ``(seq, error)`` of those refused.

        A batch the fast path takes (:meth:`StreamKind.fast_rows`) becomes one chunk; otherwise each message
        is validated by its model on its own, so only the bad ones are refused, each with its own reason.
        """
        batch = kind.fast_rows(data)
        if batch is None:
            refused: list[tuple[int, RejectedSample]] = []
            for one, seq in zip(data, seqs, strict=True):
                try:
                    self.add(kind, one, seq)
                except RejectedSample as exc:
                    refused.append((seq, exc))
            return refused
        t, values, columns = batch
        if self.columns is None:
            self.columns = columns
        elif columns != self.columns:
            return [(seq, self._mismatch(columns)) for seq in seqs]
        self._seal()
        if not self.count:
            self.seq_first = seqs[0]
        self.seq_last = seqs[-1]
        self._chunks.append((t, values))
        self._sealed += t.shape[0]
        return []

    def _mismatch(self, columns: tuple[str, ...]) -> RejectedSample:
        return RejectedSample(
            f"Stream {self.key} has columns {list(self.columns or ())}, the message has {list(columns)}",
            field=self.key,
        )

    def _append(self, kind: StreamKind, message: BaseModel, seq: int) -> int:
        stamps, flat, columns = kind.rows(message)
        if self.columns is None:
            self.columns = columns
        elif columns != self.columns:
            raise self._mismatch(columns)
        if not self.count:
            self.seq_first = seq
        self.seq_last = seq
        self.stamps.extend(stamps)
        self.flat.extend(flat)
        return len(stamps)

    def _seal(self) -> None:
        if self.stamps:
            n_cols = len(self.columns or ())
            t = np.asarray(self.stamps, dtype=np.float64)
            self._chunks.append((t, np.asarray(self.flat, dtype=np.float64).reshape(t.shape[0], n_cols)))
            self._sealed += t.shape[0]
            self.stamps.clear()
            self.flat.clear()

    @property
    def count(self) -> int:
        return self._sealed + len(self.stamps)

    def arrays(self) -> tuple[FloatArray, FloatArray]:
        """``t`` shape (N,) and ``values`` shape (N, C) of the buffered rows, in stream order."""
        self._seal()
        n_cols = len(self.columns or ())
        if not self._chunks:
            return np.empty(0), np.empty((0, n_cols))
        if len(self._chunks) == 1:
            return self._chunks[0]
        return np.concatenate([c[0] for c in self._chunks]), np.concatenate([c[1] for c in self._chunks], axis=0)

    def clear(self) -> None:
        self.stamps.clear()
        self.flat.clear()
        self._chunks.clear()
        self._sealed = 0
