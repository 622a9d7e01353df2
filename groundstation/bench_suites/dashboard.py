"""Dashboard benchmark: update rate with 3 browsers, and what the dashboard costs a 100 Hz loop.

A thread plays the control loop: it publishes a new ``Snapshot`` every 10 ms on a deadline schedule and
records its period. The dashboard (``web.dashboard.start`` on a free loopback port) serves three
websocket clients speaking viser's protocol (they read and drop every message, like a browser that
never renders); a fourth client connects and never reads (a stalled browser). Reported:

* ``dashboard_update_hz_3clients``: the update thread's rate (target 30 Hz);
* ``dashboard_plot_hz_3clients``: the plot redraw rate (target 10 Hz);
* ``dashboard_loop_period_p99_ms`` / ``..._no_dashboard``: the 100 Hz publisher's period p99 with the
  dashboard and its clients, and alone (the difference is what the dashboard costs the loop, via the GIL);
* ``dashboard_update_ms_p99``: compute time of one update in the dashboard's thread (with the 4 clients);
* ``dashboard_rx_kB_s_per_client``: bytes a client receives per second.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace

import numpy as np

from controllers.types import ControlOutput, FlightState, Setpoint
from groundstation.commands_api import Command, CommandOutcome
from groundstation.settings import load_settings
from groundstation.snapshot import Snapshot, VehicleView


class _Publisher:
    """A stand-in control loop: a new snapshot every ``period_s`` (deadline schedule), periods recorded."""

    def __init__(self, period_s: float = 0.01) -> None:
        self.period_s = period_s
        self._snap = Snapshot()
        self._stop = threading.Event()
        self.periods: list[float] = []
        self._t = threading.Thread(target=self._run, daemon=True)

    def latest(self) -> Snapshot:
        return self._snap

    def start(self) -> None:
        self._t.start()

    def stop(self) -> None:
        self._stop.set()
        self._t.join(5.0)

    def _run(self) -> None:
        k = 0
        nxt = time.perf_counter()
        last = nxt
        while not self._stop.is_set():
            k += 1
            t = k * self.period_s
            p = (0.5 * math.cos(0.3 * t), 0.5 * math.sin(0.3 * t), 1.0)
            yaw = 0.3 * t
            q = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
            c, s = math.cos(yaw), math.sin(yaw)
            R = ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))
            ctl = ControlOutput(9.8, 17.0, (0.0, 0.0, 1.0), (0.0, 0.0, 9.8), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                (0.01, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, (0.0, 0.0, 0.1), (0.0, 0.0, 0.0))
            self._snap = replace(Snapshot(), seq=k, t_s=t,
                                 vehicle=VehicleView(t, 0.0, p, (0.0, 0.0, 0.0), q, (0.0, 0.0, 0.3), (0.0, 0.0, yaw)),
                                 com=FlightState(p, (0.0, 0.0, 0.0), R), reference=Setpoint(p_m=p), control=ctl)
            nxt += self.period_s
            time.sleep(max(0.0, nxt - time.perf_counter()))
            now = time.perf_counter()
            self.periods.append(now - last)
            last = now


class _Client:
    """A websocket client speaking viser's subprotocol; reads and drops (or, ``stall``, never reads)."""

    def __init__(self, url: str, stall: bool = False) -> None:
        import msgspec
        import viser
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        self.bytes = 0
        self._stop = threading.Event()
        self._ws = connect(url.replace("http://", "ws://"), subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
                           open_timeout=10.0, max_size=None)
        # viser counts a client once it reports its camera (as a browser does on load)
        self._ws.send(msgspec.msgpack.encode({
            "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0], "position": [3.0, -3.0, 2.0], "fov": 1.0,
            "near": 0.01, "far": 100.0, "image_height": 900, "image_width": 1400, "look_at": [0.0, 0.0, 1.0],
            "up_direction": [0.0, 0.0, 1.0]}))
        self._t = threading.Thread(target=self._run, args=(stall,), daemon=True)
        self._t.start()

    def _run(self, stall: bool) -> None:
        while not self._stop.is_set():
            if stall:
                self._stop.wait(0.1)
                continue
            try:
                msg = self._ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:
                return
            self.bytes += len(msg)

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        try:
            self._ws.close()
        except Exception:
            pass


def _p99_ms(periods: list[float]) -> float:
    return float(np.percentile(np.asarray(periods[5:]) * 1e3, 99)) if len(periods) > 10 else math.nan


def run_bench(quick: bool) -> dict[str, float]:
    from web import dashboard

    dur = 3.0 if quick else 10.0
    settings = load_settings(None, {"api": {"dashboard_port": 0}, "data_dir": tempfile.mkdtemp(),
                                    "vehicle": {"arm": {}}})
    out: dict[str, float] = {}

    alone = _Publisher()
    alone.start()
    time.sleep(dur)
    alone.stop()
    out["dashboard_loop_period_p99_ms_no_dashboard"] = _p99_ms(alone.periods)

    pub = _Publisher()
    pub.start()
    dash = dashboard.start(pub, _NoCommands(), settings)
    proc: subprocess.Popen[str] | None = None
    try:
        # the browsers are other processes (as they would be): 3 reading clients + 1 stalled one
        proc = subprocess.Popen([sys.executable, "-m", "groundstation.bench_suites.dashboard", "--clients", dash.url,
                                 f"{dur:g}"], stdout=subprocess.PIPE, text=True)
        end = time.monotonic() + 15.0
        while dash.stats().clients < 4 and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(1.0)  # initial scene/GUI state
        pub.periods.clear()
        time.sleep(dur)
        st = dash.stats()
        stdout, _ = proc.communicate(timeout=30.0)
        rx = json.loads(stdout.strip().splitlines()[-1])["rx_kB_s"]
        out["dashboard_update_hz_3clients"] = st.update_rate_hz
        out["dashboard_plot_hz_3clients"] = st.plot_rate_hz
        out["dashboard_clients"] = float(st.clients)
        out["dashboard_errors"] = float(st.errors)
        out["dashboard_loop_period_p99_ms"] = _p99_ms(pub.periods)
        out["dashboard_rx_kB_s_per_client"] = float(np.median(rx))
        out["dashboard_update_ms_p99"] = st.update_ms_p99
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
        dash.stop()
        pub.stop()
    return out


class _NoCommands:
    def call_blocking(self, command: Command, timeout_s: float = 5.0) -> CommandOutcome:
        raise RuntimeError("the benchmark sends no commands")


def _clients_main(url: str, dur_s: float) -> None:
    """Subprocess side: 3 reading clients and a stalled one; prints the readers' kB/s (after 1 s of warm-up)."""
    clients = [_Client(url) for _ in range(3)] + [_Client(url, stall=True)]
    time.sleep(1.0)
    b0 = [c.bytes for c in clients[:3]]
    time.sleep(dur_s)
    rx = [(c.bytes - b) / dur_s / 1e3 for c, b in zip(clients[:3], b0, strict=True)]
    time.sleep(2.0)  # stay connected while the parent reads its figures
    for c in clients:
        c.close()
    print(json.dumps({"rx_kB_s": rx}), flush=True)


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--clients":
        _clients_main(sys.argv[2], float(sys.argv[3]))
    else:
        for k, v in run_bench(quick=True).items():
            print(f"{k:45s} {v:10.3f}")
