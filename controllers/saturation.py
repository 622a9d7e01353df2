"""Saturation functions and the scalar component-wise bounded law of ch. 4 (spec "Saturation
functions", "Outer loop").

* sigma(s) = rho(s) = k c s / sqrt(c^2 + s^2) [4.3.1], with |sigma| < k c and |sigma'| <= k [4.3.2-4.3.6];
* Omega(v), the C2 piecewise function of [4.2.5] with Omega = v on |v| <= 1 (B = 1, M = 1.5);
* the scalar bounded law u_b(p, v) [4.2.5]/[4.2.26], its partials du_b/dp, du_b/dv (the corrected
  form of [4.2.32]-[4.2.33]), dV_b/dv [4.2.17] and V_b [4.2.11].

All free functions of floats, written with ``math`` only (the controller calls them three times a
step; see controllers.flight).
"""

from __future__ import annotations

import math

from controllers.jit import jitable

_sqrt = math.sqrt

OMEGA_M = 1.5
"""M of [4.2.8]: |v / Omega'(v)| <= M for all v (the sup is (1 + sqrt(3))/2 = 1.366, at |v| = sqrt(3)),
so |sigma'(p) v / Omega'(v)| <= M sigma~'."""
OMEGA_B = 1.0
"""B of Note 4.2.1: Omega(v) = v on |v| <= B; sigma~ <= B keeps r = (v+sigma)/(Omega+sigma) defined."""


# --------------------------------------------------------------------------------------------------
# sigma = rho [4.3.1]
# --------------------------------------------------------------------------------------------------
def sigma(s: float, k: float, c: float) -> float:
    """sigma(s) = k c s / sqrt(c^2 + s^2) [4.3.1]."""
    return k * c * s / math.sqrt(c * c + s * s)


def sigma_d(s: float, k: float, c: float) -> float:
    """sigma'(s) = k c^3 / (c^2 + s^2)^(3/2)."""
    q = c * c + s * s
    return k * c * c * c / (q * math.sqrt(q))


def sigma_dd(s: float, k: float, c: float) -> float:
    """sigma''(s) = -3 k c^3 s / (c^2 + s^2)^(5/2)."""
    q = c * c + s * s
    return -3.0 * k * c * c * c * s / (q * q * math.sqrt(q))


def sigma_integral(s: float, k: float, c: float) -> float:
    """int_0^s sigma = k c (sqrt(c^2 + s^2) - c), the first term of V_b [4.2.11] (without kb)."""
    # written as k c s^2 / (sqrt(c^2+s^2) + c): no cancellation near s = 0
    return k * c * s * s / (math.sqrt(c * c + s * s) + c)


# --------------------------------------------------------------------------------------------------
# Omega [4.2.5], C2 piecewise; each range is open on the left
# --------------------------------------------------------------------------------------------------
def omega(v: float) -> float:
    """Omega(v)."""
    return omega_all(v)[0]


def omega_all(v: float) -> tuple[float, float, float]:
    """(Omega, Omega' >= 1, Omega'') of the spec's table (Omega'' continuous: 0 on |v| <= 1, +-1 beyond |v| = 2)."""
    if v > 1.0:
        if v > 2.0:
            return ((3.0 * v * v - 3.0 * v + 7.0) / 6.0, v - 0.5, 1.0)
        return ((v * v * v - 3.0 * v * v + 9.0 * v - 1.0) / 6.0, (3.0 * v * v - 6.0 * v + 9.0) / 6.0, v - 1.0)
    if v < -1.0:
        if v < -2.0:
            return (-(3.0 * v * v + 3.0 * v + 7.0) / 6.0, -v - 0.5, -1.0)
        return ((v * v * v + 3.0 * v * v + 9.0 * v + 1.0) / 6.0, (3.0 * v * v + 6.0 * v + 9.0) / 6.0, v + 1.0)
    return (v, 1.0, 0.0)


# --------------------------------------------------------------------------------------------------
# the scalar bounded law [4.2.5]
# --------------------------------------------------------------------------------------------------
def bounded_law_bound(kb: float, k: float, c: float) -> float:
    """sup |u_b| <= rho~ + kb sigma~ + M sigma~' [4.2.8] (rho~ = sigma~ = k c, sigma~' = k)."""
    return k * c + kb * k * c + OMEGA_M * k


