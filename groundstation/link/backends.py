"""The two command backends: ``RateThrustCommand`` (FLU, newtons) -> what goes on the wire.

Pure mapping, no I/O and no pymavlink: ``groundstation.link.mavlink`` encodes the results.

* ``RcOverrideBackend`` (the thesis's way, ch. 9.1/10.2): ArduCopter ACRO reads the sticks as body
  rates (FRD). Each stick is the inverse of ArduCopter's own chain
  ``pwm -> norm_input_dz -> circular limit -> input_expo -> x ACRO_*_RATE``; the throttle is the
  inverse of ``get_pilot_desired_throttle`` (its mid-stick curve around MOT_THST_HOVER) applied to
  the thrust demand of the thrust model. Stick directions are ArduCopter's: roll high = roll right
  (+p FRD), pitch high = nose up (+q FRD, so pitch LOW = nose down), yaw high = clockwise seen from
  above (+r FRD).
* ``AttitudeTargetBackend``: SET_ATTITUDE_TARGET body rates (FRD, rad/s) and a thrust in [0, 1]
  (ArduCopter GUIDED_NOGPS with GUID_OPTIONS bit 3 "SetAttitudeTarget interprets Thrust As Thrust",
  or PX4 offboard). It has no RC channels for the arm joint and the gripper, so those go as
  MAV_CMD_DO_SET_SERVO on their servo outputs (``ServoCommander``: on change, rate-limited, refreshed).
  Not RC override of ch6/ch7 alone: overrides that stop (they would be sent only on change) expire after
  RC_OVERRIDE_TIME, and ArduCopter then sees its RC input come and go (radio failsafe); a DO_SET_SERVO
  value stays until the next one.

Body rates arrive FLU (docs/conventions.md): ``(p, q, r)_FLU -> (p, -q, -r)_FRD``.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Any

from controllers._fastinit import fast_constructor
from controllers.jit import Kernel, jitable
from controllers.types import Vec3
from groundstation.interfaces import RateThrustCommand
from groundstation.link.config import (
    AcroRates,
    ArmServo,
    GripperServo,
    LinkConfig,
    PwmRange,
    ServoOutputs,
    ThrottlePwm,
    ThrustModel,
)

RC_IGNORE = 65535  # RC_CHANNELS_OVERRIDE ch1..8: UINT16_MAX = "ignore this field"
RC_RELEASE = 0  # ch1..8: 0 = release the channel back to the RC radio
N_RC_CHANNELS = 8
_HOVER_MIN, _HOVER_MAX = 0.125, 0.6875  # AP_MOTORS_THST_HOVER_MIN/MAX: ArduCopter clamps MOT_THST_HOVER


class CommandValueError(ValueError):
    """A command with a non-finite field: the backend refuses it instead of sending a wrong value."""


def flu_to_frd(v: Vec3) -> Vec3:
    """Body vector FLU -> FRD: (x, y, z) -> (x, -y, -z) (docs/conventions.md)."""
    return (v[0], -v[1], -v[2])


# --- sticks ----------------------------------------------------------------------------------------


def acro_expo(x: float, expo: float) -> float:
    """ArduPilot ``input_expo``: y = (1-e) x / (1 - e|x|) for e < 0.95, x clamped to [-1, 1]."""
    x = min(1.0, max(-1.0, x))
    if expo >= 0.95:
        return x
    return (1.0 - expo) * x / (1.0 - expo * abs(x))


def inverse_acro_expo(y: float, expo: float) -> float:
    """Inverse of ``acro_expo`` on [-1, 1]: x = y / (1 - e + e|y|)."""
    y = min(1.0, max(-1.0, y))
    if expo >= 0.95:
        return y
    return y / (1.0 - expo + expo * abs(y))


def pwm_from_stick(stick: float, rng: PwmRange) -> int:
    """Inverse of ArduPilot ``RC_Channel::norm_input_dz`` (stick in [-1, 1], dead zone skipped)."""
    stick = min(1.0, max(-1.0, stick))
    dz_lo = rng.trim_us - rng.deadzone_us
    dz_hi = rng.trim_us + rng.deadzone_us
    # nearest microsecond past the dead zone's edge (the FC moves for pwm > dz_hi); under half a step: centred
    # (rounding every small rate up to the first step would fly it as a constant ~1 us rate, e.g. 0.8 deg/s)
    if stick > 0.0:
        k = round(stick * (rng.max_us - dz_hi))
        return dz_hi + k if k > 0 else rng.trim_us
    if stick < 0.0:
        k = round(stick * (dz_lo - rng.min_us))
        return dz_lo + k if k < 0 else rng.trim_us
    return rng.trim_us


def stick_from_pwm(pwm_us: int, rng: PwmRange) -> float:
    """ArduPilot ``norm_input_dz`` (for tests and for the fake vehicle's reference)."""
    dz_lo = rng.trim_us - rng.deadzone_us
    dz_hi = rng.trim_us + rng.deadzone_us
    if pwm_us < dz_lo:
        v = (pwm_us - dz_lo) / (dz_lo - rng.min_us)
    elif pwm_us > dz_hi:
        v = (pwm_us - dz_hi) / (rng.max_us - dz_hi)
    else:
        v = 0.0
    return min(1.0, max(-1.0, v))


# --- throttle --------------------------------------------------------------------------------------


def thrust_demand(thrust_N: float, model: ThrustModel, hover_throttle: float) -> float:
    """Total thrust (N) -> normalised thrust demand d in [0, 1] (unclamped here).

    Hover: d = MOT_THST_HOVER at T = m_hover g, and d is linear in T because ArduCopter's mixer
    linearises the motors with MOT_THST_EXPO. If the vehicle does not linearise, the GCS inverts
    the thrust curve T/T_max = (1-e) u + e u^2 itself: u = ((e-1) + sqrt((1-e)^2 + 4 e f)) / (2 e).
    """
    return _thrust_demand(thrust_N, hover_throttle, model.hover_mass() * model.g_m_s2, model.thrust_expo,
                          model.linearised_by_vehicle)


@jitable
def _thrust_demand(thrust_N: float, hover_throttle: float, hover_weight_N: float, e: float,
                   linearised: bool) -> float:
    """``thrust_demand`` on the model's numbers (``hover_weight_N`` = m_hover g, ``e`` = MOT_THST_EXPO)."""
    f = thrust_N * hover_throttle / hover_weight_N
    if linearised:
        return f
    f = max(0.0, f)
    if abs(e) < 1e-6:
        return f
    disc = (1.0 - e) * (1.0 - e) + 4.0 * e * f
    return ((e - 1.0) + math.sqrt(max(0.0, disc))) / (2.0 * e)


def pilot_throttle_expo(hover_throttle: float) -> float:
    """ArduCopter ``get_pilot_desired_throttle``: expo = clamp(-(thr_mid - 0.5) / 0.375, -0.5, 1)."""
    thr_mid = min(_HOVER_MAX, max(_HOVER_MIN, hover_throttle))
    return min(1.0, max(-0.5, -(thr_mid - 0.5) / 0.375))


def pilot_throttle(stick_01: float, hover_throttle: float) -> float:
    """ArduCopter's stick -> throttle demand: s (1 - ex) + ex s^3 (mid stick = 0.5 -> MOT_THST_HOVER)."""
    s = min(1.0, max(0.0, stick_01))
    ex = pilot_throttle_expo(hover_throttle)
    return s * (1.0 - ex) + ex * s * s * s


def throttle_stick_from_demand(demand: float, hover_throttle: float, guess: float | None = None) -> float:
    """Inverse of ``pilot_throttle`` on [0, 1] (monotone cubic; safeguarded Newton, bracketed).
    ``guess``: a start (the previous tick's stick converges in one or two steps)."""
    if demand <= 0.0:
        return 0.0
    if demand >= 1.0:
        return 1.0
    ex = pilot_throttle_expo(hover_throttle)
    return _stick_newton(demand, ex, 1.0 - ex, 3.0 * ex, math.nan if guess is None else guess)


@jitable
def _stick_newton(d: float, ex: float, one_m_ex: float, three_ex: float, guess: float) -> float:
    """The stick s in (0, 1) with s (1 - ex) + ex s^3 = d, for 0 < d < 1: safeguarded Newton from ``guess``
    (else d: NaN for none), bisection whenever a step would leave the bracket. ``one_m_ex`` = 1 - ex,
    ``three_ex`` = 3 ex (precomputed by the per-tick caller)."""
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


def throttle_pwm_from_stick(stick_01: float, rng: ThrottlePwm) -> int:
    """Inverse of ArduPilot ``pwm_to_range_dz`` for the throttle (dead zone at the low end)."""
    s = min(1.0, max(0.0, stick_01))
    low = rng.min_us + rng.deadzone_us
    if s <= 0.0:
        return rng.min_us
    return int(math.ceil(low + s * (rng.max_us - low)))


# --- servos ----------------------------------------------------------------------------------------


def arm_pwm_from_angle(arm_angle_rad: float, servo: ArmServo) -> int:
    """Arm joint gamma (rad, clamped to [0, pi]) -> PWM, piecewise-linear in the calibration points."""
    a = min(math.pi, max(0.0, arm_angle_rad))
    pts = servo.points
    for (a0, p0), (a1, p1) in zip(pts, pts[1:], strict=False):
        if a <= a1:
            return int(round(p0 + (p1 - p0) * (a - a0) / (a1 - a0)))
    return int(pts[-1][1])


def gripper_pwm(closed: bool, servo: GripperServo) -> int:
    return servo.closed_us if closed else servo.open_us


# --- backends --------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RcOverride:
    """RC_CHANNELS_OVERRIDE ch1..ch8 in microseconds (0 = release, 65535 = ignore), and what it means."""

    pwm_us: tuple[int, int, int, int, int, int, int, int]
    rates_frd_rad_s: Vec3  # body rates the vehicle will fly (after the limits below)
    thrust_demand_01: float  # throttle demand after clamping
    rate_saturated: bool  # roll/pitch outside the stick circle or yaw beyond full stick
    thrust_saturated: bool  # demand clamped to [throttle_min, throttle_max]


_make_rc = fast_constructor(RcOverride, 5)  # == RcOverride(pwm_us, rates, demand, rate_sat, thrust_sat), faster
_isfinite = math.isfinite


@dataclass(frozen=True, slots=True)
class ServoSet:
    """One MAV_CMD_DO_SET_SERVO: autopilot output ``servo`` (SERVOn, 1-based) to ``pwm_us``."""

    servo: int
    pwm_us: int


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """SET_ATTITUDE_TARGET with the attitude ignored: body rates FRD (rad/s) and thrust in [0, 1]; plus the
    DO_SET_SERVO commands (arm joint, gripper) due with it."""

    rates_frd_rad_s: Vec3
    thrust_01: float
    thrust_saturated: bool
    servos: tuple[ServoSet, ...] = ()


class ServoCommander:
    """Arm joint and gripper PWM -> the DO_SET_SERVO commands due now (pure: the caller passes the time).

    Per output: a new value is due at once unless the previous DO_SET_SERVO went less than ``min_interval_s``
    ago (then it is due when that interval ends, with the latest value); an unchanged value is due again every
    ``refresh_s``. Angle and gripper use the same calibrations as the RC backend (``arm_pwm_from_angle``,
    ``gripper_pwm``). ``None`` keeps the last value; nothing is sent before a first value.
    """

    def __init__(self, outputs: ServoOutputs, arm_servo: ArmServo, gripper: GripperServo) -> None:
        self._out = outputs
        self._arm_cal = arm_servo
        self._grip_cal = gripper
        self._want: dict[int, int] = {}  # servo output -> PWM wanted, us
        self._sent: dict[int, tuple[int, float]] = {}  # servo output -> (PWM, time) of its last DO_SET_SERVO
        self._arm_cache = (math.nan, 0)

    def update(self, arm_angle_rad: float | None, gripper_closed: bool | None, now_s: float) -> tuple[ServoSet, ...]:
        if arm_angle_rad is not None:
            if arm_angle_rad != self._arm_cache[0]:
                if not math.isfinite(arm_angle_rad):
                    raise CommandValueError(f"non-finite arm angle {arm_angle_rad}")
                self._arm_cache = (arm_angle_rad, arm_pwm_from_angle(arm_angle_rad, self._arm_cal))
            self._want[self._out.arm] = self._arm_cache[1]
        if gripper_closed is not None:
            self._want[self._out.gripper] = gripper_pwm(gripper_closed, self._grip_cal)
        due: list[ServoSet] = []
        for servo, pwm in self._want.items():
            last = self._sent.get(servo)
            if last is not None:
                age = now_s - last[1]
                if age < self._out.min_interval_s or (pwm == last[0] and age < self._out.refresh_s):
                    continue
            self._sent[servo] = (pwm, now_s)
            due.append(ServoSet(servo, pwm))
        return tuple(due)


def _check_finite(cmd: RateThrustCommand) -> None:
    vals = (*cmd.rates_b_flu_rad_s, cmd.thrust_N)
    if not all(math.isfinite(v) for v in vals):
        raise CommandValueError(f"non-finite command: rates {cmd.rates_b_flu_rad_s}, thrust {cmd.thrust_N}")
    if cmd.arm_angle_rad is not None and not math.isfinite(cmd.arm_angle_rad):
        raise CommandValueError(f"non-finite arm angle {cmd.arm_angle_rad}")


class _StickAxis:
    """One rate stick's constants, precomputed (``_pwm_and_rate``, ``rc_encode``)."""

    __slots__ = ("full", "expo", "trim", "dz_lo", "dz_hi", "span_lo", "span_hi", "lo", "hi")

    def __init__(self, full_rate_rad_s: float, expo: float, rng: PwmRange) -> None:
        self.full = full_rate_rad_s
        self.expo = expo if expo < 0.95 else 0.0  # ArduPilot ignores expo >= 0.95
        self.trim = rng.trim_us
        self.dz_lo = rng.trim_us - rng.deadzone_us
        self.dz_hi = rng.trim_us + rng.deadzone_us
        self.span_lo = float(self.dz_lo - rng.min_us)
        self.span_hi = float(rng.max_us - self.dz_hi)
        self.lo, self.hi = rng.min_us, rng.max_us


@jitable
def _pwm_and_rate(stick: float, full: float, expo: float, trim: int, dz_lo: int, dz_hi: int, span_lo: float,
                  span_hi: float, lo: int, hi: int) -> tuple[int, float]:
    """``pwm_from_stick`` on one axis's constants (``_StickAxis``) and the rate ArduCopter will fly from that
    (integer) PWM: nearest microsecond past the dead zone (see ``pwm_from_stick``); under half a step: centred,
    rate 0."""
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


class _ThrottleAxis:
    """The throttle stick's constants and memory: demand -> PWM as ``throttle_stick_from_demand`` then
    ``throttle_pwm_from_stick`` (``rc_encode``), recomputed only when the demand changes."""

    __slots__ = ("ex", "one_m_ex", "three_ex", "min_us", "low", "span", "last_demand", "last_pwm", "stick")

    def __init__(self, throttle_mid: float, rng: ThrottlePwm) -> None:
        ex = pilot_throttle_expo(throttle_mid)
        self.ex, self.one_m_ex, self.three_ex = ex, 1.0 - ex, 3.0 * ex
        self.min_us = rng.min_us
        self.low = rng.min_us + rng.deadzone_us
        self.span = rng.max_us - self.low
        self.last_demand = math.nan
        self.last_pwm = rng.min_us
        self.stick: float | None = None  # the last stick (the next Newton start)


class RcOverrideBackend:
    """RC override in ACRO. Remembers the last arm/gripper PWM so ``None`` keeps the servo where it is
    (the value is re-sent, which also keeps the override alive against RC_OVERRIDE_TIME); 65535 only
    until a first value was given."""

    def __init__(self, cfg: LinkConfig, acro: AcroRates, hover_throttle: float,
                 throttle_mid: float | None = None) -> None:
        """``hover_throttle``: MOT_THST_HOVER (thrust model); ``throttle_mid``: mid stick of ACRO's
        throttle curve (ACRO_THR_MID when set on the vehicle, else MOT_THST_HOVER)."""
        self._cfg = cfg
        self._acro = acro
        self._hover = hover_throttle
        self._thr_mid = hover_throttle if throttle_mid is None else throttle_mid
        self._rp_full = math.radians(acro.rp_rate_deg_s)
        self._y_full = math.radians(acro.y_rate_deg_s)
        self._roll = _StickAxis(self._rp_full, acro.rp_expo, cfg.roll_pwm)
        self._pitch = _StickAxis(self._rp_full, acro.rp_expo, cfg.pitch_pwm)
        self._yaw = _StickAxis(self._y_full, acro.y_expo, cfg.yaw_pwm)
        th = cfg.thrust
        self._thr_min, self._thr_max = th.throttle_min, th.throttle_max
        self._linear_gain = hover_throttle / (th.hover_mass() * th.g_m_s2) if th.linearised_by_vehicle else 0.0
        self._throttle = _ThrottleAxis(self._thr_mid, cfg.throttle_pwm)  # recomputed only on a new demand
        self._arm_cache = (math.nan, RC_IGNORE)
        self._arm_pwm = RC_IGNORE
        self._gripper_pwm = RC_IGNORE
        ch = cfg.channels
        self._idx = (ch.roll - 1, ch.pitch - 1, ch.throttle - 1, ch.yaw - 1, ch.arm - 1, ch.gripper - 1)
        # channel k (0-based) takes source src[k] of (roll, pitch, throttle, yaw, arm, gripper, RC_IGNORE)
        src = [6] * N_RC_CHANNELS  # RC_IGNORE on the channels not mapped
        for j, k in enumerate(self._idx):
            src[k] = j
        self._route = operator.itemgetter(*src)
        self._rp_expo = self._roll.expo  # (roll and pitch share ACRO_RP_EXPO; ArduPilot ignores expo >= 0.95)
        self._y_expo = self._yaw.expo
        self._grip_closed_us, self._grip_open_us = cfg.gripper.closed_us, cfg.gripper.open_us
        thr = self._throttle
        axes = (self._roll, self._pitch, self._yaw)
        # ``rc_encode``'s constants (the compiled signature's types: 20 floats, 18 ints)
        self._kc = tuple(float(x) for x in (
            self._rp_full, self._rp_expo, self._y_full, self._y_expo,
            *(v for a in axes for v in (a.span_lo, a.span_hi)), self._thr_min, self._thr_max, self._linear_gain,
            thr.ex, thr.one_m_ex, thr.three_ex, self._hover, th.hover_mass() * th.g_m_s2, th.thrust_expo,
            1.0 if th.linearised_by_vehicle else 0.0))
        self._ki = tuple(int(x) for x in (*(v for a in axes for v in (a.trim, a.dz_lo, a.dz_hi, a.lo, a.hi)),
                                          thr.min_us, thr.low, thr.span))
        self._kernel = RC_KERNEL.entry()  # compiled (or loaded from numba's cache) here, not at the first command
        # error-feedback quantisation (``LinkConfig.rc_rate_error_feedback``): the rate (FLU, rad/s) demanded but not
        # flown by the last command, added to the next one; bounded by ``_res_max`` (two microseconds of stick at
        # the centre) so a saturated stick does not wind it up
        self._feedback = cfg.rc_rate_error_feedback
        self._res: Vec3 = (0.0, 0.0, 0.0)
        self._res_max = (2.0 * self._rp_full * (1.0 - self._rp_expo) / min(self._roll.span_hi, self._pitch.span_hi),
                         2.0 * self._rp_full * (1.0 - self._rp_expo) / min(self._roll.span_hi, self._pitch.span_hi),
                         2.0 * self._y_full * (1.0 - self._y_expo) / self._yaw.span_hi)

    @property
    def acro(self) -> AcroRates:
        return self._acro

    @property
    def hover_throttle(self) -> float:
        return self._hover

    def encode(self, cmd: RateThrustCommand) -> RcOverride:
        """The sticks, PWMs, flown rates and throttle of ``cmd`` (``rc_encode``), the servos, the channel map."""
        th = self._throttle
        stick = th.stick
        guess = math.nan if stick is None else stick
        w = cmd.rates_b_flu_rad_s
        if self._feedback:
            r0, r1, r2 = self._res
            w = (w[0] + r0, w[1] + r1, w[2] + r2)
        try:
            status, pwm4, rates, d_cl, sat, thrust_sat, recomputed, s = self._kernel(
                w, cmd.thrust_N, self._kc, self._ki, th.last_demand, guess)
        except TypeError:  # not the compiled signature's types (a list for a tuple, an int...): run it in Python
            status, pwm4, rates, d_cl, sat, thrust_sat, recomputed, s = rc_encode(
                w, cmd.thrust_N, self._kc, self._ki, th.last_demand, guess)
        if status:
            self._res = (0.0, 0.0, 0.0)
            raise CommandValueError(f"non-finite command: rates {cmd.rates_b_flu_rad_s}, thrust {cmd.thrust_N}")
        if self._feedback:
            # what was demanded (residue included) minus what the PWMs make ArduCopter fly, FRD -> FLU
            m0, m1, m2 = self._res_max
            e0, e1, e2 = w[0] - rates[0], w[1] + rates[1], w[2] + rates[2]
            self._res = (min(m0, max(-m0, e0)), min(m1, max(-m1, e1)), min(m2, max(-m2, e2)))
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
        # ch1..ch8 from (roll, pitch, throttle, yaw, arm, gripper, RC_IGNORE) through the channel map
        pwm = self._route((pwm4[0], pwm4[1], th.last_pwm, pwm4[2], self._arm_pwm, self._gripper_pwm, RC_IGNORE))
        return _make_rc(pwm, rates, d_cl, sat, thrust_sat)

    def throttle_low(self) -> RcOverride:
        """Sticks centred, throttle at the bottom (for arming: ArduCopter refuses to arm above min)."""
        cfg = self._cfg
        self._res = (0.0, 0.0, 0.0)  # the sticks are centred: nothing owed
        chans = [RC_IGNORE] * N_RC_CHANNELS
        i_r, i_p, i_t, i_y, i_a, i_g = self._idx
        chans[i_r], chans[i_p], chans[i_y] = cfg.roll_pwm.trim_us, cfg.pitch_pwm.trim_us, cfg.yaw_pwm.trim_us
        chans[i_t] = cfg.throttle_pwm.min_us
        chans[i_a], chans[i_g] = self._arm_pwm, self._gripper_pwm
        return RcOverride(
            pwm_us=(chans[0], chans[1], chans[2], chans[3], chans[4], chans[5], chans[6], chans[7]),
            rates_frd_rad_s=(0.0, 0.0, 0.0),
            thrust_demand_01=0.0,
            rate_saturated=False,
            thrust_saturated=False,
        )


@jitable
def rc_encode(w: Vec3, thrust: float, c: tuple[float, ...], ci: tuple[int, ...], last_demand: float,
              guess: float) -> tuple[int, tuple[int, int, int, int], Vec3, float, bool, bool, bool, float]:
    """The numbers of ``RcOverrideBackend.encode``: FLU rates ``w`` (rad/s) and ``thrust`` (N) -> sticks (the
    inverse of ArduCopter's expo, then its circular roll/pitch limit), PWMs, the rates flown from those PWMs, the
    thrust demand (``thrust_demand``) clamped, and the throttle PWM (``throttle_stick_from_demand``, warm-started
    from ``guess``, then ``throttle_pwm_from_stick``; only when the clamped demand differs from ``last_demand``).
    ``c``/``ci``: the backend's float and integer constants (``RcOverrideBackend._kc``/``_ki``); ``guess`` NaN for
    none. A plain function: numba compiles it where it is installed (``controllers.jit``), CPython runs it where
    not.

    Returns (status, (pwm roll, pitch, yaw, throttle), flown rates FRD, demand clamped, rate saturated, thrust
    saturated, throttle recomputed, its new stick): status 0 ok, 1 a non-finite command (nothing computed)."""
    p, q, r = w[0], -w[1], -w[2]  # FLU -> FRD
    rp_full, rp_e, y_full, y_e, sl_r, sh_r, sl_p, sh_p, sl_y, sh_y = c[0], c[1], c[2], c[3], c[4], c[5], c[6], \
        c[7], c[8], c[9]
    thr_min, thr_max, lin, ex, one_m_ex, three_ex, hover, hm_g, t_e, linearised = c[10], c[11], c[12], c[13], \
        c[14], c[15], c[16], c[17], c[18], c[19]
    if not (math.isfinite(p) and math.isfinite(q) and math.isfinite(r) and math.isfinite(thrust)):
        return (1, (0, 0, 0, 0), (0.0, 0.0, 0.0), 0.0, False, False, False, 0.0)
    # sticks before ArduCopter's expo (inverse of input_expo), then its circular limit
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
    sat = abs(p) > rp_full or abs(q) > rp_full or abs(r) > y_full
    norm = math.sqrt(sx * sx + sy * sy)  # |sx|, |sy| <= 1: no overflow (IEEE sqrt, the same both ways)
    if norm > 1.0:
        sx, sy, sat = sx / norm, sy / norm, True
    pwm_roll, fr = _pwm_and_rate(sx, rp_full, rp_e, ci[0], ci[1], ci[2], sl_r, sh_r, ci[3], ci[4])
    pwm_pitch, fp = _pwm_and_rate(sy, rp_full, rp_e, ci[5], ci[6], ci[7], sl_p, sh_p, ci[8], ci[9])
    pwm_yaw, fy = _pwm_and_rate(sz, y_full, y_e, ci[10], ci[11], ci[12], sl_y, sh_y, ci[13], ci[14])
    d = thrust * lin if lin != 0.0 else _thrust_demand(thrust, hover, hm_g, t_e, linearised != 0.0)
    d_cl = thr_max if d > thr_max else (thr_min if d < thr_min else d)
    pwm_thr = 0
    s = 0.0
    recomputed = not d_cl == last_demand
    if recomputed:
        if d_cl <= 0.0:
            s = 0.0
        elif d_cl >= 1.0:
            s = 1.0
        else:
            s = _stick_newton(d_cl, ex, one_m_ex, three_ex, guess)
        pwm_thr = ci[15] if s <= 0.0 else int(math.ceil(ci[16] + (1.0 if s > 1.0 else s) * ci[17]))
    return (0, (pwm_roll, pwm_pitch, pwm_yaw, pwm_thr), (fr, fp, fy), d_cl, sat, d_cl != d, recomputed, s)


def _rc_signature(nt: Any) -> tuple[Any, ...]:
    f = nt.float64
    return (nt.UniTuple(f, 3), f, nt.UniTuple(f, 20), nt.UniTuple(nt.int64, 18), f, f)


RC_KERNEL = Kernel(rc_encode, _rc_signature)
"""``rc_encode`` compiled for the tuples ``RcOverrideBackend`` passes (``controllers.jit``)."""


class AttitudeTargetBackend:
    """SET_ATTITUDE_TARGET body rates + thrust (no stick scaling: the autopilot takes rad/s); the arm joint and
    the gripper as DO_SET_SERVO (``ServoCommander``, ``cfg.servo_outputs``)."""

    def __init__(self, cfg: LinkConfig, hover_throttle: float) -> None:
        self._cfg = cfg
        self._hover = hover_throttle
        self._servos = ServoCommander(cfg.servo_outputs, cfg.arm_servo, cfg.gripper)

    @property
    def hover_throttle(self) -> float:
        return self._hover

    def encode(self, cmd: RateThrustCommand, now_s: float) -> AttitudeTarget:
        """``now_s``: the link's clock, s (paces the servo commands)."""
        _check_finite(cmd)
        d = thrust_demand(cmd.thrust_N, self._cfg.thrust, self._hover)
        th = self._cfg.thrust
        d_cl = min(th.throttle_max, max(th.throttle_min, d))
        servos = self._servos.update(cmd.arm_angle_rad, cmd.gripper_closed, now_s)
        return AttitudeTarget(rates_frd_rad_s=flu_to_frd(cmd.rates_b_flu_rad_s), thrust_01=d_cl,
                              thrust_saturated=d_cl != d, servos=servos)
