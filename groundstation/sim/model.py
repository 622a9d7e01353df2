"""MJCF generation for the fake vehicle: the IRIS+ with its four rotor actuators, the arm (or the fixed bar),
the ground, the table, the loads and their grasp welds.

Frames: MuJoCo's world is ENU (z up); the vehicle body frame is FLU with its origin at the vehicle's CoM (the
``<inertial>`` sits at the origin), so the free joint's position is ``p_q`` and its rotational velocity the FLU
body rate. Rotor sites carry one actuator each with a 6-D gear ``(0 0 1 0 0 +-c_tau)``: the control is the
rotor thrust in N along the site z axis, plus its drag torque about it ([2.0.1]: tau_i = +-c_tau T_i), and
``dyntype="filterexact"`` with ``dynprm = tau`` is the first-order motor lag.

Collision groups (contype / conaffinity bits): environment 1 / 0, vehicle parts 2 / 1, loads 4 / 5. Thus the
vehicle touches the ground and the table, loads touch the environment and each other, and the gripper does not
push the loads it is meant to grasp (the grasp is a weld equality, activated by the physics).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco

from groundstation.sim.config import ArmKind, LoadConfig, PhysicsConfig

VEHICLE = "vehicle"
ARM = "arm"
BAR = "bar"
GRIPPER_TIP = "gripper_tip"
ARM_JOINT = "arm_joint"
ARM_SERVO = "arm_servo"
ARM_MOTOR = "arm_motor"
MOTOR_NAMES = ("motor_1", "motor_2", "motor_3", "motor_4")  # ArduCopter MOT_1..MOT_4
GROUND = "ground"
TABLE = "table"
_FOOT_R = 0.012  # m


def weld_name(load: str) -> str:
    return f"grasp_{load}"


def _f(*v: float) -> str:
    return " ".join(repr(float(x)) for x in v)


def rotor_positions_flu(cfg: PhysicsConfig) -> tuple[tuple[float, float, float], ...]:
    """Rotor centres in FLU, ArduCopter order: MOT_1 FR, MOT_2 RL, MOT_3 FL, MOT_4 RR ([2.0.1]: d, alpha)."""
    d = cfg.airframe.rotor_arm_m
    a = cfg.airframe.rotor_alpha_rad
    x, y = d * math.cos(a), d * math.sin(a)
    return ((x, -y, 0.0), (-x, y, 0.0), (x, y, 0.0), (-x, -y, 0.0))


# FLU yaw torque per newton of thrust, sign per rotor: MOT_1/MOT_2 CCW propellers -> clockwise reaction (-)
ROTOR_YAW_SIGNS = (-1.0, -1.0, 1.0, 1.0)


def gear_depth_m(cfg: PhysicsConfig) -> float:
    """Feet below the CoM. With the bar the thesis does not say how it stood: assume gear as long as the bar."""
    depth = cfg.airframe.gear_depth_m
    if cfg.arm_kind is ArmKind.BAR:
        depth = max(depth, cfg.arm.joint_offset_m + cfg.bar.length_m + cfg.bar.end_radius_m + 0.01)
    return depth


def initial_height_m(cfg: PhysicsConfig) -> float:
    """The CoM's initial height: ``cfg.initial_height_m``, or standing on the feet on the ground."""
    return gear_depth_m(cfg) if cfg.initial_height_m is None else max(cfg.initial_height_m, gear_depth_m(cfg))


def vehicle_reach_m(cfg: PhysicsConfig) -> float:
    """A radius around the CoM that contains every vehicle geom (to skip contact checks when high)."""
    af = cfg.airframe
    r = math.hypot(af.rotor_arm_m + af.rotor_diameter_m / 2.0, gear_depth_m(cfg) + _FOOT_R)
    if cfg.arm_kind is ArmKind.ARM:
        r = max(r, cfg.arm.joint_offset_m + cfg.arm.length_m + 0.03)
    return r + 0.02


