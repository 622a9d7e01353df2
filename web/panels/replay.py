"""Replay panel: open a recording, scrub it, play it; a second recording side by side.

While a recording is open the dashboard draws the replayed instant instead of the live one: the 3D scene
(``Scene.update`` with the ``Snapshot`` of the row at the cursor, from ``groundstation.replay``), the status line
(marked "REPLAY") and the plots (the 20 s up to the cursor: the cursor is the plots' right edge, t = 0). The
control loop is not touched; "Back to live" returns to it. A second recording ("compare with") is drawn as a
ghost vehicle at the same time since its start (e.g. §11.1 (a) against (b)). Play advances the cursor at the
chosen speed on the dashboard's update thread; the timeline lists the recording's events.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import viser

from groundstation.replay import Replay
from groundstation.snapshot import Snapshot
from web.panels import PanelContext, set_text
from web.panels.data import RecordingStore
from web.plots import PLOTS

# the live plots' columns -> the recording's, and the factor to the plots' unit
PLOT_SOURCE: dict[str, tuple[str, float]] = {
    "p_x_m": ("p_com_x_m", 1.0), "p_y_m": ("p_com_y_m", 1.0), "p_z_m": ("p_com_z_m", 1.0),
    "ref_x_m": ("p_ref_x_m", 1.0), "ref_y_m": ("p_ref_y_m", 1.0), "ref_z_m": ("p_ref_z_m", 1.0),
    "e_x_m": ("e_p_x_m", 1.0), "e_y_m": ("e_p_y_m", 1.0), "e_z_m": ("e_p_z_m", 1.0),
    "roll_deg": ("roll_rad", 180.0 / math.pi), "pitch_deg": ("pitch_rad", 180.0 / math.pi),
    "yaw_deg": ("yaw_rad", 180.0 / math.pi),
    "rate_p_deg_s": ("omega_b_flu_x_rad_s", 180.0 / math.pi), "rate_q_deg_s": ("omega_b_flu_y_rad_s", 180.0 / math.pi),
    "rate_r_deg_s": ("omega_b_flu_z_rad_s", 180.0 / math.pi),
    "thrust_N": ("thrust_cmd_N", 1.0),
    "pwm1_us": ("pwm_ch1_us", 1.0), "pwm2_us": ("pwm_ch2_us", 1.0), "pwm3_us": ("pwm_ch3_us", 1.0),
    "pwm4_us": ("pwm_ch4_us", 1.0),
    "dhat_x_m_s2": ("delta_hat_x_m_s2", 1.0), "dhat_y_m_s2": ("delta_hat_y_m_s2", 1.0),
    "dhat_z_m_s2": ("delta_hat_z_m_s2", 1.0),
}
SPEEDS = ("0.25", "0.5", "1", "2", "4", "8")
PLOT_SPAN_S = 20.0


def replay_plot_data(rp: Replay, t_rel_s: float, columns: tuple[str, ...],
                     span_s: float = PLOT_SPAN_S) -> tuple[np.ndarray, ...]:
    """A plot's data at the cursor, as the live plots have it: (t - cursor, series...), float32."""
    t, _ = rp.series("t_s", t_rel_s, span_s)
    out: list[np.ndarray] = [(t - rp.t_rel_s[rp.index_at(t_rel_s)]).astype(np.float32)]
    for c in columns:
        src, k = PLOT_SOURCE[c]
        _, v = rp.series(src, t_rel_s, span_s)
        out.append((v * k).astype(np.float32))
    return tuple(out)


