"""Waiting on a condition with a deadline (never sleep-and-hope), and free ports for device tests."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


async def wait_for(predicate: Callable[[], bool], what: str = "condition", timeout: float = 5.0) -> None:
    """Poll ``predicate`` every 5 ms until it holds; AssertionError naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.005)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("", 0))
        return int(s.getsockname()[1])


def poll(fn: Callable[[], T], what: str = "condition", timeout: float = 5.0, interval: float = 0.05) -> T:
    """Call ``fn`` until it returns something true (then that); AssertionError naming ``what`` after ``timeout``
    s. For synchronous tests (the browser's) that wait on a service's answer."""
    deadline = time.monotonic() + timeout
    while not (value := fn()):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what} (last: {value!r})")
        time.sleep(interval)
    return value