def build_mjcf(cfg: PhysicsConfig, loads: Sequence[LoadConfig], visual: bool = True) -> str:
    """The MJCF document for a configuration and the loads present.

    ``visual=False`` leaves out the geoms that are only drawn (legs, propeller discs, booms: no contact, no mass,
    the bodies' inertia is explicit): the physics compiles that model, since MuJoCo computes every geom's pose in
    every step (~10 % of a free-flight step); the dynamics are the same (tests/test_sim_physics.py)."""
    af, mo, arm, bar, sc = cfg.airframe, cfg.motors, cfg.arm, cfg.bar, cfg.scene
    env = 'contype="1" conaffinity="0"'
    veh = 'contype="2" conaffinity="1"'
    vis = 'contype="0" conaffinity="0" group="1"'
    fr = f'friction="{sc.friction} 0.005 0.0001"'
    depth = gear_depth_m(cfg)
    x0, y0 = cfg.initial_xy_enu_m
    yaw = cfg.initial_yaw_rad
    lines: list[str] = [
        '<mujoco model="quad_arm">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{cfg.dt_s!r}" gravity="0 0 {-9.80665!r}" integrator="Euler"/>',
        "  <worldbody>",
        f'    <geom name="{GROUND}" type="plane" size="0 0 0.05" {env} {fr}/>',
    ]
    if sc.table is not None:
        t = sc.table
        lines.append(
            f'    <geom name="{TABLE}" type="box" pos="{_f(t.center_enu_m[0], t.center_enu_m[1], t.height_m / 2)}" '
            f'size="{_f(t.size_m[0] / 2, t.size_m[1] / 2, t.height_m / 2)}" {env} {fr}/>'
        )
    for tg in sc.targets:
        lines.append(f'    <site name="{tg.name}" pos="{_f(*tg.p_enu_m)}" size="0.03" type="cylinder" '
                     'rgba="0.9 0.2 0.2 0.6"/>')
    lines.append(
        f'    <body name="{VEHICLE}" pos="{_f(x0, y0, initial_height_m(cfg))}" '
        f'quat="{_f(math.cos(yaw / 2), 0, 0, math.sin(yaw / 2))}">'
    )
    lines.append(f'      <freejoint name="{VEHICLE}_free"/>')
    lines.append(f'      <inertial pos="0 0 0" mass="{af.mass_kg!r}" diaginertia="{_f(*af.inertia_kg_m2)}"/>')
    lines.append(f'      <geom name="hull" type="box" size="{_f(*af.body_half_extents_m)}" {veh} {fr}/>')
    gx, gy, _ = af.gear_half_span_m
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        fx, fy, fz = sx * gx, sy * gy, -depth + _FOOT_R
        if visual:
            lines.append(f'      <geom name="leg{i}" type="capsule" fromto="{_f(fx, fy, fz, fx, fy, 0.0)}" '
                         f'size="0.006" {vis}/>')
        lines.append(f'      <geom name="foot{i}" type="sphere" pos="{_f(fx, fy, fz)}" size="{_FOOT_R!r}" {veh} {fr}/>')
    for i, (p, s) in enumerate(zip(rotor_positions_flu(cfg), ROTOR_YAW_SIGNS, strict=True)):
        lines.append(f'      <site name="rotor_{i + 1}" pos="{_f(*p)}" size="0.01"/>')
        if visual:
            lines.append(f'      <geom name="prop{i + 1}" type="cylinder" pos="{_f(p[0], p[1], 0.02)}" '
                         f'size="{_f(af.rotor_diameter_m / 2, 0.004)}" {vis} '
                         f'rgba="{"0.2 0.6 0.9 0.4" if s < 0 else "0.9 0.6 0.2 0.4"}"/>')
            lines.append(f'      <geom name="boom{i + 1}" type="capsule" fromto="0 0 0 {_f(*p)}" size="0.008" '
                         f'{vis}/>')
    if cfg.arm_kind is ArmKind.ARM:
        l_, r = arm.length_m, arm.radius_m
        i_cm = arm.i_cm_kg_m2  # slender link about its CoM
        lines += [
            f'      <body name="{ARM}" pos="{_f(0, 0, -arm.joint_offset_m)}">',
            f'        <joint name="{ARM_JOINT}" type="hinge" axis="0 1 0" range="0 {math.pi!r}" '
            f'damping="{arm.joint_damping_Nm_s_rad!r}"/>',
            f'        <inertial pos="{_f(arm.com_open_m, 0, 0)}" mass="{arm.mass_kg!r}" '
            f'diaginertia="{_f(2e-5, i_cm, i_cm)}"/>',
            f'        <geom name="arm_link" type="capsule" fromto="{_f(0, 0, 0, l_ - 0.03, 0, 0)}" size="{r!r}" '
            f'{veh} {fr}/>',
            f'        <geom name="gripper" type="box" pos="{_f(l_ - 0.015, 0, 0)}" size="{_f(0.015, 0.02, 0.008)}" '
            f'{veh} {fr}/>',
            f'        <site name="{GRIPPER_TIP}" pos="{_f(l_, 0, 0)}" size="0.008"/>',
            "      </body>",
        ]
    elif cfg.arm_kind is ArmKind.BAR:
        zb = -arm.joint_offset_m
        end = zb - bar.length_m
        lines += [
            f'      <body name="{BAR}" pos="0 0 0">',
            f'        <inertial pos="{_f(0, 0, end)}" mass="{bar.mass_kg!r}" diaginertia="1e-4 1e-4 1e-4"/>',
            f'        <geom name="bar_rod" type="capsule" fromto="{_f(0, 0, zb, 0, 0, end)}" '
            f'size="{bar.rod_radius_m!r}" {veh} {fr}/>',
            f'        <geom name="bar_end" type="sphere" pos="{_f(0, 0, end)}" size="{bar.end_radius_m!r}" '
            f'{veh} {fr}/>',
            "      </body>",
        ]
    lines.append("    </body>")
    for ld in loads:
        hx, hy, hz = ld.half_extents_m
        lines += [
            f'    <body name="{ld.name}" pos="{_f(*ld.p_enu_m)}">',
            f'      <freejoint name="{ld.name}_free"/>',
            f'      <geom name="{ld.name}_geom" type="box" size="{_f(hx, hy, hz)}" mass="{ld.mass_kg!r}" '
            f'contype="4" conaffinity="5" {fr} rgba="0.7 0.5 0.3 1"/>',
            "    </body>",
        ]
    lines.append("  </worldbody>")
    if cfg.arm_kind is ArmKind.ARM and loads:
        lines.append("  <equality>")
        for ld in loads:
            lines.append(f'    <weld name="{weld_name(ld.name)}" body1="{ARM}" body2="{ld.name}" active="false"/>')
        lines.append("  </equality>")
    lines.append("  <actuator>")
    for name, s in zip(MOTOR_NAMES, ROTOR_YAW_SIGNS, strict=True):
        site = "rotor_" + name.split("_")[1]
        lines.append(
            f'    <general name="{name}" site="{site}" gear="{_f(0, 0, 1, 0, 0, s * mo.drag_torque_coeff_m)}" '
            f'dyntype="filterexact" dynprm="{mo.time_constant_s!r}" gainprm="1" biastype="none"/>'
        )
    if cfg.arm_kind is ArmKind.ARM:
        lines.append(
            f'    <position name="{ARM_SERVO}" joint="{ARM_JOINT}" kp="{arm.servo_kp_Nm_rad!r}" '
            f'kv="{arm.servo_kv_Nm_s_rad!r}" forcerange="{_f(-arm.servo_torque_max_Nm, arm.servo_torque_max_Nm)}"/>'
        )
        lines.append(
            f'    <motor name="{ARM_MOTOR}" joint="{ARM_JOINT}" gear="1" '
            f'ctrlrange="{_f(-arm.torque_max_Nm, arm.torque_max_Nm)}"/>'
        )
    lines.append("  </actuator>")
    lines.append("</mujoco>")
    return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class ModelIndex:
    """Ids and addresses into a compiled model (re-resolved after every rebuild)."""

    vehicle_body: int
    vehicle_qpos: int
    vehicle_dof: int
    motor_act: tuple[int, int, int, int]  # actuator ids (== their ctrl and act indices: all have dynamics first)
    arm_body: int  # -1 when absent
    arm_qpos: int
    arm_dof: int
    servo_act: int
    motor_torque_act: int
    tip_site: int
    bar_body: int
    load_bodies: tuple[int, ...]
    load_qpos: tuple[int, ...]
    load_dof: tuple[int, ...]
    load_welds: tuple[int, ...]
    vehicle_geoms: frozenset[int]
    env_geoms: frozenset[int]


