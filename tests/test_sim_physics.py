"""The fake vehicle's physics (groundstation.sim.physics): MuJoCo dynamics with ArduCopter's rate loop inside.

Every test simulates a bounded number of steps (no wall-clock waits, no sockets).
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from groundstation.sim.config import (
    ArmKind,
    BatteryConfig,
    CrashConfig,
    DisturbanceConfig,
    LoadConfig,
    MocapBodyConfig,
    MotorConfig,
    PhysicsConfig,
    RateLoopConfig,
)
from groundstation.sim.disturbances import (
    Battery,
    compensation_ratio,
    hover_weight_N,
    inverse_thrust_curve,
    learned_hover_demand,
    lift_scale,
    thrust_curve,
)
from groundstation.sim.interface import FlightInputs, PhysicsState, ServoInputs
from groundstation.sim.physics import (
    LOAD_BODY_ID0,
    VEHICLE_BODY_ID,
    CrashCheck,
    PhysicsInputError,
    QuadArmPhysics,
    hover_inputs,
    set_mujoco_stage_timers,
)
from groundstation.sim.vehicle import boot_params

NO_SERVO = ServoInputs()
ACRO_RP_RATE = math.radians(360.0)  # ArduCopter default, deg/s -> rad/s


def _cfg(**kw: object) -> PhysicsConfig:
    return replace(PhysicsConfig(), **kw)  # type: ignore[arg-type]


def _euler_zyx(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of body FLU -> world ENU [C.0.5-C.0.7]."""
    w, x, y, z = q
    r11, r21 = 1 - 2 * (y * y + z * z), 2 * (x * y + w * z)
    r31, r32, r33 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
    return math.atan2(r32, r33), math.asin(max(-1.0, min(1.0, -r31))), math.atan2(r21, r11)


def _hover_thr(cfg: PhysicsConfig) -> float:
    return cfg.ideal_hover_throttle(cfg.carried_mass_kg())


# ---------------------------------------------------------------------------------------------- hover, rates
def test_hover_holds_at_mot_thst_hover_vehicle_alone() -> None:
    cfg = _cfg(arm_kind=ArmKind.NONE, initial_height_m=2.0)
    ph = QuadArmPhysics(cfg)
    ph.step(hover_inputs(cfg), NO_SERVO, 10_000)  # 10 s at MOT_THST_HOVER
    s = ph.state()
    assert abs(s.p_enu_m[2] - 2.0) < 0.03
    assert math.hypot(s.p_enu_m[0], s.p_enu_m[1]) < 0.01
    roll, pitch, _ = _euler_zyx(s.q_wxyz)
    assert abs(roll) < 1e-3 and abs(pitch) < 1e-3
    assert not s.on_ground and not s.crashed
    # and the hover throttle is what holds it: 5 % more climbs
    ph2 = QuadArmPhysics(cfg)
    ph2.step(hover_inputs(cfg, cfg.motors.mot_thst_hover * 1.05), NO_SERVO, 10_000)
    assert ph2.state().p_enu_m[2] > 2.5


@pytest.mark.parametrize("axis", [0, 1])
def test_full_stick_roll_pitch_rate_reaches_acro_rp_rate(axis: int) -> None:
    cfg = _cfg(initial_height_m=30.0)
    ph = QuadArmPhysics(cfg)
    rate = [0.0, 0.0, 0.0]
    rate[axis] = ACRO_RP_RATE
    flight = FlightInputs(armed=True, rate_sp_frd_rad_s=(rate[0], rate[1], rate[2]), throttle_01=_hover_thr(cfg))
    # ATC_ACCEL_R/P_MAX 1100 deg/s^2 -> the ramp to 360 deg/s takes 0.33 s
    accel = cfg.rate_loop.accel_max_rad_s2[axis]
    ph.step(flight, NO_SERVO, 100)
    early = ph.state().gyro_frd_rad_s[axis]
    assert early < accel * 0.1 * 1.1  # not faster than the acceleration limit allows
    # the attitude target integrates the shaped rate, so the lag of the ramp is caught up (overshoot) first
    ph.step(flight, NO_SERVO, 900)
    samples = []
    for _ in range(50):
        ph.step(flight, NO_SERVO, 10)
        samples.append(ph.state().gyro_frd_rad_s[axis])
    assert all(abs(g - ACRO_RP_RATE) < 0.05 * ACRO_RP_RATE for g in samples), samples
    other = ph.state().gyro_frd_rad_s[1 - axis]
    assert abs(other) < 0.1 * ACRO_RP_RATE


