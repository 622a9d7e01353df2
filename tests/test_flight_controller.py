"""FlightController: dV3/de_v [5.0.9] and omega* [3.2.8] against finite differences on >= 1e4 random
points, the outputs' definitions, the integral box / anti-windup / freeze, the numeric omega* filter,
the heading guard, and bad inputs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import geometry as geo
from controllers.flight import UC_DEGENERATE_M_S2, ControllerInputError, FlightController
from controllers.gains import GainError
from controllers.saturation import bounded_law
from controllers.types import (
    ControllerConfig,
    ControllerVariant,
    FlightGains,
    FlightState,
    OmegaStarMode,
    Setpoint,
    Vec3,
)

G = 9.81
MASS = 1.442
GAINS = FlightGains()
N_FD = 10_000


def _v(x: np.ndarray) -> Vec3:
    return (float(x[0]), float(x[1]), float(x[2]))


def _rand_R(rng: np.random.Generator, max_tilt_deg: float = 120.0) -> geo.Mat3:
    axis = rng.normal(size=2)
    axis /= np.linalg.norm(axis)
    tilt = math.radians(rng.uniform(0.0, max_tilt_deg))
    return geo.mat_mul(geo.rot_z(rng.uniform(-math.pi, math.pi)), geo.so3_exp((axis[0] * tilt, axis[1] * tilt, 0.0)))


def _circle_ref(t: float, phase: float, r: float = 1.0, w: float = 0.8) -> Setpoint:
    """A circle with a* and j* far from zero (r w^2 = 0.64 m/s^2), to exercise the feed-forward terms."""
    th = phase + w * t
    c, s = math.cos(th), math.sin(th)
    return Setpoint(
        p_m=(0.6 + r * c, -0.3 + r * s, 2.0 + 0.3 * s),
        v_m_s=(-r * w * s, r * w * c, 0.3 * w * c),
        a_m_s2=(-r * w * w * c, -r * w * w * s, -0.3 * w * w * s),
        j_m_s3=(r * w**3 * s, -r * w**3 * c, -0.3 * w**3 * c),
        yaw_rad=0.2,
    )


def _dV2_dev(variant: ControllerVariant, e_p: Vec3, e_v: Vec3) -> Vec3:
    if variant is ControllerVariant.PD:
        return tuple(e_v[i] + GAINS.k1 * e_p[i] for i in range(3))
    return tuple(bounded_law(e_p[i], e_v[i], GAINS.kb, GAINS.k_tilde, GAINS.c_tilde)[3] for i in range(3))


def _random_case(rng: np.random.Generator) -> tuple[FlightState, float, Vec3]:
    """A state around the circle (errors up to ~4 m, ~4 m/s: every branch of Omega) and a delta-hat."""
    phase = rng.uniform(-math.pi, math.pi)
    ref = _circle_ref(0.0, phase)
    scale_p, scale_v = rng.choice([0.3, 1.5, 4.0]), rng.choice([0.5, 1.5, 4.0])
    p = np.array(ref.p_m) + rng.uniform(-scale_p, scale_p, 3)
    v = np.array(ref.v_m_s) + rng.uniform(-scale_v, scale_v, 3)
    dh = rng.uniform(-2.0, 2.0, 3)
    return FlightState(_v(p), _v(v), _rand_R(rng)), phase, _v(dh)


@pytest.mark.parametrize("variant", [ControllerVariant.BOUNDED, ControllerVariant.PD])
def test_dV3_dev_matches_finite_differences_of_V3(variant: ControllerVariant) -> None:
    """delta-hat-dot / k_I = dV3/de_v = dV2/de_v - mu3 (dn*/de_v)^T n (exact form, [5.0.9]) against the
    central difference of the V3 the controller reports (V3 = V2 + mu3 (1 - n^T n*) [3.1.46])."""
    rng = np.random.default_rng(10 if variant is ControllerVariant.BOUNDED else 11)
    cfg = ControllerConfig(variant=variant)
    ctrl = FlightController(config=cfg)
    h = 1e-6
    n_pts = N_FD if variant is ControllerVariant.BOUNDED else N_FD // 5
    worst = 0.0
    worst_v2 = 0.0
    for _ in range(n_pts):
        state, phase, dh = _random_case(rng)
        ref = _circle_ref(0.0, phase)
        ctrl.reset_integral(dh)
        out = ctrl.step(state, ref, 1e-9, MASS)
        assert not any(out.flags.integral_clipped) and not out.flags.uc_degenerate
        dV3 = [out.delta_hat_dot_m_s3[i] / GAINS.k_i[i] for i in range(3)]
        dV2 = _dV2_dev(variant, out.e_p_m, out.e_v_m_s)
        i = int(rng.integers(3))  # one axis per point (each axis gets ~1/3 of the points)
        vp, vm = list(state.v_m_s), list(state.v_m_s)
        vp[i] += h
        vm[i] -= h
        ctrl.reset_integral(dh)
        op = ctrl.step(FlightState(state.p_m, _v(np.array(vp)), state.R_wb), ref, 1e-9, MASS, freeze_integral=True)
        ctrl.reset_integral(dh)
        om = ctrl.step(FlightState(state.p_m, _v(np.array(vm)), state.R_wb), ref, 1e-9, MASS, freeze_integral=True)
        fd3 = (op.V3 - om.V3) / (2 * h)
        fd2 = (op.V2 - om.V2) / (2 * h)
        worst = max(worst, abs(fd3 - dV3[i]) / (1.0 + abs(dV3[i])))
        worst_v2 = max(worst_v2, abs(fd2 - dV2[i]) / (1.0 + abs(dV2[i])))
    assert worst < 1e-5, worst
    assert worst_v2 < 1e-5, worst_v2


def _n_star_along(
    s: float, probe: FlightController, state: FlightState, acc: Vec3, dh: Vec3, ddh: Vec3, phase: float
) -> Vec3:
    """n* at the point s seconds along the ideal model's flow (state, reference and delta-hat all moved)."""
    p = geo.add(state.p_m, geo.scale(s, state.v_m_s))
    v = geo.add(state.v_m_s, geo.scale(s, acc))
    probe.reset_integral(geo.add(dh, geo.scale(s, ddh)))
    return probe.step(FlightState(p, v, state.R_wb), _circle_ref(s, phase), 1e-9, MASS, freeze_integral=True).n_des


