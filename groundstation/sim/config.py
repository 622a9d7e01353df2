"""Configuration of the fake vehicle's physics: airframe, motors, ArduCopter's rate loop, arm, scene, disturbances.

Every figure says where it came from (see also docs/simulator.md §Physics). Frozen dataclasses, validated
on construction (``ValueError`` with the field name); derive variants with ``dataclasses.replace``.

Sources, abbreviated in the comments:
  thesis   the thesis (/work/shared/seed), §9.1 (IRIS+), §9.4 (manipulator), §11.1 (bar), §11.2 (ground effect)
  spec     /work/shared/spec/controller.md §Platform figures
  gazebo   PX4 sitl_gazebo ``iris.sdf`` / RotorS ``iris.xacro``: base_link inertia (1.5 kg: 0.029125, 0.029125,
           0.055225 kg m^2), rotor positions (x +-0.13, y +-0.22/0.20 m), motorConstant 8.54858e-6 N/(rad/s)^2,
           maxRotVelocity 1100 rad/s, momentConstant 0.06 m, timeConstantUp/Down 0.0125/0.025 s,
           rotorDragCoefficient 8.06428e-5 N/(rad/s)/(m/s)
  ardu     ArduCopter 4.x parameter defaults (AP_Motors, AC_AttitudeControl_Multi, AC_PID)
  mg995    TowerPro MG995 datasheet: 0.20 s/60 deg at 4.8 V, stall torque 9.4 kg cm (thesis §9.4 quotes 6.5 kg cm)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum

from groundstation.sim.interface import Quat, Vec3

G_M_S2 = 9.80665  # standard gravity


def _finite(name: str, *values: float) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")


def _positive(name: str, *values: float) -> None:
    _finite(name, *values)
    for v in values:
        if v <= 0.0:
            raise ValueError(f"{name} must be > 0, got {v!r}")


def _non_negative(name: str, *values: float) -> None:
    _finite(name, *values)
    for v in values:
        if v < 0.0:
            raise ValueError(f"{name} must be >= 0, got {v!r}")


def _in_range(name: str, v: float, lo: float, hi: float) -> None:
    _finite(name, v)
    if not lo <= v <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}], got {v!r}")


@dataclass(frozen=True, slots=True)
class AirframeConfig:
    """The IRIS+ without arm (thesis §9.1, spec §Platform)."""

    mass_kg: float = 1.442  # thesis §9.1: IRIS+ with battery
    # gazebo iris inertia scaled to 1.442 kg (x 1.442/1.5); principal axes = FLU body axes
    inertia_kg_m2: Vec3 = (0.02800, 0.02800, 0.05309)
    motor_to_motor_m: float = 0.550  # thesis §9.1, diagonal motor to motor: d = 0.275 m in [2.0.1]
    # [2.0.1]'s alpha: rotor i at (d cos a, d sin a) up to signs; gazebo's 0.13 x 0.22 m layout
    rotor_alpha_rad: float = math.atan2(0.22, 0.13)
    rotor_diameter_m: float = 0.254  # IRIS+ 10-inch propellers
    body_half_extents_m: Vec3 = (0.10, 0.07, 0.04)  # collision box of the central hull (thesis: 210 mm tall)
    gear_depth_m: float = 0.165  # feet below the CoM; thesis §9.1 height 210 mm, CoM ~45 mm below the top (estimate)
    gear_half_span_m: Vec3 = (0.09, 0.11, 0.0)  # feet at (+-x, +-y) in FLU (estimate)
    # Airframe drag vs air velocity: rotor drag ~ gazebo rotorDragCoefficient x 4 rotors x ~700 rad/s at hover,
    # plus a bluff-body term 0.5 rho Cd A with A ~ 0.05 m^2, Cd ~ 1 (estimates).
    drag_linear_N_s_m: float = 0.23
    drag_quadratic_N_s2_m2: float = 0.03
    # Yaw damping: a torque -k r about the body's z axis. ArduCopter SITL's `quad` answers its yaw command u as
    # r' = 14.4 u - 2.1 r (identified from its ACRO yaw steps, docs/simulator.md §The yaw rate tune); the fake's
    # rotors alone damp ~0.05 1/s (momentum theory), and its yaw step overshot 1.39x where SITL's does 1.17x.
    # k = 2.1 1/s x I_z gives the fake SITL's decay rate (0: none).
    yaw_damping_Nm_s_rad: float = 0.1115

    def __post_init__(self) -> None:
        _positive("airframe.mass_kg", self.mass_kg)
        _positive("airframe.inertia_kg_m2", *self.inertia_kg_m2)
        _positive("airframe.motor_to_motor_m", self.motor_to_motor_m)
        _in_range("airframe.rotor_alpha_rad", self.rotor_alpha_rad, 0.05, math.pi / 2 - 0.05)
        _positive("airframe.rotor_diameter_m", self.rotor_diameter_m)
        _positive("airframe.body_half_extents_m", *self.body_half_extents_m)
        _positive("airframe.gear_depth_m", self.gear_depth_m)
        _non_negative("airframe.gear_half_span_m", *self.gear_half_span_m)
        _non_negative("airframe.drag", self.drag_linear_N_s_m, self.drag_quadratic_N_s2_m2)
        _non_negative("airframe.yaw_damping_Nm_s_rad", self.yaw_damping_Nm_s_rad)

    @property
    def rotor_arm_m(self) -> float:
        """d of [2.0.1]: CoM to rotor centre."""
        return self.motor_to_motor_m / 2.0


@dataclass(frozen=True, slots=True)
class MotorConfig:
    """Rotors, ESCs and ArduCopter's motor library (AP_MotorsMulticopter)."""

    max_thrust_N: float = 10.34  # per rotor: gazebo motorConstant x maxRotVelocity^2 = 8.54858e-6 x 1100^2
    time_constant_s: float = 0.02  # first-order lag; gazebo up 0.0125 s / down 0.025 s -> one symmetric value
    drag_torque_coeff_m: float = 0.06  # c_tau of [2.0.1]: yaw torque = c_tau * thrust (gazebo momentConstant)
    mot_thst_expo: float = 0.65  # ardu MOT_THST_EXPO: thrust = (1-e) a + e a^2 of the actuator a
    # ardu MOT_THST_HOVER (learned value) for the vehicle alone on the ideal full 12.6 V supply: m_q g / (4 T_max)
    # = 1.442 x 9.80665 / 41.36 = 0.3419 of T_max at 12.6 V, which the voltage compensation (12.6 / MOT_BAT_VOLT_MAX
    # 12.8) reaches with a demand of 0.3340 (PhysicsConfig.ideal_hover_throttle)
    mot_thst_hover: float = 0.3340
    # ardu MOT_BAT_VOLT_MAX / MOT_BAT_VOLT_MIN (V): the voltage compensation of the thrust, as SITL's copter.parm
    # sets them (ArduCopter's own default is 0: off); 0 switches it off
    mot_bat_volt_max: float = 12.8
    mot_bat_volt_min: float = 9.6
    mot_spin_min: float = 0.15  # ardu MOT_SPIN_MIN (actuator 0 maps here)
    mot_spin_max: float = 0.95  # ardu MOT_SPIN_MAX
    mot_pwm_min_us: int = 1000  # ardu MOT_PWM_MIN (RC3_MIN)
    mot_pwm_max_us: int = 2000  # ardu MOT_PWM_MAX (RC3_MAX)
    mot_yaw_headroom: int = 200  # ardu MOT_YAW_HEADROOM (PWM us, i.e. 0.2 of the range)

    def __post_init__(self) -> None:
        _positive("motors.max_thrust_N", self.max_thrust_N)
        _positive("motors.time_constant_s", self.time_constant_s)
        _non_negative("motors.drag_torque_coeff_m", self.drag_torque_coeff_m)
        _in_range("motors.mot_thst_expo", self.mot_thst_expo, -1.0, 1.0)
        _in_range("motors.mot_thst_hover", self.mot_thst_hover, 0.125, 0.6875)  # ardu's range for it
        _in_range("motors.mot_spin_min", self.mot_spin_min, 0.0, 0.3)
        _in_range("motors.mot_spin_max", self.mot_spin_max, 0.9, 1.0)
        if self.mot_pwm_max_us <= self.mot_pwm_min_us:
            raise ValueError("motors.mot_pwm_max_us must exceed mot_pwm_min_us")
        _in_range("motors.mot_yaw_headroom", self.mot_yaw_headroom, 0, 500)
        _in_range("motors.mot_bat_volt_max", self.mot_bat_volt_max, 0.0, 60.0)
        _in_range("motors.mot_bat_volt_min", self.mot_bat_volt_min, 0.0, 60.0)


