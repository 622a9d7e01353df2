"""Gain validation for the flight controller (spec "Saturation functions", Note 4.2.1, [4.2.36], end of ch. 5).

``validate_gains`` refuses, with a ``GainError`` naming the condition and the numbers:

* non-finite gains (every field, used by the configuration or not), and gains that must be positive but are
  not (every gain the configuration uses);
* PD variant: k1, k2 > 0 [3.2.3];
* bounded variant: sigma~ = k~ c~ <= B = 1 (Note 4.2.1: keeps r = (v + sigma)/(Omega + sigma) defined),
  and 3 (rho~ + kb sigma~ + M sigma~') < g - ||a*||max [4.2.36] (the full form; [4.3.11] drops rho~);
* both variants: the box on delta-hat counted too, sup ||u_b - delta-hat|| < g - ||a*||max (end of ch. 5,
  condition ``"5.1-box"``). u_c = a* + g e3 + u_b - delta-hat [5.1.1], so ||u_c|| >= g - ||a*|| -
  ||u_b - delta-hat|| > 0 and n* = u_c/||u_c|| exists. Per axis |u_b,i| <= ub~ = rho~ + kb sigma~ + M sigma~'
  [4.2.8] (bounded; 0 for PD, whose u_b has no bound to count) and |delta-hat_i| <= delta_max_i, both reached
  independently, so the sup is sqrt(sum_i (ub~ + delta_max_i)^2). [4.2.36] alone let ||u_c|| reach
  0.83 m/s^2 with the default box of 3 m/s^2 and ||a*|| just under 5.31 m/s^2 (issue 17 (c)).

``check_gain_bounds`` is the operator's policy on top of the maths: every gain inside the documented range of
``GAIN_BOUNDS`` (docs/runtime.md §Gains), so that a request cannot set, for example, kn = 1000 or k1 = 1e-9
(issue 16). ``stability_margin`` is g - ||a*||max - sup ||u_b - delta-hat||, the slack the in-flight gain
change requires to be at least ``gains_change.margin_m_s2`` (groundstation/gain_change.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

from controllers.saturation import OMEGA_B, bounded_law_bound
from controllers.types import ControllerConfig, ControllerVariant, FlightGains


class GainError(ValueError):
    """A gain (or a reference bound) breaks a condition. ``condition`` names it, ``values`` has the numbers."""

    def __init__(self, condition: str, message: str, values: Mapping[str, float]) -> None:
        self.condition = condition
        self.values = dict(values)
        nums = ", ".join(f"{k}={v:.6g}" for k, v in self.values.items())
        super().__init__(f"{condition}: {message} ({nums})")


@dataclass(frozen=True, slots=True)
class GainBound:
    """The accepted closed range [lo, hi] of one gain (each component of a vector gain), and its unit."""

    lo: float
    hi: float
    unit: str


GAIN_BOUNDS: Mapping[str, GainBound] = {
    # every FlightGains field has a row (tests/test_gain_bounds.py checks it). The defaults (§11.1) sit well inside;
    # the rates (kn, ky, ks ||u_c||, the PD bandwidth) stay below what a 35 Hz loop feeding ArduCopter's rate loop
    # can follow, and the lower ends keep a gain from being switched off by making it tiny.
    "kb": GainBound(0.05, 3.0, "1/s"),
    "ks": GainBound(0.02, 0.25, "s/m"),
    "kn": GainBound(0.5, 8.0, "1/s"),
    "ky": GainBound(0.2, 8.0, "1/s"),
    "k_i": GainBound(0.05, 4.0, "1/s"),
    "k_tilde": GainBound(0.05, 1.0, "m/s^2"),
    "c_tilde": GainBound(0.1, 5.0, "1"),
    "k1": GainBound(0.2, 1.5, "1/s"),
    "k2": GainBound(0.2, 1.5, "1/s"),
    "delta_max_m_s2": GainBound(0.01, 5.0, "m/s^2"),
    "omega_y_max_rad_s": GainBound(0.2, 6.0, "rad/s"),
    "g_m_s2": GainBound(9.7, 9.9, "m/s^2"),
}


def gain_items(gains: FlightGains) -> list[tuple[str, str, float]]:
    """(field, name, value) of every scalar in ``gains``: vectors as ``k_I[x]``, ``delta_max_m_s2[y]``, ..."""
    out: list[tuple[str, str, float]] = []
    for f in fields(gains):
        val = getattr(gains, f.name)
        if isinstance(val, tuple):
            out.extend((f.name, f"{f.name}[{ax}]", float(c)) for ax, c in zip("xyz", val, strict=True))
        else:
            out.append((f.name, f.name, float(val)))
    return out


def check_gain_bounds(gains: FlightGains) -> None:
    """Raise ``GainError`` ("finite" or "bounds") unless every gain is finite and inside ``GAIN_BOUNDS``."""
    for field_name, name, val in gain_items(gains):
        if not math.isfinite(val):
            raise GainError("finite", f"gain {name} must be finite", {name: val})
        b = GAIN_BOUNDS.get(field_name)
        if b is None:
            raise GainError("bounds", f"gain {name} has no documented bound (controllers/gains.py)", {name: val})
        if not b.lo <= val <= b.hi:
            raise GainError("bounds", f"gain {name} must be within [{b.lo:g}, {b.hi:g}] {b.unit}",
                            {name: val, "lo": b.lo, "hi": b.hi})


def _positive(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise GainError("finite", f"gain {name} must be finite", {name: value})
    if not value > 0.0:
        raise GainError("positive", f"gain {name} must be > 0", {name: value})


def ub_axis_bound(gains: FlightGains, config: ControllerConfig) -> float:
    """sup |u_b,i| per axis: rho~ + kb sigma~ + M sigma~' [4.2.8] (bounded); 0 for PD (no bound to count)."""
    if config.variant is ControllerVariant.PD:
        return 0.0
    return bounded_law_bound(gains.kb, gains.k_tilde, gains.c_tilde)


