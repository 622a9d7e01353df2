"""Centre of mass and end effector of the aerial robot (spec §10.2, §10.3), FLU body convention.

The arm is a revolute joint about body y at o = -delta_b e3 below the vehicle's CoM; its direction in
{B} is a(gamma) = (cos gamma, 0, -sin gamma) (gamma: 0 forward, pi/2 down, pi backward). The thesis
writes these formulas with -x where FLU has +x (its mocap body axes pointed the other way); this
module keeps FLU.

    p_l  = p_q + R (o + delta_l a)                                               [10.2.1]
    p_ef = p_q + R (o + l a)                                                     [10.2.3]
    p    = p_q + (m_l/m) R (o + delta_l a) + (m_L/m) R (o + l a),  m = m_q + m_l + m_L   [10.2.2], [10.2.4]
    fixed bar (mass m'_l, length l', along -n):  p = p_q - (m'_l/m) R (0, 0, delta_b + l')   [10.2.5]
    p*   = p*_ef - R* (o + l a) + R* c_b  (c_b the body CoM offset below),  R* = I in [10.3.1]

Everything reduces to one body-frame offset c_b (``com_offset_b``): p = p_q + R c_b, and
v = v_q + S(omega) R c_b + R (dc_b/dgamma) gamma-dot (R-dot = S(omega) R, omega in the world frame).
``RobotModel.oblivious`` makes the controller ignore arm, bar and load: c_b = 0 and m = m_q
(configuration (c) of §11.1).

Pure functions of a ``RobotModel``; invalid models raise ``ComModelError``.
"""

from __future__ import annotations

import math

from controllers._fastinit import fast_constructor
from controllers.types import ArmGeometry, FlightState, Mat3, RobotModel, Vec3

_make_state = fast_constructor(FlightState, 3)  # == FlightState(p, v, R), twice as fast


class ComModelError(ValueError):
    """A RobotModel that cannot describe a robot (negative mass, gamma outside [0, pi], load without arm...)."""


def validate_model(model: RobotModel) -> None:
    """Raise ``ComModelError`` unless ``model`` is physically meaningful."""
    if not (math.isfinite(model.m_vehicle_kg) and model.m_vehicle_kg > 0.0):
        raise ComModelError(f"m_vehicle_kg must be finite and > 0, got {model.m_vehicle_kg}")
    if not (math.isfinite(model.m_load_kg) and model.m_load_kg >= 0.0):
        raise ComModelError(f"m_load_kg must be finite and >= 0, got {model.m_load_kg}")
    if model.m_load_kg > 0.0 and model.arm is None:
        raise ComModelError("a grasped load (m_load_kg > 0) needs an arm")
    if not (0.0 <= model.arm_angle_rad <= math.pi):
        raise ComModelError(f"arm_angle_rad must be in [0, pi], got {model.arm_angle_rad}")
    if model.arm is not None:
        a = model.arm
        for name, val in (("m_arm_kg", a.m_arm_kg), ("length_m", a.length_m), ("delta_l_m", a.delta_l_m)):
            if not (math.isfinite(val) and val >= 0.0):
                raise ComModelError(f"arm.{name} must be finite and >= 0, got {val}")
        if not math.isfinite(a.delta_b_m):
            raise ComModelError(f"arm.delta_b_m must be finite, got {a.delta_b_m}")
    if model.bar is not None:
        b = model.bar
        for name, val in (("m_bar_kg", b.m_bar_kg), ("length_m", b.length_m)):
            if not (math.isfinite(val) and val >= 0.0):
                raise ComModelError(f"bar.{name} must be finite and >= 0, got {val}")
        if not math.isfinite(b.delta_b_m):
            raise ComModelError(f"bar.delta_b_m must be finite, got {b.delta_b_m}")


def arm_direction_b(arm_angle_rad: float) -> Vec3:
    """a(gamma) = (cos gamma, 0, -sin gamma) in {B} (FLU)."""
    return (math.cos(arm_angle_rad), 0.0, -math.sin(arm_angle_rad))


def total_mass(model: RobotModel) -> float:
    """m = m_q + m_l + m_L (+ m'_l with the bar) [10.2.4]; m_q alone when ``oblivious``. kg."""
    if model.oblivious:
        return model.m_vehicle_kg
    m = model.m_vehicle_kg
    if model.arm is not None:
        m += model.arm.m_arm_kg + model.m_load_kg
    if model.bar is not None:
        m += model.bar.m_bar_kg
    return m


