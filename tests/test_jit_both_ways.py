"""The one function of the flight controller's step (``controllers.flight.flight_step``) and of the RC-override encode
(``link.backends.rc_encode``), compiled by numba and run by CPython (``GS_NO_JIT=1``): the same results, bit for bit.

Not a comparison of two implementations (there is one): a check that numba compiles the reference faithfully
(no fastmath, IEEE sqrt, the C library's sin/cos as CPython's, Python's rounding and integer semantics). Each case
runs a controller built each way side by side over a sequence of steps from one random state (so the carried
state, delta-hat, the last n* and the numeric omega* filter, is compared too) and asserts equal outputs, compared
by ``repr`` (so that NaN, -0.0 and the flags count), equal exceptions, and an unchanged state after an exception.
The states reach every branch: both u_b variants and every range of Omega (|e_v| up to 4 m/s), the delta-hat box
(small boxes, large integral gains), frozen integral, heading on/off and the yaw-rate limit (attitudes near
cos(phi) = 0), analytic and numeric omega*, and the degenerate thrust (a* near -g e3).
"""

from __future__ import annotations

import math
import os
import random
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.flight import ControllerInputError, FlightController, flight_step
from controllers.geometry import R_from_quat_wxyz
from controllers.jit import numba_installed
from controllers.types import ControllerConfig, ControllerVariant, FlightGains, FlightState, OmegaStarMode, Setpoint
from groundstation.interfaces import RateThrustCommand
from groundstation.link.backends import CommandValueError, RcOverrideBackend, rc_encode
from groundstation.link.config import AcroRates, LinkConfig

pytestmark = pytest.mark.skipif(not numba_installed(), reason="numba not installed: one way only")
T = TypeVar("T")


@contextmanager
def _no_jit(on: bool) -> Iterator[None]:
    old = os.environ.pop("GS_NO_JIT", None)
    if on:
        os.environ["GS_NO_JIT"] = "1"
    try:
        yield
    finally:
        os.environ.pop("GS_NO_JIT", None)
        if old is not None:
            os.environ["GS_NO_JIT"] = old


def _both(make: Callable[[], T]) -> tuple[T, T]:
    """(compiled, CPython) objects built by ``make``."""
    with _no_jit(False):
        compiled = make()
    with _no_jit(True):
        plain = make()
    return compiled, plain


def _vec(rng: random.Random, scale: float, z: float = 0.0) -> tuple[float, float, float]:
    return (rng.gauss(0, scale), rng.gauss(0, scale), z + rng.gauss(0, scale))


def _attitude(rng: random.Random) -> tuple[tuple[float, float, float], ...]:
    kind = rng.randrange(4)
    if kind == 0:  # near hover
        q = (1.0, rng.gauss(0, 0.05), rng.gauss(0, 0.05), rng.gauss(0, 0.5))
    elif kind == 1:  # anything
        q = tuple(rng.gauss(0, 1) for _ in range(4))
    elif kind == 2:  # roll near 90 deg: cos(phi) ~ 0 (heading guard)
        a = math.pi / 2 + rng.gauss(0, 0.02)
        q = (math.cos(a / 2), math.sin(a / 2), rng.gauss(0, 0.01), rng.gauss(0, 0.01))
    else:  # pitch near 90 deg: cos(theta) ~ 0
        a = math.pi / 2 + rng.gauss(0, 1e-6)
        q = (math.cos(a / 2), 0.0, math.sin(a / 2), 0.0)
    return R_from_quat_wxyz(q)  # type: ignore[arg-type]


