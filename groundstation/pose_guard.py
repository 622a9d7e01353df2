"""Plausibility of the vehicle's mocap pose in flight: jumps (a body swap, a re-numbered rigid body, a
mislabelled marker set) and a frozen pose (the same pose repeated with fresh timestamps).

Found by fault injection (docs/reliability.md): the receiver accepted a pose under the vehicle's id whatever
it said, so a swap with a brick on the floor 1 m below made the controller climb out of the geofence. The
guard sits between the receiver and the estimator (``ControlLoop._on_frame``); a rejected pose is treated
as *no pose*, so the supervisor's mocap-lost failsafe (blind landing, docs/runtime.md §Supervisor) takes
over after ``mocap_timeout_s``.

* **Jump**: the pose is farther from the constant-velocity prediction from the last accepted pose than
  ``gate_m + a_max dt^2 / 2`` (position) or ``gate_rad + omega_max dt`` (attitude), dt = mocap time since
  the last accepted pose. Which of the two poses is the vehicle cannot be known, so a jump in the air
  **latches**: every later pose is rejected until the vehicle is on the ground disarmed (``airborne`` false).
* **Old**: captured before the last accepted pose (the receiver takes a capture time going back > 1 s for a
  mocap restart; in the air a replayed frame is far likelier): rejected, not latched.
* **Frozen**: bit-identical position and attitude for longer than ``frozen_s`` while airborne (a flying
  vehicle's pose always changes in the last bits: sensor noise, vibration). Not latched: the pose is
  accepted again as soon as it moves (and passes the jump gate).

Pure: no clock, no I/O; the loop passes mocap time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class PoseVerdict(StrEnum):
    OK = "ok"
    JUMP = "jump"  # rejected now and latched until landed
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

    def __post_init__(self) -> None:
        for name in ("gate_m", "accel_max_m_s2", "gate_rad", "omega_max_rad_s", "frozen_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"PoseGuardConfig.{name} must be finite and > 0, got {v}")


def _angle_between(a: Quat, b: Quat) -> float:
    """Rotation angle between two unit quaternions, rad."""
    d = abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3])
    return 2.0 * math.acos(min(1.0, d))


class PoseGuard:
    """Has memory (the last accepted pose, the latch): one per vehicle body, fed on the loop thread."""

    def __init__(self, config: PoseGuardConfig | None = None) -> None:
        self.cfg = config or PoseGuardConfig()
        self._t: float | None = None
        self._p: Vec3 = (0.0, 0.0, 0.0)
        self._q: Quat = (1.0, 0.0, 0.0, 0.0)
        self._v: Vec3 = (0.0, 0.0, 0.0)
        self._same_since: float | None = None  # mocap time the current value was first seen
        self._raw: tuple[Vec3, Quat] | None = None
        self.latched = False
        self.last_reason = ""
        self.rejected = 0

    def reset(self) -> None:
        self.__init__(self.cfg)  # type: ignore[misc]

    def check(self, t_s: float, p_m: Vec3, q_wxyz: Quat, airborne: bool) -> PoseVerdict:
        """Classify one tracked pose (mocap time ``t_s``); ``airborne``: armed and off the ground."""
        if not airborne:
            self.latched = False
            self._accept(t_s, p_m, q_wxyz)
            return PoseVerdict.OK
        if self.latched:
            self.rejected += 1
            return PoseVerdict.LATCHED
        if self._t is not None and t_s <= self._t:
            self.rejected += 1
            self.last_reason = f"vehicle pose {self._t - t_s:.2f} s older than the last one (replayed frame?)"
            return PoseVerdict.OLD
        raw = (p_m, q_wxyz)
        if raw == self._raw:
            if self._same_since is not None and t_s - self._same_since > self.cfg.frozen_s:
                self.rejected += 1
                self.last_reason = f"vehicle pose frozen for {t_s - self._same_since:.2f} s"
                return PoseVerdict.FROZEN
        else:
            self._raw, self._same_since = raw, t_s
        t_last = self._t
        if t_last is not None:
            cfg = self.cfg
            dt = max(0.0, t_s - t_last)
            p0, v0 = self._p, self._v
            # distance to the constant-velocity prediction (``math.hypot`` of the differences is ``math.dist``)
            err = math.hypot(p_m[0] - (p0[0] + v0[0] * dt), p_m[1] - (p0[1] + v0[1] * dt),
                             p_m[2] - (p0[2] + v0[2] * dt))
            lim = cfg.gate_m + 0.5 * cfg.accel_max_m_s2 * dt * dt
            b = self._q  # ``_angle_between(q_wxyz, self._q)``, inlined
            d = abs(q_wxyz[0] * b[0] + q_wxyz[1] * b[1] + q_wxyz[2] * b[2] + q_wxyz[3] * b[3])
            ang = 2.0 * math.acos(d if d < 1.0 else 1.0)
            lim_ang = cfg.gate_rad + cfg.omega_max_rad_s * dt
            if err > lim or ang > lim_ang:
                self.latched = True
                self.rejected += 1
                self.last_reason = (f"vehicle pose jumped {err:.2f} m / {math.degrees(ang):.0f} deg in "
                                    f"{dt * 1e3:.0f} ms (body swap or relabel?): mocap treated as lost until "
                                    f"landed and disarmed")
                return PoseVerdict.JUMP
            # accept (``_accept`` without its raw-pose bookkeeping: done above); t_s > t_last here
            dt = t_s - t_last
            self._v = ((p_m[0] - p0[0]) / dt, (p_m[1] - p0[1]) / dt, (p_m[2] - p0[2]) / dt)
            self._t, self._p, self._q = t_s, p_m, q_wxyz
            return PoseVerdict.OK
        self._accept(t_s, p_m, q_wxyz)
        return PoseVerdict.OK

    def _accept(self, t_s: float, p_m: Vec3, q_wxyz: Quat) -> None:
        if self._t is not None and t_s > self._t:
            dt = t_s - self._t
            self._v = ((p_m[0] - self._p[0]) / dt, (p_m[1] - self._p[1]) / dt, (p_m[2] - self._p[2]) / dt)
        if (p_m, q_wxyz) != self._raw:
            self._raw, self._same_since = (p_m, q_wxyz), t_s
        self._t, self._p, self._q = t_s, p_m, q_wxyz
