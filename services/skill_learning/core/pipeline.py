"""The demonstration pipeline, steps 1-4 of thesis 5.7 on one demonstration of a task.

1. event detection (5.7.1): :func:`~services.skill_learning.core.events.detect_events`, with the task's
   force thresholds per track (:func:`~services.skill_learning.core.decomposition.force_thresholds_from_task`)
   and its synced events in the second pass
   (:func:`~services.skill_learning.core.events.sync_rules_from_task`);
2. smoothing (5.7.1): :func:`~services.skill_learning.core.smoothing.smooth_events`, every event point of a
   track kept as an interpolation point;
3. decomposition (5.7.2): :func:`~services.skill_learning.core.decomposition.decompose`;
4. feature extraction (5.7.3): :func:`~services.skill_learning.core.features.extract_features` on the smoothed
   tracks of step 2 (the resampling of 2-D and synchronized primitives happens there).

A demonstration that does not fit the task raises
:class:`~shared.errors.DemonstrationRejected` from step 3 or 4 (``field`` = the tasklet).

Choices:

* The smoothed track of step 2 keeps every detected event point, not only the primitive boundaries of step 3,
  because step 2 runs before the boundaries are known (thesis order). Every boundary is an event point, so
  the boundaries stay exact either way.
* A time range (:func:`crop_tracks`) cuts every track to ``t_start <= t <= t_end`` before step 1; the sample
  indices of the result are then relative to the cut, and :attr:`PipelineResult.offsets` gives, per track,
  the index of the cut's first sample in the full track, so that a pointer into the stored stream is
  ``offset + index``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from services.skill_learning.core.decomposition import (
    Decomposition,
    DecompositionSettings,
    Primitive,
    decompose,
    force_thresholds_from_task,
)
from services.skill_learning.core.events import Event, EventSettings, TrackData, detect_events, sync_rules_from_task
from services.skill_learning.core.features import Features, FeatureSettings, extract_features, features_to_json
from services.skill_learning.core.smoothing import SmoothingSettings, smooth_events
from services.skill_learning.core.tasks import Task
from shared.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PipelineSettings:
    events: EventSettings = field(default_factory=EventSettings)
    smoothing: SmoothingSettings = field(default_factory=SmoothingSettings)
    decomposition: DecompositionSettings = field(default_factory=DecompositionSettings)
    features: FeatureSettings = field(default_factory=FeatureSettings)


def _jsonable(value: Any) -> Any:
    """``value`` with NumPy scalars and arrays as Python numbers and lists."""
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "value") and isinstance(value.value, str):  # enums
        return value.value
    return value


def event_to_json(e: Event) -> dict[str, Any]:
    return {
        "kind": e.kind.value,
        "t": float(e.t),
        "index": int(e.index),
        "track": e.track,
        "detail": _jsonable(e.detail),
    }


def primitive_to_json(p: Primitive) -> dict[str, Any]:
    return {
        "tasklet": p.tasklet,
        "track": p.track,
        "type": p.type.value,
        "start": p.start,
        "end": p.end,
        "t_start": p.t_start,
        "t_end": p.t_end,
        "duration": p.duration,
        "event": event_to_json(p.event),
    }


@dataclass(frozen=True)
class PipelineResult:
    """Steps 1-4 of one accepted demonstration; sample indices relative to the (cut) tracks given."""

    task: Task
    tracks: list[TrackData]
    events: list[Event]
    smoothed: dict[str, FloatArray]  # manipulator -> (N, 3) m
    decomposition: Decomposition
    features: dict[str, Features]
    offsets: dict[str, int] = field(default_factory=dict)  # manipulator -> index of the first sample in the stream

    @property
    def primitives(self) -> list[Primitive]:
        return self.decomposition.primitives

    def to_json(self) -> dict[str, Any]:
        """``{"events": [...], "primitives": [...], "features": {tasklet: {...}}, "offsets": {...}}``."""
        return {
            "events": [event_to_json(e) for e in self.events],
            "primitives": [primitive_to_json(p) for p in self.primitives],
            "features": features_to_json(self.features),
            "offsets": dict(self.offsets),
        }


def crop_tracks(
    tracks: Sequence[TrackData], t_start: float | None = None, t_end: float | None = None
) -> tuple[list[TrackData], dict[str, int]]:
    """Every track cut to ``t_start <= t <= t_end`` (either bound may be None), and per track the index of the
    first kept sample in the full track."""
    for name, v in (("t_start", t_start), ("t_end", t_end)):
        if v is not None and not math.isfinite(v):
            raise InvalidInput(f"Expected {name} finite, got {v}", field=name)
    if t_start is not None and t_end is not None and not t_end > t_start:
        raise InvalidInput(f"Expected t_end > t_start, got {t_start} .. {t_end}", field="t_end")
    out: list[TrackData] = []
    offsets: dict[str, int] = {}
    for k, tr in enumerate(tracks):
        t = np.asarray(tr.t, dtype=np.float64)
        if t.ndim != 1:
            raise InvalidInput(f"Expected tracks[{k}].t with shape (N,), got {t.shape}", field=f"tracks[{k}].t")
        a = 0 if t_start is None else int(np.searchsorted(t, t_start, side="left"))
        b = t.shape[0] if t_end is None else int(np.searchsorted(t, t_end, side="right"))
        if b - a < 2:
            raise InvalidInput(
                f"Track {tr.name!r} has {max(b - a, 0)} samples in the time range, need at least 2", field="t_start"
            )
        offsets[tr.name] = a
        if a == 0 and b == t.shape[0]:
            out.append(tr)
            continue
        out.append(
            dataclasses.replace(
                tr,
                t=t[a:b],
                xyz=np.asarray(tr.xyz)[a:b],
                gripper=None if tr.gripper is None else np.asarray(tr.gripper)[a:b],
                force=None if tr.force is None else np.asarray(tr.force)[a:b],
            )
        )
    return out, offsets


def run_pipeline(
    task: Task,
    tracks: Sequence[TrackData],
    settings: PipelineSettings | None = None,
    *,
    offsets: Mapping[str, int] | None = None,
) -> PipelineResult:
    """Steps 1-4 of thesis 5.7 on ``tracks`` (one per manipulator of ``task``; others are ignored).

    A track without its own ``force_threshold`` gets the task's (its first force_threshold tasklet's).
    Raises :class:`~shared.errors.DemonstrationRejected` when the demonstration does not fit the task and
    :class:`~shared.errors.InvalidInput` for malformed tracks.
    """
    s = settings or PipelineSettings()
    names = {tr.manipulator for tr in task.tracks}
    thresholds = force_thresholds_from_task(task)
    used = [
        tr if tr.force_threshold is not None else dataclasses.replace(tr, force_threshold=thresholds.get(tr.name))
        for tr in tracks
        if tr.name in names
    ]
    missing = sorted(names - {tr.name for tr in used})
    if missing:
        raise InvalidInput(f"No samples for track(s) {missing} of the task", field="tracks")
    events = detect_events(used, s.events, sync=sync_rules_from_task(task))  # step 1, both passes
    smoothed = {tr.name: smooth_events(tr.t, tr.xyz, events, tr.name, s.smoothing) for tr in used}  # step 2
    decomposition = decompose(task, used, events, s.decomposition)  # step 3
    features = extract_features(task, decomposition, used, smoothed, s.features)  # step 4
    return PipelineResult(
        task=task,
        tracks=used,
        events=events,
        smoothed=smoothed,
        decomposition=decomposition,
        features=features,
        offsets={tr.name: int((offsets or {}).get(tr.name, 0)) for tr in used},
    )


__all__ = [
    "PipelineResult",
    "PipelineSettings",
    "crop_tracks",
    "event_to_json",
    "primitive_to_json",
    "run_pipeline",
]
