"""Replay benchmark (issue 18 target: a 10-minute recording opens in < 2 s, scrubbing runs at >= 30 frames/s).

A synthetic recording of 10 minutes at 100 Hz (60 000 rows, every recorder column; 100 Hz is the fastest loop
rate, the default 35 Hz gives 21 000) is written with the recorder itself, then:

* ``replay_open_s_10min_100hz``: ``Replay.open`` (read, parse, columns), median of 3;
* ``replay_scrub_fps``: scrub frames per second: for random times, ``snapshot_at`` plus the plots' windows
  (9 columns, 20 s each) and the CSV's row index, i.e. what the dashboard computes per scrubbed frame (without
  the browser's drawing);
* ``replay_scrub_compare_fps``: the same with a compared recording (B: the recording again) as the Replay tab
  draws a frame: both snapshots, and every replay plot's data (``web.panels.replay.compare_plot_data``: A's
  window and B at A's sample times, all 9 plots of ``web.plots.PLOTS``, with the small-range scaling);
* ``..._cpu``: the same in this process's CPU time (the wall figures include the time other jobs held the CPUs);
* ``replay_rows``, ``replay_csv_MB``.
"""

from __future__ import annotations

import math
import random
import statistics
import tempfile
import time
from pathlib import Path

from controllers.types import FlightState, Setpoint
from groundstation.recorder import Recorder
from groundstation.replay import Replay
from groundstation.snapshot import Snapshot, VehicleView

PLOT_COLUMNS = ("p_com_x_m", "p_com_y_m", "p_com_z_m", "p_ref_x_m", "p_ref_y_m", "p_ref_z_m", "e_p_x_m",
                "roll_rad", "thrust_cmd_N")


def write_recording(path_dir: Path, minutes: float, rate_hz: float) -> Path:
    rec = Recorder(path_dir, queue_size=1 << 20, formats=False)
    csv = Path(rec.start("bench"))
    n = int(minutes * 60 * rate_hz)
    for k in range(n):
        t = k / rate_hz
        p = (math.cos(0.1 * t), math.sin(0.1 * t), 1.5 + 0.01 * math.sin(t))
        rec.push(Snapshot(seq=k, t_s=1000.0 + t,
                          vehicle=VehicleView(t, 0.001, p, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                              (0.0, 0.0, 0.1 * t)),
                          com=FlightState(p, (0.0, 0.0, 0.0), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))),
                          reference=Setpoint(p_m=p)))
    rec.stop()
    rec.wait(600.0)
    return csv


def run_bench(quick: bool) -> dict[str, float]:
    minutes = 1.0 if quick else 10.0
    with tempfile.TemporaryDirectory() as d:
        csv = write_recording(Path(d), minutes, 100.0)
        opens, opens_cpu = [], []
        rp = None
        for _ in range(1 if quick else 3):
            t0, c0 = time.perf_counter(), time.process_time()
            rp = Replay.open(csv)
            opens.append(time.perf_counter() - t0)
            opens_cpu.append(time.process_time() - c0)
        assert rp is not None
        rnd = random.Random(0)
        frames = 200 if quick else 1000
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(frames):
            t = rnd.uniform(0.0, rp.duration_s)
            rp.snapshot_at(t)
            for c in PLOT_COLUMNS:
                rp.series(c, t, 20.0)
        scrub = frames / (time.perf_counter() - t0)
        scrub_cpu = frames / max(1e-9, time.process_time() - c0)
        from web.panels.replay import compare_plot_data, scaled
        from web.plots import PLOTS

        other = Replay.open(csv)
        cframes = frames // 4
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(cframes):
            t = rnd.uniform(0.0, rp.duration_s)
            rp.snapshot_at(t)
            other.snapshot_at(t)
            for spec in PLOTS:
                scaled(compare_plot_data(rp, other, t, spec.columns), spec)
        cmp_fps = cframes / (time.perf_counter() - t0)
        cmp_fps_cpu = cframes / max(1e-9, time.process_time() - c0)
        size = csv.stat().st_size / 1e6
    return {f"replay_open_s_{minutes:g}min_100hz": statistics.median(opens),
            f"replay_open_cpu_s_{minutes:g}min_100hz": statistics.median(opens_cpu), "replay_scrub_fps": scrub,
            "replay_scrub_fps_cpu": scrub_cpu, "replay_scrub_compare_fps": cmp_fps,
            "replay_scrub_compare_fps_cpu": cmp_fps_cpu,
            "replay_rows": float(rp.rows), "replay_csv_MB": size}
