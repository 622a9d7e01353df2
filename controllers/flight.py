"""The flight controller of Part I, acting on the robot's centre of mass (spec "Flight controller").

One step, in the order of the spec:

* outer loop   u_c = a* + g e3 + u_b(e_p, e_v) - delta-hat                     [3.2.4], [4.2.25], [5.1.1]
  with u_b the component-wise bounded law [4.2.26] or PD [3.2.3];
* inner loop   T = n^T u_c, n* = u_c/||u_c||                                    [3.2.5]
               e_v-dot = T n - g e3 - a* + delta-hat  (model prediction, see below), u_b-dot per axis
                                                                                [4.2.31] (corrected)
               u_c-dot = j* + u_b-dot - delta-hat-dot                           [5.1.9]
               omega*  = S(n*) u_c-dot / ||u_c||                                 [3.2.8]
               omega_a = omega* - ks ||u_c|| S(n) dV2/de_v - kn S(n*) n           [3.2.6]
               omega   = Pi(n) omega_a + omega_y n                               [6.1.2]
* integral     delta-hat-dot = k_I (.) dV3/de_v, dV3/de_v = dV2/de_v - mu3 (dn*/de_v)^T n,
               dn*/de_v = Pi(n*) D / ||u_c||, mu3 = 1/ks                         [5.0.9], [5.0.11], [5.1.10]
               with a per-axis box |delta-hat_i| <= delta_max_i (an axis at its bound stops integrating
               outwards: anti-windup) and a freeze input; explicit Euler over dt.
* heading      nu = psi-dot* - ky sin(psi - psi*), q_a = e2^T R^T Pi(n) omega_a,
               omega_y = (nu cos(theta) - q_a sin(phi)) / cos(phi)               [6.1.3]-[6.2.1], sign corrected
               limited to |omega_y| <= omega_y_max (the yaw-rate limit, below). With heading control
               disabled, omega = omega_a.

Yaw-rate limit (the spec's "guard |cos phi| -> 0, for example by limiting omega_y" after [6.2.1]): omega_y,
the commanded rate about n, is clamped to +-``FlightGains.omega_y_max_rad_s`` and the step flags
``yaw_rate_limited``. It is a limit on the yaw rate, not only a guard near cos(phi) = 0: at level hover
(phi = theta = 0, q_a = 0) [6.1.3]-[6.2.1] give omega_y = psi-dot* - ky sin(psi - psi*), so with ky = 5 1/s
and the 3 rad/s default it engages once |sin(psi - psi*)| > 3/5, i.e. a yaw error beyond ~37 deg; near
cos(phi) = 0 it is what keeps omega_y finite. Raise the gain for faster large turns (within the vehicle's
ACRO_Y_RATE); the thrust direction (Pi(n) omega_a) is never limited by it.

Prediction of e_v-dot: the spec writes T n - g e3 - a*, the disturbance-free model. With integral
action the controller's own model is [5.0.4], e_v-dot = T n - g e3 - a* + delta, and its best estimate
of delta is delta-hat, so it is used (certainty equivalence). Without it, at the equilibrium
(e = 0, delta-hat = delta) the prediction is -delta-hat != 0, omega* is not 0, and a horizontal
disturbance leaves a steady position error (4.6 cm for delta = (1, -1, -1) m/s^2 on the §11.1
sequence, against 0.5 mm with it). With delta-hat = delta = 0 both forms agree.

Degenerate thrust (``||u_c|| < UC_DEGENERATE_M_S2``): n* = u_c/||u_c|| is undefined. The controller then
holds n* at its last valid value (e3 before the first valid step), sets omega* = 0 and drops the attitude
term of dV3/de_v (dV3/de_v = dV2/de_v), and flags ``uc_degenerate``. T = n^T u_c is still returned (it
is then close to 0). With the bounded variant, gains that pass [4.2.36] and a reference within the
validated ||a*||max, ||u_c|| > g - ||a*||max - ||u_b|| - ||delta-hat|| stays well above the threshold
unless the box on delta-hat is made large enough to cancel gravity; the PD variant (unbounded u_b)
or a reference beyond the validated bound (e.g. a* = -g e3) can reach it.

Inputs must be finite (``ControllerInputError`` otherwise: the supervisor treats it as a controller fault).

The step is one plain function of floats and tuples, ``flight_step``, unrolled per axis: numba compiles it
where it is installed (``controllers.jit``; ``GS_NO_JIT=1``: CPython runs it), and ``FlightController`` is the
thin owner of its memory.
"""