def test_rate_directions_frd() -> None:
    """FRD +p rolls right (FLU roll +), +q pitches nose up (FLU pitch -), +r yaws clockwise (ENU yaw -)."""
    cfg = _cfg(initial_height_m=10.0)
    thr = _hover_thr(cfg)
    for axis, expect in ((0, (1, 0, 0)), (1, (0, -1, 0)), (2, (0, 0, -1))):
        ph = QuadArmPhysics(cfg)
        r = [0.0, 0.0, 0.0]
        r[axis] = 0.5
        ph.step(FlightInputs(True, (r[0], r[1], r[2]), thr), NO_SERVO, 400)
        angles = _euler_zyx(ph.state().q_wxyz)
        for a, e in zip(angles, expect, strict=True):
            if e:
                assert a * e > 0.05, (axis, angles)
            else:
                assert abs(a) < 0.02, (axis, angles)


def test_attitude_held_without_rate_command_after_a_manoeuvre() -> None:
    """ACRO integrates the rate target into an attitude target: zero sticks hold the attitude reached."""
    cfg = _cfg(initial_height_m=10.0)
    ph = QuadArmPhysics(cfg)
    thr = _hover_thr(cfg)
    ph.step(FlightInputs(True, (0.4, 0.0, 0.0), thr), NO_SERVO, 500)
    ph.step(FlightInputs(True, (0.0, 0.0, 0.0), thr), NO_SERVO, 500)
    roll1 = _euler_zyx(ph.state().q_wxyz)[0]
    ph.step(FlightInputs(True, (0.0, 0.0, 0.0), thr), NO_SERVO, 1000)
    roll2 = _euler_zyx(ph.state().q_wxyz)[0]
    assert roll1 > 0.1
    assert abs(roll2 - roll1) < 0.01


# ---------------------------------------------------------------------------------------------- motors
def test_motor_lag_is_first_order() -> None:
    cfg = _cfg(initial_height_m=10.0, rate_loop=RateLoopConfig(rate_loop_only=True))
    ph = QuadArmPhysics(cfg)
    thr0 = _hover_thr(cfg)
    ph.step(hover_inputs(cfg, thr0), NO_SERVO, 200)  # 200 steps: a multiple of the 2.5 ms tick grid
    t0 = ph.state().motor_thrust_N[0]
    thr1 = thr0 + 0.2
    # MOT_THST_EXPO matches the true curve: thrust = T_max x the demand, through the voltage compensation's
    # actuator a = inv_curve(t) / v at the ideal 12.6 V supply (v = 12.6 / MOT_BAT_VOLT_MAX)
    v = compensation_ratio(cfg.motors, 12.6)
    e = cfg.motors.mot_thst_expo
    t_final = cfg.motors.max_thrust_N * thrust_curve(inverse_thrust_curve(thr1, e) / v, e)
    tau = cfg.motors.time_constant_s
    n_tau = int(round(tau / cfg.dt_s))
    ph.step(hover_inputs(cfg, thr1), NO_SERVO, n_tau)
    frac_1tau = (ph.state().motor_thrust_N[0] - t0) / (t_final - t0)
    ph.step(hover_inputs(cfg, thr1), NO_SERVO, 4 * n_tau)
    frac_5tau = (ph.state().motor_thrust_N[0] - t0) / (t_final - t0)
    assert 1 - math.exp(-1) - 0.04 < frac_1tau < 1 - math.exp(-1) + 0.04
    assert frac_5tau > 0.98


def test_yaw_comes_from_rotor_drag_torque() -> None:
    """Yaw right (FRD +r) speeds up the CCW rotors MOT_1/2; without drag torque there is nothing to yaw with."""
    for coeff, expect_yaw in ((0.06, True), (0.0, False)):
        cfg = _cfg(initial_height_m=10.0, motors=replace(MotorConfig(), drag_torque_coeff_m=coeff))
        ph = QuadArmPhysics(cfg)
        ph.step(FlightInputs(True, (0.0, 0.0, 1.0), _hover_thr(cfg)), NO_SERVO, 300)
        s = ph.state()
        t = s.motor_thrust_N
        assert t[0] + t[1] > t[2] + t[3] + 0.1  # the mixer asks the CCW pair for more
        if expect_yaw:
            assert s.gyro_frd_rad_s[2] > 0.3
        else:
            assert abs(s.gyro_frd_rad_s[2]) < 1e-6


def test_disarmed_motors_stop_and_ground_idle_does_not_lift() -> None:
    cfg = _cfg()
    ph = QuadArmPhysics(cfg)
    ph.step(FlightInputs(armed=True, throttle_01=0.0), NO_SERVO, 500)
    s = ph.state()
    assert s.on_ground and max(s.motor_thrust_N) == 0.0
    assert s.motor_pwm_us == (1100, 1100, 1100, 1100)  # MOT_SPIN_ARM
    ph.step(FlightInputs(armed=False), NO_SERVO, 10)
    assert ph.state().motor_pwm_us == (1000, 1000, 1000, 1000)


