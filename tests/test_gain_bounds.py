"""Gain bounds and the [4.2.36] check with the delta-hat box (issue 16 item 3, issue 17 (c); controllers/gains.py)."""

from __future__ import annotations

import math
from dataclasses import fields, replace
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.gains import (
    GAIN_BOUNDS,
    GainError,
    check_gain_bounds,
    max_reference_acceleration,
    stability_margin,
    ub_axis_bound,
    validate_gains,
)
from controllers.saturation import bounded_law_bound
from controllers.types import ControllerConfig, ControllerVariant, FlightGains

CFG = ControllerConfig()
DOC = Path(__file__).resolve().parents[1] / "docs" / "runtime.md"


def test_every_gain_has_a_documented_bound_and_the_defaults_are_inside() -> None:
    names = {f.name for f in fields(FlightGains)}
    assert names == set(GAIN_BOUNDS), names ^ set(GAIN_BOUNDS)  # a new gain needs a bound (and a docs row)
    check_gain_bounds(FlightGains())
    text = DOC.read_text()
    for name, b in GAIN_BOUNDS.items():
        assert f"| `{name}` | {b.lo:g} | {b.hi:g} |" in text, name  # docs/runtime.md §Gains lists it


@pytest.mark.parametrize("name", sorted(GAIN_BOUNDS))
def test_each_gain_outside_its_bounds_or_not_finite_is_refused(name: str) -> None:
    g, b = FlightGains(), GAIN_BOUNDS[name]
    vec = isinstance(getattr(g, name), tuple)
    for bad in (math.nan, math.inf, -math.inf, 1e308, -1e308, b.hi * 1.01, b.lo * 0.99 if b.lo > 0 else -1e-9):
        val = (bad, 1.0, 1.0) if vec else bad
        with pytest.raises(GainError) as ei:
            check_gain_bounds(replace(g, **{name: val}))
        assert ei.value.condition in ("finite", "bounds") and name in str(ei.value)
    # validate_gains refuses a non-finite value in any field, used by the configuration or not
    with pytest.raises(GainError, match="finite"):
        validate_gains(replace(g, **{name: (math.nan, 1.0, 1.0) if vec else math.nan}), CFG)


def _min_uc_norm(gains: FlightGains, a_star: tuple[float, float, float]) -> float:
    """min of ||a* + g e3 + u_b - delta-hat|| [5.1.1] over the boxes |u_b,i| <= ub~, |delta-hat_i| <= delta_max_i
    (u_b - delta-hat fills the box of half-widths ub~ + delta_max_i): the distance from -(a* + g e3) to that box."""
    ub, box = bounded_law_bound(gains.kb, gains.k_tilde, gains.c_tilde), gains.delta_max_m_s2
    v = [a_star[i] + (gains.g_m_s2 if i == 2 else 0.0) for i in range(3)]
    return math.sqrt(sum(max(0.0, abs(v[i]) - (ub + box[i])) ** 2 for i in range(3)))


def test_the_box_condition_keeps_uc_away_from_zero() -> None:
    """Issue 17 (c): [4.2.36] alone let ||a*|| reach 5.31 m/s^2 with the default box of 3 m/s^2, and then u_c can
    reach ~0 (0.83 m/s^2 was flown); the box condition caps ||a*|| at 2.016 m/s^2 and guarantees the margin."""
    g = FlightGains()
    old_limit = g.g_m_s2 - 3.0 * ub_axis_bound(g, CFG)  # [4.2.36] alone
    assert old_limit == pytest.approx(5.31)
    a_old = (0.0, 0.0, -(old_limit - 1e-3))  # straight down, just under the old limit
    assert _min_uc_norm(g, a_old) < 0.01  # the worst corner of the boxes: u_c = 0 (n* undefined)
    with pytest.raises(GainError, match="5.1-box"):
        validate_gains(g, CFG, old_limit - 1e-3)
    new_limit = max_reference_acceleration(g)
    assert new_limit == pytest.approx(9.81 - math.sqrt(3.0) * 4.5)
    validate_gains(g, CFG, new_limit - 1e-3)
    for direction in ((0.0, 0.0, -1.0), (1.0, 0.0, 0.0), (0.6, 0.0, -0.8), (-0.5, 0.5, -0.7071)):
        n = math.sqrt(sum(c * c for c in direction))
        a = tuple(c / n * (new_limit - 1e-3) for c in direction)
        # the guarantee: ||u_c|| >= g - ||a*|| - sup ||u_b - delta-hat|| = the margin (1e-3 here) > 0
        assert _min_uc_norm(g, a) >= stability_margin(g, CFG, new_limit - 1e-3) > 0.0
    # a smaller box allows faster references, and the margin says by how much
    small = replace(g, delta_max_m_s2=(1.0, 1.0, 1.0))
    assert max_reference_acceleration(small) > new_limit
    assert stability_margin(small, CFG, 2.0) == pytest.approx(9.81 - 2.0 - max(4.5, math.sqrt(3.0) * 2.5))
    # PD: u_b has no bound to count, the box alone is checked
    pd = ControllerConfig(variant=ControllerVariant.PD)
    assert max_reference_acceleration(g, pd) == pytest.approx(9.81 - math.sqrt(3.0) * 3.0)


_gain = st.one_of(st.floats(0.2, 1.5), st.floats(0.0, 12.0), st.floats(allow_nan=True, allow_infinity=True))


@settings(max_examples=400, deadline=None)
@given(kb=_gain, ks=_gain, kn=_gain, ky=_gain, kt=_gain, ct=_gain, k1=_gain, k2=_gain, box=_gain,
       a_max=st.floats(0, 10))
def test_accepted_gains_are_finite_inside_their_bounds_and_keep_uc_positive(
    kb: float, ks: float, kn: float, ky: float, kt: float, ct: float, k1: float, k2: float, box: float, a_max: float,
) -> None:
    gains = FlightGains(kb=kb, ks=ks, kn=kn, ky=ky, k_tilde=kt, c_tilde=ct, k1=k1, k2=k2, delta_max_m_s2=(box,) * 3)
    for cfg in (CFG, ControllerConfig(variant=ControllerVariant.PD)):
        try:
            validate_gains(gains, cfg, a_max)
            check_gain_bounds(gains)
        except GainError:
            continue
        for _, _, v in ((f.name, f.name, getattr(gains, f.name)) for f in fields(gains)):
            for c in (v if isinstance(v, tuple) else (v,)):
                assert math.isfinite(c)
                assert c > 0.0
        assert stability_margin(gains, cfg, a_max) > 0.0
        if cfg.variant is ControllerVariant.BOUNDED:
            for direction in ((0.0, 0.0, -1.0), (0.0, 0.6, -0.8), (1.0, 0.0, 0.0)):
                a = (direction[0] * a_max, direction[1] * a_max, direction[2] * a_max)
                assert _min_uc_norm(gains, a) >= stability_margin(gains, cfg, a_max) - 1e-12