@dataclass(frozen=True, slots=True)
class AxisPidConfig:
    """One AC_PID (ATC_RAT_*): P, I, D on rad/s, output in normalised thrust units; filters in Hz (0: off)."""

    p: float
    i: float
    d: float
    imax: float
    fltt_hz: float
    flte_hz: float
    fltd_hz: float
    ff: float = 0.0

    def __post_init__(self) -> None:
        _non_negative("pid gains", self.p, self.i, self.d, self.ff)
        _in_range("pid imax", self.imax, 0.0, 1.0)
        _non_negative("pid filter", self.fltt_hz, self.flte_hz, self.fltd_hz)


def _cdeg(cdeg: float) -> float:
    return math.radians(cdeg / 100.0)


# ATC_RAT_YAW as a real IRIS+ flies it after AUTOTUNE: P 0.8, I 0.08, D 0, IMAX 0.5, FLTT 20, FLTE 5, FLTD 0.
# ArduCopter's defaults (P 0.18, I 0.018, FLTE 2.5) and SITL's copter.parm (P 0.3, I 0.02) cross over at ~4-7 rad/s
# on this airframe (23.4 rad/s^2 per unit yaw command), too close to ATC_ANG_YAW_P 4.5 and the station's ky = 5 1/s:
# with SITL's tune the fake's ky = 5 heading loop limit-cycles, while the station holds SITL's heading within 0.05 deg
# (docs/simulator.md §The yaw rate tune). With this tune a 90 deg ACRO heading step settles in ~2.5 s.
IRIS_AUTOTUNED_YAW = AxisPidConfig(0.8, 0.08, 0.0, 0.5, 20.0, 5.0, 0.0)


