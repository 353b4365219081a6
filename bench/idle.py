"""What the whole system costs at rest: each service's CPU while ``aramis up`` runs and nobody uses it.

A person starts the system and leaves it: four arms disabled, nothing recorded, no page open. Whatever the
services use then is taken from what a browser, a benchmark or a test beside them gets on the machine (a 2-core
machine here). The system runs as the tests run it (:func:`tests.system.running_system`: the embedded default,
free ports); after ``--settle`` seconds each service's process CPU (user + system of all its threads,
``/proc/<pid>/stat``) is read at the two edges of a ``--seconds`` window, in per cent of one core. The numbers
move with the machine's load (the load average is printed beside them): compare runs made one after the other.

Prints one line per process, then ``idle: total X % of one core``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from tests.system import running_system

SERVICES = {"device_sim", "robot_gateway", "frontend", "skill_learning", "planner", "fluid_worker"}
_HZ = os.sysconf("SC_CLK_TCK")


def _cpu_seconds(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _HZ


def _descendants(root: int) -> dict[int, str]:
    """The processes under ``root``, each named by its module (``-m``) or its program."""
    out = subprocess.run(["ps", "-eo", "pid=,ppid=,args="], capture_output=True, text=True, check=True).stdout
    rows = []
    for line in out.splitlines():
        pid, ppid, args = line.split(None, 2)
        rows.append((int(pid), int(ppid), args))
    kids, grew = {root}, True
    while grew:
        grew = False
        for pid, ppid, _ in rows:
            if ppid in kids and pid not in kids:
                kids.add(pid)
                grew = True
    names = {}
    for pid, _, args in rows:
        if pid in kids and pid != root:
            names[pid] = args.split(" -m ", 1)[1].split()[0] if " -m " in args else Path(args.split()[0]).name
    return names


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="aramis bench idle", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="the measured window")
    parser.add_argument("--settle", type=float, default=15.0, help="seconds after start-up before the window")
    args = parser.parse_args(list(argv or []))
    with tempfile.TemporaryDirectory(prefix="aramis-idle-") as tmp:
        with running_system(Path(tmp), services=SERVICES, deadline=180.0) as system:
            time.sleep(args.settle)
            procs = _descendants(system.proc.pid)
            before = {pid: _cpu_seconds(pid) for pid in procs}
            t0 = time.monotonic()
            time.sleep(args.seconds)
            after = {pid: _cpu_seconds(pid) for pid in procs}
            window = time.monotonic() - t0
            load = os.getloadavg()[0]
    used = {
        pid: 100.0 * (b - a) / window
        for pid in procs
        if (a := before[pid]) is not None and (b := after[pid]) is not None
    }
    for pid in sorted(used, key=lambda p: -used[p]):
        if used[pid] >= 0.05:
            print(f"{used[pid]:6.1f} % {procs[pid]}")
    print(f"idle: total {sum(used.values()):.1f} % of one core over {window:.0f} s (load average {load:.1f})")
    return 0
