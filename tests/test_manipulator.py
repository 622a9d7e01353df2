"""Manipulator controller (ch. 8): e_r, e_omega, e_r-dot [8.2.4]-[8.2.6], alpha [8.2.3], tau [7.1.16] and
the joint torque; closed loop on the arm's ideal model [7.1.15] r-dot = S(omega_l) r,
omega_l-dot = (m_q + m_l)/(l d m_q m_l) (l m_l T S(r) n - tau) from orientations up to 170 deg away."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from controllers import geometry as geo
from controllers.gains import GainError
from controllers.manipulator import (
    ManipulatorGains,
    ManipulatorParams,
    manipulator_step,
    r_bar_from_arm,
)
from controllers.types import ArmGeometry, RobotModel

ARM = ArmGeometry()
PARAMS = ManipulatorParams.from_model(RobotModel(arm=ARM))
GAINS = ManipulatorGains()
ZERO = (0.0, 0.0, 0.0)


def _unit(rng: np.random.Generator) -> geo.Vec3:
    x = rng.normal(size=3)
    x /= np.linalg.norm(x)
    return (float(x[0]), float(x[1]), float(x[2]))


def _rotated_away(rng: np.random.Generator, r_star: geo.Vec3, angle: float) -> geo.Vec3:
    """A unit vector at ``angle`` from r_star, in a random direction."""
    perp = geo.normalize(geo.cross(r_star, _unit(rng)))
    return geo.mat_vec(geo.so3_exp(geo.scale(angle, perp)), r_star)


def _arm_model_rhs(
    r: geo.Vec3, w: geo.Vec3, tau: geo.Vec3, T: float, n: geo.Vec3, p: ManipulatorParams
) -> tuple[geo.Vec3, geo.Vec3]:
    """[7.1.15] for a link with inertia: r-dot = S(omega_l) r, omega_l-dot = (l m_l T S(r) n - tau)/(mu l^2 + I_cm)
    (the thesis's point mass: l = d, I_cm = 0, coefficient (m_q + m_l)/(d^2 m_q m_l))."""
    mu = p.m_vehicle_kg * p.m_arm_kg / (p.m_vehicle_kg + p.m_arm_kg)
    k = 1.0 / (mu * p.lever_m**2 + p.i_cm_kg_m2)
    drive = geo.sub(geo.scale(p.lever_m * p.m_arm_kg * T, geo.cross(r, n)), tau)
    return geo.cross(w, r), geo.scale(k, drive)


def test_errors_and_alpha_definitions() -> None:
    rng = np.random.default_rng(1)
    for _ in range(300):
        r, rs = _unit(rng), _unit(rng)
        w, ws, wds = (tuple(rng.normal(size=3).tolist()) for _ in range(3))
        R = geo.R_from_quat_wxyz(tuple(rng.normal(size=4).tolist()))
        out = manipulator_step(r, w, rs, ws, wds, 9.0, R, GAINS, PARAMS)
        np.testing.assert_allclose(out.e_r, np.cross(rs, r), atol=1e-14)
        np.testing.assert_allclose(out.e_omega_rad_s, np.subtract(w, ws), atol=1e-14)
        # e_r-dot is the time derivative of e_r when r-dot = S(w) r and r*-dot = S(w*) r*
        h = 1e-6
        rp = geo.mat_vec(geo.so3_exp(geo.scale(h, w)), r)
        rm = geo.mat_vec(geo.so3_exp(geo.scale(-h, w)), r)
        rsp = geo.mat_vec(geo.so3_exp(geo.scale(h, ws)), rs)
        rsm = geo.mat_vec(geo.so3_exp(geo.scale(-h, ws)), rs)
        fd = (np.cross(rsp, rp) - np.cross(rsm, rm)) / (2 * h)
        np.testing.assert_allclose(out.e_r_dot, fd, atol=1e-7)
        alpha = (
            np.array(wds)
            - GAINS.kr * np.array(out.e_r)
            - GAINS.kl * np.array(out.e_r_dot)
            - GAINS.komega * np.array(out.e_omega_rad_s)
        )
        np.testing.assert_allclose(out.alpha_rad_s2, alpha, atol=1e-13)
        # joint torque about body y
        assert out.joint_torque_Nm == pytest.approx(float(np.dot(np.array(R)[:, 1], out.tau_Nm)), abs=1e-13)


def test_tau_makes_the_arm_a_single_integrator() -> None:
    """With tau of [7.1.16] the model [7.1.15] gives omega_l-dot = alpha exactly [7.1.17]."""
    rng = np.random.default_rng(2)
    for _ in range(300):
        r, rs, n = _unit(rng), _unit(rng), _unit(rng)
        w = tuple(rng.normal(size=3).tolist())
        T = float(rng.uniform(5.0, 15.0))
        R = geo.R_from_quat_wxyz(tuple(rng.normal(size=4).tolist()))
        R = (R[0][:2] + (n[0],), R[1][:2] + (n[1],), R[2][:2] + (n[2],))  # only n = R e3 enters tau
        out = manipulator_step(r, w, rs, ZERO, ZERO, T, R, GAINS, PARAMS)
        _, wdot = _arm_model_rhs(r, w, out.tau_Nm, T, n, PARAMS)
        np.testing.assert_allclose(wdot, out.alpha_rad_s2, atol=1e-9)


def _closed_loop_rhs(
    r: geo.Vec3, w: geo.Vec3, r_star: geo.Vec3, T: float, R: geo.Mat3, n: geo.Vec3
) -> tuple[geo.Vec3, geo.Vec3]:
    out = manipulator_step(r, w, r_star, ZERO, ZERO, T, R, GAINS, PARAMS)
    return _arm_model_rhs(r, w, out.tau_Nm, T, n, PARAMS)


def test_converges_from_up_to_170_degrees() -> None:
    """RK4 on the ideal arm model, the controller evaluated at every stage: angle(r, r*) -> 0."""
    rng = np.random.default_rng(3)
    dt, steps = 0.01, 1500
    angles = [math.radians(a) for a in (170.0, 160.0, 135.0, 90.0, 45.0, 10.0)] + [
        math.radians(float(rng.uniform(0.0, 170.0))) for _ in range(10)
    ]
    for angle in angles:
        r_star = _unit(rng)
        r = _rotated_away(rng, r_star, angle)
        w = tuple(rng.normal(0.0, 0.5, 3).tolist())
        n = _unit(rng)
        R = ((1.0, 0.0, n[0]), (0.0, 1.0, n[1]), (0.0, 0.0, n[2]))

        f = functools.partial(_closed_loop_rhs, r_star=r_star, T=9.81, R=R, n=n)
        for _ in range(steps):
            k1 = f(r, w)
            k2 = f(geo.add(r, geo.scale(dt / 2, k1[0])), geo.add(w, geo.scale(dt / 2, k1[1])))
            k3 = f(geo.add(r, geo.scale(dt / 2, k2[0])), geo.add(w, geo.scale(dt / 2, k2[1])))
            k4 = f(geo.add(r, geo.scale(dt, k3[0])), geo.add(w, geo.scale(dt, k3[1])))
            r = geo.add(r, geo.scale(dt / 6, geo.add(geo.add(k1[0], k4[0]), geo.scale(2.0, geo.add(k2[0], k3[0])))))
            w = geo.add(w, geo.scale(dt / 6, geo.add(geo.add(k1[1], k4[1]), geo.scale(2.0, geo.add(k2[1], k3[1])))))
            r = geo.normalize(r)
        assert geo.angle_between(r, r_star) < 1e-3, math.degrees(angle)
        assert geo.norm(w) < 1e-2


def test_r_bar_from_arm() -> None:
    # level, arm straight down: the arm CoM is below, r-bar points up
    R = geo.rot_z(0.3)
    r = r_bar_from_arm(R, RobotModel(arm=ARM, arm_angle_rad=math.pi / 2))
    np.testing.assert_allclose(r, (0.0, 0.0, 1.0), atol=1e-15)
    # arm forward: r-bar points backwards and slightly up (the joint sits delta_b below the CoM)
    r = r_bar_from_arm(geo.rot_z(0.0), RobotModel(arm=ARM, arm_angle_rad=0.0))
    assert r[0] < -0.9 and r[2] > 0.0 and geo.norm(r) == pytest.approx(1.0)
    d = math.hypot(ARM.delta_l_m, ARM.delta_b_m)
    assert ManipulatorParams.from_model(RobotModel(arm=ARM, arm_angle_rad=0.0)).d_m == pytest.approx(d)
    with pytest.raises(ValueError):
        r_bar_from_arm(R, RobotModel())


@pytest.mark.parametrize(
    ("kr", "kl", "kw"), [(0.0, 1.0, 1.0), (1.0, -1.0, 1.0), (1.0, 1.0, math.nan), (math.inf, 1.0, 1.0)]
)
def test_gains_are_validated(kr: float, kl: float, kw: float) -> None:
    with pytest.raises(GainError):
        ManipulatorGains(kr, kl, kw)


def test_params_are_validated() -> None:
    with pytest.raises(ValueError):
        ManipulatorParams(1.442, 0.29, 0.0, 0.14)
    with pytest.raises(ValueError):
        ManipulatorParams.from_model(RobotModel())


def _point_mass_arm_accel(r: geo.Vec3, T: float, n: geo.Vec3, tau_on_arm: geo.Vec3, p: ManipulatorParams) -> geo.Vec3:
    """omega_l-dot of the ch. 7 two-body model [7.0.2] itself, the lever taken from the geometry, not from p:
    vehicle m_q at p_q, arm m_l at p_l = p_q - d r, a rigid link (tension along r) and a torque ``tau_on_arm``
    about the joint, which pushes the arm's mass with F = S(r) tau / d ((p_l - p_q) x F = tau, F orthogonal to r).
    Then p_q'' - p_l'' = m T n / m_q - F (1/m_q + 1/m_l) (+ tension along r) and omega_l-dot = S(r)(p_q'' - p_l'')/d
    [7.1.4]-[7.1.10]."""
    mq, ml, d = p.m_vehicle_kg, p.m_arm_kg, p.d_m
    F = geo.scale(1.0 / d, geo.cross(r, tau_on_arm))
    rel = geo.sub(geo.scale((mq + ml) * T / mq, n), geo.scale(1.0 / mq + 1.0 / ml, F))
    return geo.scale(1.0 / d, geo.cross(r, rel))


def test_tau_on_the_physical_two_body_arm_gives_alpha_with_lever_d() -> None:
    """[7.1.16] on the physical model: the joint applies -tau (tau is the torque on the vehicle) and the arm's
    angular acceleration is the actuated part of alpha, exactly, only with the lever l = d (the point mass's
    special case of the exact law). With l = the arm length (0.14 m, a former ``from_model``) the same check fails:
    the thrust term over-compensates the pseudo-gravity torque by l/d ~ 2.5 (groundstation.sim.torque_arm)."""
    rng = np.random.default_rng(5)
    for gamma in (0.0, 0.4, math.pi / 2, 2.5, math.pi):
        model = RobotModel(arm=ARM, arm_angle_rad=gamma)
        d = math.hypot(ARM.delta_l_m * math.cos(gamma), ARM.delta_b_m + ARM.delta_l_m * math.sin(gamma))
        real = ManipulatorParams.from_model(model)  # the real link: lever delta_l, I_cm (tests/test_manipulator_link)
        assert real.d_m == pytest.approx(d) and real.lever_m == ARM.delta_l_m and real.i_cm_kg_m2 == ARM.i_cm_kg_m2
        p = ManipulatorParams(model.m_vehicle_kg, ARM.m_arm_kg, d, d)  # the point mass at d: lever d, I_cm = 0
        wrong = ManipulatorParams(p.m_vehicle_kg, p.m_arm_kg, p.d_m, ARM.length_m)
        for _ in range(50):
            r, rs, n = _unit(rng), _unit(rng), _unit(rng)
            w, ws, wds = (tuple(rng.normal(size=3).tolist()) for _ in range(3))
            R = geo.R_from_quat_wxyz(tuple(rng.normal(size=4).tolist()))
            R = (R[0][:2] + (n[0],), R[1][:2] + (n[1],), R[2][:2] + (n[2],))  # only n = R e3 enters tau
            T = float(rng.uniform(5.0, 15.0))
            out = manipulator_step(r, w, rs, ws, wds, T, R, GAINS, p)
            wdot = _point_mass_arm_accel(r, T, n, geo.scale(-1.0, out.tau_Nm), p)
            a = out.alpha_rad_s2
            a_perp = geo.sub(a, geo.scale(geo.dot(a, r), r))  # along r: not actuated (the link's spin)
            np.testing.assert_allclose(wdot, a_perp, atol=1e-9)
            bad = manipulator_step(r, w, rs, ws, wds, T, R, GAINS, wrong)
            wdot_bad = _point_mass_arm_accel(r, T, n, geo.scale(-1.0, bad.tau_Nm), wrong)
            b = bad.alpha_rad_s2
            b_perp = geo.sub(b, geo.scale(geo.dot(b, r), r))
            # the wrong lever l: omega_l-dot - alpha = (1 - l/d) m T/(m_q d) S(r) n + (l^2/d^2 - 1) alpha_perp, the
            # pseudo-gravity torque over-compensated and alpha scaled by l^2/d^2
            k = 1.0 - ARM.length_m / d
            miss = geo.add(geo.scale(k * (p.m_vehicle_kg + p.m_arm_kg) * T / (p.m_vehicle_kg * d), geo.cross(r, n)),
                           geo.scale((ARM.length_m / d) ** 2 - 1.0, b_perp))
            np.testing.assert_allclose(geo.sub(wdot_bad, b_perp), miss, atol=1e-9)
            assert k < -1.0 and geo.norm(miss) > 1.0  # far from alpha: l = arm length is not a physical lever
