"""The dashboard's 3D scene (viser): world, vehicle with arm and gripper, bodies, markers, paths, fence, gizmo.

Everything is drawn in world ENU (docs/conventions.md); viser's scene is z-up, so no axis change is
needed. Nodes are created once (``Scene.__init__``) and then only *moved* by ``Scene.update`` from the
latest ``Snapshot``, on the dashboard's own update thread (never from the control loop).

Geometry (pure functions below, tested headless):

* the vehicle frame ``/vehicle`` sits at the mocap pose (``VehicleView.p_m``, ``q_wxyz``: body FLU ->
  world ENU); the quadrotor is drawn in body FLU: hull, two crossed arms, four rotor discs, a red
  nose towards body +x;
* the arm joint is at ``o = -delta_b e3`` [10.2.2] and the link points along
  ``a(gamma) = (cos gamma, 0, -sin gamma)`` (gamma 0 forward, pi/2 down, pi back), i.e. the joint frame is
  the body frame rotated by ``+gamma`` about body y (``arm_joint_wxyz``);
* the gripper's two fingers at the tip are spread apart when open and together when closed;
* mocap bodies (``Snapshot.bodies``): loads as boxes, targets as discs, unconfigured bodies as grey dots;
* thrust arrows: ``n = R e3`` (third column of ``R_wb``) and ``n*`` (``ControlOutput.n_des`` [3.2.5]) are
  drawn from the robot CoM, each a unit-length frame whose z axis is turned onto the vector.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import viser

from controllers.geometry import R_from_quat_wxyz
from controllers.types import Vec3
from groundstation.messages import MocapPose
from groundstation.settings import Settings
from groundstation.snapshot import Snapshot

Quat = tuple[float, float, float, float]

# display-only dimensions of the IRIS+ (thesis §9.1): 550 mm motor to motor, 10-inch rotors
ROTOR_ARM_M = 0.275  # CoM to rotor hub, m
ROTOR_ALPHA_RAD = math.atan2(0.22, 0.13)  # rotor azimuth from body x [2.0.1]
ROTOR_RADIUS_M = 0.127
HULL_M = (0.20, 0.14, 0.08)  # hull box, FLU, m
THRUST_ARROW_M = 0.5  # drawn length of n and n*, m
FINGER_OPEN_M = 0.035  # half gap between the fingers when open, m
FINGER_CLOSED_M = 0.008
FINGER_LENGTH_M = 0.04

COLOUR_VEHICLE = (60, 60, 70)
COLOUR_ROTOR = (90, 160, 230)
COLOUR_NOSE = (220, 40, 40)
COLOUR_ARM = (240, 170, 30)
COLOUR_N = (30, 120, 220)
COLOUR_N_DES = (230, 60, 160)
COLOUR_FLOWN = (40, 160, 60)
COLOUR_AHEAD = (230, 120, 20)
COLOUR_PREVIEW = (150, 60, 220)
COLOUR_LOAD = (200, 120, 40)
COLOUR_TARGET = (40, 190, 120)
COLOUR_OTHER = (150, 150, 150)
MAX_BODIES = 64  # scene nodes for mocap bodies at most (a misconfigured source cannot flood the scene)


# ------------------------------------------------------------------------------------------ geometry
def rotor_offsets_flu_m(arm_m: float = ROTOR_ARM_M, alpha_rad: float = ROTOR_ALPHA_RAD) -> tuple[Vec3, ...]:
    """Rotor hubs in body FLU: (+-d cos a, +-d sin a, 0) [2.0.1] (front-right, rear-left, front-left, rear-right)."""
    c, s = arm_m * math.cos(alpha_rad), arm_m * math.sin(alpha_rad)
    return ((c, -s, 0.0), (-c, s, 0.0), (c, s, 0.0), (-c, -s, 0.0))


def arm_joint_wxyz(arm_angle_rad: float) -> Quat:
    """Joint frame in body FLU: rotation by +gamma about body y, so its x axis is a(gamma) = (cos g, 0, -sin g)."""
    h = 0.5 * arm_angle_rad
    return (math.cos(h), 0.0, math.sin(h), 0.0)


def arm_direction_flu(arm_angle_rad: float) -> Vec3:
    """a(gamma) in body FLU (docs/conventions.md §The arm angle)."""
    return (math.cos(arm_angle_rad), 0.0, -math.sin(arm_angle_rad))


def finger_offsets_m(gripper_closed: bool) -> tuple[Vec3, Vec3]:
    """The two finger centres in the joint frame's tip (x along the link, fingers spread along y)."""
    gap = FINGER_CLOSED_M if gripper_closed else FINGER_OPEN_M
    return ((0.5 * FINGER_LENGTH_M, gap, 0.0), (0.5 * FINGER_LENGTH_M, -gap, 0.0))