@dataclass(frozen=True, slots=True)
class RateLoopConfig:
    """ArduCopter's onboard attitude/rate controller as it runs in ACRO (AC_AttitudeControl_Multi)."""

    loop_hz: float = 400.0  # ardu SCHED_LOOP_RATE (Pixhawk of the IRIS+, thesis §9.1: MAIN OUT at 400 Hz)
    # ardu ATC_RAT_RLL_*/PIT_*: P 0.135, I 0.135, D 0.0036, IMAX 0.5, FLTT 20, FLTE 0, FLTD 20
    roll: AxisPidConfig = field(default_factory=lambda: AxisPidConfig(0.135, 0.135, 0.0036, 0.5, 20.0, 0.0, 20.0))
    pitch: AxisPidConfig = field(default_factory=lambda: AxisPidConfig(0.135, 0.135, 0.0036, 0.5, 20.0, 0.0, 20.0))
    # ATC_RAT_YAW_*: the sim airframe's tune, like a real vehicle after autotune (IRIS_AUTOTUNED_YAW); with the
    # airframe's yaw damping (AirframeConfig) the ACRO yaw step answers like SITL's (docs/simulator.md §Side by side)
    yaw: AxisPidConfig = field(default_factory=lambda: IRIS_AUTOTUNED_YAW)
    angle_p: Vec3 = (4.5, 4.5, 4.5)  # ardu ATC_ANG_RLL_P / PIT_P / YAW_P
    # ardu ATC_ACCEL_R_MAX / P_MAX 110000 cdeg/s^2, ATC_ACCEL_Y_MAX 27000 cdeg/s^2 (FRD axes)
    accel_max_rad_s2: Vec3 = (_cdeg(110000.0), _cdeg(110000.0), _cdeg(27000.0))
    rate_max_rad_s: Vec3 = (0.0, 0.0, 0.0)  # ardu ATC_RATE_R_MAX/P_MAX/Y_MAX in rad/s; 0: no limit (default)
    input_tc_s: float = 0.0  # rate input time constant (ardu ACRO_RP_RATE_TC-like shaping); 0: accel limit only
    rate_loop_only: bool = False  # ardu ACRO_OPTIONS bit 1: no attitude-target integration
    thr_mix_man: float = 0.1  # ardu ATC_THR_MIX_MAN (flying, manual throttle modes)
    thr_mix_min: float = 0.1  # ardu ATC_THR_MIX_MIN (landed)

    def __post_init__(self) -> None:
        _in_range("rate_loop.loop_hz", self.loop_hz, 50.0, 2000.0)
        _non_negative("rate_loop.angle_p", *self.angle_p)
        _non_negative("rate_loop.accel_max_rad_s2", *self.accel_max_rad_s2)
        _non_negative("rate_loop.rate_max_rad_s", *self.rate_max_rad_s)
        _non_negative("rate_loop.input_tc_s", self.input_tc_s)
        _in_range("rate_loop.thr_mix_man", self.thr_mix_man, 0.1, 0.9)
        _in_range("rate_loop.thr_mix_min", self.thr_mix_min, 0.1, 0.25)


