"""Feature extraction, step 4 of the demonstration pipeline (thesis 5.7.3, eq. 5.14-5.20).

Per tasklet type, what a primitive leaves in the task-specific knowledge base
(fig. 5.11). Every feature carries its source: track, tasklet, sample range
(``start``..``end`` inclusive, indices into the track's samples) and times.

* 2-D (eq. 5.14, ``planefit``). The primitive's smoothed samples are
  resampled by arc length (:data:`FeatureSettings.planar_points`), so a pause
  weighs no more than the path it interrupts, and two planes are fitted:

  - the thesis' regression ``z = a x + b y + c`` (directional distances),
  - total least squares: the normal is the last right-singular vector of the
    centred points (orthogonal distances).

  Which one is kept. The regression is a linear least-squares problem with
  the centred design matrix ``[x - x̄, y - ȳ]``; its condition number
  κ_reg = σ_max/σ_min grows without bound as the plane turns parallel to z
  (the points' x-y projection collapses onto a line). TLS is the same
  regression done in the points' own principal frame (normal coordinate
  against the two in-plane ones), whose condition number κ_tls = s1/s2 (the
  two largest singular values of the centred points) is the best any
  regression of these points can have. The regression is kept when
  ``κ_reg <= planefit_condition_ratio * κ_tls`` (default 2: for a round path,
  a plane up to about 60° from horizontal), else TLS. ``mse`` is the mean
  squared *orthogonal* distance of the points to the kept plane, whichever
  it is, so that one threshold means the same for steep and flat planes (the
  regression's directional MSE is 1/cos²θ times larger on a plane tilted by
  θ). A primitive with ``mse > planefit_max_mse`` rejects the demonstration
  (:class:`~shared.errors.DemonstrationRejected`, ``field`` = the tasklet,
  ``reason`` = ``not_planar``).

  The plane is returned as a point (the centroid), a unit normal and two
  in-plane unit axes ``u``, ``v`` with ``u × v = normal``, and the path as
  2-D coordinates ``((p - point)·u, (p - point)·v)`` with their times. The
  signs are fixed by the geometry, so a rigidly moved demonstration gives the
  same 2-D path: the normal is the side from which the path (closed by its
  chord) turns counter-clockwise, ``u`` is the principal in-plane direction
  with the chord start → end pointing along +u.

* Linear (5.7.3 item 2): start and end positions (of the smoothed track,
  which passes through the boundary samples) and the duration. The tracks
  carry tip positions only (no orientation), so no orientation is kept; the
  knowledge base gets positions.
* Force (item 3): start and end positions, the duration, and the maximum
  force vector: the sample of largest magnitude after a centred moving
  average of ``force_filter`` s (without it, the maximum of the raw samples
  picks the sensor noise's largest excursion), with its time.
* Synchronized (item 4, eq. 5.15-5.20): the partner 2-D primitive's smoothed
  points and this primitive's are resampled at ``sync_points`` equal time
  steps over the span both cover, and the map partner → this is fitted
  twice:

  - the similarity transform by SVD (Umeyama's method, the thesis' [208]):
    C = (1/n) Σ (p_i - p̄)(q_i - q̄)ᵀ = U S Vᵀ, R = U D Vᵀ with
    D = diag(1, 1, sign(det U · det V)), f = tr(S D) / σ_q², t = p̄ - f R q̄
    (eq. 5.16-5.20; D is the thesis' "sign of s3 and of the last row of U").
    R is always a proper rotation: a target that is the mirror image of the
    source is fitted as well as a rotation can, not reflected.
  - a full affine map by least squares on the centred points, ``p - p̄ =
    M (q - q̄)``, t = p̄ - M q̄. The partner is planar, so its points span two
    directions; a direction whose singular value is below ``affine_rcond``
    times the largest is taken as not spanned (numpy's ``lstsq`` rcond), so
    the map does not fit the noise along the partner's normal.

  Both resampled point sets are kept (``partner_path``, ``track_path``): the
  knowledge base fits step 5's learned mapping over several demonstrations
  on exactly these points.

  Residuals are RMS point distances (m). The affine map has 12 parameters
  against the similarity's 7 and always fits at least as well, so the
  similarity is kept unless the affine map is clearly better: its residual
  below ``affine_min_improvement`` times the similarity's and the
  similarity's above ``affine_noise_floor`` (a residual at the noise level
  has nothing left that an affine map could explain).

:func:`extract_features` runs this over a whole :class:`Decomposition`, in
task order, and raises the first rejection.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from services.skill_learning.core.decomposition import Decomposition, Primitive
from services.skill_learning.core.events import TrackData, _moving_average
from services.skill_learning.core.smoothing import _interp, resample_by_arc_length, smooth_track
from services.skill_learning.core.tasks import Task, TaskletType
from shared.errors import DemonstrationRejected, InvalidInput

FloatArray = npt.NDArray[np.float64]

FEATURES_FORMAT = "aramis-features/1"


@dataclass(frozen=True)
class FeatureSettings:
    planar_points: int = 200  # ours: resampled points of a 2-D primitive
    planefit_max_mse: float = 1.0e-6  # m², ours: RMS 1 mm off the plane
    planefit_condition_ratio: float = 2.0  # ours: see the module docstring
    sync_points: int = 200  # ours: points of the synchronized mapping
    affine_rcond: float = 1.0e-2  # ours: relative singular value below which a direction is not spanned
    affine_min_improvement: float = 0.5  # ours: the affine residual must be below this times the similarity's
    affine_noise_floor: float = 0.2e-3  # m, ours: a similarity residual below this is kept
    force_filter: float = 0.015  # s, ours: the same smoothing as the force event detector's

    def __post_init__(self) -> None:
        for name in ("planar_points", "sync_points"):
            if getattr(self, name) < 3:
                raise InvalidInput(f"Expected {name} >= 3, got {getattr(self, name)}", field=name)
        for name in ("planefit_max_mse", "affine_rcond", "affine_noise_floor", "force_filter"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InvalidInput(f"Expected {name} >= 0, got {value}", field=name)
        if not (math.isfinite(self.planefit_condition_ratio) and self.planefit_condition_ratio >= 1):
            raise InvalidInput(
                f"Expected planefit_condition_ratio >= 1, got {self.planefit_condition_ratio}",
                field="planefit_condition_ratio",
            )
        if not 0 < self.affine_min_improvement <= 1:
            raise InvalidInput(
                f"Expected 0 < affine_min_improvement <= 1, got {self.affine_min_improvement}",
                field="affine_min_improvement",
            )


def _vec(x: FloatArray) -> list[float]:
    return [float(v) for v in np.asarray(x, dtype=np.float64).ravel()]


def _mat(x: FloatArray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(x, dtype=np.float64)]


# --- plane fit (eq. 5.14) ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Plane:
    """A fitted plane: ``point`` on it, unit ``normal``, in-plane unit axes ``u``, ``v`` (u × v = normal).

    ``method`` is ``"regression"`` (eq. 5.14) or ``"tls"``; ``mse`` the mean squared orthogonal distance of the
    points (m²); ``coefficients`` the regression's (a, b, c) of z = a x + b y + c, None where it is singular;
    ``condition_regression`` and ``condition_tls`` the condition numbers the choice was made on.
    """

    point: FloatArray
    normal: FloatArray
    u: FloatArray
    v: FloatArray
    method: Literal["regression", "tls"]
    mse: float
    coefficients: tuple[float, float, float] | None
    condition_regression: float
    condition_tls: float

    def coordinates(self, points: npt.ArrayLike) -> FloatArray:
        """2-D coordinates (M, 2) of ``points`` (M, 3) projected onto the plane."""
        d = np.asarray(points, dtype=np.float64) - self.point
        out: FloatArray = np.column_stack([d @ self.u, d @ self.v])
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "point": _vec(self.point),
            "normal": _vec(self.normal),
            "u": _vec(self.u),
            "v": _vec(self.v),
            "method": self.method,
            "mse": self.mse,
            "coefficients": None if self.coefficients is None else list(self.coefficients),
            "condition_regression": _finite_or_none(self.condition_regression),
            "condition_tls": _finite_or_none(self.condition_tls),
        }


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _condition(m: FloatArray) -> float:
    s = np.linalg.svd(m, compute_uv=False)
    if s.size == 0 or s[-1] <= s[0] * 1e-15:
        return math.inf
    return float(s[0] / s[-1])


def _signed_area(q: FloatArray) -> float:
    """Shoelace area of the 2-D path ``q`` closed by its chord; > 0 counter-clockwise."""
    x, y = q[:, 0], q[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def planefit(points: npt.ArrayLike, condition_ratio: float = 2.0) -> Plane:
    """Fit a plane to ``points`` (M, 3), M >= 3 (thesis 5.7.3 eq. 5.14, and TLS; see the module docstring)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise InvalidInput(f"Expected points with shape (M, 3), M >= 3, got {p.shape}", field="points")
    if not np.all(np.isfinite(p)):
        raise InvalidInput("points hold NaN or infinite values", field="points")
    c = p.mean(axis=0)
    d = p - c
    _, s, vt = np.linalg.svd(d, full_matrices=False)
    e1, normal = vt[0], vt[2]
    cond_tls = float(s[0] / s[1]) if s[1] > s[0] * 1e-15 else math.inf
    cond_reg = _condition(d[:, :2])
    coefficients: tuple[float, float, float] | None = None
    method: Literal["regression", "tls"] = "tls"
    if math.isfinite(cond_reg):
        design = np.column_stack([p[:, 0], p[:, 1], np.ones(p.shape[0])])
        (a, b, cc), *_ = np.linalg.lstsq(design, p[:, 2], rcond=None)
        coefficients = (float(a), float(b), float(cc))
        if cond_reg <= condition_ratio * cond_tls:
            method = "regression"
            n = np.array([-a, -b, 1.0])
            normal = n / np.linalg.norm(n)
            # the principal direction, laid into the regression plane
            e1 = e1 - (e1 @ normal) * normal
            e1 /= np.linalg.norm(e1)
    u = e1
    v = np.cross(normal, u)
    q = np.column_stack([d @ u, d @ v])
    if _signed_area(q) < 0:  # view the path from the side where it turns counter-clockwise
        normal, v = -normal, -v
    if (p[-1] - p[0]) @ u < 0:  # a half turn about the normal keeps the handedness
        u, v = -u, -v
    mse = float(np.mean((d @ normal) ** 2))
    return Plane(c, normal, u, v, method, mse, coefficients, cond_reg, cond_tls)


