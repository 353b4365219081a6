"""The task-specific part of the knowledge base (thesis 5.7.3, fig. 5.11, and 6.2 for several demonstrations).

Input: per accepted demonstration, the JSON features of every tasklet
(:func:`~services.skill_learning.core.features.features_to_json`) and where they came from
(:class:`DemonstrationFeatures`: the demonstration, the data set, per track the stream and the sample offset
of a cut time range). Output (:func:`knowledge_base`, JSON-serializable)::

    {"format": "aramis-kb/1", "task": name, "demonstrations": [ids],
     "tasklets": {tasklet id: {
         "track", "type", "count",
         "instances": [{"demonstration_id", "dataset_id", "stream", "sample_start", "sample_end",
                        "t_start", "t_end", "features"}],
         "mean": {...},          # linear, force, synchronized: averaged parameters
         "primitives": [...],    # 2-D: every demonstration's path, aligned onto the first
         "mean_path": [[u, v]],  # 2-D: the mean of the aligned paths
         "mapping": {...}, "mapping_reason": None}}}  # synchronized: step 5's mapping

* Pointers. ``sample_start`` / ``sample_end`` are indices into the stored stream (inclusive): the features'
  own ``start`` / ``end`` plus the track's offset.
* Averages (6.2: "the parameters of linear and force-controlled primitives are averaged"): start and end
  positions, duration, and for force tasklets the maximum force vector and its magnitude; a synchronized
  tasklet is a linear one whose positions follow its partner, so its positions and duration are averaged as
  well, and its mapping's similarity scale. Plain arithmetic means over the demonstrations.
* 2-D primitives (6.2: grouped per tasklet). Each path is the features' arc-length resampled path in the
  plane's own coordinates (same point count for every demonstration), so point i of one path corresponds to
  point i of another. Paths are aligned onto the first demonstration's by the SVD similarity transform of
  eq. 5.16-5.20 (:func:`~services.skill_learning.core.features.similarity_transform`, in 2-D), which removes
  where in its plane and how turned the winding was; the transform and its residual are kept with each
  path. Paths of different point counts are listed unaligned (``aligned: false``).
* Synchronized tasklets (1.3, 6.2: the dependency function "over multiple data sets"): besides the averages,
  ``mapping`` is step 5's choice between the affine map and the learned network
  (:func:`~services.skill_learning.core.sync_learning.fit_sync_mapping`, held out one demonstration at a
  time), fitted on every demonstration's resampled pairs (the features' ``partner_path`` and
  ``track_path``). Ours: the pairs are taken as *displacements from the common span's first point*, ``p_i -
  p_0 -> q_i - q_0``, and ``mapping["frame"]`` says so. The thesis maps absolute points of one demonstration;
  pooled over demonstrations that start at different places, absolute points put every demonstration's start
  offset into the residual, and a knot tied at a new place (fig. 1.2) needs the follower's movement relative
  to its own start, not a copy of the demonstration's positions. A demonstration whose stored features carry
  no paths (stored before paths were kept) leaves ``mapping`` None with the reason in ``mapping_reason``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.skill_learning.core.features import similarity_transform
from services.skill_learning.core.sync_learning import fit_sync_mapping
from services.skill_learning.core.tasks import Task, TaskletType
from shared.errors import InvalidInput

KB_FORMAT = "aramis-kb/1"


@dataclass(frozen=True)
class DemonstrationFeatures:
    """One accepted demonstration's features (tasklet id -> ``features_to_json`` entry) and their source."""

    demonstration_id: int
    dataset_id: int
    features: Mapping[str, Mapping[str, Any]]
    streams: Mapping[str, str] = field(default_factory=dict)  # manipulator -> stream key
    offsets: Mapping[str, int] = field(default_factory=dict)  # manipulator -> first sample of the cut


def _mean_vec(rows: list[Mapping[str, Any]], key: str) -> list[float] | None:
    vals = [r[key] for r in rows if key in r]
    if len(vals) != len(rows) or not vals:
        return None
    return [float(x) for x in np.mean(np.asarray(vals, dtype=np.float64), axis=0)]


def _mean_num(rows: list[Mapping[str, Any]], key: str) -> float | None:
    vals = [float(r[key]) for r in rows if key in r]
    if len(vals) != len(rows) or not vals:
        return None
    return float(np.mean(vals))


