"""Recorder: header with units, rows match snapshots, periodic flush, summary + plot, disk errors, no blocking."""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import pytest

from controllers.types import ControlOutput, FlightState, Setpoint
from groundstation.interfaces import LinkStatus, RateThrustCommand
from groundstation.recorder import HEADER, Recorder, summarize
from groundstation.snapshot import Snapshot, SupervisorState, SupervisorView

_I = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
_UNITLESS = {"tick", "supervisor_state", "failsafe", "q_vehicle_w", "q_vehicle_x", "q_vehicle_y", "q_vehicle_z",
             "V2", "V3", "gripper_closed", "link_connected", "vehicle_armed", "vehicle_mode", "trajectory"}
_UNITS = ("_s", "_m", "_m_s", "_m_s2", "_m_s3", "_rad", "_rad_s", "_N", "_us", "_kg", "_V", "_Hz", "_1")


def snap(k: int, err_z: float = 0.0) -> Snapshot:
    t = 0.01 * k
    ref = Setpoint(p_m=(0.0, 0.0, 1.0))
    out = ControlOutput(9.81, 14.1, (0.0, 0.0, 1.0), (0.0, 0.0, 9.81), (0.0, 0.0, 0.0), (0.1, -0.2, 0.3),
                        (0.0, 0.0, err_z), (0.0, 0.0, 0.0), 0.0, 0.0, (0.0, 0.0, 0.4), (0.0, 0.0, 0.0))
    return Snapshot(seq=k, t_s=t, supervisor=SupervisorView(state=SupervisorState.FLYING),
                    com=FlightState((0.0, 0.0, 1.0 + err_z), (0.0, 0.0, 0.0), _I), reference=ref, control=out,
                    command=RateThrustCommand((0.1, -0.2, 0.3), 14.1),
                    link=LinkStatus(connected=True, armed=True, last_pwm_us=(1500, 1500, 1400, 1500, 0, 0, 0, 0)))


def test_header_names_every_column_with_a_unit() -> None:
    assert len(HEADER) >= 33 and len(set(HEADER)) == len(HEADER)
    for name in HEADER:
        assert name in _UNITLESS or name.endswith(_UNITS), name
    for needed in ("p_ref_x_m", "p_com_z_m", "p_eef_x_m", "thrust_cmd_N", "rates_cmd_b_flu_x_rad_s",
                   "pwm_ch3_us", "delta_hat_z_m_s2", "supervisor_state"):
        assert needed in HEADER


