"""ArduCopter's onboard controller as it runs in ACRO, for the fake vehicle: rate shaping, attitude target,
rate PIDs, the X mixer and the thrust linearisation. Pure Python floats (it runs at 400 Hz inside the
physics loop, where numpy's per-call cost would dominate); no MuJoCo, no clocks. The physics normally runs
its numba-compiled twin (``groundstation.sim.rate_loop_jit``, bit-identical); this one is the fallback.

What it reproduces (ArduCopter 4.x, AC_AttitudeControl_Multi / AP_MotorsMatrix / AC_PID):

* ``input_rate_bf_roll_pitch_yaw``: the body-rate target (FRD) is acceleration-limited (ATC_ACCEL_*_MAX) and
  integrated into an attitude target; the attitude error gives a correction through ``sqrt_controller``
  (ATC_ANG_*_P, half the accel limit), added to the feed-forward rate. ``rate_loop_only`` (ACRO_OPTIONS bit 1)
  skips the attitude target. Simplification: the error is the full rotation vector (ArduCopter splits thrust
  vector and heading and lowers yaw priority on large errors).
* ``rate_controller_run``: one AC_PID per FRD axis, target/error/derivative filters, I anti-windup from the
  mixer's saturation flags.
* ``output_armed_stabilizing`` of AP_MotorsMatrix: normalised X factors (+-0.5), throttle_avg_max from the
  throttle/hover mix, yaw headroom, rpy scaling and throttle adjustment.
* ``apply_thrust_curve_and_volt_scaling`` without battery compensation (MOT_BAT_VOLT_MAX = 0, its default):
  normalised thrust t -> actuator a with thrust = (1 - e) a + e a^2, then a in [MOT_SPIN_MIN, MOT_SPIN_MAX].

The mixer is the inverse of the thesis's [2.0.1] with each axis normalised to a unit command: motor i gets
throttle + roll_i * roll + pitch_i * pitch + yaw_i * yaw, the factors' signs being those of the rotor's
position (y, x) and of its drag torque (-c_tau or +c_tau) in [2.0.1].

Motor order is ArduCopter's QUAD X: MOT_1 front-right (CCW), MOT_2 rear-left (CCW), MOT_3 front-left (CW),
MOT_4 rear-right (CW). The thesis's T1..T4 of [2.0.1] (front-right, rear-right, rear-left, front-left) are
MOT_1, MOT_4, MOT_2, MOT_3.
"""

from __future__ import annotations

import math
from enum import IntEnum

from groundstation.sim.config import MotorConfig, RateLoopConfig
from groundstation.sim.interface import Quat, Vec3

# ArduCopter QUAD X factors (AP_MotorsMatrix::setup_motors + normalise_rpy_factors), order MOT_1..MOT_4.
ROLL_FACTORS = (-0.5, 0.5, 0.5, -0.5)
PITCH_FACTORS = (0.5, -0.5, 0.5, -0.5)
YAW_FACTORS = (0.5, 0.5, -0.5, -0.5)  # +: CCW propeller (its reaction torque yaws the body clockwise, FRD +r)

# AC_ATTITUDE_ACCEL_RP_CONTROLLER_MIN/MAX_RADSS, AC_ATTITUDE_ACCEL_Y_CONTROLLER_MIN/MAX_RADSS
_ACCEL_RP_CTRL_MIN = math.radians(40.0)
_ACCEL_RP_CTRL_MAX = math.radians(720.0)
_ACCEL_Y_CTRL_MIN = math.radians(10.0)
_ACCEL_Y_CTRL_MAX = math.radians(120.0)


class SpoolState(IntEnum):
    """AP_Motors::SpoolState, reduced to the three the physics needs."""

    SHUT_DOWN = 0  # disarmed: motors stopped
    GROUND_IDLE = 1  # armed, throttle zero, on the ground: idling, no stabilisation
    THROTTLE_UNLIMITED = 2  # flying


def _lp_alpha(cutoff_hz: float, dt: float) -> float:
    """First-order low-pass coefficient (AP's calc_lowpass_alpha_dt); 1 when the filter is off."""
    if cutoff_hz <= 0.0 or dt <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt: float) -> float:
    """AP_Math ``sqrt_controller``: linear near zero, square-root beyond, never overshooting in one step."""
    if second_ord_lim <= 0.0:
        correction = error * p
    elif p == 0.0:
        correction = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error)
    else:
        linear_dist = second_ord_lim / (p * p)
        if abs(error) > linear_dist:
            correction = math.copysign(math.sqrt(2.0 * second_ord_lim * (abs(error) - linear_dist / 2.0)), error)
        else:
            correction = error * p
    if dt > 0.0:
        lim = abs(error) / dt
        correction = min(max(correction, -lim), lim)
    return correction