@pytest.mark.parametrize("integral", [True, False])
def test_omega_star_matches_the_derivative_of_n_star(integral: bool) -> None:
    """omega* = S(n*) u_c-dot/||u_c|| [3.2.8] against the derivative of n* along the ideal model's flow
    p-dot = v, v-dot = T n - g e3 + delta (delta = delta-hat, the controller's model), with the reference
    (a*, j* != 0) and delta-hat (at delta-hat-dot) moving too: central differences on 1e4 random points.

    Heading control is off, so omega = omega_a and omega* = omega + ks ||u_c|| S(n) dV2/de_v + kn S(n*) n.
    """
    rng = np.random.default_rng(20 + int(integral))
    cfg = ControllerConfig(integral_enabled=integral, heading_enabled=False)
    ctrl = FlightController(config=cfg)
    probe = FlightController(config=cfg)
    h = 1e-6
    worst = 0.0
    n_pts = N_FD if integral else N_FD // 5
    for _ in range(n_pts):
        state, phase, dh = _random_case(rng)
        if not integral:
            dh = (0.0, 0.0, 0.0)
        ref = _circle_ref(0.0, phase)
        ctrl.reset_integral(dh)
        out = ctrl.step(state, ref, 1e-9, MASS)
        n = geo.thrust_axis(state.R_wb)
        ns = out.n_des
        nuc = geo.norm(out.u_c_m_s2)
        dV2 = _dV2_dev(ControllerVariant.BOUNDED, out.e_p_m, out.e_v_m_s)
        w_star = geo.add(
            out.omega_rad_s,
            geo.add(geo.scale(GAINS.ks * nuc, geo.cross(n, dV2)), geo.scale(GAINS.kn, geo.cross(ns, n))),
        )
        # the ideal model's vector field at this state (delta = delta-hat)
        T = out.thrust_acc_m_s2
        acc = (T * n[0] + dh[0], T * n[1] + dh[1], T * n[2] - G + dh[2])
        ddh = out.delta_hat_dot_m_s3

        flow = (probe, state, acc, dh, ddh, phase)
        ndot = geo.scale(1.0 / (2 * h), geo.sub(_n_star_along(h, *flow), _n_star_along(-h, *flow)))
        # n*-dot = S(omega*) n*, and omega* is orthogonal to n*
        assert abs(geo.dot(w_star, ns)) < 1e-9 * (1.0 + geo.norm(w_star))
        err = geo.norm(geo.sub(geo.cross(w_star, ns), ndot)) / (1.0 + geo.norm(ndot))
        worst = max(worst, err)
    assert worst < 1e-5, worst


