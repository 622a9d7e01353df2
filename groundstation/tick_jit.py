"""The numeric core of the estimator and the pose guard compiled with numba: the same arithmetic as the pure-Python
reference.

Issue 4 budgets the tick (estimate + controller + command encode + send) at 100 us. In CPython most of it is
interpretive overhead, and in the running runtime the caches are cold at every tick (the event loop serves the
REST clients, the telemetry and the recorder between two ticks), so every bytecode, attribute look-up and small
object counts several times its tight-loop cost. The kernels here run the identical floating-point operations,
in the same order, as one compiled call each (numba ``njit``, no fastmath: no reassociation, no fused
multiply-add; sqrt is IEEE, sin and cos are the C library's, as CPython's ``math``), so they give bit-identical
results (tests/test_tick_jit.py checks that over random states reaching every branch):

* ``JitMedianDifferenceEstimator``: ``estimator.MedianDifferenceEstimator.update`` for the usual pose in
  ``_estimate``;
* ``JitPoseGuard``: ``pose_guard.PoseGuard.check`` for the usual airborne pose in ``_pose_clearly_ok``.

(The flight controller's step and the RC-override encode are one plain function each, compiled where numba is
installed: ``controllers.flight.flight_step`` and ``link.backends.rc_encode``, see ``controllers.jit``.)

Each subclass runs the reference itself wherever the kernel does not cover a case (errors and their messages,
restarts, a pose at a limit where CPython's ``math.hypot``, which is not the C library's, decides): the kernels
cover the steady flight, the reference everything else. They are built by ``estimator.make_estimator`` and
``make_pose_guard``.

Calls: the kernels are compiled for one signature when the first object is built (``cache=True``: loaded from
the on-disk cache in later processes; numba's import and the load ~1 s, the first compile on a machine a few
seconds), not on the first tick of a run, and called through that compiled specialisation's entry point,
which skips the dispatcher's per-call type resolution (about half of a cold call's cost). Arguments of
other types than the signature's (a list where a tuple is expected) raise ``TypeError`` in the entry point;
the wrapper then runs the reference.

``jit_available()`` is False without numba or with ``GS_NO_JIT`` set (then the factories return the
references: the same results, slower).
"""

from __future__ import annotations

import math
import os
from typing import Any

from groundstation.estimator import MedianDifferenceEstimator, VehicleEstimate, _make_estimate
from groundstation.messages import MocapPose
from groundstation.pose_guard import PoseGuard, PoseGuardConfig, PoseVerdict, Quat, Vec3

try:  # numba is a declared dependency; the pure-Python reference is the fallback (identical results)
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _numba = None

_OK = PoseVerdict.OK


def jit_available() -> bool:
    """numba imports and ``GS_NO_JIT`` is not set."""
    return _numba is not None and not os.environ.get("GS_NO_JIT")


def _njit(fn: Any) -> Any:
    """numba.njit (lazy: compiled for a signature by ``_entry``), cached on disk; identity without numba."""
    if _numba is None:
        return fn
    return _numba.njit(cache=True, fastmath=False, error_model="python")(fn)


# ----------------------------------------------------------------------------------------------- estimator
def _median3_push(a: Any, b: Any, n: int, c: Any) -> Any:
    """``estimator._Median3.push`` on its state (a, b, n): (median, new a, new b, new n)."""
    if n >= 2:
        m = (_med3_jit(a[0], b[0], c[0]), _med3_jit(a[1], b[1], c[1]), _med3_jit(a[2], b[2], c[2]))
        return m, b, c, n
    if n == 1:
        return (0.5 * (b[0] + c[0]), 0.5 * (b[1] + c[1]), 0.5 * (b[2] + c[2])), b, c, 2
    return c, b, c, 1


def _med3(a: float, b: float, c: float) -> float:
    """``estimator._med3``."""
    if a > b:
        a, b = b, a
    if c <= a:
        return a
    return b if c >= b else c


_med3_jit = _njit(_med3)
_median3_push_jit = _njit(_median3_push)


