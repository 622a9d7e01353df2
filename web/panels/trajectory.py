"""Trajectory panel: every trajectory type with its parameters, a preview before sending, the §11.1
preset, save home / go home, and "go to gizmo" (the draggable target in the scene).

A request is built into a ``controllers.trajectory`` spec here and sent as ``FlyTrajectory`` (the
same command ``POST /trajectory`` sends). The preview builds it locally from the current reference
exactly as the loop will (``build(spec, start)``), draws it in the scene and checks it against the
fence and [4.2.36] (``check_trajectory``); the loop checks again when it arrives.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import viser

from controllers import trajectory as tr
from controllers.gains import max_reference_acceleration
from controllers.types import Setpoint, Vec3
from groundstation import commands_api as ca
from groundstation.commands_api import CommandOutcome
from groundstation.snapshot import Snapshot
from web.panels import PanelContext, client_of, set_text
from web.paths import ReferenceAhead, sample_path

KINDS = ("hold", "goto", "circle", "land", "thesis_sequence", "planner")
PREVIEW_MAX_S = 600.0


def start_setpoint(snap: Snapshot) -> Setpoint:
    """Where the loop will start a new trajectory: the current reference, else the CoM at rest."""
    if snap.reference is not None:
        return snap.reference
    if snap.com is not None:
        return Setpoint(p_m=snap.com.p_m, yaw_rad=snap.vehicle.rpy_rad[2] if snap.vehicle else 0.0)
    return Setpoint()


def _vec(v: tuple[float, ...] | np.ndarray) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


class TrajectoryPanel:
    def __init__(self, ctx: PanelContext, show_preview: Callable[[np.ndarray | None], None],
                 gizmo_position: Callable[[], Vec3], ahead: ReferenceAhead) -> None:
        self.ctx = ctx
        self._show_preview = show_preview
        self._gizmo_position = gizmo_position
        self._ahead = ahead
        gui = ctx.server.gui
        z0 = ctx.settings.safety.takeoff_altitude_m
        self.status = gui.add_markdown("trajectory: —")
        self.kind = gui.add_dropdown("type", KINDS, initial_value="goto")
        self.keep_yaw = gui.add_checkbox("keep heading", True, hint="off: use the yaw below")
        self.yaw_deg = gui.add_number("yaw ψ* (deg, ENU)", 0.0, min=-180.0, max=180.0, step=1.0)
        self.folders: dict[str, viser.GuiFolderHandle] = {}
        with gui.add_folder("hold") as f:
            self.folders["hold"] = f
            self.hold_here = gui.add_checkbox("at the current reference", True)
            self.hold_p = gui.add_vector3("point (m)", (0.0, 0.0, z0), step=0.05)
        with gui.add_folder("goto") as f:
            self.folders["goto"] = f
            self.goto_p = gui.add_vector3("target (m)", (0.0, 0.0, z0), step=0.05)
            self.goto_speed = gui.add_number("peak speed (m/s)", 0.5, min=0.05, max=2.0, step=0.05)
            self.goto_duration = gui.add_number("duration (s, 0: from speed)", 0.0, min=0.0, max=600.0, step=0.5)
            self.gizmo_button = gui.add_button("Target from gizmo")
        with gui.add_folder("circle") as f:
            self.folders["circle"] = f
            self.circle_c = gui.add_vector3("centre (m)", (0.6, -0.3, z0), step=0.05)
            self.circle_r = gui.add_number("radius (m)", 1.0, min=0.05, max=5.0, step=0.05)
            self.circle_w = gui.add_number("ω (rad/s, + CCW)", 0.1, min=-3.0, max=3.0, step=0.01)
            self.circle_t = gui.add_number("duration (s)", 30.0, min=1.0, max=3600.0, step=1.0)
            self.circle_tilt = gui.add_number("tilt about x (deg)", 0.0, min=-90.0, max=90.0, step=1.0)
            self.circle_approach = gui.add_number("approach speed (m/s)", 0.5, min=0.05, max=2.0, step=0.05)
        with gui.add_folder("land") as f:
            self.folders["land"] = f
            self.land_speed = gui.add_number("descent speed (m/s)", 0.3, min=0.05, max=1.5, step=0.05)
        with gui.add_folder("thesis_sequence (§11.1)") as f:
            self.folders["thesis_sequence"] = f
            gui.add_markdown("(0,0,2) → (0,1,2) → (1,−1,2) → circle c=(0.6,−0.3,2) r=1 m 0.1 rad/s → (0,0,2)")
            self.seq_leg = gui.add_number("leg (s)", 30.0, min=1.5, max=600.0, step=1.0)
            self.seq_smooth = gui.add_checkbox("smooth moves (off: the thesis's steps)", True)
            self.seq_move = gui.add_number("move (s)", 6.0, min=0.5, max=60.0, step=0.5)
        with gui.add_folder("planner") as f:
            self.folders["planner"] = f
            self.planner_text = gui.add_text("planner text", "0: goto 0 0 1.5\n10: hold", multiline=True,
                                             hint="old GUI planner: 'time_s: command' lines")
        self.preview_button = gui.add_button("Preview", icon=viser.Icon.EYE)
        self.send_button = gui.add_button("Send trajectory", color="blue", icon=viser.Icon.SEND)
        self.preset_button = gui.add_button("§11.1 preset")
        self.save_home_button = gui.add_button("Save home (current reference)")
        self.home_button = gui.add_button("Go home")
        self.home_text = gui.add_markdown("home: not saved")
        self.preview_text = gui.add_markdown("")
        self.home_m: Vec3 | None = None
        self.kind.on_update(lambda _e: self._show_fields())
        self.preview_button.on_click(lambda e: self.preview(client_of(e)))
        self.send_button.on_click(lambda e: self.send(client_of(e)))
        self.preset_button.on_click(lambda _e: self.preset_thesis())
        self.save_home_button.on_click(lambda e: self.save_home(client_of(e)))
        self.home_button.on_click(lambda e: self.go_home(client_of(e)))
        self.gizmo_button.on_click(lambda _e: self.target_from_gizmo(self._gizmo_position()))
        self._show_fields()

    def _show_fields(self) -> None:
        for k, f in self.folders.items():
            f.visible = k == self.kind.value

    def _yaw(self) -> float | None:
        if self.keep_yaw.value:
            return None
        y = float(self.yaw_deg.value)
        if not (math.isfinite(y) and -180.0 <= y <= 180.0):
            raise tr.TrajectoryError(f"yaw must be within [-180, 180] deg, got {y}")
        return math.radians(y)

    # ----------------------------------------------------------------------------- spec
    def spec(self) -> tr.TrajectorySpec:
        """The request in the form (``TrajectoryError`` for a bad field; the loop re-checks everything)."""
        k = self.kind.value
        if k == "hold":
            return tr.HoldSpec(None if self.hold_here.value else _vec(self.hold_p.value), self._yaw())
        if k == "goto":
            dur = float(self.goto_duration.value)
            return tr.GotoSpec(_vec(self.goto_p.value), self._yaw(), dur if dur > 0 else None,
                               None if dur > 0 else float(self.goto_speed.value))
        if k == "circle":
            return tr.CircleSpec(_vec(self.circle_c.value), float(self.circle_r.value), float(self.circle_w.value),
                                 float(self.circle_t.value), math.radians(float(self.circle_tilt.value)),
                                 float(self.circle_approach.value))
        if k == "land":
            return tr.LandSpec(self.ctx.settings.safety.ground_z_m, float(self.land_speed.value))
        if k == "thesis_sequence":
            return tr.ThesisSequenceSpec(float(self.seq_leg.value), bool(self.seq_smooth.value),
                                         float(self.seq_move.value))
        text = str(self.planner_text.value)
        tr.parse_planner(text)  # raises TrajectoryError on a bad line
        return tr.PlannerTextSpec(text)

    def build_preview(self, snap: Snapshot) -> tuple[tr.Trajectory, np.ndarray, str]:
        """Build the form's trajectory from the current reference; (trajectory, path, summary). Raises on error."""
        spec = self.spec()
        traj = tr.build(spec, start_setpoint(snap))
        # an endless trajectory (a sequence ending in a hold) is drawn over PREVIEW_MAX_S
        horizon = min(traj.duration_s, PREVIEW_MAX_S) if math.isfinite(traj.duration_s) else PREVIEW_MAX_S
        pts = sample_path(traj, 0.0, horizon, n=1200)
        a_lim = max_reference_acceleration(snap.gains, snap.controller)
        problems = ""
        try:
            tr.check_trajectory(traj, self.ctx.settings.safety.geofence(), a_lim)
        except (tr.TrajectoryError, ValueError) as exc:
            problems = f"  \n⚠ would be refused: {exc}"
        dur = _length(traj.duration_s, tr.motion_s(traj))
        return traj, pts, (f"preview **{self.kind.value}**: {dur}, max ||a*|| {traj.max_accel_m_s2():.2f} m/s² "
                           f"(limit {a_lim:.2f}){problems}")

    # ----------------------------------------------------------------------------- handlers
    def preview(self, client: viser.ClientHandle | None = None) -> np.ndarray | None:
        try:
            _traj, pts, text = self.build_preview(self.ctx.snapshots.latest())
        except (tr.TrajectoryError, ValueError) as exc:
            self._show_preview(None)
            set_text(self.preview_text, f"⚠ {exc}")
            self.ctx.reject("preview", str(exc), client)
            return None
        self._show_preview(pts)
        set_text(self.preview_text, text)
        return pts

    def send(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        try:
            spec = self.spec()
        except (tr.TrajectoryError, ValueError) as exc:
            return self.ctx.reject("trajectory", str(exc), client)
        return self._fly(f"trajectory {self.kind.value}", spec, client)

    def _fly(self, label: str, spec: tr.TrajectorySpec, client: viser.ClientHandle | None) -> CommandOutcome:
        out = self.ctx.send(label, ca.FlyTrajectory(spec), client)
        if out.ok:  # the path ahead now comes from the loop (Snapshot.trajectory.preview)
            self._show_preview(None)
        return out

    def preset_thesis(self) -> None:
        """Fill the form with the §11.1 flight: the five-leg sequence, 30 s legs, smooth moves."""
        self.seq_leg.value = 30.0
        self.seq_smooth.value = True
        self.seq_move.value = 6.0
        self.kind.value = "thesis_sequence"
        self._show_fields()

    def save_home(self, client: viser.ClientHandle | None = None) -> Vec3 | None:
        snap = self.ctx.snapshots.latest()
        p = snap.reference.p_m if snap.reference is not None else (snap.com.p_m if snap.com is not None else None)
        if p is None:
            self.ctx.reject("save home", "no reference or CoM estimate yet", client)
            return None
        self.home_m = p
        set_text(self.home_text, f"home: ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m")
        return p

    def go_home(self, client: viser.ClientHandle | None = None) -> CommandOutcome:
        if self.home_m is None:
            return self.ctx.reject("go home", "no home saved (use 'Save home' first)", client)
        return self._fly("go home", tr.GotoSpec(self.home_m, None, None, float(self.goto_speed.value)), client)

    def target_from_gizmo(self, p_m: Vec3) -> None:
        """The gizmo was released at ``p_m``: make it the goto target (sending stays a separate click)."""
        self.goto_p.value = p_m
        self.kind.value = "goto"
        self._show_fields()

    def refresh(self, snap: Snapshot) -> None:
        t = snap.trajectory
        dur = _length(t.duration_s, t.motion_s)
        set_text(self.status, f"active: **{t.name}** · {t.t_s:.1f} s of {dur} · max ||a*|| {t.max_accel_m_s2:.2f} m/s²")


def _length(duration_s: float, motion_s: float) -> str:
    """"156.0 s", "156.0 s, then holds" (a sequence ending in an endless hold, e.g. the §11.1 preset), "endless"."""
    if math.isfinite(duration_s):
        return f"{duration_s:.1f} s"
    return f"{motion_s:.1f} s, then holds" if math.isfinite(motion_s) else "endless"
