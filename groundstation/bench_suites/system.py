"""System benchmarks (``groundstation bench --only system``): what the other suites do not measure.

Keys (ms unless named otherwise):

* ``loop_jitter_ms_{median,p99}_{35,100,500}hz``: |period − nominal| of the periodic control loop at 35, 100
  and 500 Hz (the real ``ControlLoop`` with its MAVLink link and mocap receiver on loopback, no vehicle: the
  tick runs the supervisor, snapshot and link path every period);
* ``rest_state_ms_{median,p99}``: GET /state round trip with 10 concurrent httpx clients (another process)
  against the REST server of a running ground station (uvicorn; the control loop at 35 Hz on its own thread and
  event loop); ``rest_state_rps``: the requests per second they achieved;
* ``gs_lockstep_realtime_factor``: simulated seconds per wall second of the whole closed loop of
  ``groundstation experiment`` (the real runtime at 35 Hz + the fake vehicle at 100 Hz mocap, lockstep,
  hovering); ``gs_lockstep_tick_us_{median,p99}``: the loop's tick compute time during it;
* ``rss_mb_system``: this process's RSS at the end.
"""

from __future__ import annotations

import asyncio
import math
import multiprocessing
import socket
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from groundstation.netutil import free_port

N_REST_CLIENTS = 10


def _pct(vals: list[float], q: float) -> float:
    v = sorted(vals)
    return v[min(len(v) - 1, int(q * len(v)))] if v else math.nan


def _settings(rate_hz: float, data_dir: str, api_port: int = 0) -> Any:
    from groundstation.settings import load_settings

    return load_settings(None, {
        "link": {"url": f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}"},
        "mocap": {"kind": "udp", "address": f"127.0.0.1:{free_port(socket.SOCK_DGRAM)}"},
        "loop": {"rate_hz": rate_hz},
        "api": {"port": api_port},
        "data_dir": data_dir,
    })


async def _jitter(rate_hz: float, seconds: float) -> list[float]:
    from groundstation.app import build_runtime
    from groundstation.snapshot import Snapshot

    with tempfile.TemporaryDirectory() as tmp:
        rt = build_runtime(_settings(rate_hz, tmp))
        stamps: list[float] = []

        def on_tick(_s: Snapshot) -> None:
            stamps.append(time.perf_counter())

        rt.loop.on_tick = on_tick
        await rt.start()
        try:
            await asyncio.sleep(seconds)
        finally:
            rt.loop.on_tick = None
            await rt.stop(land_first=False)
    period = 1.0 / rate_hz
    skip = max(5, int(0.1 * rate_hz))  # start-up
    return [abs(b - a - period) * 1e3 for a, b in zip(stamps[skip:], stamps[skip + 1:], strict=False)]


def bench_jitter(quick: bool) -> dict[str, float]:
    out: dict[str, float] = {}
    for hz in (35.0, 100.0, 500.0):
        j = asyncio.run(_jitter(hz, 2.0 if quick else 8.0))
        out[f"loop_jitter_ms_median_{hz:g}hz"] = round(statistics.median(j), 4) if j else math.nan
        out[f"loop_jitter_ms_p99_{hz:g}hz"] = round(_pct(j, 0.99), 4)
    return out


def _rest_clients(port: int, seconds: float, q: Any) -> None:
    """Child process: N concurrent httpx clients polling GET /state as fast as they get answers."""
    import httpx

    async def one(client: httpx.AsyncClient, t_end: float, lat: list[float]) -> None:
        while time.monotonic() < t_end:
            t0 = time.perf_counter()
            try:
                r = await client.get("/state")
                r.raise_for_status()
            except httpx.HTTPError:
                continue
            lat.append((time.perf_counter() - t0) * 1e3)

    async def main() -> list[float]:
        lat: list[float] = []
        limits = httpx.Limits(max_connections=N_REST_CLIENTS)
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=2.0, limits=limits) as c:
            t_end = time.monotonic() + seconds
            await asyncio.gather(*(one(c, t_end, lat) for _ in range(N_REST_CLIENTS)))
        return lat

    q.put(asyncio.run(main()))


