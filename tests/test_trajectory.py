"""Trajectories: analytic derivatives vs finite differences, bounds, and the geofence / (4.2.36) refusals."""

from __future__ import annotations

import math

import pytest

from controllers.gains import GainError, check_reference, max_reference_acceleration
from controllers.trajectory import (
    Brake,
    Circle,
    CircleSpec,
    Geofence,
    GotoSpec,
    Hold,
    HoldSpec,
    LandSpec,
    MinJerk,
    PlannerTextSpec,
    Sequence,
    SequenceSpec,
    TakeoffSpec,
    ThesisSequenceSpec,
    Trajectory,
    TrajectoryError,
    build,
    check_trajectory,
    land,
    parse_planner,
    thesis_sequence,
)
from controllers.types import ControllerConfig, FlightGains, Setpoint

START = Setpoint(p_m=(0.1, -0.2, 0.15), yaw_rad=0.3)


def _cases() -> list[tuple[str, Trajectory]]:
    return [
        ("minjerk", MinJerk((0.0, 0.0, 1.0), (1.0, -2.0, 2.5), 4.0, 0.0, 1.0)),
        ("circle", Circle((0.6, -0.3, 2.0), 1.0, 0.7, 20.0, 0.0, 0.4)),
        ("circle_tilted", Circle((0.0, 0.0, 1.5), 0.8, -1.1, 20.0, 0.5, 2.0)),
        ("goto_speed", build(GotoSpec((1.0, 1.0, 1.0), speed_m_s=0.8), START)),
        ("circle_spec", build(CircleSpec((0.6, -0.3, 2.0), 1.0, 0.5, 10.0), Setpoint(p_m=(1.0, -1.0, 2.0)))),
        ("takeoff", build(TakeoffSpec(2.0, 0.5), START)),
        ("land", build(LandSpec(0.0, 0.3), Setpoint(p_m=(0.0, 0.0, 1.0)))),
        ("land_to_floor", build(LandSpec(0.55, 0.3, floor_z_m=0.0, press_m=0.2), Setpoint(p_m=(0.0, 0.0, 1.2)))),
        ("thesis", thesis_sequence(START, leg_s=12.0, smooth=True, move_s=4.0)),
        ("brake_liftoff", Brake.to_rest((0.0, 0.0, 0.2), (0.0, 0.0, 1.2), (0.0, 0.0, 1.0), 0.5)),
        ("brake_3d", Brake((0.1, -0.2, 0.3), (0.4, 0.1, 0.9), (0.5, 0.2, 1.2), 1.7, 0.3)),
    ]


def _interior_times(traj: Trajectory, n: int = 40) -> list[float]:
    T = traj.duration_s if math.isfinite(traj.duration_s) else 30.0
    # avoid the joints between legs (derivatives jump there by design: the legs are rest-to-rest)
    return [T * (k + 0.37) / n for k in range(n)]


@pytest.mark.parametrize(("name", "traj"), _cases())
def test_derivatives_match_finite_differences(name: str, traj: Trajectory) -> None:
    h = 1e-4
    checked = 0
    for t in _interior_times(traj):
        if isinstance(traj, Sequence):
            k = traj.leg_index(t)
            if traj.leg_index(t - 2 * h) != k or traj.leg_index(t + 2 * h) != k:
                continue
        sm, s0, sp = traj.sample(t - h), traj.sample(t), traj.sample(t + h)
        pairs = [(sm.p_m, sp.p_m, s0.v_m_s), (sm.v_m_s, sp.v_m_s, s0.a_m_s2), (sm.a_m_s2, sp.a_m_s2, s0.j_m_s3),
                 (sm.j_m_s3, sp.j_m_s3, s0.s_m_s4)]
        for lo, hi, d in pairs:
            for i in range(3):
                fd = (hi[i] - lo[i]) / (2 * h)
                assert fd == pytest.approx(d[i], abs=1e-5, rel=1e-5), (name, t, i)
        dyaw = math.remainder(sp.yaw_rad - sm.yaw_rad, 2 * math.pi) / (2 * h)
        assert dyaw == pytest.approx(s0.yaw_rate_rad_s, abs=1e-6)
        checked += 1
    assert checked > 20