def _offsets_b(model: RobotModel) -> tuple[float, float, float, float]:
    """(c_bx, c_bz, dc_bx/dgamma, dc_bz/dgamma): the CoM offset from the vehicle's CoM in {B} (its y
    component is 0) and its gamma-derivative."""
    if model.oblivious:
        return 0.0, 0.0, 0.0, 0.0
    arm, bar = model.arm, model.bar
    m = model.m_vehicle_kg  # total mass [10.2.4] (inlined total_mass: this is on the hot path)
    if arm is not None:
        m += arm.m_arm_kg + model.m_load_kg
    if bar is not None:
        m += bar.m_bar_kg
    if not m > 0.0:
        raise ComModelError(f"total mass must be > 0, got {m}")
    cx = cz = dcx = dcz = 0.0
    if arm is not None:
        gamma = model.arm_angle_rad
        cg, sg = math.cos(gamma), math.sin(gamma)
        wl, wL = arm.m_arm_kg / m, model.m_load_kg / m
        # (m_l/m)(o + delta_l a) + (m_L/m)(o + l a), o = -delta_b e3, a = (cos g, 0, -sin g)  [10.2.2], [10.2.4]
        lever = wl * arm.delta_l_m + wL * arm.length_m
        cx = lever * cg
        cz = -(wl + wL) * arm.delta_b_m - lever * sg
        dcx = -lever * sg
        dcz = -lever * cg
    if bar is not None:
        cz -= bar.m_bar_kg / m * (bar.delta_b_m + bar.length_m)  # [10.2.5]
    return cx, cz, dcx, dcz


def com_offset_b(model: RobotModel) -> Vec3:
    """c_b such that p = p_q + R c_b (body FLU, m) [10.2.2], [10.2.4], [10.2.5]."""
    cx, cz, _, _ = _offsets_b(model)
    return (cx, 0.0, cz)


def end_effector_offset_b(arm: ArmGeometry, arm_angle_rad: float) -> Vec3:
    """o + l a(gamma): the gripper tip relative to the vehicle's CoM, body FLU, m [10.2.3]."""
    return (arm.length_m * math.cos(arm_angle_rad), 0.0, -arm.delta_b_m - arm.length_m * math.sin(arm_angle_rad))


def arm_com_offset_b(arm: ArmGeometry, arm_angle_rad: float) -> Vec3:
    """o + delta_l a(gamma): the arm's CoM relative to the vehicle's CoM, body FLU, m [10.2.1]."""
    return (arm.delta_l_m * math.cos(arm_angle_rad), 0.0, -arm.delta_b_m - arm.delta_l_m * math.sin(arm_angle_rad))


def _rotate_offset(R: Mat3, cx: float, cz: float) -> Vec3:
    """R (cx, 0, cz)."""
    return (R[0][0] * cx + R[0][2] * cz, R[1][0] * cx + R[1][2] * cz, R[2][0] * cx + R[2][2] * cz)


def _moving_point(
    p_q_m: Vec3, v_q_m_s: Vec3, R_wb: Mat3, omega_rad_s: Vec3, off_b: Vec3, doff_b: Vec3, arm_rate_rad_s: float
) -> tuple[Vec3, Vec3]:
    """p = p_q + R c, v = v_q + omega x (R c) + R (dc/dgamma) gamma-dot (R-dot = S(omega) R)."""
    ox, oy, oz = _rotate_offset(R_wb, off_b[0], off_b[2])
    wx, wy, wz = omega_rad_s
    dx, dy, dz = _rotate_offset(R_wb, doff_b[0] * arm_rate_rad_s, doff_b[2] * arm_rate_rad_s)
    p = (p_q_m[0] + ox, p_q_m[1] + oy, p_q_m[2] + oz)
    v = (
        v_q_m_s[0] + wy * oz - wz * oy + dx,
        v_q_m_s[1] + wz * ox - wx * oz + dy,
        v_q_m_s[2] + wx * oy - wy * ox + dz,
    )
    return p, v