class ArmKind(StrEnum):
    NONE = "none"  # the vehicle alone (§11.1 a)
    ARM = "arm"  # the 1-DOF servo arm and gripper of §9.4
    BAR = "bar"  # the fixed test bar with a load of §9.4 / §11.1 b, c


@dataclass(frozen=True, slots=True)
class ArmConfig:
    """The 1-DOF arm of §9.4 (spec §Platform), its servo (MG995) and the gripper."""

    mass_kg: float = 0.290  # m_l (thesis §9.4)
    length_m: float = 0.140  # l, joint to gripper tip, closed (thesis §9.4)
    com_closed_m: float = 0.055  # delta_l, gripper closed (thesis §9.4)
    com_open_m: float = 0.050  # delta_l, gripper open (thesis §9.4)
    joint_offset_m: float = 0.01  # delta_b: joint below the vehicle CoM along -n (spec §Platform)
    radius_m: float = 0.012  # collision capsule of the link (estimate)
    initial_angle_rad: float = math.pi / 2  # gamma at start: pointing down (0 forward, pi backward)
    # servo: speed-limited position servo (mg995: 0.20 s / 60 deg), PWM 2000 us = 0 rad ... 920 us = pi rad
    servo_speed_rad_s: float = (math.pi / 3.0) / 0.20
    servo_pwm_at_0_us: float = 2000.0
    servo_pwm_at_pi_us: float = 920.0
    servo_torque_max_Nm: float = 0.637  # 6.5 kg cm (thesis §9.4) x 9.80665e-2
    servo_kp_Nm_rad: float = 20.0  # position loop stiffness of the servo (estimate: < 0.5 deg sag under m_l g dl)
    servo_kv_Nm_s_rad: float = 0.25  # its damping (about critical with the link inertia)
    joint_damping_Nm_s_rad: float = 0.002  # gearbox friction (estimate)
    torque_max_Nm: float = 0.637  # torque-driven mode (ch. 8): the same stall limit
    # gripper (RC7): PWM 1000 open, 1600 closed; closed when PWM >= threshold
    gripper_pwm_open_us: float = 1000.0
    gripper_pwm_closed_us: float = 1600.0
    gripper_threshold_us: float = 1300.0
    grasp_tolerance_m: float = 0.04  # tip-site to load-centre distance below which closing grasps it

    @property
    def i_cm_kg_m2(self) -> float:
        """The link's inertia about its CoM, about the joint axis: a slender rod of mass_kg and length_m, kg m^2."""
        return self.mass_kg * self.length_m * self.length_m / 12.0

    def __post_init__(self) -> None:
        _positive("arm.mass_kg", self.mass_kg)
        _positive("arm.length_m", self.length_m)
        _positive("arm.com", self.com_closed_m, self.com_open_m)
        _non_negative("arm.joint_offset_m", self.joint_offset_m)
        _positive("arm.radius_m", self.radius_m)
        _in_range("arm.initial_angle_rad", self.initial_angle_rad, 0.0, math.pi)
        _positive("arm.servo", self.servo_speed_rad_s, self.servo_torque_max_Nm, self.servo_kp_Nm_rad)
        _non_negative("arm.damping", self.servo_kv_Nm_s_rad, self.joint_damping_Nm_s_rad)
        _positive("arm.torque_max_Nm", self.torque_max_Nm)
        if self.servo_pwm_at_0_us == self.servo_pwm_at_pi_us:
            raise ValueError("arm.servo_pwm_at_0_us and servo_pwm_at_pi_us must differ")
        lo, hi = sorted((self.gripper_pwm_open_us, self.gripper_pwm_closed_us))
        if not lo < self.gripper_threshold_us < hi:
            raise ValueError("arm.gripper_threshold_us must lie between the open and closed PWM")
        _positive("arm.grasp_tolerance_m", self.grasp_tolerance_m)

    def servo_angle_rad(self, pwm_us: float) -> float:
        """The servo calibration: PWM -> gamma, linear through (pwm_at_0, 0) and (pwm_at_pi, pi), clamped."""
        g = math.pi * (pwm_us - self.servo_pwm_at_0_us) / (self.servo_pwm_at_pi_us - self.servo_pwm_at_0_us)
        return min(max(g, 0.0), math.pi)

    def servo_pwm_us(self, angle_rad: float) -> float:
        """Inverse of ``servo_angle_rad`` (for the autopilot and tests)."""
        a = min(max(angle_rad, 0.0), math.pi)
        return self.servo_pwm_at_0_us + (self.servo_pwm_at_pi_us - self.servo_pwm_at_0_us) * a / math.pi

    def gripper_closed(self, pwm_us: float) -> bool:
        """True when the PWM is on the 'closed' side of the threshold."""
        closing_up = self.gripper_pwm_closed_us > self.gripper_pwm_open_us
        return pwm_us >= self.gripper_threshold_us if closing_up else pwm_us <= self.gripper_threshold_us


