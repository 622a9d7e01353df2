"""Command backends: FLU -> FRD, ACRO stick scaling (expo, dead zone, circular limit), throttle, servos (RC6/RC7,
or DO_SET_SERVO with the attitude-target backend), the thrust model's hover mass from the vehicle profile."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.interfaces import RateThrustCommand
from groundstation.link.backends import (
    RC_IGNORE,
    AttitudeTargetBackend,
    CommandValueError,
    RcOverrideBackend,
    ServoCommander,
    ServoSet,
    acro_expo,
    arm_pwm_from_angle,
    inverse_acro_expo,
    pilot_throttle,
    stick_from_pwm,
    throttle_stick_from_demand,
    thrust_demand,
)
from groundstation.link.config import AcroRates, ArmServo, CommandBackendKind, LinkConfig, ServoOutputs, ThrustModel
from groundstation.settings import load_settings

CFG = LinkConfig()
ACRO = AcroRates(rp_rate_deg_s=360.0, y_rate_deg_s=180.0)
W = 1.442 * 9.81  # hover weight of the default thrust model, N


def rc(acro: AcroRates = ACRO, hover: float = 0.39, cfg: LinkConfig = CFG) -> RcOverrideBackend:
    return RcOverrideBackend(cfg, acro, hover)


def cmd(p: float = 0.0, q: float = 0.0, r: float = 0.0, thrust: float = W, **kw: object) -> RateThrustCommand:
    return RateThrustCommand((p, q, r), thrust, **kw)  # type: ignore[arg-type]


def test_centred_sticks_for_zero_rates() -> None:
    out = rc().encode(cmd())
    assert out.pwm_us[0] == 1500 and out.pwm_us[1] == 1500 and out.pwm_us[3] == 1500
    assert out.rates_frd_rad_s == (0.0, 0.0, 0.0)


def test_stick_directions_are_arducopters() -> None:
    b = rc()
    # FLU +p = roll right -> roll stick high
    assert b.encode(cmd(p=1.0)).pwm_us[0] > 1520
    # FLU +q = nose down -> pitch stick LOW (ArduCopter: pitch low = nose down)
    assert b.encode(cmd(q=1.0)).pwm_us[1] < 1480
    # FLU +r = counter-clockwise from above -> yaw stick low (yaw high = clockwise)
    assert b.encode(cmd(r=1.0)).pwm_us[3] < 1480
    assert b.encode(cmd(r=-1.0)).pwm_us[3] > 1520


def test_flu_to_frd_in_the_flown_rates() -> None:
    out = rc().encode(cmd(p=0.5, q=0.7, r=0.3))
    p, q, r = out.rates_frd_rad_s
    assert p == pytest.approx(0.5, abs=0.02)
    assert q == pytest.approx(-0.7, abs=0.02)
    assert r == pytest.approx(-0.3, abs=0.02)


def test_full_rate_is_full_stick_and_beyond_is_clamped() -> None:
    b = rc()
    full = math.radians(360.0)
    assert b.encode(cmd(p=full)).pwm_us[0] == 1900
    out = b.encode(cmd(p=-3 * full))
    assert out.pwm_us[0] == 1100 and out.rate_saturated
    assert b.encode(cmd(r=-math.radians(180.0))).pwm_us[3] == 1900  # FLU -r = clockwise = high


def test_circular_limit_keeps_direction() -> None:
    full = math.radians(360.0)
    out = rc().encode(cmd(p=full, q=-full))  # both full: outside ArduCopter's stick circle
    assert out.rate_saturated
    p, q, _ = out.rates_frd_rad_s
    assert math.hypot(p, q) <= full * 1.01
    assert p == pytest.approx(q, rel=0.02)  # FRD q = +full: same magnitude, direction kept


def test_dead_zone_is_skipped() -> None:
    # a small rate must leave the dead zone (1500 +- 20), else ArduCopter would read 0
    out = rc().encode(cmd(p=0.01))
    assert out.pwm_us[0] > 1520
    assert out.rates_frd_rad_s[0] > 0.0
    out = rc().encode(cmd(p=-0.01))
    assert out.pwm_us[0] < 1480 and out.rates_frd_rad_s[0] < 0.0


def test_rate_under_half_a_microsecond_is_centred() -> None:
    # 1 us past the dead zone is 2 pi / 380 rad/s of roll (~0.95 deg/s): a rate well under half of that is flown
    # as 0 (trim), not rounded up to a constant 0.95 deg/s that would tilt an open-loop (blind) descent
    step = math.radians(360.0) / 380.0
    for p in (0.3 * step, -0.3 * step, 1e-9):
        out = rc().encode(cmd(p=p))
        assert out.pwm_us[0] == 1500 and out.rates_frd_rad_s[0] == 0.0
    out = rc().encode(cmd(p=0.7 * step))
    assert out.pwm_us[0] == 1521 and out.rates_frd_rad_s[0] == pytest.approx(step)


@settings(max_examples=200, deadline=None)
@given(rate=st.floats(-6.0, 6.0), expo=st.sampled_from([0.0, 0.3, -0.3, 0.6]))
def test_rates_round_trip_through_arducopters_chain(rate: float, expo: float) -> None:
    acro = AcroRates(rp_rate_deg_s=360.0, y_rate_deg_s=180.0, rp_expo=expo, y_expo=expo)
    out = rc(acro).encode(cmd(p=rate))
    # reproduce what ArduCopter does with the PWM: norm_input_dz -> input_expo -> x rate
    flown = math.radians(360.0) * acro_expo(stick_from_pwm(out.pwm_us[0], CFG.roll_pwm), expo)
    want = max(-math.radians(360.0), min(math.radians(360.0), rate))
    # one microsecond of stick is 1/380 of full stick; expo makes the slope up to 1/(1-|e|) steeper there
    assert flown == pytest.approx(want, abs=math.radians(360.0) * 2.0 / 380.0 / (1.0 - abs(expo)) + 1e-9)
    assert out.rates_frd_rad_s[0] == pytest.approx(flown)


@given(y=st.floats(-1.0, 1.0), e=st.floats(-0.5, 0.9))
def test_inverse_expo(y: float, e: float) -> None:
    assert acro_expo(inverse_acro_expo(y, e), e) == pytest.approx(y, abs=1e-9)


def test_hover_thrust_gives_hover_throttle() -> None:
    b = rc(hover=0.39)
    out = b.encode(cmd(thrust=W))
    assert out.thrust_demand_01 == pytest.approx(0.39)
    assert not out.thrust_saturated
    stick = (out.pwm_us[2] - (1100 + 30)) / (1900 - 1130)  # inverse of pwm_to_range_dz
    assert pilot_throttle(stick, 0.39) == pytest.approx(0.39, abs=2e-3)


def test_mid_stick_is_hover_when_hover_is_half() -> None:
    assert throttle_stick_from_demand(0.5, 0.5) == pytest.approx(0.5)
    assert throttle_stick_from_demand(0.39, 0.39) == pytest.approx(0.5, abs=1e-6)  # ArduCopter's curve


@given(d=st.floats(0.0, 1.0), hover=st.floats(0.125, 0.6875))
def test_throttle_curve_inverse(d: float, hover: float) -> None:
    assert pilot_throttle(throttle_stick_from_demand(d, hover), hover) == pytest.approx(d, abs=1e-8)


def test_thrust_is_clamped_and_flagged() -> None:
    b = rc()
    hi = b.encode(cmd(thrust=10 * W))
    assert hi.thrust_demand_01 == CFG.thrust.throttle_max and hi.thrust_saturated
    lo = b.encode(cmd(thrust=-5.0))
    assert lo.thrust_demand_01 == CFG.thrust.throttle_min and lo.thrust_saturated
    assert lo.pwm_us[2] == 1100
    assert 1100 <= hi.pwm_us[2] <= 1900


def test_thrust_expo_inverse_when_vehicle_does_not_linearise() -> None:
    m = ThrustModel(linearised_by_vehicle=False, thrust_expo=0.65)
    for T in (2.0, W, 1.8 * W):
        f = T * 0.39 / W
        u = thrust_demand(T, m, 0.39)
        assert (1 - 0.65) * u + 0.65 * u * u == pytest.approx(f, rel=1e-9)
    assert thrust_demand(W, ThrustModel(), 0.39) == pytest.approx(0.39)


def test_arm_joint_and_gripper_channels() -> None:
    b = rc()
    first = b.encode(cmd())
    assert first.pwm_us[5] == RC_IGNORE and first.pwm_us[6] == RC_IGNORE  # never set: ignore
    assert first.pwm_us[4] == RC_IGNORE and first.pwm_us[7] == RC_IGNORE  # ch5/ch8 untouched
    assert b.encode(cmd(arm_angle_rad=0.0)).pwm_us[5] == 2000
    assert b.encode(cmd(arm_angle_rad=math.pi)).pwm_us[5] == 920
    assert b.encode(cmd(arm_angle_rad=math.pi / 2)).pwm_us[5] == 1460
    assert b.encode(cmd(arm_angle_rad=5.0)).pwm_us[5] == 920  # clamped to [0, pi]
    kept = b.encode(cmd())  # None: keep (and re-send) the last value
    assert kept.pwm_us[5] == 920
    assert b.encode(cmd(gripper_closed=True)).pwm_us[6] == 1600
    assert b.encode(cmd()).pwm_us[6] == 1600
    assert b.encode(cmd(gripper_closed=False)).pwm_us[6] == 1000


def test_arm_calibration_piecewise() -> None:
    servo = ArmServo(points=((0.0, 2000), (1.0, 1700), (math.pi, 900)))
    assert arm_pwm_from_angle(0.5, servo) == 1850
    assert arm_pwm_from_angle(1.0, servo) == 1700
    with pytest.raises(ValueError):
        ArmServo(points=((0.0, 2000), (0.0, 1000), (math.pi, 900)))


def test_channel_map_is_followed() -> None:
    from groundstation.link.config import ChannelMap

    cfg = LinkConfig(channels=ChannelMap(roll=2, pitch=1, throttle=3, yaw=4, arm=8, gripper=5))
    out = RcOverrideBackend(cfg, ACRO, 0.39).encode(cmd(p=1.0, arm_angle_rad=0.0, gripper_closed=True))
    assert out.pwm_us[1] > 1520 and out.pwm_us[0] == 1500
    assert out.pwm_us[7] == 2000 and out.pwm_us[4] == 1600
    with pytest.raises(ValueError):
        ChannelMap(roll=1, pitch=1)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_non_finite_commands_are_refused(bad: float) -> None:
    with pytest.raises(CommandValueError):
        rc().encode(cmd(p=bad))
    with pytest.raises(CommandValueError):
        rc().encode(cmd(thrust=bad))
    with pytest.raises(CommandValueError):
        AttitudeTargetBackend(CFG, 0.39).encode(cmd(arm_angle_rad=bad), 0.0)


def test_attitude_target_backend() -> None:
    cfg = LinkConfig(backend=CommandBackendKind.ATTITUDE_TARGET)
    out = AttitudeTargetBackend(cfg, 0.39).encode(cmd(p=0.1, q=0.2, r=0.3, thrust=W), 0.0)
    assert out.rates_frd_rad_s == (0.1, -0.2, -0.3)
    assert out.thrust_01 == pytest.approx(0.39)
    assert AttitudeTargetBackend(cfg, 0.39).encode(cmd(thrust=100 * W), 0.0).thrust_01 == cfg.thrust.throttle_max
    assert out.servos == ()  # no arm angle or gripper given yet: no DO_SET_SERVO


def test_throttle_low_for_arming() -> None:
    out = rc().throttle_low()
    assert out.pwm_us[:4] == (1500, 1500, 1100, 1500)


def test_attitude_target_sends_arm_and_gripper_as_do_set_servo_on_change_rate_limited_and_refreshed() -> None:
    """SERVO6 (arm, the RC calibration: 2000 us at 0 .. 920 us at pi) and SERVO7 (gripper 1000/1600): due at once,
    then a change waits out min_interval_s (and the latest value goes), an unchanged value is re-sent every
    refresh_s."""
    b = AttitudeTargetBackend(LinkConfig(backend=CommandBackendKind.ATTITUDE_TARGET), 0.39)
    first = b.encode(cmd(arm_angle_rad=math.pi / 2, gripper_closed=False), 0.0).servos
    assert first == (ServoSet(6, 1460), ServoSet(7, 1000))
    assert b.encode(cmd(arm_angle_rad=math.pi / 2, gripper_closed=False), 0.02).servos == ()  # unchanged
    assert b.encode(cmd(arm_angle_rad=0.0, gripper_closed=True), 0.05).servos == ()  # changed, but too soon
    assert b.encode(cmd(arm_angle_rad=math.pi, gripper_closed=True), 0.08).servos == ()
    assert b.encode(cmd(), 0.10).servos == (ServoSet(6, 920), ServoSet(7, 1600))  # the latest values, at 0.1 s
    assert b.encode(cmd(arm_angle_rad=math.pi, gripper_closed=True), 0.5).servos == ()
    assert b.encode(cmd(arm_angle_rad=math.pi, gripper_closed=True), 1.1).servos == (ServoSet(6, 920),
                                                                                     ServoSet(7, 1600))  # refresh
    # a sweeping angle (the inspection circle moves gamma every tick) goes out at most every min_interval_s
    sent = [(2.0 + 0.02 * k, sv) for k in range(200)
            for sv in b.encode(cmd(arm_angle_rad=1.0 + 0.002 * k), 2.0 + 0.02 * k).servos]
    arm = [(t, sv) for t, sv in sent if sv.servo == 6]
    gaps = [t1 - t0 for (t0, _), (t1, _) in zip(arm, arm[1:], strict=False)]
    assert min(gaps) >= 0.1 - 1e-9 and max(gaps) <= 0.12 + 1e-9  # 50 Hz ticks: every 5th or 6th
    assert len({sv.pwm_us for _, sv in arm}) == len(arm) >= 30  # 4 s, each a new value, the last one sent


def test_servo_outputs_are_configurable_and_validated() -> None:
    c = ServoCommander(ServoOutputs(arm=9, gripper=10), ArmServo(), LinkConfig().gripper)
    assert c.update(0.0, True, 0.0) == (ServoSet(9, 2000), ServoSet(10, 1600))
    with pytest.raises(ValueError):
        ServoOutputs(arm=7, gripper=7)
    with pytest.raises(ValueError):
        ServoOutputs(arm=4)  # 1-4 are the motors
    with pytest.raises(CommandValueError):
        c.update(math.nan, None, 1.0)


def test_hover_mass_defaults_to_the_vehicle_profiles_carried_mass() -> None:
    """The vehicle learns MOT_THST_HOVER with what it carries: unset, ``hover_mass_kg`` is m_q (+ arm, + bar)."""
    assert load_settings().link.thrust.hover_mass_kg == pytest.approx(1.442)
    assert load_settings(None, {"vehicle": {"arm": {}}}).link.thrust.hover_mass_kg == pytest.approx(1.442 + 0.290)
    assert load_settings(None, {"vehicle": {"bar": {}, "m_vehicle_kg": 1.5}}).link.thrust.hover_mass_kg == \
        pytest.approx(1.5 + 0.350)
    assert load_settings(None, {"vehicle": {"arm": {}}, "link": {"thrust": {"hover_mass_kg": 1.6}}}
                         ).link.thrust.hover_mass_kg == 1.6  # explicit wins
    assert ThrustModel().hover_mass() == 1.442  # a LinkConfig alone (no vehicle profile): the IRIS+
    # the thrust model uses it: the hover weight of the carried mass maps to MOT_THST_HOVER
    cfg = load_settings(None, {"vehicle": {"arm": {}}}).link
    assert rc(cfg=cfg).encode(cmd(thrust=(1.442 + 0.290) * 9.81)).thrust_demand_01 == pytest.approx(0.39)
    with pytest.raises(ValueError, match="vehicle.arm.m_arm_kg"):  # a bad section is still reported by name
        load_settings(None, {"vehicle": {"arm": {"m_arm_kg": -1.0}}})