def test_outputs_are_the_defined_quantities() -> None:
    rng = np.random.default_rng(30)
    ctrl = FlightController()
    for _ in range(200):
        state, phase, dh = _random_case(rng)
        ctrl.reset_integral(dh)
        ref = _circle_ref(0.0, phase)
        out = ctrl.step(state, ref, 0.02, MASS)
        n = geo.thrust_axis(state.R_wb)
        e_p, e_v = geo.sub(state.p_m, ref.p_m), geo.sub(state.v_m_s, ref.v_m_s)
        np.testing.assert_allclose(out.e_p_m, e_p, atol=1e-15)
        np.testing.assert_allclose(out.e_v_m_s, e_v, atol=1e-15)
        ub = [bounded_law(e_p[i], e_v[i], GAINS.kb, GAINS.k_tilde, GAINS.c_tilde)[0] for i in range(3)]
        # u_c = a* + g e3 + u_b - delta-hat [5.1.1] (minus: [5.0.2])
        uc = (ref.a_m_s2[0] + ub[0] - dh[0], ref.a_m_s2[1] + ub[1] - dh[1], ref.a_m_s2[2] + G + ub[2] - dh[2])
        np.testing.assert_allclose(out.u_c_m_s2, uc, atol=1e-12)
        assert out.thrust_acc_m_s2 == pytest.approx(geo.dot(n, uc), abs=1e-12)  # [3.2.5]
        assert out.thrust_N == pytest.approx(MASS * out.thrust_acc_m_s2)
        np.testing.assert_allclose(out.n_des, geo.scale(1.0 / geo.norm(uc), uc), atol=1e-14)
        np.testing.assert_allclose(out.omega_b_rad_s, geo.mat_T_vec(state.R_wb, out.omega_rad_s), atol=1e-12)
        V2 = sum(bounded_law(e_p[i], e_v[i], GAINS.kb, GAINS.k_tilde, GAINS.c_tilde)[4] for i in range(3))
        assert out.V2 == pytest.approx(V2, rel=1e-12)
        assert out.V3 == pytest.approx(V2 + (1.0 / GAINS.ks) * (1.0 - geo.dot(n, out.n_des)), rel=1e-12)
        np.testing.assert_allclose(out.delta_hat_m_s2, geo.add(dh, geo.scale(0.02, out.delta_hat_dot_m_s3)), atol=1e-12)
        assert ctrl.delta_hat == out.delta_hat_m_s2


def test_heading_rate_definition() -> None:
    """omega = Pi(n) omega_a + omega_y n: the body z rate is omega_y, and psi-dot (from [C.0.8]) = nu."""
    rng = np.random.default_rng(31)
    gains = FlightGains(omega_y_max_rad_s=1e3)
    with_h = FlightController(gains)
    without = FlightController(gains, ControllerConfig(heading_enabled=False))
    for _ in range(500):
        state, phase, _ = _random_case(rng)
        ref = Setpoint(p_m=state.p_m, yaw_rad=rng.uniform(-4, 4), yaw_rate_rad_s=rng.uniform(-1, 1))
        o1 = with_h.step(state, ref, 0.02, MASS, freeze_integral=True)
        o0 = without.step(state, ref, 0.02, MASS, freeze_integral=True)
        n = geo.thrust_axis(state.R_wb)
        # the part orthogonal to n is omega_a's
        np.testing.assert_allclose(geo.proj(n, o1.omega_rad_s), geo.proj(n, o0.omega_rad_s), atol=1e-9)
        phi, theta, psi = geo.euler_zyx_from_R(state.R_wb)
        if abs(math.cos(theta)) < 0.05 or abs(math.cos(phi)) < 0.05:
            continue
        psi_dot = geo.euler_rates_from_body_rates((phi, theta, psi), o1.omega_b_rad_s)[2]
        nu = ref.yaw_rate_rad_s - gains.ky * math.sin(psi - ref.yaw_rad)
        assert psi_dot == pytest.approx(nu, abs=1e-9 * (1 + abs(nu)) / abs(math.cos(phi)))


