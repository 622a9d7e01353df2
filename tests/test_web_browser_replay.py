"""Replay in a real browser (headless Chromium over the DevTools protocol): the operator opens the Replay tab,
opens a recording, the cursor is moved to a time, and the page shows the replayed instant (the REPLAY status,
the time, the recorded state), while the dashboard's scene vehicle and the plots' cursor sample equal the
recording at that time. Screenshots: ``artifacts/replay_*.png``. Skipped only when chromium is absent and
``CI`` is unset.

The cursor is moved server-side (``ReplayPanel.seek``, what the slider's callback calls): driving viser's
Mantine slider by synthetic pointer events is not reliable; the slider's value is checked in the page."""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest
from browser.cdp import Chromium, chromium_path
from test_replay import _record
from web_fixtures import FakeQueue, Source, flying_snapshot, settings

from web import dashboard

ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"

if chromium_path() is None and not os.environ.get("CI"):
    pytest.skip("chromium is not installed (apt-get install -y chromium); it runs in CI", allow_module_level=True)


def test_open_a_recording_and_scrub_it_in_the_browser(tmp_path: Path) -> None:
    _record(tmp_path)  # r.csv: 300 rows, 6 s; p = (cos t, sin t, 1 + 0.1 t); armed, flying from 1 s, landing from 5 s
    dash = dashboard.start(Source(flying_snapshot(seq=1)), FakeQueue(), settings(str(tmp_path)), port=0)
    browser: Chromium | None = None
    try:
        browser = Chromium.launch(dash.url)
        page = browser.first_page()
        assert page.wait_tab("Replay", 30.0), page.text()[:2000]
        assert page.wait_click("Open", 20.0), page.text()[:2000]
        assert page.wait_text("REPLAY r", 20.0), page.text()[:3000]
        assert page.wait_text("state: armed -> flying", 10.0)
        dash.replay.seek(2.5)
        t = 2.5
        assert page.wait_text("t = 2.50 s of 6.0 s", 20.0), page.text()[:3000]
        assert page.wait_text("state flying", 10.0)
        assert page.wait_js("Array.from(document.querySelectorAll('input')).some(e => e.value === '2.5')", 10.0)
        want = (math.cos(t), math.sin(t), 1.0 + 0.1 * t)
        assert tuple(dash.scene.vehicle.position) == pytest.approx(want, abs=1e-6)
        z_plot = dash.replay.plot_data()[2]
        assert float(z_plot[0][-1]) == pytest.approx(0.0, abs=1e-6)
        assert float(z_plot[1][-1]) == pytest.approx(want[2] - 0.05, abs=1e-5)
        page.screenshot(ARTIFACTS / "replay_scrubbed.png")
        assert page.wait_tab("Plots", 10.0)
        page.screenshot(ARTIFACTS / "replay_plots.png")
        dash.replay.seek(5.5)
        assert page.wait_text("state landing", 20.0)
        assert tuple(dash.scene.vehicle.position) == pytest.approx((math.cos(5.5), math.sin(5.5), 1.55), abs=1e-6)
    finally:
        if browser is not None:
            browser.close()
        dash.stop()
