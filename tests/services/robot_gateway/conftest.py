"""Fixtures of the gateway tests: the simulated ARAMIS cell on free ports, in the test's loop."""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from services.device_sim.host import SimulatedCell
from services.device_sim.settings import DeviceSimSettings
from shared.cell import load_cell


@pytest.fixture
async def sim(tmp_path: Path) -> AsyncIterator[SimulatedCell]:
    cell = SimulatedCell(load_cell("aramis"), DeviceSimSettings(data_dir=tmp_path), ephemeral=True)
    await cell.start()
    try:
        yield cell
    finally:
        await cell.stop()
