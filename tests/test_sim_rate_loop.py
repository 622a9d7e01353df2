"""ArduCopter's ACRO rate loop and mixer (``groundstation.sim.rate_loop.acro_update``, the one formulation), compiled
by numba and run by CPython (``GS_SIM_NO_JIT=1``): the same outputs and state, bit for bit, on random input sequences
that reach every branch (disarm/ground idle/flying, saturation, sqrt_controller beyond its linear region, rate
limits, input time constant, rate-loop-only, expo 0), so a run gives the same trajectory with or without numba.
Not a comparison of two implementations (there is one): a check that numba compiles it faithfully.
"""

from __future__ import annotations

import math
import os
import random
from dataclasses import replace

import pytest

from controllers.jit import jit_enabled, numba_installed
from groundstation.sim.config import AxisPidConfig, MotorConfig, RateLoopConfig
from groundstation.sim.disturbances import inverse_thrust_curve, thrust_curve
from groundstation.sim.interface import Quat, Vec3
from groundstation.sim.rate_loop import (
    PITCH_FACTORS,
    ROLL_FACTORS,
    YAW_FACTORS,
    AcroController,
    SpoolState,
    acro_update,
)

needs_numba = pytest.mark.skipif(not numba_installed(), reason="numba not installed: one way only")


def _both(loop: RateLoopConfig, motors: MotorConfig) -> tuple[AcroController, AcroController]:
    """(compiled, CPython) controllers."""
    old = os.environ.pop("GS_SIM_NO_JIT", None)
    try:
        jit = AcroController(loop, motors)
        os.environ["GS_SIM_NO_JIT"] = "1"
        ref = AcroController(loop, motors)
    finally:
        os.environ.pop("GS_SIM_NO_JIT", None)
        if old is not None:
            os.environ["GS_SIM_NO_JIT"] = old
    assert jit.compiled and not ref.compiled
    return jit, ref


# ------------------------------------------------------------------------------------------------- tests
def _unit_q(rng: random.Random, spread: float) -> Quat:
    w = 1.0 + rng.uniform(-spread, spread) if rng.random() < 0.9 else rng.uniform(-1.0, 1.0)
    x, y, z = (rng.uniform(-spread, spread) for _ in range(3))
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


def _configs() -> list[tuple[RateLoopConfig, MotorConfig]]:
    rl, mo = RateLoopConfig(), MotorConfig()
    return [
        (rl, mo),
        (replace(rl, rate_loop_only=True), mo),
        (replace(rl, input_tc_s=0.01, rate_max_rad_s=(2.0, 3.0, 1.0)), replace(mo, mot_thst_expo=0.0)),
        (replace(rl, accel_max_rad_s2=(0.0, 5.0, 0.0), angle_p=(0.0, 4.5, 9.0)), replace(mo, mot_thst_expo=-0.3)),
        (replace(rl, yaw=AxisPidConfig(0.2, 0.0, 0.01, 0.3, 0.0, 0.0, 0.0, ff=0.05), thr_mix_man=0.5), mo),
    ]


def _state(c: AcroController) -> tuple[object, ...]:
    return (c.pwm_us, int(c.spool), c.att_error_rad, c.integrators(), c.attitude_target_q_wxyz,
            c.rate_target_frd_rad_s, c.lift_max, c.batt_voltage_ratio)


