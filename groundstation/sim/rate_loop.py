"""ArduCopter's onboard controller as it runs in ACRO, for the fake vehicle: rate shaping, attitude target,
rate PIDs, the X mixer and the thrust linearisation, on a flat state vector (it runs at 400 Hz inside the
physics loop); no MuJoCo, no clocks. One formulation,
``acro_update``: numba compiles it where it is installed (also into the physics' free-flight kernel), CPython runs
it where not (``GS_SIM_NO_JIT=1``); ``AcroController`` owns its memory.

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
* ``update_lift_max_from_batt_voltage`` and ``apply_thrust_curve_and_volt_scaling`` (AP_Motors_Thrust_Linearization):
  the battery's resting-voltage estimate (``S_BATT_V``, written by the physics; 0: no reading), constrained to
  [MOT_BAT_VOLT_MIN (at least 0.6 x MAX), MOT_BAT_VOLT_MAX] and low-passed at 0.5 Hz (one step per 1/loop_hz), is
  v = V / MOT_BAT_VOLT_MAX; lift_max = (1 - e) v + e v^2. The mixer works on roll, pitch, yaw, throttle and the
  throttle/hover mix times the compensation gain 1 / lift_max, and the thrust curve maps each motor's thrust t to
  the actuator a = inv_curve(lift_max t) / v (inv_curve the inverse of thrust = (1 - e) a + e a^2), then a in
  [MOT_SPIN_MIN, MOT_SPIN_MAX]. So a motor whose thrust is T_max curve(a v) (ArduCopter's model of the voltage)
  gives T_max t at any voltage. MOT_BAT_VOLT_MAX 0 (ArduCopter's default; SITL's copter.parm sets 12.8/9.6):
  v = lift_max = 1, no compensation. No air-density compensation (the fake flies at one altitude).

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
from typing import Any

import numpy as np

from controllers.jit import Kernel, jitable
from groundstation.sim import disturbances
from groundstation.sim.config import MotorConfig, RateLoopConfig
from groundstation.sim.disturbances import inverse_thrust_curve, thrust_curve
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


@jitable
def _lp_alpha(cutoff_hz: float, dt: float) -> float:
    """First-order low-pass coefficient (AP's calc_lowpass_alpha_dt); 1 when the filter is off."""
    if cutoff_hz <= 0.0 or dt <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)


@jitable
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


@jitable
def _clamp01(a: float) -> float:
    return 0.0 if a < 0.0 else (1.0 if a > 1.0 else a)


# state vector layout (float64)
_TGT = 0  # 0..2 shaped FRD rate target, rad/s
_ATT = 3  # 3..6 attitude target q_wxyz, FLU -> ENU
_PT, _PE, _PD, _PI = 7, 10, 13, 16  # AC_PID filtered target, error, derivative, integrator (roll, pitch, yaw)
_RESET, _LIM_RP, _LIM_Y, _ATT_ERR, _SPOOL = 19, 20, 21, 22, 23
S_BATT_V = 24  # in: the battery monitor's resting-voltage estimate, V (written by the physics; 0: no reading)
_BV_FILT, _LIFT = 25, 26  # the 0.5 Hz filtered voltage ratio V / MOT_BAT_VOLT_MAX, lift_max (AP_Motors' memory)
_N_STATE = 27
# constant vector layout (float64)
_C_TC, _C_ACC, _C_ALIM, _C_LD, _C_AP, _C_RMAX = 0, 1, 4, 7, 10, 13
_C_ONLY, _C_EXPO, _C_PWM_OFF, _C_PWM_GAIN, _C_YAW_HR = 16, 17, 18, 19, 20
_C_PWM_IDLE, _C_PWM_MIN, _C_HOVER, _C_MIX_MAN, _C_MIX_MIN = 21, 22, 23, 24, 25
_C_PID = 26  # 26..40: (p, i, d, ff, imax) roll, pitch, yaw
_C_FLT = 41  # 41..49: (fltt, flte, fltd) Hz roll, pitch, yaw
_C_BV_MAX, _C_BV_MIN, _C_BV_ALPHA = 50, 51, 52  # MOT_BAT_VOLT_MAX, the effective MIN, the 0.5 Hz filter's alpha
_N_CONST = 53
BATT_VOLT_FILT_HZ = 0.5  # AP_MOTORS_BATT_VOLT_FILT_HZ




