"""groundstation.sitl.budget on a synthetic flight: a known clock offset, noise and error come out as such."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from groundstation.sitl.budget import budget

V = 0.25  # m/s along x


def _write(tmp: Path, est_lag_s: float, ref_offset_m: float) -> None:
    with open(tmp / "truth.csv", "w", encoding="utf-8") as f:
        f.write("t_s,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,qw,qx,qy,qz,armed,mode\n")
        for i in range(3000):
            t = 100.0 + i * 0.01
            f.write(f"{t:.4f},{V * (t - 100.0):.6f},0,1,{V},0,0,1,0,0,0,1,1\n")
    (tmp / "data").mkdir()
    cols = ["t_s", "t_mocap_s", *(f"{p}_{a}_{u}" for p, u in (("p_ref", "m"), ("p_vehicle", "m"), ("v_vehicle", "m_s"),
                                                                 ("delta_hat", "m_s2")) for a in "xyz"), "trajectory"]
    with open(tmp / "data" / "flight.csv", "w", encoding="utf-8") as f:
        f.write(",".join(cols) + "\n")
        for i in range(700):
            t = 101.0 + i / 35.0
            tm = t - est_lag_s  # the estimate used at tick t was captured est_lag_s earlier (exact there)
            x_ref = V * (t - 100.0) - ref_offset_m
            traj = "takeoff" if t < 111.0 else "circle"
            f.write(f"{t},{tm},{x_ref},0,1,{V * (tm - 100.0)},0,1,{V},0,0,0.1,0,0.5,{traj}\n")


def test_budget_reports_offsets_ages_and_errors(tmp_path: Path) -> None:
    _write(tmp_path, est_lag_s=0.008, ref_offset_m=0.002)
    b = budget(tmp_path)
    for w in ("hover", "circle"):
        r = b[w]
        assert r["truth_ref_rms_mm"] == pytest.approx(2.0, abs=1e-3)  # the reference 2 mm behind, on x
        est = r["est_minus_truth_mean_mm"]
        assert isinstance(est, list) and max(abs(x) for x in est) < 1e-3  # estimate = truth at its capture time
        age = r["mocap_age_ms"]
        assert isinstance(age, list) and age[0] == pytest.approx(8.0, abs=1e-3)
        assert r["period_ms"] == pytest.approx(1e3 / 35.0, rel=1e-6)
        assert r["delta_hat_mean"] == pytest.approx([0.1, 0.0, 0.5])
        assert r["fast_mm"] == pytest.approx(0.0, abs=1e-6) and math.isclose(float(r["slow_mm"]), 2.0, rel_tol=1e-3)
    assert b["hover"]["ticks"] in (349, 350, 351)  # the last 10 s before the circle, at 35 Hz


def test_no_recording_says_so(tmp_path: Path) -> None:
    _write(tmp_path, 0.0, 0.0)
    for p in (tmp_path / "data").iterdir():
        p.unlink()
    with pytest.raises(FileNotFoundError, match="--record"):
        budget(tmp_path)
