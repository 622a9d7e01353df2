"""Manipulator controller of Part II (spec "Manipulator controller", [7.1.16], [8.2.3]-[8.2.6]).

r-bar = (p_q - p_l)/d is the unit vector from the arm's CoM to the vehicle's CoM (the joint, when
delta_b = 0), omega_l the arm's angular velocity (world frame); (r*, omega_l*, omega_l-dot*) is the
reference.

    e_r     = S(r*) r                                       [8.2.5]
    e_omega = omega_l - omega_l*                            [8.2.4]
    e_r-dot = S(r) S(r*) omega_l* - S(r*) S(r) omega_l       [8.2.6]
    alpha   = omega_l-dot* - kr e_r - kl e_r-dot - komega e_omega    (kr, kl, komega > 0)   [8.2.3]
    tau     = dl m_l T S(j) n - (mu dl^2 + I_cm) alpha,  mu = m_q m_l/(m_q + m_l)           [7.1.16], exact form

(T: thrust acceleration of the whole robot.) ([8.2.1] and [8.2.2] disagree on the sign of kl e_r-dot;
[8.2.2]/[8.2.3] is right.) Only the part of alpha orthogonal to the link is actuated; for the revolute joint
about body y the joint torque is y_b^T tau, y_b = R e2, and tau is the torque on the *vehicle*: the joint
applies -y_b^T tau to the link. The thesis never flew this controller (§12.1): its arm was a position servo.

The exact law for a real link (issue 17 (a); the spec's "lever" note). The link has mass m_l, inertia I_cm
about its own centre (about the joint axis) and its centre at dl from the joint, along a = R a(gamma); j = -a
is the unit vector from the link's centre to the joint. With the vehicle's attitude held (the autopilot's
rate loop; its translation free), the joint force f on the link, m_l (p_l-dd + g e3) = f, has the moment
(-dl a) x f about the link's centre, and the robot's CoM accelerates as T n - g e3, so
m_l (p_l-dd + g e3) = m_l T n + mu dl a-dd. With a-dd = omega_l-dot x a - |omega_l|^2 a (omega_l orthogonal to
a) the link's rotation is

    (I_cm + mu dl^2) omega_l-dot = tau_joint y_b + dl m_l T S(j) n,

so the tau above gives omega_l-dot = alpha (its y_b part) exactly. The thesis's point mass at p_l = p_q - d r
is the special case I_cm = 0, dl = d, j = r (the joint at the vehicle's CoM, delta_b = 0): tau = d m_l T S(r) n
- mu d^2 alpha. With the joint delta_b below the vehicle's CoM the lever is still dl (not d = ||o + dl a||, nor
the arm length: with l = 0.14 m the thrust term over-compensates the pseudo-gravity torque by l/d ~ 2.5 and the
arm falls over), and j differs from r by up to ~11 deg; ``manipulator_step`` takes j as ``r_joint`` (default r).
With I_cm and dl left out (mu d^2 alone) the joint got ~56 % of the commanded alpha on the simulator's link.

A grasped load m_L (a point mass at the tip, as the CoM model [10.2.2] has it) is part of the link
(issue 17 (b)): m_link = m_l + m_L, its centre dl' = (m_l dl + m_L l)/m_link, and
I_cm' = I_cm + m_l (dl - dl')^2 + m_L (l - dl')^2 (``link_with_load``; ``ManipulatorParams.from_model`` uses it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from controllers.com import arm_com_offset_b
from controllers.gains import GainError
from controllers.geometry import cross
from controllers.types import ArmGeometry, Mat3, RobotModel, Vec3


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
    """Masses, lengths and inertia of the exact [7.1.16] (module doc): m_q, the link's mass m_l (with a grasped
    load), d = ||p_q - p_l||, the lever dl (joint to the link's centre) and I_cm (about the link's centre, about
    the joint axis). ``i_cm_kg_m2`` = 0 and ``lever_m`` = d: the thesis's point mass at d."""

    m_vehicle_kg: float
    m_arm_kg: float
    d_m: float
    lever_m: float
    i_cm_kg_m2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("m_vehicle_kg", "m_arm_kg", "d_m", "lever_m"):
            val = getattr(self, name)
            if not (math.isfinite(val) and val > 0.0):
                raise ValueError(f"ManipulatorParams.{name} must be finite and > 0, got {val}")
        if not (math.isfinite(self.i_cm_kg_m2) and self.i_cm_kg_m2 >= 0.0):
            raise ValueError(f"ManipulatorParams.i_cm_kg_m2 must be finite and >= 0, got {self.i_cm_kg_m2}")

    @property
    def alpha_inertia_kg_m2(self) -> float:
        """mu dl^2 + I_cm, mu = m_q m_l/(m_q + m_l): the alpha coefficient of [7.1.16] (module doc)."""
        mq, ml = self.m_vehicle_kg, self.m_arm_kg
        return mq * ml / (mq + ml) * self.lever_m * self.lever_m + self.i_cm_kg_m2

    @staticmethod
    def from_arm(m_vehicle_kg: float, arm: ArmGeometry, arm_angle_rad: float,
                 m_load_kg: float = 0.0) -> ManipulatorParams:
        """The link of ``arm`` with a grasped load ``m_load_kg`` at its tip (``link_with_load``) at gamma:
        lever dl', d = ||o + dl' a(gamma)||, I_cm'."""
        link = link_with_load(arm, m_load_kg)
        ox, _, oz = arm_com_offset_b(link, arm_angle_rad)
        return ManipulatorParams(m_vehicle_kg, link.m_arm_kg, math.hypot(ox, oz), link.delta_l_m, link.i_cm_kg_m2)

    @staticmethod
    def from_model(model: RobotModel) -> ManipulatorParams:
        """From a RobotModel with an arm: ``from_arm`` at the model's gamma with its load (module doc)."""
        arm = model.arm
        if arm is None:
            raise ValueError("the manipulator controller needs a RobotModel with an arm")
        return ManipulatorParams.from_arm(model.m_vehicle_kg, arm, model.arm_angle_rad, model.m_load_kg)


