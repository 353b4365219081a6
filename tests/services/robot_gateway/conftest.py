"""Fixtures of the gateway tests: the simulated ARAMIS cell on free ports, in the test's loop or in its own process."""

from __future__ import annotations

import asyncio
import contextlib
import os
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from services.device_sim.host import SimulatedCell
from services.device_sim.servo import JointServo
from services.device_sim.settings import DeviceSimSettings
from services.robot_gateway.core.motion import SynchronizedTrackingFilter, TrackingFilter
from services.robot_gateway.gateway import Gateway
from services.robot_gateway.settings import GatewaySettings
from shared.cell import CellConfig, load_cell
from tests.system import free_port

REPO = Path(__file__).resolve().parents[3]


#: Stream timeout of the streaming tests, s: a loaded machine must not turn a 50-300 Hz stream stale.
TOLERANT_TIMEOUT = 0.3


@pytest.fixture
async def tolerant_gateway(sim: SimulatedCell, tmp_path: Path) -> AsyncIterator[Gateway]:
    """The gateway of ``sim`` in the test's loop, with the stream timeout ``TOLERANT_TIMEOUT``."""
    gw = Gateway(sim.cell, GatewaySettings(data_dir=tmp_path, robot_gateway_stream_timeout=TOLERANT_TIMEOUT))
    await gw.start()
    try:
        yield gw
    finally:
        await gw.stop()


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels(tmp_path_factory: pytest.TempPathFactory) -> None:
    """The numba kernels of the control tick and the simulated servo compiled (or loaded from numba's cache)
    before any test's loops run: on a fresh checkout a compile takes seconds, and one inside a test that runs
    the simulated cell in its loop stalls the simulated switch box into the emergency stop. A gateway built
    (not started) compiles the collision checker's, the port guard's and the compiled chain's kernels."""
    Gateway(load_cell("aramis"), GatewaySettings(data_dir=tmp_path_factory.mktemp("warm")))
    q = np.zeros(6)
    JointServo(q, np.tile([-1.0, 1.0], (6, 1)), np.ones(6), np.ones(6))
    for cls in (TrackingFilter, SynchronizedTrackingFilter):
        cls(q, np.ones(6), np.ones(6), 0.003).advance(np.full(6, 0.1))


@pytest.fixture
async def sim(tmp_path: Path) -> AsyncIterator[SimulatedCell]:
    cell = SimulatedCell(load_cell("aramis"), DeviceSimSettings(data_dir=tmp_path), ephemeral=True)
    await cell.start()
    try:
        yield cell
    finally:
        await cell.stop()


class SimProcess:
    """The simulated cell as the service ``device_sim`` in a process of its own, and its control API.

    For the tests of the gateway service, whose control process is a process of its own too: a simulated
    cell in the test's loop would share that loop with the test's clients and services, and a stall there
    (a recorder writing, a test parsing) would silence the simulated switch box and controllers, as no real
    cell's devices are ever silenced by a client's load.
    """

    def __init__(self, process: asyncio.subprocess.Process, url: str, client: httpx.AsyncClient) -> None:
        self.process = process
        self.url = url
        self.client = client
        self.cell: CellConfig | None = None

    async def get(self, path: str) -> Any:
        r = await self.client.get(path)
        assert r.status_code == 200, r.text
        return r.json()

    async def send(self, method: str, path: str, body: Any | None = None) -> Any:
        r = await self.client.request(method, path, json=body)
        assert r.status_code == 200, r.text
        return r.json()

    async def controller(self, arm: str) -> dict[str, Any]:
        """The simulated controller of ``arm``: servo, alarm, real-time mode, joints ``q`` (rad)."""
        status = await self.get("/status")
        device: dict[str, Any] = status["devices"][f"{arm}.controller"]
        return device


@pytest.fixture
async def sim_process(tmp_path: Path) -> AsyncIterator[SimProcess]:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ARAMIS_")}
    env.update(
        ARAMIS_DATA_DIR=str(tmp_path / "sim"),
        ARAMIS_DEVICE_SIM_PORT=str(port),
        ARAMIS_DEVICE_SIM_EPHEMERAL="1",
        ARAMIS_LOG_LEVEL="WARNING",
    )
    log = (tmp_path / "sim.log").open("wb")
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "services.device_sim", cwd=REPO, env=env, stdout=log, stderr=log
    )
    url = f"http://127.0.0.1:{port}/api"
    async with httpx.AsyncClient(base_url=url, timeout=10.0) as client:
        sim = SimProcess(proc, url, client)
        try:

            async def answers() -> bool:
                with contextlib.suppress(httpx.HTTPError):
                    return (await client.get("/status")).status_code == 200
                return False

            ok = False

            async def poll() -> None:
                nonlocal ok
                while proc.returncode is None and not (ok := await answers()):
                    await asyncio.sleep(0.1)

            await asyncio.wait_for(poll(), timeout=60.0)
            assert ok, f"the simulated cell did not start: {(tmp_path / 'sim.log').read_text()}"
            sim.cell = CellConfig.model_validate(await sim.get("/cell"))
            yield sim
        finally:
            if proc.returncode is None:
                proc.terminate()
                try:
                    await asyncio.wait_for(proc.wait(), timeout=10.0)
                except TimeoutError:
                    proc.kill()
                    await proc.wait()
            log.close()
