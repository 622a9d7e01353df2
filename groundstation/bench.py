"""`groundstation bench`: the benchmark suite. Prints a table of medians/p99s (or ``--json``).

Each subsystem contributes a module with ``run_bench(quick: bool) -> dict[str, float]``; they are
listed in ``SUITES`` and run in order. A suite that fails reports ``<suite>_error`` instead of
stopping the others.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import sys
import time
from typing import Any

SUITES: list[tuple[str, str]] = [
    ("controllers", "groundstation.bench_suites.controllers"),
    ("sim", "groundstation.bench_suites.sim"),
    ("sim_physics", "groundstation.bench_suites.sim_physics"),
    ("runtime", "groundstation.bench_suites.runtime"),
    ("runtime_io", "groundstation.bench_suites.runtime_io"),
    ("dashboard", "groundstation.bench_suites.dashboard"),
]


def machine_info() -> dict[str, Any]:
    return {
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "system": f"{platform.system()} {platform.release()}",
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object, one figure per key")
    p.add_argument("--quick", action="store_true", help="fewer iterations (for smoke tests)")
    p.add_argument("--only", action="append", default=[], help="run only these suites (repeatable)")


def collect(quick: bool, only: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {"machine": machine_info()}
    for name, module_name in SUITES:
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        try:
            mod = importlib.import_module(module_name)
            out.update(mod.run_bench(quick))
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                out[f"{name}_error"] = repr(exc)
        except Exception as exc:  # a broken suite must not hide the others
            out[f"{name}_error"] = repr(exc)
        out[f"{name}_bench_wall_s"] = round(time.perf_counter() - t0, 3)
    return out


def run(args: argparse.Namespace) -> int:
    res = collect(args.quick, args.only)
    if args.json:
        print(json.dumps(res, indent=None, sort_keys=False))
        return 0
    m = res.pop("machine")
    print(f"machine: {m['processor']} x{m['cpus']}, {m['system']}, {m['implementation']} {m['python']}")
    width = max((len(k) for k in res), default=10)
    for k, v in res.items():
        print(f"  {k:<{width}}  {v:.4g}" if isinstance(v, float) else f"  {k:<{width}}  {v}")
    return 0


if __name__ == "__main__":
    ns = argparse.ArgumentParser()
    add_arguments(ns)
    sys.exit(run(ns.parse_args()))