def test_yaw_rate_limit_near_cos_phi_zero() -> None:
    """At 90 deg of roll omega_y = (...)/cos(phi) is unbounded: it is limited and flagged, never inf."""
    ctrl = FlightController()
    for phi_deg in (89.9999, 90.0, -90.0, 120.0):
        R = geo.R_from_euler_zyx(math.radians(phi_deg), 0.2, 0.0)
        out = ctrl.step(
            FlightState((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), R), Setpoint(p_m=(0.0, 0.0, 2.0), yaw_rad=1.0), 0.02, MASS
        )
        n = geo.thrust_axis(R)
        omega_y = geo.dot(out.omega_rad_s, n)
        assert abs(omega_y) <= GAINS.omega_y_max_rad_s + 1e-12
        if abs(phi_deg) > 89.0 and abs(phi_deg) < 91.0:
            assert out.flags.yaw_rate_limited
        assert all(math.isfinite(x) for x in out.omega_rad_s)
    # level and small yaw error: not limited
    out = ctrl.step(
        FlightState((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), geo.rot_z(0.1)), Setpoint(p_m=(0.0, 0.0, 2.0)), 0.02, MASS
    )
    assert not out.flags.yaw_rate_limited


@pytest.mark.parametrize("limit", [3.0, 5.0])
def test_yaw_rate_limit_at_level_hover_is_the_gain(limit: float) -> None:
    """At level hover omega_y = -ky sin(psi - psi*) [6.1.3]-[6.2.1]: with ky = 5 the default 3 rad/s limit engages
    beyond asin(3/5) = 36.87 deg of yaw error (not only near cos(phi) = 0); the bound is the gain
    ``omega_y_max_rad_s`` (5 rad/s: no limit below 90 deg), the flag ``yaw_rate_limited``."""
    gains = FlightGains(omega_y_max_rad_s=limit)
    onset_deg = math.degrees(math.asin(min(1.0, limit / gains.ky)))
    for err_deg in (10.0, 36.0, 38.0, 60.0, 89.0):
        ctrl = FlightController(gains)
        R = geo.rot_z(math.radians(err_deg))
        out = ctrl.step(FlightState((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), R), Setpoint(p_m=(0.0, 0.0, 2.0)), 0.02, MASS)
        omega_y = geo.dot(out.omega_rad_s, geo.thrust_axis(R))
        unlimited = -gains.ky * math.sin(math.radians(err_deg))
        if err_deg > onset_deg:
            assert out.flags.yaw_rate_limited, err_deg
            assert omega_y == pytest.approx(-limit, abs=1e-12)
        else:
            assert not out.flags.yaw_rate_limited, err_deg
            assert omega_y == pytest.approx(unlimited, abs=1e-9)


def test_integral_box_and_anti_windup() -> None:
    """A persistent error drives delta-hat_z to its box; there it stops integrating (rate 0, flagged) and
    unwinds as soon as the error changes sign, without first having to burn off any excess."""
    gains = FlightGains(delta_max_m_s2=(3.0, 3.0, 0.5))
    ctrl = FlightController(gains)
    up = FlightState((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), geo.rot_z(0.0))
    ref = Setpoint(p_m=(0.0, 0.0, 2.0))  # 1 m below the reference: dV3/de_v,z < 0
    for _ in range(400):
        out = ctrl.step(up, ref, 0.02, MASS)
    assert ctrl.delta_hat[2] == -0.5
    assert out.flags.integral_clipped == (False, False, True)
    assert out.delta_hat_dot_m_s3[2] == 0.0
    # the other axes kept integrating freely (here they are at 0: no error)
    assert ctrl.delta_hat[0] == 0.0 and ctrl.delta_hat[1] == 0.0
    # error reversed: it leaves the bound on the very next step
    down = FlightState((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), up.R_wb)
    out = ctrl.step(down, ref, 0.02, MASS)
    assert out.delta_hat_dot_m_s3[2] > 0.0
    assert -0.5 < ctrl.delta_hat[2] < -0.5 + 0.02 * out.delta_hat_dot_m_s3[2] + 1e-12
    assert not any(out.flags.integral_clipped)


def test_integral_step_that_crosses_the_box_reports_the_applied_rate() -> None:
    gains = FlightGains(delta_max_m_s2=(3.0, 3.0, 0.01))
    ctrl = FlightController(gains)
    out = ctrl.step(
        FlightState((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), geo.rot_z(0.0)), Setpoint(p_m=(0.0, 0.0, 2.0)), 0.5, MASS
    )
    assert ctrl.delta_hat[2] == -0.01
    assert out.delta_hat_dot_m_s3[2] == pytest.approx(-0.01 / 0.5)


