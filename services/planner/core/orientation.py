"""Orientations through key-frames on SO(3), with the timing of the positions (thesis 3.4.4).

The thesis interpolates the instrument's posture between key-frames but leaves open how the orientation is
interpolated. Here it is interpolated on SO(3) itself, never through Euler angles or a matrix blend, with the same
key-frames, times and modes as the positions (:mod:`services.planner.core.interpolation`):

* **Stop at each key-frame**: the geodesic (slerp) from one key-frame's orientation to the next, carried by the
  segment's sigmoid fraction, so the orientation starts and stops with the position.
* **Non-stop**: the cumulative cubic Hermite curve on SO(3) of Kim, Kim and Shin (SIGGRAPH 1995):
  on the segment from ``R_a`` at ``t_a`` to ``R_b`` at ``t_b`` (``Δ``, ``s`` as for the positions)

      R(s) = R_a Exp(w1 β1(s)) Exp(w2 β2(s)) Exp(w3 β3(s)),
      β1 = 1 - (1 - s)³,  β2 = 3s² - 2s³,  β3 = s³,
      w1 = Δ ω_a / 3,  w3 = Δ ω_b / 3,  w2 = Log(Exp(-w1) R_aᵀ R_b Exp(-w3)),

  which passes ``R_a`` and ``R_b`` exactly with body angular velocities ``ω_a`` and ``ω_b`` there. The key-frames'
  angular velocities are the TCB tangents of the positions' formula applied to the body-frame chord velocities
  ``Log(R_{i-1}ᵀ R_i) / Δ₋`` and ``Log(R_iᵀ R_{i+1}) / Δ₀`` (zero at the ends: at rest). Why this and not squad:
  squad needs its own control quaternions and does not take a velocity at the key-frames, so TCB's tension,
  continuity and bias could not act on the orientation; the cumulative form takes the TCB velocities as they are,
  is C¹ at every key-frame with C = 0, and for rotations about one fixed axis is exactly the positions' TCB spline
  of the angle (the tests check both).

Each chord must be shorter than a half turn (its Log is then unique); a longer one is refused naming the
key-frame, since the user's intent (which way round) is not knowable.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from shared.errors import InvalidInput
from shared.kinematics.transforms import FloatArray

__all__ = ["MAX_CHORD", "orientation_stop_and_go", "orientation_tcb"]


def _exp(w: FloatArray) -> FloatArray:
    """Unit quaternions (w, x, y, z) of the rotation vectors ``w`` (N, 3)."""
    angle = np.linalg.norm(w, axis=1)
    half = 0.5 * angle
    # sin(a/2)/a, by its series where a is tiny
    k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle * angle / 48.0)
    return np.concatenate([np.cos(half)[:, None], w * k[:, None]], axis=1)


def _mul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton products of quaternions (N, 4)."""
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bx, by, bz = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def _matrix(q: FloatArray) -> FloatArray:
    """Rotation matrices (N, 3, 3) of unit quaternions (N, 4)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.empty((q.shape[0], 3, 3))
    out[:, 0, 0] = 1 - 2 * (y * y + z * z)
    out[:, 0, 1] = 2 * (x * y - w * z)
    out[:, 0, 2] = 2 * (x * z + w * y)
    out[:, 1, 0] = 2 * (x * y + w * z)
    out[:, 1, 1] = 1 - 2 * (x * x + z * z)
    out[:, 1, 2] = 2 * (y * z - w * x)
    out[:, 2, 0] = 2 * (x * z - w * y)
    out[:, 2, 1] = 2 * (y * z + w * x)
    out[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return out


#: The largest rotation between consecutive key-frames, rad (just under a half turn, where Log is ambiguous).
MAX_CHORD = np.pi - 1e-6


def _chords(R: FloatArray) -> FloatArray:
    """Body-frame rotation vectors from each key-frame to the next, (K - 1, 3); refused past :data:`MAX_CHORD`."""
    rel = Rotation.from_matrix(np.einsum("kji,kjl->kil", R[:-1], R[1:]))
    w: FloatArray = np.asarray(rel.as_rotvec(), dtype=np.float64)
    ang = np.linalg.norm(w, axis=1)
    if np.any(ang > MAX_CHORD):
        i = int(np.argmax(ang > MAX_CHORD))
        raise InvalidInput(
            f"key-frames {i} and {i + 1} differ by {np.degrees(ang[i]):.1f} deg of rotation: at most 180 deg "
            "between consecutive key-frames (add one in between)",
            field=f"keyframes.{i + 1}.pose.orientation",
        )
    return w


def _rotations(R: ArrayLike) -> FloatArray:
    M = np.asarray(R, dtype=np.float64)
    if M.ndim != 3 or M.shape[1:] != (3, 3):
        raise InvalidInput(f"orientations must have shape (K, 3, 3), got {M.shape}", field="keyframes")
    return M


def orientation_tcb(times: ArrayLike, R: ArrayLike, t: ArrayLike, tcb: ArrayLike | None = None) -> FloatArray:
    """The non-stop orientation at the times ``t`` (N,) through the key-frame rotations ``R`` (K, 3, 3), (N, 3, 3)."""
    from services.planner.core.interpolation import tcb_tangents  # same weights as the positions

    tk = np.asarray(times, dtype=np.float64)
    Rk = _rotations(R)
    chords = _chords(Rk)  # (K-1, 3), body frame of key-frame i (= of i+1: the chord's axis is in both)
    K = tk.shape[0]
    # TCB tangents of the "path" whose chord velocities are the chords / Δ: integrate the chords into a virtual
    # sequence of points whose differences are the chords, so tcb_tangents' formula applies unchanged.
    pts = np.vstack([np.zeros(3), np.cumsum(chords, axis=0)])
    incoming, outgoing = tcb_tangents(tk, pts, tcb)
    tt = np.clip(np.asarray(t, dtype=np.float64), tk[0], tk[-1])
    i = np.clip(np.searchsorted(tk, tt, side="right") - 1, 0, K - 2)
    dt = tk[i + 1] - tk[i]
    s = (tt - tk[i]) / dt
    w1 = dt[:, None] * outgoing[i] / 3.0
    w3 = dt[:, None] * incoming[i + 1] / 3.0
    # per segment, w2 = Log(Exp(-w1) R_a^T R_b Exp(-w3)) with R_a^T R_b = Exp(chord)
    seg_w1 = (tk[1:] - tk[:-1])[:, None] * outgoing[:-1] / 3.0
    seg_w3 = (tk[1:] - tk[:-1])[:, None] * incoming[1:] / 3.0
    mid = Rotation.from_rotvec(-seg_w1) * Rotation.from_rotvec(chords) * Rotation.from_rotvec(-seg_w3)
    w2 = mid.as_rotvec()[i]
    b1 = 1.0 - (1.0 - s) ** 3
    b2 = 3.0 * s * s - 2.0 * s**3
    b3 = s**3
    # the three factors as quaternions (one product per sample), then R_a times their matrix
    q = _mul(_mul(_exp(w1 * b1[:, None]), _exp(w2 * b2[:, None])), _exp(w3 * b3[:, None]))
    out: FloatArray = np.matmul(Rk[i], _matrix(q))  # twice as fast as einsum for stacks of 3 x 3
    exact = tt == tk[i + 1]
    out[exact] = Rk[i + 1][exact]
    start = tt == tk[i]
    out[start] = Rk[i][start]
    return out


def orientation_stop_and_go(R: ArrayLike, segment: ArrayLike, fraction: ArrayLike) -> FloatArray:
    """Slerp of each segment's key-frame orientations by its sigmoid fraction, (N, 3, 3).

    segment, fraction : (N,) from :func:`~services.planner.core.interpolation.stop_and_go`
    """
    Rk = _rotations(R)
    chords = _chords(Rk)
    seg = np.asarray(segment).astype(np.int64)
    f = np.asarray(fraction, dtype=np.float64)
    out: FloatArray = np.matmul(Rk[seg], _matrix(_exp(chords[seg] * f[:, None])))
    out[f >= 1.0] = Rk[seg + 1][f >= 1.0]
    out[f <= 0.0] = Rk[seg][f <= 0.0]
    return out