def ub_minus_delta_sup(gains: FlightGains, config: ControllerConfig) -> float:
    """sup ||u_b - delta-hat|| = sqrt(sum_i (ub~ + delta_max_i)^2), m/s^2 (module doc, end of ch. 5)."""
    ub = ub_axis_bound(gains, config)
    dx, dy, dz = gains.delta_max_m_s2
    return math.hypot(ub + dx, ub + dy, ub + dz)  # no overflow (inf) for huge gains


def stability_margin(gains: FlightGains, config: ControllerConfig, a_ref_max_m_s2: float) -> float:
    """g - ||a*||max - max(sup ||u_b - delta-hat||, [4.2.36]'s 3 ub~), m/s^2: the smallest ||u_c|| the gains
    guarantee for references with ||a*|| <= a_ref_max (both conditions hold iff this is > 0)."""
    lhs = ub_minus_delta_sup(gains, config)
    if config.variant is ControllerVariant.BOUNDED:
        lhs = max(lhs, 3.0 * ub_axis_bound(gains, config))
    return gains.g_m_s2 - a_ref_max_m_s2 - lhs


def max_reference_acceleration(gains: FlightGains, config: ControllerConfig | None = None) -> float:
    """The largest ||a*|| that [4.2.36] and the delta-hat box condition allow (strict bound), m/s^2."""
    return stability_margin(gains, ControllerConfig() if config is None else config, 0.0)


def validate_gains(gains: FlightGains, config: ControllerConfig, a_ref_max_m_s2: float = 0.0) -> None:
    """Raise ``GainError`` unless ``gains`` are usable with ``config`` for references with ||a*|| <= a_ref_max."""
    if not (math.isfinite(a_ref_max_m_s2) and a_ref_max_m_s2 >= 0.0):
        raise GainError("reference", "||a*||max must be finite and >= 0", {"a_ref_max_m_s2": a_ref_max_m_s2})
    for _, name, val in gain_items(gains):  # every field, used or not: nothing non-finite is stored
        if not math.isfinite(val):
            raise GainError("finite", f"gain {name} must be finite", {name: val})
    _positive("g_m_s2", gains.g_m_s2)
    _positive("ks", gains.ks)
    _positive("kn", gains.kn)
    if config.heading_enabled:
        _positive("ky", gains.ky)
        _positive("omega_y_max_rad_s", gains.omega_y_max_rad_s)
    for i, axis in enumerate("xyz"):
        _positive(f"delta_max_{axis}_m_s2", gains.delta_max_m_s2[i])
        if config.integral_enabled:
            _positive(f"k_I{axis}", gains.k_i[i])
    if config.variant is ControllerVariant.PD:
        _positive("k1", gains.k1)
        _positive("k2", gains.k2)
    else:
        _positive("kb", gains.kb)
        _positive("k_tilde", gains.k_tilde)
        _positive("c_tilde", gains.c_tilde)
        sigma_tilde = gains.k_tilde * gains.c_tilde
        if sigma_tilde > OMEGA_B:
            raise GainError(
                "sigma_tilde<=1",
                "sigma~ = k~ c~ must not exceed B = 1 (Note 4.2.1)",
                {"sigma_tilde": sigma_tilde, "k_tilde": gains.k_tilde, "c_tilde": gains.c_tilde},
            )
        bound3 = 3.0 * bounded_law_bound(gains.kb, gains.k_tilde, gains.c_tilde)
        if not bound3 < gains.g_m_s2 - a_ref_max_m_s2:
            raise GainError(
                "4.2.36",
                "3 (rho~ + kb sigma~ + M sigma~') must be < g - ||a*||max",
                {"lhs": bound3, "g_m_s2": gains.g_m_s2, "a_ref_max_m_s2": a_ref_max_m_s2, "kb": gains.kb},
            )
    sup = ub_minus_delta_sup(gains, config)
    if not sup < gains.g_m_s2 - a_ref_max_m_s2:
        raise GainError(
            "5.1-box",
            "sup ||u_b - delta-hat|| = sqrt(sum (ub~ + delta_max_i)^2) must be < g - ||a*||max (end of ch. 5; "
            "shrink the delta-hat box, the gains or the reference's acceleration)",
            {"lhs": sup, "ub_axis": ub_axis_bound(gains, config), "g_m_s2": gains.g_m_s2,
             "a_ref_max_m_s2": a_ref_max_m_s2},
        )


def check_reference(gains: FlightGains, config: ControllerConfig, a_ref_max_m_s2: float) -> None:
    """Refuse a trajectory whose largest acceleration breaks [4.2.36] or the box condition with these gains."""
    validate_gains(gains, config, a_ref_max_m_s2)
