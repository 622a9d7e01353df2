"""Live plots (uPlot through viser's ``gui.add_uplot``): the old GUI's "Check Data" tab.

``PlotHistory`` is a fixed-size ring of samples taken from snapshots (pure numpy, no viser), so the
dashboard's update thread appends one row per new snapshot and the plots redraw from arrays at
>= 10 Hz. Missing values (no mocap yet, no controller output) are NaN, which uPlot draws as gaps.

Plots:

* position vs reference, one plot per axis (x, y, z world ENU, m);
* tracking error e_p = p - p* (m) of the robot CoM;
* attitude (roll, pitch, yaw ZYX [C.0.5-C.0.7], deg) and body rates (FLU, deg/s);
* thrust command (N) and the RC PWM channels 1-4 (us);
* delta-hat, the disturbance estimate [5.1.10] (m/s^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import viser
import viser.uplot as uplot

from groundstation.plot_scale import display_scale
from groundstation.snapshot import Snapshot

NAN = math.nan
# column layout of the ring buffer (names, not magic indices, are used everywhere else)
COLUMNS = (
    "t_s",
    "p_x_m", "p_y_m", "p_z_m",
    "ref_x_m", "ref_y_m", "ref_z_m",
    "e_x_m", "e_y_m", "e_z_m",
    "roll_deg", "pitch_deg", "yaw_deg",
    "rate_p_deg_s", "rate_q_deg_s", "rate_r_deg_s",
    "thrust_N",
    "pwm1_us", "pwm2_us", "pwm3_us", "pwm4_us",
    "dhat_x_m_s2", "dhat_y_m_s2", "dhat_z_m_s2",
)
COL = {name: i for i, name in enumerate(COLUMNS)}


def sample_row(snap: Snapshot) -> np.ndarray:
    """One row of ``COLUMNS`` from a snapshot (NaN where not available)."""
    row = np.full(len(COLUMNS), NAN)
    row[COL["t_s"]] = snap.t_s
    com = snap.com
    if com is not None:
        row[COL["p_x_m"]:COL["p_z_m"] + 1] = com.p_m
    ref = snap.reference
    if ref is not None:
        row[COL["ref_x_m"]:COL["ref_z_m"] + 1] = ref.p_m
    ctl = snap.control
    if ctl is not None:
        row[COL["e_x_m"]:COL["e_z_m"] + 1] = ctl.e_p_m
        row[COL["dhat_x_m_s2"]:COL["dhat_z_m_s2"] + 1] = ctl.delta_hat_m_s2
    v = snap.vehicle
    if v is not None:
        row[COL["roll_deg"]:COL["yaw_deg"] + 1] = np.degrees(v.rpy_rad)
        row[COL["rate_p_deg_s"]:COL["rate_r_deg_s"] + 1] = np.degrees(v.omega_b_rad_s)
    if snap.command is not None:
        row[COL["thrust_N"]] = snap.command.thrust_N
    pwm = snap.link.last_pwm_us
    for i in range(min(4, len(pwm))):
        row[COL["pwm1_us"] + i] = float(pwm[i]) if pwm[i] > 0 else NAN
    return row


class PlotHistory:
    """Ring buffer of the last ``capacity`` samples (one per new snapshot seq)."""

    def __init__(self, capacity: int = 600) -> None:
        if capacity < 2:
            raise ValueError(f"capacity must be >= 2, got {capacity}")
        self._buf = np.full((capacity, len(COLUMNS)), NAN)
        self._n = 0
        self._head = 0
        self._last_seq = -1

    def __len__(self) -> int:
        return self._n

    def add(self, snap: Snapshot) -> bool:
        """Append the snapshot if it is new (by ``seq``); a restarted loop (seq went back) clears the history."""
        if snap.seq == self._last_seq:
            return False
        if snap.seq < self._last_seq:
            self.clear()
        self._last_seq = snap.seq
        self._buf[self._head] = sample_row(snap)
        self._head = (self._head + 1) % len(self._buf)
        self._n = min(self._n + 1, len(self._buf))
        return True

    def clear(self) -> None:
        self._buf[:] = NAN
        self._n = self._head = 0
        self._last_seq = -1

    def array(self) -> np.ndarray:
        """(n, len(COLUMNS)), oldest first."""
        if self._n < len(self._buf):
            return self._buf[: self._n].copy()
        return np.concatenate([self._buf[self._head:], self._buf[: self._head]])

    def column(self, name: str) -> np.ndarray:
        return self.array()[:, COL[name]]


@dataclass(frozen=True, slots=True)
class PlotSpec:
    title: str
    columns: tuple[str, ...]
    labels: tuple[str, ...]
    colours: tuple[str, ...]
    unit: str


PLOTS: tuple[PlotSpec, ...] = (
    PlotSpec("x: CoM vs reference (m)", ("p_x_m", "ref_x_m"), ("x", "x*"), ("#1f77b4", "#d62728"), "m"),
    PlotSpec("y: CoM vs reference (m)", ("p_y_m", "ref_y_m"), ("y", "y*"), ("#1f77b4", "#d62728"), "m"),
    PlotSpec("z: CoM vs reference (m)", ("p_z_m", "ref_z_m"), ("z", "z*"), ("#1f77b4", "#d62728"), "m"),
    PlotSpec("tracking error e_p (m)", ("e_x_m", "e_y_m", "e_z_m"), ("ex", "ey", "ez"),
             ("#d62728", "#2ca02c", "#1f77b4"), "m"),
    PlotSpec("attitude (deg)", ("roll_deg", "pitch_deg", "yaw_deg"), ("roll", "pitch", "yaw"),
             ("#d62728", "#2ca02c", "#1f77b4"), "deg"),
    PlotSpec("body rates FLU (deg/s)", ("rate_p_deg_s", "rate_q_deg_s", "rate_r_deg_s"), ("p", "q", "r"),
             ("#d62728", "#2ca02c", "#1f77b4"), "deg/s"),
    PlotSpec("thrust command (N)", ("thrust_N",), ("T",), ("#9467bd",), "N"),
    PlotSpec("RC PWM ch1-4 (us)", ("pwm1_us", "pwm2_us", "pwm3_us", "pwm4_us"), ("roll", "pitch", "thr", "yaw"),
             ("#d62728", "#2ca02c", "#9467bd", "#1f77b4"), "us"),
    PlotSpec("delta-hat [5.1.10] (m/s^2)", ("dhat_x_m_s2", "dhat_y_m_s2", "dhat_z_m_s2"), ("dx", "dy", "dz"),
             ("#d62728", "#2ca02c", "#1f77b4"), "m/s^2"),
)


MAX_POINTS = 300  # per series sent to the browser (the history may hold more)


def plot_data(history: PlotHistory, spec: PlotSpec, arr: np.ndarray | None = None,
              max_points: int = MAX_POINTS) -> tuple[np.ndarray, ...]:
    """uPlot data for one plot: (t relative to the newest sample, series...), float32, at most ``max_points``.

    Older samples are thinned (every k-th, the newest always kept) so that one redraw stays small:
    the bytes go through viser's event loop in the ground station's process.
    """
    if arr is None:
        arr = history.array()
    if len(arr) == 0:
        return (np.zeros(1, np.float32), *[np.full(1, NAN, np.float32) for _ in spec.columns])
    step = max(1, -(-len(arr) // max_points))
    arr = arr[::-1][::step][::-1]
    t = arr[:, COL["t_s"]]
    t = t - t[-1]
    return (t.astype(np.float32), *[arr[:, COL[c]].astype(np.float32) for c in spec.columns])


def plot_data_scaled(history: PlotHistory, spec: PlotSpec, arr: np.ndarray | None = None,
                     max_points: int = MAX_POINTS) -> tuple[tuple[np.ndarray, ...], str]:
    """``plot_data`` made readable on a small range (``groundstation.plot_scale``): the series shifted by an
    offset and scaled to mm/um..., with the title saying so (the browser's tick labels, at most 3 decimals,
    read "0 0 0 0" on a range of micrometres)."""
    data = plot_data(history, spec, arr, max_points)
    ys = np.concatenate([np.asarray(d, np.float64) for d in data[1:]])
    sc = display_scale(ys[np.isfinite(ys)].tolist(), spec.unit, spec.title.split(":")[0] if ":" in spec.title
                       else "values")
    if not sc.note:
        return data, spec.title
    shifted = tuple(((np.asarray(d, np.float64) - sc.offset) * sc.factor).astype(np.float32) for d in data[1:])
    return (data[0], *shifted), f"{spec.title} · shown: {sc.note}"


class LivePlots:
    """The uPlot widgets in a GUI folder; ``refresh`` redraws every plot from the history."""

    def __init__(self, server: viser.ViserServer, history: PlotHistory, order: float | None = None) -> None:
        self.history = history
        self.handles: list[viser.GuiUplotHandle] = []
        self.folder = server.gui.add_folder("Live plots", order=order, expand_by_default=True)
        with self.folder:
            for spec in PLOTS:
                series = (uplot.Series(label="t (s)"),
                          *[uplot.Series(label=lab, stroke=col, width=1.5) for lab, col in
                            zip(spec.labels, spec.colours, strict=True)])
                self.handles.append(server.gui.add_uplot(
                    data=plot_data(history, spec), series=series, title=spec.title,
                    scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
                    legend=uplot.Legend(show=True), aspect=2.2))

    def refresh(self) -> None:
        arr = self.history.array()
        for spec, h in zip(PLOTS, self.handles, strict=True):
            data, title = plot_data_scaled(self.history, spec, arr)
            h.data = data
            if h.title != title:  # only when it changes (each assignment is a message to every browser)
                h.title = title
