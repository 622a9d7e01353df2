"""The immutable ``Snapshot`` the control loop publishes every tick (docs/runtime.md §Concurrency).

The loop builds one ``Snapshot`` per tick and swaps a single reference (atomic in CPython); REST
handlers, the telemetry websocket and the dashboard only ever *read* the latest one through a
``SnapshotSource``. Nothing here is mutable; every field has its unit and frame in its name
(docs/conventions.md). ``None`` means "not available yet" (no mocap, no reference, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol

from controllers.types import ControllerConfig, ControlOutput, FlightGains, FlightState, RobotModel, Setpoint, Vec3
from groundstation.interfaces import LinkStatus, RateThrustCommand
from groundstation.messages import MocapStats


class SupervisorState(StrEnum):
    """Safety supervisor states (docs/runtime.md §Supervisor)."""

    DISCONNECTED = "disconnected"  # no vehicle heartbeat
    CONNECTED = "connected"  # link up, but mocap stale or preflight failing
    READY = "ready"  # fresh mocap, live link, preflight ok: arming allowed
    ARMED = "armed"  # motors armed, throttle held low, on the ground
    FLYING = "flying"  # following a reference
    LANDING = "landing"  # descending to the ground (commanded or failsafe)
    LANDED = "landed"  # touched down, still armed (disarm follows)


class Failsafe(StrEnum):
    """Active failsafe (``NONE``: nominal)."""

    NONE = "none"
    MOCAP_LOST = "mocap_lost"  # no fresh tracked pose for longer than the mocap timeout
    LINK_LOST = "link_lost"  # no vehicle heartbeat for longer than the link timeout
    GEOFENCE = "geofence"  # estimated CoM outside the fence box
    CONTROLLER_ERROR = "controller_error"  # NaN / exception in a tick
    OPERATOR = "operator"  # shutdown / Ctrl-C landing
    VEHICLE_STATE = "vehicle_state"  # the autopilot's confirmed reports contradict the flight (disarmed in the air)


class EventLevel(StrEnum):
    INFO = "info"
    WARNING = "warning"
    ERROR = "error"


@dataclass(frozen=True, slots=True)
class Event:
    """One operator-visible event (state change, failsafe, refused command, STATUSTEXT...)."""

    t_s: float  # loop clock, s
    level: EventLevel
    text: str


@dataclass(frozen=True, slots=True)
class SupervisorView:
    state: SupervisorState = SupervisorState.DISCONNECTED
    reason: str = "no vehicle heartbeat yet"  # why the supervisor is in this state
    failsafe: Failsafe = Failsafe.NONE
    failsafe_reason: str = ""
    entered_t_s: float = 0.0  # loop clock (the snapshot's t_s clock) when the state was entered, s; the time in
    #                           the state is ``Snapshot.t_s - entered_t_s`` (was ``since_s``, a time stamp)
    preflight_ok: bool = False
    preflight_problems: tuple[str, ...] = ()
    grounded: bool = False  # 'flying' but standing on the ground (e.g. sank onto it): see Supervisor._check_grounded


@dataclass(frozen=True, slots=True)
class VehicleView:
    """Estimated vehicle (the mocap rigid body), world ENU / body FLU."""

    t_mocap_s: float  # capture time of the pose used, mocap clock, s
    age_s: float  # loop clock - arrival of that pose, s
    p_m: Vec3  # vehicle body origin, world ENU, m
    v_m_s: Vec3  # world ENU, m/s
    q_wxyz: tuple[float, float, float, float]  # body FLU -> world ENU
    omega_b_rad_s: Vec3  # body FLU rates, rad/s
    rpy_rad: Vec3  # ZYX Euler (roll phi, pitch theta, yaw psi) [C.0.5-C.0.7], rad


@dataclass(frozen=True, slots=True)
class ManipulatorView:
    arm_angle_rad: float = math.pi / 2.0  # commanded gamma (0 forward, pi/2 down, pi back)
    gripper_closed: bool = False  # commanded
    m_load_kg: float = 0.0  # grasped load the CoM model assumes, kg


@dataclass(frozen=True, slots=True)
class PathPreview:
    """The active trajectory's reference p*(t) sampled every ``dt_s`` from trajectory time ``t0_s`` (world ENU).

    The loop samples ``PREVIEW_SPAN_S`` ahead when the trajectory changes and again once the trajectory time
    has moved ``PREVIEW_REFRESH_S`` past ``t0_s``, so a reader always finds at least the next 10 s (fewer
    only where the trajectory ends) without the loop sampling every tick.
    """

    t0_s: float = 0.0  # trajectory time of points_m[0], s
    dt_s: float = 0.2  # sample spacing, s (5 Hz)
    points_m: tuple[Vec3, ...] = ()  # p*(t0 + i dt), world ENU, m; ends at the trajectory's end

    def window(self, t_s: float, horizon_s: float) -> tuple[Vec3, ...]:
        """The samples with trajectory time in [t_s, t_s + horizon_s] (empty when none is)."""
        if not self.points_m or not (self.dt_s > 0.0):
            return ()
        i0 = max(0, math.floor((t_s - self.t0_s) / self.dt_s))
        i1 = min(len(self.points_m), math.floor((t_s + horizon_s - self.t0_s) / self.dt_s) + 1)
        return self.points_m[i0:i1] if i1 > i0 else ()


PREVIEW_SPAN_S = 20.0  # sampled ahead of t0, s
PREVIEW_REFRESH_S = 10.0  # resampled once the trajectory time passes t0 + this, s


@dataclass(frozen=True, slots=True)
class TrajectoryView:
    name: str = "none"  # kind of the active trajectory ("hold", "goto", "circle", "sequence", ...)
    t_s: float = 0.0  # time into it, s
    duration_s: float = 0.0  # inf: endless
    max_accel_m_s2: float = 0.0
    preview: PathPreview = field(default_factory=PathPreview)  # the reference path ahead
    motion_s: float = 0.0  # time it moves before it only holds (= duration_s when finite; thesis_sequence: its
    #                        legs before the final endless hold; inf: never settles), s


class BodyRoleView(StrEnum):
    LOAD = "load"
    TARGET = "target"
    OTHER = "other"  # tracked by the mocap system but not in settings.mocap.bodies


@dataclass(frozen=True, slots=True)
class BodyView:
    """A non-vehicle mocap body (a load, a target) as of the latest frame, world ENU / body FLU."""

    body_id: int
    name: str
    role: BodyRoleView
    p_m: Vec3  # NaN when not tracked
    q_wxyz: tuple[float, float, float, float]  # body -> world ENU; NaN when not tracked
    tracked: bool
    age_s: float  # loop clock - the frame's arrival (capture time in lockstep), s


@dataclass(frozen=True, slots=True)
class LoopStats:
    rate_hz: float = 0.0  # configured tick rate (0: every mocap frame)
    measured_rate_hz: float = 0.0  # over the last ~1 s of ticks
    period_jitter_ms_p99: float = 0.0  # |period - nominal|, p99 over the last ~1 s (real clock)
    tick_us_last: float = 0.0  # compute time of the last tick (estimate, when frame-driven, to command sent), us
    tick_us_max: float = 0.0  # over the last ~1 s
    tick_cpu_us_last: float = 0.0  # the same span in the loop thread's CPU time (time.thread_time), us: without
    #                                the time other processes / threads held the CPU or the GIL
    mocap_to_command_ms_last: float = float("nan")  # arrival of the pose used -> command sent (real clock), ms
    ticks: int = 0
    tick_errors: int = 0  # exceptions caught in ticks (each became a failsafe)
    lockstep: bool = False


@dataclass(frozen=True, slots=True)
class RecorderStatus:
    recording: bool = False
    path: str = ""  # current (or last) file
    rows: int = 0
    dropped_rows: int = 0  # rows lost because the writer fell behind (bounded queue full)
    error: str = ""  # e.g. disk full: recording stopped, flight continues
    tlog_frames: int = 0  # MAVLink frames written to the recording's .tlog (both directions)
    tlog_dropped: int = 0  # frames lost (the tlog writer's bounded queue was full)
    mcap_rows: int = 0  # rows written to the recording's .mcap (the CSV's rows)
    logs_error: str = ""  # the .tlog / .mcap writer stopped (e.g. disk full); the CSV goes on


@dataclass(frozen=True, slots=True)
class TaskView:
    """The active (or last) task of ``groundstation.tasks`` (docs/runtime.md §Tasks)."""

    name: str = ""  # "" : no task has run
    status: str = "idle"  # idle / running / paused / aborting / succeeded / failed / aborted
    phase: str = ""  # the state machine's phase, e.g. "descend_pick"
    progress: float = 0.0  # 0..1
    paused: bool = False  # paused by the operator, or the task is waiting (e.g. descent held: error too large)
    pause_reason: str = ""
    result: str = ""  # why it ended (finished tasks)
    events: tuple[str, ...] = ()  # "t_s: text", most recent last, bounded


@dataclass(frozen=True, slots=True)
class Snapshot:
    """Everything an operator sees, as of one tick. Built by the loop only."""

    seq: int = 0  # tick counter
    t_s: float = 0.0  # loop clock (monotonic, or mocap time in lockstep), s
    supervisor: SupervisorView = field(default_factory=SupervisorView)
    vehicle: VehicleView | None = None
    com: FlightState | None = None  # robot CoM after the CoM transform [10.2.2]
    p_eef_m: Vec3 | None = None  # end effector (gripper tip) [10.2.3], world ENU
    reference: Setpoint | None = None  # CoM reference p* [10.3.1]
    control: ControlOutput | None = None
    command: RateThrustCommand | None = None  # last command sent to the link
    m_total_kg: float = 0.0
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    gains: FlightGains = field(default_factory=FlightGains)
    manipulator: ManipulatorView = field(default_factory=ManipulatorView)
    trajectory: TrajectoryView = field(default_factory=TrajectoryView)
    link: LinkStatus = field(default_factory=LinkStatus)
    mocap: MocapStats = field(default_factory=MocapStats)
    mocap_source: str = ""
    vehicle_body_id: int = 1
    loop: LoopStats = field(default_factory=LoopStats)
    recorder: RecorderStatus = field(default_factory=RecorderStatus)
    events: tuple[Event, ...] = ()  # most recent last, bounded (last ~50)
    task: TaskView = field(default_factory=TaskView)
    bodies: tuple[BodyView, ...] = ()  # loads, targets and other mocap bodies of the latest frame
    model: RobotModel = field(default_factory=RobotModel)  # the CoM model in use [10.2.2] (mass, arm/bar, load)


class SnapshotSource(Protocol):
    """What readers (REST, websocket, dashboard) hold: the latest snapshot, never a mutable state."""

    def latest(self) -> Snapshot: ...
