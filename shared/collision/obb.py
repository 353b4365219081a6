"""Oriented bounding boxes and their overlap test (thesis 3.2).

The collision check of the thesis wraps every moving part of a robot in an
oriented bounding box (OBB): the axis-aligned box (AABB) of the untransformed
CAD part, moved with the part (thesis 3.2, fig. 3.6). Robot pairs are first
compared through the AABB around all boxes of each robot (the broad phase,
:func:`aabb_union`, :func:`aabb_overlap`) and only then box by box
(:func:`obb_overlap`, :func:`obb_overlap_pairs`). Everything here is pure NumPy
and works on batches: an :class:`OBBs` holds boxes of any batch shape ``(...)``.

Choices
-------
* **Separating-axis test instead of the thesis' corner/edge test.** The thesis
  follows Coin's algorithm: move B into the frame of A, test B's corners against
  A's interval, then B's twelve edges against A's six faces, then A's corners
  against B. For two convex boxes the separating-axis theorem (SAT) is exact:
  two boxes are disjoint if and only if their projections are disjoint on one of
  15 axes, the 3 face normals of A, the 3 of B and the 9 cross products of an
  edge direction of A with one of B (Gottschalk, Lin and Manocha 1996; Ericson,
  *Real-Time Collision Detection*, 4.4.1). It takes a fixed, branch-free
  sequence of about 200 flops per pair, which vectorizes over millions of pairs,
  where the corner/edge test needs 8 + 8 corner checks and 72 edge-face
  intersections. The thesis test also has a gap: after the corner and edge
  checks of B against A it repeats only the *corner* check with the roles
  swapped, which misses a thin box A that passes straight through a face of B
  (a rod through a plate: no corner of either box lies in the other and no
  edge of B meets a face of A); the edges of A must be tested against the
  faces of B as well. Its edge-face formula ``P = S + (min_A^x - min(B5x, B6x)) e``
  also needs the step divided by the x component of ``e`` (the line parameter
  of the plane crossing is ``(min_A^x - S_x) / e_x`` for a unit ``e``). SAT has
  neither subtlety.
* **The touching tolerance.** On an axis ``L`` with the centre offset ``T`` and
  the projected radii ``r_A``, ``r_B``, a pair counts as separated only when
  ``|T . L| - (r_A + r_B) > tol |L| + OVERLAP_RTOL * S``, where ``S`` is the
  pair's scale ``|T|_1 + sum(half_A) + sum(half_B)``. So boxes closer than
  ``tol`` (:data:`OVERLAP_TOL`, 1 nm) count as touching, and touching counts as
  colliding: the test errs on the safe side. 1 nm is far below the accuracy of
  any CAD box, so the test is not measurably conservative. The relative term
  (:data:`OVERLAP_RTOL`, 1e-12, about 4500 machine epsilons) bounds the rounding
  error of the left-hand side, which is absolute (it does not shrink with
  ``|L|``), so a "separated" answer is never a rounding artefact.
* **Near-parallel edges.** For an edge of A almost parallel to one of B the
  cross product ``L`` is almost zero and its direction is noise. The relative
  term above is the epsilon of Gottschalk and Ericson: ``|T . L|`` is at most
  ``|T| |L|``, so an axis with ``|L| < OVERLAP_RTOL`` can never separate and is
  skipped without a branch. Skipping axes only ever turns "separated" into
  "colliding". When edges are exactly parallel the face normals contain a
  separating axis whenever one exists, so nothing is lost there.
* **AABB of an OBB.** The thesis takes the min and max over the eight corners;
  :meth:`OBBs.aabb` uses the equal closed form ``centre -/+ |R| half``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.errors import InvalidInput
from shared.kinematics.transforms import as_points, as_rotation, as_transform

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Absolute touching tolerance in metres: boxes whose gap along every axis is at most this collide.
OVERLAP_TOL = 1e-9
#: Relative guard against rounding, times the pair's scale ``|T|_1 + sum(half_A) + sum(half_B)``.
OVERLAP_RTOL = 1e-12
#: Cross-product axes shorter than this are left out of :func:`obb_separation` (their direction is noise).
SEPARATION_AXIS_MIN = 1e-6

#: Corner ``k`` of a box takes ``+half_i`` along axis ``i`` where bit ``i`` of ``k`` is set, else ``-half_i``.
CORNER_SIGNS: FloatArray = np.array([[1.0 if k >> i & 1 else -1.0 for i in range(3)] for k in range(8)])


@dataclass(frozen=True, eq=False)
class OBBs:
    """A batch of oriented boxes, batch shape ``(...)``.

    centre : array, shape (..., 3)     box centre in the basis frame, m
    R      : array, shape (..., 3, 3)  box axes as columns (a rotation)
    half   : array, shape (..., 3)     half extents along the box axes, m, >= 0

    The three arrays are broadcast to one batch shape on construction.
    Raises :class:`InvalidPose` for non-finite values or a non-rotation ``R``,
    :class:`InvalidInput` for a negative half extent.
    """

    centre: FloatArray
    R: FloatArray
    half: FloatArray

    def __post_init__(self) -> None:
        centre = as_points(self.centre, "centre")
        R = as_rotation(self.R, "R")
        half = _as_half(self.half, "half")
        try:
            shape = np.broadcast_shapes(centre.shape[:-1], R.shape[:-2], half.shape[:-1])
        except ValueError as exc:
            raise InvalidInput(
                f"OBBs batch shapes do not broadcast: centre {centre.shape}, R {R.shape}, half {half.shape}",
                field="centre",
            ) from exc
        object.__setattr__(self, "centre", np.broadcast_to(centre, (*shape, 3)))
        object.__setattr__(self, "R", np.broadcast_to(R, (*shape, 3, 3)))
        object.__setattr__(self, "half", np.broadcast_to(half, (*shape, 3)))

    @staticmethod
    def from_local_aabb(lo: ArrayLike, hi: ArrayLike, T_0_L: ArrayLike) -> OBBs:
        """Boxes from AABBs in link frames and the link poses (thesis 3.2, fig. 3.6).

        lo, hi : array, shape (..., 3)     AABB corners in link frame L, m, ``lo <= hi``
        T_0_L  : array, shape (..., 4, 4)  pose of L in the basis frame; all three broadcast
        """
        lo_ = as_points(lo, "lo")
        hi_ = as_points(hi, "hi")
        T = as_transform(T_0_L, "T_0_L")
        try:
            np.broadcast_shapes(lo_.shape, hi_.shape)
        except ValueError as exc:
            raise InvalidInput(f"lo {lo_.shape} and hi {hi_.shape} do not broadcast", field="hi") from exc
        if np.any(hi_ < lo_):
            raise InvalidInput("hi must be >= lo on every axis", field="hi")
        c_L = 0.5 * (lo_ + hi_)
        R = T[..., :3, :3]
        centre = np.einsum("...ij,...j->...i", R, c_L) + T[..., :3, 3]
        return OBBs(centre, R, 0.5 * (hi_ - lo_))

    @staticmethod
    def trusted(centre: FloatArray, R: FloatArray, half: FloatArray) -> OBBs:
        """Boxes from arrays already checked (same batch shape, float64), skipping validation.

        For inner loops that build boxes from validated poses, e.g. forward kinematics.
        """
        box = object.__new__(OBBs)
        object.__setattr__(box, "centre", centre)
        object.__setattr__(box, "R", R)
        object.__setattr__(box, "half", half)
        return box

    @property
    def shape(self) -> tuple[int, ...]:
        """The batch shape ``(...)``."""
        return tuple(self.centre.shape[:-1])

    def __len__(self) -> int:
        if not self.shape:
            raise TypeError("len() of a single box")
        return self.shape[0]

    def __getitem__(self, index: Any) -> OBBs:
        """Index the batch dimensions only (no Ellipsis)."""
        return OBBs.trusted(self.centre[index], self.R[index], self.half[index])

    def reshape(self, *shape: int) -> OBBs:
        """The same boxes with another batch shape."""
        s = tuple(shape[0]) if len(shape) == 1 and isinstance(shape[0], tuple) else shape
        return OBBs.trusted(self.centre.reshape(*s, 3), self.R.reshape(*s, 3, 3), self.half.reshape(*s, 3))

    def corners(self) -> FloatArray:
        """The eight corners, shape ``(..., 8, 3)``, ordered as :data:`CORNER_SIGNS`."""
        local = CORNER_SIGNS * self.half[..., None, :]
        out: FloatArray = self.centre[..., None, :] + np.einsum("...ij,...kj->...ki", self.R, local)
        return out

    def aabb(self) -> tuple[FloatArray, FloatArray]:
        """Axis-aligned box around each box: ``lo, hi``, each ``(..., 3)``.

        Equal to the min/max over the corners (thesis 3.2), in closed form.
        """
        ext = np.einsum("...ij,...j->...i", np.abs(self.R), self.half)
        return self.centre - ext, self.centre + ext


def _as_half(h: ArrayLike, name: str) -> FloatArray:
    try:
        A = np.asarray(h, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(f"Expected {name} as real numbers with shape (..., 3), got {exc}", field=name) from exc
    if A.ndim < 1 or A.shape[-1] != 3:
        raise InvalidInput(f"Expected {name} with shape (..., 3), got {A.shape}", field=name)
    if not np.all(np.isfinite(A)):
        raise InvalidInput(f"{name} contains NaN or infinite values", field=name)
    if np.any(A < 0.0):
        raise InvalidInput(f"{name} must be >= 0", field=name)
    return A


# --------------------------------------------------------------------------- broad phase


def aabb_union(lo: ArrayLike, hi: ArrayLike, axis: int | tuple[int, ...] = -2) -> tuple[FloatArray, FloatArray]:
    """AABB around a group of AABBs: the box around a whole robot (thesis 3.2).

    lo, hi : array, shape (..., 3)   per-box AABBs; ``axis`` names batch axes to merge
             (never the last, which holds the coordinates)
    """
    lo_ = np.asarray(lo, dtype=np.float64)
    hi_ = np.asarray(hi, dtype=np.float64)
    if lo_.shape != hi_.shape or lo_.ndim < 2 or lo_.shape[-1] != 3:
        raise InvalidInput(
            f"Expected lo and hi with one shape (..., n, 3), got {lo_.shape} and {hi_.shape}", field="lo"
        )
    axes = (axis,) if isinstance(axis, int) else tuple(axis)
    if any(a % lo_.ndim == lo_.ndim - 1 for a in axes):
        raise InvalidInput("axis must not be the coordinate axis (the last)", field="axis")
    return lo_.min(axis=axes), hi_.max(axis=axes)


def aabb_overlap(
    lo1: ArrayLike, hi1: ArrayLike, lo2: ArrayLike, hi2: ArrayLike, *, tol: float = OVERLAP_TOL
) -> BoolArray:
    """Whether AABBs overlap or are closer than ``tol``, broadcast over ``(...)``.

    lo1, hi1, lo2, hi2 : array, shape (..., 3)
    Uses the same ``tol`` as :func:`obb_overlap`, so the broad phase never drops a pair the narrow phase would keep.
    """
    l1, h1 = np.asarray(lo1, dtype=np.float64), np.asarray(hi1, dtype=np.float64)
    l2, h2 = np.asarray(lo2, dtype=np.float64), np.asarray(hi2, dtype=np.float64)
    out: BoolArray = np.all((l1 <= h2 + tol) & (l2 <= h1 + tol), axis=-1)
    return out


# --------------------------------------------------------------------------- narrow phase


def _relative(a: OBBs, b: OBBs) -> tuple[FloatArray, FloatArray]:
    """``R = A^T B`` (..., 3, 3) and ``T = A^T (c_B - c_A)`` (..., 3), the pose of B in A's frame."""
    Rab: FloatArray = np.einsum("...ji,...jk->...ik", a.R, b.R)
    T: FloatArray = np.einsum("...ji,...j->...i", a.R, b.centre - a.centre)
    return Rab, T