# ---------------------------------------------------------------------------------------------- arm, gripper
def test_arm_servo_reaches_pwm_angle_at_its_speed_limit() -> None:
    cfg = _cfg()
    ph = QuadArmPhysics(cfg)
    assert abs(ph.state().arm_angle_rad - math.pi / 2) < 1e-6
    speed = cfg.arm.servo_speed_rad_s  # MG995: 60 deg in 0.2 s
    target = 3 * math.pi / 4
    pwm = int(round(cfg.arm.servo_pwm_us(target)))
    assert pwm == 1190  # 2000 us = 0 rad ... 920 us = pi rad
    servo = ServoInputs(arm_pwm_us=pwm)
    ph.step(FlightInputs(), servo, 100)  # 0.1 s: at most 0.52 rad of the 0.785 rad move
    moved = ph.state().arm_angle_rad - math.pi / 2
    assert 0.8 * speed * 0.1 < moved < 1.05 * speed * 0.1
    ph.step(FlightInputs(), servo, 400)
    s = ph.state()
    assert abs(s.arm_angle_rad - target) < 0.02
    assert abs(s.arm_rate_rad_s) < 0.05
    # PWM 0 means no signal: the servo holds
    ph.step(FlightInputs(), ServoInputs(arm_pwm_us=0), 200)
    assert abs(ph.state().arm_angle_rad - target) < 0.02


def test_arm_torque_mode_drives_the_joint() -> None:
    cfg = _cfg(initial_height_m=5.0)
    ph = QuadArmPhysics(cfg)
    thr = _hover_thr(cfg)
    ph.step(hover_inputs(cfg, thr), ServoInputs(arm_torque_Nm=0.3, arm_pwm_us=1460), 150)
    up = ph.state().arm_angle_rad
    assert up > math.pi / 2 + 0.2  # +y torque turns the arm from down towards backward (gamma grows)
    ph.step(hover_inputs(cfg, thr), ServoInputs(arm_torque_Nm=-0.3), 300)
    assert ph.state().arm_angle_rad < up - 0.2


def _grasp_scene(load_xy: tuple[float, float]) -> tuple[QuadArmPhysics, PhysicsConfig]:
    # the gripper tip hangs 15 mm above the floor at rest (gamma = pi/2); a 50 mm tall brick fits under it
    load = LoadConfig("brick", (load_xy[0], load_xy[1], 0.025))
    cfg = _cfg(scene=replace(PhysicsConfig().scene, loads=(load,)))
    return QuadArmPhysics(cfg), cfg


def test_gripper_grasps_a_load_within_tolerance_and_releases_it() -> None:
    ph, cfg = _grasp_scene((0.0, 0.0))
    ph.step(FlightInputs(), ServoInputs(gripper_pwm_us=1000), 200)
    assert ph.state().grasped_load is None
    ph.step(FlightInputs(), ServoInputs(gripper_pwm_us=1600), 10)
    s = ph.state()
    assert s.gripper_closed and s.grasped_load == "brick"
    # fly up with it
    lift = FlightInputs(True, (0.0, 0.0, 0.0), cfg.ideal_hover_throttle(cfg.carried_mass_kg() + 0.236) + 0.08)
    ph.step(lift, ServoInputs(gripper_pwm_us=1600), 1500)
    brick = next(b for b in ph.mocap_bodies() if b.name == "brick")
    s = ph.state()
    assert s.p_enu_m[2] > 0.6
    assert abs(brick.p_enu_m[2] - (s.p_enu_m[2] - 0.165 + 0.025)) < 0.03  # still under the gripper
    # open: it drops and lands on the floor
    hover = FlightInputs(True, (0.0, 0.0, 0.0), _hover_thr(cfg))
    held_below_m = s.p_enu_m[2] - brick.p_enu_m[2]
    ph.step(hover, ServoInputs(gripper_pwm_us=1000), 100)
    s = ph.state()
    assert not s.gripper_closed and s.grasped_load is None
    falling = next(b for b in ph.mocap_bodies() if b.name == "brick")
    assert s.p_enu_m[2] - falling.p_enu_m[2] > held_below_m + 0.04  # g t^2 / 2 = 0.049 m in 0.1 s
    ph.step(hover, ServoInputs(gripper_pwm_us=1000), 1500)
    landed = next(b for b in ph.mocap_bodies() if b.name == "brick")
    assert abs(landed.p_enu_m[2] - 0.025) < 0.01


