"""Pick and place (thesis §10.3, §11.2), as a non-blocking state machine, with the original's faults fixed.

Phases (``PickAndPlace.phase``)::

    takeoff -> to_pick -> descend_pick -> grasp -> confirm_grasp -> climb_pick -> transit
            -> descend_place -> release -> confirm_release -> climb_place -> home -> land -> done

* Targets come from mocap bodies (the load, the place target; live, re-read every tick) or parameters.
* The end effector, not the CoM, is put over the target: the CoM reference is
  ``com_reference_from_end_effector`` [10.3.1] with the *same* ``RobotModel`` the controller uses
  (controllers.com: gamma and the load m_L), so the model and the reference can never disagree (the
  original computed the CoM with two different models).
* Descent in steps of ``step_m``: the next step is sent only while the horizontal end-effector error is
  within a threshold that shrinks linearly with the height above the target
  (``thr = clamp(err_slope * h, err_min_m, err_max_m)``). Outside it the descent *pauses* (holds the
  current step; reported in ``hold_reason`` and as an event), it never aborts on it.
* Grasp: the tip must be within ``grasp_tol_m`` of the load's centre (3-D) before the gripper closes.
  Confirmed when, after a short lift, the load body moved up with the vehicle and stays at the tip.
  Otherwise the gripper opens, the vehicle climbs back to the start of the descent and retries, up to
  ``max_grasp_attempts``; then the task gives up safely: gripper open, climb, home, land (FAILED).
* After the grasp is confirmed the model gets m_L (mass [10.2.4] and CoM [10.2.2]); after the release
  is confirmed (the load stays behind when the vehicle climbs), m_L = 0.

Gains: none of its own; it flies whatever the controller has, and succeeds with the thesis's §11.1 gains (the
settings' defaults, kb 0.5, k_I (1.5, 1.5, 2)): in the lockstep lab with ground-effect turbulence and gusts,
20/20 seeds placed within 1.3 cm, horizontal CoM error in the descents RMS 19 mm, max <= 41 mm, the descent
paused 2.8 s a run on average (kb 1.5, k_I (2.5, 2.5, 3): RMS 15 mm, max <= 35 mm, paused 1.0 s; same
placement). The shrinking threshold pauses the descent while the error is out, and the release waits for the
release height, so the larger errors of the softer loop cost time, not accuracy (docs/runtime.md §Tasks).
"""

from __future__ import annotations

import math

from pydantic import Field

from controllers.com import com_reference_from_end_effector
from controllers.geometry import norm, sub
from controllers.trajectory import GotoSpec
from controllers.types import RobotModel, Vec3
from groundstation.snapshot import SupervisorState
from groundstation.tasks.base import (
    NOTHING,
    BodyObs,
    BodyRole,
    Task,
    TaskContext,
    TaskInputs,
    TaskOutputs,
    TaskParamError,
    TaskParams,
    TaskStatus,
    inside_fence,
)

Vec3Param = tuple[float, float, float]


