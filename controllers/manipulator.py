"""Manipulator controller of Part II (spec "Manipulator controller", [7.1.16], [8.2.3]-[8.2.6]).

r-bar = (p_q - p_l)/d is the unit vector from the arm's CoM to the vehicle's CoM (the joint, when
delta_b = 0), omega_l the arm's angular velocity (world frame); (r*, omega_l*, omega_l-dot*) is the
reference.

    e_r     = S(r*) r                                       [8.2.5]
    e_omega = omega_l - omega_l*                            [8.2.4]
    e_r-dot = S(r) S(r*) omega_l* - S(r*) S(r) omega_l       [8.2.6]
    alpha   = omega_l-dot* - kr e_r - kl e_r-dot - komega e_omega    (kr, kl, komega > 0)   [8.2.3]
    tau     = l m_l T S(r) n - (l d m_q m_l / (m_q + m_l)) alpha      (T: thrust acceleration) [7.1.16]

With tau applied, the arm's ideal model [7.1.15] becomes omega_l-dot = alpha [7.1.17]. ([8.2.1] and
[8.2.2] disagree on the sign of kl e_r-dot; [8.2.2]/[8.2.3] is right.) Only the part of alpha
orthogonal to r is actuated; for the revolute joint about body y the joint torque is y_b^T tau,
y_b = R e2. The thesis never flew this controller (§12.1): its arm was a position servo.

What l and tau are (ch. 7, [7.0.2]): the arm is a point mass m_l at p_l = p_q - d r, pushed by the
force f_l s_perp (s_perp orthogonal to r), and tau = l f_l s with s = S(r) s_perp [7.1.14]. A torque
acting about the joint moves that point mass only through the lever (p_l - p_q) = -d r: the torque on
the arm is (-d r) x f_l s_perp = -d f_l s. So for tau to be a physical torque, **l = d** (the joint to
arm-CoM distance, about 0.055 m, not the 0.14 m arm length), and tau is the torque on the *vehicle*;
the joint applies -y_b^T tau to the arm. (With l = the arm length the thrust term l m_l T S(r) n would
over-compensate the pseudo-gravity torque d m_l T S(r) n by l/d ~ 2.5 and the arm would fall over.)
[7.1.15] itself cannot tell: l cancels there. ``ManipulatorParams.from_model`` therefore sets l = d.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from controllers.com import arm_com_offset_b
from controllers.gains import GainError
from controllers.types import Mat3, RobotModel, Vec3


@dataclass(frozen=True, slots=True)
class ManipulatorGains:
    """kr (1/s^2), kl (1/s), komega (1/s) of [8.2.3]; all must be finite and > 0 (GainError otherwise)."""

    kr: float = 4.0
    kl: float = 2.0
    komega: float = 4.0

    def __post_init__(self) -> None:
        for name in ("kr", "kl", "komega"):
            val = getattr(self, name)
            if not math.isfinite(val):
                raise GainError("finite", f"manipulator gain {name} must be finite", {name: val})
            if not val > 0.0:
                raise GainError("positive", f"manipulator gain {name} must be > 0", {name: val})


@dataclass(frozen=True, slots=True)
class ManipulatorParams:
    """Masses and lengths of [7.1.16]: m_q, m_l, d = ||p_q - p_l|| and the lever l (m); physically l = d
    (module doc), which ``from_model`` uses."""

    m_vehicle_kg: float
    m_arm_kg: float
    d_m: float
    lever_m: float

    def __post_init__(self) -> None:
        for name in ("m_vehicle_kg", "m_arm_kg", "d_m", "lever_m"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"ManipulatorParams.{name} must be finite and > 0, got {val}")

    @staticmethod
    def from_model(model: RobotModel) -> ManipulatorParams:
        """From a RobotModel with an arm: d = ||o + delta_l a(gamma)|| at the model's gamma and the lever
        l = d (the torque acts on the arm's CoM through p_l - p_q = -d r, module doc; not the arm length)."""
        arm = model.arm
        if arm is None:
            raise ValueError("the manipulator controller needs a RobotModel with an arm")
        ox, oy, oz = arm_com_offset_b(arm, model.arm_angle_rad)
        d = math.sqrt(ox * ox + oy * oy + oz * oz)
        return ManipulatorParams(model.m_vehicle_kg, arm.m_arm_kg, d, d)


@dataclass(frozen=True, slots=True)
class ManipulatorOutput:
    """One manipulator-controller step; vectors in the world frame."""

    e_r: Vec3  # S(r*) r [8.2.5]
    e_omega_rad_s: Vec3  # omega_l - omega_l* [8.2.4]
    e_r_dot: Vec3  # [8.2.6], 1/s
    alpha_rad_s2: Vec3  # [8.2.3]
    tau_Nm: Vec3  # [7.1.16], the torque on the vehicle (world frame), N m
    joint_torque_Nm: float  # y_b^T tau, about body y (FLU); the joint applies -joint_torque_Nm to the arm


def r_bar_from_arm(R_wb: Mat3, model: RobotModel) -> Vec3:
    """r-bar = (p_q - p_l)/d = -R (o + delta_l a)/||o + delta_l a|| (world) [10.2.1]."""
    arm = model.arm
    if arm is None:
        raise ValueError("no arm fitted")
    ox, _, oz = arm_com_offset_b(arm, model.arm_angle_rad)
    d = math.hypot(ox, oz)
    if not d > 0.0:
        raise ValueError("arm CoM coincides with the vehicle CoM: r-bar undefined")
    return (
        -(R_wb[0][0] * ox + R_wb[0][2] * oz) / d,
        -(R_wb[1][0] * ox + R_wb[1][2] * oz) / d,
        -(R_wb[2][0] * ox + R_wb[2][2] * oz) / d,
    )


def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def manipulator_step(
    r_bar: Vec3,
    omega_l_rad_s: Vec3,
    r_star: Vec3,
    omega_l_star_rad_s: Vec3,
    omega_l_dot_star_rad_s2: Vec3,
    thrust_acc_m_s2: float,
    R_wb: Mat3,
    gains: ManipulatorGains,
    params: ManipulatorParams,
) -> ManipulatorOutput:
    """[8.2.3]-[8.2.6] and [7.1.16] (see module doc). Pure: no memory."""
    e_r = _cross(r_star, r_bar)
    e_w = (
        omega_l_rad_s[0] - omega_l_star_rad_s[0],
        omega_l_rad_s[1] - omega_l_star_rad_s[1],
        omega_l_rad_s[2] - omega_l_star_rad_s[2],
    )
    # e_r-dot = r x (r* x w*) - r* x (r x w)
    a = _cross(r_bar, _cross(r_star, omega_l_star_rad_s))
    b = _cross(r_star, _cross(r_bar, omega_l_rad_s))
    e_rd = (a[0] - b[0], a[1] - b[1], a[2] - b[2])
    kr, kl, kw = gains.kr, gains.kl, gains.komega
    wd = omega_l_dot_star_rad_s2
    alpha = (
        wd[0] - kr * e_r[0] - kl * e_rd[0] - kw * e_w[0],
        wd[1] - kr * e_r[1] - kl * e_rd[1] - kw * e_w[1],
        wd[2] - kr * e_r[2] - kl * e_rd[2] - kw * e_w[2],
    )
    mq, ml, d, lev = params.m_vehicle_kg, params.m_arm_kg, params.d_m, params.lever_m
    k_t = lev * ml * thrust_acc_m_s2
    k_a = lev * d * mq * ml / (mq + ml)
    n = (R_wb[0][2], R_wb[1][2], R_wb[2][2])
    rn = _cross(r_bar, n)
    tau = (k_t * rn[0] - k_a * alpha[0], k_t * rn[1] - k_a * alpha[1], k_t * rn[2] - k_a * alpha[2])
    joint = R_wb[0][1] * tau[0] + R_wb[1][1] * tau[1] + R_wb[2][1] * tau[2]
    return ManipulatorOutput(e_r, e_w, e_rd, alpha, tau, joint)
