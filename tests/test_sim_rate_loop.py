"""The fast ArduCopter rate loop (groundstation.sim.rate_loop.AcroController) against a straightforward reference.

``AcroController`` is written for CPython's speed (one method, inlined PIDs, precomputed constants). The
reference below is the formulation it replaced: one AC_PID object per axis, the QUAD X factor tables, every
constant computed per call. Both must give bit-identical outputs and state on random input sequences that
reach every branch (disarm/ground idle/flying, saturation, sqrt_controller beyond its linear region, rate
limits, input time constant, rate-loop-only, expo 0), so the speed-up changes nothing the physics sees.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace

import pytest

from groundstation.sim.config import AxisPidConfig, MotorConfig, RateLoopConfig
from groundstation.sim.interface import Quat, Vec3
from groundstation.sim.rate_loop import (
    _ACCEL_RP_CTRL_MAX,
    _ACCEL_RP_CTRL_MIN,
    _ACCEL_Y_CTRL_MAX,
    _ACCEL_Y_CTRL_MIN,
    PITCH_FACTORS,
    ROLL_FACTORS,
    YAW_FACTORS,
    AcroController,
    SpoolState,
    _lp_alpha,
    sqrt_controller,
)
from groundstation.sim.rate_loop_jit import JitAcroController, jit_available, make_acro_controller


# ------------------------------------------------------------------------------------------- the reference
class _RefPid:
    """Reference AC_PID::update_all on one rate axis."""

    __slots__ = ("_cfg", "_target", "_error", "_derivative", "_integrator", "_reset", "_alphas")

    def __init__(self, cfg: AxisPidConfig) -> None:
        self._cfg = cfg
        self._target = 0.0
        self._error = 0.0
        self._derivative = 0.0
        self._integrator = 0.0
        self._reset = True
        self._alphas: dict[float, tuple[float, float, float]] = {}  # per dt: target, error, derivative filters

    @property
    def integrator(self) -> float:
        return self._integrator

    def reset(self) -> None:
        """Forget everything (disarmed)."""
        self._integrator = 0.0
        self._reset = True

    def reset_i(self) -> None:
        self._integrator = 0.0

    def update(self, target: float, measurement: float, dt: float, limit: bool) -> float:
        """AC_PID::update_all; ``limit``: the output saturated last time (stop the I term growing)."""
        c = self._cfg
        if self._reset:
            self._reset = False
            self._target = target
            self._error = target - measurement
            self._derivative = 0.0
        else:
            al = self._alphas.get(dt)
            if al is None:
                al = self._alphas[dt] = (_lp_alpha(c.fltt_hz, dt), _lp_alpha(c.flte_hz, dt), _lp_alpha(c.fltd_hz, dt))
            error_last = self._error
            self._target += al[0] * (target - self._target)
            self._error += al[1] * ((self._target - measurement) - self._error)
            if dt > 0.0:
                self._derivative += al[2] * ((self._error - error_last) / dt - self._derivative)
        err = self._error
        if c.i > 0.0 and dt > 0.0:
            i = self._integrator
            if not limit or (i > 0.0 and err < 0.0) or (i < 0.0 and err > 0.0):
                i += err * c.i * dt
                imax = c.imax
                self._integrator = imax if i > imax else (-imax if i < -imax else i)
        else:
            self._integrator = 0.0
        return err * c.p + self._integrator + self._derivative * c.d + self._target * c.ff


class _RefAcro:
    """The reference: AC_AttitudeControl_Multi + AC_PID + AP_MotorsMatrix as first written (one PID object per
    axis, factor tables, per-call constants)."""

    def __init__(self, loop: RateLoopConfig, motors: MotorConfig) -> None:
        self._loop = loop
        self._motors = motors
        self._pid_r = _RefPid(loop.roll)
        self._pid_p = _RefPid(loop.pitch)
        self._pid_y = _RefPid(loop.yaw)
        self._limit_rp = False
        self._limit_yaw = False
        self._tgt_r = self._tgt_p = self._tgt_y = 0.0  # shaped FRD rate target, rad/s
        self._att_target: Quat = (1.0, 0.0, 0.0, 0.0)  # FLU -> ENU
        lims = []
        for i, acc in enumerate(loop.accel_max_rad_s2):
            lo, hi = (_ACCEL_RP_CTRL_MIN, _ACCEL_RP_CTRL_MAX) if i < 2 else (_ACCEL_Y_CTRL_MIN, _ACCEL_Y_CTRL_MAX)
            lims.append(min(max(acc / 2.0, lo), hi) if acc > 0.0 else 0.0)
        self._att_accel_lim = (lims[0], lims[1], lims[2])
        # sqrt_controller's linear region per axis: |e| <= lim / p^2
        self._lin_dist = tuple(
            (lm / (p * p) if p > 0.0 else 0.0) if lm > 0.0 else math.inf
            for lm, p in zip(lims, loop.angle_p, strict=True)
        )
        expo = motors.mot_thst_expo
        # thrust_to_actuator unrolled: a = c1 + sqrt(c2 + c3 t) * c4  (expo != 0)
        self._expo = expo
        if expo != 0.0:
            self._t2a = ((expo - 1.0) / (2.0 * expo), (1.0 - expo) ** 2, 4.0 * expo, 1.0 / (2.0 * expo))
        m = motors
        self._pwm_off = m.mot_pwm_min_us + (m.mot_pwm_max_us - m.mot_pwm_min_us) * m.mot_spin_min
        self._pwm_gain = (m.mot_pwm_max_us - m.mot_pwm_min_us) * (m.mot_spin_max - m.mot_spin_min)
        self._yaw_headroom = m.mot_yaw_headroom * 0.001
        # MOT_SPIN_ARM (0.10) when idling on the ground
        self._pwm_idle = int(round(m.mot_pwm_min_us + (m.mot_pwm_max_us - m.mot_pwm_min_us) * 0.10))
        self.spool = SpoolState.SHUT_DOWN
        self.pwm_us: tuple[int, int, int, int] = (m.mot_pwm_min_us,) * 4  # type: ignore[assignment]
        self.att_error_rad = 0.0

    @property
    def attitude_target_q_wxyz(self) -> Quat:
        return self._att_target

    @property
    def rate_target_frd_rad_s(self) -> Vec3:
        return (self._tgt_r, self._tgt_p, self._tgt_y)

    def integrators(self) -> Vec3:
        return (self._pid_r.integrator, self._pid_p.integrator, self._pid_y.integrator)

    def _relax(self, q_body: Quat) -> None:
        self._att_target = q_body
        self._tgt_r = self._tgt_p = self._tgt_y = 0.0
        self.att_error_rad = 0.0

    def update(
        self,
        armed: bool,
        rate_sp_frd: Vec3,
        throttle_01: float,
        q_body: Quat,
        gyro_frd: Vec3,
        on_ground: bool,
        dt: float,
    ) -> tuple[float, float, float, float]:
        m = self._motors
        if not armed:
            self._pid_r.reset()
            self._pid_p.reset()
            self._pid_y.reset()
            self._relax(q_body)
            self.spool = SpoolState.SHUT_DOWN
            pwm0 = m.mot_pwm_min_us
            self.pwm_us = (pwm0, pwm0, pwm0, pwm0)
            return (0.0, 0.0, 0.0, 0.0)
        throttle = 0.0 if throttle_01 < 0.0 else (1.0 if throttle_01 > 1.0 else throttle_01)
        if throttle <= 0.0 and on_ground:
            # ArduCopter ACRO, spool GROUND_IDLE: reset yaw target and I terms, hold the attitude target
            self._pid_r.reset_i()
            self._pid_p.reset_i()
            self._pid_y.reset_i()
            self._relax(q_body)
            self.spool = SpoolState.GROUND_IDLE
            p = self._pwm_idle
            self.pwm_us = (p, p, p, p)
            return (0.0, 0.0, 0.0, 0.0)
        self.spool = SpoolState.THROTTLE_UNLIMITED
        loop = self._loop

        # --- input shaping: acceleration-limited rate target (input_shaping_ang_vel) ---
        acc = loop.accel_max_rad_s2
        tc = loop.input_tc_s
        k_tc = (dt / tc if dt < tc else 1.0) if tc > 0.0 else 1.0
        t0, t1, t2 = self._tgt_r, self._tgt_p, self._tgt_y
        d0 = t0 + (rate_sp_frd[0] - t0) * k_tc
        d1 = t1 + (rate_sp_frd[1] - t1) * k_tc
        d2 = t2 + (rate_sp_frd[2] - t2) * k_tc
        if acc[0] > 0.0:
            st = acc[0] * dt
            d0 = t0 + st if d0 > t0 + st else (t0 - st if d0 < t0 - st else d0)
        if acc[1] > 0.0:
            st = acc[1] * dt
            d1 = t1 + st if d1 > t1 + st else (t1 - st if d1 < t1 - st else d1)
        if acc[2] > 0.0:
            st = acc[2] * dt
            d2 = t2 + st if d2 > t2 + st else (t2 - st if d2 < t2 - st else d2)
        self._tgt_r, self._tgt_p, self._tgt_y = d0, d1, d2

        if loop.rate_loop_only:
            rt0, rt1, rt2 = d0, d1, d2
            self._att_target = q_body
            self.att_error_rad = 0.0
        else:
            # --- integrate the attitude target by the FLU body rate (p, -q, -r) ---
            vx, vy, vz = d0, -d1, -d2
            ang = math.sqrt(vx * vx + vy * vy + vz * vz) * dt
            aw, ax, ay, az = self._att_target
            if ang > 1e-12:
                sh = math.sin(0.5 * ang) / ang * dt
                cw, cx, cy, cz = math.cos(0.5 * ang), vx * sh, vy * sh, vz * sh
                aw, ax, ay, az = (aw * cw - ax * cx - ay * cy - az * cz, aw * cx + ax * cw + ay * cz - az * cy,
                                  aw * cy - ax * cz + ay * cw + az * cx, aw * cz + ax * cy - ay * cx + az * cw)
                n = 1.0 / math.sqrt(aw * aw + ax * ax + ay * ay + az * az)
                aw, ax, ay, az = aw * n, ax * n, ay * n, az * n
                self._att_target = (aw, ax, ay, az)
            # --- attitude error: q_err = conj(q_body) * q_target, rotation vector (FLU, then FRD) ---
            bw, bx, by, bz = q_body
            ew = bw * aw + bx * ax + by * ay + bz * az
            ex = bw * ax - bx * aw - by * az + bz * ay
            ey = bw * ay + bx * az - by * aw - bz * ax
            ez = bw * az - bx * ay + by * ax - bz * aw
            if ew < 0.0:
                ew, ex, ey, ez = -ew, -ex, -ey, -ez
            sn = math.sqrt(ex * ex + ey * ey + ez * ez)
            angle = 2.0 * math.atan2(sn, ew)
            k = angle / sn if sn > 1e-12 else 2.0
            self.att_error_rad = angle
            ap = loop.angle_p
            ld = self._lin_dist
            e0, e1, e2 = ex * k, -ey * k, -ez * k
            # heading-error limit: AC_ATTITUDE_ACCEL_Y_CONTROLLER_MAX_RADSS (120 deg/s^2) / ATC_ANG_YAW_P
            ylim = math.radians(120.0) / ap[2] if ap[2] > 0.0 else math.inf
            if abs(e2) > ylim:
                e2 = math.copysign(ylim, e2)
                th = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                sh = math.sin(0.5 * th) / th
                ew, ex, ey, ez = math.cos(0.5 * th), e0 * sh, -e1 * sh, -e2 * sh
                self._att_target = (bw * ew - bx * ex - by * ey - bz * ez, bw * ex + bx * ew + by * ez - bz * ey,
                                    bw * ey - bx * ez + by * ew + bz * ex, bw * ez + bx * ey - by * ex + bz * ew)
            # sqrt_controller, its linear region inline (p dt < 1 there, so no overshoot clamp is needed)
            lim = self._att_accel_lim
            c0 = e0 * ap[0] if -ld[0] <= e0 <= ld[0] else sqrt_controller(e0, ap[0], lim[0], dt)
            c1 = e1 * ap[1] if -ld[1] <= e1 <= ld[1] else sqrt_controller(e1, ap[1], lim[1], dt)
            c2 = e2 * ap[2] if -ld[2] <= e2 <= ld[2] else sqrt_controller(e2, ap[2], lim[2], dt)
            # feed-forward: the target rate rotated into the body frame, v_b = q_err v_t q_err^-1 (FLU)
            tx = 2.0 * (ey * vz - ez * vy)
            ty = 2.0 * (ez * vx - ex * vz)
            tz = 2.0 * (ex * vy - ey * vx)
            rt0 = c0 + vx + ew * tx + (ey * tz - ez * ty)
            rt1 = c1 - (vy + ew * ty + (ez * tx - ex * tz))
            rt2 = c2 - (vz + ew * tz + (ex * ty - ey * tx))
        rmax = loop.rate_max_rad_s
        if rmax[0] > 0.0:
            rt0 = min(max(rt0, -rmax[0]), rmax[0])
        if rmax[1] > 0.0:
            rt1 = min(max(rt1, -rmax[1]), rmax[1])
        if rmax[2] > 0.0:
            rt2 = min(max(rt2, -rmax[2]), rmax[2])

        # --- rate PIDs (FRD) ---
        roll = self._pid_r.update(rt0, gyro_frd[0], dt, self._limit_rp)
        pitch = self._pid_p.update(rt1, gyro_frd[1], dt, self._limit_rp)
        yaw = self._pid_y.update(rt2, gyro_frd[2], dt, self._limit_yaw)

        # --- mixer: AP_MotorsMatrix::output_armed_stabilizing, compensation gain 1 ---
        mix = loop.thr_mix_min if on_ground else loop.thr_mix_man
        avg_max = throttle * (1.0 - mix) + m.mot_thst_hover * mix
        avg_max = throttle if avg_max < throttle else (1.0 if avg_max > 1.0 else avg_max)
        best_rpy = 0.5 if avg_max > 0.5 else avg_max
        rf, pf, yf = ROLL_FACTORS, PITCH_FACTORS, YAW_FACTORS
        o0 = roll * rf[0] + pitch * pf[0]
        o1 = roll * rf[1] + pitch * pf[1]
        o2 = roll * rf[2] + pitch * pf[2]
        o3 = roll * rf[3] + pitch * pf[3]
        rp_low = min(o0, o1, o2, o3)
        rp_high = max(o0, o1, o2, o3)
        limit_rp = rp_high - rp_low > 1.0 or avg_max < -rp_low
        limit_yaw = False
        yaw_allowed = min(best_rpy + rp_low, 1.0 - (best_rpy + rp_high))
        if yaw_allowed < self._yaw_headroom:
            yaw_allowed = self._yaw_headroom
        if yaw > yaw_allowed:
            yaw, limit_yaw = yaw_allowed, True
        elif yaw < -yaw_allowed:
            yaw, limit_yaw = -yaw_allowed, True
        o0 += yaw * yf[0]
        o1 += yaw * yf[1]
        o2 += yaw * yf[2]
        o3 += yaw * yf[3]
        rpy_low = min(o0, o1, o2, o3)
        rpy_high = max(o0, o1, o2, o3)
        rpy_scale = 1.0
        if rpy_high - rpy_low > 1.0:
            rpy_scale = 1.0 / (rpy_high - rpy_low)
        if avg_max + rpy_low < 0.0:
            rpy_scale = min(rpy_scale, -avg_max / rpy_low)
        rpy_high *= rpy_scale
        rpy_low *= rpy_scale
        best_rpy = -rpy_low
        thr_adj = throttle - best_rpy
        if rpy_scale < 1.0:
            limit_rp = limit_yaw = True
            thr_adj = 0.0
        elif thr_adj < 0.0:
            thr_adj = 0.0
        elif thr_adj > 1.0 - (best_rpy + rpy_high):
            thr_adj = 1.0 - (best_rpy + rpy_high)
        base = best_rpy + thr_adj
        self._limit_rp = limit_rp
        self._limit_yaw = limit_yaw

        t0_ = base + rpy_scale * o0
        t1_ = base + rpy_scale * o1
        t2_ = base + rpy_scale * o2
        t3_ = base + rpy_scale * o3
        if self._expo == 0.0:
            a0, a1, a2, a3 = t0_, t1_, t2_, t3_
        else:
            c1, c2, c3, c4 = self._t2a
            a0 = c1 + math.sqrt(c2 + c3 * (t0_ if t0_ > 0.0 else 0.0)) * c4
            a1 = c1 + math.sqrt(c2 + c3 * (t1_ if t1_ > 0.0 else 0.0)) * c4
            a2 = c1 + math.sqrt(c2 + c3 * (t2_ if t2_ > 0.0 else 0.0)) * c4
            a3 = c1 + math.sqrt(c2 + c3 * (t3_ if t3_ > 0.0 else 0.0)) * c4
        a0 = 0.0 if a0 < 0.0 else (1.0 if a0 > 1.0 else a0)
        a1 = 0.0 if a1 < 0.0 else (1.0 if a1 > 1.0 else a1)
        a2 = 0.0 if a2 < 0.0 else (1.0 if a2 > 1.0 else a2)
        a3 = 0.0 if a3 < 0.0 else (1.0 if a3 > 1.0 else a3)
        off, gain = self._pwm_off, self._pwm_gain
        self.pwm_us = (int(off + gain * a0 + 0.5), int(off + gain * a1 + 0.5), int(off + gain * a2 + 0.5),
                       int(off + gain * a3 + 0.5))
        return (a0, a1, a2, a3)


# ------------------------------------------------------------------------------------------------- tests
def _unit_q(rng: random.Random, spread: float) -> Quat:
    w = 1.0 + rng.uniform(-spread, spread) if rng.random() < 0.9 else rng.uniform(-1.0, 1.0)
    x, y, z = (rng.uniform(-spread, spread) for _ in range(3))
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n)


def _configs() -> list[tuple[RateLoopConfig, MotorConfig]]:
    rl, mo = RateLoopConfig(), MotorConfig()
    return [
        (rl, mo),
        (replace(rl, rate_loop_only=True), mo),
        (replace(rl, input_tc_s=0.01, rate_max_rad_s=(2.0, 3.0, 1.0)), replace(mo, mot_thst_expo=0.0)),
        (replace(rl, accel_max_rad_s2=(0.0, 5.0, 0.0), angle_p=(0.0, 4.5, 9.0)), replace(mo, mot_thst_expo=-0.3)),
        (replace(rl, yaw=AxisPidConfig(0.2, 0.0, 0.01, 0.3, 0.0, 0.0, 0.0, ff=0.05), thr_mix_man=0.5), mo),
    ]


def _state(c: AcroController | JitAcroController | _RefAcro) -> tuple[object, ...]:
    return (c.pwm_us, int(c.spool), c.att_error_rad, c.integrators(), c.attitude_target_q_wxyz,
            c.rate_target_frd_rad_s)


@pytest.mark.parametrize("case", range(len(_configs())))
def test_fast_rate_loop_is_bit_identical_to_the_reference(case: int) -> None:
    loop, motors = _configs()[case]
    rng = random.Random(1000 + case)
    fast, jit, ref = AcroController(loop, motors), JitAcroController(loop, motors), _RefAcro(loop, motors)
    branches: set[str] = set()
    for k in range(6000):
        segment = (k // 150) % 6  # hold a regime for a while so that the filters and the I terms build up
        armed = segment != 0 or rng.random() < 0.5
        big = segment in (2, 3)
        rate: Vec3 = (rng.uniform(-12.0, 12.0), rng.uniform(-12.0, 12.0), rng.uniform(-6.0, 6.0)) if big else (
            rng.gauss(0.0, 0.5), rng.gauss(0.0, 0.5), rng.gauss(0.0, 0.3))
        thr = rng.choice([0.0, -0.1, 1.2, 0.05, 0.95]) if segment in (4, 5) else rng.uniform(0.2, 0.7)
        q = _unit_q(rng, 0.8 if segment == 3 else 0.05)
        gyro: Vec3 = (rng.gauss(0.0, 2.0), rng.gauss(0.0, 2.0), rng.gauss(0.0, 1.0))
        on_ground = segment == 5 and rng.random() < 0.5
        dt = rng.choice([0.002, 0.003, 0.0025, 0.001])
        out_f = fast.update(armed, rate, thr, q, gyro, on_ground, dt)
        out_j = jit.update(armed, rate, thr, q, gyro, on_ground, dt)
        out_r = ref.update(armed, rate, thr, q, gyro, on_ground, dt)
        assert out_f == out_r, k
        assert _state(fast) == _state(ref), k
        assert out_j == out_r, k  # the numba kernel: same operations, same order, same bits
        assert _state(jit) == _state(ref), k
        branches.add(SpoolState(fast.spool).name)
        if any(a in (0.0, 1.0) for a in out_f) and fast.spool is SpoolState.THROTTLE_UNLIMITED:
            branches.add("saturated")
        if fast.att_error_rad > 0.5:
            branches.add("large attitude error")
    assert {"SHUT_DOWN", "GROUND_IDLE", "THROTTLE_UNLIMITED", "saturated"} <= branches
    if not loop.rate_loop_only:
        assert "large attitude error" in branches


def test_rate_loop_factor_tables_are_arducopter_quad_x() -> None:
    # the fast mixer hard-codes these as exact halves; the tables document them
    assert ROLL_FACTORS == (-0.5, 0.5, 0.5, -0.5)
    assert PITCH_FACTORS == (0.5, -0.5, 0.5, -0.5)
    assert YAW_FACTORS == (0.5, 0.5, -0.5, -0.5)


@pytest.mark.skipif(not jit_available(), reason="GS_SIM_NO_JIT set: no compiled controller to select")
def test_physics_uses_the_compiled_controller_and_the_fallback_on_request(monkeypatch: pytest.MonkeyPatch) -> None:
    loop, motors = RateLoopConfig(), MotorConfig()
    assert jit_available()  # numba is a dependency (pyproject.toml)
    assert isinstance(make_acro_controller(loop, motors), JitAcroController)
    monkeypatch.setenv("GS_SIM_NO_JIT", "1")
    assert isinstance(make_acro_controller(loop, motors), AcroController)


def test_compiled_controller_takes_integer_commands_like_the_python_one() -> None:
    loop, motors = RateLoopConfig(), MotorConfig()
    jit, ref = JitAcroController(loop, motors), _RefAcro(loop, motors)
    q: Quat = (1.0, 0.0, 0.0, 0.0)
    for _ in range(5):
        assert jit.update(True, (1, 0, -1), 1, q, (0.0, 0.0, 0.0), False, 0.0025) == ref.update(
            True, (1, 0, -1), 1, q, (0.0, 0.0, 0.0), False, 0.0025)
        assert _state(jit) == _state(ref)