@pytest.mark.parametrize(("name", "traj"), _cases())
def test_max_accel_and_bounds_contain_samples(name: str, traj: Trajectory) -> None:
    T = traj.duration_s if math.isfinite(traj.duration_s) else 30.0
    lo, hi = traj.bounds_m()
    a_seen = 0.0
    for k in range(2001):
        s = traj.sample(T * k / 2000)
        a_seen = max(a_seen, math.sqrt(sum(c * c for c in s.a_m_s2)))
        for i in range(3):
            assert lo[i] - 1e-9 <= s.p_m[i] <= hi[i] + 1e-9
    assert a_seen <= traj.max_accel_m_s2() + 1e-9
    assert a_seen >= 0.97 * traj.max_accel_m_s2()  # the analytic maximum is tight


def test_minjerk_rest_to_rest_and_speed_limit() -> None:
    mj = MinJerk.with_speed((0.0, 0.0, 0.0), (3.0, 4.0, 0.0), 0.5)
    assert mj.duration_s == pytest.approx(15.0 / 8.0 * 5.0 / 0.5)
    for t in (-1.0, 0.0):
        s = mj.sample(t)
        assert s.p_m == (0.0, 0.0, 0.0) and s.v_m_s == (0.0, 0.0, 0.0) and s.a_m_s2 == (0.0, 0.0, 0.0)
    end = mj.sample(mj.duration_s + 3.0)
    assert end.p_m == pytest.approx((3.0, 4.0, 0.0)) and end.v_m_s == (0.0, 0.0, 0.0)
    peak = max(math.hypot(*mj.sample(mj.duration_s * k / 400).v_m_s[:2]) for k in range(401))
    assert peak == pytest.approx(0.5, rel=1e-4)


def test_circle_geometry_and_tilt() -> None:
    c = Circle((1.0, 2.0, 1.5), 0.5, 0.25, 100.0, tilt_rad=math.pi / 2)  # vertical plane x-z
    for k in range(50):
        s = c.sample(2.0 * k + 0.5)
        d = (s.p_m[0] - 1.0, s.p_m[1] - 2.0, s.p_m[2] - 1.5)
        assert math.sqrt(sum(x * x for x in d)) == pytest.approx(0.5)
        assert d[1] == pytest.approx(0.0, abs=1e-12)
        assert math.sqrt(sum(x * x for x in s.a_m_s2)) == pytest.approx(0.5 * 0.25**2)


def test_circle_spec_enters_at_nearest_point() -> None:
    traj = build(CircleSpec((0.6, -0.3, 2.0), 1.0, 0.1, 30.0), Setpoint(p_m=(1.0, -1.0, 2.0)))
    assert isinstance(traj, Sequence)
    approach = traj.legs[0]
    entry = approach.sample(approach.duration_s).p_m
    d = (1.0 - 0.6, -1.0 + 0.3)
    n = math.hypot(*d)
    assert entry[0] == pytest.approx(0.6 + d[0] / n) and entry[1] == pytest.approx(-0.3 + d[1] / n)


def test_thesis_sequence_visits_the_points_of_11_1() -> None:
    traj = thesis_sequence(Setpoint(p_m=(0.0, 0.0, 2.0)), leg_s=30.0, smooth=False)
    assert traj.sample(15.0).p_m == (0.0, 0.0, 2.0)
    assert traj.sample(45.0).p_m == (0.0, 1.0, 2.0)
    assert traj.sample(75.0).p_m == (1.0, -1.0, 2.0)
    on_circle = traj.sample(105.0).p_m
    assert math.hypot(on_circle[0] - 0.6, on_circle[1] + 0.3) == pytest.approx(1.0)
    assert traj.sample(135.0).p_m == (0.0, 0.0, 2.0)
    assert traj.sample(1e4).p_m == (0.0, 0.0, 2.0)
    smooth = build(ThesisSequenceSpec(), Setpoint(p_m=(0.0, 0.0, 2.0)))
    assert smooth.max_accel_m_s2() < 1.0


