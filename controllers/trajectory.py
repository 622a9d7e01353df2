"""Reference trajectories for the robot's centre of mass (world ENU), pure maths.

One interface, ``Trajectory``: ``sample(t_s) -> Setpoint`` gives p*, v*, a*, jerk* and snap*
analytically (the flight controller needs up to jerk for the analytic omega* [3.2.8]/[5.1.9]),
``duration_s`` (``inf`` for an open-ended hold) and ``max_accel_m_s2`` (sup over time of ||a*||,
the ``||a*||max`` of the gain condition [4.2.36]), plus ``bounds_m`` (an axis-aligned box that
contains every p*, for the geofence check).

Kinds (composed, never copied):

* ``Hold``        constant point (the thesis's hold/step reference, §11.1);
* ``MinJerk``     smooth goto with the quintic minimum-jerk blend s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5;
                  takeoff and land are ``MinJerk`` legs built by ``takeoff``/``land``;
* ``Circle``      centre, radius, angular speed, plane tilt about the world x axis, start phase;
* ``Sequence``    legs played one after the other (time-shifted), e.g. ``thesis_sequence`` (§11.1).

``TrajectorySpec`` values are the *requests* (what REST/dashboard send): they are built into a
``Trajectory`` from the current reference with ``build(spec, start)``, so a goto always starts where
the vehicle is being held now. ``parse_planner`` reads the old GUI's planner text (``time: command``).

Time ``t_s`` is trajectory-local: 0 at the start. Before 0 a trajectory holds its start, after
``duration_s`` its end (with zero derivatives), so sampling never extrapolates.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Protocol

from controllers._fastinit import fast_constructor
from controllers.types import ZERO3, Setpoint, Vec3

_make_setpoint = fast_constructor(Setpoint, 7)  # == Setpoint(p, v, a, j, s, yaw, yaw_rate), positional, faster

_MINJERK_PEAK_SPEED = 15.0 / 8.0  # max of s'(tau), at tau = 1/2
_MINJERK_PEAK_ACCEL = 10.0 / math.sqrt(3.0)  # max of |s''(tau)|, at tau = 1/2 -+ sqrt(3)/6


class TrajectoryError(ValueError):
    """A trajectory request that cannot be built or flown (reason and numbers in the message)."""


class Trajectory(Protocol):
    @property
    def duration_s(self) -> float:
        """Seconds until the end point is reached (``inf``: never ends)."""
        ...

    def sample(self, t_s: float) -> Setpoint:
        """Reference at trajectory time ``t_s`` (s); clamps outside [0, duration_s]."""
        ...

    def max_accel_m_s2(self) -> float:
        """sup_t ||a*(t)|| in m/s^2 (analytic), for [4.2.36]."""
        ...

    def bounds_m(self) -> tuple[Vec3, Vec3]:
        """(lower, upper) corners of a world-ENU box containing every p*(t), m."""
        ...


def _add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(k: float, a: Vec3) -> Vec3:
    return (k * a[0], k * a[1], k * a[2])


def _norm(a: Vec3) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _wrap_pi(x: float) -> float:
    return (x + math.pi) % (2.0 * math.pi) - math.pi


def _finite_vec(name: str, v: Vec3) -> Vec3:
    if len(v) != 3 or not all(math.isfinite(float(c)) for c in v):
        raise TrajectoryError(f"{name} must be three finite numbers, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def _finite(name: str, x: float, *, positive: bool = False, nonneg: bool = False) -> float:
    x = float(x)
    if not math.isfinite(x):
        raise TrajectoryError(f"{name} must be finite, got {x!r}")
    if positive and x <= 0.0:
        raise TrajectoryError(f"{name} must be > 0, got {x!r}")
    if nonneg and x < 0.0:
        raise TrajectoryError(f"{name} must be >= 0, got {x!r}")
    return x


# --------------------------------------------------------------------------------------------- kinds


@dataclass(frozen=True, slots=True)
class Hold:
    """Constant reference at ``p_m`` with heading ``yaw_rad`` for ``hold_s`` seconds (default: forever)."""

    p_m: Vec3
    yaw_rad: float = 0.0
    hold_s: float = math.inf

    def __post_init__(self) -> None:
        _finite_vec("hold point", self.p_m)
        _finite("yaw", self.yaw_rad)
        if math.isnan(self.hold_s) or self.hold_s < 0.0:
            raise TrajectoryError(f"hold duration must be >= 0, got {self.hold_s!r}")

    @property
    def duration_s(self) -> float:
        return self.hold_s

    def sample(self, t_s: float) -> Setpoint:
        return _make_setpoint(self.p_m, ZERO3, ZERO3, ZERO3, ZERO3, self.yaw_rad, 0.0)

    def max_accel_m_s2(self) -> float:
        return 0.0

    def bounds_m(self) -> tuple[Vec3, Vec3]:
        return self.p_m, self.p_m


@dataclass(frozen=True, slots=True)
class MinJerk:
    """Minimum-jerk rest-to-rest move from ``start_m`` to ``end_m`` in ``move_s`` seconds.

    p*(t) = p0 + (p1 - p0) s(t/T) with s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5; its derivatives are
    s', s'', s''', s'''' over T, T^2, T^3, T^4. Peak speed 15/8 |d|/T, peak acceleration
    10/sqrt(3) |d|/T^2. The yaw is blended with the same s along the shortest angle.
    """

    start_m: Vec3
    end_m: Vec3
    move_s: float
    yaw_start_rad: float = 0.0
    yaw_end_rad: float = 0.0

    def __post_init__(self) -> None:
        _finite_vec("start", self.start_m)
        _finite_vec("target", self.end_m)
        _finite("move duration", self.move_s, positive=True)
        _finite("start yaw", self.yaw_start_rad)
        _finite("target yaw", self.yaw_end_rad)

    @staticmethod
    def with_speed(start_m: Vec3, end_m: Vec3, speed_m_s: float, min_move_s: float = 1.0,
                   yaw_start_rad: float = 0.0, yaw_end_rad: float = 0.0) -> MinJerk:
        """The move whose peak speed is ``speed_m_s`` (m/s), at least ``min_move_s`` long."""
        v = _finite("speed", speed_m_s, positive=True)
        d = _norm(_sub(_finite_vec("target", end_m), _finite_vec("start", start_m)))
        dyaw = abs(_wrap_pi(yaw_end_rad - yaw_start_rad))
        move_s = max(min_move_s, _MINJERK_PEAK_SPEED * d / v, _MINJERK_PEAK_SPEED * dyaw / 0.5)
        return MinJerk(start_m, end_m, move_s, yaw_start_rad, yaw_end_rad)

    @property
    def duration_s(self) -> float:
        return self.move_s

    def sample(self, t_s: float) -> Setpoint:
        T = self.move_s
        tau = min(max(t_s / T, 0.0), 1.0)
        inside = 0.0 < t_s < T
        t2, t3 = tau * tau, tau * tau * tau
        s0 = t3 * (10.0 - 15.0 * tau + 6.0 * t2)
        if inside:
            s1 = 30.0 * t2 * (1.0 - 2.0 * tau + t2) / T
            s2 = (60.0 * tau - 180.0 * t2 + 120.0 * t3) / (T * T)
            s3 = (60.0 - 360.0 * tau + 360.0 * t2) / (T * T * T)
            s4 = (-360.0 + 720.0 * tau) / (T * T * T * T)
        else:
            s1 = s2 = s3 = s4 = 0.0
        d = _sub(self.end_m, self.start_m)
        dyaw = _wrap_pi(self.yaw_end_rad - self.yaw_start_rad)
        return _make_setpoint(  # p, v, a, jerk, snap, yaw, yaw rate
            _add(self.start_m, _scale(s0, d)),
            _scale(s1, d),
            _scale(s2, d),
            _scale(s3, d),
            _scale(s4, d),
            _wrap_pi(self.yaw_start_rad + s0 * dyaw),
            s1 * dyaw,
        )

    def max_accel_m_s2(self) -> float:
        return _MINJERK_PEAK_ACCEL * _norm(_sub(self.end_m, self.start_m)) / (self.move_s * self.move_s)

    def bounds_m(self) -> tuple[Vec3, Vec3]:
        # s(tau) is monotone in [0, 1]: the path is the segment between the end points.
        lo = (min(self.start_m[0], self.end_m[0]), min(self.start_m[1], self.end_m[1]),
              min(self.start_m[2], self.end_m[2]))
        hi = (max(self.start_m[0], self.end_m[0]), max(self.start_m[1], self.end_m[1]),
              max(self.start_m[2], self.end_m[2]))
        return lo, hi


@dataclass(frozen=True, slots=True)
class Brake:
    """Quintic from ``start_m`` moving at ``v0_m_s`` (zero acceleration) to rest at ``end_m`` in ``move_s`` seconds.

    Per axis, with h = p1 - p0 and tau = t/T: p*(t) = p0 + v0 T b(tau) + h s(tau), s the minimum-jerk blend
    (``MinJerk``) and b(tau) = tau - 6 tau^3 + 8 tau^4 - 3 tau^5 (b(0) = b(1) = 0, b'(0) = 1, b'(1) = b''(0) = b''(1)
    = 0): the unique quintic with those end states. Along a 1-D move (v0 along h) its velocity is
    (h/T) (1-tau)^2 (r + 2 r tau + (30 - 15 r) tau^2), r = v0 T / h: it never reverses (no overshoot of ``end_m``)
    for r <= 2.5; ``to_rest`` picks r = 2 (then v = v0 (1-tau)^2 (1+2tau), peak deceleration 1.5 v0 / T). Used at a
    late lift-off (``ControlLoop._on_liftoff``): the climb planned from where the vehicle is and how fast it moves.
    """

    start_m: Vec3
    v0_m_s: Vec3
    end_m: Vec3
    move_s: float
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        _finite_vec("start", self.start_m)
        _finite_vec("start velocity", self.v0_m_s)
        _finite_vec("target", self.end_m)
        _finite("move duration", self.move_s, positive=True)
        _finite("yaw", self.yaw_rad)

    @staticmethod
    def to_rest(start_m: Vec3, v0_m_s: Vec3, end_m: Vec3, speed_m_s: float, yaw_rad: float = 0.0) -> Brake:
        """The move to rest at ``end_m``: a minimum-jerk pace at peak ``speed_m_s`` (m/s) when the start speed along
        the move is below that, else braking with r = 2 (T = 2 h / v0), at least 0.3 s."""
        v = _finite("speed", speed_m_s, positive=True)
        d = _sub(_finite_vec("target", end_m), _finite_vec("start", start_m))
        h = _norm(d)
        along = (v0_m_s[0] * d[0] + v0_m_s[1] * d[1] + v0_m_s[2] * d[2]) / h if h > 0.0 else 0.0
        move_s = _MINJERK_PEAK_SPEED * h / v
        if along > 0.0:
            move_s = min(move_s, 2.0 * h / along)
        return Brake(start_m, v0_m_s, end_m, max(0.3, move_s), yaw_rad)

    @property
    def duration_s(self) -> float:
        return self.move_s

    def sample(self, t_s: float) -> Setpoint:
        T = self.move_s
        if t_s >= T:
            return Setpoint(p_m=self.end_m, yaw_rad=self.yaw_rad)
        tau = max(t_s / T, 0.0)
        t2, t3 = tau * tau, tau * tau * tau
        s = (t3 * (10.0 - 15.0 * tau + 6.0 * t2), 30.0 * t2 * (1.0 - 2.0 * tau + t2) / T,
             (60.0 * tau - 180.0 * t2 + 120.0 * t3) / (T * T), (60.0 - 360.0 * tau + 360.0 * t2) / (T * T * T),
             (-360.0 + 720.0 * tau) / (T * T * T * T))
        b = (T * (tau - 6.0 * t3 + 8.0 * t3 * tau - 3.0 * t3 * t2), 1.0 - 18.0 * t2 + 32.0 * t3 - 15.0 * t3 * tau,
             (-36.0 * tau + 96.0 * t2 - 60.0 * t3) / T, (-36.0 + 192.0 * tau - 180.0 * t2) / (T * T),
             (192.0 - 360.0 * tau) / (T * T * T))
        h, v0 = _sub(self.end_m, self.start_m), self.v0_m_s
        out = [_add(_scale(s[k], h), _scale(b[k], v0)) for k in range(5)]
        return _make_setpoint(_add(self.start_m, out[0]), out[1], out[2], out[3], out[4], self.yaw_rad, 0.0)

    def _grid(self) -> tuple[float, list[Setpoint]]:
        n = 512
        dt = self.move_s / n
        return dt, [self.sample(dt * k) for k in range(n + 1)]

    def max_accel_m_s2(self) -> float:
        """The largest |a*| on a 512-point grid, raised by what the jerk and snap allow between its points (an
        upper bound, within ~0.1 % of the true maximum)."""
        dt, pts = self._grid()
        j = max(_norm(p.j_m_s3) for p in pts)
        sn = max(_norm(p.s_m_s4) for p in pts)
        return max(_norm(p.a_m_s2) for p in pts) + 0.5 * dt * j + 0.125 * dt * dt * sn

    def bounds_m(self) -> tuple[Vec3, Vec3]:
        """The grid's box, padded by what the speed allows between its points (contains the whole path)."""
        dt, pts = self._grid()
        pad = 0.5 * dt * max(_norm(p.v_m_s) for p in pts) + 0.125 * dt * dt * max(_norm(p.a_m_s2) for p in pts)
        return ((min(p.p_m[0] for p in pts) - pad, min(p.p_m[1] for p in pts) - pad, min(p.p_m[2] for p in pts) - pad),
                (max(p.p_m[0] for p in pts) + pad, max(p.p_m[1] for p in pts) + pad, max(p.p_m[2] for p in pts) + pad))


@dataclass(frozen=True, slots=True)
class Circle:
    """Circle of ``radius_m`` about ``centre_m`` at constant angular speed ``omega_rad_s`` for ``run_s``.

    The plane is the horizontal plane tilted by ``tilt_rad`` about the world x axis (as the old GUI's
    "plane tilt"): p*(t) = c + r (cos th u + sin th w), th = phase0 + omega t, u = e_x,
    w = (0, cos tilt, sin tilt). Derivatives: the k-th one is r omega^k (cos(th + k pi/2) u +
    sin(th + k pi/2) w); ||a*|| = r omega^2.

    ``ramp_s`` > 0: the angular speed rises from 0 to omega over the first ``ramp_s`` seconds and falls back to 0
    over the last ones, th-dot = omega h(t / ramp_s) with the minimum-jerk blend h(x) = 10 x^3 - 15 x^4 + 6 x^5
    (and h((run - t) / ramp_s) at the end), so p*, v*, a* and jerk* are continuous at both ends (with 0 the
    velocity jumps from 0 to r omega and back: a reference no vehicle can follow). th = phase0 + omega S(t),
    S = ramp_s H(t / ramp_s) on the way up, H(x) = 5/2 x^4 - 3 x^5 + x^6 (H' = h), t - ramp_s / 2 in between,
    so the full-speed part covers omega (run_s - 2 ramp_s) and each ramp omega ramp_s / 2. With f(th) = cos th u +
    sin th w (f'' = -f) and th_k the k-th derivative of th: v* = r f' th_1, a* = r (-f th_1^2 + f' th_2),
    jerk* = r (-f' th_1^3 - 3 f th_1 th_2 + f' th_3), snap* = r (f th_1^4 - 6 f' th_1^2 th_2 - 3 f th_2^2
    - 4 f th_1 th_3 + f' th_4). Needs 2 ramp_s <= run_s.
    """

    centre_m: Vec3
    radius_m: float
    omega_rad_s: float
    run_s: float
    tilt_rad: float = 0.0
    phase0_rad: float = 0.0
    yaw_rad: float = 0.0
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        _finite_vec("circle centre", self.centre_m)
        _finite("circle radius", self.radius_m, positive=True)
        _finite("circle angular speed", self.omega_rad_s)
        _finite("circle duration", self.run_s, nonneg=True)
        _finite("circle tilt", self.tilt_rad)
        _finite("circle phase", self.phase0_rad)
        _finite("yaw", self.yaw_rad)
        _finite("circle ramp", self.ramp_s, nonneg=True)
        if 2.0 * self.ramp_s > self.run_s:
            raise TrajectoryError(f"circle ramp {self.ramp_s:g} s: the two ramps must fit in the duration "
                                  f"{self.run_s:g} s")

    def _phase(self, t_s: float) -> tuple[float, float, float, float, float]:
        """(th, th-dot, th-ddot, th-dddot, th-ddddot) at trajectory time ``t_s`` in [0, run_s] (class doc)."""
        om, tr_s, run = self.omega_rad_s, self.ramp_s, self.run_s
        if tr_s <= 0.0:
            return self.phase0_rad + om * t_s, om, 0.0, 0.0, 0.0
        sign = 1.0
        if t_s <= tr_s:
            x = t_s / tr_s
        elif t_s >= run - tr_s:
            x, sign = (run - t_s) / tr_s, -1.0
        else:
            return self.phase0_rad + om * (t_s - 0.5 * tr_s), om, 0.0, 0.0, 0.0
        x2 = x * x
        big_h = x2 * x2 * (2.5 - 3.0 * x + x2)  # H(x)
        h = x2 * x * (10.0 - 15.0 * x + 6.0 * x2)
        h1 = 30.0 * x2 * (1.0 - 2.0 * x + x2) / tr_s
        h2 = (60.0 * x - 180.0 * x2 + 120.0 * x2 * x) / (tr_s * tr_s)
        h3 = (60.0 - 360.0 * x + 360.0 * x2) / (tr_s * tr_s * tr_s)
        if sign > 0.0:
            th = self.phase0_rad + om * tr_s * big_h
        else:  # the way down mirrors the way up: S(t) = S(run) - ramp H((run - t) / ramp), d/dt flips odd orders
            th = self.phase0_rad + om * ((run - 1.5 * tr_s) + tr_s * (0.5 - big_h))
            h1, h3 = -h1, -h3
        return th, om * h, om * h1, om * h2, om * h3

    def _axes(self) -> tuple[Vec3, Vec3]:
        return (1.0, 0.0, 0.0), (0.0, math.cos(self.tilt_rad), math.sin(self.tilt_rad))

    @property
    def duration_s(self) -> float:
        return self.run_s

    def point_at_phase(self, th: float) -> Vec3:
        u, w = self._axes()
        r = self.radius_m
        return _add(self.centre_m, _add(_scale(r * math.cos(th), u), _scale(r * math.sin(th), w)))

    def sample(self, t_s: float) -> Setpoint:
        inside = 0.0 < t_s < self.run_s
        tc = min(max(t_s, 0.0), self.run_s)
        if self.ramp_s > 0.0:
            return self._sample_ramped(tc, inside)
        th = self.phase0_rad + self.omega_rad_s * tc
        u, w = self._axes()
        c, s = math.cos(th), math.sin(th)
        r, om = self.radius_m, self.omega_rad_s

        def deriv(k: int) -> Vec3:
            # d^k/dt^k of (cos th, sin th) = om^k (cos(th + k pi/2), sin(th + k pi/2))
            ck = (c, -s, -c, s)[k % 4]
            sk = (s, c, -s, -c)[k % 4]
            g = r * om**k
            return _add(_scale(g * ck, u), _scale(g * sk, w))

        if not inside:
            return _make_setpoint(_add(self.centre_m, deriv(0)), ZERO3, ZERO3, ZERO3, ZERO3, self.yaw_rad, 0.0)
        # p, v, a, jerk, snap, yaw, yaw rate
        return _make_setpoint(_add(self.centre_m, deriv(0)), deriv(1), deriv(2), deriv(3), deriv(4), self.yaw_rad, 0.0)

    def _sample_ramped(self, tc: float, inside: bool) -> Setpoint:
        th, t1, t2, t3, t4 = self._phase(tc)
        u, w = self._axes()
        c, s = math.cos(th), math.sin(th)
        r = self.radius_m
        f = _add(_scale(c, u), _scale(s, w))  # f(th)
        fd = _add(_scale(-s, u), _scale(c, w))  # f'(th); f'' = -f
        p = _add(self.centre_m, _scale(r, f))
        if not inside:
            return _make_setpoint(p, ZERO3, ZERO3, ZERO3, ZERO3, self.yaw_rad, 0.0)
        v = _scale(r * t1, fd)
        a = _add(_scale(-r * t1 * t1, f), _scale(r * t2, fd))
        j = _add(_scale(-3.0 * r * t1 * t2, f), _scale(r * (t3 - t1 * t1 * t1), fd))
        sn = _add(_scale(r * (t1 ** 4 - 3.0 * t2 * t2 - 4.0 * t1 * t3), f), _scale(r * (t4 - 6.0 * t1 * t1 * t2), fd))
        return _make_setpoint(p, v, a, j, sn, self.yaw_rad, 0.0)

    def max_accel_m_s2(self) -> float:
        om = abs(self.omega_rad_s)
        if self.ramp_s > 0.0:  # ||a*|| = r sqrt(th_1^4 + th_2^2) <= r sqrt(om^4 + (om max h' / ramp)^2), max h' = 15/8
            return self.radius_m * math.hypot(om * om, _MINJERK_PEAK_SPEED * om / self.ramp_s)
        return self.radius_m * self.omega_rad_s * self.omega_rad_s

    def bounds_m(self) -> tuple[Vec3, Vec3]:
        u, w = self._axes()
        ext = tuple(self.radius_m * math.hypot(u[i], w[i]) for i in range(3))
        return _sub(self.centre_m, (ext[0], ext[1], ext[2])), _add(self.centre_m, (ext[0], ext[1], ext[2]))


@dataclass(frozen=True, slots=True)
class Sequence:
    """Legs flown one after the other; leg k starts when leg k-1 ends. Only the last may be endless."""

    legs: tuple[Trajectory, ...]

    def __post_init__(self) -> None:
        if not self.legs:
            raise TrajectoryError("a sequence needs at least one leg")
        for i, leg in enumerate(self.legs[:-1]):
            if not math.isfinite(leg.duration_s):
                raise TrajectoryError(f"leg {i} never ends; only the last leg of a sequence may be endless")

    def _starts(self) -> list[float]:
        starts = [0.0]
        for leg in self.legs[:-1]:
            starts.append(starts[-1] + leg.duration_s)
        return starts

    @property
    def duration_s(self) -> float:
        return sum(leg.duration_s for leg in self.legs)

    def leg_index(self, t_s: float) -> int:
        return max(0, bisect.bisect_right(self._starts(), t_s) - 1)

    def sample(self, t_s: float) -> Setpoint:
        # leg k with starts[k] <= t_s < starts[k + 1] (the first before 0, the last from its start on or for a NaN
        # time): ``leg_index``, with the starts summed as ``_starts`` sums them, without building the list
        legs = self.legs
        t0 = 0.0
        last = len(legs) - 1
        for k in range(last):
            leg = legs[k]
            t1 = t0 + leg.duration_s
            if t_s < t1:
                return leg.sample(t_s - t0)
            t0 = t1
        return legs[last].sample(t_s - t0)

    def max_accel_m_s2(self) -> float:
        return max(leg.max_accel_m_s2() for leg in self.legs)

    def bounds_m(self) -> tuple[Vec3, Vec3]:
        boxes = [leg.bounds_m() for leg in self.legs]
        lo = tuple(min(b[0][i] for b in boxes) for i in range(3))
        hi = tuple(max(b[1][i] for b in boxes) for i in range(3))
        return (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])


def end_of(traj: Trajectory) -> Setpoint:
    """The rest state at the end of a finite trajectory (the start of the next leg)."""
    if not math.isfinite(traj.duration_s):
        raise TrajectoryError("an endless trajectory has no end point")
    sp = traj.sample(traj.duration_s)
    return Setpoint(p_m=sp.p_m, yaw_rad=sp.yaw_rad)


# --------------------------------------------------------------------------------------------- checks


@dataclass(frozen=True, slots=True)
class Geofence:
    """World-ENU box the reference must stay in, m."""

    lower_m: Vec3 = (-3.0, -3.0, -0.1)
    upper_m: Vec3 = (3.0, 3.0, 3.0)

    def contains(self, p_m: Vec3, margin_m: float = 0.0) -> bool:
        return all(self.lower_m[i] - margin_m <= p_m[i] <= self.upper_m[i] + margin_m for i in range(3))

    def clamp(self, p_m: Vec3) -> Vec3:
        c = tuple(min(max(p_m[i], self.lower_m[i]), self.upper_m[i]) for i in range(3))
        return (c[0], c[1], c[2])


def check_trajectory(traj: Trajectory, fence: Geofence, accel_limit_m_s2: float) -> None:
    """Refuse (``TrajectoryError``) a trajectory leaving ``fence`` or with ||a*||max >= the limit.

    ``accel_limit_m_s2`` is the bound of [4.2.36]: ||a*||max < g - 3(rho~ + kb sigma~ + M sigma~')
    for the bounded law (see ``controllers.gains``).
    """
    lo, hi = traj.bounds_m()
    axes = "xyz"
    for i in range(3):
        if lo[i] < fence.lower_m[i] or hi[i] > fence.upper_m[i]:
            raise TrajectoryError(
                f"trajectory leaves the geofence on {axes[i]}: spans [{lo[i]:.3f}, {hi[i]:.3f}] m, "
                f"fence is [{fence.lower_m[i]:.3f}, {fence.upper_m[i]:.3f}] m")
    a_max = traj.max_accel_m_s2()
    if not a_max < accel_limit_m_s2:
        raise TrajectoryError(
            f"trajectory breaks (4.2.36): ||a*||max = {a_max:.3f} m/s^2 must be < {accel_limit_m_s2:.3f} m/s^2 "
            f"(g - 3(rho~ + kb sigma~ + M sigma~')); slow it down")


# --------------------------------------------------------------------------------------------- specs


@dataclass(frozen=True, slots=True)
class HoldSpec:
    """Hold a point (None: the current reference point) with a heading (None: the current one)."""

    p_m: Vec3 | None = None
    yaw_rad: float | None = None
    hold_s: float = math.inf


@dataclass(frozen=True, slots=True)
class GotoSpec:
    """Minimum-jerk move to ``target_m``; give ``duration_s`` or ``speed_m_s`` (peak speed), not both."""

    target_m: Vec3
    yaw_rad: float | None = None
    duration_s: float | None = None
    speed_m_s: float | None = 0.5


@dataclass(frozen=True, slots=True)
class CircleSpec:
    """Fly to the nearest point of the circle at ``approach_speed_m_s``, then circle for ``duration_s``."""

    centre_m: Vec3
    radius_m: float
    omega_rad_s: float
    duration_s: float
    tilt_rad: float = 0.0
    approach_speed_m_s: float = 0.5
    ramp_s: float = 0.0  # Circle.ramp_s: the angular speed's smooth rise and fall (inside duration_s)


@dataclass(frozen=True, slots=True)
class TakeoffSpec:
    """Climb vertically to ``altitude_m`` (world z) at peak speed ``speed_m_s``, then hold."""

    altitude_m: float = 1.0
    speed_m_s: float = 0.5
    leg_s: float = math.inf  # total leg time, climb included (inf: hold at the top forever)


@dataclass(frozen=True, slots=True)
class LandSpec:
    """Descend vertically to ``ground_z_m - below_m`` at peak speed ``speed_m_s`` (below: ensures contact), then
    on to ``min(floor_z_m, ground_z_m - press_m) - below_m`` when lower (``land``)."""

    ground_z_m: float = 0.0
    speed_m_s: float = 0.3
    below_m: float = 0.05
    floor_z_m: float | None = None  # world z of the lowest surface (None: no floor bound), m
    press_m: float = 0.0  # the reference ends at least this far below ground_z_m, m


@dataclass(frozen=True, slots=True)
class ThesisSequenceSpec:
    """§11.1: hover (0,0,2), (0,1,2), (1,-1,2), circle c=(0.6,-0.3,2) r=1 m 0.1 rad/s, back to (0,0,2).

    ``smooth`` False gives the thesis's steps (Hold legs); True joins the points with minimum-jerk moves
    of ``move_s`` inside each ``leg_s`` leg.
    """

    leg_s: float = 30.0
    smooth: bool = True
    move_s: float = 6.0


@dataclass(frozen=True, slots=True)
class SequenceSpec:
    legs: tuple[LegSpec, ...]


@dataclass(frozen=True, slots=True)
class PlannerTextSpec:
    """The old GUI's planner text, see ``parse_planner``."""

    text: str


LegSpec = HoldSpec | GotoSpec | CircleSpec | TakeoffSpec | LandSpec
TrajectorySpec = LegSpec | ThesisSequenceSpec | SequenceSpec | PlannerTextSpec


def build(spec: TrajectorySpec, start: Setpoint) -> Trajectory:
    """Build the trajectory requested by ``spec`` starting at rest at ``start`` (the current reference)."""
    p0, yaw0 = start.p_m, start.yaw_rad
    if isinstance(spec, HoldSpec):
        return Hold(spec.p_m if spec.p_m is not None else p0, spec.yaw_rad if spec.yaw_rad is not None else yaw0,
                    spec.hold_s)
    if isinstance(spec, GotoSpec):
        yaw1 = spec.yaw_rad if spec.yaw_rad is not None else yaw0
        target = _finite_vec("target", spec.target_m)
        if spec.duration_s is not None:
            return MinJerk(p0, target, _finite("duration", spec.duration_s, positive=True), yaw0, yaw1)
        if spec.speed_m_s is None:
            raise TrajectoryError("goto needs a duration_s or a speed_m_s")
        return MinJerk.with_speed(p0, target, spec.speed_m_s, yaw_start_rad=yaw0, yaw_end_rad=yaw1)
    if isinstance(spec, CircleSpec):
        c = _finite_vec("circle centre", spec.centre_m)
        probe = Circle(c, spec.radius_m, spec.omega_rad_s, spec.duration_s, spec.tilt_rad, 0.0, yaw0)
        u, w = probe._axes()
        rel = _sub(p0, c)
        ru = rel[0] * u[0] + rel[1] * u[1] + rel[2] * u[2]
        rw = rel[0] * w[0] + rel[1] * w[1] + rel[2] * w[2]
        phase = math.atan2(rw, ru) if math.hypot(ru, rw) > 1e-9 else 0.0
        circle = Circle(c, spec.radius_m, spec.omega_rad_s, spec.duration_s, spec.tilt_rad, phase, yaw0, spec.ramp_s)
        approach = MinJerk.with_speed(p0, circle.point_at_phase(phase), spec.approach_speed_m_s,
                                      yaw_start_rad=yaw0, yaw_end_rad=yaw0)
        return Sequence((approach, circle))
    if isinstance(spec, TakeoffSpec):
        return takeoff(start, spec.altitude_m, spec.speed_m_s, spec.leg_s)
    if isinstance(spec, LandSpec):
        return land(start, spec.ground_z_m, spec.speed_m_s, spec.below_m, spec.floor_z_m, spec.press_m)
    if isinstance(spec, ThesisSequenceSpec):
        return thesis_sequence(start, spec.leg_s, spec.smooth, spec.move_s)
    if isinstance(spec, SequenceSpec):
        return _build_legs(spec.legs, start)
    if isinstance(spec, PlannerTextSpec):
        return _build_legs(parse_planner(spec.text), start)
    raise TrajectoryError(f"unknown trajectory spec {type(spec).__name__}")


def _build_legs(legs: tuple[LegSpec, ...], start: Setpoint) -> Trajectory:
    if not legs:
        raise TrajectoryError("a sequence needs at least one leg")
    built: list[Trajectory] = []
    here = start
    for i, leg in enumerate(legs):
        traj = build(leg, here)
        built.append(traj)
        if i < len(legs) - 1:
            if not math.isfinite(traj.duration_s):
                raise TrajectoryError(f"leg {i} never ends; only the last leg may be endless")
            here = end_of(traj)
    return built[0] if len(built) == 1 else Sequence(tuple(built))


def takeoff(start: Setpoint, altitude_m: float, speed_m_s: float = 0.5, leg_s: float = math.inf) -> Trajectory:
    """Vertical minimum-jerk climb from the start point to z = ``altitude_m``, then hold there.

    ``leg_s``: total time of the leg (climb + hold); ``inf`` holds forever.
    """
    z = _finite("takeoff altitude", altitude_m)
    top = (start.p_m[0], start.p_m[1], z)
    climb = MinJerk.with_speed(start.p_m, top, speed_m_s, yaw_start_rad=start.yaw_rad, yaw_end_rad=start.yaw_rad)
    if math.isnan(leg_s) or leg_s <= 0.0:
        raise TrajectoryError(f"takeoff leg time must be > 0, got {leg_s!r}")
    return Sequence((climb, Hold(top, start.yaw_rad, max(0.0, leg_s - climb.duration_s))))


def land(start: Setpoint, ground_z_m: float = 0.0, speed_m_s: float = 0.3, below_m: float = 0.05,
         floor_z_m: float | None = None, press_m: float = 0.0) -> Trajectory:
    """Vertical minimum-jerk descent to ``ground_z_m - below_m`` (m), then hold (pressing lightly on the ground).

    A second minimum-jerk descent at the same peak speed follows, to ``min(floor_z_m, ground_z_m - press_m) -
    below_m``, when that is lower (``floor_z_m`` None: no floor bound). ``floor_z_m`` (world z of the lowest
    surface, e.g. ``safety.ground_z_m``) brings down a vehicle that took off from a raised surface (a table) and
    lands beside it; ``press_m`` (m) puts the reference that far below the take-off height, so that a vehicle at
    rest there is clearly pressed down rather than following its reference (the land detector's sign that it
    stands on something). The first leg's soft arrival is kept: the second starts from rest at its end.
    """
    z = _finite("ground height", ground_z_m) - _finite("land depth", below_m, nonneg=True)
    yaw = start.yaw_rad
    bottom = (start.p_m[0], start.p_m[1], z)
    legs: list[Trajectory] = [MinJerk.with_speed(start.p_m, bottom, speed_m_s, yaw_start_rad=yaw, yaw_end_rad=yaw)]
    lowest = ground_z_m - _finite("press depth", press_m, nonneg=True)
    if floor_z_m is not None:
        lowest = min(lowest, _finite("floor height", floor_z_m))
    if lowest - below_m < z:
        deep = (bottom[0], bottom[1], lowest - below_m)
        legs.append(MinJerk.with_speed(bottom, deep, speed_m_s, yaw_start_rad=yaw, yaw_end_rad=yaw))
        bottom = deep
    return Sequence((*legs, Hold(bottom, yaw)))


THESIS_POINTS_M: tuple[Vec3, ...] = ((0.0, 0.0, 2.0), (0.0, 1.0, 2.0), (1.0, -1.0, 2.0))
THESIS_CIRCLE = ((0.6, -0.3, 2.0), 1.0, 0.1)  # centre m, radius m, angular speed rad/s (§11.1)


def thesis_sequence(start: Setpoint, leg_s: float = 30.0, smooth: bool = True, move_s: float = 6.0) -> Trajectory:
    """The §11.1 flight: each leg lasts ``leg_s``; the first leg moves from ``start`` to (0, 0, 2)."""
    leg_s = _finite("leg duration", leg_s, positive=True)
    centre, radius, omega = THESIS_CIRCLE
    yaw = start.yaw_rad
    legs: list[Trajectory] = []
    here = start.p_m

    def go(target: Vec3) -> None:
        nonlocal here
        if smooth:
            mv = min(move_s, leg_s)
            legs.append(MinJerk(here, target, mv, yaw, yaw))
            if leg_s > mv:
                legs.append(Hold(target, yaw, leg_s - mv))
        else:
            legs.append(Hold(target, yaw, leg_s))
        here = target

    for p in THESIS_POINTS_M:
        go(p)
    # Circle: enter at the circle point nearest the last hover point; the entry move is part of the leg.
    rel = _sub(here, centre)
    phase = math.atan2(rel[1], rel[0])
    circle_run = leg_s
    entry = Circle(centre, radius, omega, 0.0, 0.0, phase, yaw).point_at_phase(phase)
    if smooth:
        entry_s = min(move_s / 2.0, leg_s / 2.0)
        legs.append(MinJerk(here, entry, entry_s, yaw, yaw))
        circle_run = leg_s - entry_s
    legs.append(Circle(centre, radius, omega, circle_run, 0.0, phase, yaw))
    here = Circle(centre, radius, omega, circle_run, 0.0, phase, yaw).point_at_phase(phase + omega * circle_run)
    go(THESIS_POINTS_M[0])
    legs.append(Hold(THESIS_POINTS_M[0], yaw))
    return Sequence(tuple(legs))


def motion_s(traj: Trajectory) -> float:
    """How long ``traj`` moves before it only holds for ever: its duration when finite; for a sequence ending in
    an endless hold (``thesis_sequence``, a takeoff, a planner), the legs before that hold; inf for a trajectory
    that never settles (an endless circle)."""
    if math.isfinite(traj.duration_s):
        return traj.duration_s
    if isinstance(traj, Hold):
        return 0.0
    if isinstance(traj, Sequence):
        return sum(leg.duration_s for leg in traj.legs[:-1]) + motion_s(traj.legs[-1])
    return math.inf


def parse_planner(text: str) -> tuple[LegSpec, ...]:
    """Parse the old GUI planner: one ``time: command`` per line (``#`` comments, blank lines ignored).

    ``time`` is the absolute start time of the command in seconds (increasing); the command runs
    until the next line's time. Commands (metres, seconds, rad/s)::

        takeoff Z              goto X Y Z            hold
        circle CX CY CZ R W [TILT_RAD]               land

    A goto is a minimum-jerk move lasting half its slot (at most 10 s), then it holds; a takeoff climbs
    at 0.5 m/s and holds for the rest of its slot; a circle circles for its slot after its entry move
    (so later lines start later by that move). The last command runs forever (a circle there is
    refused: it needs an end); ``land`` may only be last.
    """
    rows: list[tuple[float, list[str], int]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if ":" not in line:
            raise TrajectoryError(f"planner line {lineno}: expected 'time: command', got {raw!r}")
        t_txt, cmd_txt = line.split(":", 1)
        try:
            t = float(t_txt)
        except ValueError as exc:
            raise TrajectoryError(f"planner line {lineno}: bad time {t_txt.strip()!r}") from exc
        if not math.isfinite(t) or t < 0.0:
            raise TrajectoryError(f"planner line {lineno}: time must be finite and >= 0")
        if rows and t <= rows[-1][0]:
            raise TrajectoryError(f"planner line {lineno}: times must increase ({t} after {rows[-1][0]})")
        words = cmd_txt.split()
        if not words:
            raise TrajectoryError(f"planner line {lineno}: missing command")
        rows.append((t, words, lineno))
    if not rows:
        raise TrajectoryError("planner text has no commands")
    legs: list[LegSpec] = []
    if rows[0][0] > 0.0:
        legs.append(HoldSpec(hold_s=rows[0][0]))
    for k, (t, words, lineno) in enumerate(rows):
        slot = rows[k + 1][0] - t if k + 1 < len(rows) else math.inf
        name, args = words[0].lower(), words[1:]
        try:
            nums = [float(a) for a in args]
        except ValueError as exc:
            raise TrajectoryError(f"planner line {lineno}: arguments must be numbers: {args}") from exc

        def need(n: int, n_max: int | None = None, *, _name: str = name, _nums: list[float] = nums,
                 _lineno: int = lineno) -> None:
            if not (n <= len(_nums) <= (n_max if n_max is not None else n)):
                raise TrajectoryError(f"planner line {_lineno}: '{_name}' takes {n} numbers, got {len(_nums)}")

        if name == "hold":
            need(0)
            legs.append(HoldSpec(hold_s=slot))
        elif name == "goto":
            need(3)
            move = min(slot / 2.0, 10.0) if math.isfinite(slot) else 10.0
            legs.append(GotoSpec((nums[0], nums[1], nums[2]), duration_s=move, speed_m_s=None))
            legs.append(HoldSpec(hold_s=slot - move))
        elif name == "takeoff":
            need(1)
            legs.append(TakeoffSpec(altitude_m=nums[0], leg_s=slot))
        elif name == "land":
            need(0)
            if math.isfinite(slot):
                raise TrajectoryError(f"planner line {lineno}: 'land' must be the last command")
            legs.append(LandSpec())
        elif name == "circle":
            need(5, 6)
            if not math.isfinite(slot):
                raise TrajectoryError(f"planner line {lineno}: a circle cannot be the last command")
            legs.append(CircleSpec((nums[0], nums[1], nums[2]), nums[3], nums[4], duration_s=slot,
                                   tilt_rad=nums[5] if len(nums) > 5 else 0.0))
        else:
            raise TrajectoryError(f"planner line {lineno}: unknown command {name!r}")
    return tuple(legs)


__all__ = [
    "ZERO3", "Circle", "CircleSpec", "Geofence", "GotoSpec", "Hold", "HoldSpec", "LandSpec", "LegSpec",
    "MinJerk", "PlannerTextSpec", "Sequence", "SequenceSpec", "TakeoffSpec", "ThesisSequenceSpec",
    "Trajectory", "TrajectoryError", "TrajectorySpec", "build", "check_trajectory", "end_of", "land",
    "motion_s", "parse_planner", "takeoff", "thesis_sequence",
]
