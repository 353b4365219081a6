"""Sample blocks: lossless round trip, refusal of damaged blocks, range cuts and plot decimation."""

from __future__ import annotations

import numpy as np
import pytest

from shared.errors import InvalidInput
from shared.store.blocks import concatenate_blocks, decimate, decode_block, encode_block, select_range


@pytest.mark.parametrize("compress", [True, False])
def test_round_trip_is_bit_exact(compress: bool) -> None:
    rng = np.random.default_rng(1)
    t = 1.7e9 + np.cumsum(rng.uniform(0.0005, 0.0015, size=1000))
    values = rng.normal(size=(1000, 7)) * 10.0 ** rng.integers(-6, 6, size=7)
    data = encode_block(t, values, compress=compress)
    t2, v2 = decode_block(data, 1000, 7)
    assert t2.tobytes() == t.tobytes() and v2.tobytes() == np.ascontiguousarray(values).tobytes()


def test_smooth_signals_compress() -> None:
    t = 1.7e9 + np.arange(10_000) * 1e-3
    values = np.column_stack([np.sin(t - 1.7e9), np.cos(0.3 * (t - 1.7e9)), np.full_like(t, 0.25)])
    assert len(encode_block(t, values)) < 0.75 * 8 * 4 * t.size


def test_empty_block_round_trips() -> None:
    t, v = decode_block(encode_block(np.empty(0), np.empty((0, 3))), 0, 3)
    assert t.shape == (0,) and v.shape == (0, 3)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda b: b[:1], "header"),
        (lambda b: bytes([9]) + b[1:], "version"),
        (lambda b: b[:1] + bytes([7]) + b[2:], "codec"),
        (lambda b: b[:2] + b"garbage", "decompress"),
        (lambda b: b[:-4], "decompress|bytes"),
    ],
)
def test_damaged_blocks_are_refused_naming_data(mutate, match: str) -> None:  # type: ignore[no-untyped-def]
    data = encode_block(np.arange(10.0), np.ones((10, 2)))
    with pytest.raises(InvalidInput, match=match) as info:
        decode_block(mutate(data), 10, 2)
    assert info.value.field == "data"


def test_wrong_count_is_refused() -> None:
    data = encode_block(np.arange(10.0), np.ones((10, 2)))
    with pytest.raises(InvalidInput, match="expected"):
        decode_block(data, 11, 2)


def test_encode_checks_shapes() -> None:
    with pytest.raises(InvalidInput, match="values"):
        encode_block(np.arange(3.0), np.ones((4, 2)))


def test_concatenate_sorts_overlapping_blocks_and_range_is_inclusive() -> None:
    a = (np.array([0.0, 2.0, 4.0]), np.array([[0.0], [2.0], [4.0]]))
    b = (np.array([1.0, 3.0]), np.array([[1.0], [3.0]]))
    t, v = concatenate_blocks([a, b], 1)
    np.testing.assert_array_equal(t, [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(v[:, 0], t)
    t2, v2 = select_range(t, v, 1.0, 3.0)
    np.testing.assert_array_equal(v2[:, 0], [1, 2, 3])
    np.testing.assert_array_equal(t2, [1, 2, 3])


@pytest.mark.parametrize("n", [2001, 5000, 60_000])
@pytest.mark.parametrize("mode", ["stride", "minmax"])
def test_decimation_never_exceeds_max_points(n: int, mode: str) -> None:
    t = np.arange(n, dtype=float)
    t2, v2 = decimate(t, np.ones((n, 2)), 2000, mode)  # type: ignore[arg-type]
    assert 1000 <= t2.shape[0] <= 2000 and v2.shape == (t2.shape[0], 2)
    assert np.all(np.diff(t2) >= 0)


def test_minmax_keeps_a_single_spike_that_stride_misses() -> None:
    n = 60_000
    t = np.arange(n) * 1e-3
    v = np.zeros((n, 1))
    v[12_345] = 5.0  # a force peak one sample wide
    v[40_001] = -3.0
    _, envelope = decimate(t, v, 2000, "minmax")
    assert envelope.max() == 5.0 and envelope.min() == -3.0
    _, strided = decimate(t, v, 2000, "stride")
    assert strided.max() == 0.0


def test_decimation_rejects_bad_arguments() -> None:
    with pytest.raises(InvalidInput, match="max_points"):
        decimate(np.arange(10.0), np.ones((10, 1)), 1)
    with pytest.raises(InvalidInput, match="mode"):
        decimate(np.arange(10.0), np.ones((10, 1)), 4, "lttb")  # type: ignore[arg-type]