def _case(seed: int) -> tuple[FlightGains, ControllerConfig, list[tuple[FlightState, Setpoint, float, float, bool]]]:
    rng = random.Random(seed)
    small_box = rng.random() < 0.3
    gains = FlightGains(k_i=(rng.uniform(0.1, 40), rng.uniform(0.1, 40), rng.uniform(0.1, 40)),
                        delta_max_m_s2=(0.05, 0.5, 0.2) if small_box else (3.0, 3.0, 3.0),
                        ky=rng.choice((0.5, 5.0)), omega_y_max_rad_s=rng.choice((0.5, 3.0)))
    cfg = ControllerConfig(variant=rng.choice(list(ControllerVariant)), integral_enabled=rng.random() < 0.8,
                           heading_enabled=rng.random() < 0.8,
                           omega_star_mode=OmegaStarMode.NUMERIC if rng.random() < 0.2 else OmegaStarMode.ANALYTIC)
    steps = []
    scale_p, scale_v = rng.choice(((0.01, 0.01), (0.3, 0.5), (2.0, 3.0), (20.0, 20.0)))
    for _ in range(12):
        state = FlightState(_vec(rng, scale_p, 1.0), _vec(rng, scale_v), _attitude(rng))
        ref = Setpoint(p_m=_vec(rng, 0.5, 1.0), v_m_s=_vec(rng, 0.5), a_m_s2=_vec(rng, 1.0), j_m_s3=_vec(rng, 2.0),
                       yaw_rad=rng.uniform(-4, 4), yaw_rate_rad_s=rng.gauss(0, 1))
        if rng.random() < 0.15:  # on the reference with a* ~ -g e3: ||u_c|| ~ ||delta-hat||, near the threshold
            ref = Setpoint(p_m=state.p_m, v_m_s=state.v_m_s, a_m_s2=(rng.gauss(0, 0.02), rng.gauss(0, 0.02),
                                                                     -gains.g_m_s2 + rng.gauss(0, 0.05)),
                           j_m_s3=ref.j_m_s3, yaw_rad=ref.yaw_rad)
        steps.append((state, ref, rng.choice((0.005, 0.0285714, rng.uniform(1e-4, 0.1))), rng.uniform(0.5, 3.0),
                      rng.random() < 0.2))
    return gains, cfg, steps


def _run(ctrl: FlightController, steps: list[tuple[FlightState, Setpoint, float, float, bool]]) -> list[str]:
    out = []
    for state, ref, dt, m, freeze in steps:
        try:
            out.append(repr(ctrl.step(state, ref, dt, m, freeze_integral=freeze)))
        except ControllerInputError as exc:
            out.append(f"raised {exc}")
        out.append(repr((ctrl.delta_hat, ctrl._n_star_last, ctrl._filt)))
    return out


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_flight_step_compiled_is_cpython_bit_for_bit(seed: int) -> None:
    gains, cfg, steps = _case(seed)
    jit, ref = _both(lambda: FlightController(gains, cfg))
    assert ref._kernel is flight_step and jit._kernel is not flight_step
    if seed % 3 == 0:
        # |u_b,i| stays below ~84 % of the bound [4.2.8] that ``bounded_saturated`` is set at (90 %): a lower
        # threshold, in both, so that the flag's branch is compared too
        lim = 0.3 * ref._ub_limit
        ref._kargs = jit._kargs = (*jit._kargs[:17], lim, jit._kargs[18])
    assert _run(jit, steps) == _run(ref, steps)


@pytest.mark.parametrize("bad", ["nan_p", "inf_v", "nan_ref", "nan_yaw", "dt0", "dt_nan", "mass_neg", "mass_inf"])
def test_flight_step_refuses_bad_input_both_ways(bad: str) -> None:
    """Each bad input raises ControllerInputError with one message both ways; delta-hat and n* unchanged."""
    good_state = FlightState((0.1, 0.0, 0.9), (0.0, 0.2, 0.0), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))
    good_ref = Setpoint(p_m=(0.0, 0.0, 1.0))
    state, ref, dt, m = good_state, good_ref, 0.005, 1.5
    nan, inf = math.nan, math.inf
    if bad == "nan_p":
        state = FlightState((nan, 0.0, 1.0), state.v_m_s, state.R_wb)
    elif bad == "inf_v":
        state = FlightState(state.p_m, (0.0, inf, 0.0), state.R_wb)
    elif bad == "nan_ref":
        ref = Setpoint(p_m=(0.0, 0.0, 1.0), a_m_s2=(0.0, nan, 0.0))
    elif bad == "nan_yaw":
        ref = Setpoint(p_m=(0.0, 0.0, 1.0), yaw_rad=nan)
    elif bad == "dt0":
        dt = 0.0
    elif bad == "dt_nan":
        dt = nan
    elif bad == "mass_neg":
        m = -1.0
    else:
        m = inf
    results = []
    for ctrl in _both(FlightController):
        ctrl.step(good_state, good_ref, 0.005, 1.5)  # some state to keep
        before = (ctrl.delta_hat, ctrl._n_star_last)
        with pytest.raises(ControllerInputError) as info:
            ctrl.step(state, ref, dt, m)
        assert (ctrl.delta_hat, ctrl._n_star_last) == before
        results.append(str(info.value))
    assert results[0] == results[1]


def test_other_argument_types_run_the_function_in_python() -> None:
    """Lists and ints where the compiled signature has float tuples: CPython runs the same function instead."""
    listed = FlightState([0.1, 0, 1], [0, 0, 0], [[1, 0, 0], [0, 1, 0], [0, 0, 1]])  # type: ignore[arg-type]
    ref = Setpoint(p_m=(0, 0, 1))  # type: ignore[arg-type]
    a, b = _both(FlightController)
    assert repr(a.step(listed, ref, 0.005, 1)) == repr(b.step(listed, ref, 0.005, 1))


