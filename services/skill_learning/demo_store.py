"""A generated demonstration as a data set of the trajectory store, with its ground truth beside it (thesis 3.4.1, 5.7).

:func:`demonstration_npz` builds the export file that
:func:`~services.skill_learning.repository.import_npz` accepts, with the
streams and columns the recorder writes (:mod:`shared.store.streams`), one
arm per track, the arm found through the cell's ports (the track named
``right`` is the arm at port ``right``: ``arm1`` in the ARAMIS cell):

==========================  ===============================================================
stream                      what
==========================  ===============================================================
``arm.<a>.measured_cp``     tip pose (the tip position; the orientation along the shaft,
                            from the arm's trocar port to the tip) and the flange pose (on
                            the shaft's line, ``shaft + wrist + jaw`` lengths behind the tip,
                            same orientation). The generator has no arm, so no joints:
                            no ``measured_js`` stream.
``arm.<a>.gripper``         ``closed``, a sample at the start and at every change, as the
                            gateway publishes it
``arm.<a>.measured_cf``     ``fx fy fz`` at every sample (N, frame 0)
==========================  ===============================================================

The ground truth (:class:`~services.skill_learning.core.demonstration.GroundTruth`)
is kept in the data set's ``notes`` as JSON (``{"format":
"aramis-demo-truth/1", ...}``): it travels with the data set through export
and import, and needs no table of its own. The data set's ``program`` is
``"generated: knot tying"``; its ``operator`` names the generator's seed and
variant.

:func:`read_demonstration` reads a data set back into the arrays event
detection takes (gripper states held, forces on the pose times) and the
ground truth, when the notes hold one.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy.ext.asyncio import AsyncSession

from services.skill_learning import repository
from services.skill_learning.core.demonstration import TRUTH_FORMAT, Demonstration, GroundTruth
from services.skill_learning.core.events import TrackData
from shared.cell import CellConfig, load_cell
from shared.errors import InvalidInput
from shared.store.blocks import FloatArray
from shared.store.models import Dataset
from shared.store.streams import stream_key

PROGRAM = "generated: knot tying"
_TIP = ("tip_x", "tip_y", "tip_z", "tip_qw", "tip_qx", "tip_qy", "tip_qz")
_FLANGE = tuple(c.replace("tip_", "flange_") for c in _TIP)


@dataclass(frozen=True)
class ArmOfTrack:
    arm: str
    port: FloatArray  # (3,) trocar point, frame 0
    behind_tip: float  # m from the tip back to the flange along the shaft


def arms_of_tracks(cell: CellConfig, tracks: list[str]) -> dict[str, ArmOfTrack]:
    """Track name -> the arm at the port of that name."""
    ports = {p.name: np.asarray(p.position, dtype=np.float64) for p in cell.ports}
    out: dict[str, ArmOfTrack] = {}
    for name in tracks:
        arm = next((a for a in cell.arms if a.port == name), None)
        if arm is None or name not in ports or arm.instrument is None:
            raise InvalidInput(f"Cell {cell.name!r} has no instrument arm at a port named {name!r}", field="tracks")
        ins = arm.instrument
        behind = ins.shaft_length + ins.wrist_length + ins.jaw_length
        out[name] = ArmOfTrack(arm.name, ports[name], float(behind))
    return out


def _quaternion_x_along(d: FloatArray) -> FloatArray:
    """Unit quaternions (w, x, y, z), shape (N, 4), of the shortest rotations taking the x-axis onto ``d`` (N, 3)."""
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    w = 1.0 + d[:, 0]
    q = np.column_stack([w, np.zeros_like(w), -d[:, 2], d[:, 1]])  # axis x × d = (0, -d_z, d_y)
    flip = w < 1e-9  # d = -x: half a turn about z
    q[flip] = [0.0, 0.0, 0.0, 1.0]
    out: FloatArray = q / np.linalg.norm(q, axis=1, keepdims=True)
    return out


def demonstration_npz(demo: Demonstration, *, name: str, cell: CellConfig | None = None) -> bytes:
    """The export file (``aramis-dataset-npz/1``) of ``demo``, ground truth in the notes."""
    cell = cell or load_cell("aramis")
    arms = arms_of_tracks(cell, list(demo.tracks))
    arrays: dict[str, np.ndarray] = {}
    streams: dict[str, Any] = {}
    for track, s in demo.tracks.items():
        a = arms[track]
        shaft = s.xyz - a.port[None, :]
        q = _quaternion_x_along(shaft)
        unit = shaft / np.linalg.norm(shaft, axis=1, keepdims=True)
        flange = s.xyz - a.behind_tip * unit
        key = stream_key("arm", a.arm, "measured_cp")
        arrays[f"{key}/t"] = s.t
        arrays[f"{key}/values"] = np.column_stack([s.xyz, q, flange, q])
        streams[key] = {"columns": [*_TIP, *_FLANGE]}
        g = s.gripper.astype(np.float64)
        at = np.concatenate([[0], np.nonzero(np.diff(g) != 0)[0] + 1])
        key = stream_key("arm", a.arm, "gripper")
        arrays[f"{key}/t"] = s.t[at]
        arrays[f"{key}/values"] = g[at][:, None]
        streams[key] = {"columns": ["closed"]}
        key = stream_key("arm", a.arm, "measured_cf")
        arrays[f"{key}/t"] = s.t
        arrays[f"{key}/values"] = s.force
        streams[key] = {"columns": ["fx", "fy", "fz"]}
    truth = demo.truth
    meta = {
        "format": repository.EXPORT_FORMAT,
        "dataset": {
            "name": name,
            "program": PROGRAM,
            "operator": f"seed {truth.seed}, {truth.variant.value}",
            "cell": cell.name,
            "notes": truth.dumps(),
            "started": 0.0,
            "ended": demo.duration,
        },
        "streams": streams,
        "annotations": [],
    }
    arrays["meta"] = np.array(json.dumps(meta))
    out = io.BytesIO()
    np.savez_compressed(out, **arrays)  # type: ignore[arg-type]
    return out.getvalue()


async def store_demonstration(
    session: AsyncSession, demo: Demonstration, *, name: str, cell: CellConfig | None = None
) -> Dataset:
    """Write ``demo`` as a data set in the caller's transaction (one import: nothing is left on failure)."""
    return await repository.import_npz(session, data=demonstration_npz(demo, name=name, cell=cell))


