"""Estimator accuracy on synthetic trajectories (mocap timestamps), and safe handling of bad samples.

``test_kalman_beats_the_thesis_filter`` prints the RMS velocity errors it compares (run with -s).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import pytest
from hypothesis import given
from hypothesis import strategies as st
from jit_modes import jit_mode  # noqa: F401  (every test both ways: compiled and CPython)

from groundstation.estimator import (
    EstimatorConfig,
    EstimatorKind,
    KalmanEstimator,
    MedianDifferenceEstimator,
    _med3,
    make_estimator,
)
from groundstation.messages import MocapPose

Vec = tuple[float, float, float]
Q0 = (1.0, 0.0, 0.0, 0.0)


def pose(k: int, t: float, p: Vec, q: tuple[float, float, float, float] = Q0, tracked: bool = True) -> MocapPose:
    return MocapPose(1, "vehicle", k, t, t + 0.003, p, q, tracked)


def qmul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def expq(w: Vec, t: float) -> tuple[float, float, float, float]:
    n = math.sqrt(sum(v * v for v in w))
    a = n * t
    s = math.sin(a / 2) / n
    return (math.cos(a / 2), w[0] * s, w[1] * s, w[2] * s)


def circle(t: float) -> tuple[Vec, Vec]:
    """r = 1 m at 1 rad/s, with a 0.2 m vertical wave at 2 rad/s."""
    return ((math.cos(t), math.sin(t), 1.5 + 0.2 * math.sin(2 * t)),
            (-math.sin(t), math.cos(t), 0.4 * math.cos(2 * t)))


def _minjerk(t: float) -> tuple[float, float]:
    k = int(t // 2.5)
    tau = t - 2.5 * k
    sgn, base = (1.0, 0.0) if k % 2 == 0 else (-1.0, 1.0)
    if tau >= 1.0:
        return base + sgn, 0.0
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    return base + sgn * s, sgn * (30 * tau**2 - 60 * tau**3 + 30 * tau**4)


def steps(t: float) -> tuple[Vec, Vec]:
    """1 m minimum-jerk steps in 1 s (peak 5.8 m/s^2), back and forth on x and (phase-shifted) y."""
    x, vx = _minjerk(t)
    y, vy = _minjerk(t + 0.7)
    return (x, y, 1.0), (vx, vy, 0.0)


def rms_velocity_error(est: MedianDifferenceEstimator | KalmanEstimator, traj: Callable[[float], tuple[Vec, Vec]],
                       rate_hz: float, sigma_m: float, seed: int = 7, duration_s: float = 20.0) -> float:
    rng = random.Random(seed)
    sq, n = 0.0, 0
    for k in range(int(duration_s * rate_hz)):
        t = k / rate_hz
        p, v = traj(t)
        e = est.update(pose(k, t, (p[0] + rng.gauss(0, sigma_m), p[1] + rng.gauss(0, sigma_m),
                                   p[2] + rng.gauss(0, sigma_m))))
        if e.valid and t > 1.0:  # after the filters settled
            sq += sum((a - b) ** 2 for a, b in zip(e.v_m_s, v, strict=True))
            n += 1
    return math.sqrt(sq / n)


def test_constant_velocity_is_exact() -> None:
    for est in (MedianDifferenceEstimator(), KalmanEstimator()):
        for k in range(200):
            t = 1.0 + k / 100.0
            e = est.update(pose(k, t, (0.5 * t, -0.2 * t, 1.0)))
        assert e.valid and e.v_m_s == pytest.approx((0.5, -0.2, 0.0), abs=1e-6)


def test_angular_velocity_from_orientation_differences() -> None:
    w_b = (0.4, -1.1, 2.5)  # rad/s, body FLU, constant
    q_start = expq((0.3, 0.5, -0.2), 1.0)
    est = MedianDifferenceEstimator()
    rate = 35.0  # thesis rate: 0.08 rad per step, the log map must still be exact
    for k in range(10):
        t = k / rate
        e = est.update(pose(k, t, (0.0, 0.0, 0.0), qmul(q_start, expq(w_b, t))))
    assert e.valid
    assert e.omega_b_rad_s == pytest.approx(w_b, abs=1e-9)
    R = e.R_wb
    w_world = tuple(sum(R[i][j] * w_b[j] for j in range(3)) for i in range(3))
    assert e.omega_rad_s == pytest.approx(w_world, abs=1e-9)  # omega = R omega_b [2.0.4]


def test_quaternion_sign_flip_is_not_a_rotation() -> None:
    est = MedianDifferenceEstimator()
    q = expq((0.0, 0.0, 1.0), 0.7)
    for k in range(6):
        qq = q if k % 2 == 0 else tuple(-v for v in q)
        e = est.update(pose(k, k * 0.01, (0.0, 0.0, 1.0), qq))  # type: ignore[arg-type]
    assert e.omega_b_rad_s == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_median_rejects_a_single_glitch() -> None:
    est = MedianDifferenceEstimator()
    worst = 0.0
    for k in range(30):
        t = k * 0.01
        x = 1.0 * t + (0.05 if k == 15 else 0.0)  # one 5 cm mocap glitch
        e = est.update(pose(k, t, (x, 0.0, 0.0)))
        if e.valid:
            worst = max(worst, abs(e.v_m_s[0] - 1.0))
    assert worst < 1e-6


def test_kalman_beats_the_thesis_filter() -> None:
    rows = []
    for name, traj in (("circle", circle), ("steps", steps)):
        for rate in (35.0, 100.0):
            for sigma in (0.0005, 0.001):
                med = rms_velocity_error(MedianDifferenceEstimator(), traj, rate, sigma)
                kf = rms_velocity_error(KalmanEstimator(accel_psd=0.3, pos_std_m=sigma), traj, rate, sigma)
                rows.append((name, rate, sigma, med, kf))
                print(f"{name:6s} {rate:5.0f} Hz  sigma {sigma * 1e3:.1f} mm   RMS |v err|: median {med:.4f} m/s"
                      f"   kalman {kf:.4f} m/s")
    for name, rate, sigma, med, kf in rows:
        assert kf < med * 1.02, (name, rate, sigma, med, kf)  # never meaningfully worse
        assert kf < 0.1 and med < 0.2
    mean_gain = sum(kf / med for *_, med, kf in rows) / len(rows)
    assert mean_gain < 0.75  # and better on average by a quarter at least


def test_duplicate_and_reordered_samples_are_ignored() -> None:
    est = MedianDifferenceEstimator()
    for k in range(5):
        e = est.update(pose(k, k * 0.01, (0.01 * k, 0.0, 0.0)))
    same = est.update(pose(5, 0.04, (9.0, 9.0, 9.0)))  # dt = 0
    older = est.update(pose(6, 0.02, (9.0, 9.0, 9.0)))  # dt < 0
    assert same is e and older is e and est.ignored == 2


def test_untracked_and_nan_are_invalid_and_hold_values() -> None:
    for est in (MedianDifferenceEstimator(), KalmanEstimator()):
        first = est.update(pose(0, 0.0, (0.0, 0.0, 0.0)))
        assert not first.valid  # one sample: no velocity yet
        for k in range(1, 5):
            good = est.update(pose(k, k * 0.01, (0.01 * k, 0.0, 0.0)))
        assert good.valid
        lost = est.update(pose(5, 0.05, (math.nan,) * 3, (math.nan,) * 4, tracked=False))
        assert not lost.valid and lost.p_m == good.p_m and lost.v_m_s == good.v_m_s
        nan = est.update(pose(6, 0.06, (math.nan, 0.0, 0.0)))  # "tracked" but NaN: a fault, not data
        assert not nan.valid
        back = est.update(pose(7, 0.07, (0.07, 0.0, 0.0)))  # short gap: differences continue
        assert back.valid and back.v_m_s[0] == pytest.approx(1.0, abs=0.05)
        assert all(math.isfinite(v) for v in (*back.p_m, *back.v_m_s, *back.omega_rad_s))


def test_long_gap_restarts() -> None:
    est = MedianDifferenceEstimator(max_gap_s=0.2)
    for k in range(5):
        est.update(pose(k, k * 0.01, (0.01 * k, 0.0, 0.0)))
    after = est.update(pose(10, 1.0, (5.0, 0.0, 0.0)))  # 1 s later, far away: no bogus 5 m/s
    assert not after.valid
    nxt = est.update(pose(11, 1.01, (5.01, 0.0, 0.0)))
    assert nxt.valid and nxt.v_m_s[0] == pytest.approx(1.0)


def test_before_any_pose_everything_is_nan_and_invalid() -> None:
    est = make_estimator(EstimatorConfig(kind=EstimatorKind.KALMAN))
    e = est.update(pose(0, 0.0, (math.nan,) * 3, tracked=False))
    assert not e.valid and math.isnan(e.p_m[0])
    assert isinstance(est, KalmanEstimator)
    est.reset()
    assert isinstance(make_estimator(), MedianDifferenceEstimator)


@given(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6), st.floats(-1e6, 1e6))
def test_median_of_three(a: float, b: float, c: float) -> None:
    assert _med3(a, b, c) == sorted((a, b, c))[1]