async def _rest(seconds: float) -> tuple[list[float], float]:
    import uvicorn

    from groundstation.api import create_app
    from groundstation.app import build_runtime

    with tempfile.TemporaryDirectory() as tmp:
        port = free_port(socket.SOCK_STREAM)
        app = create_app(lambda: build_runtime(_settings(35.0, tmp, port)), start_dashboard=False)
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
        serve = asyncio.create_task(server.serve())
        t_end = time.monotonic() + 20.0
        while not server.started and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        ctx = multiprocessing.get_context("spawn")
        q = ctx.Queue()
        proc = ctx.Process(target=_rest_clients, args=(port, seconds, q), daemon=True)
        proc.start()
        try:
            lat: list[float] = []
            t_end = time.monotonic() + seconds + 30.0
            while time.monotonic() < t_end:
                try:
                    lat = q.get_nowait()
                    break
                except Exception:
                    await asyncio.sleep(0.1)
        finally:
            proc.join(5.0)
            if proc.is_alive():
                proc.terminate()
            server.should_exit = True
            await serve
    return lat, len(lat) / seconds


def bench_rest(quick: bool) -> dict[str, float]:
    lat, rps = asyncio.run(_rest(3.0 if quick else 10.0))
    return {"rest_state_ms_median": round(statistics.median(lat), 3) if lat else math.nan,
            "rest_state_ms_p99": round(_pct(lat, 0.99), 3), "rest_state_rps": round(rps, 1)}


async def _lockstep(sim_s: float) -> dict[str, float]:
    from groundstation import commands_api as ca
    from groundstation.lockstep_harness import LockstepRig, RigConfig
    from groundstation.sim.config import ArmKind, PhysicsConfig
    from groundstation.snapshot import SupervisorState

    with tempfile.TemporaryDirectory() as tmp:
        rig = LockstepRig(RigConfig(
            physics=PhysicsConfig(arm_kind=ArmKind.NONE), sim_params=(("FS_THR_ENABLE", 0.0),),
            settings_overrides={"link": {"backend": "attitude_target", "fix_params": True},
                                "loop": {"rate_hz": 35.0}},
            data_dir=Path(tmp), wall_limit_s=120.0))
        async with rig:
            await rig.hold_when(lambda s: s.supervisor.state is SupervisorState.READY, 20.0)
            for cmd in (ca.SetMode("GUIDED_NOGPS"), ca.Arm(), ca.Takeoff(1.0, 0.5)):
                out = await rig.call(cmd)
                if not out.ok:
                    raise RuntimeError(f"lockstep bench: {type(cmd).__name__}: {out.detail}")
            await rig.wait_sim(5.0)
            n0, t_sim0, t_wall0 = len(rig.log), rig.snap().t_s, time.perf_counter()
            await rig.wait_sim(sim_s)
            wall = time.perf_counter() - t_wall0
            t_sim = rig.snap().t_s - t_sim0
            ticks = [s.loop.tick_us_last for s in rig.log[n0:]]
    return {"gs_lockstep_realtime_factor": round(t_sim / wall, 3),
            "gs_lockstep_tick_us_median": round(statistics.median(ticks), 1) if ticks else math.nan,
            "gs_lockstep_tick_us_p99": round(_pct(ticks, 0.99), 1)}


def bench_lockstep(quick: bool) -> dict[str, float]:
    return asyncio.run(_lockstep(10.0 if quick else 40.0))


def run_bench(quick: bool) -> dict[str, float]:
    import psutil

    out: dict[str, float] = {}
    out.update(bench_jitter(quick))
    out.update(bench_rest(quick))
    out.update(bench_lockstep(quick))
    out["rss_mb_system"] = round(psutil.Process().memory_info().rss / 2**20, 1)
    return out
