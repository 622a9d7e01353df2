"""Gain validation for the flight controller (spec "Saturation functions", Note 4.2.1, [4.2.36]).

``validate_gains`` refuses, with a ``GainError`` naming the condition and the numbers:

* non-finite gains, and gains that must be positive but are not (every gain the configuration uses);
* PD variant: k1, k2 > 0 [3.2.3];
* bounded variant: sigma~ = k~ c~ <= B = 1 (Note 4.2.1: keeps r = (v + sigma)/(Omega + sigma) defined),
  and 3 (rho~ + kb sigma~ + M sigma~') < g - ||a*||max [4.2.36] (the full form; [4.3.11] drops rho~),
  which keeps ||u_c|| > 0 so that n* = u_c/||u_c|| exists.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from controllers.saturation import OMEGA_B, bounded_law_bound
from controllers.types import ControllerConfig, ControllerVariant, FlightGains


class GainError(ValueError):
    """A gain (or a reference bound) breaks a condition. ``condition`` names it, ``values`` has the numbers."""

    def __init__(self, condition: str, message: str, values: Mapping[str, float]) -> None:
        self.condition = condition
        self.values = dict(values)
        nums = ", ".join(f"{k}={v:.6g}" for k, v in self.values.items())
        super().__init__(f"{condition}: {message} ({nums})")


def _positive(name: str, value: float) -> None:
    if not math.isfinite(value):
        raise GainError("finite", f"gain {name} must be finite", {name: value})
    if not value > 0.0:
        raise GainError("positive", f"gain {name} must be > 0", {name: value})


def bounded_condition_margin(gains: FlightGains, a_ref_max_m_s2: float) -> float:
    """g - ||a*||max - 3 (rho~ + kb sigma~ + M sigma~') [4.2.36]; the condition holds iff this is > 0."""
    return gains.g_m_s2 - a_ref_max_m_s2 - 3.0 * bounded_law_bound(gains.kb, gains.k_tilde, gains.c_tilde)


def max_reference_acceleration(gains: FlightGains) -> float:
    """The largest ||a*|| that [4.2.36] allows with these gains (strict bound), m/s^2."""
    return gains.g_m_s2 - 3.0 * bounded_law_bound(gains.kb, gains.k_tilde, gains.c_tilde)


def validate_gains(gains: FlightGains, config: ControllerConfig, a_ref_max_m_s2: float = 0.0) -> None:
    """Raise ``GainError`` unless ``gains`` are usable with ``config`` for references with ||a*|| <= a_ref_max."""
    if not (math.isfinite(a_ref_max_m_s2) and a_ref_max_m_s2 >= 0.0):
        raise GainError("reference", "||a*||max must be finite and >= 0", {"a_ref_max_m_s2": a_ref_max_m_s2})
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
        return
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


def check_reference(gains: FlightGains, config: ControllerConfig, a_ref_max_m_s2: float) -> None:
    """Refuse a trajectory whose largest acceleration breaks [4.2.36] with these gains (bounded variant)."""
    validate_gains(gains, config, a_ref_max_m_s2)
