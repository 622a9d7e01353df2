"""Vehicle state from mocap poses: position, velocity, attitude and angular velocity.

Two estimators behind one ``update(pose) -> VehicleEstimate`` interface, both on **mocap
timestamps** (``MocapPose.t_mocap_s``), never arrival times:

* ``MedianDifferenceEstimator`` (default, the thesis's filter, ch. 10.1): backward differences of
  position, ``d_k = (p_k - p_{k-1}) / (t_k - t_{k-1})``, filtered by a component-wise median of the
  last 3 differences.
* ``KalmanEstimator``: a constant-velocity Kalman filter per axis (state p, v; white-acceleration
  process noise). It measures better on noisy data (tests/test_estimator.py compares both).

Angular velocity, both estimators: from orientation differences, the log map of the body-frame
increment ``R_{k-1}^T R_k = exp([omega_b]x dt)``, so ``omega_b = log(R_{k-1}^T R_k) / dt`` (body FLU)
and ``omega = R_k omega_b`` (world, [2.0.4]; exact for a constant rate over the step), with the same
3-sample median on ``omega_b``.

Safe handling: an untracked or non-finite pose gives ``valid=False`` (last values held); a sample
with ``-max_gap_s <= dt <= 0`` (duplicate or reordered) is ignored; a gap longer than ``max_gap_s``, or the
capture clock going back by more than that (QTM starting a new measurement, a restarted sender), restarts the
differences from that sample (the first sample after it is ``valid=False``). Before, a clock that went back was
ignored sample after sample and the last estimate, marked valid, stood for as long as the new clock stayed
behind the old one (tests/test_mocap_clock_restart.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

from pydantic import BaseModel, ConfigDict, Field

from controllers import geometry
from controllers._fastinit import fast_constructor, fast_init
from controllers.geometry import R_from_unit_quat_wxyz, mat_vec, unit_quat
from controllers.jit import Kernel, jitable
from controllers.types import Mat3, Vec3
from groundstation.messages import MocapPose

Quat = tuple[float, float, float, float]
_NAN3: Vec3 = (math.nan, math.nan, math.nan)
_NAN_M: Mat3 = (_NAN3, _NAN3, _NAN3)


@fast_init
@dataclass(frozen=True, slots=True)
class VehicleEstimate:
    """Estimated vehicle state at mocap time ``t_s`` (world ENU, body FLU).

    ``valid`` False: not usable (no pose yet, untracked, or only one sample since a restart); the
    fields then hold the last valid values, or NaN before the first.
    """

    t_s: float  # mocap capture time, s
    p_m: Vec3  # position, world ENU, m
    v_m_s: Vec3  # velocity, world ENU, m/s
    R_wb: Mat3  # attitude, body FLU -> world ENU (rows)
    q_wxyz: Quat  # same rotation as R_wb
    omega_rad_s: Vec3  # angular velocity, world frame, rad/s
    omega_b_rad_s: Vec3  # body rates, FLU, rad/s
    valid: bool


_make_estimate = fast_constructor(VehicleEstimate, 8)  # == VehicleEstimate(*all eight fields), faster

INVALID_ESTIMATE = VehicleEstimate(math.nan, _NAN3, _NAN3, _NAN_M, (math.nan,) * 4, _NAN3, _NAN3, False)


class EstimatorKind(StrEnum):
    MEDIAN = "median"  # thesis: backward difference + 3-sample median
    KALMAN = "kalman"  # constant-velocity Kalman filter per axis


class EstimatorConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: EstimatorKind = EstimatorKind.MEDIAN
    max_gap_s: float = Field(0.25, gt=0.0, le=5.0, description="longer gaps restart the differences, s")
    kf_accel_psd: float = Field(0.3, gt=0.0, description="Kalman: white-acceleration PSD q, m^2/s^3 (tuned on "
                                "tests/test_estimator.py trajectories)")
    kf_pos_std_m: float = Field(0.001, gt=0.0, description="Kalman: mocap position noise (1 sigma), m")


class Estimator(Protocol):
    def update(self, pose: MocapPose) -> VehicleEstimate: ...
    def reset(self) -> None: ...


def make_estimator(cfg: EstimatorConfig | None = None) -> Estimator:
    """The configured estimator (the median one runs its compiled kernel where numba is, ``_estimate``)."""
    cfg = cfg or EstimatorConfig()
    if cfg.kind is EstimatorKind.KALMAN:
        return KalmanEstimator(cfg.kf_accel_psd, cfg.kf_pos_std_m, cfg.max_gap_s)
    return MedianDifferenceEstimator(cfg.max_gap_s)


# --- the equations, once: plain functions on tuples (fast in CPython), compiled into ``_estimate`` by numba -----
@jitable
def body_rate_from_quats(q_prev: Quat, q_now: Quat, dt_s: float) -> Vec3:
    """omega_b = log(R_prev^T R_now) / dt via q_rel = q_prev^* q_now (shortest way round)."""
    aw, ax, ay, az = q_prev[0], -q_prev[1], -q_prev[2], -q_prev[3]
    bw, bx, by, bz = q_now
    w = aw * bw - ax * bx - ay * by - az * bz
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    k = 2.0 / dt_s if s < 1e-9 else 2.0 * math.atan2(s, w) / (s * dt_s)
    return (x * k, y * k, z * k)


@jitable
def _med3(a: float, b: float, c: float) -> float:
    if a > b:
        a, b = b, a
    if c <= a:
        return a
    return b if c >= b else c


@jitable
def median3_push(a: Vec3, b: Vec3, n: int, c: Vec3) -> tuple[Vec3, Vec3, Vec3, int]:
    """The thesis's 3-sample component-wise median filter, one step: ``c`` pushed onto the memory (a, b, n) (the
    vector before the previous one, the previous one, vectors seen capped at 2). Returns (the median of the last 3;
    the mean of 2; ``c`` alone at first, the new a, b, n)."""
    if n >= 2:
        return (_med3(a[0], b[0], c[0]), _med3(a[1], b[1], c[1]), _med3(a[2], b[2], c[2])), b, c, n
    if n == 1:
        return (0.5 * (b[0] + c[0]), 0.5 * (b[1] + c[1]), 0.5 * (b[2] + c[2])), b, c, 2
    return c, b, c, 1


@jitable
def _pose_usable(tracked: bool, t: float, p: Vec3, q: Quat) -> bool:
    isf = math.isfinite
    return (tracked and isf(t) and isf(p[0]) and isf(p[1]) and isf(p[2])
            and isf(q[0]) and isf(q[1]) and isf(q[2]) and isf(q[3]))


DT_SEED, DT_IGNORE, DT_STEP = 0, 1, 2


@jitable
def _dt_kind(has_prev: bool, t: float, t_prev: float, max_gap_s: float) -> int:
    """``DT_SEED``: no previous sample, a gap longer than ``max_gap_s`` or the capture clock back by more (QTM's new
    measurement, a restarted sender): the differences restart from this sample; ``DT_IGNORE``: a repeated or
    reordered sample (``-max_gap_s <= dt <= 0``); ``DT_STEP``: a difference over ``0 < dt <= max_gap_s``."""
    if not has_prev:
        return DT_SEED
    dt = t - t_prev
    if -max_gap_s <= dt <= 0.0:
        return DT_IGNORE
    if not -max_gap_s <= dt <= max_gap_s:
        return DT_SEED
    return DT_STEP


EST_VALID, EST_UNUSABLE, EST_IGNORED, EST_SEEDED = 0, 1, 2, 3
_Z3: Vec3 = (0.0, 0.0, 0.0)


def _estimate(tracked: bool, t: float, p: Vec3, qm: Quat, has_prev: bool, t_prev: float, max_gap_s: float,
              p_prev: Vec3, va: Vec3, vb: Vec3, vn: int, q_prev: Quat, wa: Vec3, wb: Vec3, wn: int) -> Any:
    """One step of the median-difference estimator on its memory (previous time, position, unit quaternion, and
    the two medians' (a, b, n)); ``MedianDifferenceEstimator`` owns the memory, numba compiles this function.

    Returns (status, q, R, v, omega, omega_b, va, vb, vn, wa, wb, wn). Status ``EST_VALID``: a new estimate and
    memory; ``EST_UNUSABLE`` (untracked or non-finite pose) and ``EST_IGNORED`` (repeated or reordered sample):
    nothing computed, memory unchanged; ``EST_SEEDED``: the first sample since a restart: q and R of the pose, the
    medians emptied, no velocity yet."""
    z3 = (0.0, 0.0, 0.0)
    zm = (z3, z3, z3)
    if not _pose_usable(tracked, t, p, qm):
        return (EST_UNUSABLE, (1.0, 0.0, 0.0, 0.0), zm, z3, z3, z3, va, vb, vn, wa, wb, wn)
    kind = _dt_kind(has_prev, t, t_prev, max_gap_s)
    if kind == DT_IGNORE:
        return (EST_IGNORED, (1.0, 0.0, 0.0, 0.0), zm, z3, z3, z3, va, vb, vn, wa, wb, wn)
    q = unit_quat(qm)
    R = R_from_unit_quat_wxyz(q)
    if kind == DT_SEED:
        return (EST_SEEDED, q, R, z3, z3, z3, z3, z3, 0, z3, z3, 0)
    dt = t - t_prev
    inv = 1.0 / dt
    v, va, vb, vn = median3_push(va, vb, vn, ((p[0] - p_prev[0]) * inv, (p[1] - p_prev[1]) * inv,
                                              (p[2] - p_prev[2]) * inv))
    rate, wa, wb, wn = median3_push(wa, wb, wn, body_rate_from_quats(q_prev, q, dt))
    return (EST_VALID, q, R, v, mat_vec(R, rate), rate, va, vb, vn, wa, wb, wn)


def _estimate_signature(nt: Any) -> tuple[Any, ...]:
    f, i, b = nt.float64, nt.int64, nt.boolean
    v3, q4 = nt.UniTuple(f, 3), nt.UniTuple(f, 4)
    return (b, f, v3, q4, b, f, f, v3, v3, v3, i, q4, v3, v3, i)


ESTIMATE_KERNEL = Kernel(_estimate, _estimate_signature, callees=(geometry,))  # it inlines geometry's


class _Median3:
    """The memory of one 3-sample median (``median3_push``)."""

    __slots__ = ("_a", "_b", "_n")

    def __init__(self) -> None:
        self._a: Vec3 = _Z3
        self._b: Vec3 = _Z3
        self._n = 0

    def push(self, c: Vec3) -> Vec3:
        """Add ``c``; the component-wise median of the last 3 (mean of 2, ``c`` alone at first)."""
        m, self._a, self._b, self._n = median3_push(self._a, self._b, self._n, c)
        return m


class _AttitudeRate:
    """omega_b from consecutive orientations + 3-sample median (the Kalman estimator's)."""

    __slots__ = ("_q", "_med")

    def __init__(self) -> None:
        self._q: Quat | None = None
        self._med = _Median3()

    def reset(self) -> None:
        self._q = None
        self._med = _Median3()

    def seed(self, q: Quat) -> None:
        self._q = q
        self._med = _Median3()

    def update(self, q: Quat, dt_s: float) -> Vec3 | None:
        prev, self._q = self._q, q
        if prev is None:
            return None
        return self._med.push(body_rate_from_quats(prev, q, dt_s))


class _Base:
    """The generic update (gating, restart, attitude rate) around a ``_translate``: the Kalman estimator's."""

    def __init__(self, max_gap_s: float) -> None:
        self.max_gap_s = max_gap_s
        self._last = INVALID_ESTIMATE
        self._t: float | None = None
        self._att = _AttitudeRate()
        self.ignored = 0  # samples dropped (-max_gap_s <= dt <= 0)

    def reset(self) -> None:
        self._t = None
        self._att.reset()
        self._reset_translation()
        self._last = INVALID_ESTIMATE

    def _reset_translation(self) -> None:
        raise NotImplementedError

    def _translate(self, p: Vec3, dt_s: float | None) -> tuple[Vec3, Vec3] | None:
        raise NotImplementedError

    def update(self, pose: MocapPose) -> VehicleEstimate:
        if not _pose_usable(pose.tracked, pose.t_mocap_s, pose.p_m, pose.q_wxyz):
            if self._last.valid:
                self._last = _invalidated(self._last)
            return self._last
        t = pose.t_mocap_s
        kind = _dt_kind(self._t is not None, t, math.nan if self._t is None else self._t, self.max_gap_s)
        if kind == DT_IGNORE:  # a repeated or reordered sample: ignored (the last estimate stands)
            self.ignored += 1
            return self._last
        dt: float | None = None
        if kind == DT_STEP:
            assert self._t is not None
            dt = t - self._t
        elif self._t is not None:  # a gap, or the capture clock went back: a restart
            self._t = None
            self._att.reset()
            self._reset_translation()
        self._t = t
        q = unit_quat(pose.q_wxyz)
        R = R_from_unit_quat_wxyz(q)
        pv = self._translate(pose.p_m, dt)
        wb: Vec3 | None = None
        if dt is None:
            self._att.seed(q)
        else:
            wb = self._att.update(q, dt)
        if pv is None or wb is None:
            self._last = VehicleEstimate(t, pose.p_m, self._last.v_m_s, R, q, self._last.omega_rad_s,
                                         self._last.omega_b_rad_s, False)
            return self._last
        p, v = pv
        self._last = VehicleEstimate(t, p, v, R, q, mat_vec(R, wb), wb, True)
        return self._last


def _invalidated(e: VehicleEstimate) -> VehicleEstimate:
    return VehicleEstimate(e.t_s, e.p_m, e.v_m_s, e.R_wb, e.q_wxyz, e.omega_rad_s, e.omega_b_rad_s, False)


class MedianDifferenceEstimator:
    """The thesis's estimator: backward difference of position + 3-sample component-wise median.

    A thin wrapper owning the memory of ``_estimate`` (the equations, compiled where numba is: ``GS_NO_JIT`` or no
    numba runs the same function in CPython); tests/test_estimator_fast.py checks it against the generic form
    (``_Base.update`` with the same differences) bit for bit."""

    __slots__ = ("max_gap_s", "ignored", "_step", "_has", "_t", "_p", "_q", "_va", "_vb", "_vn", "_wa", "_wb",
                 "_wn", "_last")

    def __init__(self, max_gap_s: float = 0.25) -> None:
        self.max_gap_s = float(max_gap_s)
        self.ignored = 0  # samples dropped (-max_gap_s <= dt <= 0)
        self._step = ESTIMATE_KERNEL.entry()
        self.reset()

    def reset(self) -> None:
        self._has = False
        self._t = math.nan
        self._p: Vec3 = _Z3
        self._q: Quat = (1.0, 0.0, 0.0, 0.0)
        self._va = self._vb = self._wa = self._wb = _Z3
        self._vn = self._wn = 0
        self._last = INVALID_ESTIMATE

    def update(self, pose: MocapPose) -> VehicleEstimate:
        t, p = pose.t_mocap_s, pose.p_m
        try:
            status, q, R, v, omega, wb, va, vb, vn, wa, wbm, wn = self._step(
                pose.tracked, t, p, pose.q_wxyz, self._has, self._t, self.max_gap_s, self._p, self._va, self._vb,
                self._vn, self._q, self._wa, self._wb, self._wn)
        except TypeError:  # not the compiled signature's types (a list for a tuple, an int): the same in CPython
            status, q, R, v, omega, wb, va, vb, vn, wa, wbm, wn = _estimate(
                pose.tracked, t, p, pose.q_wxyz, self._has, self._t, self.max_gap_s, self._p, self._va, self._vb,
                self._vn, self._q, self._wa, self._wb, self._wn)
        last = self._last
        if status == 0:  # EST_VALID
            self._t, self._p, self._q = t, p, q
            self._va, self._vb, self._vn, self._wa, self._wb, self._wn = va, vb, vn, wa, wbm, wn
            self._last = last = _make_estimate(t, p, v, R, q, omega, wb, True)
        elif status == EST_SEEDED:
            self._has, self._t, self._p, self._q = True, t, p, q
            self._va, self._vb, self._vn, self._wa, self._wb, self._wn = va, vb, vn, wa, wbm, wn
            self._last = last = _make_estimate(t, p, last.v_m_s, R, q, last.omega_rad_s, last.omega_b_rad_s, False)
        elif status == EST_IGNORED:
            self.ignored += 1
        elif last.valid:
            self._last = last = _invalidated(last)
        return last


class KalmanEstimator(_Base):
    """Constant-velocity Kalman filter per axis: x = (p, v), F = [[1, dt], [0, 1]],
    Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]], measurement p with variance r^2."""

    def __init__(self, accel_psd: float = 0.3, pos_std_m: float = 0.001, max_gap_s: float = 0.25) -> None:
        super().__init__(max_gap_s)
        self.q = accel_psd
        self.r2 = pos_std_m * pos_std_m
        self._x: list[list[float]] = []  # per axis [p, v, P00, P01, P11]
        self._n = 0

    def _reset_translation(self) -> None:
        self._x = []
        self._n = 0

    def _translate(self, p: Vec3, dt_s: float | None) -> tuple[Vec3, Vec3] | None:
        if dt_s is None or not self._x:
            self._x = [[p[i], 0.0, self.r2, 0.0, 100.0] for i in range(3)]  # v unknown: large variance
            self._n = 1
            return None
        q, r2, dt = self.q, self.r2, dt_s
        q00, q01, q11 = q * dt * dt * dt / 3.0, q * dt * dt / 2.0, q * dt
        out_p = [0.0, 0.0, 0.0]
        out_v = [0.0, 0.0, 0.0]
        for i in range(3):
            s = self._x[i]
            x0, x1, p00, p01, p11 = s
            # predict
            x0 += dt * x1
            p00, p01, p11 = p00 + dt * (2.0 * p01 + dt * p11) + q00, p01 + dt * p11 + q01, p11 + q11
            # update with z = p[i]
            innov = p[i] - x0
            sv = p00 + r2
            k0, k1 = p00 / sv, p01 / sv
            x0 += k0 * innov
            x1 += k1 * innov
            p00, p01, p11 = (1.0 - k0) * p00, (1.0 - k0) * p01, p11 - k1 * p01
            s[0], s[1], s[2], s[3], s[4] = x0, x1, p00, p01, p11
            out_p[i], out_v[i] = x0, x1
        self._n += 1
        return (out_p[0], out_p[1], out_p[2]), (out_v[0], out_v[1], out_v[2])