def bounded_law(p: float, v: float, kb: float, k: float, c: float) -> tuple[float, float, float, float, float]:
    """One axis of [4.2.26]: returns (u_b, du_b/dp, du_b/dv, dV_b/dv, V_b) at (p, v) = (e_p,i, e_v,i).

    u_b   = -kb r sigma(p)/Omega'(v) - sigma'(p) v/Omega'(v) - rho(Omega(v) + sigma(p))      [4.2.5]
    r     = (v + sigma(p)) / (Omega(v) + sigma(p)),  r = 1 when |v| <= 1 (Note 4.2.1, no 0/0)
    dV/dv = (Omega(v) + sigma(p)) Omega'(v)                                                 [4.2.17]
    V_b   = kb int_0^p sigma + (Omega(v) + sigma(p))^2 / 2                                   [4.2.11]
    and, with s = Omega + sigma (spec's corrected [4.2.32]-[4.2.33]),
    dr/dp = sigma'(Omega - v)/s^2,  dr/dv = (s - (v + sigma) Omega')/s^2   (both 0 when |v| <= 1)
    du/dp = -kb (dr/dp sigma + r sigma')/Omega' - sigma'' v/Omega' - rho'(s) sigma'
    du/dv = -kb sigma (dr/dv Omega' - r Omega'')/Omega'^2 - sigma' (Omega' - v Omega'')/Omega'^2 - rho'(s) Omega'

    rho uses the same (k, c) as sigma (spec §11.1). When |v| > 1, |Omega(v)| > 1 >= sigma~ so s != 0.
    """
    return bounded_axis(p, v, kb, k * c, k * c * c * c, c)


@jitable
def bounded_axis(
    p: float, v: float, kb: float, kc: float, kc3: float, c: float
) -> tuple[float, float, float, float, float]:
    """``bounded_law`` with the gain products kc = k~ c~ and kc3 = k~ c~^3 precomputed (the hot path: compiled into
    ``controllers.flight.flight_step`` where numba is installed, see ``controllers.jit``)."""
    c2 = c * c
    # sigma, sigma', sigma'' at p (one sqrt) [4.3.1]
    qp = c2 + p * p
    rqp = _sqrt(qp)
    sg = kc * p / rqp
    sg1 = kc3 / (qp * rqp)
    sg2 = -3.0 * p * sg1 / qp
    Vp = kb * kc * p * p / (rqp + c)  # kb int_0^p sigma, no cancellation near 0
    if -1.0 <= v <= 1.0:
        # Omega = v, Omega' = 1, Omega'' = 0, r = 1, dr/dp = dr/dv = 0 (Note 4.2.1)
        s = v + sg
        qs = c2 + s * s
        rqs = _sqrt(qs)
        rho1 = kc3 / (qs * rqs)
        u = -kb * sg - sg1 * v - kc * s / rqs
        return (u, -kb * sg1 - sg2 * v - rho1 * sg1, -sg1 - rho1, s, Vp + 0.5 * s * s)
    # Omega, Omega', Omega'' (spec's table; each range open on the left)
    if v > 2.0:
        om, om1, om2 = (3.0 * v * v - 3.0 * v + 7.0) / 6.0, v - 0.5, 1.0
    elif v > 1.0:
        om, om1, om2 = (v * v * v - 3.0 * v * v + 9.0 * v - 1.0) / 6.0, (3.0 * v * v - 6.0 * v + 9.0) / 6.0, v - 1.0
    elif v < -2.0:
        om, om1, om2 = -(3.0 * v * v + 3.0 * v + 7.0) / 6.0, -v - 0.5, -1.0
    else:
        om, om1, om2 = (v * v * v + 3.0 * v * v + 9.0 * v + 1.0) / 6.0, (3.0 * v * v + 6.0 * v + 9.0) / 6.0, v + 1.0
    s = om + sg
    s2 = s * s
    r = (v + sg) / s
    dr_dp = sg1 * (om - v) / s2
    dr_dv = (s - (v + sg) * om1) / s2
    # rho(s), rho'(s)
    qs = c2 + s2
    rqs = _sqrt(qs)
    rho1 = kc3 / (qs * rqs)
    inv1 = 1.0 / om1
    u = -kb * r * sg * inv1 - sg1 * v * inv1 - kc * s / rqs
    du_dp = -kb * (dr_dp * sg + r * sg1) * inv1 - sg2 * v * inv1 - rho1 * sg1
    du_dv = (-kb * sg * (dr_dv * om1 - r * om2) - sg1 * (om1 - v * om2)) * inv1 * inv1 - rho1 * om1
    return (u, du_dp, du_dv, s * om1, Vp + 0.5 * s2)