def thrust_to_actuator(thrust_01: float, expo: float) -> float:
    """ArduCopter's thrust linearisation: normalised thrust -> actuator in [0, 1] (inverse of (1-e)a + e a^2)."""
    t = min(max(thrust_01, 0.0), 1.0)
    if expo == 0.0:
        return t
    a = ((expo - 1.0) + math.sqrt((1.0 - expo) * (1.0 - expo) + 4.0 * expo * t)) / (2.0 * expo)
    return min(max(a, 0.0), 1.0)


def actuator_to_thrust(actuator_01: float, expo: float) -> float:
    """The thrust curve MOT_THST_EXPO models: normalised thrust of an actuator value in [0, 1]."""
    a = min(max(actuator_01, 0.0), 1.0)
    return (1.0 - expo) * a + expo * a * a


class _DtConsts:
    """Everything of one update that depends only on the tick period (2 or 3 ms at 400 Hz / 1 kHz)."""

    __slots__ = ("k_tc", "st0", "st1", "st2", "alphas")

    def __init__(self, loop: RateLoopConfig, dt: float) -> None:
        tc = loop.input_tc_s
        self.k_tc = (dt / tc if dt < tc else 1.0) if tc > 0.0 else 1.0
        acc = loop.accel_max_rad_s2
        # acceleration limit per tick, rad/s; inf: no limit (t +- inf never clamps a finite target)
        self.st0 = acc[0] * dt if acc[0] > 0.0 else math.inf
        self.st1 = acc[1] * dt if acc[1] > 0.0 else math.inf
        self.st2 = acc[2] * dt if acc[2] > 0.0 else math.inf
        # AC_PID target / error / derivative filter coefficients, roll, pitch, yaw
        self.alphas = tuple(
            (_lp_alpha(c.fltt_hz, dt), _lp_alpha(c.flte_hz, dt), _lp_alpha(c.fltd_hz, dt))
            for c in (loop.roll, loop.pitch, loop.yaw)
        )


