"""The per-tick paths of controllers/ against their plain forms: ``Sequence.sample`` (no starts list) against the
starts-and-bisect lookup it replaced, and ``com_from_vehicle`` against ``com_flight_state`` and the
formula p = p_q + R c_b, v = v_q + omega x (R c_b) [10.2.2]."""

from __future__ import annotations

import bisect
import math
import random

import pytest

from controllers.com import com_flight_state, com_from_vehicle, com_offset_b
from controllers.geometry import R_from_quat_wxyz
from controllers.trajectory import Circle, Hold, MinJerk, Sequence, Trajectory
from controllers.types import ArmGeometry, FixedBar, RobotModel, Setpoint


def bisect_sample(seq: Sequence, t_s: float) -> Setpoint:
    """The leg lookup as it was: the list of start times and ``bisect_right``."""
    starts = [0.0]
    for leg in seq.legs[:-1]:
        starts.append(starts[-1] + leg.duration_s)
    k = max(0, bisect.bisect_right(starts, t_s) - 1)
    return seq.legs[k].sample(t_s - starts[k])


def _random_leg(rng: random.Random, last: bool) -> Trajectory:
    p0 = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.5, 2))
    p1 = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.5, 2))
    kind = rng.randrange(3)
    if kind == 0:
        return Hold(p0, rng.uniform(-3, 3), math.inf if last and rng.random() < 0.5 else rng.choice((0.0, 0.7, 2.5)))
    if kind == 1:
        return MinJerk(p0, p1, rng.choice((0.3, 1.0, 3.7)), rng.uniform(-3, 3), rng.uniform(-3, 3))
    return Circle(p0, rng.uniform(0.2, 1.0), rng.uniform(-1, 1), rng.choice((0.0, 1.3, 6.0)), rng.uniform(-1, 1))


@pytest.mark.parametrize("seed", range(20))
def test_sequence_sample_equals_the_bisect_lookup(seed: int) -> None:
    rng = random.Random(seed)
    n = rng.randint(1, 6)
    seq = Sequence(tuple(_random_leg(rng, i == n - 1) for i in range(n)))
    starts = [0.0]
    for leg in seq.legs[:-1]:
        starts.append(starts[-1] + leg.duration_s)
    times = [rng.uniform(-2.0, starts[-1] + 5.0) for _ in range(200)]
    times += starts + [math.nextafter(s, -math.inf) for s in starts] + [-0.0, 0.0, 1e9, -1e9, math.inf, -math.inf]
    for t in times:
        assert seq.sample(t) == bisect_sample(seq, t), t
    nan_got, nan_want = seq.sample(math.nan), bisect_sample(seq, math.nan)  # NaN time: the last leg, both ways
    assert repr(nan_got) == repr(nan_want)


@pytest.mark.parametrize("seed", range(5))
def test_com_from_vehicle_is_the_com_flight_state_and_the_formula(seed: int) -> None:
    rng = random.Random(seed)
    models = [RobotModel(), RobotModel(arm=ArmGeometry(), arm_angle_rad=rng.uniform(0, math.pi), m_load_kg=0.2),
              RobotModel(bar=FixedBar()), RobotModel(arm=ArmGeometry(), bar=FixedBar(), oblivious=True)]
    for _ in range(100):
        R = R_from_quat_wxyz(tuple(rng.gauss(0, 1) for _ in range(4)))  # type: ignore[arg-type]
        p = (rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(1, 1))
        v = (rng.gauss(0, 1), rng.gauss(0, 1), rng.gauss(0, 1))
        w = (rng.gauss(0, 2), rng.gauss(0, 2), rng.gauss(0, 2))
        for model in models:
            pc, vc = com_from_vehicle(p, v, R, w, model)
            st = com_flight_state(p, v, R, w, model)
            assert (st.p_m, st.v_m_s, st.R_wb) == (pc, vc, R)
            c = (0.0, 0.0, 0.0) if model.oblivious else com_offset_b(model)
            rc = tuple(sum(R[i][j] * c[j] for j in range(3)) for i in range(3))
            want_v = (v[0] + w[1] * rc[2] - w[2] * rc[1], v[1] + w[2] * rc[0] - w[0] * rc[2],
                      v[2] + w[0] * rc[1] - w[1] * rc[0])
            assert pc == pytest.approx(tuple(p[i] + rc[i] for i in range(3)), abs=1e-12)
            assert vc == pytest.approx(want_v, abs=1e-12)