def test_rows_summary_and_plot(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    path = Path(rec.start("flight1"))
    errs = [0.1 * math.sin(0.05 * k) for k in range(300)]
    for k, e in enumerate(errs):
        rec.push(snap(k, e))
    rec.stop()
    rec.wait()
    st = rec.status()
    assert not st.recording and st.rows == 300 and st.error == "" and st.dropped_rows == 0
    with open(path) as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == HEADER and len(rows) == 301
    col = {n: i for i, n in enumerate(HEADER)}
    assert float(rows[11][col["p_com_z_m"]]) == pytest.approx(1.0 + errs[10], abs=1e-6)
    assert rows[11][col["supervisor_state"]] == "flying"
    assert rows[11][col["pwm_ch3_us"]] == "1400"
    assert rows[11][col["p_eef_x_m"]] == "nan"  # no arm: not available
    summary = json.loads((tmp_path / "flight1.summary.json").read_text())
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    assert summary["error_z"]["rms_m"] == pytest.approx(rms, rel=1e-4)
    assert summary["error_z"]["max_m"] == pytest.approx(max(abs(e) for e in errs), rel=1e-4)
    assert summary["error_x"]["max_m"] == 0.0
    png = tmp_path / "flight1.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert rec.list() == [path]
    assert rec.path_of("flight1.png") == png and rec.path_of("../etc/passwd") is None


def test_flushes_within_a_second_while_recording(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    path = Path(rec.start("live"))
    for k in range(20):
        rec.push(snap(k))
    deadline = time.monotonic() + 10.0
    lines = 0
    while time.monotonic() < deadline:  # bounded wait: the writer flushes at least every second
        lines = len(path.read_text().splitlines())
        if lines == 21:
            break
        time.sleep(0.1)
    assert lines == 21  # header + 20 rows on disk before stop
    rec.stop()
    rec.wait()


def test_push_never_blocks_and_counts_drops(tmp_path: Path) -> None:
    rec = Recorder(tmp_path, queue_size=4)
    rec.start("tiny")
    s = snap(0)
    for _ in range(5000):
        rec.push(s)  # the writer cannot keep up with this burst: rows are dropped, never blocking
    rec.stop()
    rec.wait()
    st = rec.status()
    assert st.rows + st.dropped_rows == 5000 and st.dropped_rows > 0


def test_disk_error_stops_recording_with_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import groundstation.recorder as recmod

    rec = Recorder(tmp_path)
    rec.start("full")
    real = recmod.format_values
    calls = {"n": 0}

    def failing(values: list[object]) -> list[str]:
        calls["n"] += 1
        if calls["n"] > 10:
            raise OSError(28, "No space left on device")
        return real(values)

    monkeypatch.setattr(recmod, "format_values", failing)
    for k in range(50):
        rec.push(snap(k))
    deadline = time.monotonic() + 10.0
    while rec.status().recording and time.monotonic() < deadline:
        time.sleep(0.05)
    st = rec.status()
    assert not st.recording and "No space left" in st.error and st.rows == 10
    rec.push(snap(99))  # further pushes are ignored, not raised
    rec.stop()


def test_bad_names_refused(tmp_path: Path) -> None:
    rec = Recorder(tmp_path)
    with pytest.raises(ValueError, match="name"):
        rec.start("../escape")
    rec.start("ok")
    with pytest.raises(ValueError, match="already"):
        rec.start("ok2")
    rec.stop()
    rec.wait()
    with pytest.raises(ValueError, match="exists"):
        rec.start("ok")


def test_summarize_empty() -> None:
    s = summarize([], [], [])
    assert s.rows == 0 and math.isnan(s.norm.rms_m)


def test_plot_trace_is_bounded_and_evenly_spaced() -> None:
    from groundstation.recorder import PlotTrace

    tr = PlotTrace(max_points=1000)
    n = 200_000  # ~17 min at 200 Hz
    for k in range(n):
        tr.add(0.005 * k, (float(k), 0.0, 1.0), (float(k), 0.0, 1.0 + 1e-3))
    t, p, r = tr.series()
    assert 500 <= len(tr) <= 1000 and len(t) == len(p) == len(r) == len(tr)
    steps = {round(b - a, 9) for a, b in zip(t, t[1:], strict=False)}
    assert len(steps) == 1  # one stride throughout
    stride = steps.pop() / 0.005
    assert t[0] == 0.0 and t[-1] >= 0.005 * (n - stride)  # spans the whole recording
    assert all(pk[0] == round(tk / 0.005) for pk, tk in zip(p, t, strict=True))  # columns stay aligned
    assert r[0] == (0.0, 0.0, 1.0 + 1e-3)


def test_error_accumulator_matches_the_direct_formula() -> None:
    from groundstation.recorder import ErrorAccumulator

    ps = [(0.01 * math.sin(k), -0.02 * math.cos(0.5 * k), 0.003 * k) for k in range(50)]
    rs = [(0.0, 0.0, 0.0)] * 50
    acc = ErrorAccumulator()
    for a, b in zip(ps, rs, strict=True):
        acc.add(a, b)
    s = acc.summary(50, 1.0)
    norms = [math.sqrt(x * x + y * y + z * z) for x, y, z in ps]
    assert s.rows_with_reference == 50
    assert s.y.rms_m == pytest.approx(math.sqrt(sum(p[1] ** 2 for p in ps) / 50), rel=1e-12)
    assert s.norm.max_m == pytest.approx(max(norms), rel=1e-12)
    acc.add((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert math.isnan(acc.summary(51, 1.0).x.max_m)  # a NaN error is not hidden by max()


def test_floats_read_back_exactly_even_on_a_long_uptime_clock(tmp_path: Path) -> None:
    """``t_s`` is the monotonic clock: after a day's uptime a fixed 10 significant digits kept only 100 us of it
    (and 10 us after a few hours), so 100 Hz tick periods read back quantized. Every float must read back as the
    same double; NaN stays NaN."""
    from dataclasses import replace

    rec = Recorder(tmp_path)
    path = Path(rec.start("uptime"))
    t0 = 86_400.0 + 1.0 / 3.0  # a day of uptime, and a value no decimal writes exactly
    stamps = [t0 + k * 0.0100007 for k in range(50)]
    for k, t in enumerate(stamps):
        rec.push(replace(snap(k, 1e-7 * k), t_s=t))
    rec.stop()
    rec.wait()
    with open(path) as fh:
        rows = list(csv.reader(fh))[1:]
    col = {n: i for i, n in enumerate(HEADER)}
    assert [float(r[col["t_s"]]) for r in rows] == stamps  # exact, not approx
    assert [float(r[col["p_com_z_m"]]) for r in rows] == [1.0 + 1e-7 * k for k in range(50)]
    assert all(math.isnan(float(r[col["p_eef_x_m"]])) for r in rows)  # no end effector in these snapshots
