"""Closed loop on the ideal model p-dot = v, v-dot = T n - g e3 + delta, R-dot = S(omega) R (omega applied
exactly, zero-order hold between controller steps; see groundstation.ideal.IdealPlant).

The controllers are the real scalar FlightController, one per initial state; only the plant is a numpy
batch. The rate is the thesis's 35 Hz unless a test needs a finer one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import geometry as geo
from controllers.flight import FlightController
from controllers.types import ControllerConfig, ControllerVariant, FlightGains, OmegaStarMode, Setpoint
from groundstation.ideal import IdealPlant, fly

RATE_HZ = 35.0
DT = 1.0 / RATE_HZ
P_HOVER = (0.0, 0.0, 2.0)
CIRCLE_C, CIRCLE_R, CIRCLE_W = (0.6, -0.3, 2.0), 1.0, 0.1  # §11.1


def _ball(rng: np.random.Generator, radius: float) -> np.ndarray:
    d = rng.normal(size=3)
    return d / np.linalg.norm(d) * radius * rng.uniform() ** (1.0 / 3.0)


def random_initial_states(
    rng: np.random.Generator, n: int, p_ref: np.ndarray, v_ref: np.ndarray, yaw_ref: float, delta_max: float = 1.0
) -> IdealPlant:
    """Position error up to 5 m, velocity error up to 3 m/s, tilt up to 150 deg about a random horizontal
    axis, yaw error up to 170 deg, constant disturbance up to delta_max m/s^2 per axis."""
    P, V, R, D = [], [], [], []
    for _ in range(n):
        P.append(p_ref + _ball(rng, 5.0))
        V.append(v_ref + _ball(rng, 3.0))
        axis = rng.normal(size=2)
        axis /= np.linalg.norm(axis)
        tilt = math.radians(rng.uniform(0.0, 150.0))
        dyaw = math.radians(rng.uniform(-170.0, 170.0))
        R.append(np.array(geo.rot_z(yaw_ref + dyaw)) @ np.array(geo.so3_exp((axis[0] * tilt, axis[1] * tilt, 0.0))))
        D.append(rng.uniform(-delta_max, delta_max, 3))
    return IdealPlant(np.array(P), np.array(V), np.array(R), np.array(D))


def yaw_of(R: np.ndarray) -> np.ndarray:
    return np.arctan2(R[:, 1, 0], R[:, 0, 0])


def wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def circle_ref(t: float, yaw: float = 0.0) -> Setpoint:
    th = CIRCLE_W * t
    c, s, r, w = math.cos(th), math.sin(th), CIRCLE_R, CIRCLE_W
    return Setpoint(
        p_m=(CIRCLE_C[0] + r * c, CIRCLE_C[1] + r * s, CIRCLE_C[2]),
        v_m_s=(-r * w * s, r * w * c, 0.0),
        a_m_s2=(-r * w * w * c, -r * w * w * s, 0.0),
        j_m_s3=(r * w**3 * s, -r * w**3 * c, 0.0),
        yaw_rad=yaw,
    )


def test_hover_from_200_random_states_with_disturbance() -> None:
    """Bounded + integral, §11.1 gains: after 60 s every one of 200 robots is within 1 cm of p*."""
    rng = np.random.default_rng(2026)
    yaw_ref = 0.3
    plant = random_initial_states(rng, 200, np.array(P_HOVER), np.zeros(3), yaw_ref)
    ctrls = [FlightController() for _ in range(200)]
    ref = Setpoint(p_m=P_HOVER, yaw_rad=yaw_ref)
    fly(plant, ctrls, lambda t: ref, 60.0, DT)
    err = np.linalg.norm(plant.p - np.array(P_HOVER), axis=1)
    assert err.max() < 0.01, np.sort(err)[-5:]
    assert np.abs(plant.v).max() < 0.01
    # the integral state has found each robot's disturbance
    dh = np.array([c.delta_hat for c in ctrls])
    assert np.abs(dh - plant.delta).max() < 0.01
    # heading converged although the lateral disturbances keep the vehicles rolled
    assert np.abs(wrap(yaw_of(plant.R) - yaw_ref)).max() < 1e-3
    roll = np.arctan2(plant.R[:, 2, 1], plant.R[:, 2, 2])
    assert np.abs(roll).max() > math.radians(3.0)


def test_hover_recovery_with_thrust_that_cannot_push() -> None:
    """Real rotors cannot pull: with T clamped at 0 the recoveries from up to 150 deg still converge."""
    rng = np.random.default_rng(77)
    n = 20
    plant = random_initial_states(rng, n, np.array(P_HOVER), np.zeros(3), 0.0)
    ctrls = [FlightController() for _ in range(n)]
    negative: list[int] = []
    fly(
        plant, ctrls, lambda t: Setpoint(p_m=P_HOVER), 60.0, DT, thrust_nonnegative=True,
        on_step=lambda t, outs: negative.append(sum(o.thrust_acc_m_s2 < 0.0 for o in outs)),
    )  # fmt: skip
    assert sum(negative) > 20  # the clamp did act
    err = np.linalg.norm(plant.p - np.array(P_HOVER), axis=1)
    assert err.max() < 0.01, np.sort(err)[-5:]


def test_circle_from_random_states_with_disturbance() -> None:
    """The §11.1 circle (centre (0.6, -0.3, 2), r = 1 m, 0.1 rad/s), 200 random initial states: every robot
    is within 2 cm of the moving reference after 60 s."""
    rng = np.random.default_rng(11)
    n = 200
    r0 = circle_ref(0.0)
    plant = random_initial_states(rng, n, np.array(r0.p_m), np.array(r0.v_m_s), 0.0)
    ctrls = [FlightController(a_ref_max_m_s2=CIRCLE_R * CIRCLE_W**2) for _ in range(n)]
    fly(plant, ctrls, circle_ref, 60.0, DT)
    ref = circle_ref(60.0)
    err = np.linalg.norm(plant.p - np.array(ref.p_m), axis=1)
    assert err.max() < 0.02, np.sort(err)[-5:]


def test_heading_follows_nu_while_rolled() -> None:
    """psi-dot = nu = psi-dot* - ky sin(psi - psi*) along a transient with 40 deg of roll and 25 deg of pitch:
    the yaw error follows e-dot = -ky sin(e), tan(e/2) = tan(e0/2) exp(-ky t) ([6.1.3], corrected sign).
    With the thesis's '+ q_a sin(phi)' the yaw would be driven by q_a sin(phi) and leave this curve."""
    gains = FlightGains(omega_y_max_rad_s=50.0)
    ctrl = FlightController(gains)
    yaw_ref, e0 = 0.0, math.radians(60.0)
    R0 = np.array(geo.R_from_euler_zyx(math.radians(40.0), math.radians(25.0), yaw_ref + e0))
    plant = IdealPlant(np.array([[0.3, -0.2, 2.0]]), np.zeros((1, 3)), R0[None].copy(), np.array([[0.0, 1.0, 0.0]]))
    ref = Setpoint(p_m=P_HOVER, yaw_rad=yaw_ref)
    dt = 1e-3
    worst = 0.0
    max_roll = 0.0
    q_sinphi = 0.0
    for k in range(3000):
        t = k * dt
        e = float(wrap(yaw_of(plant.R) - yaw_ref)[0])
        e_analytic = 2.0 * math.atan(math.tan(e0 / 2.0) * math.exp(-gains.ky * t))
        worst = max(worst, abs(e - e_analytic))
        out = ctrl.step(plant.states()[0], ref, dt, 1.442)
        assert not out.flags.yaw_rate_limited
        phi = math.atan2(plant.R[0, 2, 1], plant.R[0, 2, 2])
        max_roll = max(max_roll, abs(phi))
        q_sinphi = max(q_sinphi, abs(out.omega_b_rad_s[1] * math.sin(phi)))
        plant.step(np.array([out.thrust_acc_m_s2]), np.array([out.omega_rad_s]), dt, 1)
    assert max_roll > math.radians(30.0) and q_sinphi > 0.3  # the term whose sign matters is large
    assert worst < 5e-3
    phi_end = math.atan2(plant.R[0, 2, 1], plant.R[0, 2, 2])
    assert abs(float(wrap(yaw_of(plant.R) - yaw_ref)[0])) < 1e-4
    assert abs(phi_end) > math.radians(3.0)  # still rolled against the lateral disturbance


