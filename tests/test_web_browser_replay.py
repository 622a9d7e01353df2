"""Replay in a real browser (headless Chromium over the DevTools protocol), driven as an operator does: the Replay
tab, a recording and one to compare with chosen in the page's lists, Open; then the cursor is moved FROM THE PAGE:
dragging the time slider with the mouse (trusted input events: ``Input.dispatchMouseEvent``), the arrow keys on
its thumb, a time typed into the number box beside it, and the "next event" button. After each move the page's
slider value is the server's cursor, the page shows the instant ("t = ... s", the recorded state), the
dashboard's scene vehicle is where the CSV (read here with the csv module) has it at that time, the compared
recording's ghost (and the end of its flown path) is where ITS CSV has it, and the replay plots' cursor (their
right edge, t = 0) holds both recordings' values at that time. The events are marks on the slider (their labels
are read from the page).
Screenshots: ``artifacts/replay_{dragged,typed,compare_plots}.png``. Skipped only when chromium is absent and
``CI`` is unset."""

from __future__ import annotations

import csv
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest
from browser.cdp import Chromium, Page, chromium_path
from test_replay import _record
from web_fixtures import FakeQueue, Source, flying_snapshot, settings

from web import dashboard

ARTIFACTS = Path(__file__).resolve().parent.parent / "artifacts"

if chromium_path() is None and not os.environ.get("CI"):
    pytest.skip("chromium is not installed (apt-get install -y chromium); it runs in CI", allow_module_level=True)