def _mean(kind: TaskletType, rows: list[Mapping[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "start_position": _mean_vec(rows, "start_position"),
        "end_position": _mean_vec(rows, "end_position"),
        "duration": _mean_num(rows, "duration"),
    }
    if kind is TaskletType.FORCE:
        out["max_force"] = _mean_vec(rows, "max_force")
        out["max_force_magnitude"] = _mean_num(rows, "max_force_magnitude")
    if kind is TaskletType.SYNCHRONIZED:
        sims = [r["similarity"] for r in rows if isinstance(r.get("similarity"), Mapping)]
        out["similarity_scale"] = _mean_num(sims, "scale") if len(sims) == len(rows) else None
    return out


def _paths(rows: list[Mapping[str, Any]], ids: list[int]) -> tuple[list[dict[str, Any]], list[list[float]] | None]:
    paths = [np.asarray(r.get("path", []), dtype=np.float64) for r in rows]
    ref = paths[0]
    same = all(p.ndim == 2 and p.shape == ref.shape and p.shape[0] >= 2 for p in paths)
    out: list[dict[str, Any]] = []
    aligned: list[np.ndarray] = []
    for demo_id, p in zip(ids, paths, strict=True):
        if not same:
            out.append({"demonstration_id": demo_id, "aligned": False, "path": p.tolist()})
            continue
        sim = similarity_transform(p, ref)  # thesis eq. 5.16-5.20, onto the first demonstration's path
        q = sim.apply(p)
        aligned.append(q)
        out.append({"demonstration_id": demo_id, "aligned": True, "alignment": sim.to_json(), "path": q.tolist()})
    mean_path = np.mean(np.stack(aligned), axis=0).tolist() if aligned else None
    return out, mean_path


def _sync_mapping(rows: list[Mapping[str, Any]], seed: int) -> tuple[dict[str, Any] | None, str | None]:
    pairs = []
    for k, r in enumerate(rows):
        if "partner_path" not in r or "track_path" not in r:
            return None, f"the features of demonstration {k + 1} of {len(rows)} carry no resampled paths"
        p = np.asarray(r["partner_path"], dtype=np.float64)
        q = np.asarray(r["track_path"], dtype=np.float64)
        if p.ndim != 2 or p.shape != q.shape or p.shape[0] < 2 or p.shape[1] != 3:
            return None, f"the paths of demonstration {k + 1} of {len(rows)} are not two (M, 3) arrays"
        pairs.append((p - p[0], q - q[0]))
    body = fit_sync_mapping(pairs, seed=seed).to_json()
    body["frame"] = "displacement_from_span_start"
    return body, None


def knowledge_base(task: Task, demonstrations: Sequence[DemonstrationFeatures], *, seed: int = 0) -> dict[str, Any]:
    """The task-specific knowledge base of ``task`` from its accepted demonstrations (see the module docstring).

    A demonstration lacking a tasklet's features raises :class:`InvalidInput` (``field`` = the tasklet).
    With no demonstrations every tasklet is listed with ``count`` 0. ``seed`` initialises the synchronization
    networks, so the same demonstrations give the same knowledge base.
    """
    ids = [d.demonstration_id for d in demonstrations]
    tasklets: dict[str, Any] = {}
    for track in task.tracks:
        name = track.manipulator
        for tl in track.tasklets:
            rows: list[Mapping[str, Any]] = []
            instances = []
            for d in demonstrations:
                f = d.features.get(tl.id)
                if f is None:
                    raise InvalidInput(
                        f"Demonstration {d.demonstration_id} has no features for tasklet {tl.id!r}", field=tl.id
                    )
                rows.append(f)
                off = int(d.offsets.get(name, 0))
                instances.append(
                    {
                        "demonstration_id": d.demonstration_id,
                        "dataset_id": d.dataset_id,
                        "stream": d.streams.get(name),
                        "sample_start": off + int(f["start"]),
                        "sample_end": off + int(f["end"]),
                        "t_start": float(f["t_start"]),
                        "t_end": float(f["t_end"]),
                        "features": dict(f),
                    }
                )
            entry: dict[str, Any] = {"track": name, "type": tl.type.value, "count": len(rows), "instances": instances}
            if rows:
                if tl.type is TaskletType.PLANAR:
                    entry["primitives"], entry["mean_path"] = _paths(rows, ids)
                else:
                    entry["mean"] = _mean(tl.type, rows)
                if tl.type is TaskletType.SYNCHRONIZED:
                    entry["mapping"], entry["mapping_reason"] = _sync_mapping(rows, seed)
            tasklets[tl.id] = entry
    return {"format": KB_FORMAT, "task": task.name, "demonstrations": ids, "tasklets": tasklets}


__all__ = ["KB_FORMAT", "DemonstrationFeatures", "knowledge_base"]