def test_gripper_does_not_grasp_outside_tolerance() -> None:
    tol = PhysicsConfig().arm.grasp_tolerance_m
    # tip 15 mm above the floor, brick centre 25 mm: 10 mm vertical; put it 10 mm beyond the tolerance sideways
    ph, cfg = _grasp_scene((math.sqrt((tol + 0.01) ** 2 - 0.01**2), 0.0))
    ph.step(FlightInputs(), ServoInputs(gripper_pwm_us=1600), 10)
    s = ph.state()
    assert s.gripper_closed and s.grasped_load is None
    # reopen, move it within the tolerance (a fresh scene), close: now it grasps
    ph2, _ = _grasp_scene((math.sqrt((tol - 0.01) ** 2 - 0.01**2), 0.0))
    ph2.step(FlightInputs(), ServoInputs(gripper_pwm_us=1600), 10)
    assert ph2.state().grasped_load == "brick"


def test_spawn_load_during_a_run_keeps_the_state_and_the_load_falls_onto_the_table() -> None:
    cfg = _cfg(initial_height_m=2.0)
    ph = QuadArmPhysics(cfg)
    flight = hover_inputs(cfg, _hover_thr(cfg))
    ph.step(flight, NO_SERVO, 500)
    before = ph.state()
    table = cfg.scene.table
    assert table is not None
    ph.spawn_load("box1", (table.center_enu_m[0], table.center_enu_m[1], table.height_m + 0.3))
    after = ph.state()
    assert after.p_enu_m == before.p_enu_m and after.q_wxyz == before.q_wxyz and after.t_s == before.t_s
    ph.step(flight, NO_SERVO, 1500)
    box = next(b for b in ph.mocap_bodies() if b.name == "box1")
    assert box.body_id == LOAD_BODY_ID0
    assert abs(box.p_enu_m[2] - (table.height_m + 0.025)) < 0.01  # resting on the table top
    assert abs(ph.state().p_enu_m[2] - 2.0) < 0.05
    with pytest.raises(PhysicsInputError):
        ph.spawn_load("box1", (0.0, 0.0, 1.0))


