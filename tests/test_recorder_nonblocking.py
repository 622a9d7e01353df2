"""The recorder never blocks the loop: a restart while the previous writer still writes its summary and plot, a
stop while the writer's queue is full, two unnamed recordings in the same second (docs/runtime.md §Recorder).

The slow parts are made slow with events (a plot or a row formatter that waits for the test to release it), so
'does not block' is 'returns while the writer is provably still busy', not a tight wall-clock threshold.
"""

from __future__ import annotations

import csv
import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from runtime_doubles import FakeLink, FakeMocap, api_client
from test_api import Env
from test_recorder import snap

import groundstation.recorder as recmod
from groundstation.api import create_app
from groundstation.app import build_runtime
from groundstation.recorder import HEADER, Recorder
from groundstation.settings import load_settings

RETURN_S = 2.0  # a call that does not block returns in microseconds; one that waits for the writer never does


def _call_in_thread(fn: Callable[[], Any]) -> tuple[threading.Thread, dict[str, Any]]:
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            out["value"] = fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            out["error"] = exc

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th, out


class _SlowPlot:
    """``recorder.plot`` replaced by one that signals ``entered`` and waits for ``release`` (max 30 s)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()
        self.calls: list[str] = []
        real = recmod.plot

        def slow(path: Path, *args: Any) -> None:
            self.calls.append(path.name)
            self.entered.set()
            self.release.wait(30.0)
            real(path, *args)

        monkeypatch.setattr(recmod, "plot", slow)


def _rows(path: Path) -> list[list[str]]:
    with open(path) as fh:
        return list(csv.reader(fh))


def test_restart_while_the_previous_writer_plots_returns_at_once(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    slow = _SlowPlot(monkeypatch)
    rec = Recorder(tmp_path)
    a = Path(rec.start("a"))
    for k in range(300):
        rec.push(snap(k, 0.01))
    rec.stop()
    try:
        assert slow.entered.wait(10.0)  # a's writer is in its plot, and stays there until released
        assert not rec.status().recording  # what the loop checks before a start
        th, out = _call_in_thread(lambda: rec.start("b"))
        th.join(RETURN_S)
        assert not th.is_alive(), "start() waited for the previous recording's writer"
        assert not slow.release.is_set() and "error" not in out
        b = Path(out["value"])
        for k in range(100):
            rec.push(snap(k))
        assert rec.status().recording and rec.status().path == str(b)
    finally:
        slow.release.set()
    time.sleep(0.05)
    st = rec.status()  # a's writer finishing does not overwrite b's status
    assert st.recording and st.path == str(b)
    rec.stop()
    rec.wait(30.0)
    assert len(_rows(a)) == 301 and len(_rows(b)) == 101  # header + every row pushed
    assert json.loads((tmp_path / "a.summary.json").read_text())["rows"] == 300
    assert json.loads((tmp_path / "b.summary.json").read_text())["rows"] == 100
    assert (tmp_path / "a.png").is_file() and (tmp_path / "b.png").is_file()
    assert rec.status() == recmod.RecorderStatus(False, str(b), 100, 0, "", mcap_rows=100)


def _stall_first_row(monkeypatch: pytest.MonkeyPatch) -> tuple[threading.Event, threading.Event]:
    """The writer stalls on the first row it formats (of seq 0) until ``gate`` is set; ``first``: it got there."""
    gate, first = threading.Event(), threading.Event()
    real = recmod.row_values

    def stalled(s: Any) -> list[object]:
        if s.seq == 0 and not first.is_set():
            first.set()
            gate.wait(30.0)
        return real(s)

    monkeypatch.setattr(recmod, "row_values", stalled)
    return gate, first


def test_stop_with_a_full_queue_returns_at_once_and_the_writer_writes_every_queued_row(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gate, first = _stall_first_row(monkeypatch)  # the disk stalls on the first row until the test opens the gate
    rec = Recorder(tmp_path, queue_size=16)
    path = Path(rec.start("stall"))
    rec.push(snap(0))
    assert first.wait(10.0)  # the writer holds row 0 and is stalled
    for k in range(1, 100):
        rec.push(snap(k))  # rows 1..16 fill the queue, the rest are dropped (counted)
    try:
        th, out = _call_in_thread(rec.stop)
        th.join(0.5)  # the old stop() waited 1 s on the full queue, then lost its stop sentinel
        assert not th.is_alive(), "stop() blocked on the full queue"
        assert out.get("value") == str(path)
        assert not rec.status().recording  # stopped at once: the loop may start the next one
    finally:
        gate.set()
    rec.wait(10.0)
    st = rec.status()
    assert not st.recording and st.error == "" and st.path == str(path)
    assert st.rows == 17 and st.dropped_rows == 83
    rows = _rows(path)
    assert tuple(rows[0]) == HEADER
    assert [int(r[HEADER.index("tick")]) for r in rows[1:]] == list(range(17))  # every queued row, in order
    assert json.loads((tmp_path / "stall.summary.json").read_text())["rows"] == 17
    rec.push(snap(200))  # stopped: ignored
    assert rec.status().rows == 17


def test_start_while_the_previous_writer_drains_is_allowed_and_loses_nothing(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    gate, first = _stall_first_row(monkeypatch)
    rec = Recorder(tmp_path, queue_size=16)
    a = Path(rec.start("drain_a"))
    for k in range(10):
        rec.push(snap(k))
    assert first.wait(10.0)
    try:
        rec.stop()
        th, out = _call_in_thread(lambda: rec.start("drain_b"))
        th.join(RETURN_S)
        assert not th.is_alive() and "error" not in out  # a's writer still holds its queue: b has its own
        for k in range(1, 6):
            rec.push(snap(1000 + k))
    finally:
        gate.set()
    rec.stop()
    rec.wait(10.0)
    ticks = HEADER.index("tick")
    assert [int(r[ticks]) for r in _rows(a)[1:]] == list(range(10))
    assert [int(r[ticks]) for r in _rows(Path(out["value"]))[1:]] == [1001, 1002, 1003, 1004, 1005]


def test_default_names_never_collide(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = time.strftime
    monkeypatch.setattr(time, "strftime",  # every start in the same second
                        lambda fmt, *a: real(fmt, time.struct_time((2026, 1, 2, 3, 4, 5, 4, 2, 0))))
    rec = Recorder(tmp_path)
    paths = []
    for _ in range(3):
        paths.append(Path(rec.start(None)))
        rec.push(snap(0))
        rec.stop()
    rec.wait(30.0)
    assert [p.name for p in paths] == ["flight_20260102_030405.csv", "flight_20260102_030405_2.csv",
                                       "flight_20260102_030405_3.csv"]
    assert all(len(_rows(p)) == 2 for p in paths)
    assert Path(rec.start("")).name == "flight_20260102_030405_4.csv"  # an empty name is no name
    rec.stop()
    rec.wait(30.0)
    with pytest.raises(ValueError, match="exists"):  # a name the user gave is never renamed
        rec.start("flight_20260102_030405")


def test_in_flight_restart_keeps_the_loop_ticking(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Through the API, in flight: stop, then start while the first writer is still plotting. The start is
    answered at once, the loop keeps ticking (no mocap-lost failsafe), and two unnamed starts in the same
    second both succeed."""
    slow = _SlowPlot(monkeypatch)
    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 100.0},
                                    "safety": {"fence_lower_m": [-2, -2, -0.5], "fence_upper_m": [2, 2, 2.5],
                                               "mocap_timeout_s": 0.5}})
    link, mocap = FakeLink(), FakeMocap(rate_hz=100.0)
    rts: list[Any] = []

    def make() -> Any:
        rts.append(build_runtime(settings, link=link, mocap=mocap))
        return rts[0]

    safety = threading.Timer(5.0, slow.release.set)  # the old code joined the writer: let it go eventually
    safety.daemon = True
    try:
        with api_client(create_app(make)) as c:
            env = Env(c, link, mocap)
            env.fly()
            ticks: list[float] = []
            assert c.post("/recorder/start", json={"name": "run1"}).status_code == 200
            env.wait_ticks(30)
            assert c.post("/recorder/stop").status_code == 200
            assert slow.entered.wait(10.0)  # run1's writer is plotting (and blocked there)
            rts[0].loop.on_tick = lambda s: ticks.append(time.monotonic())
            safety.start()
            r = c.post("/recorder/start", json={"name": "run2"})
            assert r.status_code == 200, r.text
            assert not slow.release.is_set(), "the start waited for run1's writer"
            n0 = len(ticks)
            env.wait_ticks(30)
            assert len(ticks) >= n0 + 30 and not slow.release.is_set()
            gaps = [b - a for a, b in zip(ticks, ticks[1:], strict=False)]
            assert max(gaps) < 0.4  # mocap_timeout_s is 0.5
            sup = env.state()["supervisor"]
            assert sup["state"] == "flying" and not sup["failsafe_reason"], sup
            assert c.post("/recorder/stop").status_code == 200
            slow.release.set()
            for _ in range(2):  # unnamed, back to back: never a 422 on a name nobody gave
                r = c.post("/recorder/start", json={})
                assert r.status_code == 200, r.text
                assert c.post("/recorder/stop").status_code == 200
            rts[0].recorder.wait(30.0)
            assert json.loads((tmp_path / "run1.summary.json").read_text())["rows"] > 10
            assert json.loads((tmp_path / "run2.summary.json").read_text())["rows"] > 10
            assert len(list(tmp_path.glob("flight_*.csv"))) == 2
    finally:
        safety.cancel()
        slow.release.set()
