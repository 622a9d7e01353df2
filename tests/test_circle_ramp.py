"""Circle with ``ramp_s``: the angular speed rises and falls smoothly (controllers.trajectory.Circle).

Every derivative against finite differences of the one below it; continuity at the ramps' ends and at the
trajectory's ends; the angle covered; ||a*|| within ``max_accel_m_s2``; ramp_s 0 is the old circle.
"""

from __future__ import annotations

import math

import pytest

from controllers.trajectory import Circle, CircleSpec, TrajectoryError, build
from controllers.types import Setpoint

C = Circle((0.3, -0.2, 1.0), 0.5, 0.5, 16.0, tilt_rad=0.2, phase0_rad=0.7, yaw_rad=0.1, ramp_s=2.5)
H = 1e-5


def _field(sp: Setpoint, k: int) -> tuple[float, float, float]:
    return (sp.p_m, sp.v_m_s, sp.a_m_s2, sp.j_m_s3, sp.s_m_s4)[k]


@pytest.mark.parametrize("t", [0.3, 1.25, 2.4, 2.6, 8.0, 13.6, 14.7, 15.9])
@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_each_derivative_is_the_finite_difference_of_the_one_below(t: float, k: int) -> None:
    lo, hi, mid = _field(C.sample(t - H), k), _field(C.sample(t + H), k), _field(C.sample(t), k + 1)
    for i in range(3):
        fd = (hi[i] - lo[i]) / (2 * H)
        assert fd == pytest.approx(mid[i], rel=1e-5, abs=1e-7), (t, k, i)


@pytest.mark.parametrize("t", [2.5, 13.5])
def test_continuous_where_the_ramps_meet_the_full_speed_part(t: float) -> None:
    for k in range(4):
        a, b = _field(C.sample(t - 1e-9), k), _field(C.sample(t + 1e-9), k)
        assert a == pytest.approx(b, abs=1e-6), k


def test_starts_and_ends_at_rest_and_covers_the_angle() -> None:
    for t in (1e-9, 16.0 - 1e-9):
        sp = C.sample(t)
        for k in (1, 2, 3):
            assert max(abs(x) for x in _field(sp, k)) < 1e-6
    assert C.sample(0.0).p_m == pytest.approx(C.point_at_phase(0.7))
    # full speed for 16 - 2 x 2.5 s, each ramp half its length
    assert C.sample(16.0).p_m == pytest.approx(C.point_at_phase(0.7 + 0.5 * (16.0 - 2.5)))
    mid = C.sample(8.0)
    assert math.sqrt(sum(x * x for x in mid.v_m_s)) == pytest.approx(0.25)


def test_acceleration_within_the_bound() -> None:
    peak = max(math.sqrt(sum(x * x for x in C.sample(i * 0.01).a_m_s2)) for i in range(1601))
    assert peak <= C.max_accel_m_s2()
    assert peak > 0.8 * C.max_accel_m_s2()  # a bound, not far above the peak


def test_no_ramp_is_the_old_circle_and_bad_ramps_are_refused() -> None:
    old = Circle((0.0, 0.0, 1.0), 0.5, 0.5, 10.0)
    assert old.sample(3.0).v_m_s == pytest.approx((-0.25 * math.sin(1.5), 0.25 * math.cos(1.5), 0.0))
    with pytest.raises(TrajectoryError):
        Circle((0.0, 0.0, 1.0), 0.5, 0.5, 4.0, ramp_s=2.5)
    with pytest.raises(TrajectoryError):
        Circle((0.0, 0.0, 1.0), 0.5, 0.5, 10.0, ramp_s=math.nan)


def test_the_spec_passes_the_ramp_on() -> None:
    start = Setpoint((0.5, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    traj = build(CircleSpec((0.0, 0.0, 1.0), 0.5, 0.5, 15.0, ramp_s=2.0), start)
    # the start point is on the circle: the approach has no length, the circle starts at rest
    assert max(abs(x) for x in traj.sample(0.01).v_m_s) < 1e-3