def _csv_rows(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(t since the first row, p_vehicle xyz) straight from the CSV (not through groundstation.replay)."""
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    t = np.array([float(r["t_s"]) for r in rows])
    p = np.array([[float(r[f"p_vehicle_{a}_m"]) for a in "xyz"] for r in rows])
    return t - t[0], p


def _at(rows: tuple[np.ndarray, np.ndarray], t: float) -> tuple[float, float, float]:
    """The recorded vehicle position at ``t``: the last row at or before it."""
    tr, p = rows
    k = max(0, int(np.searchsorted(tr, t, side="right")) - 1)
    return float(p[k, 0]), float(p[k, 1]), float(p[k, 2])


def _slider_js(uuid: str) -> str:
    return f"document.getElementById({json.dumps(uuid)})"


def _page_value(page: Page, uuid: str) -> float:
    return float(page.eval(f"{_slider_js(uuid)}.querySelector('[role=slider]').getAttribute('aria-valuenow')"))


def _rect(page: Page, js_element: str) -> dict[str, float]:
    r = page.eval(f"(() => {{ const e = {js_element}; e.scrollIntoView({{block: 'center'}}); "
                  f"const b = e.getBoundingClientRect(); return {{x: b.x, y: b.y, w: b.width, h: b.height}}; }})()")
    assert r is not None
    return {k: float(v) for k, v in r.items()}


def _mouse(page: Page, kind: str, x: float, y: float, buttons: int = 1) -> None:
    page.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", buttons=buttons, clickCount=1)


def _click_at(page: Page, js_element: str) -> None:
    r = _rect(page, js_element)
    x, y = r["x"] + r["w"] / 2, r["y"] + r["h"] / 2
    _mouse(page, "mousePressed", x, y)
    _mouse(page, "mouseReleased", x, y, 0)


def _choose(page: Page, uuid: str, option: str) -> None:
    """Pick ``option`` in a viser dropdown (a Mantine Select) with the mouse: open it, click the option."""
    opt = (f"Array.from(document.querySelectorAll('[role=option]')).find(e => e.innerText.trim() === "
           f"{json.dumps(option)} && e.offsetParent !== null)")
    end = time.monotonic() + 30.0
    while time.monotonic() < end:  # the page may still be laying out (a notification sliding in): click again
        _click_at(page, f"document.getElementById({json.dumps(uuid)})")
        if page.wait_js(f"!!({opt})", 2.0):
            _click_at(page, opt)
            return
        _click_at(page, "document.body")  # close a list opened meanwhile
    raise AssertionError(f"no option {option!r} in the list: {page.text()[:2000]}")


def _settled(dash: dashboard.Dashboard, page: Page, uuid: str, timeout_s: float = 20.0) -> float:
    """Wait until the server's cursor is the page's slider value (the browser's message arrived); that value."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        v = _page_value(page, uuid)
        if abs(dash.replay.cursor_s - v) < 1e-9:
            time.sleep(0.3)  # a drag's last message may still be on its way: the value must hold
            if abs(dash.replay.cursor_s - _page_value(page, uuid)) < 1e-9:
                return dash.replay.cursor_s
        time.sleep(0.05)
    raise AssertionError(f"page slider {_page_value(page, uuid)} != server cursor {dash.replay.cursor_s}")


def _check_instant(dash: dashboard.Dashboard, page: Page, t: float, a_rows: tuple[np.ndarray, np.ndarray],
                   b_rows: tuple[np.ndarray, np.ndarray]) -> None:
    """At cursor ``t``: the page's text, the scene's vehicle and ghost, and the plots' cursor equal the CSVs."""
    rp = dash.replay
    assert rp.replay is not None
    shown = float(a_rows[0][max(0, int(np.searchsorted(a_rows[0], t, side="right")) - 1)])
    assert page.wait_text(f"t = {shown:.2f} s of 6.0 s", 20.0), page.text()[:3000]
    want = _at(a_rows, t)
    end = time.monotonic() + 10.0  # the update thread draws the cursor at its next update
    while tuple(dash.scene.vehicle.position) != pytest.approx(want, abs=1e-6) and time.monotonic() < end:
        time.sleep(0.05)
    assert tuple(dash.scene.vehicle.position) == pytest.approx(want, abs=1e-6)
    ghost = dash._compare_node
    if t <= float(b_rows[0][-1]):
        assert ghost.visible and tuple(ghost.position) == pytest.approx(_at(b_rows, t), abs=1e-6)
    while time.monotonic() < end:  # the plots redraw every 3rd update (a browser is connected)
        x, za = (np.asarray(d, np.float64) for d in rp.plots.handles[2].data[:2])
        if abs(float(za[-1]) - (want[2] - 0.05)) < 1e-5:
            break
        time.sleep(0.05)
    x, za, _, zb, _ = (np.asarray(d, np.float64) for d in rp.plots.handles[2].data)  # what the browser was sent
    assert float(x[-1]) == pytest.approx(0.0, abs=1e-6)  # the plot's cursor: its right edge
    assert float(za[-1]) == pytest.approx(want[2] - 0.05, abs=1e-5)  # A's CoM z at the cursor
    if t <= float(b_rows[0][-1]):
        assert float(zb[-1]) == pytest.approx(_at(b_rows, t)[2] - 0.05, abs=1e-5)  # B's, dashed, same time


def test_open_a_recording_and_scrub_it_from_the_browser(tmp_path: Path) -> None:
    # A: r.csv, 300 rows, 6 s; p = (cos t, sin t, 1 + 0.1 t); armed, flying from 1 s, goto from 2 s, landing from 5 s
    a_rows = _csv_rows(_record(tmp_path))
    b_rows = _csv_rows(_record(tmp_path, 150, name="r2", dz_m=0.5))  # B: r2.csv, 3 s, 0.5 m higher
    dash = dashboard.start(Source(flying_snapshot(seq=1)), FakeQueue(), settings(str(tmp_path)), port=0)
    browser: Chromium | None = None
    rp = dash.replay
    slider = rp.time._impl.uuid
    try:
        browser = Chromium.launch(dash.url)
        page = browser.first_page()
        assert page.wait_tab("Replay", 30.0), page.text()[:2000]
        _choose(page, rp.compare._impl.uuid, "r2.csv")
        assert page.wait_js(f"document.getElementById({json.dumps(rp.compare._impl.uuid)}).value === 'r2.csv'", 10.0)
        assert page.wait_click("Open", 20.0), page.text()[:2000]
        assert page.wait_text("REPLAY r", 20.0), page.text()[:3000]
        assert page.wait_text("compared with r2", 10.0) and rp.other is not None and rp.other.name == "r2"
        labels = page.eval(f"Array.from({_slider_js(slider)}.querySelectorAll('.mantine-Slider-markLabel'))"
                           ".map(e => e.innerText)")
        assert labels == ["0 s", "flying", "goto", "landing", "6.0 s"]  # the events, on the slider
        assert page.eval(f"{_slider_js(slider)}.querySelectorAll('.mantine-Slider-mark').length") == 5

        # 1. drag the slider with the mouse from 10 % to 40 % of its track
        r = _rect(page, f"{_slider_js(slider)}.querySelector('.mantine-Slider-track')")
        y = r["y"] + r["h"] / 2
        _mouse(page, "mousePressed", r["x"] + 0.1 * r["w"], y)
        for f in (0.2, 0.3, 0.4):
            _mouse(page, "mouseMoved", r["x"] + f * r["w"], y)
            time.sleep(0.05)
        _mouse(page, "mouseReleased", r["x"] + 0.4 * r["w"], y, 0)
        t = _settled(dash, page, slider)
        assert t == pytest.approx(0.4 * rp.replay.duration_s, abs=0.15)  # where the mouse let go (pixel steps)
        _check_instant(dash, page, t, a_rows, b_rows)
        assert page.wait_text("state flying", 10.0)
        page.screenshot(ARTIFACTS / "replay_dragged.png")

        # 2. the arrow keys on the slider's thumb: 5 steps of 0.01 s
        page.eval(f"{_slider_js(slider)}.querySelector('[role=slider]').focus()")
        for _ in range(5):
            for kind in ("keyDown", "keyUp"):
                page.call("Input.dispatchKeyEvent", type=kind, key="ArrowRight", code="ArrowRight",
                          windowsVirtualKeyCode=39)
        t2 = _settled(dash, page, slider)
        assert t2 == pytest.approx(t + 0.05, abs=1e-6)
        _check_instant(dash, page, t2, a_rows, b_rows)

        # 3. a time typed into the number box beside the slider
        box = f"{_slider_js(slider)}.parentElement.querySelector('input:not([type=hidden])')"
        assert page.eval(f"(() => {{ const b = {box}; b.focus(); b.select(); "
                         f"return document.activeElement === b; }})()")
        page.call("Input.insertText", text="2.5")
        t3 = _settled(dash, page, slider)
        assert t3 == pytest.approx(2.5, abs=1e-9)
        _check_instant(dash, page, 2.5, a_rows, b_rows)
        assert page.wait_text("state flying", 10.0) and page.wait_text("B r2: state flying", 10.0)
        bx, by, bz = _at(b_rows, 2.5)
        want_b = (bx, by, bz - 0.05)  # B's flown path (its CoM) ends at B's CoM at the cursor
        end = time.monotonic() + 10.0
        while time.monotonic() < end and not (
                dash._compare_path.visible
                and tuple(np.asarray(dash._compare_path.points)[-1, 1]) == pytest.approx(want_b, abs=1e-5)):
            time.sleep(0.05)
        assert dash._compare_path.visible
        assert tuple(np.asarray(dash._compare_path.points)[-1, 1]) == pytest.approx(want_b, abs=1e-5)
        page.screenshot(ARTIFACTS / "replay_typed.png")

        # 4. the "next event" button: the cursor goes to the landing's row (5 s); B has ended (3 s)
        assert page.wait_click("next event ▶", 10.0)
        assert page.wait_text("state landing", 20.0), page.text()[:3000]
        t4 = _settled(dash, page, slider)
        assert t4 == pytest.approx(5.0, abs=1e-9)
        _check_instant(dash, page, t4, a_rows, b_rows)
        assert page.wait_text("B r2: ended at 3.0 s", 10.0) and not dash._compare_node.visible
        assert tuple(dash.scene.vehicle.position) == pytest.approx((math.cos(5.0), math.sin(5.0), 1.5), abs=1e-6)

        # the plots at the cursor, A solid and B dashed, beside the slider
        page.eval("(() => { const e = Array.from(document.querySelectorAll('canvas')).find(c => "
                  "c.closest('.u-wrap')); if (e) e.scrollIntoView({block: 'start'}); })()")
        rp.seek(2.5)
        _check_instant(dash, page, 2.5, a_rows, b_rows)
        page.screenshot(ARTIFACTS / "replay_compare_plots.png")
    finally:
        if browser is not None:
            browser.close()
        dash.stop()
