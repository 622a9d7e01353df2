"""sigma/rho, Omega and the scalar bounded law [4.2.5], [4.3.1]: analytic derivatives against central
finite differences on >= 1e4 random points (Omega's breakpoints +-1, +-2 and their neighbourhoods
included), the Lyapunov decrease of V_b along the double integrator, and the bound on |u_b|."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from controllers.jit import njit, numba_installed
from controllers.saturation import (
    OMEGA_M,
    bounded_axis,
    bounded_law,
    bounded_law_bound,
    omega,
    omega_all,
    sigma,
    sigma_d,
    sigma_dd,
    sigma_integral,
)

K, C, KB = 0.5, 1.0, 0.5  # §11.1
N_POINTS = 12_000
H = 1e-6


def _points(rng: np.random.Generator, n: int = N_POINTS, scale: float = 4.0) -> list[float]:
    """Random points, plus Omega's breakpoints and points just around them (both sides)."""
    pts = list(rng.uniform(-scale, scale, n))
    for b in (-2.0, -1.0, 1.0, 2.0):
        pts += [b, b + 1e-9, b - 1e-9, b + 3e-6, b - 3e-6, b + 1e-3, b - 1e-3]
        pts += list(b + rng.uniform(-1e-2, 1e-2, 200))
    pts += [0.0, 1e-12, -1e-12, 50.0, -50.0]
    return [float(x) for x in pts]


def _fd(f, x: float, h: float = H) -> float:  # type: ignore[no-untyped-def]
    return (f(x + h) - f(x - h)) / (2.0 * h)


Law = Callable[[float, float, float, float, float], tuple[float, float, float, float, float]]


@pytest.fixture(params=["cpython", "compiled"])
def law(request: pytest.FixtureRequest) -> Law:
    """``bounded_law`` both ways: ``bounded_axis`` (the one function) run by CPython, and compiled by numba as the
    flight controller's step compiles it."""
    if request.param == "cpython":
        return bounded_law
    if not numba_installed():
        pytest.skip("numba not installed")
    compiled = njit(bounded_axis)
    return lambda p, v, kb, k, c: compiled(p, v, kb, k * c, k * c * c * c, c)  # type: ignore[no-any-return]


def test_sigma_known_values_and_bounds() -> None:
    assert sigma(0.0, K, C) == 0.0
    assert sigma(1.0, K, C) == pytest.approx(0.5 / math.sqrt(2.0))
    assert sigma_d(0.0, K, C) == pytest.approx(K)  # sigma~' = k~ at 0
    for s in (-1e6, -3.0, 0.3, 7.0, 1e6):
        assert abs(sigma(s, K, C)) < K * C
        assert 0.0 < sigma_d(s, K, C) <= K
    assert sigma_integral(2.0, K, C) == pytest.approx(K * C * (math.sqrt(C * C + 4.0) - C))


@pytest.mark.parametrize(("k", "c"), [(0.5, 1.0), (0.3, 2.5), (1.0, 0.4)])
def test_sigma_derivatives_match_finite_differences(k: float, c: float) -> None:
    rng = np.random.default_rng(1)
    worst1 = worst2 = worst_int = 0.0
    for x in _points(rng, scale=6.0):
        s0, s1, s2 = sigma(x, k, c), sigma_d(x, k, c), sigma_dd(x, k, c)
        worst1 = max(worst1, abs(_fd(lambda y: sigma(y, k, c), x) - s1))
        worst2 = max(worst2, abs(_fd(lambda y: sigma_d(y, k, c), x) - s2))
        worst_int = max(worst_int, abs(_fd(lambda y: sigma_integral(y, k, c), x) - s0))
    assert worst1 < 1e-8 and worst2 < 1e-8 and worst_int < 1e-8


def test_omega_table_and_continuity() -> None:
    # the spec's values at the breakpoints: Omega(+-1) = +-1, Omega(+-2) = +-13/6, Omega'(+-2) = 3/2
    assert omega(1.0) == 1.0 and omega(-1.0) == -1.0
    assert omega(2.0) == pytest.approx(13.0 / 6.0) and omega(-2.0) == pytest.approx(-13.0 / 6.0)
    assert omega_all(2.0)[1] == pytest.approx(1.5) and omega_all(-2.0)[1] == pytest.approx(1.5)
    assert omega_all(2.0)[2] == pytest.approx(1.0) and omega_all(-2.0)[2] == pytest.approx(-1.0)
    # C2: value, first and second derivative continuous across every breakpoint
    for b in (-2.0, -1.0, 1.0, 2.0):
        lo, hi = omega_all(b - 1e-12), omega_all(b + 1e-12)
        for a, c in zip(lo, hi, strict=True):
            assert abs(a - c) < 1e-10
    # odd function, increasing, Omega' >= 1
    for v in np.linspace(-10, 10, 2001):
        assert abs(omega(-v) + omega(v)) <= 1e-12
        assert omega_all(v)[1] >= 1.0


def test_omega_derivatives_match_finite_differences() -> None:
    rng = np.random.default_rng(2)
    worst1 = worst2 = 0.0
    for x in _points(rng):
        o0, o1, o2 = omega_all(x)
        assert o0 == omega(x)
        # Omega'' has kinks at the breakpoints: the central difference of Omega' is O(h) there
        worst1 = max(worst1, abs(_fd(omega, x) - o1))
        worst2 = max(worst2, abs(_fd(lambda y: omega_all(y)[1], x) - o2))
    assert worst1 < 1e-7
    assert worst2 < 1e-5