def com_from_vehicle(
    p_q_m: Vec3,
    v_q_m_s: Vec3,
    R_wb: Mat3,
    omega_rad_s: Vec3,
    model: RobotModel,
    arm_rate_rad_s: float = 0.0,
) -> tuple[Vec3, Vec3]:
    """(p, v) of the robot's CoM from the vehicle's (p_q, v_q), attitude and world angular velocity.

    p = p_q + R c_b, v = v_q + omega x (R c_b) + R (dc_b/dgamma) gamma-dot, with ``arm_rate_rad_s`` =
    gamma-dot (0 for a position-commanded arm at rest). [10.2.2], [10.2.4], [10.2.5]

    The model is not re-validated here (hot path, once a tick): call ``validate_model`` when it changes.
    """
    if model.oblivious or (model.arm is None and model.bar is None):
        return p_q_m, v_q_m_s
    cx, cz, dcx, dcz = _offsets_b(model)
    (r11, _, r13), (r21, _, r23), (r31, _, r33) = R_wb
    ox, oy, oz = r11 * cx + r13 * cz, r21 * cx + r23 * cz, r31 * cx + r33 * cz  # R c_b
    wx, wy, wz = omega_rad_s
    vx = v_q_m_s[0] + wy * oz - wz * oy  # v_q + omega x (R c_b)
    vy = v_q_m_s[1] + wz * ox - wx * oz
    vz = v_q_m_s[2] + wx * oy - wy * ox
    if arm_rate_rad_s != 0.0:  # + R (dc_b/dgamma) gamma-dot
        dx, dz = dcx * arm_rate_rad_s, dcz * arm_rate_rad_s
        vx, vy, vz = vx + r11 * dx + r13 * dz, vy + r21 * dx + r23 * dz, vz + r31 * dx + r33 * dz
    return (p_q_m[0] + ox, p_q_m[1] + oy, p_q_m[2] + oz), (vx, vy, vz)


def com_flight_state(
    p_q_m: Vec3,
    v_q_m_s: Vec3,
    R_wb: Mat3,
    omega_rad_s: Vec3,
    model: RobotModel,
    arm_rate_rad_s: float = 0.0,
) -> FlightState:
    """The controller's input: the ``FlightState`` of the CoM (``com_from_vehicle`` [10.2.2] with the attitude).

    The model is not re-validated here (hot path): call ``validate_model`` when it changes.
    """
    p, v = com_from_vehicle(p_q_m, v_q_m_s, R_wb, omega_rad_s, model, arm_rate_rad_s)
    return _make_state(p, v, R_wb)


def vehicle_from_com(p_m: Vec3, R_wb: Mat3, model: RobotModel) -> Vec3:
    """p_q = p - R c_b (the inverse of ``com_from_vehicle`` for positions)."""
    cx, _, cz = com_offset_b(model)
    ox, oy, oz = _rotate_offset(R_wb, cx, cz)
    return (p_m[0] - ox, p_m[1] - oy, p_m[2] - oz)


def end_effector_from_vehicle(
    p_q_m: Vec3,
    v_q_m_s: Vec3,
    R_wb: Mat3,
    omega_rad_s: Vec3,
    model: RobotModel,
    arm_rate_rad_s: float = 0.0,
) -> tuple[Vec3, Vec3]:
    """(p_ef, v_ef) of the gripper tip [10.2.3]. Raises ``ComModelError`` without an arm.

    ``oblivious`` does not apply here: the end effector is where it is, whatever the controller assumes.
    """
    arm = model.arm
    if arm is None:
        raise ComModelError("no arm fitted: the end effector is undefined")
    g = model.arm_angle_rad
    off = end_effector_offset_b(arm, g)
    doff = (-arm.length_m * math.sin(g), 0.0, -arm.length_m * math.cos(g))
    return _moving_point(p_q_m, v_q_m_s, R_wb, omega_rad_s, off, doff, arm_rate_rad_s)


def com_reference_from_end_effector(p_ef_star_m: Vec3, model: RobotModel, yaw_rad: float = 0.0) -> Vec3:
    """p* for the CoM that puts the end effector at p*_ef in hover [10.3.1].

    p* = p*_ef - R* (o + l a) + R* c_b with R* = Rz(yaw) (the hover attitude at heading psi*); for
    yaw = 0 this is exactly [10.3.1] (R* = I). With ``oblivious`` c_b = 0, so p* is the vehicle's p_q*.
    Raises ``ComModelError`` without an arm.
    """
    arm = model.arm
    if arm is None:
        raise ComModelError("no arm fitted: the end effector is undefined")
    ex, _, ez = end_effector_offset_b(arm, model.arm_angle_rad)
    cx, _, cz = com_offset_b(model)
    dx, dz = cx - ex, cz - ez  # body offset from the end effector to the CoM (y component is 0)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return (p_ef_star_m[0] + cy * dx, p_ef_star_m[1] + sy * dx, p_ef_star_m[2] + dz)
