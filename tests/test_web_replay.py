"""The dashboard's Replay tab (web/panels/replay.py) against a real viser server (no browser): open a recording,
scrub it, and the scene's vehicle, the status line and the plots show the recorded state at the cursor; play
advances the cursor; "Back to live" returns to the live snapshots. (A headless-Chromium test as for the live
dashboard is not written yet: docs/runtime.md.)"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from test_replay import _record
from web_fixtures import FakeQueue, Source, flying_snapshot, settings

from web import dashboard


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
