"""groundstation/procstat.py: the hypervisor's steal time, read from /proc/stat; unknown is None, never a guess."""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest

from groundstation import procstat


def test_steal_is_read_from_the_cpu_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "stat"
    hz = os.sysconf("SC_CLK_TCK")
    f.write_text(f"cpu  100 0 50 1000 0 0 0 {3 * hz} 0 0\ncpu0 1 2 3 4 5 6 7 8 0 0\n")
    monkeypatch.setattr(procstat, "PROC_STAT", str(f))
    assert procstat.steal_s() == pytest.approx(3.0)


@pytest.mark.parametrize("text", ["", "intr 1 2 3\n", "cpu 1 2 3\n", "cpu 1 2 3 4 5 6 7 x\n"])
def test_unreadable_or_short_lines_are_unknown(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, text: str) -> None:
    f = tmp_path / "stat"
    f.write_text(text)
    monkeypatch.setattr(procstat, "PROC_STAT", str(f))
    assert procstat.steal_s() is None
    assert procstat.StealMeter().share() is None
    assert math.isnan(procstat.StealMeter().pct())
    monkeypatch.setattr(procstat, "PROC_STAT", str(tmp_path / "missing"))
    assert procstat.steal_s() is None


def test_meter_share_is_stolen_seconds_per_wall_second_per_cpu(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "stat"
    hz = os.sysconf("SC_CLK_TCK")
    f.write_text(f"cpu  1 0 0 0 0 0 0 {hz} 0 0\n")
    monkeypatch.setattr(procstat, "PROC_STAT", str(f))
    clock = iter([10.0, 12.0])
    meter = procstat.StealMeter(clock=lambda: next(clock))
    f.write_text(f"cpu  1 0 0 0 0 0 0 {hz + 2 * hz} 0 0\n")  # 2 s stolen in 2 s of wall
    monkeypatch.setattr(procstat.os, "cpu_count", lambda: 2)
    assert meter.share() == pytest.approx(2.0 / 2.0 / 2)


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="Linux only")
def test_this_machine_reports_a_non_negative_share() -> None:
    s = procstat.steal_s()
    assert s is not None and s >= 0.0
    share = procstat.StealMeter().share()
    assert share is not None and share >= 0.0