def test_geofence_refusal_names_axis_and_numbers() -> None:
    fence = Geofence((-2.0, -2.0, -0.1), (2.0, 2.0, 2.5))
    check_trajectory(build(GotoSpec((1.0, 1.0, 2.0)), START), fence, 5.0)
    with pytest.raises(TrajectoryError, match=r"geofence on z.*2\.500"):
        check_trajectory(build(GotoSpec((0.0, 0.0, 3.0)), START), fence, 5.0)
    with pytest.raises(TrajectoryError, match="geofence on x"):
        check_trajectory(build(CircleSpec((1.5, 0.0, 1.0), 1.0, 0.1, 10.0), START), fence, 5.0)


def test_4_2_36_refusal() -> None:
    gains = FlightGains()
    limit = max_reference_acceleration(gains)
    # the tighter of [4.2.36] (3 ub~ = 4.5) and the delta-hat box (sqrt(3) (ub~ + 3) = 7.79), end of ch. 5
    assert limit == pytest.approx(9.81 - math.sqrt(3.0) * (0.5 + 0.5 * 0.5 + 1.5 * 0.5 + 3.0))
    fast = Circle((0.0, 0.0, 1.5), 1.0, math.sqrt(limit) * 1.01, 10.0)  # r w^2 just above the limit
    with pytest.raises(TrajectoryError, match=r"\(4\.2\.36\)"):
        check_trajectory(fast, Geofence((-3.0, -3.0, 0.0), (3.0, 3.0, 3.0)), limit)
    with pytest.raises(GainError, match="5.1-box"):
        check_reference(gains, ControllerConfig(), fast.max_accel_m_s2())
    slow = Circle((0.0, 0.0, 1.5), 1.0, math.sqrt(limit) * 0.99, 10.0)
    check_trajectory(slow, Geofence((-3.0, -3.0, 0.0), (3.0, 3.0, 3.0)), limit)
    check_reference(gains, ControllerConfig(), slow.max_accel_m_s2())


def test_bad_requests_are_refused() -> None:
    with pytest.raises(TrajectoryError, match="finite"):
        build(GotoSpec((math.nan, 0.0, 1.0)), START)
    with pytest.raises(TrajectoryError, match="speed"):
        build(GotoSpec((1.0, 0.0, 1.0), speed_m_s=-1.0), START)
    with pytest.raises(TrajectoryError, match="radius"):
        build(CircleSpec((0.0, 0.0, 1.0), 0.0, 0.1, 10.0), START)
    with pytest.raises(TrajectoryError, match="never ends"):
        build(SequenceSpec((HoldSpec(), GotoSpec((1.0, 0.0, 1.0)))), START)


def test_sequence_spec_chains_legs_from_each_end() -> None:
    traj = build(SequenceSpec((GotoSpec((1.0, 0.0, 1.0), duration_s=2.0), HoldSpec(hold_s=1.0),
                               GotoSpec((1.0, 1.0, 1.0), duration_s=2.0))), Setpoint(p_m=(0.0, 0.0, 1.0)))
    assert traj.duration_s == pytest.approx(5.0)
    assert traj.sample(2.5).p_m == pytest.approx((1.0, 0.0, 1.0))
    assert traj.sample(5.0).p_m == pytest.approx((1.0, 1.0, 1.0))


