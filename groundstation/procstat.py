"""What the hypervisor took from this machine's CPUs (Linux ``/proc/stat``), for benchmarks and the load test.

On a virtual machine the host can deschedule a vCPU while it has work ("steal" time). A tick that is due then is
late by however long the host keeps it away, and nothing inside the guest can prevent that. Measured here on the
2-vCPU VM: 0 % steal with one CPU busy in a quiet hour, ~12 % with both busy in a busy one; the runtime bench's
100 Hz loop had tick-period jitter p99 0.004 ms in the first and 9-13 ms (ticks 10 ms late, every other one) in
the second. Every benchmark figure is therefore printed with the steal share of the span it covers.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

PROC_STAT = "/proc/stat"


def steal_s() -> float | None:
    """CPU seconds stolen from all of this machine's CPUs since boot (None where unknown: not Linux, no field)."""
    try:
        with open(PROC_STAT, encoding="ascii") as f:
            first = f.readline().split()
    except OSError:
        return None
    if len(first) < 9 or first[0] != "cpu":
        return None
    try:
        ticks = int(first[8])  # user nice system idle iowait irq softirq steal ...
    except ValueError:
        return None
    return ticks / float(os.sysconf("SC_CLK_TCK"))


class StealMeter:
    """``share()``: stolen CPU seconds per wall second per CPU since construction (0.1 = 10 % of every CPU's
    time went to other tenants); None where steal time is unknown."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._mono = clock
        self._t0 = clock()
        self._s0 = steal_s()

    def share(self) -> float | None:
        s1 = steal_s()
        if self._s0 is None or s1 is None:
            return None
        wall = max(self._mono() - self._t0, 1e-9)
        return (s1 - self._s0) / wall / max(os.cpu_count() or 1, 1)

    def pct(self, ndigits: int = 2) -> float:
        """``share()`` in percent, rounded; NaN where steal time is unknown (the benchmarks' figure)."""
        share = self.share()
        return round(100.0 * share, ndigits) if share is not None else math.nan
