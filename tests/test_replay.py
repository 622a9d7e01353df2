"""Replay of a recording (groundstation/replay.py): the state at a scrubbed time is the recorded row's."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controllers.types import FlightState, Setpoint
from groundstation.recorder import Recorder
from groundstation.replay import Replay
from groundstation.snapshot import Snapshot, SupervisorState, SupervisorView, TrajectoryView, VehicleView


def _record(tmp_path: Path, n: int = 300, name: str = "r", dz_m: float = 0.0) -> Path:
    """``name``.csv: ``n`` rows at 50 Hz, p = (cos t, sin t, 1 + 0.1 t + dz_m), the CoM 5 cm below; armed, flying
    from row 50 (1 s), landing from row 250 (5 s); trajectory takeoff, goto from row 100 (2 s)."""
    rec = Recorder(tmp_path, formats=False)
    path = Path(rec.start(name))
    for k in range(n):
        t = 0.02 * k
        p = (math.cos(t), math.sin(t), 1.0 + 0.1 * t + dz_m)
        state = SupervisorState.ARMED if k < 50 else SupervisorState.FLYING if k < 250 else SupervisorState.LANDING
        rec.push(Snapshot(seq=k, t_s=500.0 + t, supervisor=SupervisorView(state=state),
                          vehicle=VehicleView(t, 0.001, p, (0.1, 0.0, 0.0),
                                              (math.cos(t / 2), 0.0, 0.0, math.sin(t / 2)), (0.0, 0.0, 1.0),
                                              (0.0, 0.0, t)),
                          com=FlightState((p[0], p[1], p[2] - 0.05), (0.1, 0.0, 0.0),
                                          ((1, 0, 0), (0, 1, 0), (0, 0, 1))),  # type: ignore[arg-type]
                          reference=Setpoint(p_m=(p[0], p[1], 1.0 + dz_m), yaw_rad=0.3),
                          trajectory=TrajectoryView("goto" if k >= 100 else "takeoff", t)))
    rec.stop()
    rec.wait(30.0)
    return path


def test_scrubbed_state_is_the_recorded_row(tmp_path: Path) -> None:
    rp = Replay.open(_record(tmp_path))
    assert rp.rows == 300 and rp.t0_s == pytest.approx(500.0) and rp.duration_s == pytest.approx(0.02 * 299)
    for t in (0.0, 1.0, 2.345, 5.0, 100.0, -3.0):
        s = rp.snapshot_at(t)
        k = min(299, max(0, math.floor(t / 0.02 + 1e-9)))
        tt = 0.02 * k
        assert s.seq == k and s.t_s == pytest.approx(500.0 + tt)
        assert s.vehicle is not None and s.vehicle.p_m == pytest.approx((math.cos(tt), math.sin(tt), 1.0 + 0.1 * tt))
        assert s.vehicle.q_wxyz == pytest.approx((math.cos(tt / 2), 0.0, 0.0, math.sin(tt / 2)))
        assert s.com is not None and s.com.p_m[2] == pytest.approx(1.0 + 0.1 * tt - 0.05)
        assert s.reference is not None and s.reference.p_m[2] == 1.0 and s.reference.yaw_rad == pytest.approx(0.3)
    assert rp.snapshot_at(1.5).supervisor.state is SupervisorState.FLYING
    texts = [(round(e.t_rel_s, 2), e.text) for e in rp.events]
    assert texts == [(1.0, "state: armed -> flying"), (2.0, "trajectory: takeoff -> goto"),
                     (5.0, "state: flying -> landing")]
    t, v = rp.series("p_com_z_m", 3.0, 1.0)
    assert t[0] == pytest.approx(2.0) and t[-1] == pytest.approx(3.0) and v[-1] == pytest.approx(1.0 + 0.3 - 0.05)


def test_a_recording_cut_by_a_crash_opens(tmp_path: Path) -> None:
    path = _record(tmp_path, 50)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 40])  # the last row cut in the middle
    rp = Replay.open(path)
    assert rp.partial_tail and rp.rows == 49


def test_the_fast_parser_reads_what_the_csv_module_reads(tmp_path: Path) -> None:
    path = _record(tmp_path, 120)
    a, b = Replay._open_fast(path), Replay._open_csv(path)
    assert a.header == b.header and a.rows == b.rows == 120
    for h in a.header:
        if h in ("supervisor_state", "failsafe", "vehicle_mode", "trajectory"):
            assert a._text[h] == b._text[h]
        else:
            assert a.column(h).tobytes() == b.column(h).tobytes(), h  # bit for bit, NaN included


def test_values_at_other_times_are_the_rows_at_or_before_and_nan_outside(tmp_path: Path) -> None:
    rp = Replay.open(_record(tmp_path, 100))  # 0 .. 1.98 s
    t = np.array([-0.5, 0.0, 0.011, 0.505, 1.97, 1.99, 3.0])
    v = rp.values_at("p_com_z_m", t)
    want = [math.nan, 0.95, 0.95, 0.95 + 0.1 * 0.5, 0.95 + 0.196, math.nan, math.nan]
    assert np.isnan(v[0]) and np.isnan(v[5]) and np.isnan(v[6])
    assert v[1:5] == pytest.approx(want[1:5], abs=1e-9)
    assert np.isnan(rp.values_at("no_such_column", t)).all() and not rp.has("no_such_column")
