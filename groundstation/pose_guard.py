"""Plausibility of the vehicle's mocap pose in flight: outliers and jumps (a forged frame, a body swap, a
re-numbered rigid body, a mislabelled marker set) and a frozen pose (the same pose repeated with fresh timestamps).

Found by fault injection (docs/reliability.md): the receiver accepted a pose under the vehicle's id whatever
it said, so a swap with a brick on the floor 1 m below made the controller climb out of the geofence. The
guard sits between the receiver and the estimator (``ControlLoop._on_frame``); a rejected pose is treated
as *no pose*, so the supervisor's mocap-lost failsafe (blind landing, docs/runtime.md §Supervisor) takes
over after ``mocap_timeout_s`` if no pose is accepted meanwhile.

* **Outlier**: the pose is farther from the constant-velocity prediction from the last accepted pose than
  ``gate_m + a_max dt^2 / 2`` (position) or ``gate_rad + omega_max dt`` (attitude), dt = mocap time since
  the last accepted pose (``_gate``). It is dropped; the stream goes on (a single forged "teleport" frame, a
  glitch). Not latched.
* **Jump**: the *stream* itself moved: ``jump_frames`` outliers in a row (no accepted pose between them), each
  consistent with the previous one (the same gates, ``_gate``), spanning at least ``jump_s`` of mocap time. Which
  of the two places is the vehicle cannot be known, so a jump in the air **latches**: every later pose is rejected
  until the vehicle is on the ground disarmed (``airborne`` false). A genuine stream that goes on (at >= 1/jump_s
  Hz) resets the candidate with each accepted pose, so no train of forged frames latches while it runs.
* **Old**: captured at or before the last accepted pose (a replayed / stale frame): rejected, not latched.
* **Frozen**: bit-identical position and attitude for longer than ``frozen_s`` of *airborne* time once the pose
  has changed in the air ``LIFTED_M`` above its last height on the ground, or ``frozen_takeoff_s`` while it has not
  (a rounded stream's last digits flip on a vehicle that still sits while its motors spool up; a flying vehicle's
  pose always changes in the last bits; a rounded, filtered or replayed stream repeats the pose while the vehicle
  sits, and keeps repeating it while the motors spool up: issue 14). Time on the ground does not count. Not latched: the
  pose is accepted again as soon as it moves (and passes the gates).

The gate arithmetic is one plain function, ``_gate``, compiled by numba where it is installed (``GS_NO_JIT``:
CPython runs it); ``PoseGuard`` owns the memory. Pure: no clock, no I/O; the loop passes mocap time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from controllers.jit import Kernel, jitable

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class PoseVerdict(StrEnum):
    OK = "ok"
    OUTLIER = "outlier"  # rejected: outside the gates, the stream not (yet) moved there
    JUMP = "jump"  # rejected now and latched until landed: the stream moved
    LATCHED = "latched"  # rejected: an earlier jump in this flight
    FROZEN = "frozen"  # rejected: the pose has not changed for frozen_s
    OLD = "old"  # rejected: captured before the last accepted pose (a replayed / stale frame)


@dataclass(frozen=True, slots=True)
class PoseGuardConfig:
    gate_m: float = 0.15  # position innovation allowed on top of the motion bound, m
    accel_max_m_s2: float = 20.0  # motion bound: |p - p_pred| <= gate + a dt^2 / 2, m/s^2
    gate_rad: float = 0.35  # attitude change allowed on top of the rate bound, rad
    omega_max_rad_s: float = 20.0  # attitude rate bound, rad/s
    frozen_s: float = 0.1  # identical pose for longer than this in the air = frozen, s (mocap time)
    frozen_takeoff_s: float = 2.5  # ... from take-off while the pose has not changed in the air yet, s
    jump_frames: int = 3  # consecutive consistent outliers that make a jump (latch)
    jump_s: float = 0.03  # ... spanning at least this much mocap time, s

    def __post_init__(self) -> None:
        for name in ("gate_m", "accel_max_m_s2", "gate_rad", "omega_max_rad_s", "frozen_s", "frozen_takeoff_s",
                     "jump_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"PoseGuardConfig.{name} must be finite and > 0, got {v}")
        if not (isinstance(self.jump_frames, int) and self.jump_frames >= 2):
            raise ValueError(f"PoseGuardConfig.jump_frames must be an int >= 2, got {self.jump_frames}")


@jitable
def _gate(t_s: float, p: Vec3, q: Quat, t_last: float, p0: Vec3, v0: Vec3, q0: Quat, c: Quat) -> Any:
    """The gates of a pose at ``t_s`` against the last one (``t_last`` < ``t_s``, ``p0``, ``v0``, ``q0``); ``c``:
    (gate_m, accel_max, gate_rad, omega_max). Returns (inside both gates, the distance to the constant-velocity
    prediction, m, the rotation angle, rad, dt, the velocity from the last pose)."""
    gate_m, a_max, gate_rad, w_max = c
    dt = t_s - t_last
    ex = p[0] - (p0[0] + v0[0] * dt)
    ey = p[1] - (p0[1] + v0[1] * dt)
    ez = p[2] - (p0[2] + v0[2] * dt)
    err = math.sqrt(ex * ex + ey * ey + ez * ez)
    d = abs(q[0] * q0[0] + q[1] * q0[1] + q[2] * q0[2] + q[3] * q0[3])
    ang = 2.0 * math.acos(d if d < 1.0 else 1.0)
    inside = err <= gate_m + 0.5 * a_max * dt * dt and ang <= gate_rad + w_max * dt
    return inside, err, ang, dt, ((p[0] - p0[0]) / dt, (p[1] - p0[1]) / dt, (p[2] - p0[2]) / dt)


def _gate_signature(nt: Any) -> tuple[Any, ...]:
    f = nt.float64
    v3, q4 = nt.UniTuple(f, 3), nt.UniTuple(f, 4)
    return (f, v3, q4, f, v3, v3, q4, q4)


GATE_KERNEL = Kernel(_gate, _gate_signature)
_OK = PoseVerdict.OK
_Z3: Vec3 = (0.0, 0.0, 0.0)


# how far above its last height on the ground a changed pose must be for the vehicle to count as moved in the air
# (then ``frozen_s`` applies; before, ``frozen_takeoff_s`` since the last change): above a rounded stream's digit
# flips and a mocap's noise on a vehicle that sits, below any climb's first tick, m
LIFTED_M = 0.01


class PoseGuard:
    """Has memory (the last accepted pose, the jump candidate, the latch): one per vehicle body, fed on the loop
    thread."""

    def __init__(self, config: PoseGuardConfig | None = None) -> None:
        self.cfg = c = config or PoseGuardConfig()
        self._kc = (float(c.gate_m), float(c.accel_max_m_s2), float(c.gate_rad), float(c.omega_max_rad_s))
        self._gate = GATE_KERNEL.entry()
        self._t: float | None = None
        self._p: Vec3 = _Z3
        self._q: Quat = (1.0, 0.0, 0.0, 0.0)
        self._v: Vec3 = _Z3
        self._same_since = math.nan  # mocap time the current value was first seen in the air
        self._raw: tuple[Vec3, Quat] | None = None
        self._moved_in_air = False  # the pose changed in the air since take-off, the vehicle up off the ground
        self._z_ground = math.nan  # the last height accepted on the ground, m (ENU)
        # the jump candidate: consecutive outliers consistent with each other (count, first time, last pose)
        self._n_out = 0
        self._t_out0 = math.nan
        self._t_out = math.nan
        self._p_out: Vec3 = _Z3
        self._q_out: Quat = (1.0, 0.0, 0.0, 0.0)
        self._v_out: Vec3 = _Z3
        self.latched = False
        self.last_reason = ""
        self.rejected = 0
        self.outliers = 0  # outliers dropped (not latched)

    def reset(self) -> None:
        self.__init__(self.cfg)  # type: ignore[misc]

    def _gates(self, t_s: float, p_m: Vec3, q_wxyz: Quat, t0: float, p0: Vec3, v0: Vec3, q0: Quat) -> Any:
        args = (t_s, p_m, q_wxyz, t0, p0, v0, q0, self._kc)
        try:
            return self._gate(*args)
        except TypeError:  # not the compiled signature's types (a list, an int): the same function in CPython
            return _gate(*args)

    def check(self, t_s: float, p_m: Vec3, q_wxyz: Quat, airborne: bool) -> PoseVerdict:
        """Classify one tracked pose (mocap time ``t_s``); ``airborne``: armed and off the ground."""
        t_last = self._t
        if airborne and t_last is not None and t_s > t_last and not self.latched:
            raw = (p_m, q_wxyz)
            if raw != self._raw:  # the usual airborne pose: a new value, after the last accepted one
                try:
                    inside, err, ang, dt, v = self._gate(t_s, p_m, q_wxyz, t_last, self._p, self._v, self._q,
                                                         self._kc)
                except TypeError:  # not the compiled signature's types (a list, an int): the same in CPython
                    inside, err, ang, dt, v = _gate(t_s, p_m, q_wxyz, t_last, self._p, self._v, self._q, self._kc)
                # a changed pose counts as moved in the air only LIFTED_M above the ground: a rounded stream's
                # last-digit flips while the motors spool up (ArduCopter: 2 s arming delay, then the ramp) do not
                self._raw, self._same_since = raw, t_s
                # (never seen on the ground, NaN: a start in the air, where any change counts)
                self._moved_in_air = self._moved_in_air or not p_m[2] - self._z_ground <= LIFTED_M
                if inside:
                    self._n_out = 0
                    self._v, self._t, self._p, self._q = v, t_s, p_m, q_wxyz
                    return _OK
                return self._outlier(t_s, p_m, q_wxyz, err, ang, dt)
        return self._check_other(t_s, p_m, q_wxyz, airborne)

    def _check_other(self, t_s: float, p_m: Vec3, q_wxyz: Quat, airborne: bool) -> PoseVerdict:
        """``check`` on the ground, latched, for an old or a repeated pose, and for the first one."""
        raw = (p_m, q_wxyz)
        if not airborne:
            self.latched = False
            self._n_out = 0
            self._moved_in_air = False
            self._raw, self._same_since = raw, t_s  # time on the ground does not count as frozen
            self._z_ground = p_m[2]
            self._accept(t_s, p_m, q_wxyz)
            return _OK
        if self.latched:
            self.rejected += 1
            return PoseVerdict.LATCHED
        t_last = self._t
        if t_last is not None and not t_s > t_last:
            self.rejected += 1
            self.last_reason = f"vehicle pose {t_last - t_s:.2f} s older than the last one (replayed frame?)"
            return PoseVerdict.OLD
        if raw == self._raw:
            cfg = self.cfg
            bound = cfg.frozen_s if self._moved_in_air else cfg.frozen_takeoff_s
            if t_s - self._same_since > bound:
                self.rejected += 1
                self.last_reason = f"vehicle pose frozen for {t_s - self._same_since:.2f} s in the air"
                return PoseVerdict.FROZEN
        else:  # the first pose ever, in the air
            self._raw, self._same_since = raw, t_s
        if t_last is None:
            self._accept(t_s, p_m, q_wxyz)
            return _OK
        inside, err, ang, dt, v = self._gates(t_s, p_m, q_wxyz, t_last, self._p, self._v, self._q)
        if inside:
            self._n_out = 0
            self._v, self._t, self._p, self._q = v, t_s, p_m, q_wxyz
            return _OK
        return self._outlier(t_s, p_m, q_wxyz, err, ang, dt)

    def _outlier(self, t_s: float, p_m: Vec3, q_wxyz: Quat, err: float, ang: float, dt: float) -> PoseVerdict:
        self.rejected += 1
        follows, v_out = False, _Z3
        if self._n_out > 0 and t_s > self._t_out:  # does it follow the previous outlier?
            follows, _, _, _, v_out = self._gates(t_s, p_m, q_wxyz, self._t_out, self._p_out, self._v_out,
                                                  self._q_out)
        if follows:
            self._n_out += 1
        else:
            self._n_out, self._t_out0, v_out = 1, t_s, _Z3
        self._t_out, self._p_out, self._q_out, self._v_out = t_s, p_m, q_wxyz, v_out
        cfg = self.cfg
        if self._n_out >= cfg.jump_frames and t_s - self._t_out0 >= cfg.jump_s:
            self.latched = True
            self.last_reason = (f"vehicle pose jumped {err:.2f} m / {math.degrees(ang):.0f} deg in "
                                f"{dt * 1e3:.0f} ms and stayed there for {self._n_out} frames (body swap or "
                                f"relabel?): mocap treated as lost until landed and disarmed")
            return PoseVerdict.JUMP
        self.outliers += 1
        self.last_reason = (f"vehicle pose outlier dropped: {err:.2f} m / {math.degrees(ang):.0f} deg from the "
                            f"prediction in {dt * 1e3:.0f} ms (a glitch or a forged frame?)")
        return PoseVerdict.OUTLIER

    def _accept(self, t_s: float, p_m: Vec3, q_wxyz: Quat) -> None:
        if self._t is not None and t_s > self._t:
            dt = t_s - self._t
            self._v = ((p_m[0] - self._p[0]) / dt, (p_m[1] - self._p[1]) / dt, (p_m[2] - self._p[2]) / dt)
        self._t, self._p, self._q = t_s, p_m, q_wxyz


def make_pose_guard(config: PoseGuardConfig | None = None) -> PoseGuard:
    """The pose guard (its gates compiled where numba is installed and ``GS_NO_JIT`` unset)."""
    return PoseGuard(config)
