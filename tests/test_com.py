"""Centre of mass and end effector (§10.2, §10.3), FLU body convention: the arm at gamma with and without
a load, the fixed bar of §11.1, velocities (R-dot = S(omega) R), the reference transform [10.3.1], the
oblivious option, total mass, and invalid models."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import geometry as geo
from controllers.com import (
    ComModelError,
    arm_com_offset_b,
    arm_direction_b,
    com_flight_state,
    com_from_vehicle,
    com_offset_b,
    com_reference_from_end_effector,
    end_effector_from_vehicle,
    end_effector_offset_b,
    total_mass,
    validate_model,
    vehicle_from_com,
)
from controllers.types import ArmGeometry, FixedBar, FlightState, RobotModel

ARM = ArmGeometry()
RNG = np.random.default_rng(42)


def _rand_R() -> geo.Mat3:
    q = RNG.normal(size=4)
    return geo.R_from_quat_wxyz((float(q[0]), float(q[1]), float(q[2]), float(q[3])))


def _rand_vec(s: float = 1.0) -> geo.Vec3:
    x = RNG.normal(0.0, s, 3)
    return (float(x[0]), float(x[1]), float(x[2]))


def _models() -> list[RobotModel]:
    return [
        RobotModel(),
        RobotModel(arm=ARM, arm_angle_rad=0.0),
        RobotModel(arm=ARM, arm_angle_rad=math.pi / 2),
        RobotModel(arm=ARM, arm_angle_rad=2.5, m_load_kg=0.236),
        RobotModel(bar=FixedBar()),
        RobotModel(arm=ARM, bar=FixedBar(), arm_angle_rad=1.0, m_load_kg=0.1),
    ]


def test_arm_direction_convention() -> None:
    np.testing.assert_allclose(arm_direction_b(0.0), (1.0, 0.0, 0.0), atol=1e-15)  # forward
    np.testing.assert_allclose(arm_direction_b(math.pi / 2), (0.0, 0.0, -1.0), atol=1e-15)  # down
    np.testing.assert_allclose(arm_direction_b(math.pi), (-1.0, 0.0, 0.0), atol=1e-15)  # backward


def test_total_mass() -> None:
    assert total_mass(RobotModel()) == 1.442
    assert total_mass(RobotModel(arm=ARM)) == pytest.approx(1.442 + 0.290)
    assert total_mass(RobotModel(arm=ARM, m_load_kg=0.236)) == pytest.approx(1.442 + 0.290 + 0.236)
    assert total_mass(RobotModel(bar=FixedBar())) == pytest.approx(1.442 + 0.350)
    assert total_mass(RobotModel(arm=ARM, m_load_kg=0.236, oblivious=True)) == 1.442


def test_com_offset_is_the_mass_weighted_mean() -> None:
    """c_b = sum_k m_k r_k / m over vehicle (at 0), arm CoM, load (at the gripper tip) [10.2.2], [10.2.4]."""
    for gamma in np.linspace(0.0, math.pi, 7):
        for m_load in (0.0, 0.236):
            model = RobotModel(arm=ARM, arm_angle_rad=float(gamma), m_load_kg=m_load)
            m = total_mass(model)
            arm_c = np.array(arm_com_offset_b(ARM, float(gamma)))
            tip = np.array(end_effector_offset_b(ARM, float(gamma)))
            expected = (ARM.m_arm_kg * arm_c + m_load * tip) / m
            np.testing.assert_allclose(com_offset_b(model), expected, atol=1e-15)
            # the arm hangs from o = -delta_b e3 along a(gamma)
            np.testing.assert_allclose(
                arm_c,
                np.array((0.0, 0.0, -ARM.delta_b_m)) + ARM.delta_l_m * np.array(arm_direction_b(float(gamma))),
                atol=1e-15,
            )
    # arm forward (gamma = 0) shifts the CoM forward (+x in FLU), arm back shifts it backward
    assert com_offset_b(RobotModel(arm=ARM, arm_angle_rad=0.0))[0] > 0.005
    assert com_offset_b(RobotModel(arm=ARM, arm_angle_rad=math.pi))[0] < -0.005


def test_bar_shifts_the_com_by_about_7_cm() -> None:
    """§11.1: 0.350 kg bar, 0.350 m, delta_b = 0.01 m: c = -(m'/m)(delta_b + l') e3 [10.2.5], ~7 cm down."""
    c = com_offset_b(RobotModel(bar=FixedBar()))
    assert c[0] == 0.0 and c[1] == 0.0
    assert c[2] == pytest.approx(-0.350 / (1.442 + 0.350) * (0.01 + 0.350))
    assert 0.065 < -c[2] < 0.075
    # it hangs along -n: with the vehicle tilted the world-frame shift follows the thrust axis
    R = geo.R_from_euler_zyx(0.4, -0.2, 1.0)
    p, _ = com_from_vehicle((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), R, (0.0, 0.0, 0.0), RobotModel(bar=FixedBar()))
    np.testing.assert_allclose(geo.sub(p, (0.0, 0.0, 2.0)), geo.scale(c[2], geo.thrust_axis(R)), atol=1e-15)


def test_position_round_trip() -> None:
    for model in _models():
        for _ in range(100):
            R, p_q = _rand_R(), _rand_vec(3.0)
            p, _ = com_from_vehicle(p_q, (0.0, 0.0, 0.0), R, (0.0, 0.0, 0.0), model)
            np.testing.assert_allclose(vehicle_from_com(p, R, model), p_q, atol=1e-14)
            np.testing.assert_allclose(p, geo.add(p_q, geo.mat_vec(R, com_offset_b(model))), atol=1e-14)


def _points_at(
    t: float, R0: geo.Mat3, p0: geo.Vec3, vq: geo.Vec3, w: geo.Vec3, g0: float, gd: float, m_load: float
) -> tuple[geo.Vec3, geo.Vec3, geo.Vec3, geo.Vec3]:
    """(p, v, p_ef, v_ef) at time t of the motion R(t) = exp(S(w) t) R0, p_q = p0 + vq t, gamma = g0 + gd t."""
    R = geo.mat_mul(geo.so3_exp(geo.scale(t, w)), R0)
    model = RobotModel(arm=ARM, arm_angle_rad=g0 + gd * t, m_load_kg=m_load, bar=FixedBar())
    p, v = com_from_vehicle(geo.add(p0, geo.scale(t, vq)), vq, R, w, model, gd)
    pe, ve = end_effector_from_vehicle(geo.add(p0, geo.scale(t, vq)), vq, R, w, model, gd)
    return p, v, pe, ve


def test_velocities_match_finite_differences() -> None:
    """v = v_q + S(omega) R c_b + R dc_b/dgamma gamma-dot (and the same for p_ef), along a motion with
    R(t) = exp(S(omega) t) R0, p_q(t) = p0 + v_q t, gamma(t) = gamma0 + gamma-dot t."""
    h = 1e-6
    for _ in range(200):
        R0, p0, vq, w = _rand_R(), _rand_vec(), _rand_vec(), _rand_vec(2.0)
        g0, gd = float(RNG.uniform(0.3, 2.8)), float(RNG.normal())
        m_load = float(RNG.choice([0.0, 0.236]))

        motion = (R0, p0, vq, w, g0, gd, m_load)
        p_p, _, pe_p, _ = _points_at(h, *motion)
        p_m, _, pe_m, _ = _points_at(-h, *motion)
        _, v, _, ve = _points_at(0.0, *motion)
        np.testing.assert_allclose(v, geo.scale(0.5 / h, geo.sub(p_p, p_m)), atol=1e-7)
        np.testing.assert_allclose(ve, geo.scale(0.5 / h, geo.sub(pe_p, pe_m)), atol=1e-7)


def test_end_effector_position() -> None:
    R = geo.rot_z(0.0)
    pe, _ = end_effector_from_vehicle(
        (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), R, (0.0, 0.0, 0.0), RobotModel(arm=ARM, arm_angle_rad=math.pi / 2)
    )
    np.testing.assert_allclose(pe, (1.0, 2.0, 3.0 - ARM.delta_b_m - ARM.length_m), atol=1e-15)
    # yawed 90 deg, arm forward: the tip is north (+y) of the vehicle
    pe, _ = end_effector_from_vehicle(
        (0.0, 0.0, 2.0),
        (0.0, 0.0, 0.0),
        geo.rot_z(math.pi / 2),
        (0.0, 0.0, 0.0),
        RobotModel(arm=ARM, arm_angle_rad=0.0),
    )
    np.testing.assert_allclose(pe, (0.0, ARM.length_m, 2.0 - ARM.delta_b_m), atol=1e-15)
    with pytest.raises(ComModelError):
        end_effector_from_vehicle((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), R, (0.0, 0.0, 0.0), RobotModel())


def test_reference_transform_puts_the_end_effector_on_target() -> None:
    """[10.3.1]: hovering with the CoM at p* (R* = Rz(yaw), R* = I for yaw 0) puts the tip at p*_ef."""
    for _ in range(300):
        model = RobotModel(
            arm=ARM, arm_angle_rad=float(RNG.uniform(0, math.pi)), m_load_kg=float(RNG.choice([0.0, 0.236]))
        )
        yaw = float(RNG.uniform(-math.pi, math.pi)) if RNG.uniform() < 0.7 else 0.0
        target = _rand_vec(2.0)
        p_star = com_reference_from_end_effector(target, model, yaw)
        R = geo.rot_z(yaw)
        p_q = vehicle_from_com(p_star, R, model)
        pe, _ = end_effector_from_vehicle(p_q, (0.0, 0.0, 0.0), R, (0.0, 0.0, 0.0), model)
        np.testing.assert_allclose(pe, target, atol=1e-14)
    # the formula as printed, for yaw = 0 (R* = I)
    model = RobotModel(arm=ARM, arm_angle_rad=1.1, m_load_kg=0.236)
    m = total_mass(model)
    a = np.array(arm_direction_b(1.1))
    o = np.array((0.0, 0.0, -ARM.delta_b_m))
    expected = (
        np.array((0.5, 0.5, 1.0))
        - (o + ARM.length_m * a)
        + ARM.m_arm_kg / m * (o + ARM.delta_l_m * a)
        + 0.236 / m * (o + ARM.length_m * a)
    )
    np.testing.assert_allclose(com_reference_from_end_effector((0.5, 0.5, 1.0), model), expected, atol=1e-15)
    with pytest.raises(ComModelError):
        com_reference_from_end_effector((0.0, 0.0, 0.0), RobotModel())


def test_oblivious_ignores_arm_bar_and_load() -> None:
    model = RobotModel(arm=ARM, bar=FixedBar(), m_load_kg=0.236, oblivious=True)
    assert com_offset_b(model) == (0.0, 0.0, 0.0)
    p, v = com_from_vehicle((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), _rand_R(), (1.0, 1.0, 1.0), model, 2.0)
    assert p == (1.0, 2.0, 3.0) and v == (0.1, 0.2, 0.3)
    # the end effector is still where the arm is
    pe, _ = end_effector_from_vehicle((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), geo.rot_z(0.0), (0.0, 0.0, 0.0), model)
    assert pe[2] < 2.0 - 0.1


def test_com_flight_state() -> None:
    model = RobotModel(arm=ARM, arm_angle_rad=0.7, m_load_kg=0.236)
    R, w = _rand_R(), _rand_vec()
    st = com_flight_state((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), R, w, model)
    p, v = com_from_vehicle((1.0, 2.0, 3.0), (0.1, 0.2, 0.3), R, w, model)
    assert st == FlightState(p, v, R)
    assert isinstance(st, FlightState)


@pytest.mark.parametrize(
    "model",
    [
        RobotModel(m_vehicle_kg=0.0),
        RobotModel(m_vehicle_kg=math.nan),
        RobotModel(m_load_kg=0.2),  # a load without an arm
        RobotModel(arm=ARM, m_load_kg=-0.1),
        RobotModel(arm=ARM, arm_angle_rad=-0.1),
        RobotModel(arm=ARM, arm_angle_rad=3.5),
        RobotModel(arm=ArmGeometry(m_arm_kg=-1.0)),
        RobotModel(bar=FixedBar(length_m=math.inf)),
    ],
)
def test_invalid_models_are_refused(model: RobotModel) -> None:
    with pytest.raises(ComModelError):
        validate_model(model)


def test_valid_models_pass() -> None:
    for model in _models():
        validate_model(model)