class AcroController:
    """ArduCopter's attitude + rate controller and motor mixer in ACRO (see the module docstring).

    ``update`` takes the pilot's FRD body-rate target (after ACRO_RP_RATE/expo, done by the autopilot), the
    throttle in [0, 1] (normalised thrust, before MOT_THST_EXPO), the FLU->ENU attitude and the FRD gyro, and
    returns the four ESC actuator values (thrust-curve input in [0, 1], MOT_1..4). The ESC PWMs, the spool
    state and the attitude error of that tick are then in ``pwm_us``, ``spool`` and ``att_error_rad``.

    This runs 400 times per simulated second inside the physics, so it is written for CPython's speed: one
    method, plain floats, the three AC_PIDs (AC_PID::update_all, I anti-windup from the mixer's saturation
    flags) inlined on flat attributes, and everything that depends only on the configuration or on the tick
    period precomputed. The floating-point operations and their order are those of the straightforward
    formulation (``tests/test_sim_rate_loop.py`` checks bit-equality against one on random inputs).
    """

    __slots__ = (
        "_loop", "_motors", "_dts", "_pid_reset", "_pt", "_pe", "_pd", "_pi", "_pidc",
        "_limit_rp", "_limit_yaw", "_tgt_r", "_tgt_p", "_tgt_y", "_att_target", "_att_accel_lim", "_lin_dist",
        "_ap", "_yaw_err_lim", "_rmax", "_only", "_expo", "_t2a", "_pwm_off", "_pwm_gain", "_yaw_headroom", "_pwm_idle",
        "_pwm_min", "_hover", "_mix_man", "_mix_min", "spool", "pwm_us", "att_error_rad",
    )

    def __init__(self, loop: RateLoopConfig, motors: MotorConfig) -> None:
        self._loop = loop
        self._motors = motors
        self._dts: dict[float, _DtConsts] = {}
        # AC_PID state per FRD axis (roll, pitch, yaw): filtered target, error, derivative; integrator
        self._pid_reset = True
        self._pt: Vec3 = (0.0, 0.0, 0.0)
        self._pe: Vec3 = (0.0, 0.0, 0.0)
        self._pd: Vec3 = (0.0, 0.0, 0.0)
        self._pi: Vec3 = (0.0, 0.0, 0.0)
        r, p, y = loop.roll, loop.pitch, loop.yaw
        self._pidc = ((r.p, r.i, r.d, r.ff, r.imax), (p.p, p.i, p.d, p.ff, p.imax), (y.p, y.i, y.d, y.ff, y.imax))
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
        self._ap = loop.angle_p
        # AC_AttitudeControl: |heading error| <= AC_ATTITUDE_ACCEL_Y_CONTROLLER_MAX_RADSS / ATC_ANG_YAW_P (0.47 rad)
        self._yaw_err_lim = _ACCEL_Y_CTRL_MAX / loop.angle_p[2] if loop.angle_p[2] > 0.0 else math.inf
        self._rmax = loop.rate_max_rad_s
        self._only = loop.rate_loop_only
        expo = motors.mot_thst_expo
        # thrust_to_actuator unrolled: a = c1 + sqrt(c2 + c3 t) * c4  (expo != 0)
        self._expo = expo
        self._t2a = ((expo - 1.0) / (2.0 * expo), (1.0 - expo) ** 2, 4.0 * expo, 1.0 / (2.0 * expo)) \
            if expo != 0.0 else (0.0, 0.0, 0.0, 0.0)
        m = motors
        self._pwm_off = m.mot_pwm_min_us + (m.mot_pwm_max_us - m.mot_pwm_min_us) * m.mot_spin_min
        self._pwm_gain = (m.mot_pwm_max_us - m.mot_pwm_min_us) * (m.mot_spin_max - m.mot_spin_min)
        self._yaw_headroom = m.mot_yaw_headroom * 0.001
        # MOT_SPIN_ARM (0.10) when idling on the ground
        self._pwm_idle = int(round(m.mot_pwm_min_us + (m.mot_pwm_max_us - m.mot_pwm_min_us) * 0.10))
        self._pwm_min = m.mot_pwm_min_us
        self._hover = m.mot_thst_hover
        self._mix_man = loop.thr_mix_man
        self._mix_min = loop.thr_mix_min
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
        """The three rate PIDs' I terms (roll, pitch, yaw; normalised thrust units)."""
        return self._pi

    def _relax(self, q_body: Quat) -> None:
        self._att_target = q_body
        self._tgt_r = self._tgt_p = self._tgt_y = 0.0
        self.att_error_rad = 0.0

    def _consts(self, dt: float) -> _DtConsts:
        c = self._dts.get(dt)
        if c is None:
            if len(self._dts) > 16:  # only a few periods ever occur; never grow without bound
                self._dts.clear()
            c = self._dts[dt] = _DtConsts(self._loop, dt)
        return c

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
        if not armed:
            self._pid_reset = True
            self._pi = (0.0, 0.0, 0.0)
            self._relax(q_body)
            self.spool = SpoolState.SHUT_DOWN
            pwm0 = self._pwm_min
            self.pwm_us = (pwm0, pwm0, pwm0, pwm0)
            return (0.0, 0.0, 0.0, 0.0)
        throttle = 0.0 if throttle_01 < 0.0 else (1.0 if throttle_01 > 1.0 else throttle_01)
        if throttle <= 0.0 and on_ground:
            # ArduCopter ACRO, spool GROUND_IDLE: reset yaw target and I terms, hold the attitude target
            self._pi = (0.0, 0.0, 0.0)
            self._relax(q_body)
            self.spool = SpoolState.GROUND_IDLE
            p = self._pwm_idle
            self.pwm_us = (p, p, p, p)
            return (0.0, 0.0, 0.0, 0.0)
        self.spool = SpoolState.THROTTLE_UNLIMITED
        k = self._dts.get(dt)
        if k is None:
            k = self._consts(dt)

        # --- input shaping: acceleration-limited rate target (input_shaping_ang_vel) ---
        k_tc = k.k_tc
        t0, t1, t2 = self._tgt_r, self._tgt_p, self._tgt_y
        d0 = t0 + (rate_sp_frd[0] - t0) * k_tc
        d1 = t1 + (rate_sp_frd[1] - t1) * k_tc
        d2 = t2 + (rate_sp_frd[2] - t2) * k_tc
        st = k.st0
        d0 = t0 + st if d0 > t0 + st else (t0 - st if d0 < t0 - st else d0)
        st = k.st1
        d1 = t1 + st if d1 > t1 + st else (t1 - st if d1 < t1 - st else d1)
        st = k.st2
        d2 = t2 + st if d2 > t2 + st else (t2 - st if d2 < t2 - st else d2)
        self._tgt_r, self._tgt_p, self._tgt_y = d0, d1, d2

        if self._only:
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
            kk = angle / sn if sn > 1e-12 else 2.0
            self.att_error_rad = angle
            ap0, ap1, ap2 = self._ap
            ld0, ld1, ld2 = self._lin_dist
            e0, e1, e2 = ex * kk, -ey * kk, -ez * kk
            if e2 > self._yaw_err_lim or e2 < -self._yaw_err_lim:
                # thrust_heading_rotation_angles: the heading error is limited to ACCEL_Y_CONTROLLER_MAX / ANG_YAW_P
                # and the target moved there (body * q_err), so it cannot run away while yaw saturates
                e2 = self._yaw_err_lim if e2 > 0.0 else -self._yaw_err_lim
                th = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
                sh = math.sin(0.5 * th) / th
                ew, ex, ey, ez = math.cos(0.5 * th), e0 * sh, -e1 * sh, -e2 * sh
                self._att_target = (bw * ew - bx * ex - by * ey - bz * ez, bw * ex + bx * ew + by * ez - bz * ey,
                                    bw * ey - bx * ez + by * ew + bz * ex, bw * ez + bx * ey - by * ex + bz * ew)
            # sqrt_controller, its linear region inline (p dt < 1 there, so no overshoot clamp is needed)
            c0 = e0 * ap0 if -ld0 <= e0 <= ld0 else sqrt_controller(e0, ap0, self._att_accel_lim[0], dt)
            c1 = e1 * ap1 if -ld1 <= e1 <= ld1 else sqrt_controller(e1, ap1, self._att_accel_lim[1], dt)
            c2 = e2 * ap2 if -ld2 <= e2 <= ld2 else sqrt_controller(e2, ap2, self._att_accel_lim[2], dt)
            # feed-forward: the target rate rotated into the body frame, v_b = q_err v_t q_err^-1 (FLU)
            tx = 2.0 * (ey * vz - ez * vy)
            ty = 2.0 * (ez * vx - ex * vz)
            tz = 2.0 * (ex * vy - ey * vx)
            rt0 = c0 + vx + ew * tx + (ey * tz - ez * ty)
            rt1 = c1 - (vy + ew * ty + (ez * tx - ex * tz))
            rt2 = c2 - (vz + ew * tz + (ex * ty - ey * tx))
        rmax0, rmax1, rmax2 = self._rmax
        if rmax0 > 0.0:
            rt0 = min(max(rt0, -rmax0), rmax0)
        if rmax1 > 0.0:
            rt1 = min(max(rt1, -rmax1), rmax1)
        if rmax2 > 0.0:
            rt2 = min(max(rt2, -rmax2), rmax2)

        # --- rate PIDs (FRD), AC_PID::update_all inlined: roll, pitch (limit_rp), yaw (limit_yaw) ---
        g0, g1, g2 = gyro_frd
        if self._pid_reset:
            self._pid_reset = False
            ft0, ft1, ft2 = rt0, rt1, rt2
            fe0, fe1, fe2 = rt0 - g0, rt1 - g1, rt2 - g2
            fd0 = fd1 = fd2 = 0.0
        else:
            (at0, ae0, ad0), (at1, ae1, ad1), (at2, ae2, ad2) = k.alphas
            ft0, ft1, ft2 = self._pt
            el0, el1, el2 = self._pe
            fd0, fd1, fd2 = self._pd
            ft0 += at0 * (rt0 - ft0)
            ft1 += at1 * (rt1 - ft1)
            ft2 += at2 * (rt2 - ft2)
            fe0 = el0 + ae0 * ((ft0 - g0) - el0)
            fe1 = el1 + ae1 * ((ft1 - g1) - el1)
            fe2 = el2 + ae2 * ((ft2 - g2) - el2)
            if dt > 0.0:
                fd0 += ad0 * ((fe0 - el0) / dt - fd0)
                fd1 += ad1 * ((fe1 - el1) / dt - fd1)
                fd2 += ad2 * ((fe2 - el2) / dt - fd2)
        self._pt = (ft0, ft1, ft2)
        self._pe = (fe0, fe1, fe2)
        self._pd = (fd0, fd1, fd2)
        i0, i1, i2 = self._pi
        (kp0, ki0, kd0, kff0, imax0), (kp1, ki1, kd1, kff1, imax1), (kp2, ki2, kd2, kff2, imax2) = self._pidc
        if dt > 0.0:
            lim = self._limit_rp
            if ki0 > 0.0 and (not lim or (i0 > 0.0 and fe0 < 0.0) or (i0 < 0.0 and fe0 > 0.0)):
                i0 += fe0 * ki0 * dt
                i0 = imax0 if i0 > imax0 else (-imax0 if i0 < -imax0 else i0)
            if ki1 > 0.0 and (not lim or (i1 > 0.0 and fe1 < 0.0) or (i1 < 0.0 and fe1 > 0.0)):
                i1 += fe1 * ki1 * dt
                i1 = imax1 if i1 > imax1 else (-imax1 if i1 < -imax1 else i1)
            if ki2 > 0.0 and (not self._limit_yaw or (i2 > 0.0 and fe2 < 0.0) or (i2 < 0.0 and fe2 > 0.0)):
                i2 += fe2 * ki2 * dt
                i2 = imax2 if i2 > imax2 else (-imax2 if i2 < -imax2 else i2)
        if ki0 <= 0.0 or dt <= 0.0:
            i0 = 0.0
        if ki1 <= 0.0 or dt <= 0.0:
            i1 = 0.0
        if ki2 <= 0.0 or dt <= 0.0:
            i2 = 0.0
        self._pi = (i0, i1, i2)
        roll = fe0 * kp0 + i0 + fd0 * kd0 + ft0 * kff0
        pitch = fe1 * kp1 + i1 + fd1 * kd1 + ft1 * kff1
        yaw = fe2 * kp2 + i2 + fd2 * kd2 + ft2 * kff2

        # --- mixer: AP_MotorsMatrix::output_armed_stabilizing, compensation gain 1 ---
        mix = self._mix_min if on_ground else self._mix_man
        avg_max = throttle * (1.0 - mix) + self._hover * mix
        avg_max = throttle if avg_max < throttle else (1.0 if avg_max > 1.0 else avg_max)
        best_rpy = 0.5 if avg_max > 0.5 else avg_max
        # QUAD X factors (ROLL_FACTORS, PITCH_FACTORS): +-0.5, so each product is an exact half
        hr, hp = roll * 0.5, pitch * 0.5
        o0 = -hr + hp
        o1 = hr + -hp
        o2 = hr + hp
        o3 = -hr + -hp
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
        hy = yaw * 0.5  # YAW_FACTORS: +0.5 (MOT_1, MOT_2 CCW), -0.5 (MOT_3, MOT_4 CW)
        o0 += hy
        o1 += hy
        o2 += -hy
        o3 += -hy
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
            c1_, c2_, c3_, c4_ = self._t2a
            a0 = c1_ + math.sqrt(c2_ + c3_ * (t0_ if t0_ > 0.0 else 0.0)) * c4_
            a1 = c1_ + math.sqrt(c2_ + c3_ * (t1_ if t1_ > 0.0 else 0.0)) * c4_
            a2 = c1_ + math.sqrt(c2_ + c3_ * (t2_ if t2_ > 0.0 else 0.0)) * c4_
            a3 = c1_ + math.sqrt(c2_ + c3_ * (t3_ if t3_ > 0.0 else 0.0)) * c4_
        a0 = 0.0 if a0 < 0.0 else (1.0 if a0 > 1.0 else a0)
        a1 = 0.0 if a1 < 0.0 else (1.0 if a1 > 1.0 else a1)
        a2 = 0.0 if a2 < 0.0 else (1.0 if a2 > 1.0 else a2)
        a3 = 0.0 if a3 < 0.0 else (1.0 if a3 > 1.0 else a3)
        off, gain = self._pwm_off, self._pwm_gain
        self.pwm_us = (int(off + gain * a0 + 0.5), int(off + gain * a1 + 0.5), int(off + gain * a2 + 0.5),
                       int(off + gain * a3 + 0.5))
        return (a0, a1, a2, a3)