def test_freeze_holds_the_integral() -> None:
    ctrl = FlightController()
    state = FlightState((0.3, -0.2, 1.0), (0.1, 0.0, 0.0), geo.rot_z(0.0))
    ref = Setpoint(p_m=(0.0, 0.0, 2.0))
    for _ in range(10):
        ctrl.step(state, ref, 0.02, MASS)
    held = ctrl.delta_hat
    assert held != (0.0, 0.0, 0.0)
    for _ in range(10):
        out = ctrl.step(state, ref, 0.02, MASS, freeze_integral=True)
        assert out.flags.integral_frozen and out.delta_hat_dot_m_s3 == (0.0, 0.0, 0.0)
    assert ctrl.delta_hat == held
    ctrl.reset_integral()
    assert ctrl.delta_hat == (0.0, 0.0, 0.0)
    ctrl.reset_integral((10.0, -10.0, 0.5))  # clipped to the box
    assert ctrl.delta_hat == (3.0, -3.0, 0.5)
    with pytest.raises(ValueError):
        ctrl.reset_integral((math.nan, 0.0, 0.0))


def test_integral_disabled_never_moves() -> None:
    ctrl = FlightController(config=ControllerConfig(integral_enabled=False))
    state = FlightState((0.3, -0.2, 1.0), (0.1, 0.0, 0.0), geo.rot_z(0.0))
    for _ in range(20):
        out = ctrl.step(state, Setpoint(p_m=(0.0, 0.0, 2.0)), 0.02, MASS)
    assert ctrl.delta_hat == (0.0, 0.0, 0.0) and out.delta_hat_dot_m_s3 == (0.0, 0.0, 0.0)


def test_numeric_omega_star_is_backward_difference_with_median() -> None:
    """Numeric mode: u_c-dot is the component-wise median of the last three backward differences, so a
    single-sample spike in u_c is rejected, while the analytic mode is not filtered."""
    gains = FlightGains()
    cfg = ControllerConfig(omega_star_mode=OmegaStarMode.NUMERIC, integral_enabled=False, heading_enabled=False)
    num = FlightController(gains, cfg)
    dt = 0.02
    R = geo.rot_z(0.0)

    def state_at(k: int) -> FlightState:
        # position error ramps slowly; step 5 has a one-sample glitch in position (a mocap outlier)
        x = 0.01 * k + (0.5 if k == 5 else 0.0)
        return FlightState((x, 0.0, 2.0), (0.0, 0.0, 0.0), R)

    ref = Setpoint(p_m=(0.0, 0.0, 2.0))
    ucs: list[Vec3] = []
    outs = []
    for k in range(9):
        o = num.step(state_at(k), ref, dt, MASS)
        ucs.append(o.u_c_m_s2)
        outs.append(o)
    # first step: no history, omega* = 0 -> omega is the feedback only
    raw = [tuple((ucs[k][i] - ucs[k - 1][i]) / dt for i in range(3)) for k in range(1, 9)]
    for k in range(3, 9):
        med = tuple(sorted((raw[k - 3][i], raw[k - 2][i], raw[k - 1][i]))[1] for i in range(3))
        o = outs[k]
        ns, nuc = o.n_des, geo.norm(o.u_c_m_s2)
        n = geo.thrust_axis(R)
        dV2 = _dV2_dev(ControllerVariant.BOUNDED, o.e_p_m, o.e_v_m_s)
        w_fb = geo.add(geo.scale(-gains.ks * nuc, geo.cross(n, dV2)), geo.scale(-gains.kn, geo.cross(ns, n)))
        w_star = geo.scale(1.0 / nuc, geo.cross(ns, med))
        np.testing.assert_allclose(o.omega_rad_s, geo.add(w_star, w_fb), atol=1e-10)
    # the glitch at k = 5 gives two huge raw differences of opposite sign (k = 5 and 6); every window
    # that contains them has a normal sample as its median: the spike never reaches omega*
    normal = abs(raw[2][0])
    assert abs(raw[4][0]) > 20 * normal and abs(raw[5][0]) > 20 * normal
    for k in (5, 6, 7):
        med_x = sorted((raw[k - 3][0], raw[k - 2][0], raw[k - 1][0]))[1]
        assert abs(med_x) < 2 * normal


