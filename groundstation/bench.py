"""`groundstation bench`: the benchmark suite. Prints a table of medians/p99s (or ``--json``).

Each subsystem contributes a module with ``run_bench(quick: bool) -> dict[str, float]``; they are
listed in ``SUITES`` and run in order. A suite that fails reports ``<suite>_error`` instead of
stopping the others.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import math
import os
import platform
import sys
import time
from collections.abc import Iterator
from typing import Any

from groundstation.procstat import StealMeter

SUITES: list[tuple[str, str]] = [
    ("controllers", "groundstation.bench_suites.controllers"),
    ("sim", "groundstation.bench_suites.sim"),
    ("sim_physics", "groundstation.bench_suites.sim_physics"),
    ("runtime", "groundstation.bench_suites.runtime"),
    ("runtime_io", "groundstation.bench_suites.runtime_io"),
    ("mavlink_attack", "groundstation.bench_suites.mavlink_attack"),
    ("tick_parts", "groundstation.bench_suites.tick_parts"),
    ("dashboard", "groundstation.bench_suites.dashboard"),
    ("system", "groundstation.bench_suites.system"),
    ("rest_guard", "groundstation.bench_suites.rest_guard"),
    ("load", "groundstation.bench_suites.load"),
    ("platform", "groundstation.bench_suites.platform"),
    ("replay", "groundstation.bench_suites.replay"),
    ("sitl", "groundstation.bench_suites.sitl"),
]
OPT_IN = frozenset({"sitl"})  # run only when named (--only sitl): real-time flights on ArduCopter SITL, minutes


def _cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; else the platform's processor string)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict[str, Any]:
    return {
        "host": platform.node(),
        "cpu_model": _cpu_model(),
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
        if (only and name not in only) or (not only and name in OPT_IN):
            continue
        t0 = time.perf_counter()
        steal = StealMeter()
        try:
            mod = importlib.import_module(module_name)
            out.update(mod.run_bench(quick))
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                out[f"{name}_error"] = repr(exc)
        except Exception as exc:  # a broken suite must not hide the others
            out[f"{name}_error"] = repr(exc)
        out[f"{name}_bench_wall_s"] = round(time.perf_counter() - t0, 3)
        pct = steal.pct()  # the hypervisor's share of the CPUs during the suite: read its figures against it
        if not math.isnan(pct):
            out[f"{name}_bench_steal_pct"] = pct
    return out


def table_rows(res: dict[str, Any]) -> list[tuple[str, str, str, str]]:
    """(measure, median, p99, other) rows: ``<m>_median``/``<m>_p99`` pairs (with any ``_<rate>hz`` suffix
    after the statistic, e.g. ``loop_jitter_ms_p99_35hz``) share one row; single figures fill ``other``."""
    rows: dict[str, dict[str, str]] = {}
    order: list[str] = []

    def fmt(v: Any) -> str:
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    for k, v in res.items():
        parts = k.split("_")
        stat = next((i for i, p in enumerate(parts) if p in ("median", "p99")), None)
        if stat is None:
            name, col = k, "other"
        else:
            name, col = "_".join(parts[:stat] + parts[stat + 1:]), parts[stat]
        if name not in rows:
            rows[name] = {}
            order.append(name)
        rows[name][col] = fmt(v)
    return [(n, rows[n].get("median", ""), rows[n].get("p99", ""), rows[n].get("other", "")) for n in order]


def machine_line(m: dict[str, Any]) -> str:
    return (f"machine: {m.get('host', '?')}: {m.get('cpu_model', m['processor'])} x{m['cpus']} ({m['machine']}), "
            f"{m['system']}, {m['implementation']} {m['python']}")


@contextlib.contextmanager
def _stdout_to_stderr() -> Iterator[None]:
    """Send everything written to stdout (fd 1, child processes included) to stderr for the duration.

    Suites start servers whose libraries print banners (viser, uvicorn); with ``--json`` stdout must
    carry the one JSON object and nothing else.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def run(args: argparse.Namespace) -> int:
    if args.json:
        with _stdout_to_stderr():
            res = collect(args.quick, args.only)
        print(json.dumps(res, indent=None, sort_keys=False), flush=True)
        return 0
    res = collect(args.quick, args.only)
    m = res.pop("machine")
    rows = table_rows(res)
    w = max([len(r[0]) for r in rows] + [7])
    print(machine_line(m))
    print(f"  {'measure':<{w}}  {'median':>10}  {'p99':>10}  {'value':>10}")
    for name, med, p99, other in rows:
        print(f"  {name:<{w}}  {med:>10}  {p99:>10}  {other:>10}")
    return 0


if __name__ == "__main__":
    ns = argparse.ArgumentParser()
    add_arguments(ns)
    sys.exit(run(ns.parse_args()))