class PickAndPlaceParams(TaskParams):
    load_body: str | None = Field(None, description="mocap body of the load (null: the first body with role load)")
    place_body: str | None = Field(None, description="mocap body of the place target (null: the target body "
                                   "farthest from the load)")
    pick_m: Vec3Param | None = Field(None, description="load centre, world ENU, m (instead of load_body)")
    place_m: Vec3Param | None = Field(None, description="place target (surface point), world ENU, m "
                                      "(instead of place_body)")
    load_half_height_m: float = Field(0.025, ge=0.0, le=0.3, description="load centre above its base, m")
    m_load_kg: float = Field(0.236, gt=0.0, le=1.0, description="load mass for the CoM model, kg")
    transit_height_m: float = Field(0.35, ge=0.1, le=2.0, description="end effector above the targets in transit, m")
    grasp_above_m: float = Field(0.015, ge=-0.03, le=0.1, description="tip above the load centre when closing, m")
    release_above_m: float = Field(0.01, ge=0.0, le=0.1, description="load base above the surface at release, m")
    arm_angle_rad: float = Field(math.pi / 2, ge=0.0, le=math.pi, description="gamma during the task (pi/2: down)")
    speed_m_s: float = Field(0.4, gt=0.0, le=1.5, description="transit peak speed, m/s")
    step_m: float = Field(0.05, gt=0.005, le=0.3, description="descent step, m")
    step_speed_m_s: float = Field(0.15, gt=0.0, le=0.5, description="peak speed of a descent step, m/s")
    err_min_m: float = Field(0.015, gt=0.0, le=0.2, description="horizontal error threshold at the target, m")
    err_max_m: float = Field(0.08, gt=0.0, le=0.5, description="horizontal error threshold far above, m")
    place_err_m: float = Field(0.012, gt=0.0, le=0.2, description="horizontal error threshold at the place "
                               "point (where the load ends), m")
    err_slope: float = Field(0.25, gt=0.0, le=5.0, description="threshold growth per metre of height, m/m")
    grasp_tol_m: float = Field(0.015, gt=0.0, le=0.1, description="tip to the grasp point (load centre + "
                               "grasp_above_m) before closing, 3-D, m")
    settle_s: float = Field(0.6, ge=0.0, le=10.0, description="wait at the bottom before checking, s")
    gripper_s: float = Field(0.6, ge=0.0, le=5.0, description="gripper close/open time, s")
    grasp_wait_s: float = Field(10.0, gt=0.0, le=60.0, description="longest wait for the tip to reach the grasp "
                                "point (ground effect lifts the vehicle near the surface), s")
    confirm_s: float = Field(6.0, gt=0.0, le=30.0, description="longest wait for the load to rise with the "
                             "vehicle on the test lift, s")
    lift_m: float = Field(0.08, gt=0.01, le=0.3, description="test lift to confirm the grasp / release, m")
    max_grasp_attempts: int = Field(3, ge=1, le=10, description="grasp tries before giving up")
    backoff_s: float = Field(6.0, gt=0.0, le=60.0, description="a descent paused this long backs up one step, s")
    max_pause_s: float = Field(30.0, gt=0.0, le=600.0, description="longest a descent may stay paused, s")
    transit_altitude_m: float = Field(0.0, ge=0.0, le=3.0, description="take-off height when armed on the "
                                      "ground (0: the transit height over target 1)")


def _hdist(a: Vec3, b: Vec3) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def descent_threshold_m(height_m: float, p: PickAndPlaceParams, err_min_m: float | None = None) -> float:
    """Horizontal error allowed for the next descent step at ``height_m`` above the final point (m):
    ``clamp(err_slope * h, err_min, err_max)``, shrinking as the end effector nears the target."""
    lo = p.err_min_m if err_min_m is None else err_min_m
    return min(p.err_max_m, max(lo, p.err_slope * max(0.0, height_m)))


def _resolve(p: PickAndPlaceParams, bodies: tuple[BodyObs, ...]) -> tuple[Vec3, str | None, Vec3, str | None]:
    """(pick centre, load body name, place surface point, place body name)."""
    load_name: str | None = None
    if p.pick_m is not None:
        pick = p.pick_m
        loads = [b for b in bodies if b.role is BodyRole.LOAD and b.tracked and norm(sub(b.p_m, pick)) < 0.1]
        load_name = loads[0].name if loads else None
    else:
        cand = [b for b in bodies if b.role is BodyRole.LOAD and (p.load_body is None or b.name == p.load_body)]
        if not cand:
            raise TaskParamError("load_body", f"no mocap load body {p.load_body or '(role load)'}; give pick_m "
                                 "or configure the load in settings.mocap.bodies")
        if not cand[0].tracked:
            raise TaskParamError("load_body", f"load body {cand[0].name!r} is not tracked")
        pick, load_name = cand[0].p_m, cand[0].name
    if load_name is None:
        raise TaskParamError("pick_m", "no tracked load body within 0.1 m of pick_m: the grasp could not be confirmed")
    place_name: str | None = None
    if p.place_m is not None:
        place = p.place_m
    else:
        tg = [b for b in bodies if b.role is BodyRole.TARGET and b.tracked
              and (p.place_body is None or b.name == p.place_body)]
        if not tg:
            raise TaskParamError("place_body", f"no tracked mocap target {p.place_body or '(role target)'}; give "
                                 "place_m")
        best = max(tg, key=lambda b: _hdist(b.p_m, pick))
        place, place_name = best.p_m, best.name
    return pick, load_name, place, place_name


def _check_reach(name: str, p_eef: Vec3, model: RobotModel, ctx: TaskContext) -> None:
    """The CoM reference that puts the tip at ``p_eef`` must be flyable: inside the fence, above the floor."""
    com = com_reference_from_end_effector(p_eef, model)
    if not inside_fence(com, ctx.fence):
        raise TaskParamError(name, f"{name}: the vehicle would have to be at {tuple(round(c, 3) for c in com)} m "
                             f"to reach it, outside the geofence {ctx.fence.lower_m}..{ctx.fence.upper_m}")
    if com[2] < ctx.ground_z_m + 0.2:
        raise TaskParamError(name, f"{name}: out of the arm's reach: the CoM would be {com[2] - ctx.ground_z_m:.2f} m "
                             "above the floor (< 0.2 m)")