@pytest.mark.parametrize("yaw_ref", [2.5, -3.0])
def test_yaw_converges_across_pi(yaw_ref: float) -> None:
    """Yaw errors up to 170 deg, references near +-pi: psi -> psi* (wrapped), no guard left on."""
    rng = np.random.default_rng(5)
    n = 12
    plant = random_initial_states(rng, n, np.array(P_HOVER), np.zeros(3), yaw_ref, delta_max=0.5)
    ctrls = [FlightController() for _ in range(n)]
    fly(plant, ctrls, lambda t: Setpoint(p_m=P_HOVER, yaw_rad=yaw_ref), 30.0, DT)
    assert np.abs(wrap(yaw_of(plant.R) - yaw_ref)).max() < 1e-3


def test_pd_variant_converges() -> None:
    rng = np.random.default_rng(3)
    n = 30
    config = ControllerConfig(variant=ControllerVariant.PD)
    plant = random_initial_states(rng, n, np.array(P_HOVER), np.zeros(3), 0.0)
    ctrls = [FlightController(config=config) for _ in range(n)]
    fly(plant, ctrls, lambda t: Setpoint(p_m=P_HOVER), 60.0, DT)
    err = np.linalg.norm(plant.p - np.array(P_HOVER), axis=1)
    assert err.max() < 0.01, np.sort(err)[-5:]