from __future__ import annotations

import math
from typing import Any

from controllers import saturation
from controllers._fastinit import fast_constructor
from controllers.gains import validate_gains
from controllers.jit import Kernel, jitable
from controllers.saturation import bounded_axis, bounded_law_bound
from controllers.types import (
    ControlFlags,
    ControllerConfig,
    ControllerVariant,
    ControlOutput,
    FlightGains,
    FlightState,
    Mat3,
    OmegaStarMode,
    Setpoint,
    Vec3,
)

UC_DEGENERATE_M_S2 = 0.1
"""Below this ||u_c|| (m/s^2, about 1 % of g) n* is held at its last valid value (see module doc)."""

BOUNDED_SATURATION_FRACTION = 0.9
"""``bounded_saturated[i]`` is set when |u_b,i| exceeds this fraction of its bound [4.2.8]."""

_sqrt, _cos, _sin, _isfinite, _copysign, _INF = math.sqrt, math.cos, math.sin, math.isfinite, math.copysign, math.inf
_NO_FLAGS = ControlFlags()

# positional constructors equivalent to ControlOutput(...)/ControlFlags(...), about twice as fast
_make_output = fast_constructor(ControlOutput, 13)
_make_flags = fast_constructor(ControlFlags, 5)


class ControllerInputError(ValueError):
    """A non-finite state/reference, or a non-positive dt or mass, was passed to a controller step."""


@jitable
def _median3(a: float, b: float, c: float) -> float:
    if a > b:
        a, b = b, a
    if b > c:
        b = c
    return a if a > b else b


