"""Runtime benchmarks (``groundstation bench --only runtime``): the real runtime flying the fake vehicle.

Everything runs as in ``groundstation demo``: the fake vehicle in real time on loopback (thread),
the full runtime (MAVLink link, UDP mocap source, estimator, supervisor, controller, recorder) and
the REST server (uvicorn on this process's main thread) with clients attached; the control loop in a process
of its own (``loop.process``, ``groundstation.loop_process``: as ``serve`` and ``demo`` run it), its per-tick
figures read from the snapshots it streams to the server's process (``loop.on_tick``).

Keys:

* ``tick_us_median``: one frame-driven tick, from the mocap frame callback (estimate) through the
  CoM model, supervisor, controller, command encode and send (hovering, every-frame mode), wall time;
  ``tick_cpu_us_median``: the same span in the loop thread's CPU time (without the time other processes
  or threads held the CPU or the GIL: on a shared machine the wall figure carries their load);
* ``mocap_to_command_ms_p99`` / ``_median``: pose arrival (receiver's monotonic clock) to the
  MAVLink command sent, at 200 Hz mocap, with 10 REST clients polling ``/state`` at 20 Hz and one
  telemetry websocket at 50 Hz (the dashboard's load) attached;
* ``loop_jitter_ms_p99``: |period - 10 ms| of the periodic 100 Hz loop (from the ticks' own start times,
  ``Snapshot.t_s``, monotonic clock);
* ``rss_mb_start`` and ``rss_mb_after_10min`` (full) or ``rss_mb_after_60s_quick`` (``--quick``):
  RSS of the server's process plus the control loop's process after start-up and after that long flying with
  the clients attached and recording (the bench's own per-tick log is preallocated before ``rss_mb_start``,
  so it does not count as growth);
* ``loop_jitter_ms_p99_normal_sched`` / ``_median_normal_sched``: the same 100 Hz loop without
  ``loop.realtime_priority`` (normal scheduling: on a shared machine the other processes' load shows here).

The ground station runs with ``loop.realtime_priority = 10`` (SCHED_FIFO for the control loop, docs/runtime.md
§Real-time priority) and ``loop.cpu_latency_us = 0`` (no deep CPU idle while it runs, §The tick), as a control
loop is deployed; where that is refused (no CAP_SYS_NICE, not root) it runs normally and
``runtime_bench_realtime`` is 0. The ``_normal_sched`` run has neither.

* ``runtime_bench_steal_pct``, ``loop_jitter_steal_pct``, ``loop_jitter_steal_pct_normal_sched``: the share of
  all CPUs' time the hypervisor gave to other tenants during each run (groundstation/procstat.py): a vCPU taken
  away at a deadline makes that tick late by as long as the host keeps it, so read a run's figures against it.
* ``runtime_bench_still_flying``: 1 when the vehicle was still hovering at the end (the mocap timeout is
  0.5 s here so that a loaded machine's stalls do not land it: timing is measured, not the failsafe).
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import statistics
import sys
import tempfile
import threading
import time
from array import array
from typing import Any

from groundstation.netutil import free_port
from groundstation.procstat import StealMeter

N_CLIENTS = 10
RT_PRIORITY = 10  # loop.realtime_priority of the measured ground station
CPU_LATENCY_US = 0  # loop.cpu_latency_us with it (no deep CPU idle while it runs), as a real-time loop is deployed


def _set_event(ev: Any, proc: Any) -> None:
    """Set a multiprocessing Event, bounded: ``Event.set`` blocks for ever when a process died inside its
    ``wait`` (the sleeper count never comes back), so a dead child must not hang the bench."""
    if proc is not None and not proc.is_alive():
        return
    t = threading.Thread(target=ev.set, daemon=True)
    t.start()
    t.join(2.0)


def _pct(vals: list[float], q: float) -> float:
    v = sorted(vals)
    return v[min(len(v) - 1, int(q * len(v)))] if v else math.nan


class _Session:
    """The fake vehicle in a child process, exactly as ``groundstation demo`` runs it, and matching settings."""

    def __init__(self, mocap_hz: float, rate_hz: float, data_dir: str, rt_priority: int = RT_PRIORITY) -> None:
        import multiprocessing

        from groundstation.commands.demo import run_fake_vehicle
        from groundstation.settings import load_settings

        mport, vport = free_port(), free_port()
        ctx = multiprocessing.get_context("spawn")
        self._stop = ctx.Event()
        self.sim = ctx.Process(target=run_fake_vehicle, args=(vport, mport, mocap_hz, 0, "none", self._stop),
                               daemon=True)
        self.sim.start()
        pwm = {"min_us": 1000, "max_us": 2000}
        self.api_port = free_port(socket.SOCK_STREAM)
        self.settings = load_settings(None, {
            "link": {"url": f"udpout:127.0.0.1:{vport}", "fix_params": True, "roll_pwm": pwm,
                     "pitch_pwm": pwm, "yaw_pwm": pwm, "throttle_pwm": pwm},
            "mocap": {"kind": "udp", "address": f"127.0.0.1:{mport}"},
            "loop": {"rate_hz": rate_hz, "realtime_priority": rt_priority,
                     "cpu_latency_us": CPU_LATENCY_US if rt_priority else None}, "api": {"port": self.api_port},
            "data_dir": data_dir,
            # timing is measured here, not the failsafe: a loaded shared machine must not end the hover
            "safety": {"mocap_timeout_s": 0.5}})

    def stop(self) -> None:
        _set_event(self._stop, self.sim)
        self.sim.join(5.0)
        if self.sim.is_alive():
            self.sim.terminate()
            self.sim.join(5.0)


class _TickLog:
    """Per-tick samples in preallocated arrays (no allocation per tick, no RSS growth from the bench itself)."""

    def __init__(self, capacity: int) -> None:
        self.n = 0
        self._cap = capacity
        self.t_s, self.tick_us, self.cpu_us, self.lat_ms = (array("d", bytes(8 * capacity)) for _ in range(4))

    def on_tick(self, s: Any) -> None:
        i = self.n
        if i < self._cap:
            lp = s.loop
            self.t_s[i], self.tick_us[i], self.cpu_us[i], self.lat_ms[i] = (
                s.t_s, lp.tick_us_last, lp.tick_cpu_us_last, lp.mocap_to_command_ms_last)  # t_s: the tick's start
            self.n = i + 1

    def column(self, name: str) -> list[float]:
        return list(getattr(self, name)[: self.n])


async def _fly_and_measure(mocap_hz: float, rate_hz: float, measure_s: float, clients: bool,
                           record: bool, rt_priority: int = RT_PRIORITY) -> dict[str, Any]:
    import psutil
    import uvicorn

    from groundstation import commands_api as ca
    from groundstation.api import create_app
    from groundstation.loop_process import make_runtime
    from groundstation.snapshot import SupervisorState

    with tempfile.TemporaryDirectory() as tmp:
        ses = _Session(mocap_hz, rate_hz, tmp, rt_priority)
        holder: dict[str, Any] = {}

        def make():  # type: ignore[no-untyped-def]
            rt = make_runtime(ses.settings)  # as serve/demo: the loop in its own process (loop.process)
            holder["rt"] = rt
            return rt

        app = create_app(make, start_dashboard=False)
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=ses.api_port, log_level="error"))
        serve = asyncio.create_task(server.serve())
        t_end = time.monotonic() + 20.0
        while not server.started and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        rt = holder["rt"]
        log = _TickLog(int(1.5 * max(mocap_hz, rate_hz) * measure_s) + 1000)
        procs = [psutil.Process()] + ([psutil.Process(rt.pid)] if getattr(rt, "pid", None) else [])

        def rss_mb() -> float:  # the server's process and the control loop's (not the fake vehicle's)
            return sum(p.memory_info().rss for p in procs) / 2**20

        rss_start = rss_mb()
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        stop_ev = ctx.Event()
        client_proc = ctx.Process(target=_clients_main, args=(ses.api_port, stop_ev), daemon=True) if clients else None
        if client_proc is not None:
            client_proc.start()  # the REST/websocket clients are another process, as real clients would be
        try:
            t_end = time.monotonic() + 30.0
            while rt.loop.latest().supervisor.state is not SupervisorState.READY and time.monotonic() < t_end:
                await asyncio.sleep(0.05)
            if record:
                await rt.commands.call(ca.RecorderStart("bench"))
            for cmd in (ca.Arm(), ca.Takeoff(1.0, 0.5)):
                out = await rt.commands.call(cmd, timeout_s=10.0)
                if not out.ok:
                    raise RuntimeError(f"bench flight: {type(cmd).__name__} {out.status}: {out.detail}")
            await asyncio.sleep(4.0)  # climb
            realtime = rt.realtime  # SCHED_FIFO granted to the control loop's thread
            rt.loop.on_tick = log.on_tick
            await asyncio.sleep(measure_s)
            rt.loop.on_tick = None
            rss_end = rss_mb()
            sup = rt.loop.latest().supervisor
            state = sup.state
            if state is not SupervisorState.FLYING:
                ev = [e.text for e in rt.loop.latest().events][-6:]
                why = sup.failsafe_reason or sup.reason
                print(f"runtime bench: the vehicle stopped flying ({state.value}: {why}); last events: {ev}",
                      file=sys.stderr)
        finally:
            _set_event(stop_ev, client_proc)
            if client_proc is not None:
                client_proc.join(5.0)
                if client_proc.is_alive():
                    client_proc.terminate()
            server.should_exit = True
            await serve
            ses.stop()
    return {"log": log, "rss_start": rss_start, "rss_end": rss_end, "flying": state is SupervisorState.FLYING,
            "realtime": realtime, "process": len(procs) > 1}


def _clients_main(port: int, stop: Any) -> None:
    """Child process: N_CLIENTS REST pollers (GET /state at 20 Hz) and one telemetry websocket at 50 Hz."""
    threads = [threading.Thread(target=_rest_client, args=(port, stop), daemon=True) for _ in range(N_CLIENTS)]
    threads.append(threading.Thread(target=_ws_client, args=(port, stop), daemon=True))
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def _rest_client(port: int, stop: Any) -> None:
    import httpx

    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=2.0) as c:
        while not stop.is_set():
            try:
                c.get("/state")
            except httpx.HTTPError:
                pass
            stop.wait(0.05)


def _ws_client(port: int, stop: Any) -> None:
    try:
        from websockets.sync.client import connect
    except ImportError:  # uvicorn[standard] brings websockets; without it the REST clients alone load the loop
        return
    try:
        with connect(f"ws://127.0.0.1:{port}/telemetry?rate_hz=50", open_timeout=5.0) as ws:
            while not stop.is_set():
                json.loads(ws.recv(timeout=2.0))
    except Exception:
        return


def run_bench(quick: bool) -> dict[str, float]:
    out: dict[str, float] = {}
    long_s = 60.0 if quick else 600.0
    steal = StealMeter()
    res = asyncio.run(_fly_and_measure(200.0, 0.0, long_s, clients=True, record=True))
    out["runtime_bench_steal_pct"] = steal.pct()
    log = res["log"]
    ticks = [t for t in log.column("tick_us") if t > 0]
    cpu = [t for t in log.column("cpu_us") if t > 0]
    lat = [la for la in log.column("lat_ms") if math.isfinite(la)]
    out["tick_us_median"] = round(statistics.median(ticks), 2)
    out["tick_us_p99"] = round(_pct(ticks, 0.99), 2)
    out["tick_cpu_us_median"] = round(statistics.median(cpu), 2)
    out["tick_cpu_us_p99"] = round(_pct(cpu, 0.99), 2)
    out["mocap_to_command_ms_median"] = round(statistics.median(lat), 4)
    out["mocap_to_command_ms_p99"] = round(_pct(lat, 0.99), 4)
    out["mocap_to_command_samples"] = float(len(lat))
    out["rss_mb_start"] = round(res["rss_start"], 1)
    out["rss_mb_after_10min" if not quick else "rss_mb_after_60s_quick"] = round(res["rss_end"], 1)
    out["runtime_bench_still_flying"] = 1.0 if res["flying"] else 0.0  # 0: the figures include a landing
    out["runtime_bench_realtime"] = 1.0 if res["realtime"] else 0.0
    out["runtime_bench_loop_process"] = 1.0 if res["process"] else 0.0  # 1: loop.process (its own process)
    for prio, suffix in ((RT_PRIORITY, ""), (0, "_normal_sched")):
        steal = StealMeter()
        res = asyncio.run(_fly_and_measure(100.0, 100.0, 10.0 if quick else 60.0, clients=False, record=False,
                                           rt_priority=prio))
        # the host took this share of the CPUs: a stolen vCPU's tick is late by that long
        out[f"loop_jitter_steal_pct{suffix}"] = steal.pct()
        stamps = res["log"].column("t_s")
        periods = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
        jit = [abs(p - 0.01) * 1e3 for p in periods]
        out[f"loop_jitter_ms_p99{suffix}"] = round(_pct(jit, 0.99), 4)
        out[f"loop_jitter_ms_median{suffix}"] = round(statistics.median(jit), 4)
    return out


if __name__ == "__main__":
    import sys

    print(json.dumps(run_bench("--quick" in sys.argv), indent=1))