# --- point-set maps (eq. 5.15-5.20) --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Similarity:
    """target ≈ scale · rotation @ source + translation; ``rms`` the residual (units of the points)."""

    rotation: FloatArray
    scale: float
    translation: FloatArray
    rms: float

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        out: FloatArray = self.scale * np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation
        return out

    def to_json(self) -> dict[str, Any]:
        return {
            "rotation": _mat(self.rotation),
            "scale": self.scale,
            "translation": _vec(self.translation),
            "rms": self.rms,
        }


@dataclass(frozen=True)
class Affine:
    """target ≈ matrix[:, :3] @ source + matrix[:, 3]; ``rms`` the residual (units of the points)."""

    matrix: FloatArray
    rms: float

    def apply(self, points: npt.ArrayLike) -> FloatArray:
        p = np.asarray(points, dtype=np.float64)
        out: FloatArray = p @ self.matrix[:, :3].T + self.matrix[:, 3]
        return out

    def to_json(self) -> dict[str, Any]:
        return {"matrix": _mat(self.matrix), "rms": self.rms}


def _pair(source: npt.ArrayLike, target: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    q = np.asarray(source, dtype=np.float64)
    p = np.asarray(target, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] < 2:
        raise InvalidInput(f"Expected source with shape (n, D), n >= 2, got {q.shape}", field="source")
    if p.shape != q.shape:
        raise InvalidInput(f"Expected target with the source's shape {q.shape}, got {p.shape}", field="target")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(p))):
        raise InvalidInput("source and target must be finite", field="source")
    return q, p