def test_gs_no_jit_selects_cpython(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GS_NO_JIT", "1")
    assert FlightController()._kernel is flight_step
    assert RcOverrideBackend(LinkConfig(), AcroRates(), 0.39)._kernel is rc_encode
    monkeypatch.delenv("GS_NO_JIT")
    assert FlightController()._kernel is not flight_step
    assert RcOverrideBackend(LinkConfig(), AcroRates(), 0.39)._kernel is not rc_encode


# ------------------------------------------------------------------------------------------ RC override encode
def _link_config(rng: random.Random) -> tuple[LinkConfig, AcroRates, float, float | None]:
    chans = rng.sample(range(1, 9), 6)
    pwm = {"min_us": rng.choice((1000, 1100)), "max_us": rng.choice((1900, 2000)),
           "deadzone_us": rng.choice((0, 10, 30))}
    cfg = LinkConfig(
        roll_pwm=pwm, pitch_pwm={**pwm, "deadzone_us": rng.choice((0, 20))}, yaw_pwm={**pwm, "deadzone_us": 15},
        throttle_pwm={"min_us": rng.choice((1000, 1100)), "max_us": 2000, "deadzone_us": rng.choice((0, 30))},
        channels=dict(zip(("roll", "pitch", "throttle", "yaw", "arm", "gripper"), chans, strict=True)),
        thrust={"linearised_by_vehicle": rng.random() < 0.6, "thrust_expo": rng.choice((0.0, 1e-7, 0.3, 0.65)),
                "throttle_min": rng.choice((0.0, 0.05)), "throttle_max": rng.choice((0.8, 1.0))})
    acro = AcroRates(rp_rate_deg_s=rng.choice((180.0, 360.0)), y_rate_deg_s=rng.choice((90.0, 202.5)),
                     rp_expo=rng.choice((0.0, 0.3, 0.95)), y_expo=rng.choice((0.0, 0.2)))
    return cfg, acro, rng.choice((0.2, 0.39, 0.5, 0.7)), rng.choice((None, 0.45))


def _command(rng: random.Random, last: RateThrustCommand | None, k: int) -> RateThrustCommand:
    if last is not None and k % 7 == 0:
        return last  # the same command again (the held throttle and arm PWM)
    scale = rng.choice((0.05, 1.0, 5.0, 20.0))  # small, hover-like, saturating (the circle's edge included)
    w = (rng.gauss(0.0, scale), rng.gauss(0.0, scale), rng.gauss(0.0, scale))
    if k % 40 == 1:
        w = (math.nan, 0.0, 0.0) if k % 80 == 1 else (0.0, 0.0, 0.0)
    thrust = rng.choice((0.0, -1.0, 1e3, math.inf)) if k % 50 == 0 else abs(rng.gauss(14.0, 6.0))
    return RateThrustCommand(w, thrust, arm_angle_rad=rng.choice((None, rng.uniform(-0.5, 3.5), math.nan)),
                             gripper_closed=rng.choice((None, True, False)))


def _encode_all(backend: RcOverrideBackend, cmds: list[RateThrustCommand]) -> list[str]:
    out = []
    for cmd in cmds:
        try:
            out.append(repr(backend.encode(cmd)))
        except CommandValueError as exc:
            out.append(f"raised {exc}")
        th = backend._throttle
        out.append(repr((th.last_demand, th.last_pwm, th.stick, backend._arm_pwm, backend._gripper_pwm)))
    return out


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_rc_encode_compiled_is_cpython_bit_for_bit(seed: int) -> None:
    rng = random.Random(seed)
    cfg, acro, hover, mid = _link_config(rng)
    cmds: list[RateThrustCommand] = []
    for k in range(60):
        cmds.append(_command(rng, cmds[-1] if cmds else None, k))
    jit, ref = _both(lambda: RcOverrideBackend(cfg, acro, hover, mid))
    assert _encode_all(jit, cmds) == _encode_all(ref, cmds)


def test_rc_encode_other_argument_types_run_the_function_in_python() -> None:
    cfg = LinkConfig()
    acro = AcroRates()
    cmd = RateThrustCommand([0.1, 0, -0.2], 12, 0.5, True)  # type: ignore[arg-type]
    a, b = _both(lambda: RcOverrideBackend(cfg, acro, 0.39))
    assert a.encode(cmd) == b.encode(cmd)