def acro_constants(loop: RateLoopConfig, motors: MotorConfig) -> list[float]:
    """``acro_update``'s constants (the layout ``_C_*``) from the configuration."""
    c = [0.0] * _N_CONST
    c[_C_TC] = loop.input_tc_s
    c[_C_ACC:_C_ACC + 3] = loop.accel_max_rad_s2
    for i, acc in enumerate(loop.accel_max_rad_s2):
        lo, hi = (_ACCEL_RP_CTRL_MIN, _ACCEL_RP_CTRL_MAX) if i < 2 else (_ACCEL_Y_CTRL_MIN, _ACCEL_Y_CTRL_MAX)
        lm = min(max(acc / 2.0, lo), hi) if acc > 0.0 else 0.0  # sqrt_controller's second-order limit
        c[_C_ALIM + i] = lm
        p = loop.angle_p[i]
        # sqrt_controller's linear region: |e| <= lim / p^2 (there it is e p; p dt < 1, no overshoot clamp needed)
        c[_C_LD + i] = (lm / (p * p) if p > 0.0 else 0.0) if lm > 0.0 else math.inf
    c[_C_AP:_C_AP + 3] = loop.angle_p
    c[_C_RMAX:_C_RMAX + 3] = loop.rate_max_rad_s
    c[_C_ONLY] = 1.0 if loop.rate_loop_only else 0.0
    c[_C_EXPO] = motors.mot_thst_expo
    m = motors
    c[_C_PWM_OFF] = m.mot_pwm_min_us + (m.mot_pwm_max_us - m.mot_pwm_min_us) * m.mot_spin_min
    c[_C_PWM_GAIN] = (m.mot_pwm_max_us - m.mot_pwm_min_us) * (m.mot_spin_max - m.mot_spin_min)
    c[_C_YAW_HR] = m.mot_yaw_headroom * 0.001
    # MOT_SPIN_ARM (0.10) when idling on the ground
    c[_C_PWM_IDLE] = int(round(m.mot_pwm_min_us + (m.mot_pwm_max_us - m.mot_pwm_min_us) * 0.10))
    c[_C_PWM_MIN] = m.mot_pwm_min_us
    c[_C_HOVER] = m.mot_thst_hover
    c[_C_MIX_MAN] = loop.thr_mix_man
    c[_C_MIX_MIN] = loop.thr_mix_min
    for j, pid in enumerate((loop.roll, loop.pitch, loop.yaw)):
        c[_C_PID + 5 * j:_C_PID + 5 * j + 5] = (pid.p, pid.i, pid.d, pid.ff, pid.imax)
        c[_C_FLT + 3 * j:_C_FLT + 3 * j + 3] = (pid.fltt_hz, pid.flte_hz, pid.fltd_hz)
    c[_C_BV_MAX] = m.mot_bat_volt_max
    c[_C_BV_MIN] = max(m.mot_bat_volt_min, 0.6 * m.mot_bat_volt_max)  # ArduCopter raises MIN to 0.6 x MAX
    c[_C_BV_ALPHA] = _lp_alpha(BATT_VOLT_FILT_HZ, 1.0 / loop.loop_hz)  # filtered at the loop rate's fixed dt
    return [float(x) for x in c]


