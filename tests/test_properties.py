"""Property tests (hypothesis): no finite input gives NaN or inf; u_c near zero has its defined
behaviour; gains outside their bounds are refused with a GainError naming the condition."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controllers import geometry as geo
from controllers.com import com_from_vehicle
from controllers.flight import UC_DEGENERATE_M_S2, FlightController
from controllers.gains import GainError, max_reference_acceleration, validate_gains
from controllers.manipulator import ManipulatorGains, ManipulatorParams, manipulator_step
from controllers.saturation import OMEGA_B, bounded_law, bounded_law_bound
from controllers.types import (
    ArmGeometry,
    ControllerConfig,
    ControllerVariant,
    FixedBar,
    FlightGains,
    FlightState,
    OmegaStarMode,
    RobotModel,
    Setpoint,
)

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def finite(lim: float) -> st.SearchStrategy[float]:
    return st.floats(-lim, lim, allow_nan=False, allow_infinity=False)


def vec(lim: float) -> st.SearchStrategy[tuple[float, float, float]]:
    return st.tuples(finite(lim), finite(lim), finite(lim))


quats = st.tuples(finite(1.0), finite(1.0), finite(1.0), finite(1.0)).filter(lambda q: sum(x * x for x in q) > 1e-6)

configs = st.builds(
    ControllerConfig,
    variant=st.sampled_from(list(ControllerVariant)),
    integral_enabled=st.booleans(),
    omega_star_mode=st.sampled_from(list(OmegaStarMode)),
    heading_enabled=st.booleans(),
)


@SETTINGS
@given(
    config=configs,
    p=vec(1e4),
    v=vec(1e3),
    q=quats,
    rp=vec(1e4),
    rv=vec(1e3),
    ra=vec(50.0),
    rj=vec(1e3),
    yaw=finite(1e4),
    yaw_rate=finite(1e2),
    dh=vec(10.0),
    dt=st.floats(1e-4, 1.0),
    mass=st.floats(0.1, 20.0),
    freeze=st.booleans(),
    steps=st.integers(1, 4),
)
def test_flight_controller_outputs_are_finite(
    config: ControllerConfig,
    p: tuple[float, float, float],
    v: tuple[float, float, float],
    q: tuple[float, float, float, float],
    rp: tuple[float, float, float],
    rv: tuple[float, float, float],
    ra: tuple[float, float, float],
    rj: tuple[float, float, float],
    yaw: float,
    yaw_rate: float,
    dh: tuple[float, float, float],
    dt: float,
    mass: float,
    freeze: bool,
    steps: int,
) -> None:
    ctrl = FlightController(config=config)
    ctrl.reset_integral(dh)
    state = FlightState(p, v, geo.R_from_quat_wxyz(q))
    ref = Setpoint(p_m=rp, v_m_s=rv, a_m_s2=ra, j_m_s3=rj, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate)
    for _ in range(steps):
        out = ctrl.step(state, ref, dt, mass, freeze)
        numbers = [out.thrust_acc_m_s2, out.thrust_N, out.V2, out.V3]
        for vector in (out.n_des, out.u_c_m_s2, out.omega_rad_s, out.omega_b_rad_s, out.e_p_m, out.e_v_m_s,
                       out.delta_hat_m_s2, out.delta_hat_dot_m_s3):  # fmt: skip
            numbers.extend(vector)
        assert all(math.isfinite(x) for x in numbers)
        assert abs(geo.norm(out.n_des) - 1.0) < 1e-9
        if config.heading_enabled:
            n = geo.thrust_axis(state.R_wb)
            omega_y = geo.dot(out.omega_rad_s, n)
            assert abs(omega_y) <= FlightGains().omega_y_max_rad_s + 1e-12 * (1.0 + geo.norm(out.omega_rad_s))
        box = FlightGains().delta_max_m_s2
        assert all(abs(out.delta_hat_m_s2[i]) <= box[i] for i in range(3))
        if freeze or not config.integral_enabled:
            assert out.delta_hat_m_s2 == ctrl.delta_hat and out.delta_hat_dot_m_s3 == (0.0, 0.0, 0.0)
        assert out.flags.uc_degenerate == (geo.norm(out.u_c_m_s2) <= UC_DEGENERATE_M_S2)


@SETTINGS
@given(
    config=configs,
    uc_small=vec(0.05),
    q=quats,
    ev=vec(0.5),
    jerk=vec(100.0),
    yaw=finite(4.0),
)
def test_uc_near_zero_is_held_flagged_and_finite(
    config: ControllerConfig,
    uc_small: tuple[float, float, float],
    q: tuple[float, float, float, float],
    ev: tuple[float, float, float],
    jerk: tuple[float, float, float],
    yaw: float,
) -> None:
    """Pick a* so that u_c = a* + g e3 + u_b - delta-hat is tiny: n* is the last valid one (e3 first),
    omega* = 0 (the jerk has no effect), T = n^T u_c, everything finite, uc_degenerate set."""
    ctrl = FlightController(config=config)
    R = geo.R_from_quat_wxyz(q)
    state = FlightState((0.0, 0.0, 2.0), ev, R)
    g = FlightGains()
    if config.variant is ControllerVariant.BOUNDED:
        ub = [bounded_law(0.0, ev[i], g.kb, g.k_tilde, g.c_tilde)[0] for i in range(3)]
    else:
        ub = [-(g.k1 + g.k2) * ev[i] for i in range(3)]
    a = (uc_small[0] - ub[0], uc_small[1] - ub[1], uc_small[2] - g.g_m_s2 - ub[2])
    outs = []
    for j in (jerk, (0.0, 0.0, 0.0)):
        fresh = FlightController(config=config)
        outs.append(fresh.step(state, Setpoint(p_m=(0.0, 0.0, 2.0), a_m_s2=a, j_m_s3=j, yaw_rad=yaw), 0.02, 1.5, True))
    out = ctrl.step(state, Setpoint(p_m=(0.0, 0.0, 2.0), a_m_s2=a, j_m_s3=jerk, yaw_rad=yaw), 0.02, 1.5, True)
    assert out.flags.uc_degenerate
    assert out.n_des == (0.0, 0.0, 1.0)
    for i in range(3):
        assert abs(out.u_c_m_s2[i] - uc_small[i]) < 1e-9
    assert math.isclose(out.thrust_acc_m_s2, geo.dot(geo.thrust_axis(R), out.u_c_m_s2), abs_tol=1e-12)
    assert all(math.isfinite(x) for x in out.omega_rad_s + out.omega_b_rad_s)
    if config.omega_star_mode is OmegaStarMode.ANALYTIC:
        # omega* is 0: the reference jerk does not change omega
        for i in range(3):
            assert abs(outs[0].omega_rad_s[i] - outs[1].omega_rad_s[i]) < 1e-12


gain_values = st.one_of(st.floats(-2.0, 12.0), st.sampled_from([math.nan, math.inf, -math.inf, 0.0]))


@SETTINGS
@given(
    kb=gain_values,
    k_tilde=gain_values,
    c_tilde=gain_values,
    ks=gain_values,
    kn=gain_values,
    k1=gain_values,
    k2=gain_values,
    a_max=st.floats(0.0, 12.0),
    variant=st.sampled_from(list(ControllerVariant)),
)
def test_gains_outside_their_bounds_are_refused(
    kb: float, k_tilde: float, c_tilde: float, ks: float, kn: float, k1: float, k2: float, a_max: float,
    variant: ControllerVariant,
) -> None:  # fmt: skip
    gains = FlightGains(kb=kb, k_tilde=k_tilde, c_tilde=c_tilde, ks=ks, kn=kn, k1=k1, k2=k2)
    config = ControllerConfig(variant=variant)
    used = [ks, kn] + ([k1, k2] if variant is ControllerVariant.PD else [kb, k_tilde, c_tilde])
    # every field finite (used or not: nothing non-finite is stored), the used ones positive
    valid = all(math.isfinite(x) for x in (kb, k_tilde, c_tilde, ks, kn, k1, k2)) and all(x > 0 for x in used)
    if valid and variant is ControllerVariant.BOUNDED:
        valid = k_tilde * c_tilde <= OMEGA_B and 3 * bounded_law_bound(kb, k_tilde, c_tilde) < 9.81 - a_max
    if valid:  # the delta-hat box counted too (end of ch. 5): sup ||u_b - delta-hat|| < g - ||a*||max
        ub = bounded_law_bound(kb, k_tilde, c_tilde) if variant is ControllerVariant.BOUNDED else 0.0
        valid = math.sqrt(3.0) * (ub + 3.0) < 9.81 - a_max
    try:
        validate_gains(gains, config, a_max)
    except GainError as exc:
        assert not valid
        assert exc.condition in {"finite", "positive", "sigma_tilde<=1", "4.2.36", "5.1-box"}
        assert exc.values  # the numbers are carried
        if exc.condition == "4.2.36":
            assert math.isclose(exc.values["lhs"], 3 * bounded_law_bound(kb, k_tilde, c_tilde))
        try:
            FlightController(gains, config, a_max)
        except GainError:
            pass
        else:
            raise AssertionError("the constructor accepted gains validate_gains refused") from None
    else:
        assert valid
        if variant is ControllerVariant.BOUNDED:
            assert a_max < max_reference_acceleration(gains)


@SETTINGS
@given(p=finite(1e6), v=finite(1e6))
def test_bounded_law_is_finite_and_bounded_everywhere(p: float, v: float) -> None:
    u, dup, duv, dVv, V = bounded_law(p, v, 0.5, 0.5, 1.0)
    assert all(math.isfinite(x) for x in (u, dup, duv, dVv, V))
    assert abs(u) < bounded_law_bound(0.5, 0.5, 1.0)
    assert V >= 0.0


@SETTINGS
@given(
    pq=vec(1e3), vq=vec(1e2), q=quats, w=vec(1e2), gamma=st.floats(0.0, math.pi), load=st.floats(0.0, 1.0),
    bar=st.booleans(), oblivious=st.booleans(), rate=finite(10.0),
)  # fmt: skip
def test_com_transform_is_finite(
    pq: tuple[float, float, float], vq: tuple[float, float, float], q: tuple[float, float, float, float],
    w: tuple[float, float, float], gamma: float, load: float, bar: bool, oblivious: bool, rate: float,
) -> None:  # fmt: skip
    model = RobotModel(arm=ArmGeometry(), bar=FixedBar() if bar else None, arm_angle_rad=gamma, m_load_kg=load,
                       oblivious=oblivious)  # fmt: skip
    p, v = com_from_vehicle(pq, vq, geo.R_from_quat_wxyz(q), w, model, rate)
    assert all(math.isfinite(x) for x in p + v)
    assert geo.norm(geo.sub(p, pq)) < 0.2  # the CoM is within the robot


@SETTINGS
@given(r=quats, rs=quats, w=vec(1e2), ws=vec(1e2), wd=vec(1e3), T=finite(50.0), q=quats)
def test_manipulator_is_finite(
    r: tuple[float, float, float, float], rs: tuple[float, float, float, float], w: tuple[float, float, float],
    ws: tuple[float, float, float], wd: tuple[float, float, float], T: float, q: tuple[float, float, float, float],
) -> None:  # fmt: skip
    r3 = geo.normalize(r[:3]) if geo.norm(r[:3]) > 1e-6 else (0.0, 0.0, 1.0)
    rs3 = geo.normalize(rs[:3]) if geo.norm(rs[:3]) > 1e-6 else (1.0, 0.0, 0.0)
    out = manipulator_step(r3, w, rs3, ws, wd, T, geo.R_from_quat_wxyz(q), ManipulatorGains(),
                           ManipulatorParams.from_model(RobotModel(arm=ArmGeometry())))  # fmt: skip
    assert all(math.isfinite(x) for x in out.alpha_rad_s2 + out.tau_Nm + (out.joint_torque_Nm,))
