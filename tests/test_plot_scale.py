"""Plot axes on small ranges (issue 18 item 3: the dashboard's plots and the recorder's PNGs read "0 0 0 0")."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from groundstation.plot_scale import MIN_SPAN, display_scale
from groundstation.recorder import plot
from groundstation.snapshot import Snapshot


def browser_ticks(lo: float, hi: float, n: int = 4) -> list[str]:
    """Tick labels as a browser's default number format writes them (uPlot: at most 3 decimals)."""
    return [f"{round(lo + (hi - lo) * k / (n - 1), 3):g}" for k in range(n)]


def test_small_ranges_get_an_offset_and_a_unit_that_make_the_ticks_distinct() -> None:
    z = [1.5 + 1e-5 * math.sin(0.1 * k) for k in range(100)]
    assert len(set(browser_ticks(min(z), max(z)))) == 1  # as it was: "1.5 1.5 1.5 1.5"
    sc = display_scale(z, "m", "z")
    shown = [sc.apply(v) for v in z]
    assert max(shown) - min(shown) >= MIN_SPAN and len(set(browser_ticks(min(shown), max(shown)))) == 4
    assert sc.unit == "um" and sc.offset == pytest.approx(1.5) and sc.note.startswith("z - 1.5")
    e = [2e-4 * math.cos(0.1 * k) for k in range(100)]
    assert browser_ticks(min(e), max(e)) == ["-0", "-0", "0", "0"]  # the "0 0 0 0" of the issue
    sc = display_scale(e, "m", "e")
    assert sc.offset == 0.0 and sc.unit == "mm" and sc.note == "e in mm"
    assert display_scale([0.0, 1.0], "m").note == ""  # a normal range is left alone
    assert display_scale([math.nan, math.inf], "m").note == ""


def test_dashboard_plot_data_on_a_small_range(tmp_path: Path) -> None:
    pytest.importorskip("viser")
    from controllers.types import FlightState, Setpoint
    from web.plots import PLOTS, PlotHistory, plot_data_scaled

    h = PlotHistory(200)
    for k in range(100):
        p = (1e-4 * math.sin(0.2 * k), 0.0, 1.5 + 1e-5 * math.sin(0.2 * k))
        h.add(Snapshot(seq=k, t_s=0.01 * k, com=FlightState(p, (0.0, 0.0, 0.0), ((1, 0, 0), (0, 1, 0), (0, 0, 1))),
                       reference=Setpoint(p_m=(0.0, 0.0, 1.5))))
    for spec in PLOTS[:3]:
        data, title = plot_data_scaled(h, spec)
        ys = np.concatenate(data[1:])
        ys = ys[np.isfinite(ys)]
        if spec.title.startswith("y"):  # flat: left alone
            assert title == spec.title
            continue
        assert "shown:" in title and len(set(browser_ticks(float(ys.min()), float(ys.max())))) == 4, title
    _, title = plot_data_scaled(h, PLOTS[2])
    assert "z - 1.5" in title and "um" in title


def test_recorder_png_axes_on_a_small_range(tmp_path: Path) -> None:
    t = [0.01 * k for k in range(500)]
    p = [(1e-4 * math.sin(x), 0.5 + 2e-5 * math.cos(x), 1.5 + 1e-5 * math.sin(x)) for x in t]
    r = [(0.0, 0.5, 1.5)] * len(t)
    fig = plot(tmp_path / "f.png", t, p, r, "small")
    fig.canvas.draw()
    for ax, name in zip(fig.axes, "xyz", strict=True):
        labels = [lab.get_text() for lab in ax.get_yticklabels()]
        assert len(set(labels)) == len(labels) >= 3, labels
        assert ax.yaxis.get_offset_text().get_text() == ""  # no "1e-5+1.5" offset notation
        assert ax.get_ylabel().startswith(name) and ("mm" in ax.get_ylabel() or "um" in ax.get_ylabel())
    assert "z - 1.5" in fig.axes[2].get_ylabel()
    assert (tmp_path / "f.png").stat().st_size > 1000
