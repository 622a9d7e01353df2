"""The estimator's and the pose guard's one function each (``estimator._estimate``, ``pose_guard._gate``),
compiled by numba and run by CPython (``GS_NO_JIT``), give the same results bit for bit (compared by ``repr``:
NaN, -0.0 and every field of the memory count) over random streams reaching every branch: duplicates, reorders,
gaps, restarts, untracked and NaN poses; repeats (frozen), old frames, outliers and jumps near the gates, take-off
and landing."""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from typing import TypeVar

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.jit import NO_JIT_ENV, numba_installed
from groundstation.estimator import ESTIMATE_KERNEL, MedianDifferenceEstimator, _estimate, make_estimator
from groundstation.messages import MocapPose
from groundstation.pose_guard import GATE_KERNEL, PoseGuard, _gate

T = TypeVar("T")
pytestmark = pytest.mark.skipif(not numba_installed(), reason="numba not installed: only the CPython way exists")


def _both(make: Callable[[], T]) -> tuple[T, T]:
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv(NO_JIT_ENV, raising=False)
        compiled = make()
        mp.setenv(NO_JIT_ENV, "1")
        plain = make()
    return compiled, plain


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
def test_estimator_compiled_is_cpython_bit_for_bit(seed: int) -> None:
    poses = _poses(random.Random(seed), 300)
    max_gap = random.Random(seed).choice((0.25, 0.01))
    compiled, plain = _both(lambda: MedianDifferenceEstimator(max_gap))
    assert compiled._step is not _estimate and plain._step is _estimate
    assert _estimate_all(compiled, poses) == _estimate_all(plain, poses)


def test_estimator_other_argument_types_run_the_same_function_in_cpython() -> None:
    """Lists and ints where the compiled signature has float tuples: ``_estimate`` itself, the same estimates."""
    compiled, plain = _both(MedianDifferenceEstimator)
    for k in range(5):
        p = [0.01 * k, 0, 1]
        poses = (MocapPose(1, "v", k, 0.01 * k, 0.01 * k, p, (1, 0, 0, 0)),  # type: ignore[arg-type]
                 MocapPose(1, "v", k, 0.01 * k, 0.01 * k, tuple(float(c) for c in p), (1.0, 0.0, 0.0, 0.0)))
        a, b = compiled.update(poses[0]), plain.update(poses[1])
        assert repr((a.v_m_s, a.R_wb, a.q_wxyz, a.omega_rad_s, a.valid)) == \
            repr((b.v_m_s, b.R_wb, b.q_wxyz, b.omega_rad_s, b.valid))
    assert a.valid


def test_the_runtime_estimator_compiles_unless_disabled(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(NO_JIT_ENV, raising=False)
    est = make_estimator()
    assert isinstance(est, MedianDifferenceEstimator) and est._step is ESTIMATE_KERNEL.entry()
    assert est._step is not _estimate
    monkeypatch.setenv(NO_JIT_ENV, "1")
    est = make_estimator()
    assert isinstance(est, MedianDifferenceEstimator) and est._step is _estimate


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
                         guard.last_reason, guard.rejected, guard._n_out, guard._moved_in_air)))
    return out



@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_pose_guard_compiled_is_cpython_bit_for_bit(seed: int) -> None:
    stream = _guard_stream(random.Random(seed), 200)
    compiled, plain = _both(PoseGuard)
    assert compiled._gate is not _gate and plain._gate is _gate
    assert _guard_all(compiled, stream) == _guard_all(plain, stream)


def test_the_pose_guard_compiles_unless_disabled(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(NO_JIT_ENV, raising=False)
    assert PoseGuard()._gate is GATE_KERNEL.entry() is not _gate
    monkeypatch.setenv(NO_JIT_ENV, "1")
    assert PoseGuard()._gate is _gate


def test_no_import_circle_and_the_mocap_receiver_does_not_import_the_tick() -> None:
    """Issue 17: estimator <-> tick_jit was a circle; nothing in mocap/ or controllers/ may import the tick; and
    importing the estimator, the pose guard or a mocap source loads no numba (the server's process)."""
    import subprocess
    import sys

    code = ("import sys, groundstation.estimator, groundstation.pose_guard, groundstation.mocap.udp, "
            "groundstation.mocap.factory, groundstation.mocap.checks, controllers.jit, controllers.flight; "
            "print(sorted(m for m in ('groundstation.tick_jit', 'numba') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