@dataclass(frozen=True, slots=True)
class BarConfig:
    """The fixed test bar with a load at its end (thesis §9.4, §11.1; spec: m' 0.350 kg, l' 0.350 m)."""

    mass_kg: float = 0.350  # m'_l, concentrated at the far end (thesis §9.4)
    length_m: float = 0.350  # l', along -n from the joint offset delta_b
    rod_radius_m: float = 0.006
    end_radius_m: float = 0.03  # the load at the end

    def __post_init__(self) -> None:
        _positive("bar", self.mass_kg, self.length_m, self.rod_radius_m, self.end_radius_m)


@dataclass(frozen=True, slots=True)
class TableConfig:
    """A table with contacts (the pick-and-place surface of §11.2). Axis-aligned box on the ground."""

    center_enu_m: tuple[float, float] = (2.5, 0.0)
    size_m: tuple[float, float] = (0.8, 1.2)  # extent along x, y
    height_m: float = 0.75

    def __post_init__(self) -> None:
        _finite("table.center_enu_m", *self.center_enu_m)
        _positive("table.size_m", *self.size_m)
        _positive("table.height_m", self.height_m)


@dataclass(frozen=True, slots=True)
class TargetConfig:
    """A static marker the mocap tracks (Target 1 / Target 2 of §11.2). No contacts."""

    name: str
    p_enu_m: Vec3


