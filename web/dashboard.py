"""The operator's dashboard: a viser server (loopback by default) with the 3D scene, panels and live plots.

``start(snapshots, commands, settings, ...)`` opens it and returns a ``Dashboard``; ``Dashboard.stop()``
closes it. The FastAPI lifespan (groundstation.api) does both.

Concurrency (docs/architecture.md §The concurrency rule): the dashboard never touches loop state.

* Its own update thread reads ``snapshots.latest()`` at ``update_hz`` (30 Hz by default) and moves
  the scene; the plots redraw every 3rd update (10 Hz), the panels' read-only texts and the status
  bar every 6th (5 Hz). The control loop never calls into the dashboard, so a slow or closed browser
  cannot slow it (viser buffers per client on its own event-loop thread).
* GUI callbacks run in viser's worker threads and only submit typed commands through the one
  ``CommandQueue`` (``call_blocking``, exactly what REST awaits) and read snapshots.
* Every GUI element and scene node is created on the server (not per client), so several browsers
  see the same state.

The port: viser silently moves to the next free port when the configured one is taken. Here the
port is checked first, and the port viser actually bound is checked after it starts; either failure
raises ``DashboardPortError`` with a clear message. Port 0 means "any free port" (tests).
"""

from __future__ import annotations

import contextlib
import hmac
import logging
import secrets
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import viser

from groundstation.messages import MocapPose
from groundstation.security import check_dashboard_bind, is_loopback
from groundstation.settings import Settings
from groundstation.snapshot import Event, EventLevel, Failsafe, Snapshot, SnapshotSource, SupervisorState
from web.auth_proxy import PROXY_HEADER, AuthProxy
from web.notify import Level, Notifier
from web.panels import CommandSink, PanelContext, fmt, set_text
from web.panels.connection import ConnectionPanel
from web.panels.controller import ControllerPanel
from web.panels.data import DataPanel, DirectoryStore, RecordingStore
from web.panels.manipulator import ManipulatorPanel
from web.panels.replay import ReplayPanel
from web.panels.simulator import SimulatorControl, SimulatorPanel
from web.panels.tasks import TaskCatalogue, TasksPanel
from web.panels.trajectory import TrajectoryPanel
from web.panels.vehicle import VehiclePanel
from web.paths import ReferenceAhead
from web.plots import COL, LivePlots, PlotHistory
from web.scene import Scene, path_segments

log = logging.getLogger(__name__)

UPDATE_HZ = 30.0
PLOT_EVERY = 3  # updates per plot redraw (10 Hz at 30 Hz)
TEXT_EVERY = 6  # updates per status/panel text refresh (5 Hz)
FLOWN_PATH_S = 20.0  # flown path shown, s
AHEAD_S = 10.0  # reference path ahead, s


def new_events(prev: Sequence[Event], cur: Sequence[Event]) -> Sequence[Event]:
    """The events of ``cur`` that were not in ``prev``, for two snapshots' ``events`` in order.

    A snapshot's events are the last ``loop.snapshot_events_max`` of an append-only log: from one snapshot to
    the next, old events leave at the front and new ones arrive at the back. So the events both share are a
    suffix of ``prev`` that is a prefix of ``cur``, and what follows it in ``cur`` is new. We take the longest
    such overlap (compared by value: snapshots may be copies, e.g. from another process), so an event still in
    the window is never reported twice, whatever the window's size (a remembered set of keys of a fixed size
    re-reported every event beyond it, at every update). Byte-identical events (same time, level and text) can
    be taken for the overlap and not reported: the same text at the same instant, already shown once.
    Unchanged events (the loop hands out the same tuple until one is added) cost one identity check; otherwise
    a candidate overlap length is rejected on its last element before any slice is compared.
    """
    if cur is prev:
        return ()
    n = min(len(prev), len(cur))
    if n == 0:
        return cur
    last = prev[-1]
    for k in range(n, 0, -1):
        if (cur[k - 1] is last or cur[k - 1] == last) and tuple(cur[:k]) == tuple(prev[len(prev) - k:]):
            return cur[k:]
    return cur  # nothing in common: the window moved past everything we had (or the loop restarted)


class DashboardPortError(RuntimeError):
    """The configured dashboard port is taken (viser would have moved to another one)."""