class PickAndPlace(Task):
    name = "pick_and_place"

    def __init__(self, p: PickAndPlaceParams, ctx: TaskContext) -> None:
        super().__init__()
        if ctx.model.arm is None:
            raise TaskParamError("vehicle", "pick_and_place needs an arm (settings.vehicle.arm)")
        self.p = p
        pick, self.load_name, place, self.place_name = _resolve(p, ctx.bodies)
        self._pick0, self._place0 = pick, place
        self._load_offset: Vec3 = (0.0, 0.0, -p.grasp_above_m)  # held load's centre - tip, world ENU, m
        m = RobotModel(ctx.model.m_vehicle_kg, ctx.model.arm, ctx.model.bar, p.arm_angle_rad, 0.0, ctx.model.oblivious)
        m_loaded = RobotModel(m.m_vehicle_kg, m.arm, m.bar, p.arm_angle_rad, p.m_load_kg, m.oblivious)
        _check_reach("pick", self._grasp_point(pick), m, ctx)
        _check_reach("pick", self._above(pick), m, ctx)
        _check_reach("place", self._release_point(place), m_loaded, ctx)
        _check_reach("place", self._above(place), m_loaded, ctx)
        self.attempts = 0
        self.pauses = 0  # descent pauses (error outside the threshold)
        self._home: Vec3 | None = None
        self._paused_since: float | None = None
        self._target_eef: Vec3 = self._above(pick)
        self._load_z0 = 0.0
        self._grip_t0 = 0.0  # when the gripper was told to close / open
        self._next_backoff_s = math.inf
        self._tip_z0 = 0.0
        self._held_d0 = math.nan
        self._failing = ""  # a failure being carried out safely (home + land), reported at the end
        self.phase = "takeoff"

    # ------------------------------------------------------------ geometry
    def _grasp_point(self, pick: Vec3) -> Vec3:
        return (pick[0], pick[1], pick[2] + self.p.grasp_above_m)

    def _release_point(self, place: Vec3) -> Vec3:
        """Tip point that puts the held load's centre ``release_above_m`` + half its height over ``place``."""
        o = self._load_offset
        return (place[0] - o[0], place[1] - o[1], place[2] + self.p.release_above_m + self.p.load_half_height_m - o[2])

    def _above(self, pt: Vec3) -> Vec3:
        return (pt[0], pt[1], pt[2] + self.p.transit_height_m)

    def _pick(self, inp: TaskInputs) -> Vec3:
        b = inp.body(self.load_name) if self.load_name else None
        return b.p_m if b is not None and b.tracked and self.phase in ("to_pick", "descend_pick", "grasp") else \
            self._pick0

    def _place(self, inp: TaskInputs) -> Vec3:
        b = inp.body(self.place_name) if self.place_name else None
        return b.p_m if b is not None and b.tracked else self._place0

    def _model(self, inp: TaskInputs, m_load_kg: float | None = None) -> RobotModel:
        m = inp.model
        return RobotModel(m.m_vehicle_kg, m.arm, m.bar, self.p.arm_angle_rad,
                          m.m_load_kg if m_load_kg is None else m_load_kg, m.oblivious)

    def _goto_eef(self, inp: TaskInputs, p_eef: Vec3, speed: float, m_load_kg: float | None = None) -> TaskOutputs:
        """A CoM goto that puts the tip at ``p_eef`` in hover [10.3.1], with the controller's own model."""
        self._target_eef = p_eef
        com = com_reference_from_end_effector(p_eef, self._model(inp, m_load_kg), inp.yaw_rad)
        return TaskOutputs(trajectory=GotoSpec(com, speed_m_s=speed), arm_angle_rad=self.p.arm_angle_rad)

    # ------------------------------------------------------------ the state machine
    def _step(self, inp: TaskInputs) -> TaskOutputs:
        if inp.state not in (SupervisorState.ARMED, SupervisorState.FLYING, SupervisorState.LANDING,
                             SupervisorState.LANDED) and self.phase not in ("land", "takeoff"):
            self._finish(TaskStatus.ABORTED, f"vehicle {inp.state.value} during {self.phase}")
            return NOTHING
        if inp.p_eef_m is None or inp.com_p_m is None:
            return NOTHING
        handler = getattr(self, f"_ph_{self.phase}")
        out: TaskOutputs = handler(inp)
        return out

    def _ph_takeoff(self, inp: TaskInputs) -> TaskOutputs:
        if self._home is None:
            self._home = inp.com_p_m
        if inp.state is SupervisorState.FLYING:
            self._goto_phase("to_pick", 0.05)
            return NOTHING
        if inp.state is SupervisorState.ARMED and self._issue_once():
            assert inp.com_p_m is not None
            alt = self.p.transit_altitude_m or com_reference_from_end_effector(self._above(self._pick0),
                                                                               self._model(inp, 0.0))[2]
            return TaskOutputs(takeoff_altitude_m=alt, arm_angle_rad=self.p.arm_angle_rad, gripper_closed=False,
                               m_load_kg=0.0)
        return NOTHING

    def _ph_to_pick(self, inp: TaskInputs) -> TaskOutputs:
        if self._home is None:
            self._home = inp.com_p_m
        if self._issue_once():
            out = self._goto_eef(inp, self._above(self._pick(inp)), self.p.speed_m_s, 0.0)
            return TaskOutputs(out.trajectory, self.p.arm_angle_rad, gripper_closed=False, m_load_kg=0.0)
        if inp.reference_done:
            self._goto_phase("descend_pick", 0.15)
        return NOTHING

    def _descend(self, inp: TaskInputs, final: Vec3, next_phase: str, progress: float,
                 err_min_m: float | None = None) -> TaskOutputs:
        """One tick of the stepped descent towards the tip point ``final`` (see the module doc)."""
        assert inp.p_eef_m is not None
        if not inp.reference_done:
            return NOTHING
        h = inp.p_eef_m[2] - final[2]
        err = _hdist(inp.p_eef_m, final)
        thr = descent_threshold_m(h, self.p, err_min_m)
        if err > thr:
            if self._paused_since is None:
                self._paused_since = inp.t_s
                self._next_backoff_s = self.p.backoff_s
                self.pauses += 1
                self.hold_reason = (f"descent paused at {h:.2f} m above the target: horizontal error "
                                    f"{err * 100:.1f} cm > {thr * 100:.1f} cm")
                self._event(self.hold_reason)
            elif inp.t_s - self._paused_since > self.p.max_pause_s:
                return self._fail(inp, f"descent paused for more than {self.p.max_pause_s:g} s (error "
                                  f"{err * 100:.1f} cm)")
            elif inp.t_s - self._paused_since > self._next_backoff_s:
                # stuck (e.g. the load or a foot dragging on the surface): back up one step, then carry on
                self._next_backoff_s += self.p.backoff_s
                up = self._target_eef[2] + self.p.step_m
                self._event(f"descent still paused after {inp.t_s - self._paused_since:.0f} s: backing up "
                            f"{self.p.step_m * 100:.0f} cm")
                return self._goto_eef(inp, (final[0], final[1], up), self.p.step_speed_m_s)
            return NOTHING
        if self._paused_since is not None:
            self._event(f"descent resumed: horizontal error {err * 100:.1f} cm <= {thr * 100:.1f} cm")
            self._paused_since = None
            self.hold_reason = ""
        z_now = self._target_eef[2]
        if z_now - final[2] <= 1e-3:
            self._goto_phase(next_phase, progress)
            return NOTHING
        z = max(final[2], z_now - self.p.step_m)
        return self._goto_eef(inp, (final[0], final[1], z), self.p.step_speed_m_s)

    def _ph_descend_pick(self, inp: TaskInputs) -> TaskOutputs:
        return self._descend(inp, self._grasp_point(self._pick(inp)), "grasp", 0.3)

    def _ph_grasp(self, inp: TaskInputs) -> TaskOutputs:
        assert inp.p_eef_m is not None
        if self._in_phase_s() < self.p.settle_s:
            return NOTHING
        load = inp.body(self.load_name) if self.load_name else None
        centre = load.p_m if load is not None and load.tracked else self._pick0
        d = norm(sub(inp.p_eef_m, self._grasp_point(centre)))  # tip to where it should close, 3-D
        if d > self.p.grasp_tol_m and not self._issued:
            if self._in_phase_s() > self.p.settle_s + self.p.grasp_wait_s:  # not close enough: retry from above
                return self._retry(inp, f"tip {d * 100:.1f} cm from the grasp point (> "
                                   f"{self.p.grasp_tol_m * 100:.1f} cm)")
            return NOTHING
        if self._issue_once():
            self._load_z0 = centre[2]
            self._event(f"closing the gripper (tip {d * 100:.1f} cm from the grasp point); model m_L = "
                        f"{self.p.m_load_kg:g} kg for the test lift")
            self._grip_t0 = inp.t_s
            # the model gets the load now, so the controller can lift it [10.2.2], [10.2.4]; it is removed
            # again if the grasp is not confirmed
            return TaskOutputs(gripper_closed=True, m_load_kg=self.p.m_load_kg)
        if inp.t_s - self._grip_t0 >= self.p.gripper_s:
            self._tip_z0 = inp.p_eef_m[2]
            self._held_d0 = norm(sub(centre, inp.p_eef_m)) if load is not None and load.tracked else math.nan
            self._goto_phase("confirm_grasp", 0.4)
        return NOTHING

    def _ph_confirm_grasp(self, inp: TaskInputs) -> TaskOutputs:
        assert inp.p_eef_m is not None
        if self._issue_once():
            t = self._target_eef
            return self._goto_eef(inp, (t[0], t[1], t[2] + self.p.lift_m), self.p.step_speed_m_s)
        # "the load moves with the vehicle": the tip has risen and the load kept its distance to the tip
        load = inp.body(self.load_name) if self.load_name else None
        if load is None or not load.tracked or not math.isfinite(self._held_d0):
            if self._in_phase_s() < self.p.confirm_s:
                return NOTHING
            return self._retry(inp, "the load is not tracked")
        rise = inp.p_eef_m[2] - self._tip_z0
        drift = abs(norm(sub(load.p_m, inp.p_eef_m)) - self._held_d0)
        if drift > 0.015:
            return self._retry(inp, f"the load did not move with the vehicle (stayed {drift * 100:.1f} cm behind)")
        if rise >= min(0.5 * self.p.lift_m, 0.02) and load.p_m[2] - self._load_z0 >= 0.8 * rise:
            # where the load sits relative to the tip (it is held where the gripper caught it): the placement
            # puts the *load*, not the tip, over target 2
            self._load_offset = sub(load.p_m, inp.p_eef_m)
            self._event(f"grasp confirmed (attempt {self.attempts + 1}): load lifted "
                        f"{(load.p_m[2] - self._load_z0) * 100:.1f} cm with the vehicle, held "
                        f"{norm(self._load_offset) * 100:.1f} cm from the tip")
            self._goto_phase("climb_pick", 0.5)
            return NOTHING
        if self._in_phase_s() < self.p.confirm_s:
            return NOTHING
        return self._retry(inp, f"the vehicle did not lift the load ({rise * 100:.1f} cm in {self.p.confirm_s:g} s)")

    def _retry(self, inp: TaskInputs, why: str) -> TaskOutputs:
        self.attempts += 1
        if self.attempts >= self.p.max_grasp_attempts:
            return self._fail(inp, f"grasp failed {self.attempts} times ({why})")
        self._event(f"grasp attempt {self.attempts} failed ({why}): retrying")
        self._goto_phase("to_pick")
        self._issued = True  # the climb below is this phase's reference
        out = self._goto_eef(inp, self._above(self._pick0), self.p.step_speed_m_s, 0.0)
        return TaskOutputs(out.trajectory, self.p.arm_angle_rad, gripper_closed=False, m_load_kg=0.0)

    def _fail(self, inp: TaskInputs, why: str) -> TaskOutputs:
        """Give up safely: open the gripper, forget the load, climb, go home, land; FAILED at the end."""
        self._failing = why
        self.hold_reason = ""
        self._paused_since = None
        self._event(f"giving up: {why}; returning home to land")
        self._goto_phase("climb_place")
        return TaskOutputs(gripper_closed=False, m_load_kg=0.0)

    def _ph_climb_pick(self, inp: TaskInputs) -> TaskOutputs:
        if self._issue_once():
            return self._goto_eef(inp, self._above(self._pick0), self.p.step_speed_m_s)
        if inp.reference_done:
            self._goto_phase("transit", 0.55)
        return NOTHING

    def _ph_transit(self, inp: TaskInputs) -> TaskOutputs:
        if self._issue_once():
            return self._goto_eef(inp, self._above(self._place(inp)), self.p.speed_m_s)
        if inp.reference_done:
            self._goto_phase("descend_place", 0.65)
        return NOTHING

    def _ph_descend_place(self, inp: TaskInputs) -> TaskOutputs:
        return self._descend(inp, self._release_point(self._place(inp)), "release", 0.75, self.p.place_err_m)

    def _ph_release(self, inp: TaskInputs) -> TaskOutputs:
        assert inp.p_eef_m is not None
        if self._in_phase_s() < self.p.settle_s:
            return NOTHING
        if not self._issued:  # open only while the load itself is over the target (turbulence moves it)
            load = inp.body(self.load_name) if self.load_name else None
            o = self._load_offset
            p_load = load.p_m if load is not None and load.tracked else (
                inp.p_eef_m[0] + o[0], inp.p_eef_m[1] + o[1], inp.p_eef_m[2] + o[2])
            place = self._place(inp)
            err = _hdist(p_load, place)
            dz = p_load[2] - (place[2] + self.p.load_half_height_m + self.p.release_above_m)  # drop height error
            if err > self.p.place_err_m or abs(dz) > 0.015:
                if self._in_phase_s() < self.p.settle_s + self.p.grasp_wait_s:
                    self.hold_reason = (f"release held: load {err * 100:.1f} cm from the target, "
                                        f"{dz * 100:+.1f} cm off the release height")
                    return NOTHING
                self._event(f"releasing {err * 100:.1f} cm from the target after {self.p.grasp_wait_s:g} s")
            self.hold_reason = ""
        if self._issue_once():
            self._event("opening the gripper")
            self._grip_t0 = inp.t_s
            return TaskOutputs(gripper_closed=False)
        if inp.t_s - self._grip_t0 >= self.p.gripper_s:
            load = inp.body(self.load_name) if self.load_name else None
            self._load_z0 = load.p_m[2] if load is not None and load.tracked else math.nan
            self._goto_phase("confirm_release", 0.8)
        return NOTHING

    def _ph_confirm_release(self, inp: TaskInputs) -> TaskOutputs:
        assert inp.p_eef_m is not None
        if self._issue_once():
            t = self._target_eef
            return self._goto_eef(inp, (t[0], t[1], t[2] + self.p.lift_m), self.p.step_speed_m_s)
        if not inp.reference_done or self._in_phase_s() < 0.3:
            return NOTHING
        load = inp.body(self.load_name) if self.load_name else None
        stayed = (load is not None and load.tracked and abs(load.p_m[2] - self._load_z0) < 0.3 * self.p.lift_m
                  and norm(sub(load.p_m, inp.p_eef_m)) > 0.5 * self.p.lift_m)
        if stayed:
            assert load is not None
            self._event(f"release confirmed: load {_hdist(load.p_m, self._place(inp)) * 100:.1f} cm from the "
                        "target; model m_L = 0")
            self._goto_phase("climb_place", 0.85)
            return TaskOutputs(m_load_kg=0.0)
        return self._fail(inp, "the load did not stay behind on release")

    def _ph_climb_place(self, inp: TaskInputs) -> TaskOutputs:
        assert inp.p_eef_m is not None
        if self._issue_once():
            t = inp.p_eef_m
            up = max(t[2], self._above(self._place0)[2] if not self._failing else t[2] + self.p.transit_height_m)
            return self._goto_eef(inp, (t[0], t[1], up), self.p.step_speed_m_s)
        if inp.reference_done:
            self._goto_phase("home", 0.9)
        return NOTHING

    def _ph_home(self, inp: TaskInputs) -> TaskOutputs:
        assert inp.reference_p_m is not None or inp.com_p_m is not None
        if self._issue_once():
            home = self._home or inp.com_p_m
            assert home is not None
            z = (inp.reference_p_m or inp.com_p_m)[2]  # type: ignore[index]
            return TaskOutputs(trajectory=GotoSpec((home[0], home[1], z), speed_m_s=self.p.speed_m_s))
        if inp.reference_done:
            self._goto_phase("land", 0.95)
        return NOTHING

    def _ph_land(self, inp: TaskInputs) -> TaskOutputs:
        if self._issue_once():
            return TaskOutputs(land=True)
        if inp.state in (SupervisorState.READY, SupervisorState.CONNECTED, SupervisorState.ARMED):
            if self._failing:
                self._finish(TaskStatus.FAILED, f"{self._failing}; landed safely at home")
            else:
                self._finish(TaskStatus.SUCCEEDED, "load placed; landed at home")
        return NOTHING


def make_pick_and_place(p: PickAndPlaceParams, ctx: TaskContext) -> Task:
    return PickAndPlace(p, ctx)


__all__ = ["PickAndPlace", "PickAndPlaceParams", "descent_threshold_m", "make_pick_and_place"]
