"""Measured instrument forces, from amplifier counts to the PHANToM frame (thesis 2.6, 3.3.5).

Each instrument carries strain gauges near the distal end of its shaft, wired as
two full bridges that measure the lateral forces along the gauge frame's x and y
axes; the axial channel is disabled because the gripper's drive wires disturb it
(thesis 2.6). GSV3CAN amplifiers send one signed 16-bit value per channel; the
gauges were calibrated with standard weights, which gives a linear law per channel
(``f = gain * (counts - zero)``, :func:`gauge_forces_from_counts`).

Thesis 3.3.5 then rotates the gauge forces into the basis frame with the flange
rotation, ``0f = 0_F R * Gf``, takes a settable offset off (reset by a foot switch
while nothing touches the instrument) and rotates the result into the PHANToM frame
before it is displayed.

Correction of the thesis' simplification: it takes the gauge frame G parallel to
the flange frame F ("force vectors Gfx and Gfy are collinear to 0_F Tx and 0_F Ty").
That holds only while the instrument's own roll wheel is at zero. The shaft axis is
``z_F`` (thesis 3.3.4: the shaft's x_M axis "is identical with the z_F axis of the
robot's flange"), and when the wheel turns the shaft by ``gamma'_M`` relative to the
flange (``gamma_M = gamma'_M + gamma_F``), the gauges turn with it. So here
``R_F_G = Rz(gauge_mount_angle + shaft_roll)``: ``gauge_mount_angle`` is where the
x bridge sits on the shaft at zero roll, ``shaft_roll`` is the wheel's angle
``gamma'_M``. Both default to zero, which reproduces the thesis.

The offset (tare) is taken in the gauge frame, before the rotation, because the
thermal drift it compensates belongs to the bridges and turns with them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from shared.errors import InvalidInput, StateConflict
from shared.kinematics.transforms import FloatArray, as_transform, rot_z

#: Range of a signed 16-bit amplifier value (thesis 2.6: GSV3CAN, 16 bit per value).
COUNTS_MIN = -32768
COUNTS_MAX = 32767


def _finite(x: ArrayLike, name: str) -> FloatArray:
    A = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(A)):
        raise InvalidInput(f"{name} contains NaN or infinite values", field=name)
    return A


def _gauge_vector(f: ArrayLike, name: str) -> FloatArray:
    A = _finite(f, name)
    if A.ndim < 1 or A.shape[-1] not in (2, 3):
        raise InvalidInput(f"Expected {name} with shape (..., 2) or (..., 3), got {A.shape}", field=name)
    return A


def gauge_forces_from_counts(counts: ArrayLike, gain: ArrayLike, zero: ArrayLike) -> FloatArray:
    """Lateral gauge forces from amplifier counts, linear calibration per channel (thesis 2.6).

    counts : array, shape (..., 2)   signed 16-bit values of the x and y bridges
    gain   : array, shape (2,) or scalar   N per count (its sign carries the bridge polarity)
    zero   : array, shape (2,) or scalar   counts at zero force
    returns array, shape (..., 2), N, in the gauge frame G
    """
    c = _finite(counts, "counts")
    if c.ndim < 1 or c.shape[-1] != 2:
        raise InvalidInput(f"Expected counts with shape (..., 2), got {c.shape}", field="counts")
    if np.any((c < COUNTS_MIN) | (c > COUNTS_MAX)):
        raise InvalidInput(
            f"counts outside the signed 16-bit range [{COUNTS_MIN}, {COUNTS_MAX}]",
            field="counts",
            lowest=float(np.min(c)),
            highest=float(np.max(c)),
        )
    k = _finite(gain, "gain")
    z = _finite(zero, "zero")
    for name, v in (("gain", k), ("zero", z)):
        if v.shape not in ((), (1,), (2,)):
            raise InvalidInput(f"Expected {name} with shape (2,) or a scalar, got {v.shape}", field=name)
    if np.any(k == 0.0):
        raise InvalidInput("gain must be non-zero for every channel", field="gain")
    f: FloatArray = k * (c - z)
    return f


def basis_force_from_gauge(
    f_G: ArrayLike,
    T_0_F: ArrayLike,
    *,
    shaft_roll: ArrayLike = 0.0,
    gauge_mount_angle: float = 0.0,
    tare: ArrayLike | None = None,
) -> FloatArray:
    """Gauge forces in the basis frame: ``0f = 0_F R * R_F_G * (Gf - tare)`` (thesis 3.3.5).

    f_G               : array, shape (..., 2) lateral forces, or (..., 3) with an axial
                        component (used as given), N, gauge frame G
    T_0_F             : array, shape (..., 4, 4)   flange pose in the basis frame
    shaft_roll        : array, shape (...) or scalar   the instrument's roll gamma'_M, rad
    gauge_mount_angle : angle of the gauges' x axis from x_F at zero roll, rad
    tare              : array, shape like the last axis of f_G: offset subtracted first
    returns array, shape (..., 3), N
    """
    f = _gauge_vector(f_G, "f_G")
    T = as_transform(T_0_F, "T_0_F")
    roll = _finite(shaft_roll, "shaft_roll")
    if not np.isfinite(gauge_mount_angle):
        raise InvalidInput("gauge_mount_angle is not finite", field="gauge_mount_angle")
    if tare is not None:
        t = _finite(tare, "tare")
        if t.shape[-1:] != f.shape[-1:]:
            raise InvalidInput(f"Expected tare with last axis {f.shape[-1]}, got shape {t.shape}", field="tare")
        f = f - t
    if f.shape[-1] == 2:
        f = np.concatenate([f, np.zeros((*f.shape[:-1], 1))], axis=-1)  # axial channel disabled (thesis 2.6)
    R_0_G = T[..., :3, :3] @ rot_z(gauge_mount_angle + roll)
    f0: FloatArray = np.einsum("...ij,...j->...i", R_0_G, f)
    return f0


def device_force_from_basis(f_0: ArrayLike, T_0_P: ArrayLike) -> FloatArray:
    """A basis-frame force in the PHANToM frame P: ``Pf = R_0P^T 0f`` (thesis 3.3.5).

    f_0   : array, shape (..., 3), N
    T_0_P : array, shape (..., 4, 4)   pose of the device frame P in the basis frame
    returns array, shape (..., 3), N
    """
    f = _finite(f_0, "f_0")
    if f.ndim < 1 or f.shape[-1] != 3:
        raise InvalidInput(f"Expected f_0 with shape (..., 3), got {f.shape}", field="f_0")
    T = as_transform(T_0_P, "T_0_P")
    fP: FloatArray = np.einsum("...ji,...j->...i", T[..., :3, :3], f)
    return fP


def tare_offsets(samples_G: ArrayLike, *, max_force: float) -> FloatArray:
    """Offset to subtract from later readings: the mean of readings taken without contact.

    The thesis resets the offset with a foot switch "pressed if no forces are exerted
    on the gauges" (3.3.5); a reading above ``max_force`` means something touches the
    instrument, and taring then would hide that force from the user for good.

    samples_G : array, shape (n, 2) or (n, 3), N, gauge frame
    max_force : largest magnitude a no-contact reading may have (drift included), N
    returns array, shape (2,) or (3,), N

    Raises :class:`StateConflict` if any sample is larger than ``max_force``.
    """
    s = _gauge_vector(samples_G, "samples_G")
    if s.ndim != 2 or s.shape[0] == 0:
        raise InvalidInput(f"Expected samples_G with shape (n, 2) or (n, 3), n >= 1, got {s.shape}", field="samples_G")
    if not (np.isfinite(max_force) and max_force > 0.0):
        raise InvalidInput(f"max_force must be positive and finite, got {max_force!r}", field="max_force")
    mag = np.linalg.norm(s, axis=-1)
    worst = int(np.argmax(mag))
    if mag[worst] > max_force:
        raise StateConflict(
            f"samples_G[{worst}] reads {mag[worst]:.4g} N, more than {max_force:g} N: "
            "a contact force is present, the offset is not reset",
            field="samples_G",
            sample=worst,
            force=float(mag[worst]),
            max_force=float(max_force),
        )
    offset: FloatArray = np.mean(s, axis=0)
    return offset


def scale_force(f: ArrayLike, gain: ArrayLike, limit: ArrayLike) -> FloatArray:
    """Amplify a force and saturate its magnitude at ``limit``, keeping its direction.

    The thesis amplifies measured forces arbitrarily (2.6) for a device that shows at
    most 8.5 N (2.5); clipping each component instead would turn the force.

    f     : array, shape (..., 3), N
    gain  : array, shape (...) or scalar, >= 0
    limit : array, shape (...) or scalar, > 0, N (the device's maximum, 8.5 N for
            the Premium 1.5)
    returns array, shape (..., 3), N
    """
    v = _finite(f, "f")
    if v.ndim < 1 or v.shape[-1] != 3:
        raise InvalidInput(f"Expected f with shape (..., 3), got {v.shape}", field="f")
    k = _finite(gain, "gain")
    if np.any(k < 0.0):
        raise InvalidInput("gain must be >= 0 (a sign change belongs in the frame transforms)", field="gain")
    lim = _finite(limit, "limit")
    if np.any(lim <= 0.0):
        raise InvalidInput("limit must be > 0", field="limit")
    g = k[..., None] * v
    mag = np.linalg.norm(g, axis=-1)
    factor = np.where(mag > lim, lim / np.where(mag > 0.0, mag, 1.0), 1.0)
    out: FloatArray = g * factor[..., None]
    return out
