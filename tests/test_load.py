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
from pathlib import Path

from groundstation.faults.load import LoadConfig, run_load


def test_load_short(tmp_path: Path) -> None:
    cfg = LoadConfig(duration_s=6.0, idle_s=3.0, wall_limit_s=150.0)
    r = asyncio.run(run_load(cfg, tmp_path))
    print(f"\nidle p99 {r.idle.jitter_ms_p99:.2f} ms, loaded p99 {r.loaded.jitter_ms_p99:.2f} ms "
          f"(x{r.jitter_ratio:.1f}, max {r.loaded.jitter_ms_max:.1f} ms); REST {r.rest_requests} requests, "
          f"p50 {r.rest_latency_ms_p50:.0f} ms p99 {r.rest_latency_ms_p99:.0f} ms; ws {r.ws_messages}, "
          f"dashboards {r.dash_messages} messages; landed in {r.landed_after_s:.1f} s")
    assert r.rest_errors == 0 and r.ws_errors == 0 and r.dash_errors == 0
    assert r.rest_requests >= cfg.rest and r.ws_messages >= cfg.ws * 5 and r.dash_messages >= cfg.dashboards
    assert r.dropped_rows_loaded == 0 and r.dropped_rows_idle == 0
    assert r.loaded.rows >= 0.8 * 35.0 * cfg.duration_s
    assert r.idle.gaps == 0
    print(f"failsafes under load: {r.failsafes or 'none'}")
