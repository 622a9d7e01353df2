"""Coupling between the fake vehicle's physics (MuJoCo) and its autopilot emulation (ArduCopter).

The autopilot (``groundstation.sim.autopilot``) decodes MAVLink/RC into ``FlightInputs`` and
``ServoInputs``; the physics (``groundstation.sim.physics``) runs ArduCopter's onboard rate loop,
mixer [2.0.1], motors and the arm, and reports ``PhysicsState`` and body poses for the mocap
streamer. Both run on simulated time only.
"""

from __future__ import annotations

from dataclasses import dataclass

from controllers._fastinit import fast_init  # a dataclass utility (no controller math)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@fast_init
@dataclass(frozen=True, slots=True)
class FlightInputs:
    """Autopilot -> physics, held until the next change."""

    armed: bool = False
    rate_sp_frd_rad_s: Vec3 = (0.0, 0.0, 0.0)  # body-rate target, FRD (ArduCopter's frame)
    throttle_01: float = 0.0  # collective throttle in [0, 1], before thrust linearisation (MOT_THST_EXPO)


@fast_init
@dataclass(frozen=True, slots=True)
class ServoInputs:
    """Autopilot -> physics. PWM in microseconds as received on the channel (0: no signal, hold)."""

    arm_pwm_us: int = 0  # RC6 / SERVO6
    gripper_pwm_us: int = 0  # RC7 / SERVO7
    arm_torque_Nm: float | None = None  # torque-driven arm mode only (None: servo mode)


@fast_init
@dataclass(frozen=True, slots=True)
class PhysicsState:
    """Ground truth, physics -> autopilot (its 'sensors') and tests."""

    t_s: float
    p_enu_m: Vec3  # vehicle CoM (without arm), world ENU
    v_enu_m_s: Vec3
    q_wxyz: Quat  # body FLU -> world ENU
    gyro_frd_rad_s: Vec3  # body rates in FRD
    arm_angle_rad: float  # gamma: 0 forward, pi/2 down, pi backward
    gripper_closed: bool
    grasped_load: str | None  # name of the load held, if any
    on_ground: bool
    motor_thrust_N: tuple[float, float, float, float]
    battery_v: float
    battery_remaining_01: float
    crashed: bool  # attitude/impact beyond ArduCopter's crash check
    # Added by the physics (defaults keep older constructors valid):
    motor_pwm_us: tuple[int, int, int, int] = (0, 0, 0, 0)  # ESC outputs MOT_1..4 (ArduCopter order), SERVO_OUTPUT_RAW
    battery_current_A: float = 0.0
    battery_consumed_mAh: float = 0.0
    arm_rate_rad_s: float = 0.0  # d(gamma)/dt
    att_target_error_rad: float = 0.0  # angle between the onboard attitude target and the attitude (crash check)


@fast_init
@dataclass(frozen=True, slots=True)
class BodyPose:
    """A mocap rigid body as the mocap system would see it (its own origin/axes definition)."""

    body_id: int
    name: str
    p_enu_m: Vec3
    q_wxyz: Quat
