"""Real-time scheduling where permitted, for the processes that run control cycles (thesis 3.5: one
control thread per manipulator every 3 ms).

The robot gateway's control tasks and the simulated controllers run on the event loop of their process's
main thread. The service's entry point asks for ``SCHED_FIFO`` at ``realtime_priority`` (default 40,
``ARAMIS_REALTIME_PRIORITY``; 0 asks nothing) for that thread before the loop starts, as ros2_control's
controller manager does. Where the system allows it (``CAP_SYS_NICE`` or an ``RLIMIT_RTPRIO`` at least the
priority), a due tick then waits for no ordinary process: the API process, a test suite, a browser, a
compiler. Measured on the 2-core development machine under load (docs/decisions/0019-real-time-scheduling-
where-permitted.md): every run without it faulted arms (drive watchdogs, the switch box's fail-safe), none
with it did. 40 is below the kernel's interrupt threads (50 on PREEMPT_RT), which must preempt a control
loop: they deliver its datagrams.

* ``SCHED_RESET_ON_FORK`` goes with it: every task the thread creates afterwards, worker threads
  included, starts with ordinary scheduling (Linux applies the flag to threads as to processes). So an
  embedded ``nats-server``, the executor's threads and uvloop's workers never inherit a real-time policy
  they were not written for. A thread that holds the GIL for long would then delay the loop; none does.
* BLAS is limited to one thread once real-time is granted: OpenBLAS's worker threads spin while they wait
  for work, and the control thread waiting on a worker that ordinary scheduling has put aside spins at
  real-time priority until the kernel's real-time throttling (``sched_rt_runtime_us``, 95 % of each
  second) stops every real-time task of the machine for the rest of the second.
* Not permitted, or not Linux: the process runs on with ordinary scheduling, and the log says so and how
  to allow it (a warning where the operator set the priority, an info line for the default); a control
  loop is not refused for it, it is only less punctual.

The other direction needs no privilege, :func:`yield_cpu`: the simulated cell, which stands in for
controllers with CPUs of their own, can lower its own priority (``ARAMIS_DEVICE_SIM_NICE``), so that the
gateway's loop waits less for a CPU. It is off by default, for what it costs: a process of the machine
outside the project still competes at the ordinary priority and then takes the CPUs from the simulated
devices first, whose silence faults the arms, as it must (docs/decisions/0006-simulated-cell-at-nice-0.md
has the measurements).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

log = logging.getLogger(__name__)

MAX_PRIORITY = 99  # Linux SCHED_FIFO range 1..99
MAX_NICE = 19  # the lowest priority of ordinary scheduling


@dataclass(frozen=True)
class SchedulingResult:
    """What :func:`enter_realtime` got: ``policy`` ``"fifo"`` or ``"other"``, the priority, and why."""

    policy: str
    priority: int
    reason: str


def current_policy() -> tuple[str, int]:
    """The calling thread's policy (``"fifo"``, ``"rr"``, ``"other"``, ...) and its real-time priority."""
    if not hasattr(os, "sched_getscheduler"):
        return "other", 0
    pol = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    names = {os.SCHED_FIFO: "fifo", os.SCHED_RR: "rr", os.SCHED_OTHER: "other"}
    return names.get(pol, str(pol)), int(os.sched_getparam(0).sched_priority)


def _single_threaded_blas() -> None:
    import numpy  # noqa: F401  (loads the BLAS library, so that there is one to limit)
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")  # for the life of the process: never restored


def enter_realtime(priority: int, *, what: str, requested: bool = True) -> SchedulingResult:
    """Ask for ``SCHED_FIFO`` at ``priority`` (1-99) for the calling thread; 0 asks nothing.

    ``what`` names the loop in the log line. Never raises for a refusal: the result says what was got. A
    refusal is a warning where the priority was ``requested`` (set by the operator), and an info line where
    it is the default, which a machine without the privilege refuses as a matter of course.
    """
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"realtime_priority must be within 0..{MAX_PRIORITY}, got {priority}")
    if priority == 0:
        return SchedulingResult("other", 0, "off (realtime_priority 0)")
    if not hasattr(os, "sched_setscheduler"):
        reason = "this platform has no SCHED_FIFO"
        log.log(logging.WARNING if requested else logging.INFO, "%s runs with ordinary scheduling: %s", what, reason)
        return SchedulingResult("other", 0, reason)
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except OSError as exc:
        reason = (
            f"SCHED_FIFO {priority} refused ({exc.strerror}); allow it with CAP_SYS_NICE or "
            f"'ulimit -r {priority}' (rtprio in /etc/security/limits.conf), or set ARAMIS_REALTIME_PRIORITY=0"
        )
        log.log(logging.WARNING if requested else logging.INFO, "%s runs with ordinary scheduling: %s", what, reason)
        return SchedulingResult("other", 0, reason)
    _single_threaded_blas()
    log.info("%s runs with SCHED_FIFO priority %d", what, priority)
    return SchedulingResult("fifo", priority, "granted")


def current_nice() -> int:
    """The calling thread's nice value (Linux keeps one per thread); 0 where the platform has none."""
    if not hasattr(os, "getpriority"):
        return 0
    return os.getpriority(os.PRIO_PROCESS, 0)


def yield_cpu(nice: int, *, what: str) -> int:
    """Lower every thread of this process to ``nice`` (0-19) unless one is already that low; the caller's nice.

    Linux keeps a nice value per thread, and a new thread inherits its creator's: the threads that exist
    (a BLAS library starts its own as NumPy loads) are lowered one by one from ``/proc/self/task``, and
    those started afterwards inherit it. Where there is no such list, the calling thread only.

    For a process that stands in for hardware with CPUs of its own (the simulated cell), so that on a
    machine it shares with the robot gateway it takes a CPU from a due control tick less often; the module
    docstring says what that costs. Lowering one's own priority needs no privilege. 0 asks nothing; a
    platform without ``setpriority`` keeps its priority, and the result says 0.
    """
    if not 0 <= nice <= MAX_NICE:
        raise ValueError(f"nice must be within 0..{MAX_NICE}, got {nice}")
    if not hasattr(os, "setpriority"):
        return 0
    try:
        tasks = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        tasks = [0]  # PRIO_PROCESS with who 0: on Linux the calling thread
    lowered = 0
    for tid in tasks:
        try:
            if os.getpriority(os.PRIO_PROCESS, tid) < nice:
                os.setpriority(os.PRIO_PROCESS, tid, nice)
                lowered += 1
        except OSError:  # a thread that ended meanwhile
            continue
    if lowered:
        log.info("%s runs at nice %d (%d threads lowered)", what, nice, lowered)
    return current_nice()


__all__ = [
    "MAX_NICE",
    "MAX_PRIORITY",
    "SchedulingResult",
    "current_nice",
    "current_policy",
    "enter_realtime",
    "yield_cpu",
]