def link_with_load(arm: ArmGeometry, m_load_kg: float) -> ArmGeometry:
    """The link with a point load ``m_load_kg`` at its tip (l from the joint) as one rigid link: mass
    m_l + m_L, centre dl' = (m_l dl + m_L l)/(m_l + m_L), I_cm' = I_cm + m_l (dl - dl')^2 + m_L (l - dl')^2
    (parallel axes). m_L = 0: ``arm`` itself. ValueError for a negative or non-finite load."""
    if not (math.isfinite(m_load_kg) and m_load_kg >= 0.0):
        raise ValueError(f"m_load_kg must be finite and >= 0, got {m_load_kg}")
    if m_load_kg == 0.0:
        return arm
    ml, mL, dl, ln = arm.m_arm_kg, m_load_kg, arm.delta_l_m, arm.length_m
    m = ml + mL
    dc = (ml * dl + mL * ln) / m
    i_cm = arm.i_cm_kg_m2 + ml * (dl - dc) ** 2 + mL * (ln - dc) ** 2
    return replace(arm, m_arm_kg=m, delta_l_m=dc, i_cm_kg_m2=i_cm)


def joint_direction(R_wb: Mat3, arm_angle_rad: float) -> Vec3:
    """j = -R a(gamma), the unit vector from the link's centre to the joint (world; module doc)."""
    c, s = math.cos(arm_angle_rad), math.sin(arm_angle_rad)
    return (-(R_wb[0][0] * c - R_wb[0][2] * s), -(R_wb[1][0] * c - R_wb[1][2] * s), -(R_wb[2][0] * c - R_wb[2][2] * s))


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
    """r-bar = (p_q - p_l)/d = -R (o + dl a)/||o + dl a|| (world) [10.2.1], p_l the centre of the link with the
    model's load (``link_with_load``)."""
    arm = model.arm
    if arm is None:
        raise ValueError("no arm fitted")
    ox, _, oz = arm_com_offset_b(link_with_load(arm, model.m_load_kg), model.arm_angle_rad)
    d = math.hypot(ox, oz)
    if not d > 0.0:
        raise ValueError("arm CoM coincides with the vehicle CoM: r-bar undefined")
    return (
        -(R_wb[0][0] * ox + R_wb[0][2] * oz) / d,
        -(R_wb[1][0] * ox + R_wb[1][2] * oz) / d,
        -(R_wb[2][0] * ox + R_wb[2][2] * oz) / d,
    )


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
    r_joint: Vec3 | None = None,
) -> ManipulatorOutput:
    """[8.2.3]-[8.2.6] and the exact [7.1.16] (module doc). ``r_joint``: j, the unit vector from the link's centre
    to the joint (``joint_direction``; None: r-bar, the joint at the vehicle's CoM). Pure: no memory."""
    e_r = cross(r_star, r_bar)
    e_w = (
        omega_l_rad_s[0] - omega_l_star_rad_s[0],
        omega_l_rad_s[1] - omega_l_star_rad_s[1],
        omega_l_rad_s[2] - omega_l_star_rad_s[2],
    )
    # e_r-dot = r x (r* x w*) - r* x (r x w)
    a = cross(r_bar, cross(r_star, omega_l_star_rad_s))
    b = cross(r_star, cross(r_bar, omega_l_rad_s))
    e_rd = (a[0] - b[0], a[1] - b[1], a[2] - b[2])
    kr, kl, kw = gains.kr, gains.kl, gains.komega
    wd = omega_l_dot_star_rad_s2
    alpha = (
        wd[0] - kr * e_r[0] - kl * e_rd[0] - kw * e_w[0],
        wd[1] - kr * e_r[1] - kl * e_rd[1] - kw * e_w[1],
        wd[2] - kr * e_r[2] - kl * e_rd[2] - kw * e_w[2],
    )
    k_t = params.lever_m * params.m_arm_kg * thrust_acc_m_s2
    k_a = params.alpha_inertia_kg_m2
    n = (R_wb[0][2], R_wb[1][2], R_wb[2][2])
    rn = cross(r_bar if r_joint is None else r_joint, n)
    tau = (k_t * rn[0] - k_a * alpha[0], k_t * rn[1] - k_a * alpha[1], k_t * rn[2] - k_a * alpha[2])
    joint = R_wb[0][1] * tau[0] + R_wb[1][1] * tau[1] + R_wb[2][1] * tau[2]
    return ManipulatorOutput(e_r, e_w, e_rd, alpha, tau, joint)