def test_planner_text() -> None:
    text = """
    # the old GUI planner
    0: takeoff 1.5
    10: goto 1 0 1.5
    20: circle 0 0 1.5 1 0.2
    40: goto 0 0 1.5
    50: land
    """
    legs = parse_planner(text)
    traj = build(PlannerTextSpec(text), Setpoint(p_m=(0.0, 0.0, 0.1)))
    assert isinstance(legs[0], TakeoffSpec)
    assert traj.sample(9.9).p_m == pytest.approx((0.0, 0.0, 1.5))
    assert traj.sample(19.9).p_m == pytest.approx((1.0, 0.0, 1.5))
    assert traj.sample(1e5).p_m[2] < 0.1  # landed at the end
    for bad, msg in (("5 goto 1 2 3", "time: command"), ("0: goto 1 2", "takes 3"), ("0: fly", "unknown"),
                     ("3: hold\n1: hold", "increase"), ("0: land\n5: hold", "last"), ("0: circle 0 0 1 1 0.1",
                                                                                     "last command")):
        with pytest.raises(TrajectoryError, match=msg):
            parse_planner(bad)


def test_hold_is_constant() -> None:
    h = Hold((1.0, 2.0, 3.0), 0.5)
    assert h.sample(123.0) == Setpoint(p_m=(1.0, 2.0, 3.0), yaw_rad=0.5)
    assert h.max_accel_m_s2() == 0.0 and math.isinf(h.duration_s)


def test_land_goes_on_below_the_take_off_height_to_the_floor_or_the_press_depth() -> None:
    """The second leg: to min(floor, take-off height - press) - below, from rest at the first leg's end."""
    from_table = land(Setpoint(p_m=(0.1, 0.2, 1.2)), ground_z_m=0.55, floor_z_m=0.0, press_m=0.2)
    assert isinstance(from_table, Sequence) and len(from_table.legs) == 3
    first = from_table.legs[0]
    assert first.sample(first.duration_s).p_m == pytest.approx((0.1, 0.2, 0.50))
    assert first.sample(first.duration_s).v_m_s == pytest.approx((0.0, 0.0, 0.0))
    assert from_table.sample(1e4).p_m == pytest.approx((0.1, 0.2, -0.05))  # the floor, 5 cm below
    from_floor = land(Setpoint(p_m=(0.0, 0.0, 1.0)), ground_z_m=0.1, floor_z_m=0.0, press_m=0.2)
    assert from_floor.sample(1e4).p_m[2] == pytest.approx(-0.15)  # the press depth is lower than the floor here
    assert land(Setpoint(p_m=(0.0, 0.0, 1.0)), ground_z_m=0.1).sample(1e4).p_m[2] == pytest.approx(0.05)
    with pytest.raises(TrajectoryError):
        land(Setpoint(p_m=(0.0, 0.0, 1.0)), ground_z_m=0.1, floor_z_m=math.nan)
    with pytest.raises(TrajectoryError):
        land(Setpoint(p_m=(0.0, 0.0, 1.0)), ground_z_m=0.1, press_m=-0.1)


@pytest.mark.parametrize("v0", [0.0, 0.1, 0.3, 0.8, 1.2, 1.3, 2.0])
def test_brake_to_rest_reaches_the_target_without_reversing(v0: float) -> None:
    """The late lift-off's climb (``ControlLoop._plan_climb``): from the CoM rising at v0 to rest at the altitude,
    its start state exact, monotone (never above the target), ending at rest."""
    b = Brake.to_rest((0.0, 0.0, 0.2), (0.0, 0.0, v0), (0.0, 0.0, 1.0), 0.5)
    s0 = b.sample(0.0)
    assert s0.p_m[2] == pytest.approx(0.2) and s0.v_m_s[2] == pytest.approx(v0) and s0.a_m_s2[2] == pytest.approx(0.0)
    zs = [b.sample(b.duration_s * k / 400).p_m[2] for k in range(401)]
    assert all(z2 >= z1 - 1e-12 for z1, z2 in zip(zs, zs[1:], strict=False)) and max(zs) <= 1.0 + 1e-12
    end = b.sample(b.duration_s)
    assert end.p_m[2] == 1.0 and end.v_m_s == (0.0, 0.0, 0.0)
    if v0 > 0.5 * 15.0 / 8.0:  # faster than the pace allows: braking, peak deceleration 1.5 v0 / T
        assert b.max_accel_m_s2() == pytest.approx(1.5 * v0 / b.duration_s, rel=0.01)
