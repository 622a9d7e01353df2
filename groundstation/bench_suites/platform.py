"""What the machine does to a short periodic task (``groundstation bench --only platform``).

The ground station's tick runs once per mocap frame or loop period: 5-28 ms apart, each time a few tens of
microseconds of work. How fast that work runs depends on whether its code and data are still cached from the last
tick, which depends on the machine, not on the program. This suite measures that on the machine it runs on, with
no ground-station code, so that the runtime's figures (``tick_us_median``, the jitter) can be read against it.

Each figure is the median CPU time (``time.thread_time``, the calling thread, kernel time included) of one
operation, done after a gap:

* ``platform_udp_sendto_us_<gap>``: one 40-byte loopback UDP ``sendto`` (an RC override's size) to a socket bound
  here, drained between sends (nobody sleeps on it: no wake-up is included). Gaps:
  ``back_to_back`` (none), ``after_1ms_spin``, ``after_2ms_spin``, ``after_5ms_spin`` (busy on the clock in user
  space: the CPU never idles), ``after_5ms_sleep`` (``time.sleep``), and ``after_5ms_kept_warm`` (5 ms with
  another ``sendto`` to another socket every 100 us: the same kernel path kept in use);
* ``platform_python_us_<gap>``: a fixed piece of Python (a JSON encoding of a small dict and a loop over a list of
  floats, ~10 us warm on the measurement VM), ``back_to_back`` and ``after_5ms_spin``;
* ``platform_udp_sendto_cold_ratio``: ``after_5ms_spin`` / ``back_to_back``.

On a machine whose cores are the program's own, the gap costs little: what a tick left in the caches is still
there. On the 2-vCPU VM this project is measured on, a gap of 2 ms or more makes a sendto cost ~10x more, even
when the CPU spins through the gap (so the CPU was not idle: something else evicted the lines, the host's other
tenants), while the same call repeated every 100 us stays fast.
"""

from __future__ import annotations

import json
import socket
import statistics
import time
from collections.abc import Callable

PAYLOAD = b"\xfd" + bytes(39)  # an RC_CHANNELS_OVERRIDE frame's size
KEEP_WARM_EVERY_S = 100e-6


def _drain(sock: socket.socket) -> None:
    while True:
        try:
            sock.recv(2048, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return


def _spin(seconds: float, every: Callable[[], object] | None = None) -> None:
    end = time.perf_counter() + seconds
    nxt = 0.0
    while True:
        now = time.perf_counter()
        if now >= end:
            return
        if every is not None and now >= nxt:
            nxt = now + KEEP_WARM_EVERY_S
            every()


def _python_unit(data: list[float]) -> float:
    s = json.dumps({"t": data[0], "p": data[1:4], "q": data[4:8], "ok": True})
    acc = 0.0
    for v in data:
        acc += v * 0.5
    return acc + len(s)


def _median_cpu_us(op: Callable[[], object], gap: Callable[[], object], n: int, after: Callable[[], object]) -> float:
    out = []
    for _ in range(n):
        gap()
        c0 = time.thread_time()
        op()
        out.append((time.thread_time() - c0) * 1e6)
        after()
    return round(statistics.median(out), 2)


def run_bench(quick: bool) -> dict[str, float]:
    n = 60 if quick else 300
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for s in (rx, other):
            s.bind(("127.0.0.1", 0))
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        addr, other_addr = rx.getsockname(), other.getsockname()

        def send() -> None:
            tx.sendto(PAYLOAD, addr)

        def send_other() -> None:
            tx.sendto(PAYLOAD, other_addr)
            _drain(other)

        def after() -> None:
            _drain(rx)

        gaps: dict[str, Callable[[], object]] = {
            "back_to_back": lambda: None,
            "after_1ms_spin": lambda: _spin(0.001),
            "after_2ms_spin": lambda: _spin(0.002),
            "after_5ms_spin": lambda: _spin(0.005),
            "after_5ms_sleep": lambda: time.sleep(0.005),
            "after_5ms_kept_warm": lambda: _spin(0.005, send_other),
        }
        out: dict[str, float] = {}
        for name, gap in gaps.items():
            out[f"platform_udp_sendto_us_{name}"] = _median_cpu_us(send, gap, n, after)
        data = [0.1 * i for i in range(64)]
        for name in ("back_to_back", "after_5ms_spin"):
            out[f"platform_python_us_{name}"] = _median_cpu_us(lambda: _python_unit(data), gaps[name], n,
                                                              lambda: None)
        out["platform_udp_sendto_cold_ratio"] = round(
            out["platform_udp_sendto_us_after_5ms_spin"] / max(out["platform_udp_sendto_us_back_to_back"], 1e-3), 2)
        return out
    finally:
        for s in (rx, other, tx):
            s.close()


if __name__ == "__main__":
    print(json.dumps(run_bench(quick=False), indent=1))
