"""The local channel between the gateway's API process and its control process.

One connected ``AF_UNIX`` stream socket (a socket pair made by the API process,
one end passed to the control process at its start) carries frames: a 4-byte
big-endian length, then a pickle of a tuple. Only the two processes of one
gateway hold its ends, so pickle is no door for anybody else; it carries the
numpy arrays of the samples and the error objects without a schema of their own.

NumPy arrays of float64 travel as their values (a list of Python floats and the
shape), not by NumPy's own reduction: that one goes through Python for every
array and cost ~9 us to pickle a (6,) array and ~6 us to unpickle it, and a batch
of samples holds ~40 small arrays. Pickling a batch of 18 samples took ~810 000
instructions that way and ~400 000 this way, unpickling ~490 000 and ~440 000
(``perf stat``). The arrays come back equal, C-contiguous, writeable, with their
dtype and shape; every other array goes NumPy's way.

Both sides use asyncio streams, whose ``write`` never blocks: the bytes wait in
the transport's buffer. A writer that must never wait on its reader (the control
process sending samples to an API process that is busy with a request) asks
:meth:`Channel.backlog` first and drops what it would queue beyond its bound.

Messages, each a tuple whose first item names it:

* API -> control: ``("call", id, target, method, args)`` answered by
  ``("reply", id, ok, value)``; ``("cast", target, method, args)`` answered by
  nothing (streamed commands). ``target`` is ``""`` for the gateway or an arm's name.
* control -> API: ``("ready", status)`` once the devices are configured;
  ``("samples", items)`` the bus messages to publish (see
  :mod:`services.robot_gateway.publisher`); ``("status", status)`` the whole
  gateway's state, a fixed number of times per second.
"""

from __future__ import annotations

import asyncio
import copyreg
import io
import pickle
import struct
from types import MappingProxyType
from typing import Any

import numpy as np

_HEADER = struct.Struct(">I")
#: The largest frame either side accepts (a status of every arm is ~20 kB; a batch of samples ~100 kB).
MAX_FRAME = 64 * 1024 * 1024


def _float64_array(values: list[float], shape: tuple[int, ...]) -> np.ndarray:
    """The array :func:`_reduce_array` took apart (the receiving side of a frame)."""
    return np.array(values, dtype=np.float64).reshape(shape)


def _reduce_array(a: np.ndarray) -> str | tuple[Any, ...]:
    if a.dtype == np.float64 and type(a) is np.ndarray:
        if a.ndim == 1:
            return np.array, (a.tolist(),)  # a list of Python floats: float64 again, the same shape
        return _float64_array, (a.ravel().tolist(), a.shape)
    return a.__reduce_ex__(pickle.HIGHEST_PROTOCOL)


class _Pickler(pickle.Pickler):
    dispatch_table = MappingProxyType({**copyreg.dispatch_table, np.ndarray: _reduce_array})


# One pickler and buffer for the process (each side sends from its event loop's thread only): a new pair per
# message cost a small one (a streamed command, ~1300 a second) a fifth more than pickle.dumps.
_buffer = io.BytesIO()
_pickler = _Pickler(_buffer, protocol=pickle.HIGHEST_PROTOCOL)


def dumps(message: tuple[Any, ...]) -> bytes:
    """The pickle of ``message`` as the channel sends it (module docstring)."""
    _buffer.seek(0)
    _buffer.truncate()
    try:
        _pickler.dump(message)
        return _buffer.getvalue()
    finally:
        _pickler.clear_memo()  # neither the next message's pickle nor the last message's objects keep it


class ChannelClosed(ConnectionError):
    """The other process closed its end (it exited, or it is shutting down)."""


class Channel:
    """Framed messages over one end of the socket pair (module docstring)."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader = reader
        self.writer = writer

    @classmethod
    async def open(cls, sock: Any) -> Channel:
        """The channel over ``sock`` (a connected ``AF_UNIX`` stream socket), in the running loop."""
        reader, writer = await asyncio.open_unix_connection(sock=sock, limit=MAX_FRAME)
        return cls(reader, writer)

    def send(self, message: tuple[Any, ...]) -> None:
        """Queue ``message``; never blocks (see :meth:`backlog`)."""
        if self.writer.is_closing():
            raise ChannelClosed("the channel is closed")
        data = dumps(message)
        self.writer.write(_HEADER.pack(len(data)) + data)

    def backlog(self) -> int:
        """Bytes written but not yet taken by the socket (the other side reads slower than this one writes)."""
        return self.writer.transport.get_write_buffer_size()

    async def receive(self) -> tuple[Any, ...]:
        """The next message; :class:`ChannelClosed` at the end of the stream."""
        try:
            header = await self.reader.readexactly(_HEADER.size)
            (size,) = _HEADER.unpack(header)
            if size > MAX_FRAME:
                raise ChannelClosed(f"frame of {size} bytes over the limit of {MAX_FRAME}")
            data = await self.reader.readexactly(size)
        except (asyncio.IncompleteReadError, ConnectionError) as exc:
            raise ChannelClosed("the other process closed the channel") from exc
        message = pickle.loads(data)
        if not isinstance(message, tuple) or not message:
            raise ChannelClosed(f"not a message: {type(message).__name__}")
        return message

    async def drain(self) -> None:
        await self.writer.drain()

    async def close(self) -> None:
        if not self.writer.is_closing():
            self.writer.close()
        try:
            await self.writer.wait_closed()
        except (ConnectionError, OSError):
            pass
