"""The per-tick RC-override encoder (``RcOverrideBackend.encode``, inlined for speed) against the same mapping
composed from the module's documented one-step functions (``inverse_acro_expo``, the circular limit,
``pwm_from_stick``, ``acro_expo`` of the PWM actually sent, ``thrust_demand``, ``throttle_stick_from_demand``,
``throttle_pwm_from_stick``, ``arm_pwm_from_angle``, ``gripper_pwm``, the channel map): equal field by field
(the thrust demand to rounding) on random commands, expos, dead zones, thrust models and channel maps,
saturations and repeats included."""

from __future__ import annotations

import math
import random

import pytest

from groundstation.interfaces import RateThrustCommand
from groundstation.link.backends import (
    RC_IGNORE,
    RcOverride,
    RcOverrideBackend,
    acro_expo,
    arm_pwm_from_angle,
    gripper_pwm,
    inverse_acro_expo,
    pwm_from_stick,
    stick_from_pwm,
    throttle_pwm_from_stick,
    throttle_stick_from_demand,
    thrust_demand,
)
from groundstation.link.config import AcroRates, LinkConfig


def reference_encode(cfg: LinkConfig, acro: AcroRates, hover: float, cmd: RateThrustCommand,
                     arm_pwm: int, grip_pwm: int) -> RcOverride:
    """The mapping step by step, from the one-step functions (``arm_pwm``/``grip_pwm``: the servo values held)."""
    w = cmd.rates_b_flu_rad_s
    p, q, r = w[0], -w[1], -w[2]
    rp_full, y_full = math.radians(acro.rp_rate_deg_s), math.radians(acro.y_rate_deg_s)
    sx = inverse_acro_expo(p / rp_full, acro.rp_expo)
    sy = inverse_acro_expo(q / rp_full, acro.rp_expo)
    sz = inverse_acro_expo(r / y_full, acro.y_expo)
    sat = abs(p) > rp_full or abs(q) > rp_full or abs(r) > y_full
    norm = math.hypot(sx, sy)
    if norm > 1.0:
        sx, sy, sat = sx / norm, sy / norm, True
    pwms, flown = [], []
    for stick, rng, full, expo in ((sx, cfg.roll_pwm, rp_full, acro.rp_expo),
                                   (sy, cfg.pitch_pwm, rp_full, acro.rp_expo), (sz, cfg.yaw_pwm, y_full, acro.y_expo)):
        pwm = pwm_from_stick(stick, rng)
        pwms.append(pwm)
        flown.append(full * acro_expo(stick_from_pwm(pwm, rng), expo))
    d = thrust_demand(cmd.thrust_N, cfg.thrust, hover)
    d_cl = min(cfg.thrust.throttle_max, max(cfg.thrust.throttle_min, d))
    thr = throttle_pwm_from_stick(throttle_stick_from_demand(d_cl, hover), cfg.throttle_pwm)
    if cmd.arm_angle_rad is not None:
        arm_pwm = arm_pwm_from_angle(cmd.arm_angle_rad, cfg.arm_servo)
    if cmd.gripper_closed is not None:
        grip_pwm = gripper_pwm(cmd.gripper_closed, cfg.gripper)
    ch = cfg.channels
    chans = [RC_IGNORE] * 8
    for c, v in ((ch.roll, pwms[0]), (ch.pitch, pwms[1]), (ch.throttle, thr), (ch.yaw, pwms[2]), (ch.arm, arm_pwm),
                 (ch.gripper, grip_pwm)):
        chans[c - 1] = v
    return RcOverride(tuple(chans), (flown[0], flown[1], flown[2]), d_cl, sat, d_cl != d)  # type: ignore[arg-type]


def _config(rng: random.Random) -> tuple[LinkConfig, AcroRates, float]:
    chans = rng.sample(range(1, 9), 6)
    pwm = {"min_us": rng.choice((1000, 1100)), "max_us": rng.choice((1900, 2000)),
           "deadzone_us": rng.choice((0, 10, 30))}
    cfg = LinkConfig(
        roll_pwm=pwm, pitch_pwm=pwm, yaw_pwm={**pwm, "deadzone_us": rng.choice((0, 15))},
        channels=dict(zip(("roll", "pitch", "throttle", "yaw", "arm", "gripper"), chans, strict=True)),
        thrust={"linearised_by_vehicle": rng.random() < 0.7, "thrust_expo": rng.choice((0.0, 0.3, 0.65))})
    acro = AcroRates(rp_rate_deg_s=rng.choice((180.0, 360.0)), y_rate_deg_s=rng.choice((90.0, 202.5)),
                     rp_expo=rng.choice((0.0, 0.3, 0.95)), y_expo=rng.choice((0.0, 0.2)))
    return cfg, acro, rng.choice((0.2, 0.39, 0.5, 0.7))


@pytest.mark.parametrize("seed", range(8))
def test_encode_equals_the_step_by_step_mapping(seed: int) -> None:
    rng = random.Random(seed)
    cfg, acro, hover = _config(rng)
    backend = RcOverrideBackend(cfg, acro, hover)
    arm_pwm, grip_pwm = RC_IGNORE, RC_IGNORE
    last: RateThrustCommand | None = None
    for k in range(3000):
        if last is not None and k % 7 == 0:
            cmd = last  # the same command again (cached throttle / arm paths)
        else:
            scale = rng.choice((0.05, 1.0, 5.0, 20.0))  # small, hover-like, saturating
            cmd = RateThrustCommand(
                (rng.gauss(0.0, scale), rng.gauss(0.0, scale), rng.gauss(0.0, scale)),
                rng.choice((0.0, -1.0, 1e3)) if k % 50 == 0 else abs(rng.gauss(14.0, 6.0)),
                arm_angle_rad=rng.choice((None, rng.uniform(-0.5, 3.5))),
                gripper_closed=rng.choice((None, True, False)))
        want = reference_encode(cfg, acro, hover, cmd, arm_pwm, grip_pwm)
        got = backend.encode(cmd)
        # exact but for the thrust demand's rounding (T x (hover / W) against T hover / W: 1 ulp)
        assert (got.pwm_us, got.rates_frd_rad_s, got.rate_saturated, got.thrust_saturated) == (
            want.pwm_us, want.rates_frd_rad_s, want.rate_saturated, want.thrust_saturated), (k, cmd)
        assert got.thrust_demand_01 == pytest.approx(want.thrust_demand_01, rel=1e-12, abs=1e-15), (k, cmd)
        arm_pwm, grip_pwm = want.pwm_us[cfg.channels.arm - 1], want.pwm_us[cfg.channels.gripper - 1]
        last = cmd
