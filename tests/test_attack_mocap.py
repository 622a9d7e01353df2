"""Forged mocap senders against the running ground station (issue 16): ``groundstation serve`` (a subprocess, the
real serve path) flies the fake vehicle (SimVehicle, a thread) in real time, hovering at 1 m, while a forger on
loopback sends MCP1 datagrams to the station's mocap port from other sockets. The genuine stream goes on
throughout, so nothing the forger sends may force a landing (docs/reliability.md §Threat model, Mocap).

Each attack is checked on the station's own state (still flying, no failsafe) and the simulator's ground truth
(height within 0.15 m, never out of the fence, not flipped). The loop's tick time is read from the recording made
during the attacks (``loop_tick_us``: its p99 is printed, not asserted: shared machines). Bounded in wall time
(each wait has a ceiling; the flights take ~40 s each).

Before the fixes: the future-time datagram held back 126 genuine frames, ``mocap_lost`` fired and the vehicle
landed; one teleport frame latched a landing; and ``mocap.source`` did not exist.
"""

from __future__ import annotations

import csv
import math
import socket
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from test_faults import ALT_M, RealTimeFlight

from groundstation.mocap.wire import WireBody, WireFrame, encode

pytestmark = pytest.mark.slow
Q0 = (1.0, 0.0, 0.0, 0.0)


def _frame(t_s: float, bodies: tuple[WireBody, ...] = (), n: int = 7) -> bytes:
    return encode(WireFrame(n, max(0, int(round(t_s * 1e6))), bodies))


def _teleport(t_s: float) -> bytes:
    """The vehicle's body 2.5 m away (a forged "teleport" frame) at the stream's capture time."""
    return _frame(t_s, (WireBody(1, "vehicle", True, (2.5, 2.5, 1.0), Q0),))


def _future(t_s: float) -> bytes:
    """No bodies, capture time 0.9 s ahead (the datagram of the issue)."""
    return _frame(t_s + 0.9)


def _mixed(k: int, t_s: float) -> bytes:
    return (_future(t_s), _teleport(t_s + 0.001), _frame(t_s + 0.02), b"MCP1 junk" * 3)[k % 4]


class Attack:
    def __init__(self, f: RealTimeFlight) -> None:
        self.f = f
        self.port = int(f.gs_mocap_port)
        self.states: list[dict[str, Any]] = []

    def check(self, what: str) -> dict[str, Any]:
        s = self.f.state()
        self.states.append(s)
        st = self.f.v.latest_state
        assert st is not None
        self.f.watch.add(st)
        sup = s["supervisor"]
        assert sup["state"] == "flying" and sup["failsafe"] == "none", f"{what}: {sup}"
        assert abs(st.p_enu_m[2] - ALT_M) < 0.15, f"{what}: at {st.p_enu_m}"
        return s

    def send_for(self, duration_s: float, n: int, make: Callable[[int, float], bytes],
                 senders: list[socket.socket]) -> None:
        """``n`` datagrams spread evenly over ``duration_s`` (batches every 10 ms), round robin over ``senders``."""
        batches = max(1, int(duration_s / 0.01))
        per = n // batches
        t0 = time.monotonic()
        k = 0
        for b in range(batches):
            t_cap = self.f.v.t_sim_s
            for _ in range(per):
                senders[k % len(senders)].sendto(make(k, t_cap), ("127.0.0.1", self.port))
                k += 1
            pause = t0 + (b + 1) * 0.01 - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            if b % 20 == 0:
                self.f.watch.add(self.f.v.latest_state)


def _sockets(n: int) -> list[socket.socket]:
    out = []
    for _ in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        out.append(s)
    return out


def _tick_p99_us(data_dir: Path) -> tuple[float, float, int]:
    rows = []
    for path in sorted(data_dir.glob("attack*.csv")):
        with open(path) as fh:
            rows += [float(r["loop_tick_us"]) for r in csv.DictReader(fh) if r.get("loop_tick_us")]
    ticks = sorted(t for t in rows if math.isfinite(t) and t > 0)
    if not ticks:
        return math.nan, math.nan, 0
    return statistics.median(ticks), ticks[min(len(ticks) - 1, int(0.99 * len(ticks)))], len(ticks)


def _record(f: RealTimeFlight, on: bool) -> None:
    r = httpx.post(f"{f.base}/recorder/{'start' if on else 'stop'}", json={"name": "attack"} if on else {},
                   timeout=10.0)
    assert r.status_code == 200, r.text