def truth_of(dataset: Dataset) -> GroundTruth | None:
    """The ground truth in a data set's notes, or None when the notes hold none."""
    try:
        data = json.loads(dataset.notes)
    except ValueError:
        return None
    if not isinstance(data, dict) or data.get("format") != TRUTH_FORMAT:
        return None
    return GroundTruth.from_json(data)


def _held(t: FloatArray, t_src: FloatArray, v_src: FloatArray) -> FloatArray:
    """Zero-order hold of samples (t_src, v_src) onto ``t``; before the first sample, the first value."""
    i = np.searchsorted(t_src, t, side="right") - 1
    out: FloatArray = v_src[np.clip(i, 0, v_src.shape[0] - 1)]
    return out


async def read_demonstration(
    session: AsyncSession, *, dataset_id: int, cell: CellConfig | None = None, tracks: list[str] | None = None
) -> tuple[list[TrackData], GroundTruth | None]:
    """A data set's tracks as event detection takes them, and its ground truth (None if it has none).

    ``tracks``: which (default: every track whose arm has a ``measured_cp`` stream).
    """
    cell = cell or load_cell("aramis")
    ds = await repository.get_dataset(session, dataset_id=dataset_id)
    keys = {s.key for s in await repository.dataset_streams(session, dataset_id=dataset_id)}
    by_arm = {a.name: a.port for a in cell.arms if a.port is not None}
    names = tracks or [port for arm, port in by_arm.items() if stream_key("arm", arm, "measured_cp") in keys]
    arms = arms_of_tracks(cell, names)
    out: list[TrackData] = []
    for track in names:
        arm = arms[track].arm
        cp_key, grip_key, cf_key = (stream_key("arm", arm, what) for what in ("measured_cp", "gripper", "measured_cf"))
        cp = await repository.read_samples(session, dataset_id=dataset_id, stream=cp_key, limit=2**62)
        if cp.t.size == 0:
            raise InvalidInput(f"Data set {dataset_id} has no poses of {arm}", field="dataset_id")
        grip = force = None
        if grip_key in keys:
            g = await repository.read_samples(session, dataset_id=dataset_id, stream=grip_key, limit=2**62)
            grip = _held(cp.t, g.t, g.values[:, 0]) > 0.5
        if cf_key in keys:
            f = await repository.read_samples(session, dataset_id=dataset_id, stream=cf_key, limit=2**62)
            force = _held(cp.t, f.t, f.values)
        out.append(TrackData(track, cp.t, cp.values[:, :3], grip, force))
    return out, truth_of(ds)


__all__ = [
    "PROGRAM",
    "ArmOfTrack",
    "arms_of_tracks",
    "demonstration_npz",
    "read_demonstration",
    "store_demonstration",
    "truth_of",
]