def _rms(a: FloatArray, b: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def similarity_transform(source: npt.ArrayLike, target: npt.ArrayLike) -> Similarity:
    """The similarity (rotation, uniform scale, translation) that maps ``source`` (n, D) onto ``target`` (n, D)
    in the least-squares sense, by SVD (thesis eq. 5.16-5.20, Umeyama's method); the rotation is proper."""
    q, p = _pair(source, target)
    qm, pm = q.mean(axis=0), p.mean(axis=0)
    qc, pc = q - qm, p - pm
    var_q = float(np.mean(np.sum(qc**2, axis=1)))  # σ²_P of eq. 5.18
    dim = q.shape[1]
    if var_q <= 0.0:  # a source that does not move: a translation is all there is
        rot = np.eye(dim)
        return Similarity(rot, 1.0, pm - qm, _rms(q + (pm - qm), p))
    cov = pc.T @ qc / q.shape[0]  # eq. 5.16
    u, s, vt = np.linalg.svd(cov)
    sign = np.ones(dim)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:  # a reflection: flip the weakest direction
        sign[-1] = -1.0
    rot = (u * sign) @ vt  # eq. 5.19 with the sign correction
    scale = float(np.sum(s * sign) / var_q)  # eq. 5.18
    trans = pm - scale * rot @ qm  # eq. 5.20
    sim = Similarity(rot, scale, trans, 0.0)
    return Similarity(rot, scale, trans, _rms(sim.apply(q), p))


def affine_transform(source: npt.ArrayLike, target: npt.ArrayLike, rcond: float = 1.0e-2) -> Affine:
    """The affine map ``target ≈ M source + t`` by least squares on the centred points; directions of
    ``source`` with a singular value below ``rcond`` times the largest are not fitted (mapped to nothing)."""
    q, p = _pair(source, target)
    qm, pm = q.mean(axis=0), p.mean(axis=0)
    x, *_ = np.linalg.lstsq(q - qm, p - pm, rcond=rcond)
    lin = x.T
    matrix = np.column_stack([lin, pm - lin @ qm])
    aff = Affine(matrix, 0.0)
    return Affine(matrix, _rms(aff.apply(q), p))


# --- features ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Features:
    """What every primitive's features carry: where they came from."""

    tasklet: str
    track: str
    type: TaskletType
    start: int
    end: int
    t_start: float
    t_end: float

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start

    def _base(self) -> dict[str, Any]:
        return {
            "format": FEATURES_FORMAT,
            "tasklet": self.tasklet,
            "track": self.track,
            "type": self.type.value,
            "start": self.start,
            "end": self.end,
            "t_start": self.t_start,
            "t_end": self.t_end,
            "duration": self.duration,
        }

    def to_json(self) -> dict[str, Any]:
        return self._base()


@dataclass(frozen=True, kw_only=True)
class LinearFeatures(Features):
    """Linear (and the base of force and synchronized): start and end tip positions (m, frame 0)."""

    start_position: FloatArray
    end_position: FloatArray

    def to_json(self) -> dict[str, Any]:
        return {**self._base(), "start_position": _vec(self.start_position), "end_position": _vec(self.end_position)}


@dataclass(frozen=True, kw_only=True)
class ForceFeatures(LinearFeatures):
    max_force: FloatArray  # N, frame 0
    t_max_force: float  # s
    index_max_force: int  # sample index into the track

    def to_json(self) -> dict[str, Any]:
        return {
            **super().to_json(),
            "max_force": _vec(self.max_force),
            "max_force_magnitude": float(np.linalg.norm(self.max_force)),
            "t_max_force": self.t_max_force,
            "index_max_force": self.index_max_force,
        }


@dataclass(frozen=True, kw_only=True)
class PlanarFeatures(Features):
    plane: Plane
    t: FloatArray  # (M,) s
    path: FloatArray  # (M, 2) m, plane coordinates

    @property
    def mse(self) -> float:
        return self.plane.mse

    def to_json(self) -> dict[str, Any]:
        return {
            **self._base(),
            "plane": self.plane.to_json(),
            "t": _vec(self.t),
            "path": _mat(self.path),
        }


@dataclass(frozen=True, kw_only=True)
class SynchronizedFeatures(LinearFeatures):
    """The map from the partner's points to this primitive's; ``chosen`` names the one kept."""

    partner: str
    t_common: tuple[float, float]  # s, the span the mapping was fitted on
    points: int
    similarity: Similarity
    affine: Affine
    chosen: Literal["similarity", "affine"]
    partner_path: FloatArray  # (points, 3) m, the partner's resampled points the maps were fitted on
    track_path: FloatArray  # (points, 3) m, this primitive's, at the same times

    @property
    def residual(self) -> float:
        return self.similarity.rms if self.chosen == "similarity" else self.affine.rms

    def to_json(self) -> dict[str, Any]:
        return {
            **super().to_json(),
            "partner": self.partner,
            "t_common": list(self.t_common),
            "points": self.points,
            "similarity": self.similarity.to_json(),
            "affine": self.affine.to_json(),
            "chosen": self.chosen,
            "residual": self.residual,
            "partner_path": _mat(self.partner_path),
            "track_path": _mat(self.track_path),
        }


# --- per primitive -------------------------------------------------------------------------------------------------


@dataclass
class _Samples:
    t: FloatArray
    xyz: FloatArray
    smooth: FloatArray
    force: FloatArray | None


def _reject(p: Primitive, reason: str, message: str, **details: Any) -> DemonstrationRejected:
    return DemonstrationRejected(
        f"Demonstration rejected at tasklet {p.tasklet!r} ({p.type.value}) on track {p.track!r}: {message}",
        field=p.tasklet,
        tasklet=p.tasklet,
        track=p.track,
        reason=reason,
        **details,
    )


def _base(p: Primitive) -> dict[str, Any]:
    return {
        "tasklet": p.tasklet,
        "track": p.track,
        "type": p.type,
        "start": p.start,
        "end": p.end,
        "t_start": p.t_start,
        "t_end": p.t_end,
    }


def _planar(p: Primitive, sm: _Samples, s: FeatureSettings) -> PlanarFeatures:
    r = resample_by_arc_length(sm.t[p.start : p.end + 1], sm.smooth[p.start : p.end + 1], s.planar_points)
    plane = planefit(r.points, s.planefit_condition_ratio)
    if plane.mse > s.planefit_max_mse:
        raise _reject(
            p,
            "not_planar",
            f"its points are {math.sqrt(plane.mse) * 1e3:.2f} mm RMS off their best plane, more than the "
            f"{math.sqrt(s.planefit_max_mse) * 1e3:.2f} mm a 2-D movement may have (planefit, thesis 5.7.3)",
            mse=plane.mse,
            max_mse=s.planefit_max_mse,
        )
    return PlanarFeatures(**_base(p), plane=plane, t=r.t, path=plane.coordinates(r.points))


def _linear(p: Primitive, sm: _Samples) -> LinearFeatures:
    return LinearFeatures(**_base(p), start_position=sm.smooth[p.start].copy(), end_position=sm.smooth[p.end].copy())


def _force(p: Primitive, sm: _Samples, s: FeatureSettings, k: int) -> ForceFeatures:
    if sm.force is None:
        raise InvalidInput(
            f"Force tasklet {p.tasklet!r} needs the forces of track {p.track!r}", field=f"tracks[{k}].force"
        )
    dt = float(np.median(np.diff(sm.t))) if sm.t.shape[0] > 1 else 1.0
    f = _moving_average(sm.force, max(1, round(s.force_filter / dt)))[p.start : p.end + 1]
    i = int(np.argmax(np.linalg.norm(f, axis=1)))
    return ForceFeatures(
        **_base(p),
        start_position=sm.smooth[p.start].copy(),
        end_position=sm.smooth[p.end].copy(),
        max_force=f[i].copy(),
        t_max_force=float(sm.t[p.start + i]),
        index_max_force=p.start + i,
    )


def _synchronized(
    p: Primitive, partner: Primitive, sm: _Samples, sm_partner: _Samples, s: FeatureSettings
) -> SynchronizedFeatures:
    t0, t1 = max(p.t_start, partner.t_start), min(p.t_end, partner.t_end)
    if not t1 > t0:
        raise _reject(
            p,
            "no_common_span",
            f"it and its partner {partner.tasklet!r} share no time span "
            f"({p.t_start:.3f}-{p.t_end:.3f} s against {partner.t_start:.3f}-{partner.t_end:.3f} s)",
        )
    t_new = np.linspace(t0, t1, s.sync_points)
    q, target = _interp(t_new, sm_partner.t, sm_partner.smooth), _interp(t_new, sm.t, sm.smooth)
    sim = similarity_transform(q, target)
    aff = affine_transform(q, target, s.affine_rcond)
    better = aff.rms < s.affine_min_improvement * sim.rms and sim.rms > s.affine_noise_floor
    return SynchronizedFeatures(
        **_base(p),
        start_position=sm.smooth[p.start].copy(),
        end_position=sm.smooth[p.end].copy(),
        partner=partner.tasklet,
        t_common=(float(t0), float(t1)),
        points=s.sync_points,
        similarity=sim,
        affine=aff,
        chosen="affine" if better else "similarity",
        partner_path=q,
        track_path=target,
    )


def _samples(
    task: Task,
    decomposition: Decomposition,
    tracks: Sequence[TrackData],
    smoothed: Mapping[str, npt.ArrayLike] | None,
) -> tuple[dict[str, _Samples], dict[str, int]]:
    names = {tr.manipulator for tr in task.tracks}
    out: dict[str, _Samples] = {}
    index: dict[str, int] = {}
    for k, tr in enumerate(tracks):
        if tr.name not in names or tr.name in out:
            continue
        t = np.asarray(tr.t, dtype=np.float64)
        n = t.shape[0]
        if t.ndim != 1 or n < 2 or not np.all(np.diff(t) > 0):
            raise InvalidInput(
                f"Expected tracks[{k}].t strictly increasing with shape (N,), N >= 2", field=f"tracks[{k}].t"
            )
        xyz = np.asarray(tr.xyz, dtype=np.float64)
        if xyz.shape != (n, 3) or not np.all(np.isfinite(xyz)):
            raise InvalidInput(f"Expected tracks[{k}].xyz finite with shape ({n}, 3)", field=f"tracks[{k}].xyz")
        force = None
        if tr.force is not None:
            force = np.asarray(tr.force, dtype=np.float64)
            if force.shape != (n, 3) or not np.all(np.isfinite(force)):
                raise InvalidInput(f"Expected tracks[{k}].force finite with shape ({n}, 3)", field=f"tracks[{k}].force")
        prims = decomposition.of_track(tr.name)
        if any(not 0 <= q.start < q.end <= n - 1 for q in prims):
            raise InvalidInput(
                f"The primitives of track {tr.name!r} lie outside its {n} samples", field="decomposition"
            )
        if smoothed is not None and tr.name in smoothed:
            sm = np.asarray(smoothed[tr.name], dtype=np.float64)
            if sm.shape != (n, 3) or not np.all(np.isfinite(sm)):
                raise InvalidInput(f"Expected smoothed[{tr.name!r}] finite with shape ({n}, 3)", field="smoothed")
        else:
            # the boundaries are the event points of this decomposition: they stay exact
            knots = np.array(sorted({i for q in prims for i in (q.start, q.end)}), dtype=np.int64)
            sm = smooth_track(t, xyz, knots)
        out[tr.name] = _Samples(t, xyz, sm, force)
        index[tr.name] = k
    for name in names:
        if name not in out:
            raise InvalidInput(f"No samples for track {name!r} of the task", field="tracks")
    return out, index


def extract_features(
    task: Task,
    decomposition: Decomposition,
    tracks: Sequence[TrackData],
    smoothed: Mapping[str, npt.ArrayLike] | None = None,
    settings: FeatureSettings | None = None,
) -> dict[str, Features]:
    """Tasklet id → the features of its primitive (thesis 5.7.3), in task order, or the first rejection.

    task          : the task ``decomposition`` was made for
    decomposition : from :func:`~services.skill_learning.core.decomposition.decompose`
    tracks        : the samples it was made on (``t``, ``xyz``; ``force`` for force tasklets)
    smoothed      : manipulator → smoothed positions (N, 3), e.g. from
                    :func:`~services.skill_learning.core.smoothing.smooth_events`; a track not given is
                    smoothed here with the primitive boundaries as the points kept exactly
    settings      : :class:`FeatureSettings`

    :class:`DemonstrationRejected` (``field`` = the tasklet, ``details["reason"]``): ``not_planar`` (a 2-D
    primitive's MSE above ``planefit_max_mse``), ``no_common_span`` (a synchronized primitive and its partner
    do not overlap in time).
    """
    s = settings or FeatureSettings()
    samples, index = _samples(task, decomposition, tracks, smoothed)
    out: dict[str, Features] = {}
    for track in task.tracks:
        for tl in track.tasklets:
            try:
                p = decomposition[tl.id]
            except KeyError as exc:
                raise InvalidInput(f"The decomposition has no primitive for {tl.id!r}", field="decomposition") from exc
            sm = samples[p.track]
            if tl.type is TaskletType.PLANAR:
                out[tl.id] = _planar(p, sm, s)
            elif tl.type is TaskletType.FORCE:
                out[tl.id] = _force(p, sm, s, index[p.track])
            elif tl.type is TaskletType.SYNCHRONIZED:
                if tl.partner is None:
                    raise InvalidInput(f"Synchronized tasklet {tl.id!r} has no partner", field=tl.id)
                partner = decomposition[tl.partner]
                out[tl.id] = _synchronized(p, partner, sm, samples[partner.track], s)
            else:
                out[tl.id] = _linear(p, sm)
    return out


def features_to_json(features: Mapping[str, Features]) -> dict[str, dict[str, Any]]:
    """Tasklet id → JSON-serializable features, for the knowledge base."""
    return {tid: f.to_json() for tid, f in features.items()}
