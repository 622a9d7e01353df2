"""Linux PM QoS CPU-latency requests (``/dev/cpu_dma_latency``), shared by the runtime and the fake vehicle.

While the file descriptor a request returns stays open, no CPU enters an idle state whose wake-up takes longer
than the requested number of microseconds; closing it ends the request (the kernel drops it with the file, so a
process that dies ends its request too). The request is machine-wide, it needs root (or write access to the
device), and it costs power. The control loop's own process asks for 0 µs by default (``loop.cpu_latency_us``
"auto", through ``groundstation.sched``, which reports a refusal and how to allow it); elsewhere it is opt-in
(``SimVehicleConfig.cpu_latency_us``, ``groundstation sim --cpu-latency-us``).

Why it matters here (docs/runtime.md §The tick, docs/simulator.md §Speed): on the 2-vCPU VM this project is
measured on, a CPU that halts between a wait's start and its wake-up comes back late and cache-cold. Measured:
the runtime's periodic-loop jitter p99 1.3 ms -> 0.003 ms; the lockstep simulator's time blocked per frame on its
GCS's ack ~100 -> ~25 us and its real-time factor ~60x -> ~95x.
"""

from __future__ import annotations

import logging
import os
import sys
from types import TracebackType

log = logging.getLogger(__name__)

CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"
MAX_CPU_LATENCY_US = 100_000  # a larger request asks nothing useful (deep idle states wake in well under 100 ms)


def request_cpu_latency(us: int | None, what: str = "loop.cpu_latency_us") -> int | None:
    """Open a PM QoS request for at most ``us`` µs of CPU wake-up latency; return its file descriptor.

    None (the default everywhere) asks nothing and returns None. A refusal (not root, no such device, a value the
    kernel rejects) logs one warning naming ``what`` (the setting that asked) and returns None: the caller runs
    on, with the CPUs idling as the system decides. A negative or too large ``us`` is a programming error.
    """
    if us is None:
        return None
    if not 0 <= int(us) <= MAX_CPU_LATENCY_US:
        raise ValueError(f"{what}: {us} us is outside 0..{MAX_CPU_LATENCY_US}")
    device = CPU_LATENCY_DEVICE
    try:
        fd = os.open(device, os.O_WRONLY)
    except OSError as exc:
        log.warning("%s=%d refused (%s: %s); CPUs idle as the system decides", what, us, device,
                    exc.strerror or exc)
        return None
    try:
        os.write(fd, int(us).to_bytes(4, sys.byteorder, signed=True))
    except OSError as exc:
        os.close(fd)
        log.warning("%s=%d refused (%s)", what, us, exc.strerror or exc)
        return None
    return fd


def release_cpu_latency(fd: int | None) -> None:
    """End a request from ``request_cpu_latency`` (None: nothing to end). Never raises."""
    if fd is None:
        return
    try:
        os.close(fd)
    except OSError:
        pass  # already closed: the request is gone either way


class CpuLatencyHold:
    """``with CpuLatencyHold(us, what):`` holds a request for the block (None: holds nothing).

    ``held`` says whether the kernel took it (False when ``us`` is None or the request was refused).
    """

    def __init__(self, us: int | None, what: str) -> None:
        self._us = us
        self._what = what
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> CpuLatencyHold:
        self._fd = request_cpu_latency(self._us, self._what)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        release_cpu_latency(self._fd)
        self._fd = None
