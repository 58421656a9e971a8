"""How many of this machine's cores are free, and whether a run's torch threads fit in them.

torch's intra-op threads spin while they wait for each other: a process whose threads outnumber the cores left
free by other busy processes runs many times slower (docs/performance.md, "Threads"). :func:`busy_cores` measures
the cores other processes keep busy; :func:`thread_warning` is the one line a run says at start when its threads
do not fit.
"""

from __future__ import annotations

import os
import time
from pathlib import Path


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS reports one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _cpu_times() -> tuple[int, int] | None:
    """(busy, total) jiffies of the whole machine from ``/proc/stat``, or None where there is none."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return None
    values = [int(v) for v in fields]
    idle = values[3] + (values[4] if len(values) > 4 else 0)  # idle + iowait
    return sum(values) - idle, sum(values)


def _own_cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system


def busy_cores(window: float = 0.3) -> float:
    """Cores kept busy by other processes over the next ``window`` seconds (this process's own use left out); on
    systems without ``/proc/stat``, the 1-minute load average."""
    before, own_before = _cpu_times(), _own_cpu_seconds()
    if before is None:
        try:
            return float(os.getloadavg()[0])
        except (AttributeError, OSError):
            return 0.0
    time.sleep(window)
    after, own_after = _cpu_times(), _own_cpu_seconds()
    busy, total = after[0] - before[0], after[1] - before[1]
    if total <= 0:
        return 0.0
    cores = os.cpu_count() or 1
    ticks = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    own = (own_after - own_before) * ticks
    return max(0.0, (busy - own) / total * cores)


def thread_warning(threads: int, *, busy: float | None = None, cores: int | None = None) -> str | None:
    """The line to say when ``threads`` torch threads outnumber the free cores, or None when they fit.

    Examples:
        >>> thread_warning(2, busy=1.0, cores=2)[:60]
        'threads=2 but only 1 of 2 cores is free (other processes kee'
        >>> thread_warning(1, busy=1.0, cores=2) is None
        True
    """
    cores = usable_cores() if cores is None else cores
    busy = busy_cores() if busy is None else busy
    free = max(0, cores - round(busy))
    if threads <= max(free, 1):
        return None
    fix = f"threads={max(free, 1)}"
    return (f"threads={threads} but only {free} of {cores} cores is free (other processes keep {busy:.1f} busy): torch "
            f"threads that outnumber the free cores spin, and the run can be many times slower; rerun with {fix} "
            "or stop the other processes")


__all__ = ["busy_cores", "thread_warning", "usable_cores"]