class FlightController:
    """Bounded (or PD) backstepping flight controller with integral action and heading control.

    Memory: the integral state delta-hat (m/s^2, world ENU), the last valid n*, and for the numeric
    omega* mode the previous u_c and the last three raw u_c-dot samples. Everything else is recomputed
    each step from its arguments. The constructor validates the gains (``GainError``) for references
    with ||a*|| <= ``a_ref_max_m_s2``.
    """

    __slots__ = (
        "_gains",
        "_config",
        "_bounded",
        "_heading",
        "_integral",
        "_numeric",
        "_ub_limit",
        "_mu3",
        "_kargs",
        "_modes",
        "_kernel",
        "_dh",
        "_n_star_last",
        "_filt",
    )

    def __init__(
        self,
        gains: FlightGains | None = None,
        config: ControllerConfig | None = None,
        a_ref_max_m_s2: float = 0.0,
    ) -> None:
        gains = FlightGains() if gains is None else gains
        config = ControllerConfig() if config is None else config
        validate_gains(gains, config, a_ref_max_m_s2)
        self._gains = gains
        self._config = config
        self._bounded = config.variant is ControllerVariant.BOUNDED
        self._heading = config.heading_enabled
        self._integral = config.integral_enabled
        self._numeric = config.omega_star_mode is OmegaStarMode.NUMERIC
        self._ub_limit = BOUNDED_SATURATION_FRACTION * bounded_law_bound(gains.kb, gains.k_tilde, gains.c_tilde)
        self._mu3 = 1.0 / gains.ks
        kc = gains.k_tilde * gains.c_tilde
        # ``flight_step``'s gain scalars (floats: the compiled signature's types)
        self._kargs = tuple(float(x) for x in (
            gains.g_m_s2, gains.kb, kc, kc * gains.c_tilde**2, gains.c_tilde, gains.k1, gains.k2,
            gains.ks, gains.kn, gains.ky, gains.omega_y_max_rad_s, *gains.k_i, *gains.delta_max_m_s2,
            self._ub_limit, self._mu3,
        ))  # fmt: skip
        self._modes = (self._bounded, self._heading, self._integral, self._numeric)
        self._dh: Vec3 = (0.0, 0.0, 0.0)
        self._n_star_last: Vec3 = (0.0, 0.0, 1.0)
        self._filt = NO_FILTER
        # compiled (or loaded from numba's disk cache) here, not at the first step of a flight
        self._kernel = STEP_KERNEL.entry()

    @property
    def gains(self) -> FlightGains:
        return self._gains

    @property
    def config(self) -> ControllerConfig:
        return self._config

    @property
    def delta_hat(self) -> Vec3:
        """The integral state delta-hat, m/s^2, world ENU."""
        return self._dh

    def reset_integral(self, delta_hat_m_s2: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """delta-hat := ``delta_hat_m_s2`` (default 0), clipped to the box; must be finite (ValueError)."""
        x, y, z = (float(c) for c in delta_hat_m_s2)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            raise ValueError(f"delta-hat must be finite, got {delta_hat_m_s2!r}")
        mx, my, mz = self._gains.delta_max_m_s2
        self._dh = (min(mx, max(-mx, x)), min(my, max(-my, y)), min(mz, max(-mz, z)))

    def reset(self) -> None:
        """Forget everything: delta-hat, the last valid n*, and the numeric-omega* filter."""
        self._dh = (0.0, 0.0, 0.0)
        self._n_star_last = (0.0, 0.0, 1.0)
        self._filt = NO_FILTER

    def step(
        self, state: FlightState, ref: Setpoint, dt_s: float, mass_kg: float, freeze_integral: bool = False
    ) -> ControlOutput:
        """One control step over ``dt_s`` seconds for a robot of total mass ``mass_kg`` (see module doc).

        ``freeze_integral``: hold delta-hat (disarmed, on the ground, ...). Returns a ``ControlOutput``.
        The arithmetic is ``flight_step`` (compiled where numba is installed); this method owns the memory.
        """
        try:
            status, f, fl, any_flag, filt = self._kernel(
                state.p_m, state.v_m_s, state.R_wb, ref.p_m, ref.v_m_s, ref.a_m_s2, ref.j_m_s3, ref.yaw_rad,
                ref.yaw_rate_rad_s, dt_s, mass_kg, freeze_integral, self._kargs, self._modes, self._dh,
                self._n_star_last, self._filt)
        except TypeError:  # not the compiled signature's types (a list for a tuple, an int dt...): run it in Python
            status, f, fl, any_flag, filt = flight_step(
                state.p_m, state.v_m_s, state.R_wb, ref.p_m, ref.v_m_s, ref.a_m_s2, ref.j_m_s3, ref.yaw_rad,
                ref.yaw_rate_rad_s, dt_s, mass_kg, bool(freeze_integral), self._kargs, self._modes, self._dh,
                self._n_star_last, self._filt)
        if status:
            if status == 1:
                raise ControllerInputError(f"dt_s and mass_kg must be finite and > 0 (dt_s={dt_s}, mass_kg={mass_kg})")
            # A non-finite input reaches at least one of the checked results (NaN propagates; min/max would hide it
            # in delta-hat, so the state is committed only after this check).
            raise ControllerInputError("non-finite state, reference or result (state left unchanged)")
        self._dh = f[10]
        if not fl[3]:
            self._n_star_last = f[2]
        self._filt = filt
        return _make_output(*f, _make_flags(*fl) if any_flag else _NO_FLAGS)


Flags = tuple[tuple[bool, bool, bool], bool, bool, bool, tuple[bool, bool, bool]]
Fields = tuple[float, float, Vec3, Vec3, Vec3, Vec3, Vec3, Vec3, float, float, Vec3, Vec3]
Filter = tuple[int, Vec3, Vec3, Vec3]
StepResult = tuple[int, Fields, Flags, bool, Filter]
_Z3: Vec3 = (0.0, 0.0, 0.0)
NO_FILTER: Filter = (-1, _Z3, _Z3, _Z3)
"""The numeric omega* filter's state before a first u_c: (count, u_c before, the two last raw u_c-dots)."""


@jitable
def flight_step(
    p: Vec3, v: Vec3, R: Mat3, rp: Vec3, rv: Vec3, ra: Vec3, rj: Vec3, yaw_s: float, yaw_rate: float, dt_s: float,
    mass_kg: float, freeze: bool, k: tuple[float, ...], modes: tuple[bool, bool, bool, bool], dh: Vec3, nsl: Vec3,
    filt: Filter,
) -> StepResult:
    """The flight controller's step (see the module doc for the equations), the one reference of it.

    A plain function of floats and tuples: numba compiles it for ``FlightController`` where it is installed
    (``controllers.jit``), CPython runs it where not. ``k``: the gain scalars (g, kb, k~c~, k~c~^3, c~, k1, k2,
    ks, kn, ky, omega_y_max, k_I, delta_max), the saturation flag's bound and mu3; ``modes``: (bounded, heading,
    integral, numeric omega*); ``dh``: delta-hat; ``nsl``: the last valid n*; ``filt``: the numeric omega*
    filter (``NO_FILTER`` at first). Returns (status, the twelve ``ControlOutput`` fields before the flags, the
    five ``ControlFlags`` fields, any flag set, the filter's next state): status 0 ok, 1 dt or mass not finite
    and > 0 (nothing computed), 2 a non-finite result (nothing to commit). Nothing here keeps state.
    """
    gm, kb, kc, kc3, ct, k1, k2, ks, kn, ky, wmax, kix, kiy, kiz, mx, my, mz, lim, mu3 = k
    bounded, heading, integral, numeric = modes
    nf3 = (False, False, False)
    if not (0.0 < dt_s < _INF and 0.0 < mass_kg < _INF):
        return (1, (0.0, 0.0, _Z3, _Z3, _Z3, _Z3, _Z3, _Z3, 0.0, 0.0, _Z3, _Z3), (nf3, False, False, False, nf3),
                False, filt)
    px, py, pz = p
    vx, vy, vz = v
    (r11, r12, r13), (r21, r22, r23), (r31, r32, r33) = R
    rpx, rpy, rpz = rp
    rvx, rvy, rvz = rv
    ax, ay, az = ra
    jx, jy, jz = rj

    # ---- errors ------------------------------------------------------------------------------
    epx, epy, epz = px - rpx, py - rpy, pz - rpz
    evx, evy, evz = vx - rvx, vy - rvy, vz - rvz

    # ---- u_b per axis, its partials, dV2/de_v and V2 ------------------------------------------
    any_sat = False
    sat = nf3
    if bounded:
        ubx, dpx, dvx, wx, Vx = bounded_axis(epx, evx, kb, kc, kc3, ct)  # [4.2.26]
        uby, dpy, dvy, wy, Vy = bounded_axis(epy, evy, kb, kc, kc3, ct)
        ubz, dpz, dvz, wz, Vz = bounded_axis(epz, evz, kb, kc, kc3, ct)
        V2 = Vx + Vy + Vz  # [4.2.27]
        if abs(ubx) > lim or abs(uby) > lim or abs(ubz) > lim:
            sat = (abs(ubx) > lim, abs(uby) > lim, abs(ubz) > lim)
            any_sat = True
    else:
        kp, kd = 2.0 * k1 * k2, k1 + k2  # [3.2.3], mu1 = k1 k2, mu2 = 1
        ubx, uby, ubz = -kp * epx - kd * evx, -kp * epy - kd * evy, -kp * epz - kd * evz
        dpx = dpy = dpz = -kp
        dvx = dvy = dvz = -kd
        wx, wy, wz = evx + k1 * epx, evy + k1 * epy, evz + k1 * epz  # [3.2.7]
        V2 = 0.5 * k1 * k2 * (epx * epx + epy * epy + epz * epz) + 0.5 * (wx * wx + wy * wy + wz * wz)  # [3.1.24]

    # ---- outer loop [5.1.1] (sign of delta-hat per [5.0.2]) -----------------------------------
    dhx, dhy, dhz = dh
    ucx, ucy, ucz = ax + ubx - dhx, ay + uby - dhy, az + gm + ubz - dhz
    nuc = _sqrt(ucx * ucx + ucy * ucy + ucz * ucz)
    nx, ny, nz = r13, r23, r33  # n = R e3
    T = nx * ucx + ny * ucy + nz * ucz  # [3.2.5]
    degenerate = not nuc > UC_DEGENERATE_M_S2
    inv_nuc = 0.0
    if degenerate:
        nsx, nsy, nsz = nsl
    else:
        inv_nuc = 1.0 / nuc
        nsx, nsy, nsz = ucx * inv_nuc, ucy * inv_nuc, ucz * inv_nuc
    n_ns = nx * nsx + ny * nsy + nz * nsz
    V3 = V2 + mu3 * (1.0 - n_ns)  # [3.1.46]

    # ---- dV3/de_v [5.0.9] (exact Jacobian: Pi(n*) D / ||u_c||, D = diag(du_b/de_v)) -------------
    if degenerate:
        w3x, w3y, w3z = wx, wy, wz
    else:
        c3 = mu3 * inv_nuc
        # Pi(n*) n = n - n* (n*^T n)
        w3x = wx - c3 * dvx * (nx - nsx * n_ns)
        w3y = wy - c3 * dvy * (ny - nsy * n_ns)
        w3z = wz - c3 * dvz * (nz - nsz * n_ns)

    # ---- integral action [5.1.10], box + anti-windup, freeze ------------------------------------
    clipped = nf3
    any_clip = False
    if integral and not freeze:
        ddx, ddy, ddz = kix * w3x, kiy * w3y, kiz * w3z
        nhx, nhy, nhz = dhx + dt_s * ddx, dhy + dt_s * ddy, dhz + dt_s * ddz
        if nhx >= mx or nhx <= -mx or nhy >= my or nhy <= -my or nhz >= mz or nhz <= -mz:
            # Box |delta-hat_i| <= delta_max_i. Clamping the integrator state is the anti-windup: an
            # axis at its bound that keeps pushing outwards stops integrating (its rate becomes 0),
            # and integrates again as soon as dV3/de_v turns back inwards.
            nhx = mx if nhx > mx else (-mx if nhx < -mx else nhx)
            nhy = my if nhy > my else (-my if nhy < -my else nhy)
            nhz = mz if nhz > mz else (-mz if nhz < -mz else nhz)
            clipped = (abs(nhx) >= mx, abs(nhy) >= my, abs(nhz) >= mz)
            any_clip = True
            # the rate actually applied this step
            ddx, ddy, ddz = (nhx - dhx) / dt_s, (nhy - dhy) / dt_s, (nhz - dhz) / dt_s
    else:
        ddx = ddy = ddz = 0.0
        nhx, nhy, nhz = dhx, dhy, dhz

    # ---- omega* [3.2.8] ----------------------------------------------------------------------
    if numeric:
        # u_c-dot by backward difference and a 3-sample median per component (the thesis's ch. 10): the first
        # step has no previous u_c (u_c-dot = 0), the second uses its one difference, the third the mean of two
        n_h, (upx, upy, upz), ha, hb = filt
        raw = _Z3
        if n_h < 0:
            ucdx = ucdy = ucdz = 0.0
        else:
            raw = ((ucx - upx) / dt_s, (ucy - upy) / dt_s, (ucz - upz) / dt_s)
            if n_h == 0:
                ucdx, ucdy, ucdz = raw
            elif n_h == 1:
                ucdx, ucdy, ucdz = 0.5 * (hb[0] + raw[0]), 0.5 * (hb[1] + raw[1]), 0.5 * (hb[2] + raw[2])
            else:
                ucdx = _median3(ha[0], hb[0], raw[0])
                ucdy = _median3(ha[1], hb[1], raw[1])
                ucdz = _median3(ha[2], hb[2], raw[2])
            ha, hb = hb, raw
        filt = (n_h + 1 if n_h < 2 else 2, (ucx, ucy, ucz), ha, hb)
    else:
        # e_v-dot predicted by the model of [5.0.4] with delta ~ delta-hat (certainty equivalence):
        # T n - g e3 - a* + delta-hat; then u_b-dot per axis ([4.2.31] with e_v,i in row i).
        edx, edy, edz = T * nx - ax + dhx, T * ny - ay + dhy, T * nz - gm - az + dhz
        ucdx = jx + dpx * evx + dvx * edx - ddx  # [5.1.9]
        ucdy = jy + dpy * evy + dvy * edy - ddy
        ucdz = jz + dpz * evz + dvz * edz - ddz
    if degenerate:
        osx = osy = osz = 0.0
    else:
        # S(n*) u_c-dot / ||u_c||
        osx = (nsy * ucdz - nsz * ucdy) * inv_nuc
        osy = (nsz * ucdx - nsx * ucdz) * inv_nuc
        osz = (nsx * ucdy - nsy * ucdx) * inv_nuc

    # ---- omega_a [3.2.6] -----------------------------------------------------------------------
    kv = ks * nuc
    oax = osx - kv * (ny * wz - nz * wy) - kn * (nsy * nz - nsz * ny)
    oay = osy - kv * (nz * wx - nx * wz) - kn * (nsz * nx - nsx * nz)
    oaz = osz - kv * (nx * wy - ny * wx) - kn * (nsx * ny - nsy * nx)

    # ---- heading [6.1.2]-[6.2.1] and the yaw-rate limit ------------------------------------------
    yaw_limited = False
    if heading:
        kk = nx * oax + ny * oay + nz * oaz
        pax, pay, paz = oax - kk * nx, oay - kk * ny, oaz - kk * nz  # Pi(n) omega_a
        q_a = r12 * pax + r22 * pay + r32 * paz  # e2^T R^T Pi(n) omega_a
        # ZYX angles [C.0.5-C.0.7] without trig: cos(theta) = hypot(R32, R33) >= 0
        c_th = _sqrt(r32 * r32 + r33 * r33)
        if c_th > 1e-12:
            s_ph, c_ph = r32 / c_th, r33 / c_th
            # psi = atan2(R21, R11) with (R11, R21) = cos(theta) (cos psi, sin psi), so
            # sin(psi - psi*) = (R21 cos psi* - R11 sin psi*) / cos(theta)
            sin_err = (r21 * _cos(yaw_s) - r11 * _sin(yaw_s)) / c_th
        else:
            # gimbal lock (theta = +-90 deg): phi and psi undefined, no heading feedback
            s_ph, c_ph, sin_err = 0.0, 1.0, 0.0
        nu = yaw_rate - ky * sin_err  # [6.1.3]
        num = nu * c_th - q_a * s_ph  # [6.2.1], corrected sign: minus (spec, from [C.0.8])
        # the yaw-rate limit |omega_y| <= omega_y_max (see the module doc): omega_y = num / cos(phi) unless that
        # exceeds it; then omega_y is the bound with its sign, and the flag ``yaw_rate_limited`` is set
        if abs(num) < wmax * abs(c_ph):
            omega_y = num / c_ph
        else:
            # (a NaN num lands here too: keep it NaN so that the finiteness check below sees it)
            omega_y = _copysign(wmax, num) * (1.0 if c_ph >= 0.0 else -1.0) if num == num else num
            yaw_limited = True
        ox, oy, oz = pax + omega_y * nx, pay + omega_y * ny, paz + omega_y * nz  # [6.1.2]
    else:
        ox, oy, oz = oax, oay, oaz

    # body rates omega_b = R^T omega [2.0.4]
    obx = r11 * ox + r21 * oy + r31 * oz
    oby = r12 * ox + r22 * oy + r32 * oz
    obz = r13 * ox + r23 * oy + r33 * oz
    any_flag = degenerate or yaw_limited or freeze or any_clip or any_sat
    # A non-finite input reaches at least one of these (NaN propagates).
    ok = _isfinite(mass_kg * T + obx + oby + obz + ox + oy + oz + V3 + nhx + nhy + nhz)
    return (0 if ok else 2,
            (T, mass_kg * T, (nsx, nsy, nsz), (ucx, ucy, ucz), (ox, oy, oz), (obx, oby, obz), (epx, epy, epz),
             (evx, evy, evz), V2, V3, (nhx, nhy, nhz), (ddx, ddy, ddz)),
            (clipped, freeze, yaw_limited, degenerate, sat), any_flag, filt)


def _step_signature(nt: Any) -> tuple[Any, ...]:
    f, b, i = nt.float64, nt.boolean, nt.int64
    v3 = nt.UniTuple(f, 3)
    return (v3, v3, nt.UniTuple(v3, 3), v3, v3, v3, v3, f, f, f, f, b, nt.UniTuple(f, 19), nt.UniTuple(b, 4), v3,
            v3, nt.Tuple((i, v3, v3, v3)))


STEP_KERNEL = Kernel(flight_step, _step_signature, callees=(saturation,))
"""``flight_step`` compiled for the tuples ``FlightController`` passes (``controllers.jit``)."""
