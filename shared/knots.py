"""The knot oracle: is a suture's curve knotted, and which knot is it (issue 18; thesis 5.8 and 6.2 count tied knots).

A knot is judged by its topology, not by a proxy such as "the loose end passed the loop": the thread's curve is
closed and an invariant of the closed curve is computed from the crossings of a projection.

Closing the thread (:func:`closed_through_tissue`)
--------------------------------------------------
A thread is an open curve, and an open curve has no knot type until it is closed. The suture's own closure is the
stitch: the thread goes through the tissue and both strands come out above it. Its two ends are closed the same
way: each end goes straight down along the tissue's inward normal to ``depth`` below the tissue plane, and the two
foot points are joined there. ``depth`` defaults to twice the curve's extent, so the closing arc runs below every
part of the thread (the stitch included): above the tissue the closure is two vertical legs, and below it nothing
of the thread but the stitch. Choice: the closure is fixed by the tissue, so the same thread gives the same knot
whatever projection judges it; a closure by a point at infinity in a random direction (used for proteins) would
need a vote over directions.

The invariant (:func:`knot_invariant`)
--------------------------------------
1. **Projection.** The closed polygon is projected along a direction ``d`` onto the plane spanned by ``u, w``
   (``u, w, d`` right-handed). Every pair of non-adjacent edges is intersected in the plane; at a crossing the
   edge with the larger coordinate along ``d`` passes over. A projection is *regular* when no crossing lies within
   ``1e-9`` of an edge's end, no two crossing edges are nearly parallel, and the strands' heights differ by more
   than ``1e-9`` of the curve's extent at every crossing; an irregular direction is discarded. Directions come from
   a seeded generator; of ``tries`` regular directions the one with the fewest crossings is used (a smaller
   matrix), and a second regular direction must give the same invariant, or the curve is refused as numerically
   ambiguous (two strands touching, which a thread of finite thickness cannot do).
2. **Wirtinger arcs.** Walking the curve, the under-passes cut it into ``n`` arcs (``n`` the crossing count).
   Crossing ``c`` has its over arc ``k``, the arc ``i`` that ends under it and the arc ``j`` that starts there.
3. **Alexander matrix** (Fox calculus of the Wirtinger relations, abelianized ``x -> t``): a crossing of sign +1
   (``(T_under x T_over) . d > 0``) has the relation ``x_j = x_k x_i x_k^-1`` and the row ``(1 - t)`` at ``k``,
   ``t`` at ``i``, ``-1`` at ``j``; a crossing of sign -1 has ``x_j = x_k^-1 x_i x_k``, the row multiplied by
   ``t``: ``(t - 1)`` at ``k``, ``1`` at ``i``, ``-t`` at ``j`` (entries add where arcs coincide). Any
   ``(n-1) x (n-1)`` minor is the Alexander polynomial ``Delta(t)`` up to a unit ``+-t^m``.
4. **Exact polynomial.** The minor's entries have degree <= 1 in ``t``, so ``Delta`` has degree <= ``n - 1``: its
   determinant is taken exactly (Bareiss, Python integers) at ``t = 0, 1, ..., n - 1`` and the polynomial
   interpolated exactly (Newton's divided differences on fractions). It is normalized: the powers of ``t`` that
   divide it are removed and the lowest coefficient made positive. The *determinant* of the knot is
   ``|Delta(-1)|``.

Reading the answer: the unknot has ``Delta = 1`` (determinant 1), the trefoil ``1 - t + t^2`` (3), the figure-eight
``1 - 3t + t^2`` (5), a square or granny knot ``(1 - t + t^2)^2`` (9). ``Delta = 1`` is read as *not knotted*:
the Alexander polynomial misses some knots, the first of them with 11 crossings, far beyond a suture's throws.
Mirror images (a square knot against a granny's halves) have the same polynomial; the oracle does not tell them
apart.

A throw (:func:`throws`)
-----------------------
A single throw of a surgical knot closes into the unknot through the tissue (its strands untwist through the
stitch), so it needs an invariant of its own: how far the stitch's two strands wrap about each other, the Gauss
integral of the two open strands (:func:`strand_twist`); a throw is a full wrap. :func:`linking_number` is the
same integral for closed curves, exact.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import numpy.typing as npt

from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray

__all__ = [
    "UNKNOT",
    "Crossing",
    "KnotInvariant",
    "alexander_polynomial_from_crossings",
    "closed_through_tissue",
    "crossings_of_projection",
    "knot_invariant",
    "linking_number",
    "strand_twist",
    "throws",
]

#: The Alexander polynomial of the unknot, normalized as :func:`knot_invariant` normalizes.
UNKNOT: tuple[int, ...] = (1,)

_EDGE_END = 1e-9  # an edge parameter this close to 0 or 1 puts a crossing on a vertex: irregular
_PARALLEL = 1e-9  # |sin| of the angle between two crossing edges below which they are nearly parallel
_HEIGHT = 1e-9  # height gap at a crossing below which over and under are undecided, times the extent
_BLOCK = 256  # edges per block of the pairwise intersection (bounds the temporary arrays)


@dataclass(frozen=True)
class Crossing:
    """One crossing of a projection: the over and under strands' positions along the curve and its sign.

    ``over`` and ``under`` are curve parameters ``edge + s`` (edge index plus the fraction along it).
    """

    over: float
    under: float
    sign: int


@dataclass(frozen=True)
class KnotInvariant:
    """What :func:`knot_invariant` found: ``alexander`` the normalized coefficients ``c_0 + c_1 t + ...``."""

    alexander: tuple[int, ...]
    determinant: int
    crossings: int
    direction: tuple[float, float, float]

    @property
    def knotted(self) -> bool:
        """Whether the curve is knotted (``Delta != 1``; module docstring)."""
        return self.alexander != UNKNOT


def _points(points: npt.ArrayLike, name: str) -> FloatArray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InvalidInput(f"Expected {name} with shape (N, 3), got {p.shape}", field=name)
    if p.shape[0] < 3:
        raise InvalidInput(f"Expected at least 3 points in {name}, got {p.shape[0]}", field=name)
    if not np.all(np.isfinite(p)):
        raise InvalidInput(f"{name} holds a non-finite coordinate", field=name)
    return p


def closed_through_tissue(
    thread: npt.ArrayLike, tissue_point: npt.ArrayLike, normal: npt.ArrayLike, depth: float | None = None
) -> FloatArray:
    """The thread closed through the tissue (module docstring): its points, then both ends' feet below the tissue.

    thread       : array, shape (N, 3)  the thread from one end to the other (the stitch included), metres
    tissue_point : array, shape (3,)    a point of the tissue plane
    normal       : array, shape (3,)    the tissue's outward normal (need not be unit)
    depth        : float                how far below the plane the ends are joined; default twice the extent

    Returns the closed polygon, shape (N + 2, 3); its last point joins its first.
    """
    p = _points(thread, "thread")
    n = np.asarray(normal, dtype=np.float64)
    o = np.asarray(tissue_point, dtype=np.float64)
    if n.shape != (3,) or o.shape != (3,):
        raise InvalidInput(
            f"Expected tissue_point and normal with shape (3,), got {o.shape} and {n.shape}", field="normal"
        )
    norm = float(np.linalg.norm(n))
    if not norm > 0.0:
        raise InvalidInput("The tissue normal is zero", field="normal")
    n = n / norm
    extent = float(np.max(np.ptp(p, axis=0)))
    if depth is None:
        depth = 2.0 * max(extent, 1e-3)
    if not depth > 0.0:
        raise InvalidInput(f"depth must be > 0, got {depth}", field="depth")
    # Below the lowest point of the thread as well as below the plane: a stitch deeper than the plane stays above.
    lowest = min(float(np.min((p - o) @ n)), 0.0)
    below = lowest - depth

    def foot(q: FloatArray) -> FloatArray:
        return q + (below - float((q - o) @ n)) * n

    return np.vstack([p, foot(p[-1]), foot(p[0])])


def _basis(d: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``u, w`` with ``u, w, d`` right-handed and orthonormal."""
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(a, d)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def crossings_of_projection(closed: npt.ArrayLike, direction: npt.ArrayLike) -> list[Crossing] | None:
    """The crossings of the closed polygon ``closed`` (N, 3) projected along ``direction``; None if irregular."""
    p = _points(closed, "closed")
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    u, w = _basis(d)
    xy = np.stack([p @ u, p @ w], axis=1)
    h = p @ d
    n = len(p)
    a = xy
    e = np.roll(xy, -1, axis=0) - xy  # edge k runs from point k to point k+1 (the last one back to point 0)
    he = np.roll(h, -1) - h
    extent = float(np.max(np.ptp(p, axis=0)))
    lengths = np.linalg.norm(e, axis=1)
    out: list[Crossing] = []
    idx = np.arange(n)
    for start in range(0, n, _BLOCK):
        i = idx[start : start + _BLOCK, None]
        j = idx[None, :]
        # Pairs i < j that are not neighbours along the closed curve.
        keep = (j > i + 1) & ~((i == 0) & (j == n - 1))
        if not keep.any():
            continue
        ii, jj = np.nonzero(keep)
        ii = ii + start
        denom = e[ii, 0] * e[jj, 1] - e[ii, 1] * e[jj, 0]
        r = a[jj] - a[ii]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (r[:, 0] * e[jj, 1] - r[:, 1] * e[jj, 0]) / denom
            t = (r[:, 0] * e[ii, 1] - r[:, 1] * e[ii, 0]) / denom
        near = (s > -_EDGE_END) & (s < 1 + _EDGE_END) & (t > -_EDGE_END) & (t < 1 + _EDGE_END)
        parallel = np.abs(denom) <= _PARALLEL * lengths[ii] * lengths[jj]
        # Parallel edges that overlap, or a crossing at a vertex, make the projection irregular.
        if np.any(parallel & _overlapping(a, e, ii, jj)):
            return None
        near &= ~parallel
        if not near.any():
            continue
        ii, jj, s, t = ii[near], jj[near], s[near], t[near]
        if np.any((s < _EDGE_END) | (s > 1 - _EDGE_END) | (t < _EDGE_END) | (t > 1 - _EDGE_END)):
            return None
        hi = h[ii] + s * he[ii]
        hj = h[jj] + t * he[jj]
        if np.any(np.abs(hi - hj) <= _HEIGHT * extent):
            return None
        for k in range(len(ii)):
            i_over = hi[k] > hj[k]
            ti, tj = e[ii[k]], e[jj[k]]
            t_over, t_under = (ti, tj) if i_over else (tj, ti)
            sign = 1 if t_under[0] * t_over[1] - t_under[1] * t_over[0] > 0 else -1
            pi, pj = float(ii[k] + s[k]), float(jj[k] + t[k])
            out.append(Crossing(over=pi if i_over else pj, under=pj if i_over else pi, sign=sign))
    return out