@jitable
def _relax(s: Any, bw: float, bx: float, by: float, bz: float, spool: float,
           pwm: float) -> tuple[float, float, float, float, float, float, float, float, float, float]:
    """Motors stopped or idling (``spool`` 0 SHUT_DOWN, 1 GROUND_IDLE, all at ``pwm``): I terms and the rate target
    zero, the attitude target at the body's, no attitude error."""
    s[_PI] = s[_PI + 1] = s[_PI + 2] = 0.0
    s[_ATT], s[_ATT + 1], s[_ATT + 2], s[_ATT + 3] = bw, bx, by, bz
    s[_TGT] = s[_TGT + 1] = s[_TGT + 2] = 0.0
    s[_ATT_ERR] = 0.0
    s[_SPOOL] = spool
    return (0.0, 0.0, 0.0, 0.0, pwm, pwm, pwm, pwm, spool, 0.0)


@jitable
def acro_update(s: Any, c: Any, armed: bool, r0: float, r1: float, r2: float,
            throttle_01: float, bw: float, bx: float, by: float, bz: float, g0: float, g1: float, g2: float,
            on_ground: bool, dt: float) -> tuple[float, float, float, float, float, float, float, float, float, float]:
    """One tick of ArduCopter's ACRO controller and mixer (see the module doc) on the state vector ``s`` (updated in
    place) with the constants ``c`` (``acro_constants``), the FRD rate target ``r0..r2``, the throttle, the body
    attitude ``bw..bz`` (FLU -> ENU), the FRD gyro ``g0..g2``: (a0..a3, pwm0..3, spool, att_error).

    The one formulation of the controller: numba compiles it where it is installed (``controllers.jit``, with the
    physics' free-flight kernel, ``physics_jit``), CPython runs it where not (``GS_SIM_NO_JIT=1``; ``s`` and ``c``
    are then lists). ``AcroController`` owns the memory."""
    # update_lift_max_from_batt_voltage: every tick, armed or not (AP_MotorsMulticopter::output)
    vb, vmax, vmin = s[S_BATT_V], c[_C_BV_MAX], c[_C_BV_MIN]
    if vmax <= 0.0 or vmin >= vmax or vb < 0.25 * vmin:
        s[_BV_FILT] = 1.0  # disabled, misconfigured or no reading: no compensation
        s[_LIFT] = 1.0
    else:
        vb = vmin if vb < vmin else (vmax if vb > vmax else vb)
        vf = s[_BV_FILT] + c[_C_BV_ALPHA] * (vb / vmax - s[_BV_FILT])
        s[_BV_FILT] = vf
        s[_LIFT] = thrust_curve(vf, c[_C_EXPO])
    if not armed:
        s[_RESET] = 1.0  # SHUT_DOWN: PIDs reset
        return _relax(s, bw, bx, by, bz, 0.0, c[_C_PWM_MIN])
    throttle = 0.0 if throttle_01 < 0.0 else (1.0 if throttle_01 > 1.0 else throttle_01)
    if throttle <= 0.0 and on_ground:
        # ArduCopter ACRO, spool GROUND_IDLE: reset yaw target and I terms, hold the attitude target
        return _relax(s, bw, bx, by, bz, 1.0, c[_C_PWM_IDLE])
    s[_SPOOL] = 2.0  # THROTTLE_UNLIMITED

    # --- input shaping: acceleration-limited rate target ---
    tc = c[_C_TC]
    k_tc = (dt / tc if dt < tc else 1.0) if tc > 0.0 else 1.0
    t0, t1, t2 = s[_TGT], s[_TGT + 1], s[_TGT + 2]
    d0 = t0 + (r0 - t0) * k_tc
    d1 = t1 + (r1 - t1) * k_tc
    d2 = t2 + (r2 - t2) * k_tc
    acc = c[_C_ACC]
    st = acc * dt if acc > 0.0 else math.inf
    d0 = t0 + st if d0 > t0 + st else (t0 - st if d0 < t0 - st else d0)
    acc = c[_C_ACC + 1]
    st = acc * dt if acc > 0.0 else math.inf
    d1 = t1 + st if d1 > t1 + st else (t1 - st if d1 < t1 - st else d1)
    acc = c[_C_ACC + 2]
    st = acc * dt if acc > 0.0 else math.inf
    d2 = t2 + st if d2 > t2 + st else (t2 - st if d2 < t2 - st else d2)
    s[_TGT], s[_TGT + 1], s[_TGT + 2] = d0, d1, d2

    if c[_C_ONLY] != 0.0:
        rt0, rt1, rt2 = d0, d1, d2
        s[_ATT], s[_ATT + 1], s[_ATT + 2], s[_ATT + 3] = bw, bx, by, bz
        s[_ATT_ERR] = 0.0
    else:
        vx, vy, vz = d0, -d1, -d2
        ang = math.sqrt(vx * vx + vy * vy + vz * vz) * dt
        aw, ax, ay, az = s[_ATT], s[_ATT + 1], s[_ATT + 2], s[_ATT + 3]
        if ang > 1e-12:
            sh = math.sin(0.5 * ang) / ang * dt
            cw, cx, cy, cz = math.cos(0.5 * ang), vx * sh, vy * sh, vz * sh
            aw, ax, ay, az = (aw * cw - ax * cx - ay * cy - az * cz, aw * cx + ax * cw + ay * cz - az * cy,
                              aw * cy - ax * cz + ay * cw + az * cx, aw * cz + ax * cy - ay * cx + az * cw)
            n = 1.0 / math.sqrt(aw * aw + ax * ax + ay * ay + az * az)
            aw, ax, ay, az = aw * n, ax * n, ay * n, az * n
            s[_ATT], s[_ATT + 1], s[_ATT + 2], s[_ATT + 3] = aw, ax, ay, az
        ew = bw * aw + bx * ax + by * ay + bz * az
        ex = bw * ax - bx * aw - by * az + bz * ay
        ey = bw * ay + bx * az - by * aw - bz * ax
        ez = bw * az - bx * ay + by * ax - bz * aw
        if ew < 0.0:
            ew, ex, ey, ez = -ew, -ex, -ey, -ez
        sn = math.sqrt(ex * ex + ey * ey + ez * ez)
        angle = 2.0 * math.atan2(sn, ew)
        kk = angle / sn if sn > 1e-12 else 2.0
        s[_ATT_ERR] = angle
        e0, e1, e2 = ex * kk, -ey * kk, -ez * kk
        ylim = _ACCEL_Y_CTRL_MAX / c[_C_AP + 2] if c[_C_AP + 2] > 0.0 else math.inf
        if e2 > ylim or e2 < -ylim:
            # thrust_heading_rotation_angles: the heading error is limited to ACCEL_Y_CONTROLLER_MAX / ANG_YAW_P
            # and the target moved there (body * q_err), so it cannot run away while yaw saturates
            e2 = ylim if e2 > 0.0 else -ylim
            th = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            sh = math.sin(0.5 * th) / th
            ew, ex, ey, ez = math.cos(0.5 * th), e0 * sh, -e1 * sh, -e2 * sh
            s[_ATT], s[_ATT + 1], s[_ATT + 2], s[_ATT + 3] = (
                bw * ew - bx * ex - by * ey - bz * ez, bw * ex + bx * ew + by * ez - bz * ey,
                bw * ey - bx * ez + by * ew + bz * ex, bw * ez + bx * ey - by * ex + bz * ew)
        ap, ld = c[_C_AP], c[_C_LD]
        c0 = e0 * ap if -ld <= e0 <= ld else sqrt_controller(e0, ap, c[_C_ALIM], dt)
        ap, ld = c[_C_AP + 1], c[_C_LD + 1]
        c1 = e1 * ap if -ld <= e1 <= ld else sqrt_controller(e1, ap, c[_C_ALIM + 1], dt)
        ap, ld = c[_C_AP + 2], c[_C_LD + 2]
        c2 = e2 * ap if -ld <= e2 <= ld else sqrt_controller(e2, ap, c[_C_ALIM + 2], dt)
        tx = 2.0 * (ey * vz - ez * vy)
        ty = 2.0 * (ez * vx - ex * vz)
        tz = 2.0 * (ex * vy - ey * vx)
        rt0 = c0 + vx + ew * tx + (ey * tz - ez * ty)
        rt1 = c1 - (vy + ew * ty + (ez * tx - ex * tz))
        rt2 = c2 - (vz + ew * tz + (ex * ty - ey * tx))
    rmax = c[_C_RMAX]
    if rmax > 0.0:
        rt0 = min(max(rt0, -rmax), rmax)
    rmax = c[_C_RMAX + 1]
    if rmax > 0.0:
        rt1 = min(max(rt1, -rmax), rmax)
    rmax = c[_C_RMAX + 2]
    if rmax > 0.0:
        rt2 = min(max(rt2, -rmax), rmax)

    # --- rate PIDs (AC_PID::update_all) ---
    if s[_RESET] != 0.0:
        s[_RESET] = 0.0
        s[_PT], s[_PT + 1], s[_PT + 2] = rt0, rt1, rt2
        s[_PE], s[_PE + 1], s[_PE + 2] = rt0 - g0, rt1 - g1, rt2 - g2
        s[_PD] = s[_PD + 1] = s[_PD + 2] = 0.0
    else:
        for j in range(3):
            rt = rt0 if j == 0 else (rt1 if j == 1 else rt2)
            g = g0 if j == 0 else (g1 if j == 1 else g2)
            a_t = _lp_alpha(c[_C_FLT + 3 * j], dt)
            a_e = _lp_alpha(c[_C_FLT + 3 * j + 1], dt)
            a_d = _lp_alpha(c[_C_FLT + 3 * j + 2], dt)
            el = s[_PE + j]
            ft = s[_PT + j] + a_t * (rt - s[_PT + j])
            s[_PT + j] = ft
            fe = el + a_e * ((ft - g) - el)
            s[_PE + j] = fe
            if dt > 0.0:
                s[_PD + j] = s[_PD + j] + a_d * ((fe - el) / dt - s[_PD + j])
    roll = pitch = yaw = 0.0
    for j in range(3):
        kp, ki, kd, kff, imax = (c[_C_PID + 5 * j], c[_C_PID + 5 * j + 1], c[_C_PID + 5 * j + 2],
                                 c[_C_PID + 5 * j + 3], c[_C_PID + 5 * j + 4])
        err = s[_PE + j]
        if ki > 0.0 and dt > 0.0:
            i = s[_PI + j]
            limit = s[_LIM_Y] != 0.0 if j == 2 else s[_LIM_RP] != 0.0
            if not limit or (i > 0.0 and err < 0.0) or (i < 0.0 and err > 0.0):
                i += err * ki * dt
                s[_PI + j] = imax if i > imax else (-imax if i < -imax else i)
        else:
            s[_PI + j] = 0.0
        o = err * kp + s[_PI + j] + s[_PD + j] * kd + s[_PT + j] * kff
        if j == 0:
            roll = o
        elif j == 1:
            pitch = o
        else:
            yaw = o

    # --- mixer: AP_MotorsMatrix::output_armed_stabilizing, on the inputs times the compensation gain ---
    lift = s[_LIFT]
    cgain = 1.0 / lift if lift > 0.0 else 1.0
    roll, pitch, yaw = roll * cgain, pitch * cgain, yaw * cgain
    thr_max = cgain  # _throttle_thrust_max (1: no MOT_BAT_CURR_MAX) x the gain
    mix = c[_C_MIX_MIN] if on_ground else c[_C_MIX_MAN]
    avg_max = (throttle * (1.0 - mix) + c[_C_HOVER] * mix) * cgain
    throttle = throttle * cgain
    avg_max = throttle if avg_max < throttle else (thr_max if avg_max > thr_max else avg_max)
    best_rpy = 0.5 if avg_max > 0.5 else avg_max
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
    if yaw_allowed < c[_C_YAW_HR]:
        yaw_allowed = c[_C_YAW_HR]
    if yaw > yaw_allowed:
        yaw, limit_yaw = yaw_allowed, True
    elif yaw < -yaw_allowed:
        yaw, limit_yaw = -yaw_allowed, True
    hy = yaw * 0.5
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
    s[_LIM_RP] = 1.0 if limit_rp else 0.0
    s[_LIM_Y] = 1.0 if limit_yaw else 0.0
    t0_ = base + rpy_scale * o0
    t1_ = base + rpy_scale * o1
    t2_ = base + rpy_scale * o2
    t3_ = base + rpy_scale * o3
    # apply_thrust_curve_and_volt_scaling: inv_curve(lift_max t) / v (thrust_in constrained to [0, 1])
    t0_ = 0.0 if t0_ < 0.0 else (1.0 if t0_ > 1.0 else t0_)
    t1_ = 0.0 if t1_ < 0.0 else (1.0 if t1_ > 1.0 else t1_)
    t2_ = 0.0 if t2_ < 0.0 else (1.0 if t2_ > 1.0 else t2_)
    t3_ = 0.0 if t3_ < 0.0 else (1.0 if t3_ > 1.0 else t3_)
    vf = s[_BV_FILT]
    bscale = 1.0 / vf if vf > 0.0 else 1.0
    e = c[_C_EXPO]
    a0 = _clamp01(inverse_thrust_curve(lift * t0_, e) * bscale)
    a1 = _clamp01(inverse_thrust_curve(lift * t1_, e) * bscale)
    a2 = _clamp01(inverse_thrust_curve(lift * t2_, e) * bscale)
    a3 = _clamp01(inverse_thrust_curve(lift * t3_, e) * bscale)
    off, gain = c[_C_PWM_OFF], c[_C_PWM_GAIN]
    # ESC PWM = int(x + 0.5): x > 0 here, so truncation = floor
    return (a0, a1, a2, a3, math.floor(off + gain * a0 + 0.5), math.floor(off + gain * a1 + 0.5),
            math.floor(off + gain * a2 + 0.5), math.floor(off + gain * a3 + 0.5), 2.0, s[_ATT_ERR])


