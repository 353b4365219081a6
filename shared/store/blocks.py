"""Sample blocks of the trajectory store: encoding, decoding, time-range selection and decimation.

The thesis recorded "all parameters of the system (postures, forces, switch
states etc.)" into a MySQL table, one row per sample (thesis 3.4.1, 3.4.5).
At the full rate of the cell (four arms at the controller rate, two masters at
1 kHz, four force amplifiers at 1220 values/s) that is about 10,000 rows and
60,000 numbers a second, so the store keeps one row per *block*: the samples
of one stream over a stretch of time, as one compressed array (see
:mod:`shared.store.models` and
docs/decisions/0013-sample-blocks-instead-of-a-row-per-sample.md). This
module is the pure NumPy half of that layout; it knows nothing about SQL.

Block format (version 1)::

    byte 0      format version (1)
    byte 1      codec: 0 = raw, 1 = zlib
    bytes 2..   payload: float64 little-endian array of shape (1 + C, N),
                row 0 the time stamps, row 1 + j column j; byte-shuffled
                (all first bytes, then all second bytes, ...) before zlib

Row-major over columns keeps each signal contiguous, and the byte shuffle
puts the slowly varying exponent and high mantissa bytes of neighbouring
samples next to each other, which is what lets zlib at level 1 shrink sensor
data at the rate the recorder writes it.

Decimation for plots (``decimate``):

* ``"stride"`` keeps every k-th sample (real samples, as replay needs them);
* ``"minmax"`` splits the range into buckets of equal sample count and keeps,
  per bucket, the first sample's time with each column's minimum and the last
  sample's time with each column's maximum, so that force peaks survive a
  2000-point plot of a long recording. Both return at most ``max_points``
  samples.
"""

from __future__ import annotations

import zlib
from typing import Literal

import numpy as np
import numpy.typing as npt

from shared.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]

FORMAT_VERSION = 1
CODEC_RAW = 0
CODEC_ZLIB = 1
_HEADER = 2
_LE_F64 = np.dtype("<f8")

DecimationMode = Literal["stride", "minmax"]
DECIMATION_MODES: tuple[str, ...] = ("stride", "minmax")


def encode_block(t: FloatArray, values: FloatArray, *, compress: bool = True) -> bytes:
    """The bytes of one block.

    t      : array, shape (N,)     time stamps, s
    values : array, shape (N, C)   one row per sample
    """
    t = np.asarray(t, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if t.ndim != 1:
        raise InvalidInput(f"Expected t with shape (N,), got {t.shape}", field="t")
    if values.ndim != 2 or values.shape[0] != t.shape[0]:
        raise InvalidInput(f"Expected values with shape ({t.shape[0]}, C), got {values.shape}", field="values")
    columns = np.empty((1 + values.shape[1], t.shape[0]), dtype=_LE_F64)
    columns[0] = t
    columns[1:] = values.T
    raw = columns.view(np.uint8).reshape(-1, 8)
    if not compress:
        return bytes((FORMAT_VERSION, CODEC_RAW)) + raw.tobytes()
    shuffled = np.ascontiguousarray(raw.T)
    return bytes((FORMAT_VERSION, CODEC_ZLIB)) + zlib.compress(shuffled.tobytes(), 1)


def decode_block(data: bytes, count: int, n_columns: int) -> tuple[FloatArray, FloatArray]:
    """``(t, values)`` of a block written by :func:`encode_block`.

    count     : number of samples N the block holds
    n_columns : number of value columns C
    returns   : t shape (N,), values shape (N, C)

    A block that does not decode to exactly that shape is an
    :class:`InvalidInput` naming ``data`` (a damaged row or an import file
    that lies about its contents).
    """
    if len(data) < _HEADER:
        raise InvalidInput("Block is shorter than its header", field="data", size=len(data))
    version, codec = data[0], data[1]
    if version != FORMAT_VERSION:
        raise InvalidInput(f"Unknown block format version {version}", field="data", version=version)
    n_bytes = count * (1 + n_columns) * 8
    payload = data[_HEADER:]
    if codec == CODEC_ZLIB:
        try:
            payload = zlib.decompress(payload)
        except zlib.error as exc:
            raise InvalidInput(f"Block does not decompress: {exc}", field="data") from exc
        if len(payload) != n_bytes:
            raise InvalidInput(
                f"Block holds {len(payload)} bytes, expected {n_bytes} for {count} samples of {n_columns} columns",
                field="data",
            )
        raw = np.frombuffer(payload, dtype=np.uint8).reshape(8, -1).T
    elif codec == CODEC_RAW:
        if len(payload) != n_bytes:
            raise InvalidInput(
                f"Block holds {len(payload)} bytes, expected {n_bytes} for {count} samples of {n_columns} columns",
                field="data",
            )
        raw = np.frombuffer(payload, dtype=np.uint8).reshape(-1, 8)
    else:
        raise InvalidInput(f"Unknown block codec {codec}", field="data", codec=codec)
    columns = np.ascontiguousarray(raw).view(_LE_F64).reshape(1 + n_columns, count).astype(np.float64)
    return columns[0], columns[1:].T


def concatenate_blocks(parts: list[tuple[FloatArray, FloatArray]], n_columns: int) -> tuple[FloatArray, FloatArray]:
    """Join decoded blocks into one series sorted by time (stable, so equal stamps keep their order).

    returns : t shape (N,), values shape (N, C)
    """
    if not parts:
        return np.empty(0), np.empty((0, n_columns))
    t = np.concatenate([p[0] for p in parts])
    values = np.concatenate([p[1] for p in parts], axis=0)
    if t.size > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")
        t, values = t[order], values[order]
    return t, values


def select_range(t: FloatArray, values: FloatArray, t0: float, t1: float) -> tuple[FloatArray, FloatArray]:
    """The samples with ``t0 <= t <= t1`` of a time-sorted series."""
    lo = int(np.searchsorted(t, t0, side="left"))
    hi = int(np.searchsorted(t, t1, side="right"))
    return t[lo:hi], values[lo:hi]


def decimate(
    t: FloatArray, values: FloatArray, max_points: int, mode: DecimationMode = "stride"
) -> tuple[FloatArray, FloatArray]:
    """At most ``max_points`` samples of a time-sorted series, for plots (see the module docstring).

    t      : array, shape (N,)
    values : array, shape (N, C)
    """
    if max_points < 2:
        raise InvalidInput(f"Expected max_points >= 2, got {max_points}", field="max_points", value=max_points)
    n = t.shape[0]
    if n <= max_points:
        return t, values
    if mode == "stride":
        step = -(-n // max_points)  # ceil, so the result never exceeds max_points
        return t[::step], values[::step]
    if mode != "minmax":
        raise InvalidInput(
            f"Expected mode to be one of {', '.join(DECIMATION_MODES)}, got {mode!r}", field="mode", value=mode
        )
    buckets = max_points // 2
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    starts, ends = edges[:-1], edges[1:]
    # every bucket holds at least one sample since n > max_points >= 2 * buckets
    out_t = np.empty(2 * buckets)
    out_t[0::2] = t[starts]
    out_t[1::2] = t[ends - 1]
    out_v = np.empty((2 * buckets, values.shape[1]))
    if values.shape[1]:
        out_v[0::2] = np.minimum.reduceat(values, starts, axis=0)
        out_v[1::2] = np.maximum.reduceat(values, starts, axis=0)
    return out_t, out_v