def quat_z_to(v: Vec3) -> Quat:
    """Shortest rotation taking world +z onto the direction of ``v`` (identity for a zero/NaN vector)."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if not (n > 1e-9 and math.isfinite(n)):
        return (1.0, 0.0, 0.0, 0.0)
    x, y, z = v[0] / n, v[1] / n, v[2] / n
    # axis = e3 x v = (-y, x, 0), angle = atan2(|e3 x v|, e3 . v): well conditioned for every direction
    s = math.hypot(x, y)
    angle = math.atan2(s, z)
    ax, ay = (-y / s, x / s) if s > 1e-300 else (1.0, 0.0)  # v = -e3: half turn about x
    h = 0.5 * angle
    return (math.cos(h), ax * math.sin(h), ay * math.sin(h), 0.0)


def thrust_axis_from_quat(q_wxyz: Quat) -> Vec3:
    """n = R e3, the third column of R_wb (docs/conventions.md)."""
    R = R_from_quat_wxyz(q_wxyz)
    return (R[0][2], R[1][2], R[2][2])


def path_segments(points_m: np.ndarray) -> np.ndarray:
    """(N, 3) polyline -> (N-1, 2, 3) line segments (at least one degenerate segment, so viser always has data)."""
    pts = np.asarray(points_m, dtype=np.float32).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 2:
        p = pts[0] if len(pts) else np.zeros(3, np.float32)
        return np.stack([p, p])[None, :, :]
    return np.stack([pts[:-1], pts[1:]], axis=1)


def _finite3(v: Sequence[float] | None) -> bool:
    return v is not None and len(v) == 3 and all(math.isfinite(float(c)) for c in v)


def _box_edges(lower: Vec3, upper: Vec3) -> np.ndarray:
    """The 12 edges of an axis-aligned box, (12, 2, 3)."""
    lo, up = np.asarray(lower, np.float32), np.asarray(upper, np.float32)
    corners = np.array([[(up if (i >> k) & 1 else lo)[k] for k in range(3)] for i in range(8)], np.float32)
    edges = [(i, i ^ (1 << k)) for i in range(8) for k in range(3) if not (i >> k) & 1]
    return np.stack([np.stack([corners[a], corners[b]]) for a, b in edges])


@dataclass(frozen=True, slots=True)
class BodyMarker:
    """A mocap body drawn in the scene (load or target), from settings.mocap.bodies."""

    body_id: int
    name: str
    role: str  # "load" | "target"


# ------------------------------------------------------------------------------------------ scene
class Scene:
    """The scene nodes and their update from a snapshot. Create once per server; ``update`` from one thread."""

    def __init__(self, server: viser.ViserServer, settings: Settings) -> None:
        self._server = server
        sc = server.scene
        self._settings = settings
        sc.set_up_direction("+z")
        server.initial_camera.position = (2.6, -3.2, 2.4)  # south-east of the origin, looking at hover height
        server.initial_camera.look_at = (0.0, 0.0, 0.8)
        sc.add_grid("/world/grid", width=10.0, height=10.0, cell_size=0.5, section_size=1.0, plane="xy")
        sc.add_frame("/world/enu", axes_length=0.5, axes_radius=0.01)
        sc.add_label("/world/enu/east", "E (x)", position=(0.55, 0.0, 0.0))
        sc.add_label("/world/enu/north", "N (y)", position=(0.0, 0.55, 0.0))
        sf = settings.safety
        self.fence = sc.add_line_segments("/world/fence", _box_edges(sf.fence_lower_m, sf.fence_upper_m),
                                          colors=(220, 60, 60), thickness=1.5,
                                          thickness_units="screen")

        # vehicle, in body FLU under its frame
        self.vehicle = sc.add_frame("/vehicle", show_axes=True, axes_length=0.15, axes_radius=0.006, visible=False)
        sc.add_box("/vehicle/hull", color=COLOUR_VEHICLE, dimensions=HULL_M)
        sc.add_box("/vehicle/nose", color=COLOUR_NOSE, dimensions=(0.04, 0.04, 0.03),
                   position=(0.5 * HULL_M[0] + 0.02, 0.0, 0.0))
        rotors = rotor_offsets_flu_m()
        for i, (a, b) in enumerate(((rotors[0], rotors[1]), (rotors[2], rotors[3]))):
            mid = (0.0, 0.0, 0.0)
            yaw = math.atan2(a[1] - b[1], a[0] - b[0])
            sc.add_box(f"/vehicle/boom{i}", color=COLOUR_VEHICLE, dimensions=(2.0 * ROTOR_ARM_M, 0.02, 0.015),
                       position=mid, wxyz=(math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)))
        for i, r in enumerate(rotors):
            sc.add_cylinder(f"/vehicle/rotor{i}", radius=ROTOR_RADIUS_M, height=0.01,
                            color=COLOUR_NOSE if r[0] > 0 else COLOUR_ROTOR, opacity=0.6, position=(r[0], r[1], 0.03))
        arm, bar = settings.vehicle.arm, settings.vehicle.bar
        delta_b = arm.delta_b_m if arm is not None else (bar.delta_b_m if bar is not None else 0.01)
        link_len = arm.length_m if arm is not None else (bar.length_m if bar is not None else 0.14)
        # joint at o = -delta_b e3 below the CoM [10.2.2] (drawn below the hull)
        self.arm_joint = sc.add_frame("/vehicle/joint", show_axes=False,
                                      position=(0.0, 0.0, -delta_b - 0.5 * HULL_M[2]),
                                      wxyz=arm_joint_wxyz(settings.vehicle.arm_angle_rad),
                                      visible=arm is not None or bar is not None)
        sc.add_box("/vehicle/joint/link", color=COLOUR_ARM, dimensions=(link_len - FINGER_LENGTH_M, 0.02, 0.02),
                   position=(0.5 * (link_len - FINGER_LENGTH_M), 0.0, 0.0))
        self.gripper = sc.add_frame("/vehicle/joint/gripper", show_axes=False,
                                    position=(link_len - FINGER_LENGTH_M, 0.0, 0.0), visible=arm is not None)
        f0, f1 = finger_offsets_m(False)
        self.fingers = (
            sc.add_box("/vehicle/joint/gripper/f0", color=COLOUR_ARM, dimensions=(FINGER_LENGTH_M, 0.006, 0.02),
                       position=f0),
            sc.add_box("/vehicle/joint/gripper/f1", color=COLOUR_ARM, dimensions=(FINGER_LENGTH_M, 0.006, 0.02),
                       position=f1),
        )

        # markers (world)
        self.m_vehicle_com = sc.add_icosphere("/markers/vehicle_com", radius=0.025, color=(30, 30, 30), visible=False)
        self.m_robot_com = sc.add_icosphere("/markers/robot_com", radius=0.035, color=(250, 200, 0), visible=False)
        self.m_eef = sc.add_icosphere("/markers/end_effector", radius=0.02, color=(240, 90, 0), visible=False)
        self.m_reference = sc.add_icosphere("/markers/reference", radius=0.04, color=(230, 30, 30), opacity=0.7,
                                            visible=False)
        self.n_frame = sc.add_frame("/thrust/n", show_axes=False, visible=False)
        sc.add_line_segments("/thrust/n/shaft", np.array([[[0, 0, 0], [0, 0, THRUST_ARROW_M]]], np.float32),
                             colors=COLOUR_N, thickness=4.0, thickness_units="screen")
        sc.add_icosphere("/thrust/n/head", radius=0.02, color=COLOUR_N, position=(0.0, 0.0, THRUST_ARROW_M))
        self.n_des_frame = sc.add_frame("/thrust/n_des", show_axes=False, visible=False)
        sc.add_line_segments("/thrust/n_des/shaft", np.array([[[0, 0, 0], [0, 0, THRUST_ARROW_M]]], np.float32),
                             colors=COLOUR_N_DES, thickness=3.0, thickness_units="screen")
        sc.add_icosphere("/thrust/n_des/head", radius=0.015, color=COLOUR_N_DES, position=(0.0, 0.0, THRUST_ARROW_M))

        # paths
        empty = path_segments(np.zeros((0, 3)))
        self.flown = sc.add_line_segments("/paths/flown", empty, colors=COLOUR_FLOWN, thickness=2.5,
                                          thickness_units="screen")
        self.ahead = sc.add_line_segments("/paths/ahead", empty, colors=COLOUR_AHEAD, thickness=3.5,
                                          thickness_units="screen")
        self.preview = sc.add_line_segments("/paths/preview", empty, colors=COLOUR_PREVIEW, thickness=2.5,
                                            thickness_units="screen", visible=False)

        # mocap bodies: loads (boxes) and targets (discs) of settings.mocap.bodies are created here; any other
        # body the snapshot reports (Snapshot.bodies) gets a small grey marker the first time it is seen
        self._bodies: dict[int, viser.SceneNodeHandle] = {}
        for body in settings.mocap.bodies:
            if body.role.value != "vehicle":
                self._add_body(body.id, body.name, body.role.value)
        self.body_markers = tuple(BodyMarker(b.id, b.name, b.role.value) for b in settings.mocap.bodies
                                  if b.role.value != "vehicle")

        # gizmo: drag to choose a goto target (the Trajectory panel reads it)
        self.gizmo = sc.add_transform_controls("/goto_gizmo", scale=0.35, disable_rotations=True,
                                               position=(0.0, 0.0, settings.safety.takeoff_altitude_m))
        lo, up = sf.fence_lower_m, sf.fence_upper_m
        self.gizmo.translation_limits = ((lo[0], up[0]), (lo[1], up[1]), (max(lo[2], 0.0), up[2]))
        sc.add_label("/goto_gizmo/label", "goto target", position=(0.0, 0.0, 0.1))
        self._fixed_bar = arm is None and bar is not None  # the bar hangs along -n [10.2.5]: gamma = pi/2
        self._gizmo_cb: Callable[[Vec3], None] | None = None
        self._last_arm_angle = math.nan
        self._last_gripper: bool | None = None

    def _add_body(self, body_id: int, name: str, role: str) -> viser.SceneNodeHandle:
        sc = self._server.scene
        path = f"/bodies/{body_id}_{''.join(c if c.isalnum() else '_' for c in name)}"
        node: viser.SceneNodeHandle
        if role == "load":
            node = sc.add_box(path, color=COLOUR_LOAD, dimensions=(0.06, 0.06, 0.06), visible=False)
        elif role == "target":
            node = sc.add_cylinder(path, radius=0.08, height=0.01, color=COLOUR_TARGET, visible=False)
        else:
            node = sc.add_icosphere(path, radius=0.02, color=COLOUR_OTHER, visible=False)
        sc.add_label(f"{path}/label", f"{role} {name} ({body_id})", position=(0.0, 0.0, 0.06))
        self._bodies[body_id] = node
        return node

    def _move_body(self, body_id: int, name: str, role: str, p_m: Vec3, q_wxyz: Quat, tracked: bool) -> None:
        node = self._bodies.get(body_id)
        if node is None:
            if not tracked or len(self._bodies) >= MAX_BODIES:
                return
            node = self._add_body(body_id, name, role)
        if tracked and _finite3(p_m) and all(math.isfinite(c) for c in q_wxyz):
            node.position = p_m
            node.wxyz = q_wxyz
            node.visible = True
        else:
            node.visible = False

    # -------------------------------------------------------------------------------- updates
    def on_gizmo_release(self, cb: Callable[[Vec3], None]) -> None:
        """Call ``cb(position_m)`` (world ENU) when the operator releases the gizmo (not while dragging)."""
        self._gizmo_cb = cb
        self.gizmo.on_update(self.gizmo_event)

    def gizmo_event(self, event: object) -> None:
        """viser's transform-controls update: only the end of a drag ("end" phase) sets the target."""
        if self._gizmo_cb is None or getattr(event, "phase", "end") != "end":
            return
        p = self.gizmo.position
        self._gizmo_cb((float(p[0]), float(p[1]), float(p[2])))

    def gizmo_position_m(self) -> Vec3:
        p = self.gizmo.position
        return (float(p[0]), float(p[1]), float(p[2]))

    def update(self, snap: Snapshot, mocap_bodies: Sequence[MocapPose] = ()) -> None:
        """Move every node to the snapshot's state (None fields hide their node)."""
        v = snap.vehicle
        if v is not None and _finite3(v.p_m) and all(math.isfinite(c) for c in v.q_wxyz):
            self.vehicle.position = v.p_m
            self.vehicle.wxyz = v.q_wxyz
            self.vehicle.visible = True
            self.m_vehicle_com.position = v.p_m
            self.m_vehicle_com.visible = True
        else:
            self.vehicle.visible = False
            self.m_vehicle_com.visible = False
        man = snap.manipulator
        gamma = 0.5 * math.pi if self._fixed_bar else man.arm_angle_rad
        if gamma != self._last_arm_angle and math.isfinite(gamma):
            self.arm_joint.wxyz = arm_joint_wxyz(gamma)
            self._last_arm_angle = gamma
        if man.gripper_closed != self._last_gripper:
            f0, f1 = finger_offsets_m(man.gripper_closed)
            self.fingers[0].position = f0
            self.fingers[1].position = f1
            self._last_gripper = man.gripper_closed
        com = snap.com
        _place(self.m_robot_com, com.p_m if com is not None else None)
        _place(self.m_eef, snap.p_eef_m)
        _place(self.m_reference, snap.reference.p_m if snap.reference is not None else None)
        if com is not None and _finite3(com.p_m):
            R = com.R_wb
            self.n_frame.position = com.p_m
            self.n_frame.wxyz = quat_z_to((R[0][2], R[1][2], R[2][2]))
            self.n_frame.visible = True
        else:
            self.n_frame.visible = False
        ctl = snap.control
        if ctl is not None and com is not None and _finite3(ctl.n_des) and _finite3(com.p_m):
            self.n_des_frame.position = com.p_m
            self.n_des_frame.wxyz = quat_z_to(ctl.n_des)
            self.n_des_frame.visible = True
        else:
            self.n_des_frame.visible = False
        for b in snap.bodies:  # the loop's view of the latest mocap frame (loads, targets, others)
            self._move_body(b.body_id, b.name, b.role.value, b.p_m, b.q_wxyz, b.tracked)
        for pose in mocap_bodies:  # an extra source the app may pass (configured bodies only)
            if pose.body_id in self._bodies:
                self._move_body(pose.body_id, pose.name, "", pose.p_m, pose.q_wxyz, pose.tracked)

    def set_paths(self, flown_m: np.ndarray, ahead_m: np.ndarray) -> None:
        self.flown.points = path_segments(flown_m)
        self.ahead.points = path_segments(ahead_m)

    def show_preview(self, points_m: np.ndarray | None) -> None:
        if points_m is None or len(points_m) == 0:
            self.preview.visible = False
            return
        self.preview.points = path_segments(points_m)
        self.preview.visible = True


def _place(node: viser.SceneNodeHandle, p: Sequence[float] | None) -> None:
    if p is not None and _finite3(p):
        node.position = (float(p[0]), float(p[1]), float(p[2]))
        node.visible = True
    else:
        node.visible = False
