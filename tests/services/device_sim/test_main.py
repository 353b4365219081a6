"""The simulated cell's entry point sets its priority (DeviceSimSettings.device_sim_nice) before it serves."""

from __future__ import annotations

from typing import Any

import pytest

from services.device_sim import main as sim_main


def _run_main(monkeypatch: pytest.MonkeyPatch) -> tuple[list[int], list[dict[str, Any]]]:
    nice: list[int] = []
    served: list[dict[str, Any]] = []

    def yield_cpu(value: int, *, what: str) -> int:
        nice.append(value)
        return value

    # the order matters: the priority is set before the server (and every thread of it) starts
    monkeypatch.setattr(sim_main, "yield_cpu", yield_cpu)
    monkeypatch.setattr(sim_main.uvicorn, "run", lambda app, **kwargs: served.append({"nice": list(nice), **kwargs}))
    monkeypatch.setattr(sim_main, "enter_realtime", lambda priority, *, what, requested=True: None)
    sim_main.main()
    return nice, served


def test_the_simulated_cell_sets_its_priority_before_it_serves(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ARAMIS_DEVICE_SIM_NICE", raising=False)
    nice, served = _run_main(monkeypatch)
    assert nice == [0]  # the default priority unless asked
    assert len(served) == 1 and served[0]["nice"] == [0]


def test_the_nice_value_comes_from_the_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ARAMIS_DEVICE_SIM_NICE", "10")
    nice, served = _run_main(monkeypatch)
    assert nice == [10] and served[0]["nice"] == [10]
    monkeypatch.setenv("ARAMIS_DEVICE_SIM_NICE", "20")
    with pytest.raises(ValueError, match="device_sim_nice"):
        sim_main.main()
