"""Typed messages of the control core: the only coupling between controllers/ and the runtime.

Every field carries its unit and frame in its name or docstring (see docs/conventions.md):

* world frame {I} is ENU (x east, y north, z up), metres;
* body frame {B} is FLU (x forward, y left, z up along the thrust);
* ``R_wb`` maps body (FLU) vectors to world (ENU) vectors, row-major 3x3;
* quaternions are ``q_wxyz`` (scalar first), body-to-world, unit norm.

Vectors are plain tuples of floats: they are immutable, cheap to build, and fast in CPython
(the controller step budget is 20 us). No field may be NaN unless its docstring says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from controllers._fastinit import fast_init

Vec3 = tuple[float, float, float]
"""A 3-vector; its frame and unit are given by the field name."""

Mat3 = tuple[Vec3, Vec3, Vec3]
"""A 3x3 matrix as three rows."""

ZERO3: Vec3 = (0.0, 0.0, 0.0)


class ControllerVariant(StrEnum):
    """Outer-loop law u_b: the component-wise bounded law [4.2.26] or PD [3.2.3]."""

    BOUNDED = "bounded"
    PD = "pd"


class OmegaStarMode(StrEnum):
    """How the feed-forward rate omega* [3.2.8] gets u_c-dot."""

    ANALYTIC = "analytic"  # exact, from [4.2.31]/[5.1.9] (default)
    NUMERIC = "numeric"  # backward difference + 3-sample median, as the thesis did (ch. 10)


@fast_init
@dataclass(frozen=True, slots=True)
class Setpoint:
    """Reference for the robot's centre of mass at one instant (world ENU).

    All fields are finite. ``snap`` is carried for trajectories/plots; the controller uses up to jerk.
    """

    p_m: Vec3 = ZERO3
    v_m_s: Vec3 = ZERO3
    a_m_s2: Vec3 = ZERO3
    j_m_s3: Vec3 = ZERO3
    s_m_s4: Vec3 = ZERO3
    yaw_rad: float = 0.0  # psi*, ENU yaw (0 = body x along world x/east, CCW positive)
    yaw_rate_rad_s: float = 0.0  # psi-dot*


@fast_init
@dataclass(frozen=True, slots=True)
class FlightState:
    """Estimated state of the robot's centre of mass (after the CoM transform, [10.2.2])."""

    p_m: Vec3  # CoM position, world ENU, m
    v_m_s: Vec3  # CoM velocity, world ENU, m/s
    R_wb: Mat3  # attitude, body FLU -> world ENU


@dataclass(frozen=True, slots=True)
class FlightGains:
    """Gains of the flight controller. Defaults are the thesis's flight-test gains (spec §11.1).

    Validation (sigma-tilde <= 1 and [4.2.36]) lives in ``controllers.gains``; a violation raises
    ``GainError`` naming the condition and the numbers.
    """

    kb: float = 0.5  # bounded-law gain [4.2.26], 1/s
    ks: float = 0.15  # attitude gain on S(n) dV2/dev [3.2.6]
    kn: float = 4.0  # attitude gain on S(n*) n [3.2.6], 1/s
    ky: float = 5.0  # heading gain [6.1.3], 1/s
    k_i: Vec3 = (1.5, 1.5, 2.0)  # integral gains k_Ix, k_Iy, k_Iz [5.1.10]
    k_tilde: float = 0.5  # saturation height k~ of sigma and rho [4.3.1]
    c_tilde: float = 1.0  # saturation width c~ of sigma and rho [4.3.1]
    k1: float = 1.0  # PD variant: k_P = 2 k1 k2, k_D = k1 + k2 [3.2.3]
    k2: float = 1.0
    delta_max_m_s2: Vec3 = (3.0, 3.0, 3.0)  # per-axis box on the disturbance estimate, m/s^2
    omega_y_max_rad_s: float = 3.0  # yaw-rate limit |omega_y| <= this [6.1.2]-[6.2.1], rad/s (controllers.flight)
    g_m_s2: float = 9.81


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """Structural choices of the flight controller (not gains)."""

    variant: ControllerVariant = ControllerVariant.BOUNDED
    integral_enabled: bool = True
    omega_star_mode: OmegaStarMode = OmegaStarMode.ANALYTIC
    heading_enabled: bool = True