def ensure_port_free(host: str, port: int) -> None:
    """Raise ``DashboardPortError`` unless ``host:port`` can be bound now (port 0: anything goes)."""
    if port == 0:
        return
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server will: TIME_WAIT is no conflict
        try:
            s.bind((host, port))
        except OSError as exc:
            raise DashboardPortError(
                f"dashboard port {port} on {host} is in use ({exc.strerror or exc}); stop the program using it or "
                f"choose another port (--set api.dashboard_port=N)") from exc


@dataclass(frozen=True, slots=True)
class DashboardStats:
    updates: int  # update-thread iterations so far
    update_rate_hz: float  # measured over the last ~2 s
    plot_rate_hz: float
    clients: int
    errors: int  # exceptions caught in the update thread (each logged)
    last_seq: int  # seq of the last snapshot drawn
    update_ms_p99: float  # compute time of one update (scene, plots, texts), p99 over the last ~2 s, ms


def status_html(snap: Snapshot) -> str:
    """The status bar: link, mocap rate and latency, loop rate and jitter, supervisor state, failsafe."""
    sup, ln, m, lp = snap.supervisor, snap.link, snap.mocap, snap.loop

    def badge(text: str, ok: bool | None) -> str:
        colour = "#2e7d32" if ok else ("#9e9e9e" if ok is None else "#c62828")
        return (f'<span style="background:{colour};color:white;border-radius:4px;padding:1px 6px;'
                f'margin-right:4px;white-space:nowrap">{text}</span>')

    link_ok = ln.connected
    mocap_ok = m.frames > 0 and m.age_s < 0.5
    state_ok: bool | None = (None if sup.state in (SupervisorState.DISCONNECTED, SupervisorState.CONNECTED)
                             else True)
    fs = sup.failsafe is not Failsafe.NONE
    parts = [
        badge(f"link {'connected' if link_ok else 'DISCONNECTED'}", link_ok),
        badge(f"mocap {fmt(m.rate_hz, 0, 'Hz')} · {fmt(m.latency_ms, 1, 'ms')}", mocap_ok),
        badge(f"loop {fmt(lp.measured_rate_hz, 0, 'Hz')} · jitter p99 {fmt(lp.period_jitter_ms_p99, 1, 'ms')}",
              lp.measured_rate_hz > 0 and lp.tick_errors == 0),
        badge(f"state {sup.state.value}", state_ok),
        badge(f"failsafe {sup.failsafe.value}: {sup.failsafe_reason}" if fs else "no failsafe", not fs),
    ]
    reason = f'<div style="font-size:0.8em;color:#555;margin-bottom:0.6em">{sup.reason}</div>' if sup.reason else ""
    return f'<div id="gs-status" style="font-size:0.85em;line-height:1.9">{"".join(parts)}</div>{reason}'


