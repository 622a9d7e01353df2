"""Short load test (the 60 s version: ``python -m groundstation.faults.load`` / ``groundstation bench --only load``).

Real time: ``groundstation demo`` (fake vehicle + ground station + REST + dashboard, own processes) hovering
at 1 m; 6 s with 50 REST clients, 20 telemetry websockets and 5 viser dashboard clients attached. Asserted:
every client is served (no error, no 5xx, every websocket and dashboard gets messages), nothing is dropped
from the recording (the recorder's count, and no missing tick in it), and the vehicle lands and disarms
after. The tick jitter is a wall-clock figure: measured and printed here, judged in the benchmark
(docs/reliability.md §Load has the numbers; the 2x-idle criterion is not met yet).
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest

from groundstation.faults.load import LoadConfig, _shares, period_stats, run_load


def test_period_stats_pool_recordings_without_bridging_them() -> None:
    """The idle baseline pools the windows before and after the load; the gap between them is not a period."""
    dt = 1.0 / 35.0
    before = [i * dt for i in range(10)]
    after = [100.0 + i * dt + (0.002 if i == 5 else 0.0) for i in range(10)]  # one tick 2 ms late
    pooled = period_stats(before, after)
    assert pooled.rows == 20 and pooled.gaps == 0
    assert abs(pooled.jitter_ms_max - 2.0) < 1e-6 and pooled.jitter_ms_p50 < 1e-6
    assert period_stats(before + after).gaps == 1  # bridged: a 100 s "period"
    assert _shares(50, 2) == [25, 25] and _shares(5, 2) == [3, 2] and sum(_shares(20, 3)) == 20


def test_load_short(tmp_path: Path) -> None:
    cfg = LoadConfig(duration_s=6.0, idle_s=3.0, wall_limit_s=150.0)
    r = asyncio.run(run_load(cfg, tmp_path))
    print(f"\nidle p99 {r.idle.jitter_ms_p99:.2f} ms, loaded p99 {r.loaded.jitter_ms_p99:.2f} ms "
          f"(x{r.jitter_ratio:.1f}, max {r.loaded.jitter_ms_max:.1f} ms, late ticks {r.idle.gaps} idle / "
          f"{r.loaded.gaps} loaded); REST {r.rest_requests} requests, "
          f"p50 {r.rest_latency_ms_p50:.0f} ms p99 {r.rest_latency_ms_p99:.0f} ms; ws {r.ws_messages}, "
          f"dashboards {r.dash_messages} messages; landed in {r.landed_after_s:.1f} s; load average / ground-station "
          f"CPU share per phase (idle, loaded, idle): {[(p.loadavg_1min, round(p.gs_cpu_share, 2)) for p in r.phases]}")
    assert r.rest_errors == 0 and r.ws_errors == 0 and r.dash_errors == 0
    assert r.rest_requests >= cfg.rest and r.ws_messages >= cfg.ws * 5 and r.dash_messages >= cfg.dashboards
    assert r.dropped_rows_loaded == 0 and r.dropped_rows_idle == 0
    assert r.loaded.rows >= 0.8 * 35.0 * cfg.duration_s
    # (late ticks, ``gaps``, are wall-clock: printed, not asserted; a dropped row is the recorder's count above)
    assert r.idle_before is not None and r.idle_after is not None and r.idle.rows >= 0.8 * 35.0 * 2 * cfg.idle_s
    assert len(r.phases) == 3 and r.phases[1].gs_cpu_share > 0
    print(f"failsafes under load: {r.failsafes or 'none'}")


def test_slow_handlers_do_not_stall_the_loop(tmp_path: Path) -> None:
    """Slow REST handlers while the loop ticks at 100 Hz (real clock, fake link/mocap): the file-heavy
    ``GET /recorder`` over 300 recordings (it ran on the event loop and stalled the loop 640 ms: now in the
    threadpool), a handler sleeping 200 ms, an ``async def`` one blocking uvicorn's event loop 200 ms, and one
    burning 200 ms of CPU (a slow dashboard callback in a viser thread is the same: it only competes for the
    GIL). Coarse bound: ticks keep coming (at least half the nominal count; the blocking /recorder gave 11 of
    150); the jitter figures are printed (wall clock)."""
    import json
    import threading
    import time

    from runtime_doubles import FakeLink, FakeMocap, api_client

    from groundstation.api import create_app
    from groundstation.app import build_runtime
    from groundstation.settings import load_settings

    for i in range(300):
        (tmp_path / f"f{i}.csv").write_text("t_s\n0\n")
        (tmp_path / f"f{i}.summary.json").write_text(json.dumps({"rows": 1}))
    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 100.0}})
    ticks: list[float] = []

    def make() -> object:
        rt = build_runtime(settings, link=FakeLink(), mocap=FakeMocap())
        rt.loop.on_tick = lambda _s: ticks.append(time.perf_counter())
        return rt

    app = create_app(make)  # type: ignore[arg-type]

    @app.get("/test/sleep")
    def slow_sleep() -> dict[str, bool]:
        time.sleep(0.2)
        return {"ok": True}

    @app.get("/test/blocking-async")
    async def blocking_async() -> dict[str, bool]:  # a bug: blocks the REST event loop (not the control loop's)
        time.sleep(0.2)
        return {"ok": True}

    @app.get("/test/busy")
    def slow_busy() -> dict[str, bool]:
        t = time.perf_counter()
        while time.perf_counter() - t < 0.2:
            pass
        return {"ok": True}

    def window(path: str | None, seconds: float = 1.5) -> tuple[int, float, float]:
        t0 = time.perf_counter()

        def hammer() -> None:
            while time.perf_counter() - t0 < seconds:
                if path is None:
                    time.sleep(0.05)
                else:
                    assert c.get(path).status_code == 200

        th = [threading.Thread(target=hammer) for _ in range(4)]
        for x in th:
            x.start()
        for x in th:
            x.join(seconds + 10.0)
        ts = [t for t in ticks if t0 <= t <= time.perf_counter()]
        jit = sorted(abs(b - a - 0.01) * 1e3 for a, b in zip(ts, ts[1:], strict=False))
        return len(ts), jit[int(0.99 * (len(jit) - 1))], jit[-1]

    out = {}
    with api_client(app) as c:
        time.sleep(0.5)
        for name, path in (("idle", None), ("recorder_list_300", "/recorder"), ("sleep_200ms", "/test/sleep"),
                           ("async_blocking_200ms", "/test/blocking-async"), ("cpu_200ms", "/test/busy")):
            out[name] = window(path)
    for name, (n, p99, mx) in out.items():
        print(f"\n{name}: {n} ticks in 1.5 s (nominal 150), period jitter p99 {p99:.2f} ms, max {mx:.2f} ms", end="")
    # the control loop has its own thread and event loop: a handler blocking uvicorn's loop does not stall it
    for name in ("idle", "recorder_list_300", "sleep_200ms", "async_blocking_200ms"):
        assert out[name][0] >= 75, (name, out[name])


def test_verdict_names_each_failure_and_steal_is_flagged_per_phase() -> None:
    from groundstation.faults.load import LoadConfig, LoadResult, PeriodStats, PhaseLoad, steal_warnings, verdict

    def result(idle_p99: float, loaded_p99: float, dropped: int = 0, gaps: int = 0,
               failsafes: tuple[str, ...] = (), steal: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> LoadResult:
        return LoadResult(idle=PeriodStats(100, 0.001, idle_p99, 0.1, 0), loaded=PeriodStats(100, 0.001, loaded_p99,
                          0.1, gaps), dropped_rows_idle=0, dropped_rows_loaded=dropped, rest_requests=1, rest_errors=0,
                          rest_latency_ms_p50=1.0, rest_latency_ms_p99=2.0, ws_messages=1, ws_errors=0,
                          dash_messages=1, dash_errors=0, landed_after_s=5.0, config=LoadConfig(), failsafes=failsafes,
                          phases=tuple(PhaseLoad(0.5, 0.2, s) for s in steal))

    assert verdict(result(0.010, 0.019)) == []
    assert verdict(result(0.010, 0.150)) == []  # 15x of 10 us: the idle baseline is taken as at least 0.1 ms
    assert steal_warnings(result(0.010, 0.019)) == []
    bad = verdict(result(0.200, 0.410, dropped=3, gaps=2, failsafes=("12.0 mocap lost",)))
    assert len(bad) == 4
    assert "2.05x" in bad[0] and "3 rows dropped" in bad[1] and "2 tick periods" in bad[2] and "mocap lost" in bad[3]
    over = verdict(result(0.9, 1.2))  # within 2x, but above the 1 ms limit
    assert len(over) == 1 and "above 1 ms" in over[0]
    import dataclasses

    down = verdict(dataclasses.replace(result(0.010, 0.019), not_flying_rows=2153))  # landed between recordings
    assert len(down) == 1 and "not flying in 2153" in down[0]
    warn = steal_warnings(result(0.010, 0.019, steal=(0.2, 12.5, math.nan)))
    assert len(warn) == 1 and "loaded" in warn[0] and "12.5 %" in warn[0]  # NaN (unknown) warns of nothing


def test_the_scheduling_granted_is_reported_and_an_unprivileged_run_drops_root(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``groundstation bench --only load`` prints what the loop was granted (``GET /health``'s ``scheduling``), and
    ``--unprivileged`` runs the ground station as nobody when root (the OS's real refusals)."""
    import os

    from groundstation.faults import load
    from groundstation.faults.load import LoadResult, PeriodStats, summary, unprivileged_command

    st = PeriodStats(10, 0.001, 0.002, 0.003, 0)
    sched = {"policy": "fifo", "priority": 10, "nice": 0, "cpus": [1], "cpu_latency_us": 0,
             "summary": "control loop: SCHED_FIFO 10, pinned to CPU 1, PM QoS cpu latency <= 0 us"}
    r = LoadResult(idle=st, loaded=st, dropped_rows_idle=0, dropped_rows_loaded=0, rest_requests=1, rest_errors=0,
                   rest_latency_ms_p50=1.0, rest_latency_ms_p99=2.0, ws_messages=1, ws_errors=0, dash_messages=1,
                   dash_errors=0, landed_after_s=5.0, config=LoadConfig(), scheduling=sched)
    out = summary(r)
    assert out["load_sched"] == sched["summary"] and out["load_sched_fifo_priority"] == 10.0
    assert out["load_sched_cpus"] == "1" and out["load_sched_cpu_latency_held"] == 1.0
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    assert unprivileged_command(["python", "-m", "x"], tmp_path) == (["python", "-m", "x"], None)
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    monkeypatch.setattr(load, "_copy_numba_cache", lambda target: None)
    cmd, env = unprivileged_command(["python", "-m", "x"], tmp_path)
    monkeypatch.undo()
    assert cmd[0].endswith("setpriv") and "--reuid=nobody" in cmd and cmd[-3:] == ["python", "-m", "x"]
    assert "--inh-caps=+dac_read_search" in cmd  # the only capability kept (to reach the interpreter)
    assert env is not None and env["HOME"] == str(tmp_path / "home") and "NUMBA_CACHE_DIR" in env
    assert os.stat(tmp_path).st_mode & 0o1777 == 0o1777  # nobody writes the recordings there
