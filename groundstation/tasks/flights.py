"""The simple tasks: take off / hover / land, the §11.1 flight test, and the inspection circle.

Each is a non-blocking state machine (see ``groundstation.tasks.base``): take off when armed, fly one
reference, land, finish when the supervisor reports the vehicle disarmed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import Field

from controllers.trajectory import (
    THESIS_POINTS_M,
    GotoSpec,
    HoldSpec,
    ThesisSequenceSpec,
    Trajectory,
    TrajectoryError,
    build,
)
from controllers.types import Mat3, Setpoint, Vec3
from groundstation.snapshot import SupervisorState
from groundstation.tasks.base import (
    NOTHING,
    Task,
    TaskContext,
    TaskInputs,
    TaskOutputs,
    TaskParamError,
    TaskParams,
    TaskStatus,
    TrajectoryRequest,
    inside_fence,
)

Vec3Param = tuple[float, float, float]
_DONE_STATES = (SupervisorState.READY, SupervisorState.CONNECTED)


class _FlyThenLand(Task):
    """takeoff (when armed) -> fly (one reference) -> land -> done."""

    def __init__(self, altitude_m: float) -> None:
        super().__init__()
        self.altitude_m = altitude_m
        self.phase = "takeoff"

    def _reference(self, inp: TaskInputs) -> TrajectoryRequest:  # pragma: no cover - abstract
        raise NotImplementedError

    def _fly_outputs(self, inp: TaskInputs) -> TaskOutputs:
        """Per-tick outputs while flying the reference (e.g. the arm angle); default none."""
        return NOTHING

    def _step(self, inp: TaskInputs) -> TaskOutputs:
        if self.phase == "takeoff":
            if inp.state is SupervisorState.ARMED and self._issue_once():
                return TaskOutputs(takeoff_altitude_m=self.altitude_m)
            if inp.state is SupervisorState.FLYING and (not self._issued or self._climbed(inp)):
                self._goto_phase("fly", 0.2)
            return NOTHING
        if inp.state not in (SupervisorState.FLYING, SupervisorState.LANDING, SupervisorState.LANDED) \
                and self.phase != "land":
            self._finish(TaskStatus.ABORTED, f"vehicle {inp.state.value} during {self.phase}")
            return NOTHING
        if self.phase == "fly":
            if self._issue_once():
                return TaskOutputs(trajectory=self._reference(inp))
            if inp.reference_done:
                self._goto_phase("land", 0.9)
                return NOTHING
            self.progress = max(self.progress, 0.2 + 0.7 * self._fly_fraction(inp))
            return self._fly_outputs(inp)
        if self.phase == "land":
            if self._issue_once():
                return TaskOutputs(land=True)
            if inp.state in _DONE_STATES:
                self._finish(TaskStatus.SUCCEEDED, "landed and disarmed")
        return NOTHING

    def _climbed(self, inp: TaskInputs) -> bool:
        """The take-off is over when the CoM is within 5 cm of the altitude *and* so is the take-off's reference:
        the fly phase holds the reference where it is (``HoldSpec``), so a vehicle climbing ahead of its
        reference (more thrust than the thrust model says: ground effect, a hover throttle learned high) must
        not end the take-off while the reference is still short of the altitude (it held 0.80 m for a 1 m
        take-off, the vehicle at 0.96 m)."""
        return (inp.com_p_m is not None and abs(inp.com_p_m[2] - self.altitude_m) < 0.05
                and inp.reference_p_m is not None and abs(inp.reference_p_m[2] - self.altitude_m) < 0.05
                and self._in_phase_s() > 1.0)

    def _fly_fraction(self, inp: TaskInputs) -> float:
        return min(1.0, self._in_phase_s() / max(self.fly_s, 1e-3))

    fly_s = 1.0


# ------------------------------------------------------------------------------- takeoff_hover_land
class TakeoffHoverLandParams(TaskParams):
    altitude_m: float = Field(1.0, gt=0.2, le=3.0, description="hover height of the CoM, world z, m")
    hover_s: float = Field(5.0, ge=0.0, le=600.0, description="hover time, s")


class TakeoffHoverLand(_FlyThenLand):
    name = "takeoff_hover_land"

    def __init__(self, p: TakeoffHoverLandParams) -> None:
        super().__init__(p.altitude_m)
        self.fly_s = p.hover_s

    def _reference(self, inp: TaskInputs) -> TrajectoryRequest:
        return HoldSpec(hold_s=self.fly_s)


def make_takeoff_hover_land(p: TakeoffHoverLandParams, ctx: TaskContext) -> Task:
    if p.altitude_m > ctx.fence.upper_m[2]:
        raise TaskParamError("altitude_m", f"altitude_m {p.altitude_m} is above the geofence ({ctx.fence.upper_m[2]})")
    return TakeoffHoverLand(p)


# ------------------------------------------------------------------------------- flight_test_11_1
class FlightTestParams(TaskParams):
    leg_s: float = Field(30.0, gt=1.0, le=600.0, description="duration of each of the five legs, s")
    smooth: bool = Field(True, description="min-jerk moves between the points (false: the thesis's steps)")
    move_s: float = Field(6.0, gt=0.5, le=60.0, description="duration of each smooth move, s")


class FlightTest111(_FlyThenLand):
    """§11.1: hover (0,0,2), (0,1,2), (1,-1,2), the circle, back to (0,0,2) (controllers.trajectory)."""

    name = "flight_test_11_1"

    def __init__(self, p: FlightTestParams) -> None:
        super().__init__(THESIS_POINTS_M[0][2])
        self.p = p
        self.fly_s = 5 * p.leg_s

    def _reference(self, inp: TaskInputs) -> TrajectoryRequest:
        start = Setpoint(p_m=inp.reference_p_m or inp.com_p_m or THESIS_POINTS_M[0], yaw_rad=inp.yaw_rad)
        return _Ending(build(ThesisSequenceSpec(self.p.leg_s, self.p.smooth, self.p.move_s), start), self.fly_s)


@dataclass(frozen=True, slots=True)
class _Ending:
    """A trajectory that reports its end after ``end_s`` (the §11.1 sequence holds forever at its end)."""

    traj: Trajectory
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s

    def sample(self, t_s: float) -> Setpoint:
        return self.traj.sample(t_s)

    def max_accel_m_s2(self) -> float:
        return self.traj.max_accel_m_s2()

    def bounds_m(self) -> tuple[Vec3, Vec3]:
        return self.traj.bounds_m()


def make_flight_test(p: FlightTestParams, ctx: TaskContext) -> Task:
    for pt in THESIS_POINTS_M:
        if not inside_fence(pt, ctx.fence):
            raise TaskParamError("geofence", f"§11.1 point {pt} is outside the geofence "
                                 f"{ctx.fence.lower_m}..{ctx.fence.upper_m}")
    return FlightTest111(p)


# ------------------------------------------------------------------------------- inspection_circle
class InspectionParams(TaskParams):
    point_m: Vec3Param = Field(description="the point to inspect, world ENU, m")
    radius_m: float = Field(0.6, gt=0.1, le=3.0, description="circle radius about the point, m")
    height_m: float = Field(0.3, ge=0.0, le=2.0, description="CoM height above the point, m")
    omega_rad_s: float = Field(0.3, ge=-1.0, le=1.0, description="angular speed (positive: CCW from above), rad/s")
    turns: float = Field(1.0, gt=0.0, le=10.0, description="number of turns")
    approach_speed_m_s: float = Field(0.4, gt=0.0, le=1.5)


def pointing_angle_rad(p_joint_m: Vec3, R_wb: Mat3, point_m: Vec3) -> float:
    """gamma that points the arm a(gamma) = (cos g, 0, -sin g) [FLU] at ``point_m`` within the arm's plane
    (body x-z): the direction to the point in {B}, projected on that plane, clamped to [0, pi]."""
    d = (point_m[0] - p_joint_m[0], point_m[1] - p_joint_m[1], point_m[2] - p_joint_m[2])
    bx = R_wb[0][0] * d[0] + R_wb[1][0] * d[1] + R_wb[2][0] * d[2]  # R^T d
    bz = R_wb[0][2] * d[0] + R_wb[1][2] * d[1] + R_wb[2][2] * d[2]
    g = math.atan2(-bz, bx)
    return min(math.pi, max(0.0, g))


class FacingCircle:
    """Horizontal circle about ``centre_m`` whose heading faces the centre (psi = phase + pi), so the arm's
    plane contains the inspected point. Implements ``controllers.trajectory.Trajectory``."""

    def __init__(self, centre_m: Vec3, radius_m: float, omega_rad_s: float, run_s: float, phase0_rad: float) -> None:
        if not (radius_m > 0.0 and math.isfinite(omega_rad_s) and run_s >= 0.0):
            raise TrajectoryError("facing circle: radius > 0, finite omega, run >= 0")
        self.c, self.r, self.w, self.run_s, self.ph0 = centre_m, radius_m, omega_rad_s, run_s, phase0_rad

    @property
    def duration_s(self) -> float:
        return self.run_s

    def sample(self, t_s: float) -> Setpoint:
        t = min(max(t_s, 0.0), self.run_s)
        th = self.ph0 + self.w * t
        r, w, (cx, cy, cz) = self.r, self.w, self.c
        c, s = math.cos(th), math.sin(th)
        moving = 0.0 < t_s < self.run_s or self.run_s == 0.0
        k = 1.0 if moving else 0.0
        yaw = math.atan2(math.sin(th + math.pi), math.cos(th + math.pi))
        return Setpoint(p_m=(cx + r * c, cy + r * s, cz), v_m_s=(-k * r * w * s, k * r * w * c, 0.0),
                        a_m_s2=(-k * r * w * w * c, -k * r * w * w * s, 0.0),
                        j_m_s3=(k * r * w ** 3 * s, -k * r * w ** 3 * c, 0.0),
                        s_m_s4=(k * r * w ** 4 * c, k * r * w ** 4 * s, 0.0), yaw_rad=yaw, yaw_rate_rad_s=k * w)

    def max_accel_m_s2(self) -> float:
        return self.r * self.w * self.w

    def bounds_m(self) -> tuple[Vec3, Vec3]:
        cx, cy, cz = self.c
        return (cx - self.r, cy - self.r, cz), (cx + self.r, cy + self.r, cz)

    def point_at(self, phase_rad: float) -> Vec3:
        return (self.c[0] + self.r * math.cos(phase_rad), self.c[1] + self.r * math.sin(phase_rad), self.c[2])


class InspectionCircle(Task):
    """approach (goto the circle's nearest point, facing the point) -> circle (gamma points the arm at the
    point every tick) -> hold. Does not land: the operator (or a following task) decides."""

    name = "inspection_circle"

    def __init__(self, p: InspectionParams) -> None:
        super().__init__()
        self.p = p
        self.centre: Vec3 = (p.point_m[0], p.point_m[1], p.point_m[2] + p.height_m)
        self.run_s = 2.0 * math.pi * p.turns / max(abs(p.omega_rad_s), 1e-6)
        self.circle: FacingCircle | None = None
        self.phase = "approach"
        self.gamma_cmd_rad = math.pi / 2

    def _step(self, inp: TaskInputs) -> TaskOutputs:
        if inp.state is not SupervisorState.FLYING:
            self._finish(TaskStatus.ABORTED, f"vehicle {inp.state.value} during {self.phase}")
            return NOTHING
        assert inp.com_p_m is not None
        if self.phase == "approach":
            if self._issue_once():
                rel = (inp.com_p_m[0] - self.centre[0], inp.com_p_m[1] - self.centre[1])
                ph = math.atan2(rel[1], rel[0]) if math.hypot(*rel) > 1e-6 else 0.0
                self.circle = FacingCircle(self.centre, self.p.radius_m, self.p.omega_rad_s, self.run_s, ph)
                yaw = math.atan2(-math.sin(ph), -math.cos(ph))
                return TaskOutputs(trajectory=GotoSpec(self.circle.point_at(ph), yaw_rad=yaw,
                                                       speed_m_s=self.p.approach_speed_m_s))
            if inp.reference_done:
                self._goto_phase("circle", 0.2)
            return self._point(inp)
        if self.phase == "circle":
            if self._issue_once():
                assert self.circle is not None
                return TaskOutputs(trajectory=self.circle, arm_angle_rad=self._gamma(inp))
            if inp.reference_done:
                self._finish(TaskStatus.SUCCEEDED, f"{self.p.turns:g} turn(s) about {self.p.point_m} done; holding")
                return TaskOutputs(trajectory=HoldSpec())
            self.progress = max(self.progress, 0.2 + 0.8 * min(1.0, self._in_phase_s() / self.run_s))
            return self._point(inp)
        return NOTHING

    def _gamma(self, inp: TaskInputs) -> float:
        assert inp.com_p_m is not None
        arm = inp.model.arm
        if arm is None:
            return math.pi / 2
        # joint o = -delta_b e3 below the vehicle CoM; yaw-only attitude is enough for the pointing reference
        cy, sy = math.cos(inp.yaw_rad), math.sin(inp.yaw_rad)
        R: Mat3 = ((cy, -sy, 0.0), (sy, cy, 0.0), (0.0, 0.0, 1.0))
        p_joint = (inp.com_p_m[0], inp.com_p_m[1], inp.com_p_m[2] - arm.delta_b_m)
        return pointing_angle_rad(p_joint, R, self.p.point_m)

    def _point(self, inp: TaskInputs) -> TaskOutputs:
        g = self._gamma(inp)
        if abs(g - self.gamma_cmd_rad) < 0.01:
            return NOTHING
        self.gamma_cmd_rad = g
        return TaskOutputs(arm_angle_rad=g)


def make_inspection(p: InspectionParams, ctx: TaskContext) -> Task:
    t = InspectionCircle(p)
    c = t.centre
    for corner in ((c[0] - p.radius_m, c[1] - p.radius_m, c[2]), (c[0] + p.radius_m, c[1] + p.radius_m, c[2])):
        if not inside_fence(corner, ctx.fence):
            raise TaskParamError("point_m", f"the circle about {p.point_m} (r {p.radius_m} m) leaves the geofence "
                                 f"{ctx.fence.lower_m}..{ctx.fence.upper_m}")
    arm = ctx.model.arm
    if arm is None:
        raise TaskParamError("vehicle", "inspection_circle needs an arm (settings.vehicle.arm)")
    # reach: the arm can only point at or below the joint (gamma in [0, pi]); a point above it is out of reach
    if p.height_m < arm.delta_b_m:
        raise TaskParamError("height_m", f"height_m {p.height_m} m: the point would be above the arm joint, out of "
                             "the arm's reach (gamma in [0, pi] points forward, down or back)")
    return t


__all__ = ["FacingCircle", "FlightTest111", "InspectionCircle", "TakeoffHoverLand", "pointing_angle_rad"]