class ReplayPanel:
    """The GUI and the replay state (cursor, play, speed); read by the dashboard's update thread."""

    def __init__(self, ctx: PanelContext, store: RecordingStore) -> None:
        self.ctx = ctx
        self.store = store
        self._lock = threading.Lock()
        self.replay: Replay | None = None
        self.other: Replay | None = None
        self.cursor_s = 0.0
        self.playing = False
        self._last_wall = time.monotonic()
        gui = ctx.server.gui
        names = self._names()
        self.file = gui.add_dropdown("recording", names or ("(none)",), initial_value=(names or ("(none)",))[0])
        self.compare = gui.add_dropdown("compare with", ("(none)", *names), initial_value="(none)")
        self.open_btn = gui.add_button("Open", icon=viser.Icon.PLAYER_PLAY)
        self.live_btn = gui.add_button("Back to live", icon=viser.Icon.ARROW_BACK, disabled=True)
        self.time = gui.add_slider("t (s)", min=0.0, max=1.0, step=0.01, initial_value=0.0, disabled=True)
        self.play = gui.add_checkbox("play", False, disabled=True)
        self.speed = gui.add_dropdown("speed", SPEEDS, initial_value="1", disabled=True)
        self.info = gui.add_markdown("Open a recording to scrub it: the 3D scene and the plots follow the cursor.")
        self.timeline = gui.add_markdown("")
        self.open_btn.on_click(lambda event: self.open_named(str(self.file.value), str(self.compare.value)))
        self.live_btn.on_click(lambda event: self.close())
        self.time.on_update(lambda event: self.seek(float(self.time.value), from_gui=True))
        self.play.on_update(lambda event: self.set_playing(bool(self.play.value)))

    def _names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.store.list())

    def refresh_list(self) -> None:
        names = self._names()
        if names and tuple(self.file.options) != names:
            self.file.options = names
            self.compare.options = ("(none)", *names)

    # -------------------------------------------------------------------------------------------- actions
    def open_named(self, name: str, compare: str = "(none)") -> str:
        """Open ``name`` (and ``compare``); "" or why not."""
        path = self.store.path_of(name)
        if path is None or path.suffix != ".csv":
            set_text(self.info, f"⚠ no recording named {name!r}")
            return "no such recording"
        try:
            rp = Replay.open(path)
            other = None
            if compare not in ("(none)", "", name):
                cp = self.store.path_of(compare)
                other = Replay.open(cp) if cp is not None and cp.suffix == ".csv" else None
        except (OSError, ValueError) as exc:
            set_text(self.info, f"⚠ cannot open {name}: {exc}")
            return str(exc)
        if rp.rows == 0:
            set_text(self.info, f"⚠ {name} has no rows")
            return "empty"
        with self._lock:
            self.replay, self.other, self.cursor_s, self.playing = rp, other, 0.0, False
        self.time.max = max(0.01, rp.duration_s)
        self.time.value = 0.0
        for h in (self.time, self.play, self.speed, self.live_btn):
            h.disabled = False
        self.play.value = False
        marks = [f"- {e.t_rel_s:7.2f} s · {e.text}" for e in rp.events[:40]]
        set_text(self.timeline, "**events**  \n" + ("  \n".join(marks) if marks else "(none)"))
        return ""

    def close(self) -> None:
        with self._lock:
            self.replay = self.other = None
            self.playing = False
        for h in (self.time, self.play, self.speed, self.live_btn):
            h.disabled = True
        set_text(self.info, "live")
        set_text(self.timeline, "")

    def seek(self, t_rel_s: float, from_gui: bool = False) -> None:
        with self._lock:
            rp = self.replay
            if rp is None:
                return
            self.cursor_s = min(max(0.0, t_rel_s), rp.duration_s)
        if not from_gui:
            self.time.value = round(self.cursor_s, 2)

    def set_playing(self, on: bool) -> None:
        with self._lock:
            self.playing = on and self.replay is not None
            self._last_wall = time.monotonic()

    # -------------------------------------------------------------------------------------------- per update
    @property
    def active(self) -> bool:
        return self.replay is not None

    def advance(self) -> None:
        """Playing: move the cursor by the wall time since the last update times the speed."""
        now = time.monotonic()
        with self._lock:
            dt, self._last_wall = now - self._last_wall, now
            rp, playing = self.replay, self.playing
        if rp is None or not playing:
            return
        try:
            speed = float(self.speed.value)
        except ValueError:
            speed = 1.0
        t = self.cursor_s + dt * speed
        if t >= rp.duration_s:
            t = rp.duration_s
            self.set_playing(False)
            self.play.value = False
        self.seek(t)

    def current(self) -> tuple[Snapshot, Snapshot | None]:
        """(the replayed snapshot at the cursor, the compared recording's at the same time since its start)."""
        rp, other, t = self.replay, self.other, self.cursor_s
        assert rp is not None
        snap = rp.snapshot_at(t)
        set_text(self.info, f"**REPLAY {rp.name}** · t = {rp.t_rel_s[rp.index_at(t)]:.2f} s of {rp.duration_s:.1f} s"
                 f" · state {snap.supervisor.state.value}" + (f" · compared with {other.name}" if other else ""))
        return snap, (other.snapshot_at(t) if other is not None else None)

    def plot_data(self) -> list[tuple[np.ndarray, ...]]:
        rp = self.replay
        assert rp is not None
        return [replay_plot_data(rp, self.cursor_s, spec.columns) for spec in PLOTS]


def default_store(data_dir: Path) -> RecordingStore:
    from web.panels.data import DirectoryStore

    return DirectoryStore(data_dir)