@dataclass(frozen=True, slots=True)
class LoadConfig:
    """A free body the gripper can pick: the wooden brick of §11.2, 0.236 kg (spec §Platform)."""

    name: str
    p_enu_m: Vec3
    mass_kg: float = 0.236
    half_extents_m: Vec3 = (0.03, 0.05, 0.025)  # 60 x 100 x 50 mm brick (estimate; ~790 kg/m^3 wood)

    def __post_init__(self) -> None:
        _check_body_name(self.name)
        _finite("load.p_enu_m", *self.p_enu_m)
        _positive("load.mass_kg", self.mass_kg)
        _positive("load.half_extents_m", *self.half_extents_m)


def _check_body_name(name: str) -> None:
    if not name or len(name.encode()) > 16 or not name.replace("_", "").replace("-", "").isalnum():
        raise ValueError(f"body name {name!r} must be 1-16 bytes of [A-Za-z0-9_-] (MCP1 name field)")


def _default_targets() -> tuple[TargetConfig, ...]:
    return (TargetConfig("target1", (2.5, -0.35, 0.75)), TargetConfig("target2", (2.5, 0.35, 0.75)))


@dataclass(frozen=True, slots=True)
class SceneConfig:
    """The lab: ground plane, an optional table, mocap targets, and the loads present at start."""

    table: TableConfig | None = field(default_factory=TableConfig)
    targets: tuple[TargetConfig, ...] = field(default_factory=_default_targets)
    loads: tuple[LoadConfig, ...] = ()
    friction: float = 0.8  # sliding friction of every contact (wood/plastic on floor, estimate)

    def __post_init__(self) -> None:
        names = [t.name for t in self.targets] + [ld.name for ld in self.loads]
        for n in names:
            _check_body_name(n)
        if len(set(names)) != len(names):
            raise ValueError("scene: target and load names must be unique")
        _positive("scene.friction", self.friction)


@dataclass(frozen=True, slots=True)
class MocapBodyConfig:
    """Where the mocap rigid body's origin and axes sit relative to the vehicle CoM/FLU axes (a real definition)."""

    origin_body_m: Vec3 = (0.0, 0.0, 0.0)  # mocap origin in FLU body coordinates, from the CoM
    axes_q_wxyz: Quat = (1.0, 0.0, 0.0, 0.0)  # mocap axes -> FLU body axes (identity: FLU)
    vehicle_name: str = "vehicle"

    def __post_init__(self) -> None:
        _finite("mocap.origin_body_m", *self.origin_body_m)
        _finite("mocap.axes_q_wxyz", *self.axes_q_wxyz)
        n = math.sqrt(sum(c * c for c in self.axes_q_wxyz))
        if abs(n - 1.0) > 1e-6:
            raise ValueError(f"mocap.axes_q_wxyz must be a unit quaternion, norm {n}")
        _check_body_name(self.vehicle_name)


@dataclass(frozen=True, slots=True)
class CrashConfig:
    """The crash flag: ArduCopter's crash check (crash_check.cpp) plus impact/inverted-landing."""

    angle_deg: float = 30.0  # CRASH_CHECK_ANGLE_DEVIATION_DEG: lean and attitude error both above
    time_s: float = 2.0  # CRASH_CHECK_TRIGGER_SEC
    impact_speed_m_s: float = 4.0  # touching ground/table faster than this (estimate: IRIS+ legs break)

    def __post_init__(self) -> None:
        _positive("crash", self.angle_deg, self.time_s, self.impact_speed_m_s)


@dataclass(frozen=True, slots=True)
class BatteryConfig:
    """Battery sag: a 3S LiPo drained by the rotors' power; the thrust scales with its voltage.

    Thesis §9.1: 5100 mAh 3S, 11.1 V nominal, up to 22 min with no extra load: hover power
    5.1 Ah x 11.1 V / 1320 s = 154 W for the vehicle alone. Power scales as (thrust / m_q g)^1.5 (momentum theory).
    """

    enabled: bool = False  # off: an ideal supply at full voltage
    capacity_mAh: float = 5100.0
    cells: int = 3
    hover_power_W: float = 154.0
    internal_resistance_ohm: float = 0.015  # pack (3 x ~5 mOhm, estimate)
    initial_remaining_01: float = 1.0

    def __post_init__(self) -> None:
        _positive("battery", self.capacity_mAh, self.hover_power_W)
        _non_negative("battery.internal_resistance_ohm", self.internal_resistance_ohm)
        if self.cells < 1:
            raise ValueError("battery.cells must be >= 1")
        _in_range("battery.initial_remaining_01", self.initial_remaining_01, 0.0, 1.0)