def test_degenerate_uc_is_defined_and_flagged() -> None:
    """||u_c|| ~ 0 (a free-fall reference a* = -g e3 at zero error): n* is held at its last valid value,
    omega* = 0, T = n^T u_c ~ 0, all finite, flagged."""
    ctrl = FlightController()
    R = geo.R_from_euler_zyx(0.1, -0.05, 0.0)
    st = FlightState((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), R)
    first = ctrl.step(st, Setpoint(p_m=(0.0, 0.0, 2.0), a_m_s2=(0.0, 0.0, -G)), 0.02, MASS, freeze_integral=True)
    assert first.flags.uc_degenerate
    assert first.n_des == (0.0, 0.0, 1.0)  # nothing valid yet: e3
    assert geo.norm(first.u_c_m_s2) < UC_DEGENERATE_M_S2 and abs(first.thrust_acc_m_s2) < 1e-12
    # a valid step, then a degenerate one: n* held
    ok = ctrl.step(st, Setpoint(p_m=(0.0, 0.0, 2.0), a_m_s2=(1.0, 0.0, 0.0)), 0.02, MASS, freeze_integral=True)
    assert not ok.flags.uc_degenerate
    deg = ctrl.step(
        st,
        Setpoint(p_m=(0.0, 0.0, 2.0), a_m_s2=(0.0, 0.03, -G), j_m_s3=(5.0, 5.0, 5.0)),
        0.02,
        MASS,
        freeze_integral=True,
    )
    assert deg.flags.uc_degenerate and deg.n_des == ok.n_des
    # omega* = 0 (the jerk is ignored): omega is the feedback part only
    n = geo.thrust_axis(R)
    nuc = geo.norm(deg.u_c_m_s2)
    w_fb = geo.add(
        geo.scale(-GAINS.ks * nuc, geo.cross(n, _dV2_dev(ControllerVariant.BOUNDED, deg.e_p_m, deg.e_v_m_s))),
        geo.scale(-GAINS.kn, geo.cross(deg.n_des, n)),
    )
    np.testing.assert_allclose(geo.proj(n, deg.omega_rad_s), geo.proj(n, w_fb), atol=1e-12)
    # just above the threshold the ordinary law applies again
    above = ctrl.step(st, Setpoint(p_m=(0.0, 0.0, 2.0), a_m_s2=(0.0, 0.2, -G)), 0.02, MASS, freeze_integral=True)
    assert not above.flags.uc_degenerate
    np.testing.assert_allclose(above.n_des, (0.0, 1.0, 0.0), atol=1e-12)


def test_bad_inputs_raise_and_leave_the_state_unchanged() -> None:
    ctrl = FlightController()
    good = FlightState((0.2, 0.0, 1.5), (0.0, 0.0, 0.0), geo.rot_z(0.0))
    ref = Setpoint(p_m=(0.0, 0.0, 2.0))
    for _ in range(5):
        ctrl.step(good, ref, 0.02, MASS)
    dh = ctrl.delta_hat
    bad_states = [
        FlightState((math.nan, 0.0, 1.5), (0.0, 0.0, 0.0), good.R_wb),
        FlightState((0.2, 0.0, 1.5), (0.0, math.inf, 0.0), good.R_wb),
        FlightState((0.2, 0.0, 1.5), (0.0, 0.0, 0.0), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, math.nan))),
        FlightState((0.2, 0.0, 1.5), (0.0, 0.0, 0.0), ((math.nan, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))),
    ]
    for st in bad_states:
        with pytest.raises(ControllerInputError):
            ctrl.step(st, ref, 0.02, MASS)
    for r in (Setpoint(p_m=(0.0, 0.0, math.nan)), Setpoint(j_m_s3=(math.inf, 0.0, 0.0)), Setpoint(yaw_rad=math.nan)):
        with pytest.raises(ControllerInputError):
            ctrl.step(good, r, 0.02, MASS)
    for dt, m in ((0.0, MASS), (-0.02, MASS), (math.nan, MASS), (0.02, 0.0), (0.02, math.inf)):
        with pytest.raises(ControllerInputError):
            ctrl.step(good, ref, dt, m)
    assert ctrl.delta_hat == dh


def test_constructor_validates_gains() -> None:
    with pytest.raises(GainError, match="sigma_tilde"):
        FlightController(FlightGains(k_tilde=1.5, c_tilde=1.0))
    with pytest.raises(GainError, match="4.2.36"):
        FlightController(FlightGains(kb=5.0))
    with pytest.raises(GainError, match="4.2.36"):
        FlightController(a_ref_max_m_s2=6.0)
    FlightController(a_ref_max_m_s2=5.0)
    # PD does not use the bounded-law conditions, but needs k1, k2 > 0
    FlightController(FlightGains(kb=5.0), ControllerConfig(variant=ControllerVariant.PD))
    with pytest.raises(GainError, match="k2"):
        FlightController(FlightGains(k2=0.0), ControllerConfig(variant=ControllerVariant.PD))
