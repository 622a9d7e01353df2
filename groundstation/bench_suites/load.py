"""Load benchmark (docs/reliability.md §Load): ``groundstation bench --only load [--quick]``.

60 s of real-time hover (``--quick``: 8 s) with 50 REST clients, 20 telemetry websockets and 5 viser
dashboard clients attached, against 2 × 30 s (quick: 2 × 4 s) of idle hover; ``groundstation.faults.load``.

The ground station runs with its default settings (docs/runtime.md §Scheduling: SCHED_FIFO, PM QoS and its own
CPU where the OS allows them); ``load_sched`` says what the OS granted its loop (``GET /health``). Run as root, the
same run follows as user nobody (``_unprivileged`` keys): the OS then refuses SCHED_FIFO, the negative nice and
PM QoS for real, and the loop runs the fallback (normal scheduling, pinned).
"""

from __future__ import annotations

import asyncio
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from groundstation.faults.load import LoadConfig, run_load, summary


def _one(quick: bool, unprivileged: bool) -> dict[str, Any]:
    cfg = LoadConfig(duration_s=8.0 if quick else 60.0, idle_s=4.0 if quick else 30.0, wall_limit_s=330.0,
                     unprivileged=unprivileged)
    result = asyncio.run(run_load(cfg, Path(tempfile.mkdtemp(prefix="gs-bench-load-"))))
    out = summary(result)
    who = "unprivileged" if unprivileged else "defaults"
    print(f"load bench ({who}): {out['load_sched']}; {out['load_vehicle_sched']}", file=sys.stderr, flush=True)
    return out


def run_bench(quick: bool) -> dict[str, Any]:
    out = _one(quick, unprivileged=False)
    if hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("setpriv"):
        try:
            out.update({f"{k}_unprivileged": v for k, v in _one(quick, unprivileged=True).items()})
        except Exception as exc:  # the privileged figures stand on their own
            out["load_unprivileged_error"] = repr(exc)
    return out
