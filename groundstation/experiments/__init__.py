"""`groundstation experiment`: the thesis's experiments reproduced in simulation (docs/experiments.md).

    groundstation experiment thesis-11.1 [--out DIR] [--json] [--seed N] [--quick] [--workers N]
    groundstation experiment thesis-11.2 [--out DIR] [--json] [--seed N] [--quick]

Each flies the real ground-station runtime against the fake vehicle in lockstep (groundstation.lockstep_harness),
writes a Markdown report and PNG figures under ``--out``, shows a progress bar on stderr and, with ``--json``,
prints its figures as one JSON object on stdout. Same seed, same JSON.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

EXPERIMENTS = ("thesis-11.1", "thesis-11.2")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=EXPERIMENTS, help="which experiment")
    p.add_argument("--out", type=Path, default=Path("experiments_out"), help="report directory (created)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (disturbances, mocap noise)")
    p.add_argument("--quick", action="store_true", help="short legs (the test suite's version)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="parallel processes for the configurations (thesis-11.1)")
    p.add_argument("--no-progress", action="store_true", help="no progress output on stderr")


def run(args: argparse.Namespace) -> int:
    logging.getLogger("groundstation").setLevel(logging.ERROR)  # the report has the events
    if args.name == "thesis-11.1":
        return _run_11_1(args)
    return _run_11_2(args)


def _run_11_1(args: argparse.Namespace) -> int:
    from groundstation.experiments import report, thesis_11_1
    from groundstation.experiments.progress import Progress

    p = thesis_11_1.Params.quick(args.seed) if args.quick else thesis_11_1.Params(seed=args.seed)
    p = thesis_11_1.with_data_dir(p, args.out / "data")
    configs = thesis_11_1.CONFIGURATIONS
    bar = Progress("thesis-11.1", {c.key: p.sim_seconds() for c in configs}, enabled=not args.no_progress)
    records = thesis_11_1.fly_all(configs, p, max(1, args.workers), on_progress=bar.update, on_done=bar.finish)
    bar.close()
    res = thesis_11_1.evaluate(records, p)
    md = report.write_11_1(res, args.out)
    if args.json:
        print(json.dumps(thesis_11_1.to_json(res)))
    else:
        for c in res.claims:
            print(f"{'HOLDS' if c.holds else 'DOES NOT HOLD'}: {c.text} ({c.evidence})")
        print(f"report: {md}")
    return 0 if all(r.ok for k, r in records.items() if k in ("a", "b", "c")) else 1


def _run_11_2(args: argparse.Namespace) -> int:
    from groundstation.experiments import report, thesis_11_2
    from groundstation.experiments.progress import Progress

    p = thesis_11_2.Params.quick(args.seed) if args.quick else thesis_11_2.Params(seed=args.seed)
    p = thesis_11_2.Params(seed=p.seed, max_sim_s=p.max_sim_s, wall_limit_s=p.wall_limit_s,
                           data_dir=args.out / "data", backend=p.backend)
    bar = Progress("thesis-11.2", {"pick_and_place": p.max_sim_s}, enabled=not args.no_progress)
    res = thesis_11_2.fly(p, lambda t: bar.update("pick_and_place", t))
    bar.finish("pick_and_place")
    bar.close()
    md = report.write_11_2(res, args.out)
    if args.json:
        print(json.dumps(thesis_11_2.to_json(res)))
    else:
        print(f"pick and place: {res.status} ({res.result}); load {1e3 * res.load_to_target2_m:.0f} mm from "
              f"Target 2; {len(res.pauses)} pauses")
        print(f"report: {md}")
    return 0


if __name__ == "__main__":
    ns = argparse.ArgumentParser()
    add_arguments(ns)
    sys.exit(run(ns.parse_args()))