def _estimate(t: float, p: Any, qm: Any, t_prev: float, max_gap_s: float, p_prev: Any, va: Any, vb: Any, vn: int,
              q_prev: Any, wa: Any, wb: Any, wn: int) -> Any:
    """``MedianDifferenceEstimator.update`` for a tracked pose after a previous one, operation for operation.

    Returns (status, t, v, R, q, omega, omega_b, the velocity median's (a, b, n), the rate median's (a, b, n)):
    status 0 a valid estimate, 1 a non-finite pose or dt <= 0 or a gap (nothing computed: the caller runs the
    reference, which handles them)."""
    z3 = (0.0, 0.0, 0.0)
    fail = (1, 0.0, z3, (z3, z3, z3), (0.0, 0.0, 0.0, 0.0), z3, z3, z3, z3, 0, z3, z3, 0)
    if not (math.isfinite(t) and math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2])
            and math.isfinite(qm[0]) and math.isfinite(qm[1]) and math.isfinite(qm[2]) and math.isfinite(qm[3])):
        return fail
    dt = t - t_prev
    if dt <= 0.0 or dt > max_gap_s:
        return fail
    w, x, y, z = qm
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    R = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
         (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
         (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
    inv = 1.0 / dt
    v, va, vb, vn = _median3_push_jit(va, vb, vn, ((p[0] - p_prev[0]) * inv, (p[1] - p_prev[1]) * inv,
                                                   (p[2] - p_prev[2]) * inv))
    # ``estimator.body_rate_from_quats(q_prev, q, dt)``
    aw, ax, ay, az = q_prev[0], -q_prev[1], -q_prev[2], -q_prev[3]
    qw = aw * w - ax * x - ay * y - az * z
    qx = aw * x + ax * w + ay * z - az * y
    qy = aw * y - ax * z + ay * w + az * x
    qz = aw * z + ax * y - ay * x + az * w
    if qw < 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    s = math.sqrt(qx * qx + qy * qy + qz * qz)
    k = 2.0 / dt if s < 1e-9 else 2.0 * math.atan2(s, qw) / (s * dt)
    wbv, wa, wb, wn = _median3_push_jit(wa, wb, wn, (qx * k, qy * k, qz * k))
    bx, by, bz = wbv
    (r11, r12, r13), (r21, r22, r23), (r31, r32, r33) = R
    omega = (r11 * bx + r12 * by + r13 * bz, r21 * bx + r22 * by + r23 * bz, r31 * bx + r32 * by + r33 * bz)
    return (0, t, v, R, (w, x, y, z), omega, wbv, va, vb, vn, wa, wb, wn)


_estimate_jit = _njit(_estimate)
_est_entry: Any = None


def _est_kernel() -> Any:
    global _est_entry
    if _est_entry is None:
        from numba import types as nt

        f, i = nt.float64, nt.int64
        v3 = nt.UniTuple(f, 3)
        sig = (f, v3, nt.UniTuple(f, 4), f, f, v3, v3, v3, i, nt.UniTuple(f, 4), v3, v3, i)
        _estimate_jit.compile(sig)
        _est_entry = _estimate_jit.overloads[sig].entry_point
    return _est_entry


class JitMedianDifferenceEstimator(MedianDifferenceEstimator):
    """``MedianDifferenceEstimator`` whose steady-state ``update`` (a tracked, finite pose after a previous one,
    0 < dt <= max_gap_s) is the kernel ``_estimate``; everything else runs the reference."""

    def __init__(self, max_gap_s: float = 0.25) -> None:
        super().__init__(max_gap_s)
        self._kernel = _est_kernel()

    def update(self, pose: MocapPose) -> VehicleEstimate:
        t_prev, p_prev, att = self._t, self._p, self._att
        q_prev = att._q
        if t_prev is None or p_prev is None or q_prev is None or not pose.tracked:
            return super().update(pose)
        vm, wm = self._med, att._med
        try:
            r = self._kernel(pose.t_mocap_s, pose.p_m, pose.q_wxyz, t_prev, self.max_gap_s, p_prev, vm._a, vm._b,
                             vm._n, q_prev, wm._a, wm._b, wm._n)
        except TypeError:  # not the compiled signature's types: the reference
            return super().update(pose)
        if r[0]:
            return super().update(pose)
        _, t, v, R, q, omega, wb, vm._a, vm._b, vm._n, wm._a, wm._b, wm._n = r
        self._t, self._p, att._q = t, pose.p_m, q
        self._last = last = _make_estimate(t, pose.p_m, v, R, q, omega, wb, True)
        return last


# ----------------------------------------------------------------------------------------------- pose guard
def _pose_clearly_ok(t_s: float, p: Any, q: Any, t_last: float, p0: Any, v0: Any, q0: Any, c: Any) -> Any:
    """``PoseGuard.check``'s gates for an airborne pose after the last accepted one (t_s > t_last), with the same
    prediction, bound and angle arithmetic. (True, new velocity) when the pose is inside both gates by a margin
    (the position's squared distance below (1 - 1e-9) of the squared bound: the reference's 3-argument ``hypot``
    is CPython's own, not the C library's, so the comparison is made where no last-bit difference can change
    it); else (False, ...): the caller runs the reference, which decides and reports."""
    gate_m, a_max, gate_rad, w_max = c
    dt = t_s - t_last
    ex = p[0] - (p0[0] + v0[0] * dt)
    ey = p[1] - (p0[1] + v0[1] * dt)
    ez = p[2] - (p0[2] + v0[2] * dt)
    lim = gate_m + 0.5 * a_max * dt * dt
    d = abs(q[0] * q0[0] + q[1] * q0[1] + q[2] * q0[2] + q[3] * q0[3])
    ang = 2.0 * math.acos(d if d < 1.0 else 1.0)
    lim_ang = gate_rad + w_max * dt
    if not (ex * ex + ey * ey + ez * ez < lim * lim * (1.0 - 1e-9)) or ang > lim_ang or not ang == ang:
        return False, (0.0, 0.0, 0.0)
    return True, ((p[0] - p0[0]) / dt, (p[1] - p0[1]) / dt, (p[2] - p0[2]) / dt)


_pose_clearly_ok_jit = _njit(_pose_clearly_ok)
_pose_entry: Any = None


def _pose_kernel() -> Any:
    global _pose_entry
    if _pose_entry is None:
        from numba import types as nt

        f = nt.float64
        v3, q4 = nt.UniTuple(f, 3), nt.UniTuple(f, 4)
        sig = (f, v3, q4, f, v3, v3, q4, q4)
        _pose_clearly_ok_jit.compile(sig)
        _pose_entry = _pose_clearly_ok_jit.overloads[sig].entry_point
    return _pose_entry


class JitPoseGuard(PoseGuard):
    """``PoseGuard`` whose usual airborne check (a new pose, after the last accepted one, clearly inside the
    gates) is the kernel ``_pose_clearly_ok``; every other case (on the ground, latched, old, repeated, near or
    past a gate) runs the reference."""

    def __init__(self, config: PoseGuardConfig | None = None) -> None:
        super().__init__(config)
        c = self.cfg
        self._kc = (float(c.gate_m), float(c.accel_max_m_s2), float(c.gate_rad), float(c.omega_max_rad_s))
        self._kernel = _pose_kernel()

    def check(self, t_s: float, p_m: Vec3, q_wxyz: Quat, airborne: bool) -> PoseVerdict:
        t_last = self._t
        if not airborne or self.latched or t_last is None or not t_s > t_last:
            return super().check(t_s, p_m, q_wxyz, airborne)
        raw = (p_m, q_wxyz)
        if raw == self._raw:  # the frozen-pose bookkeeping: the reference
            return super().check(t_s, p_m, q_wxyz, airborne)
        try:
            ok, v = self._kernel(t_s, p_m, q_wxyz, t_last, self._p, self._v, self._q, self._kc)
        except TypeError:  # not the compiled signature's types: the reference
            return super().check(t_s, p_m, q_wxyz, airborne)
        if not ok:
            return super().check(t_s, p_m, q_wxyz, airborne)
        self._raw, self._same_since = raw, t_s
        self._v, self._t, self._p, self._q = v, t_s, p_m, q_wxyz
        return _OK


def make_pose_guard(config: PoseGuardConfig | None = None) -> PoseGuard:
    """The compiled pose guard when ``jit_available()``, else the reference (identical verdicts and state)."""
    return JitPoseGuard(config) if jit_available() else PoseGuard(config)