@fast_init
@dataclass(frozen=True, slots=True)
class ControlFlags:
    """Saturation / guard flags of one controller step."""

    integral_clipped: tuple[bool, bool, bool] = (False, False, False)  # delta-hat_i at its box
    integral_frozen: bool = False  # freeze input was set (disarmed, on the ground, ...)
    yaw_rate_limited: bool = False  # |omega_y| at omega_y_max_rad_s (the yaw-rate limit, [6.2.1])
    uc_degenerate: bool = False  # ||u_c|| ~ 0: n* undefined, held at the last valid value
    bounded_saturated: tuple[bool, bool, bool] = (False, False, False)  # |u_b,i| > 90 % of its bound


@fast_init
@dataclass(frozen=True, slots=True)
class ControlOutput:
    """Result of one flight-controller step. All vectors world ENU unless named ``_b`` (body FLU)."""

    thrust_acc_m_s2: float  # T = n^T u_c [3.2.5], m/s^2 (>= 0 is not guaranteed; clamp at the edge)
    thrust_N: float  # m T, with m the total mass, N
    n_des: Vec3  # n* = u_c/||u_c|| [3.2.5]
    u_c_m_s2: Vec3  # u_c [5.1.1]
    omega_rad_s: Vec3  # omega, world frame [6.1.2]
    omega_b_rad_s: Vec3  # omega_b = R^T omega, body FLU [2.0.4]
    e_p_m: Vec3
    e_v_m_s: Vec3
    V2: float  # Lyapunov function of the translational loop [4.2.17]
    V3: float  # V2 + attitude term [5.0.9]
    delta_hat_m_s2: Vec3  # integral state after the step
    delta_hat_dot_m_s3: Vec3  # its rate this step
    flags: ControlFlags = field(default_factory=ControlFlags)


@dataclass(frozen=True, slots=True)
class ArmGeometry:
    """The 1-DOF arm of §9.4 / §10.2 (FLU body convention, gamma: 0 forward, pi/2 down, pi back)."""

    m_arm_kg: float = 0.290  # m_l
    length_m: float = 0.140  # l, joint to gripper tip
    delta_l_m: float = 0.055  # joint to arm CoM (0.055 closed, 0.050 open)
    delta_b_m: float = 0.01  # joint offset below the vehicle CoM, o = -delta_b e3
    i_cm_kg_m2: float = 0.290 * 0.140**2 / 12.0  # I_cm: inertia about its own CoM, about the joint axis (body y);
    # a slender link of m_l and l (4.74e-4 kg m^2, the simulator's link; spec "Manipulator controller")


@dataclass(frozen=True, slots=True)
class FixedBar:
    """The fixed test bar of §11.1, hanging along -n from the joint [10.2.5]."""

    m_bar_kg: float = 0.350
    length_m: float = 0.350
    delta_b_m: float = 0.01


@dataclass(frozen=True, slots=True)
class RobotModel:
    """What the CoM transform needs to know of the robot at one instant.

    ``arm`` None: no arm fitted. ``bar`` None: no bar. ``oblivious`` True: the controller ignores the
    arm/bar/load (configuration (c) of §11.1) and treats p_q as the CoM with mass m_q.
    """

    m_vehicle_kg: float = 1.442  # m_q
    arm: ArmGeometry | None = None
    bar: FixedBar | None = None
    arm_angle_rad: float = 1.5707963267948966  # gamma, [0, pi]
    m_load_kg: float = 0.0  # m_L, grasped load (0 when empty)
    oblivious: bool = False
