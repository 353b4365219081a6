"""The whole-cell collision check of the control loop: one posture per arm, compiled (thesis 3.2, 3.5).

:meth:`~shared.collision.models.CellCollisionModel.check` is the reference: it
validates its input, accepts any subset of the arms, a scene and ignore lists,
and vectorizes over the parts with NumPy. For one posture of four arms that
costs ~0.3 ms, mostly in NumPy's per-call overhead on arrays of a few dozen
numbers; the gateway runs the check on every moving setpoint of every arm
every 3 ms, where that is half a core. :class:`CellChecker` runs the same check
for the case the gateway needs -- every arm given, no scene, no ignore list --
as one compiled loop (numba, :mod:`shared.collision._numba`): the frames of
every arm (the modified-DH chain and the instrument of
:meth:`~shared.collision.models._Chain.frames`), the boxes (centre and padded
AABB as in :func:`~shared.collision.models._world_boxes`), the broad phase (arm
AABBs, then the pair's box AABBs) and the separating-axis test
(:func:`shared.collision._numba._sat`, the arithmetic of the NumPy test).

* **Only the pairs of one arm.** ``check(q, instrument, arm=k)`` tests the
  pairs with a part of arm ``k`` (its robot-robot pairs with every other arm and
  its own self pairs), which is what an arm's new setpoint can change; the
  pairs among the other arms were tested when their setpoints were. ``arm=None``
  tests every pair, like the reference.
* **The broad phase skips whole runs of pairs.** The pairs are sorted by their
  two arms and their first part, so that an arm pair whose AABBs are apart,
  and a part whose box is apart from the other arm's AABB, skip all their pairs
  at once (``arm_next``, ``part_next``: the index after each pair's run); a
  planner's trajectory of four arms tested 546 pairs per posture one by one,
  three quarters of its check.
* **Same decisions as the reference.** The formulas run in the same order
  without ``fastmath``; only ``cos``/``sin`` may differ from NumPy's in the last
  bit, which moves a pair's separation by at most the rounding bound of
  :mod:`shared.collision.obb` (~1e-10 m), so it can flip a pair only that close
  to the check's 1 nm band (touching counts as colliding). The tests compare
  both on random and near-contact postures.
* **Without numba** the kernel would run as slow Python, so the checker falls
  back to the reference (same answer, NumPy speed).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shared.collision import _numba
from shared.collision.models import BROAD_PAD, CellCollisionModel
from shared.errors import InvalidInput
from shared.jit import AVAILABLE, njit

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]


def _frames_into(
    k: int,
    q: FloatArray,
    roll: float,
    wrist: float,
    a: FloatArray,
    d: FloatArray,
    ca: FloatArray,
    sa: FloatArray,
    sign: FloatArray,
    offset: FloatArray,
    R0: FloatArray,
    p0: FloatArray,
    shaft: FloatArray,
    wlen: FloatArray,
    out: FloatArray,
) -> None:
    """Frames 0..6 and W of arm ``k`` into ``out[k]`` (8, 4 columns x y z p, 3 components).

    The operations of :meth:`~shared.collision.models._Chain.frames` in its order (thesis eq. A.1, 3.3.4).
    """
    x0, x1, x2 = R0[k, 0, 0], R0[k, 1, 0], R0[k, 2, 0]
    y0, y1, y2 = R0[k, 0, 1], R0[k, 1, 1], R0[k, 2, 1]
    z0, z1, z2 = R0[k, 0, 2], R0[k, 1, 2], R0[k, 2, 2]
    p_0, p_1, p_2 = p0[k, 0], p0[k, 1], p0[k, 2]
    f = out[k, 0]
    f[0, 0], f[0, 1], f[0, 2] = x0, x1, x2
    f[1, 0], f[1, 1], f[1, 2] = y0, y1, y2
    f[2, 0], f[2, 1], f[2, 2] = z0, z1, z2
    f[3, 0], f[3, 1], f[3, 2] = p_0, p_1, p_2
    for i in range(6):
        c_a, s_a = ca[k, i], sa[k, i]
        # y and z turn about x by alpha_{i-1}; then Tx(a) Rz(theta) Tz(d)
        ya0, ya1, ya2 = c_a * y0 + s_a * z0, c_a * y1 + s_a * z1, c_a * y2 + s_a * z2
        z0, z1, z2 = c_a * z0 - s_a * y0, c_a * z1 - s_a * y1, c_a * z2 - s_a * y2
        ai, di = a[k, i], d[k, i]
        p_0, p_1, p_2 = p_0 + ai * x0, p_1 + ai * x1, p_2 + ai * x2
        p_0, p_1, p_2 = p_0 + di * z0, p_1 + di * z1, p_2 + di * z2
        th = sign[k, i] * q[k, i] + offset[k, i]
        c, s = np.cos(th), np.sin(th)
        nx0, nx1, nx2 = c * x0 + s * ya0, c * x1 + s * ya1, c * x2 + s * ya2
        y0, y1, y2 = c * ya0 - s * x0, c * ya1 - s * x1, c * ya2 - s * x2
        x0, x1, x2 = nx0, nx1, nx2
        f = out[k, i + 1]
        f[0, 0], f[0, 1], f[0, 2] = x0, x1, x2
        f[1, 0], f[1, 1], f[1, 2] = y0, y1, y2
        f[2, 0], f[2, 1], f[2, 2] = z0, z1, z2
        f[3, 0], f[3, 1], f[3, 2] = p_0, p_1, p_2
    # instrument: T_0_W = T_0_F Rz(roll) Tz(l) Ry(-pi/2) Rz(wrist) Tx(w)
    cr, sr = np.cos(roll), np.sin(roll)
    cb, sb = np.cos(wrist), np.sin(wrist)
    yl0, yl1, yl2 = cr * y0 - sr * x0, cr * y1 - sr * x1, cr * y2 - sr * x2
    xw0, xw1, xw2 = cb * z0 + sb * yl0, cb * z1 + sb * yl1, cb * z2 + sb * yl2
    f = out[k, 7]
    f[0, 0], f[0, 1], f[0, 2] = xw0, xw1, xw2
    f[1, 0], f[1, 1], f[1, 2] = cb * yl0 - sb * z0, cb * yl1 - sb * z1, cb * yl2 - sb * z2
    f[2, 0], f[2, 1], f[2, 2] = -(cr * x0 + sr * y0), -(cr * x1 + sr * y1), -(cr * x2 + sr * y2)
    l_k, w_k = shaft[k], wlen[k]
    f[3, 0] = p_0 + l_k * z0 + w_k * xw0
    f[3, 1] = p_1 + l_k * z1 + w_k * xw1
    f[3, 2] = p_2 + l_k * z2 + w_k * xw2


def _apart_py(alo: FloatArray, ahi: FloatArray, blo: FloatArray, bhi: FloatArray) -> bool:
    """Whether two AABBs (their lower and upper corners) are apart along some axis (touching is not apart)."""
    for r in range(3):
        if not (alo[r] <= bhi[r] and blo[r] <= ahi[r]):
            return True
    return False


_apart: Any = njit(_apart_py)


def _runs(i: IntArray, j: IntArray, part_arm: IntArray) -> tuple[IntArray, IntArray, IntArray, IntArray]:
    """The pairs ``(i, j)`` sorted by their arms and first part, and per pair the index after its arm pair's run
    (``arm_next``) and after its run of the same first part against the same other arm (``part_next``)."""
    ai, aj = part_arm[i], part_arm[j]
    order = np.lexsort((j, i, aj, ai))
    i, j, ai, aj = i[order], j[order], ai[order], aj[order]
    n = i.shape[0]

    def next_after(*keys: IntArray) -> IntArray:
        new = np.ones(n, dtype=bool)
        if n:
            new[1:] = np.any([k[1:] != k[:-1] for k in keys], axis=0)
        ends = np.append(np.flatnonzero(new)[1:], n)
        return np.ascontiguousarray(ends[np.cumsum(new) - 1], dtype=np.intp)

    return (
        np.ascontiguousarray(i, dtype=np.intp),
        np.ascontiguousarray(j, dtype=np.intp),
        next_after(ai, aj),
        next_after(ai, aj, i),
    )


def _cell_hits_py(
    q: FloatArray,
    inst: FloatArray,
    instrumented: BoolArray,
    a: FloatArray,
    d: FloatArray,
    ca: FloatArray,
    sa: FloatArray,
    sign: FloatArray,
    offset: FloatArray,
    R0: FloatArray,
    p0: FloatArray,
    shaft: FloatArray,
    wlen: FloatArray,
    part_arm: IntArray,
    part_frame: IntArray,
    local_c: FloatArray,
    half: FloatArray,
    pad: float,
    pair_i: IntArray,
    pair_j: IntArray,
    arm_next: IntArray,
    part_next: IntArray,
    frames: FloatArray,
    centre: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    alo: FloatArray,
    ahi: FloatArray,
    R: FloatArray,
    aR: FloatArray,
    T: FloatArray,
    out: IntArray,
) -> int:
    """Indices of the colliding pairs among ``pair_i``, ``pair_j`` (sorted and indexed by :func:`_runs`) into
    ``out``; returns how many, or -1 if ``q`` (A, 6) or ``inst`` (A, 2: roll and wrist, of an arm without an
    instrument ignored) holds a value that is not finite."""
    A = q.shape[0]
    for k in range(A):
        for i in range(q.shape[1]):
            if not math.isfinite(q[k, i]):
                return -1
        if not (math.isfinite(inst[k, 0]) and math.isfinite(inst[k, 1])):
            return -1
    for k in range(A):
        roll, wrist = (inst[k, 0], inst[k, 1]) if instrumented[k] else (0.0, 0.0)
        _frames(k, q, roll, wrist, a, d, ca, sa, sign, offset, R0, p0, shaft, wlen, frames)
    for r in range(3):
        for k in range(A):
            alo[k, r] = np.inf
            ahi[k, r] = -np.inf
    for m in range(part_arm.shape[0]):
        F = frames[part_arm[m], part_frame[m]]
        c0, c1, c2 = local_c[m, 0], local_c[m, 1], local_c[m, 2]
        h0, h1, h2 = half[m, 0], half[m, 1], half[m, 2]
        k = part_arm[m]
        for r in range(3):
            x, y, z = F[0, r], F[1, r], F[2, r]
            c = F[3, r] + c0 * x + c1 * y + c2 * z
            e = h0 * abs(x) + h1 * abs(y) + h2 * abs(z) + pad
            centre[m, r] = c
            lo[m, r] = c - e
            hi[m, r] = c + e
            alo[k, r] = min(alo[k, r], c - e)
            ahi[k, r] = max(ahi[k, r], c + e)
    count = 0
    n = 0
    N = pair_i.shape[0]
    while n < N:
        i, j = pair_i[n], pair_j[n]
        ki, kj = part_arm[i], part_arm[j]
        # broad phase (thesis 3.2): the arms' AABBs, the box of i against arm kj's AABB, then the boxes' own;
        # the first of a run decides for its whole run
        if ki != kj and (n == 0 or arm_next[n - 1] != arm_next[n]):
            if _apart(alo[ki], ahi[ki], alo[kj], ahi[kj]):
                n = arm_next[n]
                continue
        if ki != kj and (n == 0 or part_next[n - 1] != part_next[n]):
            if _apart(lo[i], hi[i], alo[kj], ahi[kj]):
                n = part_next[n]
                continue
        n += 1
        if _apart(lo[i], hi[i], lo[j], hi[j]):
            continue
        if _numba._sat(
            frames[ki, part_frame[i], :3],
            centre[i],
            half[i],
            frames[kj, part_frame[j], :3],
            centre[j],
            half[j],
            R,
            aR,
            T,
        ):
            out[count] = n - 1
            count += 1
    return count


_NOT_FINITE = "q or instrument contains NaN or infinite values"

_frames: Any = njit(_frames_into)
_cell_hits: Any = njit(_cell_hits_py)


def _first_hit_kernel(  # the first posture s with judge[s] that _cell_hits finds a pair in; -1; -2 - s: not finite
    Q: FloatArray,
    I: FloatArray,
    judge: BoolArray,
    instrumented: BoolArray,
    a: FloatArray,
    d: FloatArray,
    ca: FloatArray,
    sa: FloatArray,
    sign: FloatArray,
    offset: FloatArray,
    R0: FloatArray,
    p0: FloatArray,
    shaft: FloatArray,
    wlen: FloatArray,
    part_arm: IntArray,
    part_frame: IntArray,
    local_c: FloatArray,
    half: FloatArray,
    pad: float,
    pair_i: IntArray,
    pair_j: IntArray,
    arm_next: IntArray,
    part_next: IntArray,
    frames: FloatArray,
    centre: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    alo: FloatArray,
    ahi: FloatArray,
    R: FloatArray,
    aR: FloatArray,
    T: FloatArray,
    out: IntArray,
) -> int:
    # every argument named: numba compiles fixed signatures, not *args
    for s in range(Q.shape[0]):
        if not judge[s]:
            continue
        n = _cell_hits(
            Q[s], I[s], instrumented, a, d, ca, sa, sign, offset, R0, p0, shaft, wlen, part_arm, part_frame,
            local_c, half, pad, pair_i, pair_j, arm_next, part_next, frames, centre, lo, hi, alo, ahi, R, aR, T,
            out,
        )  # fmt: skip
        if n < 0:
            return -2 - s
        if n > 0:
            return s
    return -1


_first_hit: Any = njit(_first_hit_kernel)


class CellChecker:
    """Compiled :meth:`CellCollisionModel.check` of every arm's posture, no scene (module docstring).

    The buffers are allocated once; a checker is not safe to share between threads.
    """

    def __init__(self, model: CellCollisionModel) -> None:
        self.model = model
        chain, parts, pairs = model._chain, model._parts, model._pairs
        self.arm_names = tuple(a.name for a in model.arms)
        self._instrumented = tuple(a.instrument is not None for a in model.arms)
        self._has_instrument = np.array(self._instrumented, dtype=np.bool_)
        self._chain = tuple(
            np.ascontiguousarray(x, dtype=np.float64)
            for x in (
                chain.a,
                chain.d,
                chain.ca,
                chain.sa,
                chain.sign,
                chain.offset,
                chain.R0,
                chain.p0,
                chain.l,
                chain.w,
            )
        )
        self._parts = (
            np.ascontiguousarray(parts.arm, dtype=np.intp),
            np.ascontiguousarray(parts.frame, dtype=np.intp),
            np.ascontiguousarray(parts.centre, dtype=np.float64),
            np.ascontiguousarray(parts.half, dtype=np.float64),
        )
        self.names = parts.names
        A, P = len(model.arms), len(parts.names)
        part_arm = self._parts[0]
        every = _runs(np.asarray(pairs.i), np.asarray(pairs.j), part_arm)
        self._pairs: list[tuple[IntArray, IntArray, IntArray, IntArray]] = []
        for k in range(A):
            mine = (pairs.arm_i == k) | (pairs.arm_j == k)
            self._pairs.append(_runs(np.asarray(pairs.i[mine]), np.asarray(pairs.j[mine]), part_arm))
        self._every = every
        self._scratch = (
            np.zeros((A, 8, 4, 3)),
            np.zeros((P, 3)),
            np.zeros((P, 3)),
            np.zeros((P, 3)),
            np.zeros((A, 3)),
            np.zeros((A, 3)),
            np.zeros((3, 3)),
            np.zeros((3, 3)),
            np.zeros((2, 3)),
        )
        self._out = np.zeros(max(len(every[0]), 1), dtype=np.intp)
        self.compiled = AVAILABLE
        # compile now (or load numba's cache), not in the first control tick
        self.check(np.zeros((A, 6)), np.zeros((A, 2)), None)

    def check(self, q: ArrayLike, instrument: ArrayLike, arm: int | None = None) -> tuple[tuple[str, str], ...]:
        """Colliding part pairs of the cell at one posture per arm, sorted like the reference's report.

        q          : (A, 6) robot joints of every arm, rad, in :attr:`arm_names` order
        instrument : (A, 2) roll and wrist of every arm's instrument, rad (ignored for an arm without one)
        arm        : index of the arm whose pairs are tested, or None for every pair
        """
        # C order, as the kernel was compiled for (a view in another layout would compile it again, in a tick)
        qa = np.ascontiguousarray(q, dtype=np.float64)
        ia = np.ascontiguousarray(instrument, dtype=np.float64)
        A = len(self.arm_names)
        if qa.shape != (A, 6):
            raise InvalidInput(f"Expected q with shape ({A}, 6), got {qa.shape}", field="q")
        if ia.shape != (A, 2):
            raise InvalidInput(f"Expected instrument with shape ({A}, 2), got {ia.shape}", field="instrument")
        pi, pj, arm_next, part_next = self._every if arm is None else self._pairs[arm]
        if not self.compiled:
            if not (np.isfinite(qa).all() and np.isfinite(ia).all()):
                raise InvalidInput(_NOT_FINITE, field="q")
            return self._reference(qa, ia, arm)
        # the finite check is the kernel's too: on the tick path the wrapper's NumPy calls cost more than it
        n = int(
            _cell_hits(
                qa,
                ia,
                self._has_instrument,
                *self._chain,
                *self._parts,
                BROAD_PAD,
                pi,
                pj,
                arm_next,
                part_next,
                *self._scratch,
                self._out,
            )
        )
        if n < 0:
            raise InvalidInput(_NOT_FINITE, field="q")
        if n == 0:
            return ()
        names = self.names
        return tuple(sorted((names[pi[m]], names[pj[m]]) for m in self._out[:n]))

    def first_hit(
        self, Q: ArrayLike, instrument: ArrayLike, arm: int | None = None, judge: ArrayLike | None = None
    ) -> tuple[int, tuple[tuple[str, str], ...]] | None:
        """The first posture of a sequence at which :meth:`check` finds a pair, and the pairs; None if none does.

        Q          : (S, A, 6) robot joints of every arm at each of S postures (a planned trajectory's samples)
        instrument : (S, A, 2) roll and wrist of every arm's instrument
        judge      : (S,) which postures to judge (default all): one equal to the one before has its answer

        The same kernel as :meth:`check`, looped in compiled code: a planner judges thousands of postures at once.
        """
        Qa = np.ascontiguousarray(Q, dtype=np.float64)
        Ia = np.ascontiguousarray(instrument, dtype=np.float64)
        A = len(self.arm_names)
        if Qa.ndim != 3 or Qa.shape[1:] != (A, 6):
            raise InvalidInput(f"Expected Q with shape (S, {A}, 6), got {Qa.shape}", field="q")
        if Ia.shape != (Qa.shape[0], A, 2):
            raise InvalidInput(
                f"Expected instrument with shape ({Qa.shape[0]}, {A}, 2), got {Ia.shape}", field="instrument"
            )
        which = np.ones(Qa.shape[0], dtype=np.bool_) if judge is None else np.ascontiguousarray(judge, dtype=np.bool_)
        if not self.compiled:
            for s in np.flatnonzero(which).tolist():
                pairs = self.check(Qa[s], Ia[s], arm)
                if pairs:
                    return s, pairs
            return None
        pi, pj, arm_next, part_next = self._every if arm is None else self._pairs[arm]
        found = int(
            _first_hit(
                Qa,
                Ia,
                which,
                self._has_instrument,
                *self._chain,
                *self._parts,
                BROAD_PAD,
                pi,
                pj,
                arm_next,
                part_next,
                *self._scratch,
                self._out,
            )
        )
        if found == -1:
            return None
        if found < -1:
            raise InvalidInput(f"posture {-2 - found}: {_NOT_FINITE}", field="q")
        return found, self.check(Qa[found], Ia[found], arm)

    def _reference(self, q: FloatArray, inst: FloatArray, arm: int | None) -> tuple[tuple[str, str], ...]:
        postures = {
            name: (q[k], np.array([inst[k, 0], inst[k, 1], 0.0]) if self._instrumented[k] else None)
            for k, name in enumerate(self.arm_names)
        }
        pairs = self.model.check(postures).pairs
        if arm is None:
            return pairs
        prefix = self.arm_names[arm] + "/"
        return tuple(p for p in pairs if p[0].startswith(prefix) or p[1].startswith(prefix))


__all__ = ["CellChecker"]