@dataclass(frozen=True, slots=True)
class WindConfig:
    """Constant wind plus gusts (first-order Gauss-Markov per axis), applied as airframe drag."""

    mean_enu_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_tau_s: float = 2.0

    def __post_init__(self) -> None:
        _finite("wind.mean_enu_m_s", *self.mean_enu_m_s)
        _non_negative("wind.gust_std_m_s", self.gust_std_m_s)
        _positive("wind.gust_tau_s", self.gust_tau_s)


@dataclass(frozen=True, slots=True)
class GroundEffectConfig:
    """Ground effect below ``height_scale`` rotor diameters above the ground or the table (thesis §11.2).

    ``thrust_gain``: Cheeseman-Bennett T_IGE/T_OGE = 1 / (1 - (R / 4z)^2) per rotor. Turbulence: random
    forces/torques (Gauss-Markov, ``tau_s``) whose std grows as (1 - h / h0)^2 below h0 = height_scale x D.
    """

    thrust_gain: bool = False
    force_std_N: Vec3 = (0.0, 0.0, 0.0)  # ENU x, y, z at h = 0
    torque_std_Nm: float = 0.0  # per body axis at h = 0
    height_scale: float = 2.0  # in rotor diameters
    tau_s: float = 0.08

    def __post_init__(self) -> None:
        _non_negative("ground_effect.force_std_N", *self.force_std_N)
        _non_negative("ground_effect.torque_std_Nm", self.torque_std_Nm)
        _positive("ground_effect", self.height_scale, self.tau_s)


@dataclass(frozen=True, slots=True)
class ThrustMismatchConfig:
    """The true thrust curve differs from what MOT_THST_EXPO / MOT_THST_HOVER assume."""

    true_expo: float | None = None  # None: equal to MOT_THST_EXPO
    max_thrust_scale: float = 1.0  # the true max thrust / MotorConfig.max_thrust_N, all rotors
    per_motor_scale_std: float = 0.0  # seeded per-rotor spread of that scale (props, ESCs)

    def __post_init__(self) -> None:
        if self.true_expo is not None:
            _in_range("thrust_mismatch.true_expo", self.true_expo, -1.0, 1.0)
        _in_range("thrust_mismatch.max_thrust_scale", self.max_thrust_scale, 0.3, 2.0)
        _in_range("thrust_mismatch.per_motor_scale_std", self.per_motor_scale_std, 0.0, 0.3)


@dataclass(frozen=True, slots=True)
class DisturbanceConfig:
    """Every disturbance, each configurable and seeded. The default is none of them (an ideal vehicle)."""

    battery: BatteryConfig = field(default_factory=BatteryConfig)
    wind: WindConfig = field(default_factory=WindConfig)
    ground_effect: GroundEffectConfig = field(default_factory=GroundEffectConfig)
    thrust_mismatch: ThrustMismatchConfig = field(default_factory=ThrustMismatchConfig)

    @classmethod
    def lab(cls) -> DisturbanceConfig:
        """A plausible indoor flight: a real battery, draughts, ground-effect turbulence, a wrong thrust model."""
        return cls(
            battery=BatteryConfig(enabled=True),
            wind=WindConfig(mean_enu_m_s=(0.2, 0.0, 0.0), gust_std_m_s=0.3, gust_tau_s=2.0),
            ground_effect=GroundEffectConfig(thrust_gain=True, force_std_N=(0.6, 0.6, 1.0), torque_std_Nm=0.03),
            thrust_mismatch=ThrustMismatchConfig(true_expo=0.55, max_thrust_scale=0.97, per_motor_scale_std=0.02),
        )


