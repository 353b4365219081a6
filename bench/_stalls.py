"""Where a control loop's gaps went: its own work, a wait for a CPU, or neither (the machine).

A controller cycle gets no fresh setpoint only when the loop that sends them writes nothing for longer than
the cycle. To say why such a gap happened, each write is stamped with the wall clock and the loop thread's
scheduler times from ``/proc/thread-self/schedstat`` (Linux; the kernel's per-task ``sched_info``): the time
it was runnable but waiting in the guest's run queue, and, from ``time.thread_time()``, the time it ran on a
CPU (the kernel's run time in ``schedstat`` is brought up to date only at a switch or a scheduler tick, up
to 4 ms late for a thread reading its own; ``CLOCK_THREAD_CPUTIME_ID`` is exact). Over a gap:

* ``ran``: the loop's thread executing (Python code, the kernel on its behalf), which on this kernel
  (``CONFIG_PARAVIRT_TIME_ACCOUNTING``) excludes the time the hypervisor took the CPU away from it, and
  (no ``CONFIG_IRQ_TIME_ACCOUNTING``) includes the softirq work, the loopback network's among it, that the
  kernel did while the thread was the one running;
* ``waited``: runnable while other tasks of this machine had the CPUs, what real-time scheduling removes;
* ``neither``: the rest, asleep although a tick was due, or descheduled by the hypervisor (steal). Up to
  one control period of each gap is the loop's ordinary wait for its next deadline.

A sample (``os.pread`` on a kept descriptor and ``CLOCK_THREAD_CPUTIME_ID``, both system calls) costs
3.5 us alone and a median of 10 us inside ``aramis bench gateway``, about 1.3 % of a core at four arms'
writes; the bench carries that cost in its numbers. Where the file cannot be read
(not Linux), the samples carry NaN and ``ThreadClock.available`` is False (the bench then prints no
``stalls`` line).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import ClassVar


class ThreadClock:
    """Samples of the calling thread's wall clock, run time and run-queue wait (s); open it in that thread."""

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
        except OSError:
            self._fd = None

    @property
    def available(self) -> bool:
        return self._fd is not None

    def sample(self) -> tuple[float, float, float]:
        """``(perf_counter, ran, waited)``; the last two are NaN where the kernel gives no schedstat."""
        t = time.perf_counter()
        if self._fd is None:
            return t, float("nan"), float("nan")
        waited = int(os.pread(self._fd, 128, 0).split()[1]) * 1e-9
        return t, time.thread_time(), waited

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


@dataclass(frozen=True)
class Gaps:
    """Gaps longer than a threshold between consecutive samples: count, total and its three parts (s)."""

    count: int
    total: float
    ran: float
    waited: float
    longest: float

    NONE: ClassVar[Gaps]

    def __add__(self, other: Gaps) -> Gaps:
        return Gaps(
            self.count + other.count,
            self.total + other.total,
            self.ran + other.ran,
            self.waited + other.waited,
            max(self.longest, other.longest),
        )

    @property
    def neither(self) -> float:
        return self.total - self.ran - self.waited

    def describe(self, threshold: float) -> str:
        if self.count == 0:
            return f"no gap longer than {threshold * 1e3:.2f} ms"
        return (
            f"{self.count} gaps longer than {threshold * 1e3:.2f} ms, {self.total * 1e3:.0f} ms in all "
            f"(longest {self.longest * 1e3:.1f} ms): the loop ran {self.ran * 1e3:.0f} ms, "
            f"waited for a CPU {self.waited * 1e3:.0f} ms, neither {self.neither * 1e3:.0f} ms"
        )


Gaps.NONE = Gaps(0, 0.0, 0.0, 0.0, 0.0)


def gaps(samples: Iterable[tuple[float, float, float]], threshold: float) -> Gaps:
    """The gaps longer than ``threshold`` between consecutive samples of one thread (sorted by time)."""
    count, total, ran, waited, longest = 0, 0.0, 0.0, 0.0, 0.0
    prev: tuple[float, float, float] | None = None
    for s in sorted(samples):
        if prev is not None and s[0] - prev[0] > threshold:
            g = s[0] - prev[0]
            count += 1
            total += g
            ran += s[1] - prev[1]
            waited += s[2] - prev[2]
            longest = max(longest, g)
        prev = s
    return Gaps(count, total, ran, waited, longest)


@dataclass(frozen=True)
class CpuTimes:
    """CPU time of every process of the machine and of one process with its children, s (Linux ``/proc``).

    The difference of two tells who else had the CPUs over a window: a process of the machine that the
    bench did not start (``others``) takes a CPU from the loop as the bench's own processes do. The sums
    come from each task's own accounting, not from ``/proc/stat``, whose tick samples came out short by
    about a tenth of a core under this bench; a process that ends in the window counts through its
    parent's children's times once the parent has reaped it.
    """

    every: float  # user and system time of every process, with that of the children it has reaped
    ours: float  # user and system time of the process, its direct children (a simulated cell, nats-server) and
    # the children it has reaped
    steal: float  # the time the hypervisor gave a CPU of this machine to someone else while it wanted it

    def __sub__(self, other: CpuTimes) -> CpuTimes:
        return CpuTimes(self.every - other.every, self.ours - other.ours, self.steal - other.steal)

    @property
    def others(self) -> float:
        return self.every - self.ours


def cpu_times() -> CpuTimes | None:
    """Now, for this process and its direct children; None where ``/proc`` has no answer."""
    root = os.getpid()
    tick = os.sysconf("SC_CLK_TCK")
    try:
        with open("/proc/stat") as f:
            steal = int(f.readline().split()[8])
        every = ours = 0
        for entry in os.scandir("/proc"):
            if not entry.name.isdigit():
                continue
            try:
                with open(f"/proc/{entry.name}/stat") as f:
                    text = f.read()
            except OSError:  # gone meanwhile
                continue
            fields = text[text.rindex(")") + 2 :].split()  # the name in parentheses may hold spaces
            own = int(fields[11]) + int(fields[12])  # utime, stime
            reaped = int(fields[13]) + int(fields[14])  # cutime, cstime
            every += own + reaped
            if int(entry.name) == root:
                ours += own + reaped
            elif int(fields[1]) == root:
                ours += own
    except (OSError, ValueError, IndexError):
        return None
    return CpuTimes(every / tick, ours / tick, steal / tick)


__all__ = ["CpuTimes", "Gaps", "ThreadClock", "cpu_times", "gaps"]
