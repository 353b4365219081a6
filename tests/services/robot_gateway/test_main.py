"""The gateway's entry points: the API process's server, and the control process that runs the ticks."""

from __future__ import annotations

import inspect
from typing import Any

import pytest

from services.robot_gateway import control
from services.robot_gateway import main as gateway_main


def test_the_api_process_runs_on_asyncios_event_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    """uvicorn's default ("auto") would pick uvloop, whose millisecond timers bunch timed work (see
    docs/decisions/0003-asyncio-loop-for-the-gateway.md); the entry point asks for asyncio's loop."""
    calls: list[dict[str, Any]] = []
    monkeypatch.setattr(gateway_main.uvicorn, "run", lambda app, **kwargs: calls.append(kwargs))
    gateway_main.main()
    assert len(calls) == 1 and calls[0]["loop"] == "asyncio"


def test_the_control_process_asks_for_real_time_scheduling_and_the_api_process_does_not() -> None:
    """The control ticks run in the control process: it is the one that asks (shared.realtime), with asyncio's
    loop (asyncio.run); the API process must never be the one that delays a tick."""
    control_src = inspect.getsource(control)
    assert "enter_realtime(\n        settings.realtime_priority," in control_src and "asyncio.run(serve(" in control_src
    assert not hasattr(gateway_main, "enter_realtime")