SITL_GROUND_RELEASE_M_S = 1.2  # SIM_RATE_HZ 1200 x 1 mm (PhysicsConfig.ground_release_m_s)


@dataclass(frozen=True, slots=True)
class PhysicsConfig:
    """Everything the physics needs. ``dt_s`` is MuJoCo's step (1 kHz)."""

    dt_s: float = 0.001
    airframe: AirframeConfig = field(default_factory=AirframeConfig)
    motors: MotorConfig = field(default_factory=MotorConfig)
    rate_loop: RateLoopConfig = field(default_factory=RateLoopConfig)
    arm_kind: ArmKind = ArmKind.ARM
    arm: ArmConfig = field(default_factory=ArmConfig)
    bar: BarConfig = field(default_factory=BarConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    mocap: MocapBodyConfig = field(default_factory=MocapBodyConfig)
    crash: CrashConfig = field(default_factory=CrashConfig)
    disturbances: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    initial_xy_enu_m: tuple[float, float] = (0.0, 0.0)  # the vehicle starts at rest on the ground here
    initial_yaw_rad: float = 0.0  # ENU yaw, counter-clockwise from east
    # None: standing on the ground. A height: the CoM starts there, at rest, rotors spinning at the hover thrust of
    # the carried mass (as if it had been hovering; the rate loop needs armed inputs to keep it there)
    initial_height_m: float | None = None
    # ArduCopter SITL's ground contact (SIM_Aircraft::update_dynamics, GROUND_BEHAVIOR_NO_MOVEMENT): on the ground
    # the position is pinned each physics step while an upward velocity is kept and integrates the thrust in excess
    # of the weight (a downward one is zeroed); the vehicle comes free only once that velocity exceeds 1 mm per step,
    # i.e. SIM_RATE_HZ (1200) x 1 mm = 1.2 m/s. So it sits still while the velocity builds (a ratchet: never lost
    # below hover thrust) and then leaves at ~1.2 m/s. ``SITL_GROUND_RELEASE_M_S`` reproduces that; 0 (default): an
    # ordinary contact (a real frame, and the fake before)
    ground_release_m_s: float = 0.0

    def __post_init__(self) -> None:
        _in_range("dt_s", self.dt_s, 1e-4, 0.005)
        _in_range("ground_release_m_s", self.ground_release_m_s, 0.0, 10.0)
        if self.rate_loop.loop_hz * self.dt_s > 1.0 + 1e-12:
            raise ValueError("rate_loop.loop_hz must not exceed the physics rate 1/dt_s")
        _finite("initial_xy_enu_m", *self.initial_xy_enu_m)
        _finite("initial_yaw_rad", self.initial_yaw_rad)
        if self.initial_height_m is not None:
            _in_range("initial_height_m", self.initial_height_m, 0.0, 100.0)

    def carried_mass_kg(self) -> float:
        """m_q plus what is fixed to it (arm m_l or bar m'_l), without loads."""
        extra = {ArmKind.NONE: 0.0, ArmKind.ARM: self.arm.mass_kg, ArmKind.BAR: self.bar.mass_kg}[self.arm_kind]
        return self.airframe.mass_kg + extra

    def ideal_hover_throttle(self, mass_kg: float | None = None) -> float:
        """Throttle (ArduCopter's normalised thrust demand, before MOT_THST_EXPO) that balances ``mass_kg`` (default:
        m_q alone) on the ideal full supply (``cells`` x 4.2 V, no sag), with the voltage compensation of
        ``motors`` settled (``disturbances.hover_demand``). Without compensation: m g / (4 T_max)."""
        from groundstation.sim.disturbances import hover_demand  # (disturbances imports this module)

        m = self.airframe.mass_kg if mass_kg is None else mass_kg
        return hover_demand(self.motors, m * G_M_S2, None, None, self.disturbances.battery.cells)