def test_numeric_omega_star_converges() -> None:
    """The thesis's backward difference + 3-sample median also flies (hover, disturbed)."""
    rng = np.random.default_rng(4)
    n = 20
    config = ControllerConfig(omega_star_mode=OmegaStarMode.NUMERIC)
    plant = random_initial_states(rng, n, np.array(P_HOVER), np.zeros(3), 0.0)
    ctrls = [FlightController(config=config) for _ in range(n)]
    fly(plant, ctrls, lambda t: Setpoint(p_m=P_HOVER), 60.0, DT)
    err = np.linalg.norm(plant.p - np.array(P_HOVER), axis=1)
    assert err.max() < 0.01, np.sort(err)[-5:]


def _hover_with_delta(delta_z: float, integral: bool, seconds: float = 60.0) -> tuple[np.ndarray, list[float]]:
    plant = IdealPlant(np.array([P_HOVER]), np.zeros((1, 3)), np.eye(3)[None].copy(), np.array([[0.0, 0.0, delta_z]]))
    ctrl = FlightController(config=ControllerConfig(integral_enabled=integral))
    ez: list[float] = []
    fly(plant, [ctrl], lambda t: Setpoint(p_m=P_HOVER), seconds, DT, on_step=lambda t, o: ez.append(o[0].e_p_m[2]))
    return plant.p[0], ez


def test_without_integral_a_08_downward_disturbance_cannot_be_held() -> None:
    """The bounded law alone holds off only ~0.47 m/s^2 at rest: with 0.8 m/s^2 down the robot sinks
    for ever; with the integral action it holds p* (the property the thesis relies on)."""
    p, ez = _hover_with_delta(-0.8, integral=False)
    assert p[2] - P_HOVER[2] < -20.0
    # still accelerating downwards: the error keeps growing, there is no equilibrium
    assert ez[-1] < ez[-350] - 1.0 < ez[-700] - 2.0
    p, _ = _hover_with_delta(-0.8, integral=True)
    assert np.linalg.norm(p - np.array(P_HOVER)) < 0.01


def test_without_integral_a_small_disturbance_leaves_a_bounded_offset() -> None:
    """Below the hold-off limit the bounded law settles with a steady offset (not a fall)."""
    p, ez = _hover_with_delta(-0.3, integral=False)
    assert -3.0 < p[2] - P_HOVER[2] < -0.05
    assert abs(ez[-1] - ez[-350]) < 1e-3