def _margins(R: FloatArray, T: FloatArray, ha: FloatArray, hb: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per-axis gap ``|T . L| - (r_A + r_B)`` and ``|L|`` for the 15 SAT axes, each ``(15, ...)``.

    R (3, 3, ...), T (3, ...), ha, hb (3, ...): components first, so every term is one array op.
    Axis order: A0 A1 A2, B0 B1 B2, A_i x B_j for i, j in row-major order.
    """
    absR = np.abs(R)
    gaps = []
    norms = []
    one = np.ones_like(T[0])
    for i in range(3):  # A's face normals
        ra = ha[i]
        rb = hb[0] * absR[i, 0] + hb[1] * absR[i, 1] + hb[2] * absR[i, 2]
        gaps.append(np.abs(T[i]) - ra - rb)
        norms.append(one)
    for j in range(3):  # B's face normals
        ra = ha[0] * absR[0, j] + ha[1] * absR[1, j] + ha[2] * absR[2, j]
        t = T[0] * R[0, j] + T[1] * R[1, j] + T[2] * R[2, j]
        gaps.append(np.abs(t) - ra - hb[j])
        norms.append(one)
    for i in range(3):  # edge cross products A_i x B_j (Ericson 4.4.1, written for any i, j)
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            ra = ha[i1] * absR[i2, j] + ha[i2] * absR[i1, j]
            rb = hb[j1] * absR[i, j2] + hb[j2] * absR[i, j1]
            t = T[i2] * R[i1, j] - T[i1] * R[i2, j]
            gaps.append(np.abs(t) - ra - rb)
            norms.append(np.sqrt(np.maximum(1.0 - R[i, j] * R[i, j], 0.0)))
    return np.stack(gaps), np.stack(norms)


def _components(a: OBBs, b: OBBs) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    Rab, T = _relative(a, b)
    shape = np.broadcast_shapes(a.shape, b.shape)
    R_ = np.moveaxis(np.broadcast_to(Rab, (*shape, 3, 3)), (-2, -1), (0, 1))
    T_ = np.moveaxis(np.broadcast_to(T, (*shape, 3)), -1, 0)
    ha = np.moveaxis(np.broadcast_to(a.half, (*shape, 3)), -1, 0)
    hb = np.moveaxis(np.broadcast_to(b.half, (*shape, 3)), -1, 0)
    return R_, T_, ha, hb


def _check_pair(a: OBBs, b: OBBs) -> None:
    if not isinstance(a, OBBs):
        raise InvalidInput(f"Expected a as OBBs, got {type(a).__name__}", field="a")
    if not isinstance(b, OBBs):
        raise InvalidInput(f"Expected b as OBBs, got {type(b).__name__}", field="b")
    try:
        np.broadcast_shapes(a.shape, b.shape)
    except ValueError as exc:
        raise InvalidInput(f"Batch shapes {a.shape} of a and {b.shape} of b do not broadcast", field="b") from exc


def _check_tol(tol: float) -> float:
    t = float(tol)
    if not np.isfinite(t) or t < 0.0:
        raise InvalidInput(f"tol must be finite and >= 0, got {tol}", field="tol")
    return t


def _overlap_kernel(R: FloatArray, T: FloatArray, ha: FloatArray, hb: FloatArray, tol: float) -> BoolArray:
    """The 15-axis test on flat component arrays: R (3, 3, P), T (3, P), ha, hb (3, P); returns (P,) bool.

    The six face normals go first; the nine cross-product axes run only on the pairs they leave, which in a
    cell are few (boxes far apart are almost always split by a face normal).
    """
    absR = np.abs(R)
    scale = np.abs(T).sum(axis=0) + ha.sum(axis=0) + hb.sum(axis=0)
    guard = OVERLAP_RTOL * scale
    thr = guard + tol
    sep = np.abs(T[0]) - ha[0] - hb[0] * absR[0, 0] - hb[1] * absR[0, 1] - hb[2] * absR[0, 2] > thr
    for i in (1, 2):  # A's face normals
        sep |= np.abs(T[i]) - ha[i] - hb[0] * absR[i, 0] - hb[1] * absR[i, 1] - hb[2] * absR[i, 2] > thr
    for j in range(3):  # B's face normals
        t = T[0] * R[0, j] + T[1] * R[1, j] + T[2] * R[2, j]
        sep |= np.abs(t) - ha[0] * absR[0, j] - ha[1] * absR[1, j] - ha[2] * absR[2, j] - hb[j] > thr
    left = np.flatnonzero(~sep)
    if left.size == 0:
        out: BoolArray = ~sep
        return out
    if left.size < sep.size:
        R, absR, T, ha, hb, guard = R[..., left], absR[..., left], T[:, left], ha[:, left], hb[:, left], guard[left]
    sep2 = np.zeros(left.size, dtype=np.bool_)
    for i in range(3):  # edge cross products A_i x B_j (Ericson 4.4.1, written for any i, j)
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            ra = ha[i1] * absR[i2, j] + ha[i2] * absR[i1, j]
            rb = hb[j1] * absR[i, j2] + hb[j2] * absR[i, j1]
            t = T[i2] * R[i1, j] - T[i1] * R[i2, j]
            norm = np.sqrt(np.maximum(1.0 - R[i, j] * R[i, j], 0.0))
            sep2 |= np.abs(t) - ra - rb > tol * norm + guard
    sep[np.flatnonzero(~sep)] = sep2
    overlap: BoolArray = ~sep
    return overlap


def obb_overlap(a: OBBs, b: OBBs, *, tol: float = OVERLAP_TOL) -> BoolArray:
    """Whether boxes overlap (or touch within ``tol``), elementwise over the broadcast batch.

    a, b : OBBs with broadcastable batch shapes; returns ``(...)`` bool.
    Separating-axis test on 15 axes; see the module docstring for the tolerance.
    """
    _check_pair(a, b)
    tol = _check_tol(tol)
    R, T, ha, hb = _components(a, b)
    shape = T.shape[1:]
    P = int(np.prod(shape, dtype=np.int64))
    R, T, ha, hb = R.reshape(3, 3, P), T.reshape(3, P), ha.reshape(3, P), hb.reshape(3, P)
    out = np.empty(P, dtype=np.bool_)
    for k in range(0, P, _KERNEL_BLOCK):
        sl = slice(k, k + _KERNEL_BLOCK)
        out[sl] = _overlap_kernel(R[..., sl], T[:, sl], ha[:, sl], hb[:, sl], tol)
    return out.reshape(shape)


def obb_separation(a: OBBs, b: OBBs) -> FloatArray:
    """Signed separation along the best SAT axis, elementwise over the broadcast batch, m.

    Positive: the gap along the most separating axis (a lower bound on the distance).
    Negative: minus the smallest overlap over the axes (an estimate of the penetration depth).
    Cross-product axes with ``|L| < SEPARATION_AXIS_MIN`` are left out.
    """
    _check_pair(a, b)
    R, T, ha, hb = _components(a, b)
    gaps, norms = _margins(R, T, ha, hb)
    ok = norms >= SEPARATION_AXIS_MIN
    sep = np.where(ok, gaps / np.where(ok, norms, 1.0), -np.inf)
    out: FloatArray = sep.max(axis=0)
    return out


#: Pairs per AABB block and per separating-axis block in :func:`obb_overlap_pairs` (temporaries stay in cache).
_PAIR_BLOCK = 1 << 16
_KERNEL_BLOCK = 1 << 13


def obb_overlap_pairs(a: OBBs, b: OBBs, *, tol: float = OVERLAP_TOL) -> BoolArray:
    """All pairs: ``a`` with batch shape ``(..., Na)`` against ``b`` with ``(Nb,)``; returns ``(..., Na, Nb)``.

    The same test and tolerance as :func:`obb_overlap`, so the result equals
    ``obb_overlap(a[..., :, None], b)``. Per block of pairs, the relative rotations come from one matrix
    product, an AABB check (with the same ``tol``) drops the pairs that are clearly apart, and the
    separating-axis test runs on the rest.
    """
    _check_pairs(a, b)
    tol = _check_tol(tol)
    shape_a = a.shape
    M = int(np.prod(shape_a, dtype=np.int64))
    Nb = b.shape[0]
    out = np.zeros((M, Nb), dtype=np.bool_)
    if M == 0 or Nb == 0:
        return out.reshape(*shape_a, Nb)
    Ra = a.R.reshape(M, 3, 3)
    ca = a.centre.reshape(M, 3)
    ha_all = a.half.reshape(M, 3)
    lo_a, hi_a = a.reshape(M).aabb()
    lo_a, hi_a = np.ascontiguousarray(lo_a.T), np.ascontiguousarray(hi_a.T)  # (3, M)
    # What depends on b alone: its axes, centres and halves, and its AABBs grown by tol.
    Rb, cb, hb_all = b.R, b.centre, b.half
    lo_b, hi_b = b.aabb()
    lo_b, hi_b = np.ascontiguousarray(lo_b.T) - tol, np.ascontiguousarray(hi_b.T) + tol  # (3, Nb)
    rows = max(1, _PAIR_BLOCK // Nb)
    for s in range(0, M, rows):
        e = min(M, s + rows)
        near = (lo_a[0, s:e, None] <= hi_b[0]) & (lo_b[0] <= hi_a[0, s:e, None])
        for k in (1, 2):
            near &= (lo_a[k, s:e, None] <= hi_b[k]) & (lo_b[k] <= hi_a[k, s:e, None])
        idx = np.flatnonzero(near)
        if idx.size == 0:
            continue
        hit = np.empty(idx.size, dtype=np.bool_)
        for k0 in range(0, idx.size, _KERNEL_BLOCK):
            ia, ib = np.divmod(idx[k0 : k0 + _KERNEL_BLOCK], Nb)
            ia += s
            A = Ra[ia]
            R = np.matmul(A.transpose(0, 2, 1), Rb[ib]).transpose(1, 2, 0)  # (3, 3, P): A^T B
            T = np.einsum("pji,pj->ip", A, cb[ib] - ca[ia])  # (3, P): A^T (c_B - c_A)
            hit[k0 : k0 + _KERNEL_BLOCK] = _overlap_kernel(
                np.ascontiguousarray(R), np.ascontiguousarray(T), ha_all[ia].T.copy(), hb_all[ib].T.copy(), tol
            )
        out[s:e].reshape(-1)[idx] = hit
    return out.reshape(*shape_a, Nb)


def _check_pairs(a: OBBs, b: OBBs) -> None:
    if not isinstance(a, OBBs):
        raise InvalidInput(f"Expected a as OBBs, got {type(a).__name__}", field="a")
    if not isinstance(b, OBBs):
        raise InvalidInput(f"Expected b as OBBs, got {type(b).__name__}", field="b")
    if len(a.shape) < 1:
        raise InvalidInput(f"Expected a with batch shape (..., Na), got {a.shape}", field="a")
    if len(b.shape) != 1:
        raise InvalidInput(f"Expected b with batch shape (Nb,), got {b.shape}", field="b")


__all__ = [
    "CORNER_SIGNS",
    "OVERLAP_RTOL",
    "OVERLAP_TOL",
    "SEPARATION_AXIS_MIN",
    "OBBs",
    "aabb_overlap",
    "aabb_union",
    "obb_overlap",
    "obb_overlap_pairs",
    "obb_separation",
]
