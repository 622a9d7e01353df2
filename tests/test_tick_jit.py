"""The compiled tick kernels (groundstation/tick_jit.py: estimator, pose guard) against their pure-Python
references, bit for bit (the flight controller and the RC encode are one function each: tests/test_jit_both_ways.py).
"""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation import tick_jit
from groundstation.estimator import MedianDifferenceEstimator, make_estimator
from groundstation.messages import MocapPose
from groundstation.pose_guard import PoseGuard

pytestmark = pytest.mark.skipif(not tick_jit.jit_available(), reason="numba not available (or GS_NO_JIT set)")


# ------------------------------------------------------------------------------------------ estimator
def _poses(rng: random.Random, n: int) -> list[MocapPose]:
    """A wobbling flight sampled at a jittery rate, with duplicates, reorders, gaps, untracked and NaN poses."""
    out, t = [], 10.0
    for k in range(n):
        r = rng.random()
        t += 0.005 if r < 0.6 else (rng.uniform(0.0, 0.02) if r < 0.8 else rng.choice((0.0, -0.003, 0.3, 1e-7)))
        p = (math.sin(t) + rng.gauss(0, 1e-3), math.cos(2 * t), 1.0 + 0.1 * math.sin(3 * t))
        q = (math.cos(0.5 * t), 0.1 * math.sin(t), rng.gauss(0, 0.05), math.sin(0.5 * t) * rng.choice((1.0, -1.0)))
        if rng.random() < 0.1:
            q = tuple(-c for c in q)  # the same rotation, the other hemisphere
        tracked = rng.random() > 0.05
        if rng.random() < 0.03:
            p = (math.nan, p[1], p[2]) if rng.random() < 0.5 else p
            q = (q[0], math.inf, q[2], q[3]) if rng.random() < 0.5 else q
        out.append(MocapPose(1, "vehicle", k, t if rng.random() > 0.01 else math.nan, t, p, q, tracked))
    return out


def _estimate_all(est: MedianDifferenceEstimator, poses: list[MocapPose]) -> list[str]:
    out = []
    for k, pose in enumerate(poses):
        out.append(repr(est.update(pose)))
        if k % 97 == 96:
            est.reset()
    out.append(repr(est.ignored))
    return out


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_estimator_kernel_is_the_reference_bit_for_bit(seed: int) -> None:
    poses = _poses(random.Random(seed), 300)
    max_gap = random.Random(seed).choice((0.25, 0.01))
    jit = tick_jit.JitMedianDifferenceEstimator(max_gap)
    assert _estimate_all(jit, poses) == _estimate_all(MedianDifferenceEstimator(max_gap), poses)


def test_the_runtime_estimator_is_the_compiled_one_unless_disabled(monkeypatch: pytest.MonkeyPatch) -> None:
    assert type(make_estimator()) is tick_jit.JitMedianDifferenceEstimator
    monkeypatch.setenv("GS_NO_JIT", "1")
    assert type(make_estimator()) is MedianDifferenceEstimator


# ------------------------------------------------------------------------------------------ pose guard
def _guard_stream(rng: random.Random, n: int) -> list[tuple[float, tuple[float, ...], tuple[float, ...], bool]]:
    """Flight poses at a jittery rate with noise, repeats (frozen), old frames, jumps (position, attitude, both
    near the gates), NaN, and take-off/landing (airborne toggles)."""
    out, t, airborne = [], 5.0, True
    p, q = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)
    hold = 0
    for _ in range(n):
        r = rng.random()
        t_k = t + rng.choice((0.005, 0.01, rng.uniform(0, 0.05)))
        if r < 0.03:
            t_k = t - rng.uniform(0, 0.5)  # old
        elif r < 0.06:
            t_k = t  # same time
        if r > 0.97:
            airborne = not airborne
        kind = rng.random()
        if hold > 0 or kind < 0.1:
            if hold == 0:
                hold = rng.randint(1, 40)  # repeated poses, frozen once they last > 0.1 s
            hold -= 1
            pn, qn, kind = p, q, 0.0
        elif kind < 0.12:
            dist = rng.choice((0.15, 0.1500001, 0.14999999, 0.5, 3.0))  # at, just past, just inside, far
            pn, qn = (p[0] + dist, p[1], p[2]), q
        elif kind < 0.14:
            a = rng.choice((0.35, 0.7, 0.349999))
            qn = (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0)
            pn = p
        elif kind < 0.22:
            pn, qn = (math.nan, p[1], p[2]), (q[0], q[1], math.nan, q[3])
        else:
            pn = (p[0] + rng.gauss(0, 0.002), p[1] + rng.gauss(0, 0.002), p[2] + rng.gauss(0, 0.002))
            w = rng.gauss(0, 0.01)
            qn = (q[0] - w * q[1], q[1] + w * q[0], q[2], q[3])
            qn = tuple(c / math.sqrt(sum(x * x for x in qn)) for c in qn)  # type: ignore[assignment]
        out.append((t_k, pn, qn, airborne))
        if kind >= 0.22:
            t, p, q = max(t, t_k), pn, qn  # type: ignore[assignment]
        elif kind == 0.0:
            t = max(t, t_k)
    return out


def _guard_all(guard: PoseGuard, stream: list[tuple[float, tuple[float, ...], tuple[float, ...], bool]]) -> list[str]:
    out = []
    for t, p, q, airborne in stream:
        out.append(repr(guard.check(t, p, q, airborne)))  # type: ignore[arg-type]
        out.append(repr((guard._t, guard._p, guard._q, guard._v, guard._same_since, guard._raw, guard.latched,
                         guard.last_reason, guard.rejected)))
    return out


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_pose_guard_kernel_is_the_reference_bit_for_bit(seed: int) -> None:
    stream = _guard_stream(random.Random(seed), 200)
    assert _guard_all(tick_jit.JitPoseGuard(), stream) == _guard_all(PoseGuard(), stream)


def test_without_jit_the_pose_guard_is_the_reference(monkeypatch: pytest.MonkeyPatch) -> None:
    assert type(tick_jit.make_pose_guard()) is tick_jit.JitPoseGuard
    monkeypatch.setenv("GS_NO_JIT", "1")
    assert type(tick_jit.make_pose_guard()) is PoseGuard
