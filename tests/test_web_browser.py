"""The dashboard in a real browser (headless Debian Chromium over the DevTools protocol) against the
fake vehicle (``SimVehicle`` in real time, MAVLink + MCP1 over loopback, the real control loop).

It checks that the status bar shows the link connected, clicks Arm, Takeoff, the §11.1 preset +
Preview + Send trajectory, then Land, and sees the state change in the page (and in the loop's
snapshot) each time. A second browser page must show the same state. Screenshots go to ``artifacts/``
(gitignored). Skipped only when chromium is absent and ``CI`` is unset; in CI it runs.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from browser.cdp import Chromium, chromium_path
from browser.runtime_thread import LockstepSim, RuntimeThread

from groundstation.snapshot import SupervisorState
from web import dashboard

ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"

if chromium_path() is None and not os.environ.get("CI"):
    pytest.skip("chromium is not installed (apt-get install -y chromium); it runs in CI", allow_module_level=True)


def _why(page: object, rth: RuntimeThread, dash: dashboard.Dashboard) -> str:
    notes = [f"{n.title}: {n.body}" for n in list(dash.notifier.sent)[-6:]]
    return f"supervisor {rth.latest().supervisor}; notifications {notes}"


def test_operator_flies_the_fake_vehicle_from_the_browser(tmp_path: Path) -> None:
    sim = LockstepSim(str(tmp_path))
    settings = sim.settings
    browser: Chromium | None = None
    try:
        with RuntimeThread(sim.make_runtime) as rth:
            rt = rth.runtime
            assert rt is not None
            sim.start()
            dash = dashboard.start(rt.loop, rt.commands, settings)
            try:
                browser = Chromium.launch(dash.url)
                page = browser.first_page()
                assert page.wait_text("link connected", 30.0), page.text()[:2000]
                assert rth.wait_for(lambda s: s.supervisor.state is SupervisorState.READY, 30.0), \
                    rth.latest().supervisor
                assert page.wait_text("state ready", 10.0)

                assert page.wait_click("Arm")
                assert page.wait_text("state armed", 15.0), _why(page, rth, dash)
                assert rth.wait_for(lambda s: s.link.armed, 10.0)


                assert page.wait_click("Takeoff")
                assert page.wait_text("state flying", 15.0), _why(page, rth, dash)
                assert rth.wait_for(lambda s: s.com is not None and s.com.p_m[2] > 0.6, 20.0), rth.latest().com
                second = browser.new_page(dash.url)  # another operator's browser sees the same state
                assert second.wait_text("state flying", 30.0)
                assert dash.stats().clients == 2
                browser.close_page(second)  # one page renders from here on (WebGL in software is slow)
                shot = page.screenshot(ARTIFACTS / "dashboard_flying.png")
                assert shot.stat().st_size > 10_000

                assert page.wait_tab("Trajectory")
                assert page.wait_click("§11.1 preset")
                assert page.wait_click("Preview")
                assert page.wait_text("preview thesis_sequence", 10.0), page.text()[:3000]
                assert page.wait_click("Send trajectory")
                assert page.wait_text("active: thesis_sequence", 10.0), _why(page, rth, dash)
                assert rth.latest().trajectory.name == "thesis_sequence"
                # climbing towards the first §11.1 point (0, 0, 2)
                assert rth.wait_for(lambda s: s.com is not None and s.com.p_m[2] > 1.2, 20.0), rth.latest().com
                page.screenshot(ARTIFACTS / "dashboard_trajectory.png")

                assert page.wait_tab("Vehicle")
                assert page.wait_click("Land")
                # the loop's answer reaches this page ("land: landing"); in lockstep the landing itself may be over
                # before the 5 Hz status bar shows it, so the page must then show the state after touchdown
                assert page.wait_text("landing", 15.0), _why(page, rth, dash)
                down = (SupervisorState.LANDED, SupervisorState.READY, SupervisorState.CONNECTED)
                assert rth.wait_for(lambda s: s.supervisor.state in down, 60.0), rth.latest().supervisor
                final = rth.latest().supervisor.state.value
                assert page.wait_text(f"state {final}", 15.0) or page.wait_text("state ready", 15.0)
                page.screenshot(ARTIFACTS / "dashboard_landed.png")
                assert dash.stats().errors == 0
                assert rth.latest().supervisor.failsafe.value == "none"
            finally:
                if browser is not None:
                    browser.close()
                dash.stop()
    finally:
        sim.stop()
