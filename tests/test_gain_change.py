"""GainGovernor (groundstation/gain_change.py): the in-flight ramp, the watchdog, the fence hold's gains, on its own
(the closed loop: tests/test_gain_attacks_lockstep.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from controllers.types import ControllerConfig, ControllerVariant, FlightGains
from groundstation.gain_change import GainGovernor, Verdict, interpolate_gains
from groundstation.settings import GainChangeSettings

G0, C0 = FlightGains(), ControllerConfig()
NEW = replace(G0, kb=1.0, kn=6.0, k_i=(2.0, 2.0, 3.0))
CFG = GainChangeSettings(ramp_s=2.0, ramp_steps=20, watch_s=5.0, watch_error_m=0.25, baseline_s=1.0)
DT = 0.02


def _flying(gov: GainGovernor, t0: float, t1: float, err: float = 0.03) -> float:
    t = t0
    while t < t1:
        assert gov.tick(t, err) is None or gov.changing
        t += DT
    return t


def test_ground_change_applies_at_once() -> None:
    gov = GainGovernor(CFG, G0, C0)
    d = gov.request(NEW, replace(C0, variant=ControllerVariant.PD), airborne=False, a_ref_max_m_s2=0.0, now_s=0.0)
    assert d.verdict is Verdict.APPLY and gov.gains == NEW and not gov.changing
    assert gov.tick(0.02, 0.0) is None


def test_flight_change_ramps_then_is_accepted() -> None:
    gov = GainGovernor(CFG, G0, C0)
    t = _flying(gov, 0.0, 2.0)
    d = gov.request(NEW, C0, airborne=True, a_ref_max_m_s2=0.0, now_s=t)
    assert d.verdict is Verdict.RAMP and "ramping" in d.message
    assert gov.gains == G0  # nothing until the next tick
    steps, events = [], []
    while t < 2.0 + 2.0 + 5.0 + 0.5:
        sw = gov.tick(t, 0.03)
        if sw is not None:
            steps.append(sw.gains)
            if sw.event:
                events.append(sw.event)
        t += DT
    kbs = [g.kb for g in steps]
    assert kbs[-1] == NEW.kb and steps[-1] == NEW
    assert all(a <= b for a, b in zip(kbs, kbs[1:], strict=False))  # monotone
    assert len({g.kb for g in steps}) == 20  # 20 steps
    assert max(b - a for a, b in zip([G0.kb, *kbs], kbs, strict=False)) == pytest.approx((NEW.kb - G0.kb) / 20)
    assert any("ramp done" in e for e in events) and "accepted" in events[-1]
    assert not gov.changing and gov.gains == NEW


def test_watchdog_reverts_when_the_error_grows() -> None:
    gov = GainGovernor(CFG, G0, C0)
    t = _flying(gov, 0.0, 2.0, err=0.05)
    assert gov.request(NEW, C0, airborne=True, a_ref_max_m_s2=0.0, now_s=t).verdict is Verdict.RAMP
    for _ in range(30):  # part of the ramp
        gov.tick(t, 0.05)
        t += DT
    assert G0.kb < gov.gains.kb < NEW.kb
    assert gov.tick(t, 0.05 + 0.25 - 1e-3) is None or gov.changing  # within baseline + bound: no revert
    sw = gov.tick(t + DT, 0.05 + 0.25 + 1e-3)
    assert sw is not None and sw.warning and "gain watchdog" in sw.event and "reverted" in sw.event  # type: ignore
    assert sw.gains == G0 and gov.gains == G0 and not gov.changing
    # a non-finite error (no estimate) during a change reverts too
    assert gov.request(NEW, C0, airborne=True, a_ref_max_m_s2=0.0, now_s=t).verdict is Verdict.RAMP
    sw = gov.tick(t + 2 * DT, math.nan)
    assert sw is not None and sw.gains == G0


def test_flight_refusals() -> None:
    gov = GainGovernor(CFG, G0, C0)
    for cfg, needle in ((replace(C0, variant=ControllerVariant.PD), "land first"),
                        (replace(C0, integral_enabled=False), "integral"),
                        (replace(C0, heading_enabled=False), "heading")):
        d = gov.request(G0, cfg, airborne=True, a_ref_max_m_s2=0.0, now_s=0.0)
        assert d.verdict is Verdict.REFUSED and needle in d.message
    # switching on is fine
    gov2 = GainGovernor(CFG, G0, replace(C0, heading_enabled=False))
    assert gov2.request(G0, C0, airborne=True, a_ref_max_m_s2=0.0, now_s=0.0).verdict is Verdict.RAMP
    # the margin: 2.016 m/s^2 of slack at rest with the defaults; with ||a*||max 1.8 m/s^2 only 0.216 < 0.5
    d = gov.request(replace(G0, kn=6.0), C0, airborne=True, a_ref_max_m_s2=1.8, now_s=0.0)
    assert d.verdict is Verdict.REFUSED and "stability margin" in d.message and d.field == "margin"
    # the same gains on the ground: the margin is not asked (the conditions hold)
    assert gov.request(G0, C0, airborne=False, a_ref_max_m_s2=1.8, now_s=0.0).verdict is Verdict.APPLY
    # out of bounds / non-finite: INVALID in flight and on the ground
    for bad in (replace(G0, kn=1000.0), replace(G0, ks=1e6), replace(G0, k1=math.nan), replace(G0, kb=1e308)):
        for air in (True, False):
            assert gov.request(bad, C0, airborne=air, a_ref_max_m_s2=0.0, now_s=0.0).verdict is Verdict.INVALID


def test_fence_hold_flies_the_configured_gains() -> None:
    gov = GainGovernor(CFG, G0, C0)
    weak = replace(G0, kb=0.05, k_tilde=0.05, c_tilde=0.1)
    gov.request(weak, C0, airborne=False, a_ref_max_m_s2=0.0, now_s=0.0)  # accepted on the ground
    assert gov.request(NEW, C0, airborne=True, a_ref_max_m_s2=0.0, now_s=1.0).verdict is Verdict.RAMP
    gov.tick(1.0, 0.0)
    sw = gov.fence_hold()
    assert sw.gains == G0 and sw.config == C0 and sw.warning and "configured gains" in (sw.event or "")
    assert not gov.changing and gov.tick(1.1, 10.0) is None  # no watchdog left to revert to the weak ones


def test_interpolation_stays_between_the_ends() -> None:
    a, b = G0, NEW
    assert interpolate_gains(a, b, 0.0) == a and interpolate_gains(a, b, 1.0) is b
    m = interpolate_gains(a, b, 0.5)
    assert m.kb == pytest.approx(0.75) and m.k_i == pytest.approx((1.75, 1.75, 2.5))
