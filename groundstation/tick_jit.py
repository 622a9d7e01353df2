"""The numeric core of the control tick compiled with numba: the same arithmetic as the pure-Python reference.

Issue 4 budgets the tick (estimate + controller + command encode + send) at 100 us. In CPython most of it is
interpretive overhead, and in the running runtime the caches are cold at every tick (the event loop serves the
REST clients, the telemetry and the recorder between two ticks), so every bytecode, attribute look-up and small
object counts several times its tight-loop cost. The kernels here run the identical floating-point operations,
in the same order, as one compiled call each (numba ``njit``, no fastmath: no reassociation, no fused
multiply-add; sqrt is IEEE, sin and cos are the C library's, as CPython's ``math``), so they give bit-identical
results (tests/test_tick_jit.py checks that over random states reaching every branch):

* ``JitFlightController``: ``controllers.flight.FlightController`` (the reference: cited equations, mypy
  strict, tested against finite differences) with ``step`` running the kernel ``_flight_step`` for the analytic
  omega* mode (the numeric mode, a configuration of the thesis's chapter 10, runs the reference's own step);
* ``JitRcOverrideBackend``: ``link.backends.RcOverrideBackend.encode``'s numbers (sticks, PWM, flown rates,
  thrust demand, throttle curve inverse) in ``_rc_encode``.

(The estimator and the pose guard compile their own one function each: ``estimator._estimate``,
``pose_guard._gate``, through ``controllers.jit``.)

Each subclass runs the reference itself wherever the kernel does not cover a case (errors and their messages,
restarts, a pose or a stick vector at a limit where CPython's ``math.hypot``, which is not the C library's,
decides): the kernels cover the steady flight, the reference everything else. They are built by
``make_flight_controller`` and ``make_rc_backend``.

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

from controllers._fastinit import fast_constructor
from controllers.flight import _NO_FLAGS, UC_DEGENERATE_M_S2, ControllerInputError, FlightController
from controllers.types import ControlFlags, ControllerConfig, ControlOutput, FlightGains, FlightState, Setpoint
from groundstation.interfaces import RateThrustCommand
from groundstation.link.backends import (
    RC_IGNORE,
    CommandValueError,
    RcOverride,
    RcOverrideBackend,
    _make_rc,
    arm_pwm_from_angle,
)
from groundstation.link.config import AcroRates, LinkConfig

try:  # numba is a declared dependency; the pure-Python reference is the fallback (identical results)
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only where numba is missing
    _numba = None

_INF, _NAN, _isfinite = math.inf, math.nan, math.isfinite
_make_output = fast_constructor(ControlOutput, 13)
_make_flags = fast_constructor(ControlFlags, 5)


def jit_available() -> bool:
    """numba imports and ``GS_NO_JIT`` is not set."""
    return _numba is not None and not os.environ.get("GS_NO_JIT")


def _njit(fn: Any) -> Any:
    """numba.njit (lazy: compiled for a signature by ``_entry``), cached on disk; identity without numba."""
    if _numba is None:
        return fn
    return _numba.njit(cache=True, fastmath=False, error_model="python")(fn)


# ----------------------------------------------------------------------------------------------- flight controller
def _bounded_axis(p: float, v: float, kb: float, kc: float, kc3: float, c: float) -> tuple[float, float, float,
                                                                                        float, float]:
    """``controllers.saturation.bounded_axis``, operation for operation."""
    c2 = c * c
    qp = c2 + p * p
    rqp = math.sqrt(qp)
    sg = kc * p / rqp
    sg1 = kc3 / (qp * rqp)
    sg2 = -3.0 * p * sg1 / qp
    Vp = kb * kc * p * p / (rqp + c)
    if -1.0 <= v <= 1.0:
        s = v + sg
        qs = c2 + s * s
        rqs = math.sqrt(qs)
        rho1 = kc3 / (qs * rqs)
        u = -kb * sg - sg1 * v - kc * s / rqs
        return (u, -kb * sg1 - sg2 * v - rho1 * sg1, -sg1 - rho1, s, Vp + 0.5 * s * s)
    if v > 2.0:
        om, om1, om2 = (3.0 * v * v - 3.0 * v + 7.0) / 6.0, v - 0.5, 1.0
    elif v > 1.0:
        om, om1, om2 = (v * v * v - 3.0 * v * v + 9.0 * v - 1.0) / 6.0, (3.0 * v * v - 6.0 * v + 9.0) / 6.0, v - 1.0
    elif v < -2.0:
        om, om1, om2 = -(3.0 * v * v + 3.0 * v + 7.0) / 6.0, -v - 0.5, -1.0
    else:
        om, om1, om2 = (v * v * v + 3.0 * v * v + 9.0 * v + 1.0) / 6.0, (3.0 * v * v + 6.0 * v + 9.0) / 6.0, v + 1.0
    s = om + sg
    s2 = s * s
    r = (v + sg) / s
    dr_dp = sg1 * (om - v) / s2
    dr_dv = (s - (v + sg) * om1) / s2
    qs = c2 + s2
    rqs = math.sqrt(qs)
    rho1 = kc3 / (qs * rqs)
    inv1 = 1.0 / om1
    u = -kb * r * sg * inv1 - sg1 * v * inv1 - kc * s / rqs
    du_dp = -kb * (dr_dp * sg + r * sg1) * inv1 - sg2 * v * inv1 - rho1 * sg1
    du_dv = (-kb * sg * (dr_dv * om1 - r * om2) - sg1 * (om1 - v * om2)) * inv1 * inv1 - rho1 * om1
    return (u, du_dp, du_dv, s * om1, Vp + 0.5 * s2)


_bounded_axis_jit = _njit(_bounded_axis)


def _flight_step(p: Any, v: Any, R: Any, rp: Any, rv: Any, ra: Any, rj: Any, yaw_s: float, yaw_rate: float,
                 dt_s: float, mass_kg: float, freeze: bool, k: Any, modes: Any, dh: Any, nsl: Any) -> Any:
    """``FlightController.step`` (analytic omega*) on plain tuples, operation for operation (see its comments).

    ``k``: the controller's ``_k`` gain scalars then its ``_ub_limit`` and ``_mu3``; ``modes``: (bounded,
    heading, integral). Returns (status, the twelve ControlOutput fields before the flags, the five flag fields,
    any flag set): status 0 ok, 1 bad dt/mass (nothing computed), 2 non-finite result (state not to commit)."""
    gm, kb, kc, kc3, ct, k1, k2, ks, kn, ky, wmax, kix, kiy, kiz, mx, my, mz, lim, mu3 = k
    bounded, heading, integral = modes
    z3 = (0.0, 0.0, 0.0)
    nf3 = (False, False, False)
    if not (0.0 < dt_s < _INF and 0.0 < mass_kg < _INF):
        return (1, (0.0, 0.0, z3, z3, z3, z3, z3, z3, 0.0, 0.0, z3, z3), (nf3, False, False, False, nf3), False)
    px, py, pz = p
    vx, vy, vz = v
    (r11, r12, r13), (r21, r22, r23), (r31, r32, r33) = R
    rpx, rpy, rpz = rp
    rvx, rvy, rvz = rv
    ax, ay, az = ra
    jx, jy, jz = rj
    epx, epy, epz = px - rpx, py - rpy, pz - rpz
    evx, evy, evz = vx - rvx, vy - rvy, vz - rvz
    any_sat = False
    sat = nf3
    if bounded:
        ubx, dpx, dvx, wx, Vx = _bounded_axis_jit(epx, evx, kb, kc, kc3, ct)
        uby, dpy, dvy, wy, Vy = _bounded_axis_jit(epy, evy, kb, kc, kc3, ct)
        ubz, dpz, dvz, wz, Vz = _bounded_axis_jit(epz, evz, kb, kc, kc3, ct)
        V2 = Vx + Vy + Vz
        if abs(ubx) > lim or abs(uby) > lim or abs(ubz) > lim:
            sat = (abs(ubx) > lim, abs(uby) > lim, abs(ubz) > lim)
            any_sat = True
    else:
        kp, kd = 2.0 * k1 * k2, k1 + k2
        ubx, uby, ubz = -kp * epx - kd * evx, -kp * epy - kd * evy, -kp * epz - kd * evz
        dpx = dpy = dpz = -kp
        dvx = dvy = dvz = -kd
        wx, wy, wz = evx + k1 * epx, evy + k1 * epy, evz + k1 * epz
        V2 = 0.5 * k1 * k2 * (epx * epx + epy * epy + epz * epz) + 0.5 * (wx * wx + wy * wy + wz * wz)
    dhx, dhy, dhz = dh
    ucx, ucy, ucz = ax + ubx - dhx, ay + uby - dhy, az + gm + ubz - dhz
    nuc = math.sqrt(ucx * ucx + ucy * ucy + ucz * ucz)
    nx, ny, nz = r13, r23, r33
    T = nx * ucx + ny * ucy + nz * ucz
    degenerate = not nuc > UC_DEGENERATE_M_S2
    inv_nuc = 0.0
    if degenerate:
        nsx, nsy, nsz = nsl
    else:
        inv_nuc = 1.0 / nuc
        nsx, nsy, nsz = ucx * inv_nuc, ucy * inv_nuc, ucz * inv_nuc
    n_ns = nx * nsx + ny * nsy + nz * nsz
    V3 = V2 + mu3 * (1.0 - n_ns)
    if degenerate:
        w3x, w3y, w3z = wx, wy, wz
    else:
        c3 = mu3 * inv_nuc
        w3x = wx - c3 * dvx * (nx - nsx * n_ns)
        w3y = wy - c3 * dvy * (ny - nsy * n_ns)
        w3z = wz - c3 * dvz * (nz - nsz * n_ns)
    clipped = nf3
    any_clip = False
    if integral and not freeze:
        ddx, ddy, ddz = kix * w3x, kiy * w3y, kiz * w3z
        nhx, nhy, nhz = dhx + dt_s * ddx, dhy + dt_s * ddy, dhz + dt_s * ddz
        if nhx >= mx or nhx <= -mx or nhy >= my or nhy <= -my or nhz >= mz or nhz <= -mz:
            nhx = mx if nhx > mx else (-mx if nhx < -mx else nhx)
            nhy = my if nhy > my else (-my if nhy < -my else nhy)
            nhz = mz if nhz > mz else (-mz if nhz < -mz else nhz)
            clipped = (abs(nhx) >= mx, abs(nhy) >= my, abs(nhz) >= mz)
            any_clip = True
            ddx, ddy, ddz = (nhx - dhx) / dt_s, (nhy - dhy) / dt_s, (nhz - dhz) / dt_s
    else:
        ddx = ddy = ddz = 0.0
        nhx, nhy, nhz = dhx, dhy, dhz
    edx, edy, edz = T * nx - ax + dhx, T * ny - ay + dhy, T * nz - gm - az + dhz
    ucdx = jx + dpx * evx + dvx * edx - ddx
    ucdy = jy + dpy * evy + dvy * edy - ddy
    ucdz = jz + dpz * evz + dvz * edz - ddz
    if degenerate:
        osx = osy = osz = 0.0
    else:
        osx = (nsy * ucdz - nsz * ucdy) * inv_nuc
        osy = (nsz * ucdx - nsx * ucdz) * inv_nuc
        osz = (nsx * ucdy - nsy * ucdx) * inv_nuc
    kv = ks * nuc
    oax = osx - kv * (ny * wz - nz * wy) - kn * (nsy * nz - nsz * ny)
    oay = osy - kv * (nz * wx - nx * wz) - kn * (nsz * nx - nsx * nz)
    oaz = osz - kv * (nx * wy - ny * wx) - kn * (nsx * ny - nsy * nx)
    guard = False
    if heading:
        kk = nx * oax + ny * oay + nz * oaz
        pax, pay, paz = oax - kk * nx, oay - kk * ny, oaz - kk * nz
        q_a = r12 * pax + r22 * pay + r32 * paz
        c_th = math.sqrt(r32 * r32 + r33 * r33)
        if c_th > 1e-12:
            s_ph, c_ph = r32 / c_th, r33 / c_th
            sin_err = (r21 * math.cos(yaw_s) - r11 * math.sin(yaw_s)) / c_th
        else:
            s_ph, c_ph, sin_err = 0.0, 1.0, 0.0
        nu = yaw_rate - ky * sin_err
        num = nu * c_th - q_a * s_ph
        if abs(num) < wmax * abs(c_ph):
            omega_y = num / c_ph
        else:
            omega_y = math.copysign(wmax, num) * (1.0 if c_ph >= 0.0 else -1.0) if num == num else num
            guard = True
        ox, oy, oz = pax + omega_y * nx, pay + omega_y * ny, paz + omega_y * nz
    else:
        ox, oy, oz = oax, oay, oaz
    obx = r11 * ox + r21 * oy + r31 * oz
    oby = r12 * ox + r22 * oy + r32 * oz
    obz = r13 * ox + r23 * oy + r33 * oz
    any_flag = degenerate or guard or freeze or any_clip or any_sat
    ok = math.isfinite(mass_kg * T + obx + oby + obz + ox + oy + oz + V3 + nhx + nhy + nhz)
    return (0 if ok else 2,
            (T, mass_kg * T, (nsx, nsy, nsz), (ucx, ucy, ucz), (ox, oy, oz), (obx, oby, obz), (epx, epy, epz),
             (evx, evy, evz), V2, V3, (nhx, nhy, nhz), (ddx, ddy, ddz)),
            (clipped, freeze, guard, degenerate, sat), any_flag)


_flight_step_jit = _njit(_flight_step)


def _flight_signature() -> Any:
    from numba import types as nt

    f, b = nt.float64, nt.boolean
    v3 = nt.UniTuple(f, 3)
    return (v3, v3, nt.UniTuple(v3, 3), v3, v3, v3, v3, f, f, f, f, b, nt.UniTuple(f, 19), nt.UniTuple(b, 3), v3,
            v3)


_flight_entry: Any = None


def _flight_kernel() -> Any:
    global _flight_entry
    if _flight_entry is None:
        sig = _flight_signature()
        _flight_step_jit.compile(sig)
        _flight_entry = _flight_step_jit.overloads[sig].entry_point
    return _flight_entry


class JitFlightController(FlightController):
    """``FlightController`` whose ``step`` is the compiled kernel (analytic omega*; see the module doc)."""

    __slots__ = ("_kernel", "_kargs", "_modes")

    def __init__(self, gains: FlightGains | None = None, config: ControllerConfig | None = None,
                 a_ref_max_m_s2: float = 0.0) -> None:
        super().__init__(gains, config, a_ref_max_m_s2)
        self._kernel = None if self._numeric else _flight_kernel()
        self._kargs = tuple(float(x) for x in (*self._k, self._ub_limit, self._mu3))
        self._modes = (self._bounded, self._heading, self._integral)

    def step(self, state: FlightState, ref: Setpoint, dt_s: float, mass_kg: float,
             freeze_integral: bool = False) -> ControlOutput:
        kernel = self._kernel
        if kernel is None:
            return super().step(state, ref, dt_s, mass_kg, freeze_integral)
        try:
            status, f, fl, any_flag = kernel(state.p_m, state.v_m_s, state.R_wb, ref.p_m, ref.v_m_s, ref.a_m_s2,
                                             ref.j_m_s3, ref.yaw_rad, ref.yaw_rate_rad_s, dt_s, mass_kg,
                                             freeze_integral, self._kargs, self._modes, self._dh, self._n_star_last)
        except TypeError:  # not the compiled signature's types (a list for a tuple...): the reference
            return super().step(state, ref, dt_s, mass_kg, freeze_integral)
        if status:
            if status == 1:
                raise ControllerInputError(f"dt_s and mass_kg must be finite and > 0 (dt_s={dt_s}, "
                                           f"mass_kg={mass_kg})")
            raise ControllerInputError("non-finite state, reference or result (state left unchanged)")
        self._dh = f[10]
        if not fl[3]:
            self._n_star_last = f[2]
        return _make_output(*f, _make_flags(*fl) if any_flag else _NO_FLAGS)


def make_flight_controller(gains: FlightGains | None = None, config: ControllerConfig | None = None,
                           a_ref_max_m_s2: float = 0.0) -> FlightController:
    """The compiled controller when ``jit_available()``, else the reference (identical results)."""
    if jit_available():
        return JitFlightController(gains, config, a_ref_max_m_s2)
    return FlightController(gains, config, a_ref_max_m_s2)


# ----------------------------------------------------------------------------------------------- RC override encode
def _stick_newton(d: float, ex: float, one_m_ex: float, three_ex: float, guess: float) -> float:
    """``groundstation.link.backends._stick_newton`` (``guess`` NaN for None), operation for operation."""
    lo, hi = 0.0, 1.0
    s = guess if 0.0 < guess < 1.0 else d
    for _ in range(30):
        f = s * one_m_ex + ex * s * s * s - d
        if abs(f) < 1e-10:
            break
        if f > 0.0:
            hi = s
        else:
            lo = s
        df = one_m_ex + three_ex * s * s
        s_new = s - f / df if df > 1e-9 else 0.5 * (lo + hi)
        s = s_new if lo < s_new < hi else 0.5 * (lo + hi)
    return s


_stick_newton_jit = _njit(_stick_newton)


def _pwm_and_rate(stick: float, full: float, expo: float, trim: int, dz_lo: int, dz_hi: int, span_lo: float,
                  span_hi: float, lo: int, hi: int) -> tuple[int, float]:
    """``backends._StickAxis.pwm_and_rate``, operation for operation."""
    if stick > 0.0:
        k = round(stick * span_hi)
        if k <= 0:
            return trim, 0.0
        pwm = dz_hi + k
        if pwm > hi:
            pwm = hi
        x = (pwm - dz_hi) / span_hi
    elif stick < 0.0:
        k = round(stick * span_lo)
        if k >= 0:
            return trim, 0.0
        pwm = dz_lo + k
        if pwm < lo:
            pwm = lo
        x = (pwm - dz_lo) / span_lo
    else:
        return trim, 0.0
    return pwm, full * ((1.0 - expo) * x / (1.0 - expo * abs(x)) if expo != 0.0 else x)


_pwm_and_rate_jit = _njit(_pwm_and_rate)


def _rc_encode(w: Any, thrust: float, c: Any, ci: Any, last_demand: float, guess: float) -> Any:
    """The numeric part of ``RcOverrideBackend.encode`` (sticks, circle, PWM, flown rates, thrust demand, throttle
    PWM), operation for operation. ``c``/``ci``: the backend's float and integer constants (``_rc_constants``);
    ``last_demand``, ``guess``: its throttle axis's last demand and stick (NaN for None).

    Returns (status, (pwm roll, pitch, yaw, throttle), (flown rates FRD), demand clamped, rate saturated, thrust
    saturated, throttle recomputed, its new stick): status 0 ok, 1 non-finite command (nothing computed), 2 the
    roll/pitch stick vector at or near the unit circle (the reference's ``hypot`` decides: the caller runs it)."""
    p, q, r = w[0], -w[1], -w[2]
    rp_full, rp_e, y_full, y_e, sl_r, sh_r, sl_p, sh_p, sl_y, sh_y = c[0], c[1], c[2], c[3], c[4], c[5], c[6], \
        c[7], c[8], c[9]
    thr_min, thr_max, lin, ex, one_m_ex, three_ex, hover, hm_g, t_e, linearised = c[10], c[11], c[12], c[13], \
        c[14], c[15], c[16], c[17], c[18], c[19]
    fail = (1, (0, 0, 0, 0), (0.0, 0.0, 0.0), 0.0, False, False, False, 0.0)
    if not (math.isfinite(p) and math.isfinite(q) and math.isfinite(r) and math.isfinite(thrust)):
        return fail
    sx = p / rp_full
    sx = 1.0 if sx > 1.0 else (-1.0 if sx < -1.0 else sx)
    sy = q / rp_full
    sy = 1.0 if sy > 1.0 else (-1.0 if sy < -1.0 else sy)
    if rp_e != 0.0:
        sx = sx / (1.0 - rp_e + rp_e * abs(sx))
        sy = sy / (1.0 - rp_e + rp_e * abs(sy))
    sz = r / y_full
    sz = 1.0 if sz > 1.0 else (-1.0 if sz < -1.0 else sz)
    if y_e != 0.0:
        sz = sz / (1.0 - y_e + y_e * abs(sz))
    if sx * sx + sy * sy > 0.999999:  # hypot(sx, sy) may exceed 1: CPython's hypot, not the C library's, decides
        return (2, fail[1], fail[2], 0.0, False, False, False, 0.0)
    sat = abs(p) > rp_full or abs(q) > rp_full or abs(r) > y_full
    pwm_roll, fr = _pwm_and_rate_jit(sx, rp_full, rp_e, ci[0], ci[1], ci[2], sl_r, sh_r, ci[3], ci[4])
    pwm_pitch, fp = _pwm_and_rate_jit(sy, rp_full, rp_e, ci[5], ci[6], ci[7], sl_p, sh_p, ci[8], ci[9])
    pwm_yaw, fy = _pwm_and_rate_jit(sz, y_full, y_e, ci[10], ci[11], ci[12], sl_y, sh_y, ci[13], ci[14])
    if lin != 0.0:
        d = thrust * lin
    else:  # ``backends.thrust_demand``
        d = thrust * hover / hm_g
        if linearised == 0.0:
            d = max(0.0, d)
        if linearised == 0.0 and not abs(t_e) < 1e-6:
            disc = (1.0 - t_e) * (1.0 - t_e) + 4.0 * t_e * d
            d = ((t_e - 1.0) + math.sqrt(max(0.0, disc))) / (2.0 * t_e)
    d_cl = thr_max if d > thr_max else (thr_min if d < thr_min else d)
    pwm_thr = 0
    s = 0.0
    recomputed = not d_cl == last_demand
    if recomputed:  # ``backends._ThrottleAxis.pwm``
        if d_cl <= 0.0:
            s = 0.0
        elif d_cl >= 1.0:
            s = 1.0
        else:
            s = _stick_newton_jit(d_cl, ex, one_m_ex, three_ex, guess)
        pwm_thr = ci[15] if s <= 0.0 else int(math.ceil(ci[16] + (1.0 if s > 1.0 else s) * ci[17]))
    return (0, (pwm_roll, pwm_pitch, pwm_yaw, pwm_thr), (fr, fp, fy), d_cl, sat, d_cl != d, recomputed, s)


_rc_encode_jit = _njit(_rc_encode)
_rc_entry: Any = None


def _rc_kernel() -> Any:
    global _rc_entry
    if _rc_entry is None:
        from numba import types as nt

        f = nt.float64
        sig = (nt.UniTuple(f, 3), f, nt.UniTuple(f, 20), nt.UniTuple(nt.int64, 18), f, f)
        _rc_encode_jit.compile(sig)
        _rc_entry = _rc_encode_jit.overloads[sig].entry_point
    return _rc_entry


class JitRcOverrideBackend(RcOverrideBackend):
    """``RcOverrideBackend`` whose ``encode`` runs the kernel ``_rc_encode`` for the numbers (see the module doc);
    a non-finite command (the reference's error) and a stick vector near the unit circle run the reference."""

    def __init__(self, cfg: LinkConfig, acro: AcroRates, hover_throttle: float,
                 throttle_mid: float | None = None) -> None:
        super().__init__(cfg, acro, hover_throttle, throttle_mid)
        th, tm = self._throttle, cfg.thrust
        axes = (self._roll, self._pitch, self._yaw)
        spans = (v for a in axes for v in (a.span_lo, a.span_hi))
        self._kc = tuple(float(x) for x in (
            self._rp_full, self._rp_expo, self._y_full, self._y_expo, *spans,
            self._thr_min, self._thr_max, self._linear_gain, th.ex, th.one_m_ex, th.three_ex, self._hover,
            tm.hover_mass() * tm.g_m_s2, tm.thrust_expo, 1.0 if tm.linearised_by_vehicle else 0.0))
        self._ki = tuple(int(x) for x in (*(v for a in axes for v in (a.trim, a.dz_lo, a.dz_hi, a.lo, a.hi)),
                                          th.min_us, th.low, th.span))
        assert self._roll.full == self._pitch.full == self._rp_full and self._yaw.full == self._y_full
        assert self._pitch.expo == self._rp_expo
        self._kernel = _rc_kernel()

    def encode(self, cmd: RateThrustCommand) -> RcOverride:
        th = self._throttle
        stick = th.stick
        try:
            status, pwm4, rates, d_cl, sat, thrust_sat, recomputed, s = self._kernel(
                cmd.rates_b_flu_rad_s, cmd.thrust_N, self._kc, self._ki, th.last_demand,
                _NAN if stick is None else stick)
        except TypeError:  # not the compiled signature's types: the reference
            return super().encode(cmd)
        if status:  # non-finite (the reference raises its CommandValueError), or the stick circle's edge
            return super().encode(cmd)
        if recomputed:
            th.stick, th.last_demand, th.last_pwm = s, d_cl, pwm4[3]
        a = cmd.arm_angle_rad
        if a is not None:
            if a != self._arm_cache[0]:
                if not _isfinite(a):
                    raise CommandValueError(f"non-finite arm angle {a}")
                self._arm_cache = (a, arm_pwm_from_angle(a, self._cfg.arm_servo))
            self._arm_pwm = self._arm_cache[1]
        g = cmd.gripper_closed
        if g is not None:
            self._gripper_pwm = self._grip_closed_us if g else self._grip_open_us
        pwm = self._route((pwm4[0], pwm4[1], th.last_pwm, pwm4[2], self._arm_pwm, self._gripper_pwm, RC_IGNORE))
        return _make_rc(pwm, rates, d_cl, sat, thrust_sat)


def make_rc_backend(cfg: LinkConfig, acro: AcroRates, hover_throttle: float,
                    throttle_mid: float | None = None) -> RcOverrideBackend:
    """The compiled RC-override encoder when ``jit_available()``, else the reference (identical results)."""
    if jit_available():
        return JitRcOverrideBackend(cfg, acro, hover_throttle, throttle_mid)
    return RcOverrideBackend(cfg, acro, hover_throttle, throttle_mid)
