"""The dashboard's Replay tab (web/panels/replay.py) against a real viser server (no browser): open a recording,
scrub it, and the scene's vehicle, the status line and the plots show the recorded state at the cursor; play
advances the cursor; "Back to live" returns to the live snapshots; a compared recording gets its own (dashed)
series in every replay plot at the same time since its start; the events are marks on the time slider and the
previous / next / jump controls move the cursor to their rows. (In a browser: test_web_browser_replay.py.)"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from test_replay import _record
from web_fixtures import FakeQueue, Source, flying_snapshot, settings

from groundstation.snapshot import SupervisorState
from web import dashboard
from web.plots import PLOTS


def test_open_scrub_play_and_back_to_live(tmp_path: Path) -> None:
    _record(tmp_path)  # r.csv: 300 rows, 6 s, a circle p = (cos t, sin t, 1 + 0.1 t)
    live = flying_snapshot(seq=1, p=(0.3, -0.2, 1.1))
    dash = dashboard.start(Source(live), FakeQueue(), settings(str(tmp_path)), port=0)
    try:
        rp = dash.replay
        assert "r.csv" in rp.file.options
        assert rp.open_named("r.csv") == "" and rp.active
        assert "state: armed -> flying" in rp.timeline.content
        rp.seek(2.5)
        assert float(rp.time.value) == pytest.approx(2.5)
        snap = dash.update_once(0)
        t = 2.5
        assert snap.vehicle is not None
        want = (math.cos(t), math.sin(t), 1.0 + 0.1 * t)
        assert snap.vehicle.p_m == pytest.approx(want, abs=1e-9)
        node = dash.scene.vehicle  # the scene's vehicle node is where the recording had it at the cursor
        assert tuple(node.position) == pytest.approx(want, abs=1e-6)
        assert "REPLAY" in dash.status.content and "REPLAY r" in rp.info.content
        data = rp.plot_data()
        z_plot = data[2]  # "z: CoM vs reference": (t - cursor, z, z*)
        assert z_plot[0][-1] == pytest.approx(0.0, abs=1e-6)  # the plot's cursor: its right edge is the cursor
        assert float(z_plot[1][-1]) == pytest.approx(1.0 + 0.1 * t - 0.05, abs=1e-5)
        assert float(np.min(z_plot[0])) == pytest.approx(-2.5, abs=0.03)  # the window starts at the recording's start
        rp.speed.value = "4"
        rp.play.value = True
        rp.set_playing(True)
        t_end = time.monotonic() + 5.0
        while rp.cursor_s < 3.0 and time.monotonic() < t_end:
            dash.update_once(1)
            time.sleep(0.02)
        assert rp.cursor_s > 2.6  # play advanced it (bounded wait, no timing asserted)
        rp.close()
        snap = dash.update_once(0)
        assert not rp.active and snap is live and "REPLAY" not in dash.status.content
        assert tuple(dash.scene.vehicle.position) == pytest.approx((0.3, -0.2, 1.1), abs=1e-6)
    finally:
        dash.stop()


def test_a_missing_recording_is_a_clear_message(tmp_path: Path) -> None:
    dash = dashboard.start(Source(), FakeQueue(), settings(str(tmp_path)), port=0)
    try:
        assert dash.replay.open_named("nope.csv") == "no such recording" and not dash.replay.active
        assert "no recording named" in dash.replay.info.content
    finally:
        dash.stop()


def _z(t: float, dz: float = 0.0) -> float:
    """The recorded CoM z at the row at or before ``t`` (test_replay._record: 50 Hz, 1 + 0.1 t + dz - 0.05)."""
    k = math.floor(t / 0.02 + 1e-9)
    return 1.0 + 0.1 * 0.02 * k + dz - 0.05


def test_a_compared_recording_has_its_own_series_in_every_plot(tmp_path: Path) -> None:
    _record(tmp_path)  # A: r.csv, 6 s
    _record(tmp_path, 150, name="r2", dz_m=0.5)  # B: r2.csv, 3 s (0 .. 2.98), 0.5 m higher
    dash = dashboard.start(Source(flying_snapshot(seq=1)), FakeQueue(), settings(str(tmp_path)), port=0)
    try:
        rp = dash.replay
        assert rp.open_named("r.csv", "r2.csv") == "" and rp.other is not None
        assert "compared with r2" in rp.timeline.content
        rp.seek(2.5)
        snap = dash.update_once(0)
        assert snap.vehicle is not None and snap.vehicle.p_m[2] == pytest.approx(1.25, abs=1e-9)
        ghost = dash._compare_node  # B's vehicle at the same time since its start
        assert ghost.visible and tuple(ghost.position) == pytest.approx((math.cos(2.5), math.sin(2.5), 1.75), abs=1e-6)
        assert "B r2: state flying" in rp.info.content
        sent = rp.refresh_plots()
        for h, spec, data in zip(rp.plots.handles, PLOTS, sent, strict=True):
            assert len(data) == 1 + 2 * len(spec.columns) == len(h.series)  # t, A's series, B's series
            assert "dashed: r2" in str(h.title)
            assert all(len(d) == len(data[0]) for d in data)
        x, za, zra, zb, zrb = (np.asarray(d, np.float64) for d in sent[2])  # z: CoM vs reference
        assert x[-1] == pytest.approx(0.0, abs=1e-6)
        assert za[-1] == pytest.approx(_z(2.5), abs=1e-5) and zb[-1] == pytest.approx(_z(2.5, 0.5), abs=1e-5)
        assert zrb[-1] == pytest.approx(1.5, abs=1e-6) and zra[-1] == pytest.approx(1.0, abs=1e-6)
        # B at each of A's sample times is B's row at or before it: both at 50 Hz from their starts, B's row k is
        # A's row k, 0.5 m higher (over the whole window: B's series is not one held value)
        assert zb == pytest.approx(za + 0.5, abs=2e-5) and len(x) > 100
        handle_z = [np.asarray(d, np.float64) for d in rp.plots.handles[2].data]
        assert handle_z[3][-1] == pytest.approx(_z(2.5, 0.5), abs=1e-5)  # what the browser was sent
        assert dash.plots.folder.visible is False and dash._plots_note.visible  # one set of plots: the replay's
        rp.seek(4.0)  # B has ended (2.98 s): its series stop there, its ghost is hidden
        dash.update_once(0)
        assert not ghost.visible and "B r2: ended at 3.0 s" in rp.info.content
        x, za, _, zb, _ = (np.asarray(d, np.float64) for d in rp.refresh_plots()[2])
        assert za[-1] == pytest.approx(_z(4.0), abs=1e-5)
        t_abs = 4.0 + x
        assert np.isnan(zb[t_abs > 2.99]).all() and np.isfinite(zb[t_abs < 2.97]).all()
        rp.close()
        dash.update_once(0)
        assert dash.plots.folder.visible and not dash._plots_note.visible
    finally:
        dash.stop()


def test_without_a_compared_recording_its_series_are_gaps(tmp_path: Path) -> None:
    _record(tmp_path)
    dash = dashboard.start(Source(), FakeQueue(), settings(str(tmp_path)), port=0)
    try:
        rp = dash.replay
        assert rp.open_named("r.csv") == ""
        rp.seek(3.0)
        sent = rp.refresh_plots()
        assert np.isnan(np.asarray(sent[2][3])).all() and "dashed" not in str(rp.plots.handles[2].title)
        assert dash.replay.open_named("r.csv", "nope.csv") == "no such recording to compare with"
    finally:
        dash.stop()


def test_the_events_are_marks_on_the_slider_and_the_cursor_jumps_to_them(tmp_path: Path) -> None:
    _record(tmp_path)  # events: 1 s armed -> flying, 2 s takeoff -> goto, 5 s flying -> landing
    dash = dashboard.start(Source(), FakeQueue(), settings(str(tmp_path)), port=0)
    try:
        rp = dash.replay
        assert rp.open_named("r.csv") == ""
        marks = rp.time._marks
        assert marks is not None
        at = [(round(m.value, 2), m.label) for m in marks]
        assert at[0] == (0.0, "0 s") and at[-1] == (5.98, "6.0 s")
        assert [v for v, _ in at[1:-1]] == [1.0, 2.0, 5.0]
        assert [lab for _, lab in at[1:-1]] == ["flying", "goto", "landing"]
        assert rp.step_event(+1) == pytest.approx(1.0)
        assert rp.current()[0].supervisor.state is SupervisorState.FLYING  # the event's own row, not the one before
        assert rp.step_event(+1) == pytest.approx(2.0)
        assert rp.current()[0].trajectory.name == "goto"
        assert rp.step_event(-1) == pytest.approx(1.0)
        assert rp.step_event(-1) is None and rp.cursor_s == pytest.approx(1.0)  # nothing earlier: stays
        landing = [o for o in rp.jump.options if "landing" in o]
        assert len(landing) == 1
        rp.jump.value = landing[0]  # as the browser's choice does (the callback runs)
        assert rp.cursor_s == pytest.approx(5.0) and rp.current()[0].supervisor.state is SupervisorState.LANDING
        assert rp.jump.value == "(jump to an event)"
        assert float(rp.time.value) == pytest.approx(5.0)
        rp.close()
        assert rp.time._marks is None
    finally:
        dash.stop()


def test_the_slider_does_not_round_the_cursor_and_slow_play_advances(tmp_path: Path) -> None:
    _record(tmp_path)
    dash = dashboard.start(Source(), FakeQueue(), settings(str(tmp_path)), port=0)
    try:
        rp = dash.replay
        assert rp.open_named("r.csv") == ""
        rp.seek(2.345)
        assert rp.cursor_s == 2.345 and float(rp.time.value) == pytest.approx(2.35, abs=0.006)  # shown to 0.01 s
        rp.time.value = 3.1  # a value from the browser (not the echo): taken
        assert rp.cursor_s == pytest.approx(3.1)
        rp.seek(0.0)
        rp.speed.value = "0.25"
        rp.set_playing(True)
        t_end = time.monotonic() + 10.0
        while rp.cursor_s < 0.05 and time.monotonic() < t_end:  # small steps: each far below 0.005 s
            dash.update_once(1)
            time.sleep(0.002)
        assert rp.cursor_s >= 0.05  # the rounded echo of each step used to put the cursor back: play stalled
    finally:
        dash.stop()


def test_slider_marks_leave_crowded_labels_out_and_cap_the_count() -> None:
    from groundstation.replay import ReplayEvent
    from web.panels.replay import MAX_MARKS, slider_marks

    ev = (ReplayEvent(10.0, "state: armed -> flying"), ReplayEvent(11.0, "failsafe: none -> link_lost"),
          ReplayEvent(50.0, "state: flying -> landing_and_disarming"), ReplayEvent(95.0, "state: landing -> landed"))
    marks = slider_marks(ev, 100.0)
    assert [(m.value, m.label) for m in marks] == [(0.0, "0 s"), (10.0, None), (11.0, None), (50.0, "landing_an"),
                                                   (95.0, None), (100.0, "100.0 s")]
    many = tuple(ReplayEvent(0.01 * k, f"state: a -> b{k}") for k in range(1000))
    assert len(slider_marks(many, 10.0)) == MAX_MARKS + 2
