"""Flights on the real autopilot, ArduCopter SITL, scored against its ground truth (``groundstation bench --only
sitl``; issue 14). Real time: about 4 minutes with the flights in parallel (each in its own loopback-only network
namespace, SITL instance and directory: ``groundstation.sitl.flights.run_many``), plus the §11.1 sequence
(~3.5 min; not with ``--quick``).

Figures (``<backend>``: ``rc`` for RC override in ACRO, ``att`` for attitude target in GUIDED_NOGPS):

* ``sitl_<backend>_takeoff_overshoot_m``: highest ground-truth height above the 1 m target during the take-off
  and the 15 s hover;
* ``sitl_<backend>_hover_rms_m``: 3-D RMS of ground truth - reference over the last 10 s of that hover;
* ``sitl_<backend>_circle_rms_m``: the same over one lap of a 0.5 m circle at 0.25 m/s (its angular speed ramped
  up and down over 2.5 s: ``flights.CIRCLE_RAMP_S``);
* ``sitl_<backend>_touchdown_to_disarmed_s``: ground contact (truth within 2 cm of its height at arming) to the
  vehicle's heartbeat saying disarmed;
* ``sitl_rc_thesis_11_1_rms_m``: the §11.1 sequence (2 m, five 30 s legs), RC backend, while it was flown
  (``sitl_rc_thesis_11_1_flown_s``: how long; less than 150 s when a failsafe, e.g. a mocap gap on a loaded
  machine, ended it);
* ``sitl_station_killed_touchdown_m_s`` / ``sitl_station_killed_drift_m`` with ``_receiver`` / ``_no_receiver``:
  the whole station killed (SIGKILL) in a 1 m hover, RC backend: impact speed, horizontal distance from the kill
  to the touchdown; ``sitl_station_killed_failsafe_after_s_*``: the kill to the vehicle's own failsafe (its mode
  change to LAND), ``sitl_station_killed_failsafe_speed_m_s_*``: its horizontal speed then (what the stale
  commands put on it; docs/reliability.md §Station death);
* ``sitl_loadavg``: the 1-minute load average at the end (the flights are real time: a loaded machine shows).

The station flies with the SITL quad's tune (``groundstation.sitl.stack.SITL_TUNE``, docs/simulator.md §Tracking
accuracy on SITL). Without the SITL binary or a network namespace the suite reports ``sitl_skipped`` (the reason)
and no figures.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from groundstation.sitl import netns
from groundstation.sitl.binary import find_binary, missing_reason
from groundstation.sitl.flights import run_many

PARALLEL = 4


def _num(r: dict[str, Any], key: str) -> float:
    v = r.get("metrics", {}).get(key)
    return float(v) if isinstance(v, int | float) else math.nan


def run_bench(quick: bool) -> dict[str, Any]:
    if find_binary() is None:
        return {"sitl_skipped": missing_reason()}
    why = netns.unavailable_reason()
    if why is not None:
        return {"sitl_skipped": f"no network namespace: {why}"}
    jobs: list[dict[str, Any]] = [
        {"scenario": "basic", "backend": "rc"},
        {"scenario": "basic", "backend": "att"},
        {"scenario": "station_killed", "backend": "rc", "receiver": True},
        {"scenario": "station_killed", "backend": "rc", "receiver": False},
    ]
    if not quick:
        jobs.append({"scenario": "thesis_11_1", "backend": "rc"})
    results = run_many(jobs, PARALLEL)
    out: dict[str, Any] = {}
    errors = [f"{r.get('scenario')}/{r.get('backend')}: {r['error']}" for r in results if "error" in r]
    if errors:
        out["sitl_errors"] = "; ".join(errors)[:2000]
    for r, short in zip(results[:2], ("rc", "att"), strict=True):
        out[f"sitl_{short}_takeoff_overshoot_m"] = _num(r, "takeoff_overshoot_m")
        out[f"sitl_{short}_hover_rms_m"] = _num(r, "hover_rms_m")
        out[f"sitl_{short}_circle_rms_m"] = _num(r, "circle_rms_m")
        out[f"sitl_{short}_touchdown_to_disarmed_s"] = _num(r, "touchdown_to_disarmed_s")
        out[f"sitl_{short}_ctrl_c_to_exit_s"] = _num(r, "ctrl_c_to_exit_s")
    for r, suffix in ((results[2], "receiver"), (results[3], "no_receiver")):
        out[f"sitl_station_killed_touchdown_m_s_{suffix}"] = _num(r, "touchdown_speed_m_s")
        out[f"sitl_station_killed_drift_m_{suffix}"] = _num(r, "drift_m")
        out[f"sitl_station_killed_failsafe_after_s_{suffix}"] = _num(r, "mode_change_after_s")
        out[f"sitl_station_killed_failsafe_speed_m_s_{suffix}"] = _num(r, "speed_at_mode_change_m_s")
    if not quick:
        out["sitl_rc_thesis_11_1_rms_m"] = _num(results[4], "thesis_11_1_rms_m")
        out["sitl_rc_thesis_11_1_flown_s"] = _num(results[4], "thesis_11_1_flown_s")  # 150: all of it
    try:
        out["sitl_loadavg"] = float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        pass
    return out
