"""The channel's frames: what a pickle through it gives back (services.robot_gateway.channel)."""

from __future__ import annotations

import asyncio
import pickle
import socket

import numpy as np
import pytest

from services.robot_gateway.channel import Channel, ChannelClosed, dumps


def _same(a: object, b: object) -> None:
    assert type(a) is type(b)
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray)
        assert a.dtype == b.dtype and a.shape == b.shape
        assert b.flags.c_contiguous and b.flags.writeable
        np.testing.assert_array_equal(a, b)
        assert np.array_equal(np.signbit(a), np.signbit(b))  # -0.0 stays -0.0
    elif isinstance(a, (tuple, list)):
        assert isinstance(b, (tuple, list)) and len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same(x, y)
    else:
        assert a == b


ARRAYS = [
    np.array([0.1, -0.0, 1e300, -1e-300, 3.0, 4.5]),
    np.eye(4),
    np.arange(12.0).reshape(4, 3),
    np.zeros((0, 3)),
    np.zeros(0),
    np.arange(24.0).reshape(2, 3, 4),
    np.arange(10.0)[::2],  # not contiguous
    np.arange(12.0).reshape(3, 4).T,  # Fortran order
    np.array([np.nan, np.inf, -np.inf]),
    np.array([1, 2, 3], dtype=np.int32),  # NumPy's own way
    np.array([True, False]),
    np.float64(2.5),  # a scalar, not an array
]


@pytest.mark.parametrize("a", ARRAYS, ids=lambda a: f"{getattr(a, 'dtype', '')}{getattr(a, 'shape', '')}")
def test_arrays_come_back_as_they_went(a: np.ndarray) -> None:
    message = ("samples", [("js", ("arm1", 1.5, a, a, None))])
    back = pickle.loads(dumps(message))
    _same(message, back)
    nan = np.isnan(a) if a.dtype.kind == "f" else np.zeros(a.shape, bool)
    np.testing.assert_array_equal(nan, np.isnan(back[1][0][1][2]) if a.dtype.kind == "f" else nan)


def test_a_float_array_is_not_pickled_by_numpy() -> None:
    # the channel's own reduction: none of NumPy's reconstructors (by version and protocol) in the stream
    a = np.arange(6.0)
    numpys = (b"_frombuffer", b"_reconstruct")
    assert any(name in pickle.dumps((a,), protocol=pickle.HIGHEST_PROTOCOL) for name in numpys)
    assert not any(name in dumps((a,)) for name in numpys)


async def test_frames_cross_a_socket_pair() -> None:
    left, right = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
    a, b = await Channel.open(left), await Channel.open(right)
    try:
        sent = [("samples", [("cf", ("arm2", np.linspace(0, 1, 4), np.ones((4, 3))))]), ("status", {"x": 1})]
        for message in sent:
            a.send(message)
        for message in sent:
            _same(message, await asyncio.wait_for(b.receive(), 5.0))
        await a.close()
        with pytest.raises(ChannelClosed):
            await asyncio.wait_for(b.receive(), 5.0)
    finally:
        await b.close()


def test_a_message_that_cannot_be_pickled_leaves_the_next_one_whole() -> None:
    with pytest.raises((pickle.PicklingError, TypeError, AttributeError)):
        dumps(("status", lambda: None, np.arange(3.0)))
    message = ("samples", [("js", ("arm1", 2.0, np.arange(6.0), np.ones(6), None))])
    _same(message, pickle.loads(dumps(message)))
    assert pickle.loads(dumps(("reply", 1, True, None))) == ("reply", 1, True, None)
