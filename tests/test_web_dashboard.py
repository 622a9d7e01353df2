"""The dashboard as a whole, without a browser: port handling, update thread, status bar,
notifications, plot history, the reference path ahead, and the real command path into a running
control loop (``CommandQueue`` + ``ControlLoop`` with the socket-free doubles)."""

from __future__ import annotations

import math
import socket
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from browser.runtime_thread import RuntimeThread
from runtime_doubles import FakeLink, FakeMocap
from web_fixtures import FakeQueue, Source, flying_snapshot, settings, wait_until

from controllers import trajectory as tr
from controllers.types import Setpoint
from groundstation.app import build_runtime
from groundstation.snapshot import (
    Event,
    EventLevel,
    Failsafe,
    LoopStats,
    PathPreview,
    Snapshot,
    SupervisorState,
    SupervisorView,
    TrajectoryView,
)
from web import dashboard
from web.notify import Level
from web.paths import ReferenceAhead
from web.plots import COL, PLOTS, PlotHistory, plot_data, sample_row


# ------------------------------------------------------------------------------------------ port
def test_taken_port_fails_clearly(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as other:
        other.bind(("127.0.0.1", 0))
        other.listen(1)
        port = other.getsockname()[1]
        with pytest.raises(dashboard.DashboardPortError, match=f"port {port}.*in use"):
            dashboard.start(Source(), FakeQueue(), settings(str(tmp_path)), port=port)


def test_configured_port_is_the_bound_port_and_url(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dash = dashboard.start(Source(), FakeQueue(), settings(str(tmp_path)), port=port)
    try:
        assert dash.port == port and dash.url == f"http://127.0.0.1:{port}"
        with pytest.raises(dashboard.DashboardPortError):  # a second dashboard on the same port
            dashboard.start(Source(), FakeQueue(), settings(str(tmp_path)), port=port)
    finally:
        dash.stop()


def test_loopback_by_default(tmp_path: Path) -> None:
    dash = dashboard.start(Source(), FakeQueue(), settings(str(tmp_path)))
    try:
        assert dash.host == "127.0.0.1"
    finally:
        dash.stop()
    dash.stop()  # idempotent


# ------------------------------------------------------------------------------------------ update thread
def test_update_thread_follows_the_latest_snapshot(tmp_path: Path) -> None:
    src = Source(flying_snapshot(seq=1))
    dash = dashboard.start(src, FakeQueue(), settings(str(tmp_path)))
    try:
        assert wait_until(lambda: dash.stats().last_seq == 1)
        src.snap = replace(flying_snapshot(seq=2, p=(1.0, 1.0, 1.5)),
                           supervisor=SupervisorView(SupervisorState.FLYING, "following the reference"))
        assert wait_until(lambda: tuple(dash.scene.vehicle.position) == pytest.approx((1.0, 1.0, 1.5)))
        assert wait_until(lambda: "state flying" in dash.status.content and "following the reference" in
                     dash.status.content)
        assert wait_until(lambda: "flying" in dash.vehicle.status.content)
        st = dash.stats()
        assert st.updates > 0 and st.errors == 0 and st.last_seq == 2
    finally:
        dash.stop()


def test_a_broken_snapshot_source_never_kills_the_update_thread(tmp_path: Path) -> None:
    class Flaky:
        def __init__(self) -> None:
            self.n = 0

        def latest(self) -> Snapshot:
            self.n += 1
            if self.n > 5 and self.n % 2 == 0:  # construction reads it too
                raise RuntimeError("boom")
            return flying_snapshot(seq=self.n)

    src = Flaky()
    dash = dashboard.start(src, FakeQueue(), settings(str(tmp_path)))  # type: ignore[arg-type]
    try:
        assert wait_until(lambda: dash.stats().errors >= 3 and dash.stats().last_seq > 5)
    finally:
        dash.stop()


def test_status_bar_shows_link_mocap_loop_state_failsafe() -> None:
    snap = replace(flying_snapshot(), loop=LoopStats(rate_hz=100.0, measured_rate_hz=99.6, period_jitter_ms_p99=0.8),
                   supervisor=SupervisorView(SupervisorState.LANDING, "mocap lost", Failsafe.MOCAP_LOST,
                                             "no pose for 0.15 s"))
    html = dashboard.status_html(snap)
    for text in ("link DISCONNECTED", "loop 100 Hz", "jitter p99 0.8 ms", "state landing",
                 "failsafe mocap_lost: no pose for 0.15 s"):
        assert text in html
    assert "no failsafe" in dashboard.status_html(flying_snapshot())


def test_failsafes_and_warnings_are_broadcast_once(tmp_path: Path) -> None:
    src = Source(flying_snapshot())
    dash = dashboard.start(src, FakeQueue(), settings(str(tmp_path)))
    try:
        ev = (Event(1.0, EventLevel.INFO, "armed"), Event(2.0, EventLevel.WARNING, "vehicle: PreArm: gyro"))
        src.snap = replace(flying_snapshot(seq=5), events=ev,
                           supervisor=SupervisorView(SupervisorState.LANDING, "fence", Failsafe.GEOFENCE, "x > 3.3 m"))
        assert wait_until(lambda: any(n.title == "FAILSAFE: geofence" for n in dash.notifier.sent))
        assert wait_until(lambda: any(n.body == "vehicle: PreArm: gyro" for n in dash.notifier.sent))
        time.sleep(0.3)  # more updates of the same snapshot: nothing new
        sent = list(dash.notifier.sent)
        assert sum(n.title.startswith("FAILSAFE") for n in sent) == 1
        assert sum(n.body == "vehicle: PreArm: gyro" for n in sent) == 1
        assert not any(n.body == "armed" for n in sent)  # info events are not pushed
        assert all(n.client_id is None for n in sent)  # broadcast to every browser
        assert next(n for n in sent if n.title.startswith("FAILSAFE")).level is Level.ERROR
    finally:
        dash.stop()


# ------------------------------------------------------------------------------------------ plots, paths
def test_plot_history_ring_and_seq() -> None:
    h = PlotHistory(capacity=4)
    assert h.add(flying_snapshot(seq=1, t_s=1.0))
    assert not h.add(flying_snapshot(seq=1, t_s=1.0))  # same tick: not duplicated
    for k in range(2, 7):
        h.add(flying_snapshot(seq=k, t_s=float(k)))
    assert len(h) == 4 and list(h.column("t_s")) == [3.0, 4.0, 5.0, 6.0]  # oldest first, bounded
    h.add(flying_snapshot(seq=1, t_s=0.5))  # loop restarted
    assert len(h) == 1
    t, x, xr = plot_data(h, PLOTS[0])
    assert t[-1] == 0.0 and x[0] == pytest.approx(0.3) and xr[0] == pytest.approx(0.35)


def test_sample_row_units_and_missing_values() -> None:
    row = sample_row(flying_snapshot(yaw=0.4))
    assert row[COL["yaw_deg"]] == pytest.approx(math.degrees(0.4))
    assert row[COL["rate_r_deg_s"]] == pytest.approx(math.degrees(0.03))
    assert row[COL["e_z_m"]] == pytest.approx(1.08 - 1.0)
    assert row[COL["dhat_y_m_s2"]] == pytest.approx(-0.2)
    empty = sample_row(Snapshot())
    assert np.isnan(empty[COL["p_x_m"]]) and np.isnan(empty[COL["thrust_N"]])


def test_reference_ahead_from_the_loops_preview() -> None:
    """The path ahead is the loop's own trajectory (Snapshot.trajectory.preview), whoever sent it."""
    start = Setpoint(p_m=(0.0, 0.0, 1.0))
    traj = tr.build(tr.GotoSpec((2.0, 0.0, 1.0), None, 4.0, None), start)
    pv = PathPreview(0.0, 0.2, tuple(traj.sample(0.2 * i).p_m for i in range(21)))
    snap = replace(flying_snapshot(), reference=traj.sample(1.0),
                   trajectory=TrajectoryView("goto", 1.0, 4.0, 1.0, pv))
    pts = ReferenceAhead().ahead(snap, 10.0)
    assert pts is not None and len(pts) == 1 + 16  # the reference now, then t = 1.0 .. 4.0 s
    assert pts[0] == pytest.approx(traj.sample(1.0).p_m) and pts[-1] == pytest.approx((2.0, 0.0, 1.0))
    assert pts[1] == pytest.approx(traj.sample(1.0).p_m)
    short = ReferenceAhead().ahead(snap, 1.0)  # the horizon bounds it: t in [1, 2] s
    assert short is not None and len(short) == 1 + 6 and short[-1] == pytest.approx(traj.sample(2.0).p_m)
    assert ReferenceAhead().ahead(replace(snap, trajectory=TrajectoryView())) is None  # nothing active


# ------------------------------------------------------------------------------------------ real command path
def test_panels_drive_a_real_control_loop(tmp_path: Path) -> None:
    """Dashboard -> CommandQueue -> ControlLoop (FakeLink/FakeMocap): arm, take off, refusals, state in the scene."""
    s = settings(str(tmp_path), loop={"rate_hz": 100.0})
    link = FakeLink()
    with RuntimeThread(lambda: build_runtime(s, link=link, mocap=FakeMocap(rate_hz=100.0))) as rth:
        rt = rth.runtime
        assert rt is not None
        assert rth.wait_for(lambda sn: sn.supervisor.state is SupervisorState.READY, 10.0), rth.latest().supervisor
        dash = dashboard.start(rt.loop, rt.commands, s)
        try:
            out = dash.trajectory.send()  # not flying yet: the loop refuses, the operator is told why
            assert not out.ok and "flying" in out.detail
            assert dash.notifier.sent[-1].level is Level.ERROR
            out = dash.vehicle.arm()
            assert out.ok and out.supervisor_state == "armed" and link.armed
            assert rth.wait_for(lambda sn: sn.supervisor.state is SupervisorState.ARMED, 5.0)
            dash.vehicle.altitude.value = 1.0
            out = dash.vehicle.takeoff()
            assert out.ok and out.supervisor_state == "flying", out
            assert rth.wait_for(lambda sn: sn.supervisor.state is SupervisorState.FLYING, 5.0)
            assert wait_until(lambda: dash.stats().last_seq >= rth.latest().seq - 50 and dash.scene.m_reference.visible)
            out = dash.vehicle.confirm_emergency_stop()
            assert out.ok and not link.armed
        finally:
            dash.stop()