def compile_model(cfg: PhysicsConfig, loads: Sequence[LoadConfig],
                  visual: bool = False) -> tuple[mujoco.MjModel, ModelIndex]:
    """Compile the MJCF (without the drawn-only geoms unless ``visual``) and resolve every id the physics needs."""
    model = mujoco.MjModel.from_xml_string(build_mjcf(cfg, loads, visual))
    # the airframe's yaw damping on the free joint's last dof: rotation about the body's own z axis (MuJoCo's free
    # joint angular velocity is in the body frame); MJCF's freejoint takes no damping, and a joint-wide one would
    # also damp the translation
    vj_dof = int(model.jnt_dofadr[int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{VEHICLE}_free"))])
    model.dof_damping[vj_dof + 5] = cfg.airframe.yaw_damping_Nm_s_rad

    def oid(kind: mujoco.mjtObj, name: str) -> int:
        return int(mujoco.mj_name2id(model, kind, name))

    body, jnt, act = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR
    vb = oid(body, VEHICLE)
    vj = oid(jnt, f"{VEHICLE}_free")
    motor_act = tuple(oid(act, n) for n in MOTOR_NAMES)
    has_arm = cfg.arm_kind is ArmKind.ARM
    aj = oid(jnt, ARM_JOINT) if has_arm else -1
    lb = tuple(oid(body, ld.name) for ld in loads)
    lj = tuple(oid(jnt, f"{ld.name}_free") for ld in loads)
    welds = tuple(oid(mujoco.mjtObj.mjOBJ_EQUALITY, weld_name(ld.name)) for ld in loads) if has_arm else ()
    attached = {vb}
    if has_arm:
        attached.add(oid(body, ARM))
    if cfg.arm_kind is ArmKind.BAR:
        attached.add(oid(body, BAR))
    vehicle_geoms = frozenset(
        g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in attached and int(model.geom_contype[g]) != 0
    )
    env_geoms = frozenset(g for g in range(model.ngeom) if int(model.geom_bodyid[g]) == 0 and
                          int(model.geom_contype[g]) != 0)
    idx = ModelIndex(
        vehicle_body=vb,
        vehicle_qpos=int(model.jnt_qposadr[vj]),
        vehicle_dof=int(model.jnt_dofadr[vj]),
        motor_act=motor_act,  # type: ignore[arg-type]
        arm_body=oid(body, ARM) if has_arm else -1,
        arm_qpos=int(model.jnt_qposadr[aj]) if has_arm else -1,
        arm_dof=int(model.jnt_dofadr[aj]) if has_arm else -1,
        servo_act=oid(act, ARM_SERVO) if has_arm else -1,
        motor_torque_act=oid(act, ARM_MOTOR) if has_arm else -1,
        tip_site=oid(mujoco.mjtObj.mjOBJ_SITE, GRIPPER_TIP) if has_arm else -1,
        bar_body=oid(body, BAR) if cfg.arm_kind is ArmKind.BAR else -1,
        load_bodies=lb,
        load_qpos=tuple(int(model.jnt_qposadr[j]) for j in lj),
        load_dof=tuple(int(model.jnt_dofadr[j]) for j in lj),
        load_welds=welds,
        vehicle_geoms=vehicle_geoms,
        env_geoms=env_geoms,
    )
    return model, idx