def test_omega_m_bounds_v_over_omega_prime() -> None:
    v = np.linspace(-50, 50, 200_001)
    ratio = max(abs(x) / omega_all(float(x))[1] for x in v[::7])
    assert ratio <= OMEGA_M
    assert ratio == pytest.approx((1 + math.sqrt(3)) / 2, abs=1e-4)


def test_bounded_law_partials_match_finite_differences(law: Law) -> None:
    """du_b/dp, du_b/dv, dV_b/dv against central differences of u_b and V_b ([4.2.32]-[4.2.33] corrected)."""
    rng = np.random.default_rng(3)
    ps = rng.uniform(-6, 6, N_POINTS)
    vs = _points(rng, N_POINTS)
    worst = [0.0, 0.0, 0.0, 0.0]
    for i, v in enumerate(vs):
        p = float(ps[i % len(ps)])
        u, dup, duv, dVv, V = law(p, v, KB, K, C)
        fd_p = (law(p + H, v, KB, K, C)[0] - law(p - H, v, KB, K, C)[0]) / (2 * H)
        fd_v = (law(p, v + H, KB, K, C)[0] - law(p, v - H, KB, K, C)[0]) / (2 * H)
        fd_Vv = (law(p, v + H, KB, K, C)[4] - law(p, v - H, KB, K, C)[4]) / (2 * H)
        # dV_b/dp = kb sigma + (Omega + sigma) sigma' [4.2.14]
        s0, s1 = sigma(p, K, C), sigma_d(p, K, C)
        fd_Vp = (law(p + H, v, KB, K, C)[4] - law(p - H, v, KB, K, C)[4]) / (2 * H)
        dVp = KB * s0 + (omega(v) + s0) * s1
        scale = 1.0 + abs(v)
        worst[0] = max(worst[0], abs(fd_p - dup) / scale)
        worst[1] = max(worst[1], abs(fd_v - duv) / scale)
        worst[2] = max(worst[2], abs(fd_Vv - dVv) / scale**2)
        worst[3] = max(worst[3], abs(fd_Vp - dVp) / scale**2)
    assert max(worst) < 2e-6, worst


def test_bounded_law_reduces_to_the_formula() -> None:
    """u_b against a direct transcription of [4.2.5] (r evaluated literally where |v| > 1)."""
    rng = np.random.default_rng(4)
    for _ in range(2000):
        p, v = rng.uniform(-5, 5, 2)
        s, s1 = sigma(p, K, C), sigma_d(p, K, C)
        om, om1, _ = omega_all(v)
        r = 1.0 if abs(v) <= 1.0 else (v + s) / (om + s)
        u_ref = -KB * r * s / om1 - s1 * v / om1 - sigma(om + s, K, C)
        assert abs(bounded_law(p, v, KB, K, C)[0] - u_ref) <= 1e-12 * (1.0 + abs(u_ref))


def test_lyapunov_decreases_along_the_double_integrator(law: Law) -> None:
    """V_b-dot = dV/dp v + dV/dv u_b <= 0 on a grid, and equals -kb sigma^2 - s rho(s) Omega' [4.2.23]."""
    grid = np.linspace(-8, 8, 161)
    for p in grid:
        for v in grid:
            p_, v_ = float(p), float(v)
            u, _, _, dVv, _ = law(p_, v_, KB, K, C)
            # derivative of V_b along the flow (p-dot = v, v-dot = u) by a central difference of V itself
            h = 1e-6
            Vp = law(p_ + h * v_, v_ + h * u, KB, K, C)[4]
            Vm = law(p_ - h * v_, v_ - h * u, KB, K, C)[4]
            vdot_fd = (Vp - Vm) / (2 * h)
            s = omega(v_) + sigma(p_, K, C)
            vdot = -KB * sigma(p_, K, C) ** 2 - s * sigma(s, K, C) * omega_all(v_)[1]
            assert vdot <= 0.0
            assert vdot_fd <= 1e-6 * (1.0 + abs(v_)) ** 3
            assert abs(vdot_fd - vdot) <= 1e-5 * (1.0 + abs(v_)) ** 3
            if p_ != 0.0 or v_ != 0.0:
                assert vdot < 0.0


def test_bounded_law_never_exceeds_its_bound(law: Law) -> None:
    bound = bounded_law_bound(KB, K, C)
    assert bound == pytest.approx(K * C + KB * K * C + OMEGA_M * K)
    rng = np.random.default_rng(5)
    pts = np.concatenate([rng.uniform(-10, 10, (20_000, 2)), rng.uniform(-1e5, 1e5, (2000, 2))])
    worst = 0.0
    for p, v in pts:
        worst = max(worst, abs(law(float(p), float(v), KB, K, C)[0]))
    assert worst < bound
    # and the bound is nearly reached (it is not vacuous): sigma' v/Omega' peaks near |v| = sqrt(3)
    assert worst > 0.6 * bound


def test_hold_off_at_rest_is_about_047() -> None:
    """The spec's remark: at rest the bounded law alone holds off only ~0.47 m/s^2 (kb sigma~ + rho(sigma~))."""
    u_far = bounded_law(-1e6, 0.0, KB, K, C)[0]
    assert u_far == pytest.approx(KB * K * C + sigma(K * C, K, C), rel=1e-6)
    assert u_far == pytest.approx(0.4736, abs=1e-3)
