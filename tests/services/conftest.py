"""Fixtures of the device tests."""

from __future__ import annotations

import pytest

from shared.cell import CanBusConfig
from tests.waiting import free_udp_port


@pytest.fixture
def bus() -> CanBusConfig:
    """A CAN bus of its own for each test: the multicast group on a free UDP port."""
    return CanBusConfig(port=free_udp_port())
