"""Replay panel: open a recording, scrub it, play it; a second recording compared with it.

While a recording is open the dashboard draws the replayed instant instead of the live one: the 3D scene
(``Scene.update`` with the ``Snapshot`` of the row at the cursor, from ``groundstation.replay``), the status line
(marked "REPLAY") and the plots under the controls (``ReplayPlots``: the 20 s up to the cursor, the cursor is the
plots' right edge, t = 0). The control loop is not touched; "Back to live" returns to it.

A second recording ("compare with", B; e.g. §11.1 (a) against (b)) is drawn at the same time since its start: a
ghost frame in the 3D scene and, in every plot, its series dashed over the first recording's (A) solid ones, on
A's time axis (B's row at or before each of A's sample times; a gap where B has ended).

The events (state, failsafe and trajectory changes) are marks on the time slider itself (viser's slider
``marks``, set when a recording opens), a list, and "previous / next event" buttons and a "jump to event" list
that move the cursor to an event's row. Play advances the cursor at the chosen speed on the dashboard's update
thread.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import viser
import viser.uplot as uplot
from viser._messages import GuiSliderMark  # the slider's marks prop (public as add_slider(marks=...))

from groundstation.plot_scale import display_scale
from groundstation.replay import Replay, ReplayEvent
from groundstation.snapshot import Snapshot
from web.panels import PanelContext, set_text
from web.panels.data import RecordingStore
from web.plots import PLOTS, PlotSpec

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


MAX_MARKS = 120  # event marks on the slider (the list and the jump list hold the rest)
MAX_JUMPS = 200
JUMP_NONE = "(jump to an event)"
B_DASH = (6.0, 4.0)  # the compared recording's line dash (px)


def replay_plot_data(rp: Replay, t_rel_s: float, columns: tuple[str, ...],
                     span_s: float = PLOT_SPAN_S) -> tuple[np.ndarray, ...]:
    """A plot's data at the cursor, as the live plots have it: (t - cursor, series...), float32; a column the
    recording lacks (an older recorder) is all NaN (a gap)."""
    t, _ = rp.series("t_s", t_rel_s, span_s)
    out: list[np.ndarray] = [(t - rp.t_rel_s[rp.index_at(t_rel_s)]).astype(np.float32)]
    for c in columns:
        src, k = PLOT_SOURCE[c]
        v = rp.series(src, t_rel_s, span_s)[1] if rp.has(src) else np.full(len(t), np.nan)
        out.append((v * k).astype(np.float32))
    return tuple(out)


def compare_plot_data(a: Replay, b: Replay | None, t_rel_s: float, columns: tuple[str, ...],
                      span_s: float = PLOT_SPAN_S) -> tuple[np.ndarray, ...]:
    """(t - cursor, A's series..., B's series...): B (the compared recording) at the same time since its start,
    sampled at A's sample times (its row at or before each; NaN where B has no row: after its end); all NaN
    without B."""
    base = replay_plot_data(a, t_rel_s, columns, span_s)
    t_a, _ = a.series("t_s", t_rel_s, span_s)
    out = list(base)
    for c in columns:
        src, k = PLOT_SOURCE[c]
        out.append((b.values_at(src, t_a) * k).astype(np.float32) if b is not None
                   else np.full(len(t_a), np.nan, np.float32))
    return tuple(out)


def scaled(data: tuple[np.ndarray, ...], spec: PlotSpec) -> tuple[tuple[np.ndarray, ...], str]:
    """``data`` made readable on a small range (``groundstation.plot_scale``, as the live plots): one offset and
    factor for A and B together (so they stay comparable); "" or the note for the title."""
    ys = np.concatenate([np.asarray(d, np.float64) for d in data[1:]])
    sc = display_scale(ys[np.isfinite(ys)].tolist(), spec.unit, spec.title.split(":")[0] if ":" in spec.title
                       else "values")
    if not sc.note:
        return data, ""
    return (data[0], *[((np.asarray(d, np.float64) - sc.offset) * sc.factor).astype(np.float32)
                       for d in data[1:]]), sc.note


def slider_marks(events: tuple[ReplayEvent, ...], duration_s: float) -> tuple[GuiSliderMark, ...]:
    """The time slider's marks: its ends (labelled with the times) and a mark at every event (up to
    ``MAX_MARKS``), labelled with the new value (e.g. "flying") where the label has room (the labels are placed
    under their marks: one closer than 12 % of the slider to the last label is left unlabelled)."""
    span = max(duration_s, 1e-9)
    marks = [GuiSliderMark(0.0, "0 s")]
    last_label = 0.0
    for e in events[:MAX_MARKS]:
        label = None
        if e.t_rel_s - last_label >= 0.12 * span and duration_s - e.t_rel_s >= 0.12 * span:
            label = e.text.rsplit("-> ", 1)[-1][:10]
            last_label = e.t_rel_s
        marks.append(GuiSliderMark(round(e.t_rel_s, 3), label))
    marks.append(GuiSliderMark(round(duration_s, 3), f"{duration_s:.1f} s"))
    return tuple(marks)


def _jump_label(k: int, e: ReplayEvent) -> str:
    return f"{k + 1}. {e.t_rel_s:.2f} s · {e.text}"


class ReplayPlots:
    """The replay's uPlot widgets (under the replay controls: scrub and watch in one tab): for each of the live
    plots (``web.plots.PLOTS``), A's series solid and B's dashed in the same colours, at the cursor."""

    def __init__(self, server: viser.ViserServer) -> None:
        self.handles: list[viser.GuiUplotHandle] = []
        self.titles: list[str] = []
        with server.gui.add_folder("plots at the cursor", expand_by_default=True):
            for spec in PLOTS:
                a = [uplot.Series(label=lab, stroke=col, width=1.5)
                     for lab, col in zip(spec.labels, spec.colours, strict=True)]
                b = [uplot.Series(label=f"{lab} B", stroke=col, width=1.5, dash=B_DASH)
                     for lab, col in zip(spec.labels, spec.colours, strict=True)]
                empty = (np.zeros(1, np.float32), *[np.full(1, np.nan, np.float32) for _ in range(2 * len(a))])
                self.handles.append(server.gui.add_uplot(
                    data=empty, series=(uplot.Series(label="t - cursor (s)"), *a, *b), title=spec.title,
                    scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
                    legend=uplot.Legend(show=True), aspect=2.2))
                self.titles.append(spec.title)

    def refresh(self, a: Replay, b: Replay | None, t_rel_s: float) -> list[tuple[np.ndarray, ...]]:
        """Redraw every plot at ``t_rel_s``; returns the data sent (unscaled: in the recording's units)."""
        out = []
        for h, spec in zip(self.handles, PLOTS, strict=True):
            data = compare_plot_data(a, b, t_rel_s, spec.columns)
            shown, note = scaled(data, spec)
            h.data = shown
            title = spec.title + (f" · dashed: {b.name}" if b is not None else "") + (f" · shown: {note}"
                                                                                      if note else "")
            if h.title != title:  # only when it changes (each assignment is a message to every browser)
                h.title = title
            out.append(data)
        return out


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
        self.prev_btn = gui.add_button("◀ previous event", disabled=True)
        self.next_btn = gui.add_button("next event ▶", disabled=True)
        self.jump = gui.add_dropdown("jump to", (JUMP_NONE,), initial_value=JUMP_NONE, disabled=True)
        self.play = gui.add_checkbox("play", False, disabled=True)
        self.speed = gui.add_dropdown("speed", SPEEDS, initial_value="1", disabled=True)
        self.info = gui.add_markdown("Open a recording to scrub it: the 3D scene and the plots follow the cursor.")
        self.timeline = gui.add_markdown("")
        self.plots = ReplayPlots(ctx.server)
        self._controls = (self.time, self.prev_btn, self.next_btn, self.jump, self.play, self.speed, self.live_btn)
        self.open_btn.on_click(lambda event: self.open_named(str(self.file.value), str(self.compare.value)))
        self.live_btn.on_click(lambda event: self.close())
        self.time.on_update(lambda event: self._slider_moved(float(self.time.value)))
        self.prev_btn.on_click(lambda event: self.step_event(-1))
        self.next_btn.on_click(lambda event: self.step_event(+1))
        self.jump.on_update(lambda event: self._jump_chosen(str(self.jump.value)))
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
        other = None
        try:
            rp = Replay.open(path)
            if compare not in ("(none)", "", name):
                cp = self.store.path_of(compare)
                if cp is None or cp.suffix != ".csv":
                    set_text(self.info, f"⚠ no recording named {compare!r} to compare with")
                    return "no such recording to compare with"
                other = Replay.open(cp)
        except (OSError, ValueError) as exc:
            set_text(self.info, f"⚠ cannot open {name}: {exc}")
            return str(exc)
        if rp.rows == 0:
            set_text(self.info, f"⚠ {name} has no rows")
            return "empty"
        if other is not None and other.rows == 0:
            set_text(self.info, f"⚠ {compare} has no rows")
            return "empty"
        with self._lock:
            self.replay, self.other, self.cursor_s, self.playing = rp, other, 0.0, False
        self.time.max = max(0.01, rp.duration_s)
        self.time._marks = slider_marks(rp.events, rp.duration_s)
        self.time.value = 0.0
        jumps = tuple(_jump_label(k, e) for k, e in enumerate(rp.events[:MAX_JUMPS]))
        self.jump.options = (JUMP_NONE, *jumps)
        self.jump.value = JUMP_NONE
        for h in self._controls:
            h.disabled = False
        self.play.value = False
        marks = [f"- {e.t_rel_s:7.2f} s · {e.text}" for e in rp.events[:40]]
        more = f"\n\n… {len(rp.events) - 40} more (the jump list)" if len(rp.events) > 40 else ""
        cmp = ""
        if other is not None:
            cmp = (f"\n\n**compared with {other.name}** (B, dashed; {other.duration_s:.1f} s, {len(other.events)} "
                   f"events; at the same time since its start)")
        set_text(self.timeline, "**events** (the marks on the slider)  \n"
                 + ("  \n".join(marks) if marks else "(none)") + more + cmp)
        return ""

    def close(self) -> None:
        with self._lock:
            self.replay = self.other = None
            self.playing = False
        for h in self._controls:
            h.disabled = True
        self.time._marks = None
        set_text(self.info, "live")
        set_text(self.timeline, "")

    def seek(self, t_rel_s: float, from_gui: bool = False) -> None:
        """Move the cursor to ``t_rel_s`` (clamped to the recording); the slider shows it (to 0.01 s)."""
        with self._lock:
            rp = self.replay
            if rp is None or not math.isfinite(t_rel_s):
                return
            self.cursor_s = min(max(0.0, t_rel_s), rp.duration_s)
        if not from_gui:
            self.time.value = round(self.cursor_s, 2)

    def _slider_moved(self, value: float) -> None:
        """The slider's callback: a value the browser sent, or the echo of ``seek``'s own assignment (the slider
        shows the cursor to 0.01 s). The echo is ignored: taking it would move the cursor to the rounded value,
        off an event's row (jumps) and, while playing slowly, back every frame (play would stall)."""
        if value == round(self.cursor_s, 2):
            return
        self.seek(value, from_gui=True)

    def step_event(self, direction: int) -> float | None:
        """Move the cursor to the next (``direction`` > 0) or previous event's row; its time, or None."""
        rp = self.replay
        if rp is None:
            return None
        t = self.cursor_s
        if direction > 0:
            later = [e.t_rel_s for e in rp.events if e.t_rel_s > t + 1e-9]
            target = later[0] if later else None
        else:
            earlier = [e.t_rel_s for e in rp.events if e.t_rel_s < t - 1e-9]
            target = earlier[-1] if earlier else None
        if target is not None:
            self.seek(target)
        return target

    def _jump_chosen(self, label: str) -> None:
        rp = self.replay
        if rp is None or label == JUMP_NONE:
            return
        for k, e in enumerate(rp.events[:MAX_JUMPS]):
            if _jump_label(k, e) == label:
                self.seek(e.t_rel_s)
                break
        self.jump.value = JUMP_NONE  # ready for the next choice (the same event again included)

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
        """(the replayed snapshot at the cursor, the compared recording's at the same time since its start; None
        without one, or after its end)."""
        rp, other, t = self.replay, self.other, self.cursor_s
        assert rp is not None
        snap = rp.snapshot_at(t)
        osnap = other.snapshot_at(t) if other is not None and t <= other.duration_s else None
        cmp = ""
        if other is not None:
            cmp = (f" · B {other.name}: " + (f"state {osnap.supervisor.state.value}" if osnap is not None
                                             else f"ended at {other.duration_s:.1f} s"))
        set_text(self.info, f"**REPLAY {rp.name}** · t = {rp.t_rel_s[rp.index_at(t)]:.2f} s of {rp.duration_s:.1f} s"
                 f" · state {snap.supervisor.state.value}" + cmp)
        return snap, osnap

    def refresh_plots(self) -> list[tuple[np.ndarray, ...]]:
        """Redraw the replay plots at the cursor (A, and B dashed); the data sent, in the recording's units."""
        rp = self.replay
        assert rp is not None
        return self.plots.refresh(rp, self.other, self.cursor_s)

    def plot_data(self) -> list[tuple[np.ndarray, ...]]:
        """Every plot's data at the cursor: (t - cursor, A's series..., B's series...)."""
        rp = self.replay
        assert rp is not None
        return [compare_plot_data(rp, self.other, self.cursor_s, spec.columns) for spec in PLOTS]


def default_store(data_dir: Path) -> RecordingStore:
    from web.panels.data import DirectoryStore

    return DirectoryStore(data_dir)
