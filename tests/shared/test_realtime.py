"""Real-time scheduling on request (shared.realtime): granted, refused, and what it does to threads, child
processes and BLAS. The granted case runs in a child interpreter, so this test process keeps its policy."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys

import pytest

from shared import realtime

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no POSIX scheduling here")

CHILD = r"""
import json, os, subprocess, sys, threading
from shared.realtime import current_policy, enter_realtime
before = current_policy()
result = enter_realtime(7, what="test loop")
seen = {}
t = threading.Thread(target=lambda: seen.update(thread=current_policy()))
t.start(); t.join()
child = subprocess.run(
    [sys.executable, "-c", "from shared.realtime import current_policy; print(current_policy()[0])"],
    capture_output=True, text=True, check=True,
).stdout.strip()
from threadpoolctl import threadpool_info
import numpy  # noqa: F401  (loads BLAS, if it was not yet)
blas = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
print(json.dumps({"before": before, "result": [result.policy, result.priority, result.reason],
                  "main": current_policy(), "thread": seen["thread"], "child": child, "blas": blas}))
"""


def test_granted_or_refused_it_says_which_and_threads_and_children_start_ordinary() -> None:
    out = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, check=True, timeout=60)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["before"] == ["other", 0]
    policy, priority, reason = got["result"]
    if policy == "fifo":
        assert (priority, reason) == (7, "granted")
        assert got["main"] == ["fifo", 7]
        assert got["blas"] and all(n == 1 for n in got["blas"])  # BLAS held to one thread
    else:  # a machine that does not allow it: the loop runs on, and the reason says how to allow it
        assert priority == 0 and "ARAMIS_REALTIME_PRIORITY=0" in reason and "CAP_SYS_NICE" in reason
        assert got["main"] == ["other", 0]
    # either way nothing started afterwards inherits a real-time policy
    assert got["thread"] == ["other", 0]
    assert got["child"] == "other"


def test_zero_asks_nothing() -> None:
    before = realtime.current_policy()
    assert realtime.enter_realtime(0, what="test loop") == realtime.SchedulingResult(
        "other", 0, "off (realtime_priority 0)"
    )
    assert realtime.current_policy() == before


@pytest.mark.parametrize("priority", [-1, 100])
def test_a_priority_out_of_range_is_refused(priority: int) -> None:
    with pytest.raises(ValueError, match="realtime_priority"):
        realtime.enter_realtime(priority, what="test loop")


def test_a_refusal_is_a_warning_not_an_error(monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    calls: list[tuple[int, int]] = []
    blas: list[bool] = []

    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        calls.append((pid, policy))
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    monkeypatch.setattr(realtime, "_single_threaded_blas", lambda: blas.append(True))
    with caplog.at_level(logging.WARNING, logger="shared.realtime"):
        result = realtime.enter_realtime(20, what="the test loop")
    assert calls == [(0, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0))]
    assert result.policy == "other" and result.priority == 0
    assert "Operation not permitted" in result.reason and "ulimit -r 20" in result.reason
    assert "the test loop runs with ordinary scheduling" in caplog.text
    assert blas == []  # nothing else changes when it is refused


NICE_CHILD = r"""
import json, threading
from shared.realtime import current_nice, yield_cpu
seen, go = {}, threading.Event()
def early():
    go.wait()
    seen["early"] = current_nice()
t = threading.Thread(target=early)
t.start()  # a thread that exists before the call, as BLAS's do
before = current_nice()
got = yield_cpu(min(before + 3, 19), what="test process")
again = yield_cpu(0, what="test process"), yield_cpu(max(before + 2, 0), what="test process")
late = threading.Thread(target=lambda: seen.update(late=current_nice()))
late.start(); late.join()
go.set(); t.join()
print(json.dumps({"before": before, "got": got, "again": again, "main": current_nice(), **seen}))
"""


def test_yield_cpu_lowers_every_thread_of_the_process_and_those_it_starts() -> None:
    """In a child interpreter: a nice value, once raised, stays (this test process keeps its own)."""
    main_before = realtime.current_nice()
    out = subprocess.run([sys.executable, "-c", NICE_CHILD], capture_output=True, text=True, check=True, timeout=60)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    target = min(got["before"] + 3, realtime.MAX_NICE)
    assert got["got"] == target and got["main"] == target
    assert got["early"] == target and got["late"] == target
    assert got["again"] == [target, target]  # a higher priority is never asked for
    assert realtime.current_nice() == main_before


@pytest.mark.parametrize("nice", [-1, 20])
def test_a_nice_out_of_range_is_refused(nice: int) -> None:
    with pytest.raises(ValueError, match="nice"):
        realtime.yield_cpu(nice, what="test loop")


@pytest.mark.parametrize(("requested", "level"), [(True, logging.WARNING), (False, logging.INFO)])
def test_a_refused_default_is_an_info_line_a_refused_request_a_warning(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture, requested: bool, level: int
) -> None:
    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    with caplog.at_level(logging.INFO, logger="shared.realtime"):
        result = realtime.enter_realtime(40, what="the test loop", requested=requested)
    assert result.policy == "other"
    assert [r.levelno for r in caplog.records if "ordinary scheduling" in r.message] == [level]


def test_the_default_asks_for_real_time_and_an_operator_can_switch_it_off(monkeypatch: pytest.MonkeyPatch) -> None:
    from shared.config import ServiceSettings

    monkeypatch.delenv("ARAMIS_REALTIME_PRIORITY", raising=False)
    default = ServiceSettings()
    assert default.realtime_priority > 0 and "realtime_priority" not in default.model_fields_set
    monkeypatch.setenv("ARAMIS_REALTIME_PRIORITY", "0")
    off = ServiceSettings()
    assert off.realtime_priority == 0 and "realtime_priority" in off.model_fields_set
