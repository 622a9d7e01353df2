"""A recording opened for replay: the state at any time of it, as a ``Snapshot`` the dashboard's scene draws.

``Replay.open(csv)`` reads a recorder CSV (``recording_reader.read_recording``: a file cut by a crash opens too)
into one float64 array per numeric column and one list per text column, once; after that ``index_at(t)`` is a
binary search and ``snapshot_at(t)`` builds the ``Snapshot`` of that row (vehicle pose, CoM, end effector,
reference, command, manipulator, supervisor state, trajectory), so the live dashboard's ``Scene.update`` draws a
replayed instant exactly as it drew the live one. ``events`` are the recording's state, failsafe and trajectory
changes (the timeline's marks); ``series(t, span)`` is a plot's window around the cursor. Times are relative to
the recording's first row (``t_rel_s``); ``t0_s`` is that row's loop time.

Benchmark: ``groundstation bench --only replay --json`` (open time of a 10-minute recording, scrub rate).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers.geometry import R_from_unit_quat_wxyz
from controllers.types import ControlOutput, FlightState, Setpoint
from groundstation.interfaces import LinkStatus, RateThrustCommand
from groundstation.recording_reader import read_recording
from groundstation.snapshot import (
    Failsafe,
    ManipulatorView,
    Snapshot,
    SupervisorState,
    SupervisorView,
    TrajectoryView,
    VehicleView,
)

TEXT_COLUMNS = ("supervisor_state", "failsafe", "vehicle_mode", "trajectory")


@dataclass(frozen=True, slots=True)
class ReplayEvent:
    t_rel_s: float  # since the recording's first row, s
    text: str


class Replay:
    """One recording in memory (columns), read-only after ``open``."""

    def __init__(self, name: str, header: tuple[str, ...], num: dict[str, np.ndarray], text: dict[str, list[str]],
                 partial_tail: bool) -> None:
        self.name = name
        self.header = header
        self._num = num
        self._text = text
        self.partial_tail = partial_tail
        t = num["t_s"]
        self.rows = len(t)
        self.t0_s = float(t[0]) if self.rows else 0.0
        self.t_rel_s = t - self.t0_s
        self.duration_s = float(self.t_rel_s[-1]) if self.rows else 0.0
        self.events = self._find_events()

    @classmethod
    def open(cls, path: Path) -> Replay:
        """Read ``path``: numpy's C parser on the columns (fast path), else the csv module (quoted cells, and the
        clear error of ``read_recording`` for a damaged row)."""
        try:
            return cls._open_fast(Path(path))
        except (ValueError, IndexError):
            return cls._open_csv(Path(path))

    @classmethod
    def _open_fast(cls, path: Path) -> Replay:
        text = path.read_bytes().decode("utf-8", errors="replace")
        partial = bool(text) and not text.endswith("\n")
        if partial:
            text = text[: text.rfind("\n") + 1]
        nl = text.find("\n")
        if nl < 0 or '"' in text:
            raise ValueError("no header, or quoted cells")
        header = tuple(text[:nl].rstrip("\r").split(","))
        body = text[nl + 1:]
        text_idx = [i for i, h in enumerate(header) if h in TEXT_COLUMNS]
        num_idx = [i for i, h in enumerate(header) if h not in TEXT_COLUMNS]
        if not body:
            num_arr = np.zeros((0, len(num_idx)))
            txt_arr = np.zeros((0, len(text_idx)), dtype=str)
        else:
            num_arr = np.loadtxt(io.StringIO(body), delimiter=",", usecols=num_idx, dtype=np.float64, ndmin=2)
            txt_arr = np.loadtxt(io.StringIO(body), delimiter=",", usecols=text_idx, dtype=str, ndmin=2,
                                 comments=None)
        num = {header[i]: np.ascontiguousarray(num_arr[:, k]) for k, i in enumerate(num_idx)}
        txt = {header[i]: txt_arr[:, k].tolist() for k, i in enumerate(text_idx)}
        if "t_s" not in num:
            raise ValueError("no t_s column")
        return cls(path.stem, header, num, txt, partial)

    @classmethod
    def _open_csv(cls, path: Path) -> Replay:
        rec = read_recording(Path(path))
        cols = list(zip(*rec.rows, strict=True)) if rec.rows else [() for _ in rec.header]
        num: dict[str, np.ndarray] = {}
        text: dict[str, list[str]] = {}
        for name, col in zip(rec.header, cols, strict=True):
            if name in TEXT_COLUMNS:
                text[name] = list(col)
            else:
                try:
                    num[name] = np.array(col, dtype=np.float64)
                except ValueError:  # an unknown text column (a newer recorder): kept as text
                    text[name] = list(col)
        if "t_s" not in num:
            raise ValueError(f"{Path(path).name}: not a recorder CSV (no t_s column)")
        return cls(Path(path).stem, rec.header, num, text, rec.partial_tail)

    def column(self, name: str) -> np.ndarray:
        return self._num[name]

    def has(self, name: str) -> bool:
        """Whether the recording has the numeric column ``name`` (an older recorder may lack one)."""
        return name in self._num

    def values_at(self, column: str, t_rel_s: np.ndarray) -> np.ndarray:
        """``column`` at each of the times ``t_rel_s`` (the row at or before each, as ``snapshot_at`` takes it),
        NaN before the first row, after the last and where the recording has no such column: another
        recording's plot drawn on this one's time axis (a recording compared with it) shows gaps, not held
        values, where this one has no data."""
        t = np.asarray(t_rel_s, dtype=np.float64)
        out = np.full(t.shape, np.nan)
        if self.rows == 0 or column not in self._num:
            return out
        idx = np.searchsorted(self.t_rel_s, t, side="right") - 1
        ok = (idx >= 0) & (t <= self.duration_s)
        out[ok] = self._num[column][idx[ok]]
        return out

    def index_at(self, t_rel_s: float) -> int:
        """The row at or before ``t_rel_s`` (clamped to the recording)."""
        if self.rows == 0:
            raise IndexError("empty recording")
        i = int(np.searchsorted(self.t_rel_s, t_rel_s, side="right")) - 1
        return min(max(i, 0), self.rows - 1)

    def _v3(self, prefix: str, unit: str, i: int) -> tuple[float, float, float] | None:
        n = self._num
        v = (float(n[f"{prefix}_x_{unit}"][i]), float(n[f"{prefix}_y_{unit}"][i]), float(n[f"{prefix}_z_{unit}"][i]))
        return v if all(math.isfinite(c) for c in v) else None

    def snapshot_at(self, t_rel_s: float) -> Snapshot:
        """The recorded state at ``t_rel_s`` (the row at or before it) as a ``Snapshot``."""
        i = self.index_at(t_rel_s)
        n, tx = self._num, self._text

        def f(c: str) -> float:
            return float(n[c][i])

        vehicle = com = None
        p = self._v3("p_vehicle", "m", i)
        if p is not None:
            q = (f("q_vehicle_w"), f("q_vehicle_x"), f("q_vehicle_y"), f("q_vehicle_z"))
            vehicle = VehicleView(f("t_mocap_s"), f("mocap_age_s"), p, self._v3("v_vehicle", "m_s", i) or (0.0,) * 3,
                                  q, self._v3("omega_b_flu", "rad_s", i) or (0.0,) * 3,
                                  (f("roll_rad"), f("pitch_rad"), f("yaw_rad")))
            pc = self._v3("p_com", "m", i)
            if pc is not None:
                com = FlightState(pc, self._v3("v_com", "m_s", i) or (0.0,) * 3, R_from_unit_quat_wxyz(q))
        ref = None
        pr = self._v3("p_ref", "m", i)
        if pr is not None:
            ref = Setpoint(p_m=pr, v_m_s=self._v3("v_ref", "m_s", i) or (0.0,) * 3,
                           a_m_s2=self._v3("a_ref", "m_s2", i) or (0.0,) * 3, yaw_rad=f("yaw_ref_rad"))
        ctl = None
        ep = self._v3("e_p", "m", i)
        if ep is not None:
            z3 = (0.0, 0.0, 0.0)
            rates_b = self._v3("rates_cmd_b_flu", "rad_s", i) or z3
            ctl = ControlOutput(thrust_acc_m_s2=f("thrust_acc_m_s2"), thrust_N=f("thrust_cmd_N"),
                                n_des=self._v3("n_des", "1", i) or z3, u_c_m_s2=self._v3("u_c", "m_s2", i) or z3,
                                omega_rad_s=z3, omega_b_rad_s=rates_b, e_p_m=ep,
                                e_v_m_s=self._v3("e_v", "m_s", i) or z3, V2=f("V2"), V3=f("V3"),
                                delta_hat_m_s2=self._v3("delta_hat", "m_s2", i) or z3, delta_hat_dot_m_s3=z3)
        cmd = None
        rates = self._v3("rates_cmd_b_flu", "rad_s", i)
        if rates is not None and math.isfinite(f("thrust_cmd_N")):
            cmd = RateThrustCommand(rates, f("thrust_cmd_N"), f("arm_angle_cmd_rad"), bool(f("gripper_closed")))
        pwm = tuple(int(v) if math.isfinite(v) else 0 for v in (f(f"pwm_ch{k}_us") for k in range(1, 9)))
        state = SupervisorState(tx["supervisor_state"][i])
        return Snapshot(
            seq=int(f("tick")), t_s=f("t_s"),
            supervisor=SupervisorView(state=state, reason=f"replay {self.name}", failsafe=Failsafe(tx["failsafe"][i])),
            vehicle=vehicle, com=com, p_eef_m=self._v3("p_eef", "m", i), reference=ref, control=ctl, command=cmd,
            m_total_kg=f("mass_total_kg"),
            manipulator=ManipulatorView(f("arm_angle_cmd_rad"), bool(f("gripper_closed")), f("m_load_kg")),
            trajectory=TrajectoryView(tx["trajectory"][i], f("t_trajectory_s")),
            link=LinkStatus(connected=bool(f("link_connected")), armed=bool(f("vehicle_armed")),
                            mode=tx["vehicle_mode"][i], battery_v=f("battery_V"), last_pwm_us=pwm))

    def series(self, column: str, t_rel_s: float, span_s: float, max_points: int = 600) -> tuple[np.ndarray,
                                                                                               np.ndarray]:
        """(t_rel, values) of ``column`` over [t_rel_s - span_s, t_rel_s], thinned to at most ``max_points``."""
        i1 = self.index_at(t_rel_s) + 1
        i0 = max(0, int(np.searchsorted(self.t_rel_s, t_rel_s - span_s, side="left")))
        step = max(1, -(-(i1 - i0) // max_points))
        return self.t_rel_s[i0:i1:step], self._num[column][i0:i1:step]

    def _find_events(self) -> tuple[ReplayEvent, ...]:
        out: list[ReplayEvent] = []
        for col, what in (("supervisor_state", "state"), ("failsafe", "failsafe"), ("trajectory", "trajectory")):
            vals = self._text.get(col, [])
            for k in range(1, len(vals)):
                if vals[k] != vals[k - 1]:
                    out.append(ReplayEvent(float(self.t_rel_s[k]), f"{what}: {vals[k - 1]} -> {vals[k]}"))
        out.sort(key=lambda e: e.t_rel_s)
        return tuple(out)