@needs_numba
@pytest.mark.parametrize("case", range(len(_configs())))
def test_rate_loop_compiled_is_cpython_bit_for_bit(case: int) -> None:
    loop, motors = _configs()[case]
    rng = random.Random(1000 + case)
    jit, ref = _both(loop, motors)
    branches: set[str] = set()
    for k in range(6000):
        segment = (k // 150) % 6  # hold a regime for a while so that the filters and the I terms build up
        armed = segment != 0 or rng.random() < 0.5
        big = segment in (2, 3)
        rate: Vec3 = (rng.uniform(-12.0, 12.0), rng.uniform(-12.0, 12.0), rng.uniform(-6.0, 6.0)) if big else (
            rng.gauss(0.0, 0.5), rng.gauss(0.0, 0.5), rng.gauss(0.0, 0.3))
        thr = rng.choice([0.0, -0.1, 1.2, 0.05, 0.95]) if segment in (4, 5) else rng.uniform(0.2, 0.7)
        q = _unit_q(rng, 0.8 if segment == 3 else 0.05)
        gyro: Vec3 = (rng.gauss(0.0, 2.0), rng.gauss(0.0, 2.0), rng.gauss(0.0, 1.0))
        on_ground = segment == 5 and rng.random() < 0.5
        dt = rng.choice([0.002, 0.003, 0.0025, 0.001])
        if k % 97 == 0:  # the battery monitor's reading: none, in range, below MIN, above MAX, implausible
            v = rng.choice([0.0, 12.6, 11.1, 9.0, 13.5, 2.0])
            jit.set_battery_voltage(v)
            ref.set_battery_voltage(v)
        out_j = jit.update(armed, rate, thr, q, gyro, on_ground, dt)
        out_r = ref.update(armed, rate, thr, q, gyro, on_ground, dt)
        assert out_j == out_r, k  # same operations, same order, same bits
        assert _state(jit) == _state(ref), k
        branches.add(SpoolState(ref.spool).name)
        if any(a in (0.0, 1.0) for a in out_r) and ref.spool is SpoolState.THROTTLE_UNLIMITED:
            branches.add("saturated")
        if ref.att_error_rad > 0.5:
            branches.add("large attitude error")
    assert {"SHUT_DOWN", "GROUND_IDLE", "THROTTLE_UNLIMITED", "saturated"} <= branches
    if not loop.rate_loop_only:
        assert "large attitude error" in branches


def test_disarmed_and_ground_idle_outputs() -> None:
    """Disarmed: motors stopped at MOT_PWM_MIN, I terms and targets reset; armed at zero throttle on the ground:
    MOT_SPIN_ARM idle; flying: the spool is THROTTLE_UNLIMITED and a hover throttle gives equal motors."""
    loop, motors = RateLoopConfig(), MotorConfig()
    c = AcroController(loop, motors)
    q: Quat = (1.0, 0.0, 0.0, 0.0)
    z: Vec3 = (0.0, 0.0, 0.0)
    assert c.update(False, (1.0, 1.0, 1.0), 0.5, q, z, True, 0.0025) == (0.0, 0.0, 0.0, 0.0)
    assert c.spool is SpoolState.SHUT_DOWN and c.pwm_us == (motors.mot_pwm_min_us,) * 4
    assert c.update(True, z, 0.0, q, z, True, 0.0025) == (0.0, 0.0, 0.0, 0.0)
    idle = int(round(motors.mot_pwm_min_us + (motors.mot_pwm_max_us - motors.mot_pwm_min_us) * 0.10))
    assert c.spool is SpoolState.GROUND_IDLE and c.pwm_us == (idle,) * 4
    out = c.update(True, z, 0.4, q, z, False, 0.0025)
    assert c.spool is SpoolState.THROTTLE_UNLIMITED
    assert out[0] == out[1] == out[2] == out[3] > 0.0
    assert c.integrators() == z and c.attitude_target_q_wxyz == q


def test_rate_loop_factor_tables_are_arducopter_quad_x() -> None:
    # the fast mixer hard-codes these as exact halves; the tables document them
    assert ROLL_FACTORS == (-0.5, 0.5, 0.5, -0.5)
    assert PITCH_FACTORS == (0.5, -0.5, 0.5, -0.5)
    assert YAW_FACTORS == (0.5, 0.5, -0.5, -0.5)


@needs_numba
def test_gs_sim_no_jit_selects_cpython(monkeypatch: pytest.MonkeyPatch) -> None:
    loop, motors = RateLoopConfig(), MotorConfig()
    monkeypatch.delenv("GS_SIM_NO_JIT", raising=False)
    assert AcroController(loop, motors).compiled  # numba is a dependency (pyproject.toml)
    monkeypatch.setenv("GS_SIM_NO_JIT", "1")
    c = AcroController(loop, motors)
    assert not c.compiled and c._kernel is acro_update


@needs_numba
def test_compiled_controller_takes_integer_commands_like_the_python_one() -> None:
    jit, ref = _both(RateLoopConfig(), MotorConfig())
    q: Quat = (1.0, 0.0, 0.0, 0.0)
    for _ in range(5):
        assert jit.update(True, (1, 0, -1), 1, q, (0.0, 0.0, 0.0), False, 0.0025) == ref.update(
            True, (1, 0, -1), 1, q, (0.0, 0.0, 0.0), False, 0.0025)
        assert _state(jit) == _state(ref)


@pytest.mark.parametrize("compiled", [True, False])
def test_voltage_compensation_is_arducopters(compiled: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    """AP_Motors_Thrust_Linearization: the resting voltage constrained to [MOT_BAT_VOLT_MIN, MAX], low-passed at
    0.5 Hz, v = V / MAX, lift_max = (1 - e) v + e v^2; a level, still vehicle's four motors then get
    a = inv_curve(lift_max t / lift_max) / v = inv_curve(t) / v. No reading (or below MIN / 4): no compensation."""
    if compiled and not jit_enabled("GS_SIM_NO_JIT"):
        pytest.skip("numba not installed, or GS_SIM_NO_JIT set (the CPython rerun): the compiled case needs it")
    if not compiled:
        monkeypatch.setenv("GS_SIM_NO_JIT", "1")
    loop, motors = replace(RateLoopConfig(), rate_loop_only=True), MotorConfig()
    assert (motors.mot_bat_volt_max, motors.mot_bat_volt_min) == (12.8, 9.6)  # SITL's copter.parm
    e, thr, dt = motors.mot_thst_expo, 0.4, 1.0 / loop.loop_hz
    c = AcroController(loop, motors)
    assert c.compiled is compiled

    def run(n: int) -> tuple[float, float, float, float]:
        out = (0.0, 0.0, 0.0, 0.0)
        for _ in range(n):
            out = c.update(True, (0.0, 0.0, 0.0), thr, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False, dt)
        return out

    c.set_battery_voltage(12.8, settle=True)
    a = run(4)
    assert c.batt_voltage_ratio == 1.0 and c.lift_max == 1.0
    assert a == pytest.approx((inverse_thrust_curve(thr, e),) * 4, abs=1e-12)  # full voltage: the plain curve
    c.set_battery_voltage(11.52)  # v = 0.9: the 0.5 Hz filter moves 63 % in 1 / (2 pi 0.5) s
    run(round(1.0 / (2.0 * math.pi * 0.5) / dt))
    assert c.batt_voltage_ratio == pytest.approx(1.0 - 0.1 * (1.0 - math.exp(-1.0)), abs=2e-3)
    a = run(round(6.0 / dt))  # settled
    assert c.batt_voltage_ratio == pytest.approx(0.9, abs=1e-4)
    assert c.lift_max == pytest.approx(0.35 * 0.9 + 0.65 * 0.81, abs=1e-4)
    assert a == pytest.approx((inverse_thrust_curve(thr, e) / 0.9,) * 4, abs=1e-4)
    # the true thrust T_max curve(a v) (ArduCopter's model of a motor on a lower voltage) is the demand again
    assert thrust_curve(a[0] * 0.9, e) == pytest.approx(thr, abs=1e-4)
    c.set_battery_voltage(8.0)  # below MOT_BAT_VOLT_MIN: constrained to 9.6 V
    run(round(6.0 / dt))
    assert c.batt_voltage_ratio == pytest.approx(9.6 / 12.8, abs=1e-4)
    c.set_battery_voltage(0.0)  # no reading: no compensation at once
    a = run(1)
    assert c.batt_voltage_ratio == 1.0 and c.lift_max == 1.0
    assert a == pytest.approx((inverse_thrust_curve(thr, e),) * 4, abs=1e-12)
    off = AcroController(loop, replace(motors, mot_bat_volt_max=0.0))  # MOT_BAT_VOLT_MAX 0: off
    off.set_battery_voltage(11.0, settle=True)
    assert off.update(True, (0.0, 0.0, 0.0), thr, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), False, dt) == \
        pytest.approx((inverse_thrust_curve(thr, e),) * 4, abs=1e-12)


def test_inverse_thrust_curve_inverts_the_thrust_curve() -> None:
    """The linearisation the mixer applies (``disturbances.inverse_thrust_curve``) is the thrust curve's inverse on
    [0, 1] for every MOT_THST_EXPO in [0, 1], and maps 0 and 1 to themselves."""
    rng = random.Random(3)
    for _ in range(500):
        t, e = rng.uniform(0.0, 1.0), rng.choice((0.0, 0.65, rng.uniform(1e-6, 1.0)))
        a = inverse_thrust_curve(t, e)
        assert 0.0 <= a <= 1.0 + 1e-15
        assert thrust_curve(a, e) == pytest.approx(t, abs=1e-12)
    for e in (0.0, 0.3, 0.65, 1.0):
        assert inverse_thrust_curve(0.0, e) == pytest.approx(0.0, abs=1e-15)
        assert inverse_thrust_curve(1.0, e) == pytest.approx(1.0, abs=1e-15)