# ---------------------------------------------------------------------------------------------- disturbances
def _run(cfg: PhysicsConfig, seed: int, steps: int = 2000) -> list[PhysicsState]:
    ph = QuadArmPhysics(cfg, seed=seed)
    out = []
    thr = _hover_thr(cfg)
    for k in range(steps // 50):
        rates = (0.2 * math.sin(0.1 * k), 0.1 * math.cos(0.07 * k), 0.0)
        ph.step(FlightInputs(True, rates, thr), ServoInputs(arm_pwm_us=1460 + 5 * (k % 20), gripper_pwm_us=1000), 50)
        out.append(ph.state())
    return out


def test_disturbances_change_the_motion_and_are_seeded() -> None:
    base = _cfg(initial_height_m=0.35)  # inside the ground effect (2 rotor diameters ~ 0.5 m)
    lab = replace(base, disturbances=DisturbanceConfig.lab())
    calm = _run(base, seed=1)
    a1, a2, b = _run(lab, seed=1), _run(lab, seed=1), _run(lab, seed=2)
    assert a1 == a2
    assert a1 != b
    assert max(abs(x.p_enu_m[0] - y.p_enu_m[0]) for x, y in zip(a1, b, strict=True)) > 1e-3
    assert max(abs(x.p_enu_m[0] - y.p_enu_m[0]) for x, y in zip(a1, calm, strict=True)) > 1e-3
    assert _run(base, seed=1) == _run(base, seed=7)  # without disturbances the seed does not matter


def test_wind_pushes_the_vehicle_downwind() -> None:
    from groundstation.sim.config import WindConfig

    cfg = _cfg(initial_height_m=5.0, disturbances=DisturbanceConfig(wind=WindConfig(mean_enu_m_s=(0.0, 3.0, 0.0))))
    ph = QuadArmPhysics(cfg)
    ph.step(FlightInputs(True, (0.0, 0.0, 0.0), _hover_thr(cfg)), NO_SERVO, 2000)
    s = ph.state()
    assert s.v_enu_m_s[1] > 0.5 and abs(s.v_enu_m_s[0]) < 0.05


def _drain(cfg: PhysicsConfig) -> tuple[PhysicsState, PhysicsState]:
    """The state after 1 s and after 10 s at the same throttle, on a small pack that drains in ~40 s of hover."""
    ph = QuadArmPhysics(cfg)
    flight = hover_inputs(cfg, _hover_thr(cfg))  # the ideal full supply's hover, with or without compensation
    ph.step(flight, NO_SERVO, 1000)
    s1 = ph.state()
    ph.step(flight, NO_SERVO, 9000)
    return s1, ph.state()


_SMALL_PACK = BatteryConfig(enabled=True, capacity_mAh=150.0)


def test_battery_sag_lowers_thrust_without_voltage_compensation() -> None:
    """MOT_BAT_VOLT_MAX 0 (ArduCopter's default): the same throttle makes less thrust as the pack sags."""
    cfg = _cfg(arm_kind=ArmKind.NONE, initial_height_m=20.0, disturbances=DisturbanceConfig(battery=_SMALL_PACK),
               motors=replace(MotorConfig(), mot_bat_volt_max=0.0, mot_bat_volt_min=0.0))
    s1, s2 = _drain(cfg)
    assert s2.battery_v < s1.battery_v - 0.3
    assert s2.battery_remaining_01 < s1.battery_remaining_01 - 0.15
    assert sum(s2.motor_thrust_N) < 0.97 * sum(s1.motor_thrust_N)
    assert s2.v_enu_m_s[2] < -0.2  # same throttle, less thrust: it sinks
    assert s2.battery_current_A > 5.0 and s2.battery_consumed_mAh > 20.0


def _compensated_thrust_N(cfg: PhysicsConfig, s: PhysicsState, throttle: float) -> float:
    """ArduCopter's compensation on this physics: a = inv_curve(t) / v, v = the resting voltage (V + I R) /
    MOT_BAT_VOLT_MAX; the rotors make T_max curve(a) lift_scale(V / 12.6 V)."""
    mo, b = cfg.motors, cfg.disturbances.battery
    e = mo.mot_thst_expo
    v = compensation_ratio(mo, s.battery_v + s.battery_current_A * b.internal_resistance_ohm)
    a = inverse_thrust_curve(throttle, e) / v
    return 4.0 * mo.max_thrust_N * thrust_curve(a, e) * lift_scale(s.battery_v / 12.6, e)


def test_voltage_compensation_holds_the_thrust_as_the_battery_sags() -> None:
    """MOT_BAT_VOLT_MAX/MIN 12.8/9.6 (SITL's copter.parm, the default here): the same throttle gives the same thrust
    while the pack drains (its open-circuit voltage is compensated; the I R sag, which ArduPilot's resting-voltage
    estimate removes, is not), as ArduCopter's model says; the uncompensated vehicle loses > 3 %."""
    cfg = _cfg(arm_kind=ArmKind.NONE, initial_height_m=20.0, disturbances=DisturbanceConfig(battery=_SMALL_PACK))
    assert cfg.motors.mot_bat_volt_max == 12.8 and cfg.motors.mot_bat_volt_min == 9.6
    s1, s2 = _drain(cfg)
    assert s2.battery_v < s1.battery_v - 0.3  # the same drain as without compensation
    t1, t2 = sum(s1.motor_thrust_N), sum(s2.motor_thrust_N)
    assert abs(t2 - t1) < 0.01 * t1, (t1, t2)
    thr = _hover_thr(cfg)
    for s, t in ((s1, t1), (s2, t2)):  # what the compensation gives, settled (the voltage moves slowly here)
        assert abs(t - _compensated_thrust_N(cfg, s, thr)) < 0.003 * t, (t, _compensated_thrust_N(cfg, s, thr))


def test_battery_flight_time_is_iris_class() -> None:
    """5100 mAh 3S at the hover power: about 22 min alone (thesis §9.1), ~16 min with the arm."""
    cfg = PhysicsConfig()
    w = hover_weight_N(cfg.airframe.mass_kg)
    for mass, lo_min, hi_min in ((cfg.airframe.mass_kg, 19.0, 23.0), (cfg.carried_mass_kg(), 14.0, 18.0)):
        b = Battery(BatteryConfig(enabled=True), w, cfg.motors.mot_thst_expo)
        t = 0.0
        while b.soc_01 > 0.0 and t < 3600.0:
            b.step(hover_weight_N(mass), 1.0)
            t += 1.0
        assert lo_min * 60 < t < hi_min * 60, (mass, t / 60)


# ---------------------------------------------------------------------------------------------- determinism
def test_same_seed_same_inputs_bit_identical_and_reset_reproduces() -> None:
    cfg = _cfg(initial_height_m=0.4, disturbances=DisturbanceConfig.lab())
    first = _run(cfg, seed=3, steps=1500)
    ph = QuadArmPhysics(cfg, seed=99)
    ph.step(hover_inputs(cfg), NO_SERVO, 777)
    ph.reset(seed=3)
    assert ph.time_s == 0.0
    again = []
    thr = _hover_thr(cfg)
    for k in range(1500 // 50):
        rates = (0.2 * math.sin(0.1 * k), 0.1 * math.cos(0.07 * k), 0.0)
        ph.step(FlightInputs(True, rates, thr), ServoInputs(arm_pwm_us=1460 + 5 * (k % 20), gripper_pwm_us=1000), 50)
        again.append(ph.state())
    assert first == again


# ---------------------------------------------------------------------------------------------- contacts, crash
def _flight_over_the_table(ph: QuadArmPhysics, cfg: PhysicsConfig) -> list[PhysicsState]:
    """Hover, drift over the table edge, descend onto the table top, then fall off it to the ground."""
    out = []
    hover = _hover_thr(cfg)
    for k in range(900):
        thr = hover if k < 300 else (hover * 0.9 if k < 600 else 0.0)
        pitch_rate = -2.0 if 100 <= k < 140 else (2.0 if 200 <= k < 240 else 0.0)  # lean nose down: drift +x
        ph.step(FlightInputs(armed=True, rate_sp_frd_rad_s=(0.0, pitch_rate, 0.0), throttle_01=thr), NO_SERVO, 3)
        out.append(ph.state())
    return out


def test_skipping_collision_detection_in_free_flight_changes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    # The physics switches MuJoCo's collision detection off while no vehicle part can touch anything (far
    # above the ground, away from the table). That must be a pure speed-up: the same flight with contacts
    # always on gives bit-identical states.
    cfg = _cfg(initial_height_m=1.3, initial_xy_enu_m=(1.2, 0.0))  # beside the table (2.5 +- 0.4 m in x)
    fast = _flight_over_the_table(QuadArmPhysics(cfg, seed=2), cfg)
    monkeypatch.setattr(QuadArmPhysics, "_set_contacts", lambda self, enabled: None)  # stays on from the start
    always = QuadArmPhysics(cfg, seed=2)
    assert always._contacts_on
    assert _flight_over_the_table(always, cfg) == fast
    # and the flight did go through both regimes: in the air away from everything, then touching
    assert any(not s.on_ground for s in fast) and any(s.on_ground for s in fast)
    assert max(s.p_enu_m[0] for s in fast) > 1.7  # drifted to within the table's contact margin


def test_mujoco_stage_timers_off_changes_nothing_but_the_timers() -> None:
    # The physics switches MuJoCo's profiling timers off (the bindings' mjcb_time: ~30 clock reads per step).
    # A pure speed-up: the same flight (contacts, table, ground) with the timers on gives bit-identical states.
    cfg = _cfg(initial_height_m=1.3, initial_xy_enu_m=(1.2, 0.0))
    try:
        assert set_mujoco_stage_timers(True)
        timed = QuadArmPhysics(cfg, seed=2, mujoco_timers=True)
        on = _flight_over_the_table(timed, cfg)
        assert timed.data.timer[0].duration > 0.0  # the timers did run
        untimed = QuadArmPhysics(cfg, seed=2)  # switches them off
        off = _flight_over_the_table(untimed, cfg)
        assert untimed.data.timer[0].duration == 0.0 and untimed.data.timer[0].number == timed.data.timer[0].number
        assert off == on
        assert any(s.on_ground for s in on) and any(not s.on_ground for s in on)
    finally:
        set_mujoco_stage_timers(False)


def _grasp_flight(ph: QuadArmPhysics, cfg: PhysicsConfig) -> list[tuple[PhysicsState, list[object]]]:
    """Grasp the brick on the floor, lift it, drop it, and spawn a second load onto the table."""
    out: list[tuple[PhysicsState, list[object]]] = []
    lift = FlightInputs(True, (0.0, 0.05, 0.0), cfg.ideal_hover_throttle(cfg.carried_mass_kg() + 0.236) + 0.08)
    for k, (fl, grip, n) in enumerate([(FlightInputs(), 1000, 200), (FlightInputs(), 1600, 10), (lift, 1600, 1200),
                                       (lift, 1000, 600)]):
        for _ in range(n // 10):
            ph.step(fl, ServoInputs(arm_pwm_us=1400 + 40 * k, gripper_pwm_us=grip), 10)
            out.append((ph.state(), ph.mocap_bodies()))
        if k == 2:
            table = cfg.scene.table
            assert table is not None
            ph.spawn_load("box2", (table.center_enu_m[0], table.center_enu_m[1], table.height_m + 0.2))
    return out


def test_drawn_only_geoms_left_out_of_the_physics_change_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    # The physics compiles its model without the geoms that are only drawn (legs, propellers, booms): MuJoCo
    # computes every geom's pose each step. Contacts (table, ground, loads), grasping and spawning loads must give
    # bit-identical states and mocap poses with them in the model.
    from groundstation.sim import physics as physics_mod
    from groundstation.sim.model import compile_model

    cfg = _cfg(initial_height_m=1.3, initial_xy_enu_m=(1.2, 0.0))
    lean = QuadArmPhysics(cfg, seed=2)
    flight = _flight_over_the_table(lean, cfg)
    gcfg = _grasp_scene((0.0, 0.0))[1]
    grasp = _grasp_flight(QuadArmPhysics(gcfg), gcfg)
    monkeypatch.setattr(physics_mod, "compile_model", lambda c, loads: compile_model(c, loads, visual=True))
    full = QuadArmPhysics(cfg, seed=2)
    assert full.model.ngeom == lean.model.ngeom + 12  # 4 legs, 4 propellers, 4 booms
    assert _flight_over_the_table(full, cfg) == flight
    assert _grasp_flight(QuadArmPhysics(gcfg), gcfg) == grasp
    assert any(s.on_ground for s in flight) and any(not s.on_ground for s in flight)
    assert any(s.grasped_load == "brick" for s, _ in grasp) and grasp[-1][0].grasped_load is None


def test_ground_contact_at_rest() -> None:
    cfg = _cfg()
    ph = QuadArmPhysics(cfg)
    ph.step(FlightInputs(), NO_SERVO, 2000)
    s = ph.state()
    assert s.on_ground and not s.crashed
    assert math.sqrt(sum(v * v for v in s.v_enu_m_s)) < 1e-3
    assert abs(s.p_enu_m[2] - cfg.airframe.gear_depth_m) < 0.005
    assert abs(s.arm_angle_rad - math.pi / 2) < 0.01


def test_takeoff_leaves_the_ground() -> None:
    cfg = _cfg()
    ph = QuadArmPhysics(cfg)
    ph.step(FlightInputs(armed=True, throttle_01=0.6), NO_SERVO, 1000)
    s = ph.state()
    assert not s.on_ground and s.p_enu_m[2] > 0.5


def test_impact_is_a_crash_and_a_soft_landing_is_not() -> None:
    drop = QuadArmPhysics(_cfg(initial_height_m=3.0))
    drop.step(FlightInputs(armed=False), NO_SERVO, 1500)  # motors stop: free fall, ~7.5 m/s at the floor
    assert drop.state().crashed
    cfg = _cfg(initial_height_m=1.0)
    soft = QuadArmPhysics(cfg)
    soft.step(FlightInputs(True, (0.0, 0.0, 0.0), _hover_thr(cfg) - 0.03), NO_SERVO, 4000)
    s = soft.state()
    assert s.on_ground and not s.crashed


def test_attitude_error_crash_check_needs_two_continuous_seconds() -> None:
    """ArduCopter's crash check: lean and attitude error both above 30 deg for 2 s while flying."""
    dt = 0.0025
    tilted = math.cos(math.radians(45.0))
    c = CrashCheck(CrashConfig())
    c.update(True, False, 1.0, 0.0, 1.0, dt)  # took off
    for _ in range(int(1.9 / dt)):
        assert not c.update(True, False, tilted, math.radians(40.0), 1.0, dt)
    c.update(True, False, 1.0, math.radians(40.0), 1.0, dt)  # passes through level: the count restarts
    for _ in range(int(1.9 / dt)):
        assert not c.update(True, False, tilted, math.radians(40.0), 1.0, dt)
    assert not CrashCheck(CrashConfig()).update(True, False, tilted, math.radians(20.0), 1.0, dt)  # small error
    for _ in range(int(0.1 / dt) + 1):
        c.update(True, False, tilted, math.radians(40.0), 1.0, dt)
    assert c.crashed
    assert c.update(False, True, 1.0, 0.0, 0.0, dt)  # latched
    # not while disarmed / throttle zero (flying False)
    d = CrashCheck(CrashConfig())
    for _ in range(int(3.0 / dt)):
        assert not d.update(False, False, tilted, math.radians(40.0), 1.0, dt)


# ---------------------------------------------------------------------------------------------- mocap, bar, errors
def test_mocap_bodies_apply_the_rigid_body_definition() -> None:
    yaw90 = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
    mocap = MocapBodyConfig(origin_body_m=(0.1, 0.0, 0.05), axes_q_wxyz=yaw90)
    cfg = _cfg(initial_yaw_rad=math.pi / 2, initial_xy_enu_m=(1.0, 2.0), mocap=mocap)
    ph = QuadArmPhysics(cfg)
    bodies = {b.name: b for b in ph.mocap_bodies()}
    v = bodies["vehicle"]
    assert v.body_id == VEHICLE_BODY_ID
    com = ph.state().p_enu_m
    # the body x axis points north (yaw 90 deg): the offset (0.1, 0, 0.05) lands at +0.1 north
    assert v.p_enu_m == pytest.approx((com[0], com[1] + 0.1, com[2] + 0.05), abs=1e-9)
    assert v.q_wxyz == pytest.approx((0.0, 0.0, 0.0, 1.0), abs=1e-9)  # 90 + 90 deg
    assert {"target1", "target2"} <= set(bodies)


def test_bar_configuration_hovers_with_the_carried_mass() -> None:
    cfg = _cfg(arm_kind=ArmKind.BAR, initial_height_m=2.0)
    ph = QuadArmPhysics(cfg)
    ph.step(hover_inputs(cfg, _hover_thr(cfg)), NO_SERVO, 3000)
    s = ph.state()
    assert abs(s.p_enu_m[2] - 2.0) < 0.03
    bar = next(b for b in ph.mocap_bodies() if b.name == "bar")
    assert bar.p_enu_m[2] == pytest.approx(s.p_enu_m[2] - 0.36, abs=0.01)
    assert abs(_hover_thr(cfg) - cfg.ideal_hover_throttle()) > 0.05  # the bar's 0.35 kg needs more throttle


@pytest.mark.parametrize("seed", [0, 3])
def test_boot_hover_throttle_is_what_the_true_rotors_hover_at(seed: int) -> None:
    """The booted MOT_THST_HOVER (what MOT_HOVER_LEARN converges to) is the demand the *true* rotors hover at:
    the thrust mismatch's curve, scale and seeded per-rotor spread included, with the battery's sag and the
    voltage compensation (the lab's disturbances without wind or ground effect, 2 m up). The old value was
    ArduCopter's model of the rotors (0.4142 with the arm, the true hover 0.4064 at seed 3): 1.9 % too much thrust,
    the station's take-off ran 15 cm ahead of its reference (tests/test_tasks_flights.py)."""
    lab = DisturbanceConfig.lab()
    dist = DisturbanceConfig(battery=lab.battery, thrust_mismatch=lab.thrust_mismatch)
    cfg = _cfg(initial_height_m=2.0, disturbances=dist)
    ph = QuadArmPhysics(cfg, seed=seed)
    hover = dict(boot_params(cfg, ph.rotor_max_thrust_N))["MOT_THST_HOVER"]
    model = dict(boot_params(cfg))["MOT_THST_HOVER"]  # the mismatch's mean scale, no seeded spread
    assert hover == pytest.approx(model, abs=0.01)
    assert hover < learned_hover_demand(replace(cfg, disturbances=DisturbanceConfig(battery=lab.battery)),
                                        cfg.carried_mass_kg()) - 0.004  # the true rotors are stronger at hover
    ph.step(hover_inputs(cfg, hover), NO_SERVO, 3000)
    s = ph.state()
    assert abs(s.p_enu_m[2] - 2.0) < 0.03 and abs(s.v_enu_m_s[2]) < 0.03, s  # old value: +0.65 m, +0.40 m/s (seed 3)
    ph2 = QuadArmPhysics(cfg, seed=seed)
    ph2.step(hover_inputs(cfg, hover * 1.02), NO_SERVO, 3000)
    assert ph2.state().p_enu_m[2] > 2.1  # 2 % more climbs: the bound above resolves the old error


def test_bad_inputs_raise_typed_errors_and_leave_the_state() -> None:
    ph = QuadArmPhysics(_cfg())
    before = ph.state()
    for bad in (FlightInputs(True, (math.nan, 0.0, 0.0), 0.3), FlightInputs(True, (0.0, 0.0, 0.0), math.inf)):
        with pytest.raises(PhysicsInputError):
            ph.step(bad, NO_SERVO, 10)
    with pytest.raises(PhysicsInputError):
        ph.step(FlightInputs(), ServoInputs(arm_torque_Nm=math.nan), 10)
    with pytest.raises(PhysicsInputError):
        ph.step(FlightInputs(), NO_SERVO, -1)
    with pytest.raises(PhysicsInputError):
        ph.spawn_load("a name far too long for MCP1", (0.0, 0.0, 1.0))
    assert ph.state() == before
    with pytest.raises(ValueError):
        MotorConfig(max_thrust_N=-1.0)
    with pytest.raises(ValueError):
        PhysicsConfig(dt_s=0.1)