def _acro_signature(nt: Any) -> tuple[Any, ...]:
    f, b, a = nt.float64, nt.boolean, nt.float64[::1]
    return (a, a, b, f, f, f, f, f, f, f, f, f, f, f, b, f)


ACRO_KERNEL = Kernel(acro_update, _acro_signature, (disturbances,), env="GS_SIM_NO_JIT")
"""``acro_update`` compiled for ``AcroController``'s float64 vectors (``controllers.jit``; ``GS_SIM_NO_JIT``); it
inlines ``disturbances``' thrust curve and its inverse (the callees whose change flushes its cache)."""
SPOOLS = (SpoolState.SHUT_DOWN, SpoolState.GROUND_IDLE, SpoolState.THROTTLE_UNLIMITED)


class AcroController:
    """ArduCopter's attitude + rate controller and motor mixer in ACRO (see the module docstring): the memory of
    ``acro_update``.

    ``update`` takes the pilot's FRD body-rate target (after ACRO_RP_RATE/expo, done by the autopilot), the
    throttle in [0, 1] (normalised thrust, before MOT_THST_EXPO), the FLU->ENU attitude and the FRD gyro, and
    returns the four ESC actuator values (thrust-curve input in [0, 1], MOT_1..4). The ESC PWMs, the spool
    state and the attitude error of that tick are then in ``pwm_us``, ``spool`` and ``att_error_rad``.

    ``compiled``: ``acro_update`` runs compiled (numba installed, ``GS_SIM_NO_JIT`` unset; then the state and the
    constants are float64 vectors, which the physics' free-flight kernel also works on), else in CPython (lists).
    The compilation (or its load from numba's disk cache, ~0.5 s) happens here, not on the first tick of a run.
    """

    __slots__ = ("_kernel", "_s", "_c", "compiled", "spool", "pwm_us", "att_error_rad")

    def __init__(self, loop: RateLoopConfig, motors: MotorConfig) -> None:
        self._kernel = ACRO_KERNEL.entry()
        self.compiled = self._kernel is not acro_update
        c = acro_constants(loop, motors)
        s = [0.0] * _N_STATE
        s[_ATT] = 1.0
        s[_RESET] = 1.0
        s[_BV_FILT] = 1.0  # AP_Motors: batt_voltage_filt.reset(1.0), lift_max 1
        s[_LIFT] = 1.0
        self._c: Any = np.array(c) if self.compiled else c
        self._s: Any = np.array(s) if self.compiled else s
        self.spool = SpoolState.SHUT_DOWN
        m = motors.mot_pwm_min_us
        self.pwm_us: tuple[int, int, int, int] = (m, m, m, m)
        self.att_error_rad = 0.0

    @property
    def attitude_target_q_wxyz(self) -> Quat:
        s = self._s
        return (float(s[_ATT]), float(s[_ATT + 1]), float(s[_ATT + 2]), float(s[_ATT + 3]))

    @property
    def rate_target_frd_rad_s(self) -> Vec3:
        s = self._s
        return (float(s[_TGT]), float(s[_TGT + 1]), float(s[_TGT + 2]))

    def set_battery_voltage(self, resting_v: float, settle: bool = False) -> None:
        """The battery monitor's resting-voltage estimate (V; 0: no reading) the next ticks compensate for.
        ``settle``: also put the 0.5 Hz filter at rest on it (an autopilot that has been running on this battery)."""
        s, c = self._s, self._c
        s[S_BATT_V] = float(resting_v)
        if settle:
            vb, vmax, vmin = s[S_BATT_V], c[_C_BV_MAX], c[_C_BV_MIN]
            if vmax <= 0.0 or vmin >= vmax or vb < 0.25 * vmin:
                s[_BV_FILT] = s[_LIFT] = 1.0
            else:
                vf = min(max(vb, vmin), vmax) / vmax
                s[_BV_FILT] = vf
                s[_LIFT] = thrust_curve(vf, c[_C_EXPO])

    @property
    def lift_max(self) -> float:
        """AP_Motors' lift_max of the last tick (1: no voltage compensation)."""
        return float(self._s[_LIFT])

    @property
    def batt_voltage_ratio(self) -> float:
        """The filtered V / MOT_BAT_VOLT_MAX of the last tick (1: no voltage compensation)."""
        return float(self._s[_BV_FILT])

    def integrators(self) -> Vec3:
        """The three rate PIDs' I terms (roll, pitch, yaw; normalised thrust units)."""
        s = self._s
        return (float(s[_PI]), float(s[_PI + 1]), float(s[_PI + 2]))

    def update(self, armed: bool, rate_sp_frd: Vec3, throttle_01: float, q_body: Quat, gyro_frd: Vec3,
               on_ground: bool, dt: float) -> tuple[float, float, float, float]:
        # float()/bool() on the commands: the compiled signature's types whatever number types the caller used (the
        # attitude, gyro and dt come from the physics as floats)
        a0, a1, a2, a3, p0, p1, p2, p3, spool, err = self._kernel(
            self._s, self._c, bool(armed), float(rate_sp_frd[0]), float(rate_sp_frd[1]), float(rate_sp_frd[2]),
            float(throttle_01), q_body[0], q_body[1], q_body[2], q_body[3], gyro_frd[0], gyro_frd[1], gyro_frd[2],
            bool(on_ground), dt)
        self.pwm_us = (int(p0), int(p1), int(p2), int(p3))
        self.spool = SPOOLS[int(spool)]
        self.att_error_rad = err
        return (a0, a1, a2, a3)
