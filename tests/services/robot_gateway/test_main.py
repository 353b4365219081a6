"""The gateway's entry point: the server it starts and the event loop its control ticks run on."""

from __future__ import annotations

from typing import Any

import pytest

from services.robot_gateway import main as gateway_main


def test_the_service_runs_its_control_loop_on_asyncios_event_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    """uvicorn's default ("auto") would pick uvloop, whose millisecond timers bunch the 3 ms ticks (see
    services.robot_gateway.main); the entry point asks for asyncio's loop."""
    calls: list[dict[str, Any]] = []
    monkeypatch.setattr(gateway_main.uvicorn, "run", lambda app, **kwargs: calls.append(kwargs))
    monkeypatch.setattr(gateway_main, "enter_realtime", lambda priority, *, what: None)
    gateway_main.main()
    assert len(calls) == 1 and calls[0]["loop"] == "asyncio"
