"""``MedianDifferenceEstimator.update`` (written out in one function for the per-frame path) against the generic
``_Base.update`` with the thesis's backward difference + 3-sample median ``_translate``: bit-for-bit equal
estimates on random streams with noise, fast rotations, sign flips, duplicates, reordered samples, gaps longer
than ``max_gap_s``, untracked and non-finite poses, and resets."""

from __future__ import annotations

import math
import random

import pytest
from jit_modes import jit_mode  # noqa: F401  (every test both ways: compiled and CPython)

from controllers.types import Vec3
from groundstation.estimator import MedianDifferenceEstimator, VehicleEstimate, _Base, _Median3
from groundstation.messages import MocapPose


class ReferenceMedianEstimator(_Base):
    """The generic form: ``_Base.update`` + the backward difference and its median."""

    def __init__(self, max_gap_s: float = 0.25) -> None:
        super().__init__(max_gap_s)
        self._p: Vec3 | None = None
        self._med = _Median3()

    def _reset_translation(self) -> None:
        self._p = None
        self._med = _Median3()

    def _translate(self, p: Vec3, dt_s: float | None) -> tuple[Vec3, Vec3] | None:
        prev, self._p = self._p, p
        if prev is None or dt_s is None:
            return None
        inv = 1.0 / dt_s
        return p, self._med.push(((p[0] - prev[0]) * inv, (p[1] - prev[1]) * inv, (p[2] - prev[2]) * inv))


def _same(a: VehicleEstimate, b: VehicleEstimate) -> bool:
    return repr(a) == repr(b)  # NaN-aware, bit-for-bit (repr round-trips floats)


def _stream(rng: random.Random, n: int) -> list[MocapPose | None]:
    """Poses (None: call reset()) with every kind of bad sample mixed in."""
    out: list[MocapPose | None] = []
    t = 0.0
    for k in range(n):
        r = rng.random()
        if r < 0.02:
            out.append(None)
            continue
        if r < 0.05:
            dt = -rng.uniform(0, 0.02)  # reordered
        elif r < 0.08:
            dt = 0.0  # duplicate time
        elif r < 0.10:
            dt = rng.uniform(0.3, 1.0)  # gap beyond max_gap_s
        else:
            dt = rng.choice((0.005, 0.01, 1 / 120)) * rng.uniform(0.8, 1.2)
        t += dt
        a = rng.uniform(-4, 4) * t
        q = (math.cos(a / 2), math.sin(a / 2) * 0.6, -math.sin(a / 2) * 0.8, 0.0)
        if rng.random() < 0.3:
            q = (-q[0], -q[1], -q[2], -q[3])  # the same rotation
        q = (q[0] * 1.01, q[1] * 1.01, q[2] * 1.01, q[3] * 1.01)  # not unit: normalised
        p = (math.sin(t) + rng.gauss(0, 1e-3), math.cos(2 * t), 1.0 + 0.1 * t)
        tracked = rng.random() > 0.04
        if rng.random() < 0.03:
            p = (math.nan, p[1], p[2])
        if rng.random() < 0.02:
            q = (q[0], math.inf, q[2], q[3])
        if rng.random() < 0.01:
            t_bad = math.nan
            out.append(MocapPose(1, "v", k, t_bad, t_bad, p, q, tracked))
            continue
        out.append(MocapPose(1, "v", k, t, t, p, q, tracked))
    return out


@pytest.mark.parametrize("seed", range(12))
def test_fast_update_equals_the_generic_form(seed: int) -> None:
    rng = random.Random(seed)
    gap = rng.choice((0.25, 0.05, 1.0))
    fast, ref = MedianDifferenceEstimator(gap), ReferenceMedianEstimator(gap)
    valid = 0
    for pose in _stream(rng, 3000):
        if pose is None:
            fast.reset()
            ref.reset()
            continue
        a, b = fast.update(pose), ref.update(pose)
        assert _same(a, b), (pose, a, b)
        assert fast.ignored == ref.ignored
        valid += a.valid
    assert valid > 1000  # the stream is mostly usable: the difference path is what is compared