def _overlapping(
    a: FloatArray, e: FloatArray, ii: npt.NDArray[np.intp], jj: npt.NDArray[np.intp]
) -> npt.NDArray[np.bool_]:
    """For nearly parallel edge pairs: whether they lie on one line and overlap (a degenerate projection)."""
    r = a[jj] - a[ii]
    li = np.linalg.norm(e[ii], axis=1)
    off_line = np.abs(r[:, 0] * e[ii, 1] - r[:, 1] * e[ii, 0]) > _PARALLEL * li * (li + np.linalg.norm(r, axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (r * e[ii]).sum(axis=1) / li**2
        t1 = ((r + e[jj]) * e[ii]).sum(axis=1) / li**2
    lo, hi = np.minimum(t0, t1), np.maximum(t0, t1)
    out: npt.NDArray[np.bool_] = ~off_line & (hi > -_EDGE_END) & (lo < 1 + _EDGE_END)
    return out


def _bareiss(m: list[list[int]]) -> int:
    """The exact determinant of the integer matrix ``m`` (fraction-free elimination; ``m`` is overwritten)."""
    n = len(m)
    if n == 0:
        return 1
    sign, prev = 1, 1
    for k in range(n - 1):
        if m[k][k] == 0:
            swap = next((r for r in range(k + 1, n) if m[r][k] != 0), None)
            if swap is None:
                return 0
            m[k], m[swap] = m[swap], m[k]
            sign = -sign
        pivot = m[k][k]
        for r in range(k + 1, n):
            row, top = m[r], m[k]
            f = row[k]
            for c in range(k + 1, n):
                row[c] = (row[c] * pivot - f * top[c]) // prev
            row[k] = 0
        prev = pivot
    return sign * m[n - 1][n - 1]


def _interpolate(values: list[int]) -> list[int]:
    """The integer coefficients of the polynomial of degree < len(values) through ``(k, values[k])``, k = 0, 1, ..."""
    n = len(values)
    coef = [Fraction(v) for v in values]
    for level in range(1, n):  # Newton's divided differences at the nodes 0, 1, ..., n - 1
        for k in range(n - 1, level - 1, -1):
            coef[k] = (coef[k] - coef[k - 1]) / level
    poly = [Fraction(0)] * n
    for k in range(n - 1, -1, -1):  # Horner on the Newton form: poly = poly * (t - k) + coef[k]
        shifted = [Fraction(0), *poly[:-1]]
        poly = [shifted[c] - k * poly[c] for c in range(n)]
        poly[0] += coef[k]
    if any(c.denominator != 1 for c in poly):
        raise ArithmeticError("the Alexander determinant is not an integer polynomial")
    return [int(c) for c in poly]


def _normalized(coefs: list[int]) -> tuple[int, ...]:
    nz = [k for k, c in enumerate(coefs) if c != 0]
    if not nz:
        return (0,)
    c = coefs[nz[0] : nz[-1] + 1]
    return tuple(c) if c[0] > 0 else tuple(-x for x in c)


def alexander_polynomial_from_crossings(crossings: list[Crossing]) -> tuple[int, ...]:
    """The normalized Alexander polynomial of the diagram ``crossings`` (module docstring, items 2-4)."""
    n = len(crossings)
    if n < 3:
        return UNKNOT  # every diagram of fewer than three crossings is the unknot
    unders = sorted(c.under for c in crossings)
    rank = {u: k for k, u in enumerate(unders)}

    def arc_at(x: float) -> int:
        # Arc m runs from under-pass m-1 to under-pass m; before the first under-pass is arc 0 (it wraps).
        m = int(np.searchsorted(unders, x))
        return m % n

    rows: list[tuple[int, int, int, int]] = []  # (over arc k, incoming i, outgoing j, sign)
    for c in crossings:
        k_in = rank[c.under]
        rows.append((arc_at(c.over), k_in, (k_in + 1) % n, c.sign))

    def minor_at(t: int) -> int:
        m = [[0] * n for _ in range(n)]
        for r, (k, i, j, sign) in enumerate(rows):
            if sign > 0:
                m[r][k] += 1 - t
                m[r][i] += t
                m[r][j] -= 1
            else:
                m[r][k] += t - 1
                m[r][i] += 1
                m[r][j] -= t
        return _bareiss([row[:-1] for row in m[:-1]])

    return _normalized(_interpolate([minor_at(t) for t in range(n)]))


def _determinant(alexander: tuple[int, ...]) -> int:
    return abs(sum(c * (-1) ** k for k, c in enumerate(alexander)))


def _directions(seed: int) -> FloatArray:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(64, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d


def knot_invariant(closed: npt.ArrayLike, *, tries: int = 4, seed: int = 0) -> KnotInvariant:
    """The Alexander polynomial and determinant of the closed polygon ``closed`` (N, 3) (module docstring).

    Raises :class:`InvalidInput` when no regular projection is found or two projections disagree.
    """
    p = _points(closed, "closed")
    found: list[tuple[list[Crossing], FloatArray]] = []
    for d in _directions(seed):
        cr = crossings_of_projection(p, d)
        if cr is not None:
            found.append((cr, d))
        if len(found) >= max(tries, 2):
            break
    if len(found) < 2:
        raise InvalidInput("No regular projection of the curve: two of its strands touch", field="closed")
    found.sort(key=lambda f: len(f[0]))
    (best, d), (check, _) = found[0], found[1]
    alexander = alexander_polynomial_from_crossings(best)
    if alexander_polynomial_from_crossings(check) != alexander:
        raise InvalidInput(
            "Two projections of the curve disagree on its knot: two strands nearly touch", field="closed"
        )
    return KnotInvariant(
        alexander=alexander,
        determinant=_determinant(alexander),
        crossings=len(best),
        direction=(float(d[0]), float(d[1]), float(d[2])),
    )


# -- a throw: the two strands of a stitch wrapped about each other --------------------------------------------------


def _gauss_sum(a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray) -> float:
    """Sum over every pair of an edge a0[i]-a1[i] and an edge b0[j]-b1[j] of the signed solid angle (Klenin and
    Langowski 2000, the Banchoff-type exact form of the Gauss integral), over 4 pi."""
    total = 0.0
    for i in range(0, len(a0), _BLOCK):
        p1, p2 = a0[i : i + _BLOCK, None, :], a1[i : i + _BLOCK, None, :]
        p3, p4 = b0[None, :, :], b1[None, :, :]
        r13, r14, r23, r24 = p3 - p1, p4 - p1, p3 - p2, p4 - p2
        normals = [np.cross(r13, r14), np.cross(r14, r24), np.cross(r24, r23), np.cross(r23, r13)]
        norms = [np.linalg.norm(n, axis=-1, keepdims=True) for n in normals]
        if any(np.any(m < 1e-300) for m in norms):
            raise InvalidInput("The curves touch: their linking is undefined", field="b")
        n = [v / m for v, m in zip(normals, norms, strict=True)]
        omega = sum(np.arcsin(np.clip(np.sum(n[k] * n[(k + 1) % 4], axis=-1), -1.0, 1.0)) for k in range(4))
        sign = np.sign(np.sum(np.cross(p4 - p3, p2 - p1) * r13, axis=-1))
        total += float(np.sum(omega * sign))
    return total / (4.0 * np.pi)


def linking_number(a: npt.ArrayLike, b: npt.ArrayLike) -> int:
    """The linking number of the closed polygons ``a`` and ``b`` (each (N, 3), its last point joined to its first):
    the Gauss integral, exactly per pair of edges. Raises :class:`InvalidInput` when the sum is not within 0.1
    of an integer (the curves touch, or nearly)."""
    pa, pb = _points(a, "a"), _points(b, "b")
    lk = _gauss_sum(pa, np.roll(pa, -1, axis=0), pb, np.roll(pb, -1, axis=0))
    nearest = round(lk)
    if abs(lk - nearest) > 0.1:
        raise InvalidInput(f"The linking number {lk:.3f} is not near an integer: the curves nearly touch", field="b")
    return int(nearest)


def strand_twist(thread: npt.ArrayLike, exits: tuple[int, int]) -> float:
    """How far the two strands of a stitched thread wrap about each other, in turns: the Gauss integral of the two
    open strands (Panagiotou, Millett and Lambropoulou 2010: the linking of open chains, the mean over every
    projection of their signed crossings over two).

    thread : (N, 3) from one end through the stitch to the other end; ``exits`` are the points where the thread
             leaves the tissue on either side of the stitch (``exits[0] < exits[1]``): one strand runs from
             ``exits[0]`` to the thread's first point, the other from ``exits[1]`` to its last.

    Choice: the open strands, not strands closed through the tissue. Two closed strands' linking number is exact
    but depends on the closure once the ends lie on the other's side: strands merely crossed over to opposite sides
    gave 0.5 (no integer) with both closed at one depth, and 0 or 1 by which closed deeper. The open integral is
    continuous: strands twisted by ``h`` half turns give about ``h / 2``, whichever way their ends lie, and a
    *throw* is a full wrap (:func:`throws`).
    """
    p = _points(thread, "thread")
    first_exit, second_exit = exits
    if not 2 <= first_exit < second_exit <= len(p) - 3:
        raise InvalidInput(f"exits {exits} leave a strand of fewer than three points", field="exits")
    a = p[first_exit::-1]
    b = p[second_exit:]
    return _gauss_sum(a[:-1], a[1:], b[:-1], b[1:])


def throws(thread: npt.ArrayLike, exits: tuple[int, int]) -> int:
    """The full wraps of the stitch's strands about each other: ``round(2 |twist|) // 2`` half turns in pairs
    (:func:`strand_twist`), so that a crossing (half a turn) is no throw and a wrap is one."""
    return round(2.0 * abs(strand_twist(thread, exits))) // 2