def _wait_sim(f: RealTimeFlight, s: float) -> None:
    t_end = time.monotonic() + s
    while time.monotonic() < t_end:
        f.watch.add(f.v.latest_state)
        time.sleep(0.02)


def test_forged_mocap_senders_do_not_bring_the_vehicle_down(tmp_path: Path) -> None:
    """No pinning (the default): a future-time datagram (once, then every 0.9 s), teleport frames (single and in
    bursts), and 10 000 mixed forged datagrams in 1 s from one address, then from 200 addresses."""
    f = RealTimeFlight(tmp_path)
    forger = _sockets(1)
    many = _sockets(200)
    try:
        f.take_off()
        a = Attack(f)
        _record(f, True)
        _wait_sim(f, 0.5)
        a.check("before")
        # 1. the datagram, once and then every 0.9 s for 3.6 s
        for _ in range(5):
            forger[0].sendto(_future(f.v.t_sim_s), ("127.0.0.1", a.port))
            _wait_sim(f, 0.9)
            a.check("future-time frame")
        # 2. teleport frames: single ones, then bursts of 5 within 5 ms
        for i in range(10):
            for _ in range(1 if i < 5 else 5):
                forger[0].sendto(_teleport(f.v.t_sim_s + 0.001), ("127.0.0.1", a.port))
                time.sleep(0.001)
            _wait_sim(f, 0.2)
        a.check("teleport frames")
        # 3. 10 000 mixed forged datagrams in 1 s from one address, 4. from 200
        a.send_for(1.0, 10_000, _mixed, forger)
        a.check("flood from one address")
        _wait_sim(f, 0.5)
        a.send_for(1.0, 10_000, _mixed, many)
        a.check("flood from 200 addresses")
        _wait_sim(f, 1.0)
        s = a.check("after")
        _record(f, False)
        _wait_sim(f, 0.5)
    finally:
        for sk in forger + many:
            sk.close()
        f.close()
    w = f.watch
    assert w.outside_fence_m() <= 0.0 and w.max_tilt_rad() < math.pi / 2 and not w.crashed()
    m = s["mocap"]
    assert m["future"] > 2000 and m["foreign"] > 2000  # dropped: by the lead bound, as another sender's
    rec = s["recorder"]  # nothing lost from the recording while the floods went on
    assert rec["rows"] > 0 and rec["dropped_rows"] == 0 and rec["tlog_dropped"] == 0 and not rec["error"], rec
    med, p99, n = _tick_p99_us(tmp_path)
    jit = max(x["loop"]["period_jitter_ms_p99"] for x in a.states)
    print(f"\nattacks held: mocap future {m['future']}, foreign {m['foreign']}, out_of_order {m['out_of_order']}, "
          f"bad {m['bad_packets']}; "
          f"loop tick median {med:.0f} us, p99 {p99:.0f} us over {n} ticks; period jitter p99 max {jit:.2f} ms")


def test_with_the_source_pinned_forged_senders_are_ignored(tmp_path: Path) -> None:
    """``mocap.source first``: the fake vehicle's socket is pinned; a forger on another port sending frames that
    would pass every other check (the vehicle's pose, the stream's time) and 10 000 datagrams in 1 s is counted
    as foreign and changes nothing."""
    f = RealTimeFlight(tmp_path, extra_set=('mocap.source="first"',))
    forger = _sockets(1)
    try:
        f.take_off()
        a = Attack(f)
        _record(f, True)
        genuine_like = lambda k, t: _frame(t + 0.002, (WireBody(1, "vehicle", True, (0.3, 0.0, 1.0), Q0),))  # noqa: E731
        a.send_for(1.0, 10_000, lambda k, t: genuine_like(k, t) if k % 2 else _future(t), forger)
        s = a.check("pinned, flood from another port")
        _wait_sim(f, 0.5)
        s = a.check("after")
        _record(f, False)
    finally:
        forger[0].close()
        f.close()
    assert s["mocap"]["foreign"] >= 9_000 and s["mocap"]["future"] == 0
    med, p99, n = _tick_p99_us(tmp_path)
    print(f"\npinned: foreign {s['mocap']['foreign']}; loop tick median {med:.0f} us, p99 {p99:.0f} us over {n}")
