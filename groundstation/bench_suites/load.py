"""Load benchmark (docs/reliability.md §Load): ``groundstation bench --only load [--quick]``.

60 s of real-time hover (``--quick``: 8 s) with 50 REST clients, 20 telemetry websockets and 5 viser
dashboard clients attached, against 2 × 30 s (quick: 2 × 4 s) of idle hover; ``groundstation.faults.load``.
"""

from __future__ import annotations

import asyncio
import tempfile
from pathlib import Path

from groundstation.faults.load import LoadConfig, run_load, summary


def run_bench(quick: bool) -> dict[str, float]:
    cfg = LoadConfig(duration_s=8.0 if quick else 60.0, idle_s=4.0 if quick else 30.0, wall_limit_s=330.0)
    result = asyncio.run(run_load(cfg, Path(tempfile.mkdtemp(prefix="gs-bench-load-"))))
    return summary(result)
