"""The tracking error budget of one recorded SITL flight (docs/simulator.md §Tracking accuracy on SITL).

    python -m groundstation.sitl.flights basic --record --workdir W --out r.json   # (inside a namespace), or
    run_isolated("basic", "rc", instance=N, record=True)                         # from outside
    python -m groundstation.sitl.budget W                                          # then this

Reads the bridge's ground truth (``W/truth.csv``) and the station's own recording (``W/data/*.csv``: every tick's
estimate, reference, delta-hat, ...) and prints, per window (the last 10 s of the hover before the circle, the
circle, the §11.1 sequence):

* ``truth_ref_rms_mm``: RMS of ground truth - reference at the tick times (what the flights score), 3-D and per axis;
* ``est_minus_truth_mean_mm`` / ``_rms_mm``: the station's position estimate against the truth at the estimate's
  capture time: the mean shows any frame or clock offset between the two (a 1 ms clock offset at 0.25 m/s is
  0.25 mm), the RMS is the mocap noise left after the estimator;
* ``vel_noise_mm_s``: the estimated velocity against the truth's exact velocity, per axis;
* ``mocap_age_ms``: tick time - capture time of the estimate used (median, p90); ``period_ms``: the loop's period;
* ``slow_mm`` / ``fast_mm``: the error's 1 s moving mean and the rest (what the loop's bandwidth leaves);
* ``delta_hat_mean`` / ``_std``: the integral's estimate (a constant: a model error, e.g. the hover throttle;
  a swing: a disturbance the integral chases).
"""

from __future__ import annotations

import bisect
import csv
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

Row = dict[str, str]


def _f(x: str) -> float:
    try:
        return float(x)
    except ValueError:
        return math.nan


class Truth:
    """``truth.csv`` with linear interpolation in time."""

    def __init__(self, path: Path) -> None:
        with open(path, encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        self.t = [_f(r["t_s"]) for r in rows]
        self.cols = {k: [_f(r[k]) for r in rows] for k in ("x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s")}

    def at(self, t: float, names: Sequence[str]) -> tuple[float, ...]:
        i = bisect.bisect_left(self.t, t)
        if i <= 0 or i >= len(self.t):
            j = 0 if i <= 0 else len(self.t) - 1
            return tuple(self.cols[n][j] for n in names)
        t0, t1 = self.t[i - 1], self.t[i]
        w = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
        return tuple(self.cols[n][i - 1] + w * (self.cols[n][i] - self.cols[n][i - 1]) for n in names)


def _vec(r: Row, prefix: str, unit: str) -> tuple[float, float, float]:
    return (_f(r[f"{prefix}_x_{unit}"]), _f(r[f"{prefix}_y_{unit}"]), _f(r[f"{prefix}_z_{unit}"]))


def _rms(xs: Sequence[float]) -> float:
    return math.sqrt(sum(x * x for x in xs) / len(xs)) if xs else math.nan


def _pct(xs: Sequence[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))] if s else math.nan


def window_budget(rows: Sequence[Row], truth: Truth) -> dict[str, object]:
    """The figures of the module doc over ``rows`` (recorded ticks with a reference and an estimate)."""
    pos, vel = ("x_m", "y_m", "z_m"), ("vx_m_s", "vy_m_s", "vz_m_s")
    err: list[tuple[float, ...]] = []
    est: list[tuple[float, ...]] = []
    verr: list[tuple[float, ...]] = []
    age: list[float] = []
    dh: list[tuple[float, float, float]] = []
    for r in rows:
        t, tm = _f(r["t_s"]), _f(r["t_mocap_s"])
        ref, pv, vv = _vec(r, "p_ref", "m"), _vec(r, "p_vehicle", "m"), _vec(r, "v_vehicle", "m_s")
        pt, ptm, vtm = truth.at(t, pos), truth.at(tm, pos), truth.at(tm, vel)
        err.append(tuple(a - b for a, b in zip(pt, ref, strict=True)))
        est.append(tuple(a - b for a, b in zip(pv, ptm, strict=True)))
        verr.append(tuple(a - b for a, b in zip(vv, vtm, strict=True)))
        age.append(t - tm)
        dh.append(_vec(r, "delta_hat", "m_s2"))
    n = len(err)
    times = [_f(r["t_s"]) for r in rows]
    periods = [b - a for a, b in zip(times, times[1:], strict=False)]
    k = 35  # ~1 s at 35 Hz
    slow, fast = [], []
    for i in range(k, n - k):
        mean = [sum(err[j][a] for j in range(i - k // 2, i + k // 2 + 1)) / (2 * (k // 2) + 1) for a in range(3)]
        slow.append(math.sqrt(sum(m * m for m in mean)))
        fast.append(math.sqrt(sum((err[i][a] - mean[a]) ** 2 for a in range(3))))
    axis = range(3)
    return {
        "ticks": n,
        "truth_ref_rms_mm": _rms([math.sqrt(sum(c * c for c in e)) for e in err]) * 1e3,
        "truth_ref_rms_axis_mm": [_rms([e[a] for e in err]) * 1e3 for a in axis],
        "est_minus_truth_mean_mm": [sum(e[a] for e in est) / n * 1e3 for a in axis],
        "est_minus_truth_rms_mm": [_rms([e[a] for e in est]) * 1e3 for a in axis],
        "vel_noise_mm_s": [_rms([e[a] for e in verr]) * 1e3 for a in axis],
        "mocap_age_ms": [_pct(age, 0.5) * 1e3, _pct(age, 0.9) * 1e3],
        "period_ms": _pct(periods, 0.5) * 1e3,
        "slow_mm": _rms(slow) * 1e3,
        "fast_mm": _rms(fast) * 1e3,
        "delta_hat_mean": [sum(d[a] for d in dh) / n for a in axis],
        "delta_hat_std": [math.sqrt(max(0.0, sum(d[a] ** 2 for d in dh) / n - (sum(d[a] for d in dh) / n) ** 2))
                          for a in axis],
    }


def budget(workdir: Path) -> dict[str, dict[str, object]]:
    """Per window ("hover", "circle", "thesis") of the flight in ``workdir``: ``window_budget``."""
    truth = Truth(workdir / "truth.csv")
    recs = sorted((workdir / "data").glob("*.csv"))
    if not recs:
        raise FileNotFoundError(f"no recording in {workdir / 'data'} (fly with --record)")
    with open(recs[0], encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if math.isfinite(_f(r["p_ref_x_m"])) and math.isfinite(_f(r["t_mocap_s"]))]
    out: dict[str, dict[str, object]] = {}
    circle = [r for r in rows if r["trajectory"].startswith("circle")]
    if circle:
        t_c = _f(circle[0]["t_s"])
        out["hover"] = window_budget([r for r in rows if t_c - 10.0 <= _f(r["t_s"]) < t_c
                                      and not r["trajectory"].startswith("circle")], truth)
        out["circle"] = window_budget(circle, truth)
    thesis = [r for r in rows if r["trajectory"].startswith("thesis")]
    if thesis:
        out["thesis"] = window_budget(thesis, truth)
    return out


def _rounded(x: object) -> object:
    if isinstance(x, float):
        return round(x, 4)
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_rounded(v) for v in x]
    return x


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        print(__doc__)
        return 2
    for a in args:
        print(json.dumps(_rounded({"workdir": a, **budget(Path(a))})))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
