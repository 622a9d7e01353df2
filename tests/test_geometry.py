"""Geometry helpers: skew/Pi, ZYX Euler angles [C.0.5-C.0.7], Euler-rate <-> body-rate maps [C.0.8],
frame changes at the MAVLink edge, quaternions, Rodrigues."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers import geometry as geo

RNG = np.random.default_rng(7)


def _rand_vec(scale: float = 1.0) -> tuple[float, float, float]:
    x = RNG.normal(0.0, scale, 3)
    return (float(x[0]), float(x[1]), float(x[2]))


def _rand_R() -> geo.Mat3:
    q = RNG.normal(size=4)
    return geo.R_from_quat_wxyz((float(q[0]), float(q[1]), float(q[2]), float(q[3])))


def _np(M: geo.Mat3) -> np.ndarray:
    return np.array(M, dtype=float)


def test_skew_rows_and_cross_product() -> None:
    assert geo.skew((1.0, 2.0, 3.0)) == ((0.0, -3.0, 2.0), (3.0, 0.0, -1.0), (-2.0, 1.0, 0.0))
    for _ in range(200):
        a, b = _rand_vec(), _rand_vec()
        np.testing.assert_allclose(geo.mat_vec(geo.skew(a), b), np.cross(a, b), atol=1e-12)
        np.testing.assert_allclose(geo.cross(a, b), np.cross(a, b), atol=1e-12)


def test_projection() -> None:
    for _ in range(200):
        x = geo.normalize(_rand_vec())
        y = _rand_vec()
        P = np.eye(3) - np.outer(x, x)
        py = geo.proj(x, y)
        np.testing.assert_allclose(py, P @ y, atol=1e-13)
        assert abs(geo.dot(py, x)) < 1e-13
        # Pi(x) = -S(x)^2 for a unit x
        S = _np(geo.skew(x))
        np.testing.assert_allclose(P, -S @ S, atol=1e-13)


def test_matrix_helpers_match_numpy() -> None:
    for _ in range(100):
        A, B, x = _rand_R(), _rand_R(), _rand_vec()
        np.testing.assert_allclose(geo.mat_mul(A, B), _np(A) @ _np(B), atol=1e-13)
        np.testing.assert_allclose(geo.mat_T_vec(A, x), _np(A).T @ x, atol=1e-13)
        np.testing.assert_allclose(geo.transpose(A), _np(A).T)
        assert geo.thrust_axis(A) == (A[0][2], A[1][2], A[2][2])


def test_euler_zyx_round_trip_and_convention() -> None:
    # a pure yaw of +90 deg turns body x (forward) to world y (north): ENU yaw is CCW from east
    R = geo.R_from_euler_zyx(0.0, 0.0, math.pi / 2)
    np.testing.assert_allclose(geo.mat_vec(R, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0), atol=1e-15)
    for _ in range(500):
        phi, psi = RNG.uniform(-math.pi, math.pi, 2)
        theta = RNG.uniform(-1.5, 1.5)
        R = geo.R_from_euler_zyx(phi, theta, psi)
        np.testing.assert_allclose(_np(R), _np(geo.rot_z(psi)) @ _np(geo.rot_y(theta)) @ _np(geo.rot_x(phi)))
        np.testing.assert_allclose(geo.euler_zyx_from_R(R), (phi, theta, psi), atol=1e-12)


def test_euler_rates_against_finite_differences() -> None:
    """[C.0.8]: R-dot = R S(omega_b); the Euler angles of R(t) change at euler_rates_from_body_rates."""
    h = 1e-6
    for _ in range(300):
        eul = (RNG.uniform(-3, 3), RNG.uniform(-1.4, 1.4), RNG.uniform(-3, 3))
        wb = _rand_vec(2.0)
        R = geo.R_from_euler_zyx(*eul)
        Rp = geo.mat_mul(R, geo.so3_exp(geo.scale(h, wb)))
        Rm = geo.mat_mul(R, geo.so3_exp(geo.scale(-h, wb)))
        ep, em = geo.euler_zyx_from_R(Rp), geo.euler_zyx_from_R(Rm)
        fd = [geo.wrap_pi(a - b) / (2 * h) for a, b in zip(ep, em, strict=True)]
        rates = geo.euler_rates_from_body_rates(eul, wb)
        np.testing.assert_allclose(rates, fd, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(geo.body_rates_from_euler_rates(eul, rates), wb, atol=1e-10)
    with pytest.raises(ValueError, match="gimbal"):
        geo.euler_rates_from_body_rates((0.1, math.pi / 2, 0.0), (0.0, 1.0, 0.0))


def test_body_rates_sign_examples() -> None:
    # positive FLU pitch rate turns the nose down (docs/conventions.md): theta-dot > 0, body x gets -z
    R = geo.so3_exp((0.0, 0.1, 0.0))
    assert geo.mat_vec(R, (1.0, 0.0, 0.0))[2] < 0.0
    assert geo.flu_to_frd((0.1, 0.2, 0.3)) == (0.1, -0.2, -0.3)


def test_frame_changes() -> None:
    assert geo.enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert geo.ned_to_enu((2.0, 1.0, -3.0)) == (1.0, 2.0, 3.0)
    assert geo.frd_to_flu(geo.flu_to_frd((1.0, 2.0, 3.0))) == (1.0, 2.0, 3.0)
    for _ in range(200):
        R, x = _rand_R(), _rand_vec()
        Rn = geo.R_ned_frd_from_R_enu_flu(R)
        # the same physical vector, expressed in the other frames
        np.testing.assert_allclose(geo.mat_vec(Rn, geo.flu_to_frd(x)), geo.enu_to_ned(geo.mat_vec(R, x)), atol=1e-13)
        np.testing.assert_allclose(_np(Rn) @ _np(Rn).T, np.eye(3), atol=1e-13)
        assert np.linalg.det(_np(Rn)) == pytest.approx(1.0)
        np.testing.assert_allclose(geo.R_ned_frd_from_R_enu_flu(Rn), R, atol=1e-15)  # its own inverse
    # level, facing east in ENU = facing east in NED: yaw 90 deg (ArduPilot heading, from north)
    Rn = geo.R_ned_frd_from_R_enu_flu(geo.rot_z(0.0))
    assert geo.euler_zyx_from_R(Rn)[2] == pytest.approx(math.pi / 2)


def test_quaternions() -> None:
    assert geo.R_from_quat_wxyz((1.0, 0.0, 0.0, 0.0)) == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    # 90 deg about z: (cos 45, 0, 0, sin 45)
    c = math.cos(math.pi / 4)
    np.testing.assert_allclose(geo.R_from_quat_wxyz((c, 0.0, 0.0, c)), geo.rot_z(math.pi / 2), atol=1e-15)
    for _ in range(500):
        R = _rand_R()
        q = geo.quat_wxyz_from_R(R)
        assert q[0] >= 0.0 and abs(sum(x * x for x in q) - 1.0) < 1e-12
        np.testing.assert_allclose(geo.R_from_quat_wxyz(q), R, atol=1e-12)
    # 180 deg rotations (trace = -1) go through the other branches
    for axis in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), geo.normalize((1.0, 1.0, 0.0))):
        R = geo.so3_exp(geo.scale(math.pi, axis))
        np.testing.assert_allclose(geo.R_from_quat_wxyz(geo.quat_wxyz_from_R(R)), R, atol=1e-12)
    with pytest.raises(ValueError):
        geo.R_from_quat_wxyz((0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        geo.R_from_quat_wxyz((math.nan, 0.0, 0.0, 1.0))


def test_so3_exp_and_angles() -> None:
    for _ in range(200):
        w = _rand_vec(2.0)
        R = _np(geo.so3_exp(w))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-13)
        np.testing.assert_allclose(R @ np.array(w), w, atol=1e-12)  # the axis is fixed
        # a rotation of angle ||w|| (mod 2 pi): trace = 1 + 2 cos ||w||
        assert np.trace(R) == pytest.approx(1.0 + 2.0 * math.cos(geo.norm(w)))
    np.testing.assert_allclose(geo.so3_exp((1e-10, 0.0, 0.0)), _np(geo.skew((1e-10, 0.0, 0.0))) + np.eye(3), atol=1e-20)
    assert geo.angle_between((1.0, 0.0, 0.0), (-1.0, 1e-9, 0.0)) == pytest.approx(math.pi)
    assert geo.wrap_pi(3 * math.pi) == pytest.approx(-math.pi)
    with pytest.raises(ValueError):
        geo.normalize((0.0, 0.0, 0.0))
