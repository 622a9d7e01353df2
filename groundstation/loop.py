"""The control loop: asyncio tasks on one event loop that own all vehicle state (docs/runtime.md §Concurrency).

That event loop is the control loop's alone: ``app.Runtime.start`` runs it on its own thread
(``app.LoopThread``), apart from the REST server's, so a busy handler cannot delay a tick.

The tick is: latest pose -> estimate -> CoM model -> supervisor -> reference -> controller ->
command -> link -> snapshot (+ recorder). Everything else only talks to it through the
``CommandQueue`` and reads its immutable ``Snapshot``.

Timing:

* real clock, ``rate_hz > 0``: a periodic task with absolute deadlines (no drift);
* real clock, ``rate_hz == 0``: one tick per new mocap frame, run from the frame callback;
* lockstep (docs/architecture.md §Lockstep): the clock is the mocap capture time; on each frame the
  loop runs every tick due up to ``t_k`` (or one per frame with ``rate_hz == 0``), then
  ``link.lockstep_ack(t_k)``.

An exception in a tick is logged, counted and handed to the supervisor as a fault (landing), and the
vehicle gets a safe command in the same tick; the loop never stops silently.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Protocol, cast

from pydantic import ValidationError

from controllers import trajectory as tr
from controllers._fastinit import fast_constructor
from controllers.com import com_from_vehicle, end_effector_from_vehicle, total_mass, validate_model
from controllers.flight import FlightController
from controllers.gains import GainError, check_reference
from controllers.geometry import euler_zyx_from_R
from controllers.trajectory import (
    Brake,
    GotoSpec,
    Hold,
    LandSpec,
    MinJerk,
    Trajectory,
    TrajectoryError,
    build,
    check_trajectory,
    motion_s,
    takeoff,
)
from controllers.types import ControllerConfig, ControlOutput, FlightGains, FlightState, Setpoint, Vec3
from groundstation import commands_api as ca
from groundstation.commands_api import CommandOutcome, CommandQueue, OutcomeStatus
from groundstation.estimator import Estimator, VehicleEstimate
from groundstation.gain_change import GainGovernor, GainSwitch, Verdict
from groundstation.interfaces import (
    CommandReply,
    CommandResult,
    LinkStatus,
    MocapSource,
    RateThrustCommand,
    VehicleLink,
)
from groundstation.messages import MocapFrame, MocapPose
from groundstation.mocap.config import MocapConfig
from groundstation.pose_guard import PoseGuard, PoseVerdict
from groundstation.settings import ArmSettings, BarSettings, Settings, VehicleProfile
from groundstation.snapshot import (
    PREVIEW_REFRESH_S,
    PREVIEW_SPAN_S,
    BodyRoleView,
    BodyView,
    Event,
    EventLevel,
    LoopStats,
    ManipulatorView,
    PathPreview,
    RecorderStatus,
    Snapshot,
    SupervisorState,
    TrajectoryView,
    VehicleView,
)
from groundstation.supervisor import ActionKind, BlindLander, ControlMode, Decision, Supervisor, SupervisorInputs
from groundstation.tasks import (
    BodyObs,
    BodyRole,
    TaskContext,
    TaskInputs,
    TaskOutputs,
    TaskParamError,
    TaskRefused,
    TaskRunner,
    default_registry,
)

log = logging.getLogger(__name__)
# the landing reference ends this far below the take-off height (or at the floor): at rest on the ground the vehicle
# is then pressed, its reference well below it, which the land detector requires (m; Supervisor._check_touchdown)
LAND_PRESS_M = 0.2
LIFTOFF_LAG_M = 0.15  # take-off, CoM still in the ground band: the reference leads it by this at most, m
LIFTOFF_CREEP_M = 0.01  # ... CoM this far up the band and rising faster than LIFTOFF_CREEP_M_S: creeping, m
LIFTOFF_CREEP_M_S = 0.02
LIFTOFF_WOUND_M_S2 = 0.3  # ... lifted off with delta-hat z below minus this: wound up on the ground, reset, m/s^2
LIFTOFF_CLIMB_M_S = 0.2  # ... and climbs on at this peak speed at most, m/s
LIFTOFF_RELEASE_M_S = 0.3  # ... the CoM above LIFTOFF_CREEP_M rising faster than this: released (SITL), m/s
LIFTOFF_REPLAN_S = 0.5  # ... for this long after the lift-off the climb is planned again whenever the CoM
LIFTOFF_OUTRUN_M_S = 0.05  # ... rises this much faster than its plan (SITL's mocap shows the release late), m/s
# ... after a fast release, in the LIFTOFF_SEED_WINDOW_S once its brake has ended (the reference at rest, the vehicle
# near it: little speed, so little drag; a steady command, so no lag to mind), the vertical acceleration is compared
# with what the commanded thrust gives by the station's thrust model: the difference (the model's error in the air,
# SITL: +1.0-1.3 m/s^2) seeds delta-hat z, brought there at LIFTOFF_SEED_RATE at most (the thesis's k_I takes ~2 s
# to learn it, while the bounded law's position feedback (k~ 0.5) cannot hold it: the vehicle rose 0.2-0.3 m/s past
# its plan, 0.34-0.64 m over the altitude on SITL)
LIFTOFF_SEED_WINDOW_S = 0.25
LIFTOFF_SEED_MAX_M_S2 = 2.0  # ... a seed larger than this is not believed, m/s^2
LIFTOFF_SEED_RATE = 5.0  # m/s^3
LIFTOFF_SEED_LAG_TICKS = 2  # the command that acts now is that of this many ticks ago (motors, rate loop, mocap)
LIFTOFF_JUMP_M_S2 = 3.0  # ... and its vertical speed grew faster than this since the last tick (a release still
# appearing in the mocap, not a thrust that is too strong: that the climb's plan and the integral must absorb), m/s^2
LIFTOFF_BRAKE_M_S2 = 2.5  # ... that plan brakes to rest at this peak deceleration, m/s^2
LIFTOFF_BRAKE_MAX_M_S2 = 4.5  # ... or harder, up to this, where the stop would come too close to the altitude, m/s^2
LIFTOFF_PLAN_MIN_S = 1.0  # ... a plan from a slow CoM lasts at least this, s
LIFTOFF_FAST_M_S = 0.6  # ... a lift-off faster than this (SITL's release) gets that brake and slow approach, m/s
LIFTOFF_APPROACH_M = 0.25  # ... then climbs slowly (LIFTOFF_CLIMB_M_S) the rest, at least this much, m
LIFTOFF_LEAD_M = 0.05  # ... at the lift-off the climb is planned again if the reference leads the CoM by more, m
# ... the integral is frozen in the ground band for this long after the take-off starts (ArduCopter: 2 s arming
# delay + 0.5 s spool + the spool-up; SITL pinned ~1 s more): no wind-up against stopped or pinned motors. Later it
# winds, so that a thrust model too weak to lift still lifts in the end (then reset at the lift-off), s
LIFTOFF_FREEZE_S = 4.0
DISARM_ATTEMPTS = 3  # rounds of the on-ground disarm policy (``ControlLoop._disarm_on_ground``)
DISARM_RETRY_S = 1.0  # between them, s
GUARD_US_DEFAULT = 1500.0  # loop.guard_us when unset (us)
GUARD_US_POLLING = 3000.0  # ... and while a PM QoS request (loop.cpu_latency_us) is held: the CPUs do not halt
SPIN_US_POLLING = 500.0  # loop.spin_us when unset, while a PM QoS request is held (us)
SPIN_US_DEFAULT = 1000.0  # ... and without one: a halted CPU's wake-up is later (us)

RESET_INTEGRAL_MAX_M_S2 = 0.5  # ResetIntegral in flight only while every |delta-hat| component is below this


# ---------------------------------------------------------------------------------------- contracts
class RecorderLike(Protocol):
    def push(self, snap: Snapshot) -> None: ...
    def status(self) -> RecorderStatus: ...
    def start(self, name: str | None) -> str: ...
    def stop(self) -> str: ...


class MonotonicClock:
    def now_s(self) -> float:
        return time.monotonic()


class LockstepClock:
    """Simulated time: the capture time of the latest mocap frame (set by the loop)."""

    def __init__(self) -> None:
        self._t = 0.0

    def now_s(self) -> float:
        return self._t

    def advance_to(self, t_s: float) -> None:
        if t_s > self._t:
            self._t = t_s


def _vehicle_refusal(rep: CommandReply) -> CommandOutcome:
    """A link reply other than ACCEPTED as the operator's outcome: the vehicle said no (denied/failed: 409, not
    possible now), did not know the request (unsupported: 422), or did not answer (timeout: 502)."""
    status = {CommandResult.TIMEOUT: OutcomeStatus.FAILED,
              CommandResult.UNSUPPORTED: OutcomeStatus.INVALID}.get(rep.result, OutcomeStatus.REFUSED)
    return CommandOutcome(status, f"vehicle: {rep.result} {rep.detail}".strip())


# ArduCopter's flight-mode names (pymavlink's mode_mapping_acm, which only the MAVLink module imports;
# tests/test_api.py checks the two agree): a name outside them is an invalid request, not an unsafe one.
ARDUCOPTER_MODE_NAMES = frozenset((
    "ACRO", "ALT_HOLD", "AUTO", "AUTOROTATE", "AUTOTUNE", "AUTO_RTL", "AVOID_ADSB", "BRAKE", "CIRCLE", "DRIFT", "FLIP",
    "FLOWHOLD", "FOLLOW", "GUIDED", "GUIDED_NOGPS", "LAND", "LOITER", "OF_LOITER", "POSHOLD", "POSITION", "RATE_ACRO",
    "RTL", "SMART_RTL", "SPORT", "STABILIZE", "SYSTEMID", "THROW", "TURTLE", "ZIGZAG"))
# a trajectory spec's name in the snapshot and replies: the REST ``kind`` that requests it (was the class name
# lower-cased: "thesissequence", "plannertext")
_SPEC_KINDS: dict[type, str] = {
    tr.HoldSpec: "hold", tr.GotoSpec: "goto", tr.CircleSpec: "circle", tr.TakeoffSpec: "takeoff",
    tr.LandSpec: "land", tr.ThesisSequenceSpec: "thesis_sequence", tr.SequenceSpec: "sequence",
    tr.PlannerTextSpec: "planner"}


def length_text(traj: Trajectory) -> str:
    """The trajectory's length for an operator: "156.0 s", "156.0 s, then holds" (ends in an endless hold),
    "endless" (never settles); never "inf s"."""
    d, m = traj.duration_s, motion_s(traj)
    if math.isfinite(d):
        return f"{d:.1f} s"
    return f"{m:.1f} s, then holds" if math.isfinite(m) else "endless"


def _activity(name: str, traj: Trajectory, settled: bool) -> str:
    """What a flying vehicle is doing, for the status line and refusals (it said "taking off" all flight)."""
    m = motion_s(traj)
    if not math.isfinite(m):
        return f"flying {name} (endless)"
    end = traj.sample(m).p_m
    at = f"({end[0]:.2f}, {end[1]:.2f}, {end[2]:.2f}) m"
    if name == "takeoff":
        return f"hovering at {end[2]:.2f} m (take-off done)" if settled else f"taking off to {end[2]:.2f} m"
    if name in ("hold", "hold-at-fence"):
        return f"holding at {at}" if settled or not math.isfinite(traj.duration_s) else f"moving to {at}"
    if settled:
        return f"holding at {at} ({name} done)"
    return f"flying {name} ({length_text(traj)})"


_AIRBORNE = frozenset((SupervisorState.ARMED, SupervisorState.FLYING, SupervisorState.LANDING))
_ARMED_STATES = _AIRBORNE | {SupervisorState.LANDED}
# a vehicle STATUSTEXT's severity (the link's "SEVERITY: text" prefix, MAV_SEVERITY names) -> the event's level
_STATUSTEXT_LEVELS = {"EMERGENCY": EventLevel.ERROR, "ALERT": EventLevel.ERROR, "CRITICAL": EventLevel.ERROR,
                      "ERROR": EventLevel.ERROR, "WARNING": EventLevel.WARNING}
_isfinite, _acos, _monotonic, _sqrt = math.isfinite, math.acos, time.monotonic, math.sqrt
_make_sup_inputs = fast_constructor(SupervisorInputs, 13)


async def _settle(iterations: int = 3) -> None:
    """Let the event loop run the callbacks a ``stop()`` scheduled (transport close, socket release)."""
    for _ in range(iterations):
        await asyncio.sleep(0)


# ---------------------------------------------------------------------------------------- the loop
class ControlLoop:
    """Owns: supervisor, controller, reference, manipulator state, estimate. Built by ``app.build_runtime``."""

    def __init__(self, settings: Settings, link: VehicleLink, mocap: MocapSource, estimator: Estimator,
                 commands: CommandQueue, recorder: RecorderLike | None = None,
                 clock: MonotonicClock | LockstepClock | None = None,
                 preflight: Callable[[], tuple[str, ...]] | None = None,
                 recheck_preflight: Callable[[], None] | None = None,
                 mocap_factory: Callable[[MocapConfig], MocapSource] | None = None) -> None:
        self._s = settings
        self._link = link
        self._mocap = mocap
        self._estimator = estimator
        self._commands = commands
        self._recorder = recorder
        self._lockstep = settings.loop.lockstep
        self._clock = clock if clock is not None else (LockstepClock() if self._lockstep else MonotonicClock())
        self._preflight = preflight or (lambda: ())
        self._recheck_preflight = recheck_preflight or (lambda: None)  # after ReconnectLink
        self._mocap_factory = mocap_factory  # builds the source for SetMocapSource (None: no switching)
        self._mocap_cfg: MocapConfig = settings.mocap  # the source in use (immutable; swapped by SetMocapSource)
        self._rate_hz = settings.loop.rate_hz
        self._period_s = 1.0 / self._rate_hz if self._rate_hz > 0 else 0.0
        # the deadline's last stretch (loop.spin_us) and the stretch before it with no callbacks served
        # (loop.guard_us), s. Their defaults follow what the OS granted (``set_scheduling``, called by the runtime
        # before the loop starts): the guard's sleep (to the spin) oversleeps by 0.2-0.8 ms p90 where CPUs may
        # halt, ~0.08 ms where a PM QoS request keeps them polling (measured here). Until told: no request held.
        self._spin_s, self._guard_s = self._timing_for(False)
        self._sup = Supervisor(settings.safety, f"no vehicle heartbeat: waiting for the {settings.link.vehicle_name} "
                                                f"({settings.link.url})")
        self._fence = settings.safety.geofence()
        self._gains = settings.gains.flight_gains()
        self._ctrl_cfg = settings.gains.controller_config()
        self._ctrl = FlightController(self._gains, self._ctrl_cfg)  # its step compiled where numba is installed
        # in-flight gain changes: bounds, ramp, watchdog, the fence hold's gains (groundstation/gain_change.py)
        self._governor = GainGovernor(settings.gain_change, self._gains, self._ctrl_cfg)
        self._arm_angle = settings.vehicle.arm_angle_rad
        self._gripper_closed = False
        self._m_load = 0.0
        self._profile: VehicleProfile = settings.vehicle  # replaced by SetRobotModel (on the ground)
        self._model = self._profile.robot_model(self._arm_angle, self._m_load)
        validate_model(self._model)
        self._mass = total_mass(self._model)
        vehicle_body = settings.mocap.vehicle_body()
        self._body_id = vehicle_body.id if vehicle_body is not None else 1
        self._traj: Trajectory | None = None
        self._traj_name = "none"
        # a take-off waiting for its lift-off (altitude m, peak speed m/s, yaw rad), None: none (see _check_liftoff)
        self._liftoff: tuple[float, float, float] | None = None
        self._liftoff_creep = False  # this tick: rising through the ground band before lift-off (integral frozen)
        self._liftoff_at: float | None = None  # time of the lift-off of a take-off in its re-plan window (None: none)
        self._liftoff_t0 = 0.0  # when the take-off waiting for its lift-off started
        self._liftoff_vz = 0.0  # the CoM's vertical speed at the last tick of the re-plan window, m/s
        # after a lift-off: (t, vz, commanded vertical acceleration) samples of the LIFTOFF_SEED_S window, and the
        # delta-hat z they give, being ramped in (None: none)
        self._seed_samples: list[tuple[float, float, float]] = []
        self._seed_t0: float | None = None  # when the seed's window starts (the fast release's brake ends)
        self._seed_dz: float | None = None
        # the commanded vertical accelerations (thrust model, tilt) of the last ticks, newest last, m/s^2
        self._cmd_az: collections.deque[float] = collections.deque([0.0] * (LIFTOFF_SEED_LAG_TICKS + 1),
                                                                   maxlen=LIFTOFF_SEED_LAG_TICKS + 1)
        self._traj_t0 = 0.0
        self._traj_motion_s = 0.0  # motion_s(self._traj): until an endless trajectory only holds, s
        self._traj_settled = False  # the status line says the trajectory's motion is over
        self._traj_amax = 0.0  # self._traj.max_accel_m_s2(), m/s^2
        self._land_after_move = False  # fence landing: land when the move to the fence point ends
        self._blind: BlindLander | None = None
        # tasks (docs/runtime.md §Tasks): the registry, the active task, the non-vehicle mocap bodies
        self.tasks = default_registry()
        self._task = TaskRunner(abort_hold_s=10.0)
        self._body_roles = {b.id: (b.name, BodyRole(b.role.value)) for b in settings.mocap.bodies
                            if b.role.value != "vehicle"}
        self._bodies: tuple[BodyObs, ...] = ()
        self._body_names = {b.id: (b.name, b.role.value) for b in settings.mocap.bodies}
        self._other_poses: tuple[MocapPose, ...] = ()  # the latest frame's non-vehicle bodies (Snapshot.bodies)
        self._preview = PathPreview()
        self._preview_traj: Trajectory | None = None
        # the latest valid estimate (world ENU, body FLU; omega = R omega_b [2.0.4]) and its pose's arrival time
        self._est: VehicleEstimate | None = None
        self._est_arrival_s = math.nan
        self._last_pose_t_s = -math.inf  # clock time (arrival or mocap) of the last tracked vehicle pose
        self._pose_guard = PoseGuard()  # outliers, jumps, frozen pose in flight (docs/reliability.md)
        self._pose_verdict = PoseVerdict.OK
        self._pose_old_event_t_s = -math.inf
        self._fault = ""
        self._t_last_tick: float | None = None
        self._next_tick_s: float | None = None
        self._seq = 0  # snapshots published
        self._ticks = 0
        self._tick_errors = 0
        self._periods: deque[float] = deque(maxlen=512)
        self._tick_us: deque[float] = deque(maxlen=512)
        self._tick_t0: float | None = None  # perf_counter / thread_time at the frame that drives the next tick
        self._tick_c0 = 0.0
        self._tick_cpu_us = 0.0
        self._latency_ms = math.nan
        self._stats_cache: tuple[float, float] | None = None
        self._tick_us_max = 0.0
        self._events: deque[Event] = deque(maxlen=settings.loop.snapshot_events_max)
        self._events_view: tuple[Event, ...] | None = ()  # tuple(self._events), None when stale
        self._last_cmd: RateThrustCommand | None = None
        self._last_out: ControlOutput | None = None
        self._last_ref: Setpoint | None = None
        self._manip_view = ManipulatorView(self._arm_angle, False, 0.0)
        self._snapshot = Snapshot(gains=self._gains, controller=self._ctrl_cfg, m_total_kg=self._mass,
                                  loop=LoopStats(rate_hz=self._rate_hz, lockstep=self._lockstep),
                                  manipulator=self._manip_view)
        self._tasks: list[asyncio.Task[None]] = []
        self._background: set[asyncio.Task[None]] = set()  # supervisor-requested disarms in flight
        self._disarming = False  # _disarm_on_ground running (one at a time)
        self._handlers: dict[type, Callable[..., object]] = {
            ca.Arm: self._on_arm,
            ca.Disarm: self._on_disarm,
            ca.SetMode: self._on_set_mode,
            ca.Takeoff: self._on_takeoff,
            ca.Land: self._on_land,
            ca.FlyTrajectory: self._on_fly_trajectory,
            ca.SetGains: self._on_set_controller,
            ca.SetControllerConfig: self._on_set_controller,
            ca.SetManipulator: self._on_set_manipulator,
            ca.SetMocapBody: self._on_set_mocap_body,
            ca.SetMocapSource: self._on_set_mocap_source,
            ca.RecorderStart: self._on_recorder_start,
            ca.StartTask: self._on_task,
            ca.PauseTask: self._on_task,
            ca.ResumeTask: self._on_task,
            ca.AbortTask: self._on_task,
            ca.RecorderStop: self._on_recorder_stop,
            ca.SetRobotModel: self._on_set_robot_model,
            ca.ResetIntegral: self._on_reset_integral,
            ca.ReconnectLink: self._on_reconnect_link,
        }
        self._running = False
        self._link_status = LinkStatus()
        self._status_after_send = False  # _link_status was read after the last tick's send (the next tick reuses it)
        self._mode_warned = ""  # vehicle mode last warned about (not the backend's), "" when none
        self._required_mode = settings.link.required_mode()  # the mode the command backend flies in
        self._seen_statustext = 0
        self.on_tick: Callable[[Snapshot], None] | None = None  # hook for benchmarks (called after publish)

    # ------------------------------------------------------------------ public
    def latest(self) -> Snapshot:
        return self._snapshot

    @property
    def mocap_config(self) -> MocapConfig:
        """The mocap source configuration in use (``settings.mocap`` until a ``SetMocapSource``)."""
        return self._mocap_cfg

    @property
    def clock(self) -> MonotonicClock | LockstepClock:
        return self._clock

    async def start(self) -> None:
        aloop = asyncio.get_running_loop()
        self._commands.bind(aloop)
        self._running = True
        await self._link.start()
        await self._mocap.start(self._on_frame)
        self._tasks.append(asyncio.create_task(self._command_task(), name="gs-commands"))
        if not self._lockstep and self._rate_hz > 0:
            self._tasks.append(asyncio.create_task(self._periodic_task(), name="gs-tick"))
        if not self._lockstep:
            self._tasks.append(asyncio.create_task(self._idle_task(), name="gs-idle"))
        self._event(EventLevel.INFO, f"control loop started ({'lockstep' if self._lockstep else 'real clock'}, "
                    f"{self._rate_hz:g} Hz)")

    async def stop(self) -> None:
        self._running = False
        self._commands.close()
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self._tasks.clear()
        with contextlib.suppress(Exception):
            await self._mocap.stop()
        with contextlib.suppress(Exception):
            self._link.release()
        with contextlib.suppress(Exception):
            await self._link.stop()

    async def shutdown_safely(self, timeout_s: float = 60.0) -> bool:
        """Land a flying vehicle and disarm (Ctrl-C). True when the vehicle ends disarmed (or never armed).

        The disarm is ``_disarm_on_ground``'s bounded policy (plain, forced on mocap-confirmed ground contact, else
        LAND), tried once the vehicle is down; never a retry loop. False, with the reason logged, when the vehicle
        is still armed at ``timeout_s``."""
        actions = self._sup.request_shutdown(self._clock.now_s())
        for a in actions:
            if a.kind is not ActionKind.DISARM:
                await self._apply_action(a.kind, a.reason, a.point_m)
        self._drain_sup_events()
        t_end = time.monotonic() + timeout_s
        tried = False
        while time.monotonic() < t_end:
            st = self._sup.state
            if st not in _ARMED_STATES:
                return True
            if st in (SupervisorState.ARMED, SupervisorState.LANDED) and not tried:
                tried = True  # (a supervisor-started disarm in progress is waited for inside)
                if await self._disarm_on_ground("shutdown"):
                    return True
            await asyncio.sleep(0.05)
        log.error("shutdown: the vehicle is still armed (state '%s': %s); %s", self._sup.state,
                  self._sup.view.reason, "the disarm was refused (events above)" if tried else
                  f"it did not land within {timeout_s:g} s")
        return False

    def _timing_for(self, cpus_polling: bool) -> tuple[float, float]:
        """(spin, guard), s: ``loop.spin_us`` and ``loop.guard_us``, their defaults by whether a PM QoS request keeps
        the CPUs polling; bounded: the spin <= 20 % of the period, the guard <= 30 % of it and >= the spin."""
        lp = self._s.loop
        spin_us = lp.spin_us if lp.spin_us is not None else (SPIN_US_POLLING if cpus_polling else SPIN_US_DEFAULT)
        guard_us = lp.guard_us if lp.guard_us is not None else (GUARD_US_POLLING if cpus_polling
                                                                 else GUARD_US_DEFAULT)
        spin_s = min(spin_us * 1e-6, 0.2 * self._period_s)
        return spin_s, max(min(guard_us * 1e-6, 0.3 * self._period_s), spin_s)

    def set_scheduling(self, cpu_latency_held: bool) -> None:
        """Before ``start``: what the OS granted the loop (``sched.SchedGrant``). The default spin and guard follow
        whether a PM QoS request is actually held (a refused ``loop.cpu_latency_us`` counts as none: the CPUs may
        halt, where the long guard's sleep oversleeps); explicit ``loop.spin_us``/``guard_us`` are kept."""
        self._spin_s, self._guard_s = self._timing_for(cpu_latency_held)

    set_cpu_latency_held = set_scheduling  # the earlier name

    # ------------------------------------------------------------------ mocap
    def _on_frame(self, frame: MocapFrame) -> None:
        """Mocap callback (loop thread). Updates the estimate; drives the ticks in lockstep / per-frame mode."""
        self._tick_t0 = time.perf_counter()  # a tick this frame drives is timed from here (estimate included)
        self._tick_c0 = time.thread_time()
        if self._lockstep:
            assert isinstance(self._clock, LockstepClock)
            self._clock.advance_to(frame.t_mocap_s)
        if self._body_roles:  # loads and targets, for the tasks
            roles = self._body_roles
            self._bodies = tuple(BodyObs(roles[b.body_id][0], roles[b.body_id][1], b.p_m, b.tracked)
                                 for b in frame.bodies if b.body_id in roles)
        bodies, body_id = frame.bodies, self._body_id
        if len(bodies) == 1 and bodies[0].body_id == body_id:  # the usual frame: the vehicle alone
            pose: MocapPose | None = bodies[0]
            self._other_poses = ()
        else:
            pose = frame.body(body_id)
            self._other_poses = tuple(b for b in bodies if b.body_id != body_id)
        if pose is not None and pose.tracked and not self._pose_plausible(pose.t_mocap_s, pose.p_m, pose.q_wxyz):
            pose = None  # a jump (body swap) or a frozen pose: no pose, the mocap-lost failsafe follows
        if pose is not None and pose.tracked:
            try:
                est = self._estimator.update(pose)
            except Exception as exc:  # a broken estimate must not kill the callback
                log.exception("estimator failed")
                self._fault = f"estimator error: {exc!r}"
                est = None
            # this pose's estimate: an estimator that ignores a sample (a repeat, a reordered one) hands back its
            # previous estimate object, which must not refresh the mocap age (a sender stuck on one time stamp)
            if est is not None and est.valid and est is not self._est and est.t_s == pose.t_mocap_s:
                self._est, self._est_arrival_s = est, pose.t_arrival_s
                self._last_pose_t_s = frame.t_mocap_s if self._lockstep else pose.t_arrival_s
        if self._lockstep:
            t_k = frame.t_mocap_s
            if self._period_s <= 0.0:
                self._tick(t_k)
            else:
                if self._next_tick_s is None:
                    self._next_tick_s = t_k
                while self._next_tick_s <= t_k + 1e-9:
                    self._tick(self._next_tick_s)
                    self._next_tick_s += self._period_s
            self._link.lockstep_ack(t_k)
        elif self._period_s <= 0.0:
            self._tick(self._clock.now_s())
        self._tick_t0 = None

    def _pose_plausible(self, t_s: float, p_m: Vec3, q_wxyz: tuple[float, float, float, float]) -> bool:
        """``PoseGuard`` (groundstation/pose_guard.py) in flight; an event when a rejection starts."""
        airborne = self._sup.state in (SupervisorState.FLYING, SupervisorState.LANDING)
        verdict = self._pose_guard.check(t_s, p_m, q_wxyz, airborne)
        if verdict is PoseVerdict.OLD or verdict is PoseVerdict.OUTLIER:  # interleaved with good frames (a glitch,
            # forged frames): at most one event a second
            if not t_s - self._pose_old_event_t_s < 1.0:
                self._pose_old_event_t_s = t_s
                self._event(EventLevel.WARNING, self._pose_guard.last_reason)
        elif verdict is not self._pose_verdict and verdict is not PoseVerdict.OK:
            self._event(EventLevel.ERROR, self._pose_guard.last_reason)
            self._pose_verdict = verdict
        else:
            self._pose_verdict = verdict
        return verdict is PoseVerdict.OK

    # ------------------------------------------------------------------ tasks
    async def _periodic_task(self) -> None:
        aloop = asyncio.get_running_loop()
        period = self._period_s
        # Await to ``loop.guard_us`` (1.5 ms; 3 ms while a PM QoS request is held) before the deadline, then sleep
        # with time.sleep (clock_nanosleep, the GIL released) to ``loop.spin_us`` (1 ms; 0.5 ms with PM QoS) before it,
        # and spin the rest on the clock.
        # Why the guard: the selector wakes up to 1 ms late (its timeout has 1 ms resolution), and an I/O callback that
        # became ready in the same wake-up runs first: a mocap frame that lands just before the awaited time delays the
        # tick by its handling (cold, ~1 ms on the measurement VM). With 100 Hz mocap and a 35 Hz loop the two phase-
        # lock (every 7th tick, 200 ms), so whether ticks were late depended on the phase a run started with: with a 1.5
        # ms guard, runs measured tick-period jitter p99 0.01 ms or 0.2-0.7 ms, with 3 ms 0.003-0.05 ms (docs/runtime.md
        # §The tick). The guard is longer only where the sleep to the spin is precise (PM QoS). Callbacks that become
        # ready inside the guard run right after the tick; a frame landing there reaches the next tick. Why the spin: a
        # CPU that sleeps until the deadline wakes late (on this VM a halted vCPU's timer wake-up: ~0.15 ms typical, p99
        # 0.2-1 ms; 0.5 ms of spin gave p99 0.01 ms); it costs spin_us of CPU a tick.
        spin_s = self._spin_s
        final_s = self._guard_s
        next_t = aloop.time() + period
        monotonic = time.monotonic  # the event loop's clock (aloop.time)
        while self._running:
            delay = next_t - aloop.time() - final_s
            if delay > 0:
                await asyncio.sleep(delay)
            rest = next_t - monotonic() - spin_s
            if rest > 0.0:
                time.sleep(rest)
            while monotonic() < next_t:
                pass
            self._tick(self._clock.now_s())
            next_t += period
            now = aloop.time()
            if next_t < now - period:  # fell far behind (suspend, overload): skip, do not burst
                next_t = now + period

    async def _idle_task(self) -> None:
        """Keep the supervisor and snapshot alive without mocap (per-frame mode): 10 Hz housekeeping."""
        while self._running:
            await asyncio.sleep(0.1)
            if self._period_s <= 0.0 and (self._t_last_tick is None or self._clock.now_s() - self._t_last_tick > 0.1):
                self._tick(self._clock.now_s())

    async def _command_task(self) -> None:
        while self._running:
            pending = await self._commands.get()
            try:
                start = pending.reply.set_running_or_notify_cancel()  # False: its caller timed out and withdrew it
            except RuntimeError:  # already answered (never expected): nothing to run for it
                continue
            if not start:
                self._note_withdrawn(pending.command)
                continue
            self._status_after_send = False  # a command may change the link (arm, mode): the next tick reads it
            try:
                outcome = await self._handle(pending.command)
            except Exception as exc:
                log.exception("command %r failed", pending.command)
                outcome = CommandOutcome(OutcomeStatus.FAILED, f"internal error: {exc!r}")
            self._drain_sup_events()
            level = EventLevel.INFO if outcome.ok else EventLevel.WARNING
            self._event(level, f"{type(pending.command).__name__}: {outcome.status}"
                        + (f" ({outcome.detail})" if outcome.detail else ""))
            # readers see the command's effect at once, not a tick later (before the first tick too: at start-up,
            # or while the loop's thread waits for a CPU, a command's reply must not outrun its snapshot)
            t_snap = self._t_last_tick if self._t_last_tick is not None else self._clock.now_s()
            _, com_p, com_v = self._com_estimate()
            self._publish(t_snap, self._est, com_p, com_v, record=False)
            if not pending.reply.done():
                pending.reply.set_result(replace(outcome, supervisor_state=self._sup.state.value))

    def _note_withdrawn(self, command: object) -> None:
        """A command whose caller timed out before it ran, not run: one warning event (loop thread)."""
        self._event(EventLevel.WARNING, f"{type(command).__name__}: dropped, its caller stopped waiting before it ran")

    # ------------------------------------------------------------------ the tick
    def _tick(self, now: float) -> None:
        t0 = self._tick_t0 if self._tick_t0 is not None else time.perf_counter()
        c0 = self._tick_c0 if self._tick_t0 is not None else time.thread_time()
        self._tick_t0 = None  # only the first tick of a frame includes the estimate
        self._ticks += 1
        dt = self._period_s if self._t_last_tick is None else now - self._t_last_tick
        if dt <= 0.0:
            dt = self._period_s or 1e-3
        if self._t_last_tick is not None:
            self._periods.append(now - self._t_last_tick)
        self._t_last_tick = now
        # the link as the previous tick left it after its send (<= one period old: heartbeats, mode and arming reach
        # the supervisor a tick later, against a link-loss timeout of seconds), else read now
        ls = self._link_status if self._status_after_send else self._link.status()
        self._link_status, self._status_after_send = ls, False
        if ls.mode != self._required_mode or self._mode_warned:  # else ``_check_vehicle_mode`` has nothing to do
            self._check_vehicle_mode()
        try:
            est, com_p, com_v = self._com_estimate()
            decision = self._sup.update(self._supervisor_inputs(now, est, com_p, com_v))
            self._fault = ""
            self._apply_decision(decision, now, est)
            if self._task.active:
                self._step_task(now, est, com_p)
            cmd, out, ref = self._command(now, dt, est, com_p, com_v, decision.mode)
            if out is not None or self._governor.changing:  # ramp steps, the watchdog (gain_change.py)
                e = out.e_p_m if out is not None else None
                self._gain_switch(self._governor.tick(now, None if e is None else
                                                      _sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])))
        except Exception as exc:  # never a silent stop: log, count, failsafe, safe command
            log.exception("tick failed")
            self._tick_errors += 1
            self._fault = f"tick error: {exc!r}"
            cmd, out, ref = self._safe_command(), None, self._last_ref
            est, com_p, com_v = self._est, None, None
        if cmd is not None:
            try:
                self._link.send_command(cmd)
            except Exception as exc:
                log.exception("send_command failed")
                self._fault = f"link send error: {exc!r}"
        self._last_cmd, self._last_out, self._last_ref = cmd, out, ref
        self._tick_us.append((time.perf_counter() - t0) * 1e6)
        self._tick_cpu_us = (time.thread_time() - c0) * 1e6
        if cmd is not None:  # the snapshot shows the link after this tick's command (its last_pwm_us), not before
            self._link_status, self._status_after_send = self._link.status(), True
        if cmd is not None and est is not None and not self._lockstep:
            self._latency_ms = (time.monotonic() - self._est_arrival_s) * 1e3  # (est is self._est)
        self._publish(now, est, com_p, com_v)

    def _com_estimate(self) -> tuple[VehicleEstimate | None, Vec3 | None, Vec3 | None]:
        est = self._est
        if est is None:
            return None, None, None
        p, v = com_from_vehicle(est.p_m, est.v_m_s, est.R_wb, est.omega_rad_s, self._model)  # [10.2.2]
        return est, p, v

    def _mocap_age(self, now: float) -> float:
        if not math.isfinite(self._last_pose_t_s):
            return math.inf
        ref_now = now if self._lockstep else time.monotonic()
        return max(0.0, ref_now - self._last_pose_t_s)

    def _supervisor_inputs(self, now: float, est: VehicleEstimate | None, com_p: Vec3 | None,
                           com_v: Vec3 | None) -> SupervisorInputs:
        ls = self._link_status
        fault = self._fault
        if not fault and com_p is not None and not (
                _isfinite(com_p[0]) and _isfinite(com_p[1]) and _isfinite(com_p[2])
                and (com_v is None or (_isfinite(com_v[0]) and _isfinite(com_v[1]) and _isfinite(com_v[2])))):
            fault = "non-finite estimate"
        # ``_mocap_age(now)`` and ``_tilt(R)``, written out (once a tick)
        t_pose = self._last_pose_t_s
        if _isfinite(t_pose):
            age = (now if self._lockstep else _monotonic()) - t_pose
            age = age if age > 0.0 else 0.0  # max(0.0, age)
        else:
            age = math.inf
        if est is not None:
            c = est.R_wb[2][2]
            c = c if c < 1.0 else 1.0  # max(-1.0, min(1.0, c)), NaN included
            tilt = _acos(c if c > -1.0 else -1.0)
        else:
            tilt = math.nan
        # the previous tick's reference and thrust (the land detector's "pulled down, thrust low, not moving")
        ref, cmd = self._last_ref, self._last_cmd
        below = com_p[2] - ref.p_m[2] if ref is not None and com_p is not None else math.nan
        # the thrust commanded (after the spool-down cap), per unit mass; NaN when the controller did not run
        thrust = cmd.thrust_N / self._mass if cmd is not None and self._last_out is not None else math.nan
        # SupervisorInputs(t_s, link_connected, vehicle_armed, mocap_age_s, preflight_problems, com_p_m, com_v_m_s,
        #                  tilt_rad, fault, ref_below_m, thrust_acc_m_s2, disarmed_reports, disarmed_for_s), positional
        return _make_sup_inputs(now, ls.connected, ls.armed, age, self._preflight(), com_p, com_v, tilt, fault,
                                below, thrust, ls.disarmed_heartbeats, ls.disarmed_for_s)

    def _apply_decision(self, d: Decision, now: float, est: VehicleEstimate | None) -> None:
        for e in d.events:
            self._add_event(e)
        for a in d.actions:
            if a.kind is ActionKind.DISARM:  # awaits the vehicle's ACK: runs beside the ticks
                task = asyncio.get_running_loop().create_task(self._apply_action(a.kind, a.reason, a.point_m))
                self._background.add(task)
                task.add_done_callback(self._background.discard)
            else:
                self._apply_sync_action(a.kind, a.reason, a.point_m, now, est)

    def _apply_sync_action(self, kind: ActionKind, reason: str, point: Vec3 | None, now: float,
                           est: VehicleEstimate | None) -> None:
        here = self._here(now)
        if kind is ActionKind.LAND_HERE:
            self._set_traj(self._landing(here), "land", now)
        elif kind is ActionKind.HOLD_HERE:
            self._set_traj(Hold(here.p_m, here.yaw_rad), "hold", now)
        elif kind is ActionKind.HOLD_AT and point is not None:
            self._gain_switch(self._governor.fence_hold())  # not the gains that may have caused the breach
            self._set_traj(build(GotoSpec(point, speed_m_s=0.3), here), "hold-at-fence", now)
        elif kind is ActionKind.LAND_AT and point is not None:
            self._gain_switch(self._governor.fence_hold())
            to = build(GotoSpec(point, speed_m_s=0.3), here)
            self._set_traj(to, "fence-land", now)  # the land follows when the move ends (see _command)
            self._land_after_move = True
        elif kind is ActionKind.START_BLIND:
            R = est.R_wb if est is not None else ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
            sf = self._s.safety
            # hover thrust per unit mass is g - delta-hat_z [5.1.1]: keep what the integral learned (battery sag)
            g_eff = self._gains.g_m_s2 - self._ctrl.delta_hat[2]
            self._blind = BlindLander(R, self._mass, g_eff, sf.mocap_hold_s, sf.blind_descent_m_s,
                                      settle_after_s=self._sup.blind_contact_after_s)

    async def _apply_action(self, kind: ActionKind, reason: str, point: Vec3 | None) -> None:
        if kind is ActionKind.DISARM:
            await self._disarm_on_ground(reason)
        elif kind is ActionKind.LAND_HERE:
            self._apply_sync_action(kind, reason, point, self._clock.now_s(), self._est)

    async def _disarm_on_ground(self, reason: str, attempts: int = DISARM_ATTEMPTS) -> bool:
        """End a flight on the ground (issue 14 problems 2, 3): a plain disarm first. ArduCopter refuses it until
        its own land detector fires (ACRO: 9-13 s after touchdown; GUIDED_NOGPS with direct thrust: never), so a
        refusal is followed, when the mocap confirms the vehicle stands still on the ground with its thrust spooled
        down (``Supervisor.ground_contact_confirmed``), by a forced disarm; without that confirmation (a blind
        landing, mocap lost) by a switch to LAND, whose land detector disarms the vehicle itself. At most
        ``attempts`` rounds, ``DISARM_RETRY_S`` apart; never more. One at a time (a second call waits for the
        first's outcome). True when disarmed."""
        if self._disarming:
            while self._disarming:
                await asyncio.sleep(0.05)
            return self._sup.state not in _ARMED_STATES
        self._disarming = True
        try:
            return await self._disarm_rounds(reason, attempts)
        finally:
            self._disarming = False

    async def _disarm_rounds(self, reason: str, attempts: int) -> bool:
        link, sup = self._link, self._sup
        asked_land = False
        for i in range(attempts):
            if sup.state not in _ARMED_STATES:
                return True
            if i:
                await asyncio.sleep(DISARM_RETRY_S)
                if sup.state not in _ARMED_STATES:
                    return True  # the vehicle disarmed itself meanwhile (its heartbeat)
            rep = await link.disarm(force=False)
            if rep.result is CommandResult.ACCEPTED:
                sup.on_disarmed(self._clock.now_s(), f"disarmed ({reason})")
                return True
            why_not = sup.ground_contact_confirmed()
            if why_not is not None and why_not.startswith("landed "):  # just landed: the motors spool down first
                await asyncio.sleep(0.35)
                why_not = sup.ground_contact_confirmed()
            if why_not is None:
                rep2 = await link.disarm(force=True)
                if rep2.result is CommandResult.ACCEPTED:
                    self._event(EventLevel.INFO, f"disarm ({reason}) refused by the autopilot ({rep.detail}); "
                                "forced: the mocap shows the vehicle still on the ground, thrust spooled down")
                    sup.on_disarmed(self._clock.now_s(), f"disarmed ({reason}, forced on the ground)")
                    return True
                why_not = f"forced disarm not accepted: {rep2.result} {rep2.detail}"
            sup.note_disarm_pending(self._clock.now_s(), f"disarm refused: {rep.detail or rep.result}")
            if not asked_land and self._link_status.mode != "LAND":
                asked_land = True
                rep3 = await link.set_mode("LAND")
                self._event(EventLevel.WARNING, f"disarm ({reason}) refused: {rep.result} {rep.detail}; not forced "
                            f"({why_not}): asked the autopilot to LAND (its land detector disarms): "
                            f"{rep3.result} {rep3.detail}")
        if sup.state in _ARMED_STATES:
            self._event(EventLevel.ERROR, f"vehicle still armed after {attempts} disarm attempts ({reason}); "
                        "the autopilot's LAND mode or the operator must disarm it")
            return False
        return True

    def _landing(self, here: Setpoint, speed_m_s: float | None = None) -> Trajectory:
        """The landing from ``here``: down to the take-off height (the CoM's at arming), then on to ``LAND_PRESS_M``
        below it, or to the floor (``safety.ground_z_m``) if that is lower; the supervisor's land detector ends it
        where it touches down (docs/runtime.md §Supervisor). ``speed_m_s``: peak descent speed (None: the
        settings'); a bad one raises ``TrajectoryError``."""
        sf = self._s.safety
        speed = sf.land_speed_m_s if speed_m_s is None else speed_m_s
        return build(LandSpec(self._sup.ground_z_m, speed, floor_z_m=sf.ground_z_m, press_m=LAND_PRESS_M), here)

    def _here(self, now: float) -> Setpoint:
        """Rest setpoint at the current reference point (or the CoM estimate when there is none)."""
        if self._traj is not None and self._last_ref is not None:
            sp = self._traj.sample(now - self._traj_t0)
            return Setpoint(p_m=sp.p_m, yaw_rad=sp.yaw_rad)
        est, p, _ = self._com_estimate()
        if est is None or p is None:
            return Setpoint()
        return Setpoint(p_m=p, yaw_rad=euler_zyx_from_R(est.R_wb)[2])

    def _set_traj(self, traj: Trajectory, name: str, now: float) -> None:
        self._traj, self._traj_name, self._traj_t0 = traj, name, now
        self._traj_motion_s = motion_s(traj)
        if name != "takeoff":
            self._liftoff = None  # another reference replaced the take-off: no lift-off re-plan
            self._liftoff_at = None
        self._traj_amax = traj.max_accel_m_s2()  # for the snapshot: a sequence's is a max over its legs
        self._land_after_move = False
        self._traj_settled = False
        self._sup.set_activity(_activity(name, traj, settled=False), now)  # the status line (flying only)

    def _command(self, now: float, dt: float, est: VehicleEstimate | None, com_p: Vec3 | None, com_v: Vec3 | None,
                 mode: ControlMode) -> tuple[RateThrustCommand | None, ControlOutput | None, Setpoint | None]:
        arm, grip = self._arm_angle, self._gripper_closed
        if mode is ControlMode.OFF:
            if not self._link_status.connected:
                return None, None, None
            return RateThrustCommand((0.0, 0.0, 0.0), 0.0, arm, grip), None, None  # throttle low (arming)
        if mode is ControlMode.GROUND:
            self._ctrl.reset()
            return RateThrustCommand((0.0, 0.0, 0.0), 0.0, arm, grip), None, None
        if mode is ControlMode.BLIND:
            if self._blind is None:
                return self._safe_command(), None, None
            rates, thrust = self._blind.step(dt)
            return RateThrustCommand(rates, thrust, arm, grip), None, None
        # TRACK
        if est is None or com_p is None or com_v is None or self._traj is None:
            raise RuntimeError("tracking without an estimate or a reference")
        t_traj = now - self._traj_t0
        if self._land_after_move and t_traj >= self._traj.duration_s:
            self._set_traj(self._landing(self._here(now)), "land", now)
            t_traj = 0.0
        if not self._traj_settled and t_traj >= self._traj_motion_s:  # it only holds from now on: say so
            self._traj_settled = True
            self._sup.set_activity(_activity(self._traj_name, self._traj, settled=True), now)
        ref = self._traj.sample(t_traj)
        self._liftoff_creep = False
        if self._liftoff is not None:
            ref = self._check_liftoff(now, dt, com_p, com_v, ref)
        # the integral is frozen while standing at the take-off height with the reference near it (before lift-off),
        # not anywhere below it (after a take-off from a table, flying lower than the table top), and not while
        # landing: pressed onto the ground it winds the thrust down with the spool-down cap (floating in ground
        # effect, it settles slower: 0.30 against 0.60 m/s at contact, seed 6 of tests/test_landing_spool_lockstep)
        gz = self._sup.ground_z_m
        on_ground = (-0.05 < com_p[2] - gz < 0.05 and ref.p_m[2] - gz < 0.1
                     and self._sup.state is not SupervisorState.LANDING) or self._liftoff_creep
        if self._seed_dz is not None:
            if self._traj_name == "takeoff" and dt > 0.0:
                self._ramp_seed(dt)
            else:
                self._seed_dz = None  # another reference: no more seeding
        out = self._ctrl.step(FlightState(com_p, com_v, est.R_wb), ref, dt, self._mass, freeze_integral=on_ground)
        w, thrust = out.omega_b_rad_s, out.thrust_N
        if not (_isfinite(thrust) and _isfinite(w[0]) and _isfinite(w[1]) and _isfinite(w[2])):
            raise FloatingPointError("controller output is not finite")
        cap_N = self._sup.thrust_cap_acc_m_s2 * self._mass  # inf but in a landing's spool-down on the ground
        if thrust > cap_N:
            thrust = cap_N
        if thrust < 0.0:
            thrust = 0.0
        self._cmd_az.append(thrust / self._mass * est.R_wb[2][2] - self._gains.g_m_s2)
        return RateThrustCommand(w, thrust, arm, grip), out, ref

    def _start_takeoff(self, traj: Trajectory, altitude_m: float, speed_m_s: float, yaw_rad: float,
                       now: float) -> None:
        self._set_traj(traj, "takeoff", now)
        self._liftoff = (altitude_m, speed_m_s, yaw_rad)
        self._liftoff_at = None
        self._liftoff_t0 = now

    def _check_liftoff(self, now: float, dt: float, com_p: Vec3, com_v: Vec3, ref: Setpoint) -> Setpoint:
        """A take-off before its lift-off: the CoM still within ``safety.touchdown_height_m`` of its height at
        arming. ArduCopter SITL holds the vehicle there for 1-2 s (its 2 s arming delay, the spool-up, then its
        ground contact: pinned while an upward velocity builds, released at ~1.2 m/s; docs/simulator.md
        §Take-off), its mocap (SIM_STATE, smoothed) showing a slow creep up the band. There the reference may lead
        the CoM by ``LIFTOFF_LAG_M`` at most (the take-off's clock waits). The lift-off: the CoM out of the band, or
        rising faster than ``LIFTOFF_RELEASE_M_S`` in it; then ``_on_liftoff`` when the reference ran ahead, the
        integral wound up on the ground or the vehicle outruns the plan, else nothing (a vehicle that lifted off at
        once, on its plan). For ``LIFTOFF_REPLAN_S`` after the lift-off the climb is planned again from the CoM's
        state whenever it rises faster than planned (a mocap that shows the release late)."""
        traj = self._traj
        if traj is None:
            return ref
        if self._liftoff_at is not None:
            since = now - self._liftoff_at  # (since the lift-off or the last jump that re-planned it)
            t0 = self._seed_t0
            if t0 is not None and t0 <= now <= t0 + LIFTOFF_SEED_WINDOW_S:
                self._seed_samples.append((now, com_v[2], self._cmd_az[0]))
            if t0 is None and since > LIFTOFF_REPLAN_S:
                self._liftoff = self._liftoff_at = None
                return ref
            if t0 is not None and now > t0 + LIFTOFF_SEED_WINDOW_S:
                self._seed_from_samples()
                if self._seed_dz is not None:  # planned again from here: no tracking error for the new delta-hat
                    ref = self._plan_climb(now, com_p, com_v)  # to fight (the vehicle overran the old plan)
                self._liftoff = self._liftoff_at = self._seed_t0 = None
                return ref
            if since > LIFTOFF_REPLAN_S:
                return ref
            jump = dt > 0.0 and com_v[2] - self._liftoff_vz > LIFTOFF_JUMP_M_S2 * dt
            self._liftoff_vz = com_v[2]
            if jump and com_v[2] > ref.v_m_s[2] + LIFTOFF_OUTRUN_M_S:
                self._liftoff_creep = True  # (the integral: not this tick's transient)
                self._liftoff_at, self._seed_samples = now, []
                return self._plan_climb(now, com_p, com_v)
            return ref
        h = com_p[2] - self._sup.ground_z_m
        released = h > LIFTOFF_CREEP_M and com_v[2] > LIFTOFF_RELEASE_M_S
        if h <= self._s.safety.touchdown_height_m and not released:
            if ref.p_m[2] - com_p[2] > LIFTOFF_LAG_M and dt > 0.0:
                self._traj_t0 += dt  # hold the climb's clock: no running ahead while it cannot follow
                ref = traj.sample(now - self._traj_t0)
            if now - self._liftoff_t0 < LIFTOFF_FREEZE_S:
                self._liftoff_creep = True  # no winding up against motors not yet running or a vehicle pinned
            if h > LIFTOFF_CREEP_M and com_v[2] > LIFTOFF_CREEP_M_S:
                # rising through the band (SITL: on its landing gear): what it has lifts it, so no more winding up
                # (the thrust it would fly off with once clear of the ground); back to 0 what the spool-up wound
                self._liftoff_creep = True
                if self._ctrl.delta_hat[2] < 0.0:
                    dh = self._ctrl.delta_hat
                    self._ctrl.reset_integral((dh[0], dh[1], 0.0))
            return ref
        if (ref.p_m[2] - com_p[2] > LIFTOFF_LEAD_M or self._ctrl.delta_hat[2] < -LIFTOFF_WOUND_M_S2
                or com_v[2] > ref.v_m_s[2] + LIFTOFF_OUTRUN_M_S):
            return self._on_liftoff(now, com_p, com_v)
        self._liftoff = None
        return ref

    def _on_liftoff(self, now: float, com_p: Vec3, com_v: Vec3) -> Setpoint:
        """The vehicle left the ground (``_check_liftoff``) late during a take-off (issue 14 problem 5), while the
        reference waited and the integral wound up (before: delta-hat z to -1.3 m/s^2, the reference 0.48 m ahead:
        0.7-0.9 m overshoot of a 1 m take-off). SITL releases it at ~1.2 m/s (its ground contact), far faster than
        the take-off's own climb. So the integral's z is reset and the climb planned again from the CoM's height
        and vertical velocity to rest at the altitude (``_plan_climb``): the reference brakes the vehicle from its
        release speed instead of starting from rest below it. Returns the new reference."""
        assert self._liftoff is not None
        late_s = now - self._traj_t0
        dh = self._ctrl.delta_hat
        self._ctrl.reset_integral((dh[0], dh[1], 0.0))
        self._liftoff_at = now
        self._liftoff_vz = com_v[2]
        self._seed_samples, self._seed_t0 = [], None
        self._liftoff_creep = True
        self._event(EventLevel.INFO, f"lift-off {late_s:.2f} s after the take-off started at {com_v[2]:.2f} m/s: "
                    f"climb planned again from z {com_p[2]:.2f} m, integral z {dh[2]:+.2f} m/s^2 (wound up on the "
                    "ground) reset")
        return self._plan_climb(now, com_p, com_v)

    def _seed_from_samples(self) -> None:
        """The seed's window is over: delta-hat z is to become the vertical acceleration the commanded thrust does
        not explain (a_meas - a_cmd, as a thrust scale error at hover: d g / (a_cmd + g)), if the vehicle stayed
        slow (|v_z| < ``LIFTOFF_FAST_M_S``: little drag) and that differs from delta-hat by more than 0.2 m/s^2."""
        smp, self._seed_samples = self._seed_samples, []
        if len(smp) < 5 or smp[-1][0] - smp[0][0] < 0.5 * LIFTOFF_SEED_WINDOW_S:
            return
        if max(abs(v) for _, v, _ in smp) >= LIFTOFF_FAST_M_S:
            return  # still fast: drag would pass for a thrust error
        a_meas = (smp[-1][1] - smp[0][1]) / (smp[-1][0] - smp[0][0])
        a_cmd = sum(c for _, _, c in smp) / len(smp)
        g = self._gains.g_m_s2
        if a_cmd + g < 0.3 * g:
            return  # too little thrust to tell a scale error
        dz = (a_meas - a_cmd) * g / (a_cmd + g)
        if not (math.isfinite(dz) and abs(dz) <= LIFTOFF_SEED_MAX_M_S2):
            return  # not a thrust model's error: left to the integral
        if abs(dz - self._ctrl.delta_hat[2]) > 0.2:
            self._seed_dz = dz
            self._event(EventLevel.INFO, f"after the lift-off: vertical acceleration {a_meas:+.2f} m/s^2 against "
                        f"{a_cmd:+.2f} commanded: integral z brought to {dz:+.2f} m/s^2 (the thrust model's error)")

    def _ramp_seed(self, dt: float) -> None:
        """Move delta-hat z towards ``_seed_dz`` by LIFTOFF_SEED_RATE x dt (no step in the thrust)."""
        target = self._seed_dz
        if target is None:
            return
        dh = self._ctrl.delta_hat
        step = LIFTOFF_SEED_RATE * dt
        if abs(target - dh[2]) <= step:
            self._seed_dz = None
            z = target
        else:
            z = dh[2] + (step if target > dh[2] else -step)
        self._ctrl.reset_integral((dh[0], dh[1], z))

    def _plan_climb(self, now: float, com_p: Vec3, com_v: Vec3) -> Setpoint:
        """The take-off's climb after a late lift-off, from the CoM's height moving at its vertical velocity v0:
        first a ``Brake`` to rest (no reversal) after the distance 0.75 v0^2 / ``LIFTOFF_BRAKE_M_S2`` (peak
        deceleration that), then a minimum-jerk climb to the altitude at ``LIFTOFF_CLIMB_M_S`` peak, then hold.
        The slow last part is where the integral learns the thrust model's error in the air (SITL: MOT_THST_HOVER
        0.39 against a real 0.356, ~13 % more thrust than the station asks for; the fast release leaves no time
        for it before). Where that stop would come within ``LIFTOFF_APPROACH_M`` of the altitude the brake goes to
        the altitude itself. A lift-off slower than ``LIFTOFF_FAST_M_S`` climbs to the altitude at the take-off's
        own pace (a ``Brake`` from v0 at minimum-jerk pace).
        Returns the first setpoint."""
        assert self._liftoff is not None
        altitude_m, speed_m_s, yaw = self._liftoff
        x, y, z = com_p
        vz = com_v[2]
        top = (x, y, altitude_m)
        legs: list[Trajectory] = []
        if vz > LIFTOFF_FAST_M_S:
            stop_z = z + 0.75 * vz * vz / LIFTOFF_BRAKE_M_S2
            if stop_z > altitude_m - LIFTOFF_APPROACH_M:  # harder, up to LIFTOFF_BRAKE_MAX_M_S2, to stop below it
                stop_z = max(altitude_m - LIFTOFF_APPROACH_M, z + 0.75 * vz * vz / LIFTOFF_BRAKE_MAX_M_S2)
            if stop_z > altitude_m:  # (else as low as that allows: the rest, however short, slowly)
                stop_z = altitude_m
            stop = (x, y, stop_z)
            # (at least the time braking at LIFTOFF_BRAKE_MAX_M_S2 peak takes: also where the altitude is below z)
            legs.append(Brake(com_p, (0.0, 0.0, vz), stop,
                              max(0.3, 1.5 * vz / LIFTOFF_BRAKE_MAX_M_S2, 2.0 * (stop_z - z) / vz), yaw))
            self._seed_t0 = now + legs[0].duration_s  # (seeded once the brake is over)
            if altitude_m - stop_z > 0.01:
                legs.append(MinJerk.with_speed(stop, top, LIFTOFF_CLIMB_M_S, min_move_s=0.5, yaw_start_rad=yaw,
                                               yaw_end_rad=yaw))
        else:  # an ordinary lift-off (or the re-plan once seeded): the take-off's own pace from here, >= 1 s (the
            # vehicle may be past the altitude, moving away: a 0.3 s plan back asked 0.4 g then 1.5 g on SITL)
            slow = Brake.to_rest(com_p, (0.0, 0.0, vz), top, speed_m_s, yaw)
            legs.append(slow if slow.move_s >= LIFTOFF_PLAN_MIN_S else
                        Brake(com_p, (0.0, 0.0, vz), top, LIFTOFF_PLAN_MIN_S, yaw))
            self._seed_t0 = None
        legs.append(Hold(top, yaw, math.inf))
        self._set_traj(tr.Sequence(tuple(legs)), "takeoff", now)
        return legs[0].sample(0.0)

    def _safe_command(self) -> RateThrustCommand | None:
        """One tick's fallback after an exception: keep the attitude (zero rates), hover thrust."""
        if self._sup.mode in (ControlMode.OFF, ControlMode.GROUND):
            return RateThrustCommand((0.0, 0.0, 0.0), 0.0) if self._link_status.connected else None
        return RateThrustCommand((0.0, 0.0, 0.0), self._mass * self._gains.g_m_s2)

    # ------------------------------------------------------------------ snapshot
    def _vehicle_texts(self, ls: LinkStatus) -> None:
        """The vehicle's new STATUSTEXTs as events, at their severity (EMERGENCY..ERROR: error, WARNING: warning,
        else info), in order. More new ones than the link keeps (``link.statustext_max``) since the last snapshot:
        one warning says how many were not shown. A link that restarted its count shows what it keeps."""
        texts, total = ls.statustext, ls.statustext_total
        new = total - self._seen_statustext
        if new < 0:
            new = total
        if new > len(texts):
            self._event(EventLevel.WARNING, f"vehicle: {new - len(texts)} earlier messages not shown (more than "
                                            f"{len(texts)} arrived at once)")
            new = len(texts)
        for txt in texts[len(texts) - new:]:
            self._event(_STATUSTEXT_LEVELS.get(txt.partition(":")[0], EventLevel.INFO), f"vehicle: {txt}")
        self._seen_statustext = total

    def _publish(self, now: float, est: VehicleEstimate | None, com_p: Vec3 | None, com_v: Vec3 | None,
                 record: bool = True) -> None:
        self._seq += 1
        self._drain_sup_events()
        ls = self._link_status
        if ls.statustext_total != self._seen_statustext:
            self._vehicle_texts(ls)
        vehicle = None
        com = None
        p_eef = None
        if est is not None:
            vehicle = VehicleView(est.t_s, self._mocap_age(now), est.p_m, est.v_m_s, est.q_wxyz,
                                  est.omega_b_rad_s, euler_zyx_from_R(est.R_wb))
            if com_p is not None and com_v is not None:
                com = FlightState(com_p, com_v, est.R_wb)
            if self._model.arm is not None:
                with contextlib.suppress(Exception):
                    p_eef = end_effector_from_vehicle(est.p_m, est.v_m_s, est.R_wb, est.omega_rad_s, self._model)[0]
        traj = self._traj
        tv = (TrajectoryView(self._traj_name, now - self._traj_t0, traj.duration_s, self._traj_amax,
                             self._path_preview(traj, now - self._traj_t0), self._traj_motion_s)
              if traj is not None else TrajectoryView())
        snap = Snapshot(
            seq=self._seq, t_s=now, supervisor=self._sup.view, vehicle=vehicle, com=com, p_eef_m=p_eef,
            reference=self._last_ref, control=self._last_out, command=self._last_cmd, m_total_kg=self._mass,
            controller=self._ctrl_cfg, gains=self._gains,
            manipulator=self._manipulator_view(), trajectory=tv,
            link=ls, mocap=self._mocap.stats(), mocap_source=self._mocap.name, vehicle_body_id=self._body_id,
            loop=self._loop_stats(), recorder=self._recorder.status() if self._recorder else RecorderStatus(),
            events=self._events_tuple(), task=self._task.view(), bodies=self._body_views(now), model=self._model)
        self._snapshot = snap  # the one atomic swap readers see
        if self._recorder is not None and record:
            self._recorder.push(snap)
        if self.on_tick is not None and record:
            self.on_tick(snap)

    def _manipulator_view(self) -> ManipulatorView:
        mv = self._manip_view
        if (mv.arm_angle_rad, mv.gripper_closed, mv.m_load_kg) != (self._arm_angle, self._gripper_closed, self._m_load):
            mv = self._manip_view = ManipulatorView(self._arm_angle, self._gripper_closed, self._m_load)
        return mv

    def _path_preview(self, traj: Trajectory, t_s: float) -> PathPreview:
        """The path ahead (``PathPreview``): resampled only when the trajectory changes or the window runs short."""
        pv = self._preview
        if traj is self._preview_traj and t_s < pv.t0_s + PREVIEW_REFRESH_S:
            return pv
        t0 = max(0.0, t_s)
        t_end = t0 + PREVIEW_SPAN_S
        if math.isfinite(traj.duration_s):
            t_end = max(t0, min(t_end, traj.duration_s))
        n = int((t_end - t0) / pv.dt_s + 1e-9) + 1
        pts = tuple(traj.sample(t0 + i * pv.dt_s).p_m for i in range(n))
        self._preview, self._preview_traj = PathPreview(t0, pv.dt_s, pts), traj
        return self._preview

    def _body_views(self, now: float) -> tuple[BodyView, ...]:
        poses = self._other_poses
        if not poses:
            return ()
        ref_now = now if self._lockstep else time.monotonic()
        out = []
        for b in poses:
            name, role = self._body_names.get(b.body_id, (b.name, "other"))
            if role == "vehicle":  # another vehicle body configured (not the one in use)
                role = "other"
            t = b.t_mocap_s if self._lockstep else b.t_arrival_s
            out.append(BodyView(b.body_id, name, BodyRoleView(role), b.p_m, b.q_wxyz, b.tracked, max(0.0, ref_now - t)))
        return tuple(out)

    def _loop_stats(self) -> LoopStats:
        # rate/jitter are recomputed every 16 ticks (a sort of ~100 periods); the per-tick fields every time
        if self._ticks % 16 == 0 or self._stats_cache is None:
            self._stats_cache = self._rate_jitter()
        rate, j99 = self._stats_cache
        tus = self._tick_us
        return LoopStats(rate_hz=self._rate_hz, measured_rate_hz=rate, period_jitter_ms_p99=j99,
                         tick_us_last=tus[-1] if tus else 0.0, tick_us_max=self._tick_us_max,
                         tick_cpu_us_last=self._tick_cpu_us,
                         mocap_to_command_ms_last=self._latency_ms, ticks=self._ticks,
                         tick_errors=self._tick_errors, lockstep=self._lockstep)

    def _rate_jitter(self) -> tuple[float, float]:
        """(measured rate Hz, p99 |period - nominal| ms) over the last ~1 s; also refreshes the max tick time."""
        tus = self._tick_us
        self._tick_us_max = max(list(tus)[-100:]) if tus else 0.0
        per = self._periods
        n = len(per)
        if n >= 2:
            recent = list(per)[-min(n, max(2, int(self._rate_hz) or 100)):]
            mean = sum(recent) / len(recent)
            rate = 1.0 / mean if mean > 0 else 0.0
            nominal = self._period_s if self._period_s > 0 else mean
            jit = sorted(abs(p - nominal) for p in recent)
            j99 = jit[min(len(jit) - 1, int(0.99 * len(jit)))] * 1e3
        else:
            rate, j99 = 0.0, 0.0
        return rate, j99

    def _event(self, level: EventLevel, text: str) -> None:
        self._add_event(Event(self._clock.now_s(), level, text))
        (log.warning if level is not EventLevel.INFO else log.info)("%s", text)

    def _add_event(self, e: Event) -> None:
        """The log is append-only (readers, e.g. the dashboard's ``new_events``, rely on it) and in time order: an
        event stamped earlier than the newest (a supervisor event stamped with its tick's start, drained after an
        event the loop logged later in that tick) takes the newest's time: the difference is within one tick."""
        ev = self._events
        if ev and e.t_s < ev[-1].t_s:
            e = Event(ev[-1].t_s, e.level, e.text)
        ev.append(e)
        self._events_view = None  # the snapshot's tuple is rebuilt at the next publish

    def _events_tuple(self) -> tuple[Event, ...]:
        view = self._events_view
        if view is None:
            view = self._events_view = tuple(self._events)
        return view

    def _drain_sup_events(self) -> None:
        for e in self._sup.take_events():
            self._add_event(e)

    # ------------------------------------------------------------------ commands (loop thread)
    async def _handle(self, cmd: ca.Command) -> CommandOutcome:
        """Run one operator command on the loop thread (between ticks). Each kind has its own handler."""
        handler = self._handlers.get(type(cmd))
        if handler is None:
            return CommandOutcome(OutcomeStatus.INVALID, f"unknown command {type(cmd).__name__}", "command")
        result = handler(cmd, self._clock.now_s())
        outcome = await result if asyncio.iscoroutine(result) else result
        assert isinstance(outcome, CommandOutcome)
        return outcome

    async def _on_arm(self, cmd: ca.Arm, now: float) -> CommandOutcome:
        why = self._sup.request_arm()  # force skips the vehicle's pre-arm checks, never 'ready'
        if why is not None:
            return CommandOutcome(OutcomeStatus.REFUSED, why)
        why = await self._select_flight_mode()
        if why is not None:
            return CommandOutcome(OutcomeStatus.REFUSED, why)
        rep = await self._link.arm(force=cmd.force)
        if rep.result is not CommandResult.ACCEPTED:
            return _vehicle_refusal(rep)
        _, com_p, _ = self._com_estimate()
        self._ctrl.reset()
        self._sup.on_armed(self._clock.now_s(), com_p)
        return CommandOutcome(OutcomeStatus.OK, "armed, throttle held low")

    async def _select_flight_mode(self) -> str | None:
        """Before arming: the mode the command backend needs (``LinkConfig.required_mode``: RC override -> ACRO,
        SET_ATTITUDE_TARGET -> GUIDED_NOGPS), set if needed and confirmed from the vehicle's heartbeat.

        ArduCopter boots in STABILIZE, where RC-override rates would be read as angle sticks (a second attitude loop
        in series with ours). Returns None when the vehicle is in the mode, else why not (the arm is refused).
        """
        want = self._s.link.required_mode()
        if self._link.status().mode == want:
            return None
        rep = await self._link.set_mode(want)
        if rep.result is not CommandResult.ACCEPTED:
            detail = f": {rep.detail}" if rep.detail else ""
            return f"the vehicle did not accept mode {want} ({rep.result.value}{detail}); not arming"
        # the ACK is not the mode: wait for a heartbeat sent after it (ArduCopter sends 1 Hz), bounded twice:
        # 2.5 heartbeat periods of the loop's clock (sim time in lockstep) and 10 s of wall time
        loop = asyncio.get_running_loop()
        t_ack, wall_end = self._clock.now_s(), loop.time() + 10.0
        mode = self._link.status().mode
        while mode != want:
            st = self._link.status()
            mode, now = st.mode, self._clock.now_s()
            if mode == want:
                break
            if now - st.heartbeat_age_s > t_ack + 1e-6 or now > t_ack + 2.5 or loop.time() > wall_end:
                return f"the vehicle did not enter {want} (heartbeat says {mode}); not arming"
            await asyncio.sleep(0.02)
        self._event(EventLevel.INFO, f"vehicle in {want} for the {self._s.link.backend.value} backend")
        return None

    def _check_vehicle_mode(self) -> None:
        """While armed: warn once per change when the vehicle's mode is not the backend's (e.g. RC failsafe -> LAND)."""
        ls, want = self._link_status, self._required_mode
        if ls.mode == want or not ls.connected or self._sup.state not in _AIRBORNE:
            self._mode_warned = ""
            return
        if ls.mode != self._mode_warned:
            self._mode_warned = ls.mode
            self._event(EventLevel.WARNING, f"vehicle switched to {ls.mode}, not {want}: the "
                        f"{self._s.link.backend.value} commands are not flown as rates (vehicle failsafe?)")

    async def _on_disarm(self, cmd: ca.Disarm, now: float) -> CommandOutcome:
        why = self._sup.request_disarm(cmd.force)
        if why is not None:
            return CommandOutcome(OutcomeStatus.REFUSED, why)
        rep = await self._link.disarm(force=cmd.force)
        if rep.result is not CommandResult.ACCEPTED:
            return _vehicle_refusal(rep)
        self._sup.on_disarmed(self._clock.now_s(), "disarmed (operator)")
        self._traj = None
        return CommandOutcome(OutcomeStatus.OK, "disarmed")

    async def _on_set_mode(self, cmd: ca.SetMode, now: float) -> CommandOutcome:
        mode = cmd.mode.strip().upper()
        if not mode.isidentifier():
            return CommandOutcome(OutcomeStatus.INVALID, f"mode must be an ArduCopter mode name, got {cmd.mode!r}",
                                  "mode")
        if mode not in ARDUCOPTER_MODE_NAMES:  # invalid wherever the vehicle is (422), checked before "unsafe" (409)
            return CommandOutcome(OutcomeStatus.INVALID, f"unknown ArduCopter mode {cmd.mode!r}; known: "
                                  f"{', '.join(sorted(ARDUCOPTER_MODE_NAMES))}", "mode")
        if self._sup.state in (SupervisorState.FLYING, SupervisorState.LANDING) and mode != "ACRO" \
                and self._s.link.backend.value == "rc_override":
            return CommandOutcome(OutcomeStatus.REFUSED,
                                  f"leaving ACRO for {mode} in the air is unsafe with RC override; use land")
        rep = await self._link.set_mode(mode)
        if rep.result is not CommandResult.ACCEPTED:
            return _vehicle_refusal(rep)
        return CommandOutcome(OutcomeStatus.OK, f"mode {mode}")

    def _on_takeoff(self, cmd: ca.Takeoff, now: float) -> CommandOutcome:
        why = self._sup.request_takeoff()
        if why is not None:
            return CommandOutcome(OutcomeStatus.REFUSED, why)
        est, com_p, _ = self._com_estimate()
        if est is None or com_p is None:
            return CommandOutcome(OutcomeStatus.REFUSED, "no estimate")
        if cmd.altitude_m - com_p[2] < 0.2:
            return CommandOutcome(OutcomeStatus.INVALID,
                                  f"altitude_m {cmd.altitude_m} must be at least 0.2 m above the CoM "
                                  f"({com_p[2]:.2f} m)", "altitude_m")
        start = Setpoint(p_m=com_p, yaw_rad=euler_zyx_from_R(est.R_wb)[2])
        try:
            speed = min(cmd.speed_m_s, self._s.safety.max_speed_m_s)
            traj = takeoff(start, cmd.altitude_m, speed)
            self._check(traj)
        except (TrajectoryError, GainError) as exc:
            return CommandOutcome(OutcomeStatus.INVALID, str(exc), "altitude_m")
        self._ctrl.reset()
        self._start_takeoff(traj, cmd.altitude_m, speed, start.yaw_rad, now)
        self._sup.on_takeoff(now)
        return CommandOutcome(OutcomeStatus.OK, f"taking off to {cmd.altitude_m:.2f} m")

    def _on_land(self, cmd: ca.Land, now: float) -> CommandOutcome:
        why = self._sup.request_land()
        if why is not None:
            return CommandOutcome(OutcomeStatus.REFUSED, why)
        here = self._here(now)
        try:
            traj = self._landing(here, cmd.speed_m_s)
        except TrajectoryError as exc:
            return CommandOutcome(OutcomeStatus.INVALID, str(exc), "speed_m_s")
        self._set_traj(traj, "land", now)
        self._sup.on_land(now)
        self._task.cancel(now, "operator landing")  # the operator took over from the task
        self._drain_task_events()
        return CommandOutcome(OutcomeStatus.OK, "landing")

    def _on_fly_trajectory(self, cmd: ca.FlyTrajectory, now: float) -> CommandOutcome:
        why = self._sup.request_trajectory()
        if why is not None:
            return CommandOutcome(OutcomeStatus.REFUSED, why)
        try:
            traj = build(cmd.spec, self._here(now))
            self._check(traj)
        except (TrajectoryError, GainError) as exc:
            return CommandOutcome(OutcomeStatus.INVALID, str(exc), "trajectory")
        self._set_traj(traj, _SPEC_KINDS.get(type(cmd.spec), type(cmd.spec).__name__), now)
        self._task.cancel(now, "operator trajectory")  # the operator took over from the task
        self._drain_task_events()
        return CommandOutcome(OutcomeStatus.OK, f"{self._traj_name}: {length_text(traj)}, "
                              f"max |a*| {traj.max_accel_m_s2():.2f} m/s^2")

    def _on_set_controller(self, cmd: ca.SetGains | ca.SetControllerConfig, now: float) -> CommandOutcome:
        """Bounds and conditions (422); in the air: no part switched off, the margin (409), then a ramp and the
        watchdog (groundstation/gain_change.py)."""
        gains = cmd.gains if isinstance(cmd, ca.SetGains) else self._gains
        cfg = cmd.config if cmd.config is not None else self._ctrl_cfg
        a_max = self._traj.max_accel_m_s2() if self._traj is not None else 0.0
        d = self._governor.request(gains, cfg, self._sup.state in _AIRBORNE, a_max, now)
        if d.verdict is Verdict.INVALID:
            return CommandOutcome(OutcomeStatus.INVALID, d.message, d.field or "gains")
        if d.verdict is Verdict.REFUSED:
            return CommandOutcome(OutcomeStatus.REFUSED, d.message)
        dh = self._ctrl.delta_hat
        if d.verdict is Verdict.APPLY:
            self._fly_gains(self._governor.gains, self._governor.config)
            dh = self._ctrl.delta_hat
        return CommandOutcome(OutcomeStatus.OK, f"{d.message} (delta-hat kept: {dh[0]:.3f}, {dh[1]:.3f}, "
                              f"{dh[2]:.3f} m/s^2)")

    def _fly_gains(self, gains: FlightGains, cfg: ControllerConfig) -> None:
        """Fly ``gains``/``cfg`` from the next tick. In flight the integral carries the hover correction (battery
        sag, thrust model, load): the new controller starts from the old delta-hat [5.1.10], clipped to the new
        box, so nothing jumps."""
        if (gains, cfg) == (self._gains, self._ctrl_cfg):
            return
        new = FlightController(gains, cfg)  # its step compiled where numba is installed
        new.reset_integral(self._ctrl.delta_hat)
        self._gains, self._ctrl_cfg, self._ctrl = gains, cfg, new

    def _gain_switch(self, sw: GainSwitch | None) -> None:
        if sw is None:
            return
        self._fly_gains(sw.gains, sw.config)
        if sw.event is not None:
            self._event(EventLevel.WARNING if sw.warning else EventLevel.INFO, sw.event)

    def _on_reset_integral(self, cmd: ca.ResetIntegral, now: float) -> CommandOutcome:
        dh = self._ctrl.delta_hat
        big = max(abs(c) for c in dh)
        if self._sup.state in (SupervisorState.FLYING, SupervisorState.LANDING) and big > RESET_INTEGRAL_MAX_M_S2:
            return CommandOutcome(OutcomeStatus.REFUSED, f"delta-hat ({dh[0]:.2f}, {dh[1]:.2f}, {dh[2]:.2f}) m/s^2 "
                                  f"carries the hover correction; resetting it in flight (|delta-hat| > "
                                  f"{RESET_INTEGRAL_MAX_M_S2} m/s^2) would drop the vehicle; land first")
        self._ctrl.reset_integral((0.0, 0.0, 0.0))
        return CommandOutcome(OutcomeStatus.OK, "integral delta-hat reset to 0")

    def _on_set_robot_model(self, cmd: ca.SetRobotModel, now: float) -> CommandOutcome:
        """The CoM model [10.2.2] (mass, arm/bar, load, oblivious): validated (422), disarmed only (409)."""
        p = self._profile
        m_q = p.m_vehicle_kg if cmd.m_vehicle_kg is None else cmd.m_vehicle_kg
        load = self._m_load if cmd.m_load_kg is None else cmd.m_load_kg
        arm, bar = p.arm, p.bar
        if cmd.attachment is not None:
            arm = (self._s.vehicle.arm or ArmSettings()) if cmd.attachment is ca.Attachment.ARM else None
            bar = (self._s.vehicle.bar or BarSettings()) if cmd.attachment is ca.Attachment.BAR else None
        oblivious = p.oblivious if cmd.oblivious is None else cmd.oblivious
        if not (math.isfinite(m_q) and 0.1 <= m_q <= 20.0):
            return CommandOutcome(OutcomeStatus.INVALID, f"m_vehicle_kg must be within [0.1, 20] kg, got {m_q}",
                                  "m_vehicle_kg")
        if not (math.isfinite(load) and 0.0 <= load <= 2.0):
            return CommandOutcome(OutcomeStatus.INVALID, f"m_load_kg must be within [0, 2] kg, got {load}", "m_load_kg")
        profile = p.model_copy(update={"m_vehicle_kg": m_q, "arm": arm, "bar": bar, "oblivious": oblivious})
        model = profile.robot_model(self._arm_angle, load)
        try:
            validate_model(model)
        except ValueError as exc:
            return CommandOutcome(OutcomeStatus.INVALID, str(exc), "m_load_kg" if "load" in str(exc) else "attachment")
        if model != self._model and self._sup.state in (SupervisorState.ARMED, SupervisorState.FLYING,
                                                        SupervisorState.LANDING, SupervisorState.LANDED):
            # in the air the CoM estimate and the mass the controller uses would jump; armed on the ground the
            # touchdown check's reference height (the CoM at arming) would be off
            return CommandOutcome(OutcomeStatus.REFUSED, "the robot model can only change on the ground, disarmed "
                                  "(in flight the CoM estimate and the controller's mass would jump); the load "
                                  "alone: PUT /manipulator")
        self._profile, self._m_load, self._model = profile, load, model
        self._mass = total_mass(model)
        fitted = "arm" if arm is not None else ("bar" if bar is not None else "nothing")
        return CommandOutcome(OutcomeStatus.OK, f"model: m_q {m_q:.3f} kg, {fitted} attached, load {load:.3f} kg, "
                              f"{'CoM-oblivious' if oblivious else 'CoM-aware'}; total {self._mass:.3f} kg")

    async def _on_reconnect_link(self, cmd: ca.ReconnectLink, now: float) -> CommandOutcome:
        if self._sup.state in (SupervisorState.ARMED, SupervisorState.FLYING, SupervisorState.LANDING,
                               SupervisorState.LANDED):
            return CommandOutcome(OutcomeStatus.REFUSED, "cannot restart the link while armed: the vehicle "
                                  "would be left without commands")
        try:
            await self._link.stop()
            await self._link.start()
        except Exception as exc:  # the link stays down; its status shows it, the operator may retry
            log.exception("link restart failed")
            return CommandOutcome(OutcomeStatus.FAILED, f"link restart failed: {exc!r}")
        self._recheck_preflight()  # the parameters are read and checked again before arming is allowed
        return CommandOutcome(OutcomeStatus.OK, "link restarted; vehicle parameters being re-checked")

    def _on_set_manipulator(self, cmd: ca.SetManipulator, now: float) -> CommandOutcome:
        angle = self._arm_angle if cmd.arm_angle_rad is None else cmd.arm_angle_rad
        load = self._m_load if cmd.m_load_kg is None else cmd.m_load_kg
        if not (math.isfinite(angle) and 0.0 <= angle <= math.pi):
            return CommandOutcome(OutcomeStatus.INVALID, f"arm_angle_rad must be within [0, pi], got {angle}",
                                  "arm_angle_rad")
        if not (math.isfinite(load) and 0.0 <= load <= 2.0):
            return CommandOutcome(OutcomeStatus.INVALID, f"m_load_kg must be within [0, 2] kg, got {load}", "m_load_kg")
        model = self._profile.robot_model(angle, load)
        try:
            validate_model(model)
        except ValueError as exc:
            return CommandOutcome(OutcomeStatus.INVALID, str(exc), "m_load_kg")
        self._arm_angle, self._m_load, self._model = angle, load, model
        self._mass = total_mass(model)
        if cmd.gripper_closed is not None:
            self._gripper_closed = cmd.gripper_closed
        grip = "closed" if self._gripper_closed else "open"
        return CommandOutcome(OutcomeStatus.OK, f"arm {angle:.3f} rad, gripper {grip}, mass {self._mass:.3f} kg")

    def _on_set_mocap_body(self, cmd: ca.SetMocapBody, now: float) -> CommandOutcome:
        if self._sup.state in (SupervisorState.ARMED, SupervisorState.FLYING, SupervisorState.LANDING,
                               SupervisorState.LANDED):
            return CommandOutcome(OutcomeStatus.REFUSED, "cannot change the vehicle body while armed")
        if not 0 <= cmd.vehicle_body_id <= 65535:
            return CommandOutcome(OutcomeStatus.INVALID, "vehicle_body_id must be within [0, 65535]", "vehicle_body_id")
        self._body_id = cmd.vehicle_body_id
        self._est = None
        self._last_pose_t_s = -math.inf
        self._estimator.reset()
        return CommandOutcome(OutcomeStatus.OK, f"vehicle body id {cmd.vehicle_body_id}")

    async def _on_set_mocap_source(self, cmd: ca.SetMocapSource, now: float) -> CommandOutcome:
        if self._sup.state in _ARMED_STATES:
            return CommandOutcome(OutcomeStatus.REFUSED, "cannot switch the mocap source while armed: the estimate "
                                  "would restart in flight; land and disarm first")
        if self._mocap_factory is None:
            return CommandOutcome(OutcomeStatus.REFUSED, "this runtime cannot build mocap sources (no factory)")
        try:
            cfg = MocapConfig.model_validate({**self._mocap_cfg.model_dump(), "kind": cmd.kind,
                                              "address": cmd.address})
            new = self._mocap_factory(cfg)
        except (ValidationError, ValueError) as exc:
            field = "kind" if "kind" in str(exc) else "address"
            return CommandOutcome(OutcomeStatus.INVALID, f"mocap {field}: {exc}", field)
        old = self._mocap
        with contextlib.suppress(Exception):
            await old.stop()
        await _settle()  # a closed datagram transport releases its socket on a later loop iteration
        try:
            await new.start(self._on_frame)
        except Exception as exc:  # port taken, unknown host, SDK missing: back to the old source
            with contextlib.suppress(Exception):
                await new.stop()
            await _settle()
            try:
                await old.start(self._on_frame)
            except Exception as exc_old:
                log.exception("mocap: the previous source did not restart")
                self._event(EventLevel.ERROR, f"mocap: {old.name} did not restart either: {exc_old!r}")
            return CommandOutcome(OutcomeStatus.REFUSED, f"cannot start mocap {cfg.kind.value} at {cfg.address!r}: "
                                  f"{exc!r}; kept {old.name} at {self._mocap_cfg.address!r}")
        self._mocap, self._mocap_cfg = new, cfg
        self._est = None  # a new source: its poses are not differenced against the old one's
        self._last_pose_t_s = -math.inf
        self._estimator.reset()
        self._pose_guard.reset()
        return CommandOutcome(OutcomeStatus.OK, f"mocap source {cfg.kind.value} at {cfg.address}")

    def _on_recorder_start(self, cmd: ca.RecorderStart, now: float) -> CommandOutcome:
        if self._recorder is None:
            return CommandOutcome(OutcomeStatus.REFUSED, "no recorder configured")
        if self._recorder.status().recording:
            return CommandOutcome(OutcomeStatus.REFUSED, "already recording")
        try:
            path = self._recorder.start(cmd.name)
        except (OSError, ValueError) as exc:
            status = OutcomeStatus.INVALID if isinstance(exc, ValueError) else OutcomeStatus.FAILED
            return CommandOutcome(status, str(exc), "name")
        return CommandOutcome(OutcomeStatus.OK, path)

    def _on_task(self, cmd: ca.StartTask | ca.PauseTask | ca.ResumeTask | ca.AbortTask, now: float) -> CommandOutcome:
        return self._handle_task(cmd, now)

    def _on_recorder_stop(self, cmd: ca.RecorderStop, now: float) -> CommandOutcome:
        if self._recorder is None or not self._recorder.status().recording:
            return CommandOutcome(OutcomeStatus.REFUSED, "not recording")
        return CommandOutcome(OutcomeStatus.OK, self._recorder.stop())

    # ------------------------------------------------------------------ tasks (docs/runtime.md §Tasks)
    def _handle_task(self, cmd: ca.StartTask | ca.PauseTask | ca.ResumeTask | ca.AbortTask,
                     now: float) -> CommandOutcome:
        run = self._task
        if isinstance(cmd, ca.StartTask):
            if run.active:
                return CommandOutcome(OutcomeStatus.REFUSED, f"task {run.view().name} is {run.view().status}; "
                                      "abort it first")
            ctx = TaskContext(self._fence, self._model, self._sup.ground_z_m, self._bodies, self._sup.state)
            try:
                task = self.tasks.create(cmd.name, dict(cmd.params), ctx)
            except TaskParamError as exc:
                return CommandOutcome(OutcomeStatus.INVALID, str(exc), exc.field)
            except TaskRefused as exc:
                return CommandOutcome(OutcomeStatus.REFUSED, str(exc))
            run.start(task, now)
            self._drain_task_events()
            return CommandOutcome(OutcomeStatus.OK, f"task {cmd.name} started")
        why = run.pause(now) if isinstance(cmd, ca.PauseTask) else (
            run.resume(now) if isinstance(cmd, ca.ResumeTask) else run.abort(now))
        self._drain_task_events()
        if why is not None:
            return CommandOutcome(OutcomeStatus.REFUSED, why)
        return CommandOutcome(OutcomeStatus.OK, run.view().status)

    def _step_task(self, now: float, est: VehicleEstimate | None, com_p: Vec3 | None) -> None:
        """Step the active task (before the reference is sampled) and apply what it asks for."""
        run, sup = self._task, self._sup.view
        if sup.failsafe.value != "none":
            run.cancel(now, f"failsafe {sup.failsafe.value}: {sup.failsafe_reason}")
            self._drain_task_events()
            return
        p_eef = None
        if est is not None and self._model.arm is not None:
            p_eef = end_effector_from_vehicle(est.p_m, est.v_m_s, est.R_wb, est.omega_rad_s, self._model)[0]
        traj = self._traj
        inp = TaskInputs(
            t_s=now, state=self._sup.state, com_p_m=com_p, p_eef_m=p_eef,
            yaw_rad=euler_zyx_from_R(est.R_wb)[2] if est is not None else 0.0,
            reference_done=traj is not None and now - self._traj_t0 >= traj.duration_s,
            reference_p_m=self._here(now).p_m if traj is not None else None, model=self._model,
            bodies=self._bodies, ground_z_m=self._sup.ground_z_m)
        try:
            out = run.step(inp)
            self._apply_task_outputs(out, now)
        except (TrajectoryError, GainError, ValueError) as exc:
            run.cancel(now, f"task request refused: {exc}")
            if self._sup.state is SupervisorState.FLYING:
                self._event(EventLevel.ERROR, f"task ended: {exc}; holding")
                self._set_traj(Hold(self._here(now).p_m, self._here(now).yaw_rad), "hold", now)
            else:  # landing (or on the ground): a hold here would stop the landing in the air
                self._event(EventLevel.ERROR, f"task ended: {exc}; {self._sup.state.value} continues")
        self._drain_task_events()

    def _apply_task_outputs(self, out: TaskOutputs, now: float) -> None:
        if out.arm_angle_rad is not None or out.m_load_kg is not None or out.gripper_closed is not None:
            angle = self._arm_angle if out.arm_angle_rad is None else out.arm_angle_rad
            load = self._m_load if out.m_load_kg is None else out.m_load_kg
            model = self._profile.robot_model(angle, load)
            validate_model(model)  # ComModelError (ValueError): the task is ended
            self._arm_angle, self._m_load, self._model = angle, load, model
            self._mass = total_mass(model)  # [10.2.4]; the CoM [10.2.2] follows from self._model
            if out.gripper_closed is not None:
                self._gripper_closed = out.gripper_closed
        if out.takeoff_altitude_m is not None:
            why = self._sup.request_takeoff()
            est, com_p, _ = self._com_estimate()
            if why is not None or est is None or com_p is None:
                raise ValueError(f"take-off refused: {why or 'no estimate'}")
            start = Setpoint(p_m=com_p, yaw_rad=euler_zyx_from_R(est.R_wb)[2])
            speed = min(0.5, self._s.safety.max_speed_m_s)
            traj = takeoff(start, out.takeoff_altitude_m, speed)
            self._check(traj)
            self._ctrl.reset()
            self._start_takeoff(traj, out.takeoff_altitude_m, speed, start.yaw_rad, now)
            self._sup.on_takeoff(now)
        if out.trajectory is not None:
            why = self._sup.request_trajectory()  # the operator's rule: flying (a landing's reference is its own)
            if why is not None:
                raise ValueError(f"trajectory refused: {why}")
            req = out.trajectory
            traj = cast(Trajectory, req) if hasattr(req, "sample") else build(req, self._here(now))
            self._check(traj)
            self._set_traj(traj, f"task:{self._task.view().name}", now)
        if out.land:
            why = self._sup.request_land()
            if why is not None:
                raise ValueError(f"landing refused: {why}")
            self._set_traj(self._landing(self._here(now)), "land", now)
            self._sup.on_land(now)

    def _drain_task_events(self) -> None:
        for t, text in self._task.take_new_events():
            self._add_event(Event(t, EventLevel.INFO, f"task: {text}"))

    def _check(self, traj: Trajectory) -> None:
        """Geofence and (4.2.36) refusals (TrajectoryError / GainError)."""
        check_trajectory(traj, self._fence, math.inf)
        check_reference(self._gains, self._ctrl_cfg, traj.max_accel_m_s2())
        target = self._governor.target  # a gain ramp in progress: its end must allow the trajectory too
        if target is not None:
            check_reference(target[0], target[1], traj.max_accel_m_s2())


__all__ = ["ControlLoop", "LockstepClock", "MonotonicClock", "RecorderLike"]