class Dashboard:
    """A running dashboard. Build with ``start``."""

    def __init__(self, server: viser.ViserServer, snapshots: SnapshotSource, commands: CommandSink,
                 settings: Settings, *, tasks: TaskCatalogue | None = None, simulator: SimulatorControl | None = None,
                 recordings: RecordingStore | None = None,
                 mocap_bodies: Callable[[], Sequence[MocapPose]] | None = None,
                 update_hz: float = UPDATE_HZ, proxy: AuthProxy | None = None) -> None:
        if not (update_hz > 0):
            raise ValueError(f"update_hz must be > 0, got {update_hz}")
        self.server = server
        self.proxy = proxy  # the token proxy the operator connects to (None: viser directly, loopback)
        self.snapshots = snapshots
        self.settings = settings
        self.update_hz = update_hz
        self._mocap_bodies = mocap_bodies
        self.notifier = Notifier(server)
        ctx = PanelContext(server, commands, snapshots, settings, self.notifier)
        self.ctx = ctx
        gui = server.gui
        gui.configure_theme(control_width="large", show_logo=False, show_share_button=False)
        self.scene = Scene(server, settings)
        self.ahead = ReferenceAhead()
        self.history = PlotHistory(capacity=max(2, int(FLOWN_PATH_S * update_hz)))
        self.status = gui.add_html(status_html(snapshots.latest()))
        tabs = gui.add_tab_group()
        with tabs.add_tab("Vehicle", viser.Icon.DRONE):
            self.vehicle = VehiclePanel(ctx)
        with tabs.add_tab("Trajectory", viser.Icon.ROUTE):
            self.trajectory = TrajectoryPanel(ctx, self.scene.show_preview, self.scene.gizmo_position_m, self.ahead)
        with tabs.add_tab("Manipulator", viser.Icon.HAND_GRAB):
            self.manipulator = ManipulatorPanel(ctx)
        with tabs.add_tab("Controller", viser.Icon.ADJUSTMENTS):
            self.controller = ControllerPanel(ctx)
        with tabs.add_tab("Plots", viser.Icon.CHART_LINE):
            self.plots = LivePlots(server, self.history)
            self._plots_note = gui.add_markdown("**Replay**: the plots at the cursor (and the compared recording's) "
                                                "are in the Replay tab, under the time slider; the live plots "
                                                "return with Back to live.", visible=False)
        with tabs.add_tab("Link", viser.Icon.PLUG):
            self.connection = ConnectionPanel(ctx)
        with tabs.add_tab("Tasks", viser.Icon.LIST_CHECK):
            self.tasks = TasksPanel(ctx, tasks)
        with tabs.add_tab("Data", viser.Icon.DATABASE):
            store = recordings if recordings is not None else DirectoryStore(Path(settings.data_dir))
            self.data = DataPanel(ctx, store)
        with tabs.add_tab("Replay", viser.Icon.PLAYER_PLAY):
            self.replay = ReplayPanel(ctx, store)
        self._compare_node = server.scene.add_frame("/replay/compare", axes_length=0.25, axes_radius=0.012,
                                                    visible=False)
        # the compared recording's flown path (the 20 s up to the cursor, as A's), grey
        self._compare_path = server.scene.add_line_segments("/replay/compare_path", path_segments(np.zeros((0, 3))),
                                                            colors=(120, 120, 120), thickness=2.0,
                                                            thickness_units="screen", visible=False)
        self.simulator: SimulatorPanel | None = None
        if simulator is not None:
            with tabs.add_tab("Simulator", viser.Icon.CUBE):
                self.simulator = SimulatorPanel(ctx, simulator, None)
        self.scene.on_gizmo_release(self.trajectory.target_from_gizmo)

        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # one update at a time: the update thread and any direct update_once caller would otherwise both create
        # a new body's node at one scene path, and viser removes the first handle (then assigning to it raises)
        self._update_lock = threading.Lock()
        self._updates = 0
        self._errors = 0
        self._last_seq = -1
        self._plotted_seq = -1
        self._times: deque[float] = deque(maxlen=max(2, int(2 * update_hz)))
        self._plot_times: deque[float] = deque(maxlen=max(2, int(2 * update_hz / PLOT_EVERY)))
        self._durations: deque[float] = deque(maxlen=max(2, int(2 * update_hz)))
        first = snapshots.latest()
        self._last_events: tuple[Event, ...] = first.events  # history before we started: not news
        self._last_failsafe = first.supervisor.failsafe

    # ------------------------------------------------------------------------------------------ lifecycle
    @property
    def host(self) -> str:
        return self.proxy.listen_host if self.proxy is not None else self.server.get_host()

    @property
    def port(self) -> int:
        return self.proxy.port if self.proxy is not None else self.server.get_port()

    @property
    def url(self) -> str:
        host = self.host
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{shown}:{self.port}"

    def start_updates(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="gs-dashboard-update", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop the update thread and the viser server (idempotent; never raises)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.proxy is not None:
            self.proxy.stop()
        with contextlib.suppress(Exception):
            self.server.stop()

    def stats(self) -> DashboardStats:
        durs = sorted(self._durations)
        p99 = durs[min(len(durs) - 1, int(0.99 * len(durs)))] * 1e3 if durs else 0.0
        return DashboardStats(self._updates, _rate(self._times), _rate(self._plot_times),
                              len(self.server.get_clients()), self._errors, self._last_seq, p99)

    # ------------------------------------------------------------------------------------------ updates
    def _run(self) -> None:
        period = 1.0 / self.update_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                self.update_once(self._updates)
                self._durations.append(time.perf_counter() - t0)
            except Exception:
                self._errors += 1
                if self._errors <= 5 or self._errors % 100 == 0:
                    log.exception("dashboard update failed (%d so far); continuing", self._errors)
            self._updates += 1
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # fell behind (busy host): re-base instead of bursting
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(max(0.0, delay))

    def update_once(self, k: int = 0) -> Snapshot:
        """One update: scene every call, plots and paths every ``PLOT_EVERY``-th, texts every ``TEXT_EVERY``-th."""
        with self._update_lock:
            now = time.monotonic()
            self._times.append(now)
            snap = self.snapshots.latest()
            self._notify_events(snap)
            new = self.history.add(snap)
            if self.replay.active:  # a recording is open: draw the replayed instant, not the live one
                return self._replay_update(k, now, snap)
            if self._compare_node.visible or not self.plots.folder.visible:  # just back from a replay
                self._compare_node.visible = False
                self._compare_path.visible = False
                self.plots.folder.visible = True
                self._plots_note.visible = False
            if new or k == 0:
                bodies = self._mocap_bodies() if self._mocap_bodies is not None else ()
                with self.server.atomic():
                    self.scene.update(snap, bodies)
                self._last_seq = snap.seq
            if k % PLOT_EVERY == 0 and snap.seq != self._plotted_seq and self.server.get_clients():
                # nobody watching or nothing new: skip (each redraw's bytes cost the process's event loop)
                self._plotted_seq = snap.seq
                self._plot_times.append(now)
                self.plots.refresh()
                self.scene.set_paths(*self._paths(snap))
            if k % TEXT_EVERY == 0:
                set_text(self.status, status_html(snap))
                for panel in (self.vehicle, self.trajectory, self.manipulator, self.controller, self.connection,
                              self.data, self.tasks):
                    panel.refresh(snap)
            return snap

    def _replay_update(self, k: int, now: float, live: Snapshot) -> Snapshot:
        """One update in replay (``web/panels/replay.py``): scene, status and plots at the cursor."""
        rp = self.replay
        rp.advance()
        snap, other = rp.current()
        with self.server.atomic():
            self.scene.update(snap, ())
            node = self._compare_node
            if other is not None and other.vehicle is not None:
                node.position = other.vehicle.p_m
                node.wxyz = other.vehicle.q_wxyz
                node.visible = True
            else:
                node.visible = False
        self._last_seq = live.seq
        if self.plots.folder.visible:  # one set of plots is sent: the replay's, beside its time slider
            self.plots.folder.visible = False
            self._plots_note.visible = True
        if k % PLOT_EVERY == 0 and self.server.get_clients():
            self._plot_times.append(now)
            rp.refresh_plots()
            r = rp.replay
            if r is not None:  # the path flown over the plots' window, up to the cursor
                xyz = [r.series(f"p_com_{a}_m", rp.cursor_s, FLOWN_PATH_S)[1] for a in "xyz"]
                flown = np.stack(xyz, axis=1) if len(xyz[0]) else np.zeros((0, 3))
                self.scene.set_paths(flown[np.isfinite(flown).all(axis=1)], np.zeros((0, 3)))
            b = rp.other
            if b is not None:  # B's path over the same window (up to its end once it has ended)
                xyz = [b.series(f"p_com_{a}_m", rp.cursor_s, FLOWN_PATH_S)[1] if b.has(f"p_com_{a}_m")
                       else np.zeros(0) for a in "xyz"]
                pts = np.stack(xyz, axis=1) if len(xyz[0]) and all(len(c) == len(xyz[0]) for c in xyz) \
                    else np.zeros((0, 3))
                self._compare_path.points = path_segments(pts)
            if self._compare_path.visible != (b is not None):
                self._compare_path.visible = b is not None
        if k % TEXT_EVERY == 0:
            set_text(self.status, '<div style="color:#b35c00;font-weight:bold">REPLAY (the live vehicle is not '
                     'shown: Replay tab, Back to live)</div>' + status_html(snap))
            rp.refresh_list()
        return snap

    def _paths(self, snap: Snapshot) -> tuple[np.ndarray, np.ndarray]:
        arr = self.history.array()
        if len(arr) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        t = arr[:, COL["t_s"]]
        recent = arr[t >= t[-1] - FLOWN_PATH_S]
        flown = recent[:, COL["p_x_m"]:COL["p_z_m"] + 1]
        ahead = self.ahead.ahead(snap, AHEAD_S)
        if ahead is None:  # the active trajectory is not known here: the recent reference history instead
            ahead = recent[:, COL["ref_x_m"]:COL["ref_z_m"] + 1]
        return flown, ahead

    def _notify_events(self, snap: Snapshot) -> None:
        sup = snap.supervisor
        if sup.failsafe is not self._last_failsafe:
            if sup.failsafe is not Failsafe.NONE:
                self.notifier.broadcast(f"FAILSAFE: {sup.failsafe.value}", sup.failsafe_reason or sup.reason,
                                        Level.ERROR)
            else:
                self.notifier.broadcast("failsafe cleared", sup.reason, Level.INFO)
            self._last_failsafe = sup.failsafe
        events = snap.events
        fresh = new_events(self._last_events, events)
        self._last_events = events
        for e in fresh:
            if e.level is EventLevel.ERROR:
                self.notifier.broadcast("error", e.text, Level.ERROR)
            elif e.level is EventLevel.WARNING:
                self.notifier.broadcast("warning", e.text, Level.WARNING)


def _rate(times: deque[float]) -> float:
    if len(times) < 2 or times[-1] <= times[0]:
        return 0.0
    return (len(times) - 1) / (times[-1] - times[0])


def _refuse_unproxied(server: viser.ViserServer, secret: str) -> None:
    """Close, before it is served, every viser websocket whose upgrade lacks the proxy's ``X-GS-Proxy: <secret>``:
    a page that finds viser's own port on 127.0.0.1 (a port scan from the operator's browser) gets nothing.

    A connection callback of viser's websocket layer (``_websock_server.on_client_connect``: it runs before the
    connection's message loop starts, so nothing the peer sends is handled)."""
    infra = server._websock_server

    async def check(conn: Any) -> None:
        live = infra._live_connections.get(conn.client_id)
        got = live.request.headers.get(PROXY_HEADER, "") if live is not None and live.request is not None else ""
        if not hmac.compare_digest(got.encode(), secret.encode()):
            log.warning("dashboard: a websocket that did not come through the proxy was refused")
            if live is not None:
                await live.close(1008, "connect through the dashboard's address")

    infra.on_client_connect(check)


def start(snapshots: SnapshotSource, commands: CommandSink, settings: Settings, *, port: int | None = None,
          host: str | None = None, tasks: TaskCatalogue | None = None, simulator: SimulatorControl | None = None,
          recordings: RecordingStore | None = None, mocap_bodies: Callable[[], Sequence[MocapPose]] | None = None,
          update_hz: float = UPDATE_HZ) -> Dashboard:
    """Open the dashboard on ``host:port`` (default ``settings.api.dashboard_bind_host()`` / ``dashboard_port``).

    viser always listens on 127.0.0.1 on a free port, behind ``web.auth_proxy`` on ``host:port``: the proxy
    checks the Host (loopback: DNS rebinding) and a websocket's Origin always, and requires the token where the
    dashboard must be protected (beyond loopback, or ``api.security.require_token``:
    ``security.dashboard_needs_proxy``). viser's own websocket refuses any connection that did not come through
    the proxy (``_refuse_unproxied``). Raises ``InsecureBindError`` for a protected dashboard without a token,
    ``DashboardPortError`` if the port is taken. The URL is logged and is ``Dashboard.url``.
    """
    host = settings.api.dashboard_bind_host() if host is None else host
    port = settings.api.dashboard_port if port is None else port
    token = check_dashboard_bind(host, settings.api.security)
    ensure_port_free(host, port)
    viser_host = "127.0.0.1"
    server = viser.ViserServer(host=viser_host, port=0, label="Aerial manipulator ground station", verbose=False)
    bound = server.get_port()
    secret = secrets.token_urlsafe(24)
    _refuse_unproxied(server, secret)
    proxy: AuthProxy | None = None
    try:
        proxy = AuthProxy(host, port, viser_host, bound, token, what="dashboard", check_host=is_loopback(host),
                          allowed_hosts=settings.api.security.allowed_hosts, upstream_secret=secret)
        try:
            proxy.start()
        except OSError as exc:
            raise DashboardPortError(f"dashboard port {port} on {host}: {exc.strerror or exc}; choose another "
                                     "port (--set api.dashboard_port=N)") from exc
        dash = Dashboard(server, snapshots, commands, settings, tasks=tasks, simulator=simulator,
                         recordings=recordings, mocap_bodies=mocap_bodies, update_hz=update_hz, proxy=proxy)
    except Exception:
        if proxy is not None:
            proxy.stop()
        server.stop()
        raise
    dash.start_updates()
    log.info("dashboard: %s%s", dash.url, " (token required: open it once with ?token=<token>)" if token else "")
    return dash


__all__ = ["Dashboard", "DashboardPortError", "DashboardStats", "ensure_port_free", "start", "status_html"]
