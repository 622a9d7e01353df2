"""The task framework: typed inputs/outputs, the non-blocking state-machine base, the runner, the registry.

A *task* (pick-and-place, takeoff-hover-land, ...) is a state machine the control loop steps once a tick
(``Task.step``): it reads one immutable ``TaskInputs`` (estimate, end effector, mocap bodies, supervisor
state, whether the current reference has ended) and returns one ``TaskOutputs`` (a new reference, arm
joint / gripper / load for the CoM model, a take-off or landing request). It never sleeps, never blocks,
never does I/O: waiting is "return no output and look again next tick" (the thesis's planner slept in its
loop, §10.3). All side effects go through the loop, which validates them like operator commands.

``TaskRunner`` owns the active task and the operator's pause / resume / abort: pause holds the vehicle
where the reference is; abort holds in place, then lands on a second abort or after ``abort_hold_s``.
``TaskRegistry`` is the thesis's "dictionary of tasks": name -> (description, parameter JSON schema,
factory). Parameters are pydantic models, so the schema and the 422 messages come from one definition.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError

from controllers.trajectory import Geofence, HoldSpec, Trajectory, TrajectorySpec
from controllers.types import RobotModel, Vec3
from groundstation.snapshot import SupervisorState, TaskView

_list = list  # ``TaskRegistry.list`` shadows the builtin inside the class body
TrajectoryRequest = TrajectorySpec | Trajectory  # a spec the loop builds from the current reference, or a built one


class TaskParamError(ValueError):
    """Invalid task parameters (REST 422). ``field`` names the offending parameter."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(message)
        self.field = field_name


class TaskRefused(RuntimeError):
    """Valid parameters, but the task cannot start now (REST 409): e.g. the vehicle is not armed or flying."""


class TaskStatus(StrEnum):
    IDLE = "idle"  # no task has run yet
    RUNNING = "running"
    PAUSED = "paused"  # operator pause: holding position
    ABORTING = "aborting"  # operator abort: holding, then landing
    SUCCEEDED = "succeeded"
    FAILED = "failed"  # the task gave up (e.g. grasp not confirmed after N tries) and ended safely
    ABORTED = "aborted"  # operator abort, or the supervisor took over (failsafe)


FINISHED = frozenset({TaskStatus.SUCCEEDED, TaskStatus.FAILED, TaskStatus.ABORTED})


class BodyRole(StrEnum):
    LOAD = "load"
    TARGET = "target"
    VEHICLE = "vehicle"


@dataclass(frozen=True, slots=True)
class BodyObs:
    """A mocap body other than the vehicle, as of the latest frame (world ENU, m)."""

    name: str
    role: BodyRole
    p_m: Vec3
    tracked: bool


@dataclass(frozen=True, slots=True)
class TaskInputs:
    """What a task sees each tick (built by the loop). ``None``: not available (no estimate yet)."""

    t_s: float  # loop clock, s
    state: SupervisorState
    com_p_m: Vec3 | None  # robot CoM estimate [10.2.2], world ENU, m
    p_eef_m: Vec3 | None  # end effector (gripper tip) [10.2.3], world ENU, m
    yaw_rad: float  # vehicle heading, ENU, rad
    reference_done: bool  # the current reference has reached its end point (t >= duration)
    reference_p_m: Vec3 | None  # the current reference point p*, world ENU, m
    model: RobotModel  # the CoM model the controller uses right now
    bodies: tuple[BodyObs, ...] = ()
    ground_z_m: float = 0.0

    def body(self, name: str) -> BodyObs | None:
        for b in self.bodies:
            if b.name == name:
                return b
        return None


@dataclass(frozen=True, slots=True)
class TaskOutputs:
    """A task's requests for this tick; ``None``/False: no change. The loop validates and applies them."""

    trajectory: TrajectoryRequest | None = None
    arm_angle_rad: float | None = None  # gamma in [0, pi]
    gripper_closed: bool | None = None
    m_load_kg: float | None = None  # the grasped load the CoM model and the mass should assume, kg
    takeoff_altitude_m: float | None = None  # take off to this CoM height (only when ARMED)
    land: bool = False


NOTHING = TaskOutputs()


@dataclass(frozen=True, slots=True)
class TaskContext:
    """What a factory may check parameters against (REST 422 when they break it)."""

    fence: Geofence
    model: RobotModel
    ground_z_m: float
    bodies: tuple[BodyObs, ...]
    state: SupervisorState


class Task:
    """Base of every task: a phase name, a progress in [0, 1], events, and ``step``.

    Subclasses implement ``_step(inp) -> TaskOutputs`` and set ``self.phase``/``self.progress``; they
    finish with ``self._finish(status, reason)``. ``restart_phase`` re-issues the current phase's
    reference after a pause (the runner held the vehicle meanwhile).
    """

    name = "task"

    def __init__(self) -> None:
        self.phase = "start"
        self.progress = 0.0
        self.status = TaskStatus.RUNNING
        self.reason = ""
        self.events: list[tuple[float, str]] = []
        self.hold_reason = ""  # the task itself is waiting (e.g. descent paused by the error threshold)
        self._t_s = 0.0
        self._phase_t0 = 0.0
        self._issued = False  # the current phase's reference has been sent

    # ---------------------------------------------------------------- for the runner
    def step(self, inp: TaskInputs) -> TaskOutputs:
        self._t_s = inp.t_s
        if self.status in FINISHED:
            return NOTHING
        return self._step(inp)

    def restart_phase(self) -> None:
        self._issued = False

    # ---------------------------------------------------------------- for subclasses
    def _step(self, inp: TaskInputs) -> TaskOutputs:  # pragma: no cover - abstract
        raise NotImplementedError

    def _event(self, text: str) -> None:
        self.events.append((self._t_s, text))

    def _goto_phase(self, phase: str, progress: float | None = None) -> None:
        self.phase = phase
        self._phase_t0 = self._t_s
        self._issued = False
        if progress is not None:
            self.progress = max(self.progress, min(1.0, progress))

    def _in_phase_s(self) -> float:
        return self._t_s - self._phase_t0

    def _issue_once(self) -> bool:
        """True the first time it is called in a phase (send the phase's reference then)."""
        if self._issued:
            return False
        self._issued = True
        return True

    def _finish(self, status: TaskStatus, reason: str) -> None:
        self.status, self.reason = status, reason
        self.progress = 1.0 if status is TaskStatus.SUCCEEDED else self.progress
        self._event(f"{status.value}: {reason}")


class TaskRunner:
    """The active task, with operator pause / resume / abort (owned by the control loop; loop thread only)."""

    def __init__(self, abort_hold_s: float = 10.0, events_max: int = 20) -> None:
        self.abort_hold_s = abort_hold_s
        self._events_max = events_max
        self._task: Task | None = None
        self._status = TaskStatus.IDLE
        self._reason = ""
        self._abort_t0: float | None = None
        self._land_sent = False
        self._need_hold = False
        self._events: list[tuple[float, str]] = []
        self._pending: list[tuple[float, str]] = []
        self._t_s = 0.0

    @property
    def active(self) -> bool:
        return self._task is not None and self._status not in FINISHED and self._status is not TaskStatus.IDLE

    def start(self, task: Task, t_s: float) -> None:
        self._task, self._status, self._reason = task, TaskStatus.RUNNING, ""
        self._abort_t0, self._land_sent, self._need_hold = None, False, False
        self._events = []
        self._t_s = t_s
        self._log(t_s, f"{task.name} started")

    def pause(self, t_s: float) -> str | None:
        """None when paused; else why not."""
        if self._status is not TaskStatus.RUNNING:
            return f"no running task to pause (task {self._status.value})"
        self._status, self._need_hold = TaskStatus.PAUSED, True
        self._log(t_s, "paused by the operator: holding position")
        return None

    def resume(self, t_s: float) -> str | None:
        if self._status is not TaskStatus.PAUSED or self._task is None:
            return f"no paused task to resume (task {self._status.value})"
        self._status = TaskStatus.RUNNING
        self._task.restart_phase()
        self._log(t_s, "resumed by the operator")
        return None

    def abort(self, t_s: float) -> str | None:
        """First abort: hold in place (land after ``abort_hold_s``); second abort: land now."""
        if self._status is TaskStatus.ABORTING:
            self._abort_t0 = -math.inf  # land on the next tick
            self._log(t_s, "second abort: landing now")
            return None
        if self._status not in (TaskStatus.RUNNING, TaskStatus.PAUSED):
            return f"no task to abort (task {self._status.value})"
        self._status, self._abort_t0, self._need_hold = TaskStatus.ABORTING, t_s, True
        self._log(t_s, f"aborted by the operator: holding, landing in {self.abort_hold_s:g} s "
                  "(abort again to land now)")
        return None

    def cancel(self, t_s: float, reason: str) -> None:
        """The supervisor or the operator took over (failsafe landing, manual command): stop at once."""
        if self.active:
            self._status, self._reason = TaskStatus.ABORTED, reason
            self._log(t_s, f"ended: {reason}")

    def step(self, inp: TaskInputs) -> TaskOutputs:
        self._t_s = inp.t_s
        task = self._task
        if task is None or not self.active:
            return NOTHING
        if self._status is TaskStatus.PAUSED:
            return self._hold()
        if self._status is TaskStatus.ABORTING:
            assert self._abort_t0 is not None
            if inp.state in (SupervisorState.ARMED, SupervisorState.READY, SupervisorState.CONNECTED,
                             SupervisorState.DISCONNECTED, SupervisorState.LANDED) and self._land_sent:
                self._status, self._reason = TaskStatus.ABORTED, "aborted by the operator; landed"
                self._log(inp.t_s, self._reason)
                return NOTHING
            if not self._land_sent and inp.t_s - self._abort_t0 >= self.abort_hold_s:
                self._land_sent = True
                self._need_hold = False  # the landing supersedes a hold not yet sent (an abort again at once)
                self._log(inp.t_s, "abort: landing")
                return TaskOutputs(land=True)
            if inp.state is SupervisorState.ARMED and not self._land_sent:  # aborted before take-off
                self._status, self._reason = TaskStatus.ABORTED, "aborted by the operator on the ground"
                self._log(inp.t_s, self._reason)
                return NOTHING
            return self._hold()
        n0 = len(task.events)
        out = task.step(inp)
        for t, text in task.events[n0:]:
            self._log(t, text)
        if task.status in FINISHED:
            self._status, self._reason = task.status, task.reason
        return out

    def _hold(self) -> TaskOutputs:
        if self._need_hold:
            self._need_hold = False
            return TaskOutputs(trajectory=HoldSpec())  # hold at the current reference point
        return NOTHING

    def _log(self, t_s: float, text: str) -> None:
        self._events.append((t_s, text))
        self._pending.append((t_s, text))
        del self._events[:-self._events_max]

    def take_new_events(self) -> list[tuple[float, str]]:
        """Events since the last call (the loop copies them into the snapshot's event list)."""
        ev, self._pending = self._pending, []
        return ev

    def view(self) -> TaskView:
        task = self._task
        if task is None:
            return TaskView()
        status = self._status
        paused = status is TaskStatus.PAUSED or (status is TaskStatus.RUNNING and bool(task.hold_reason))
        reason = ("paused by the operator" if status is TaskStatus.PAUSED else task.hold_reason) if paused else ""
        return TaskView(name=task.name, status=status.value, phase=task.phase, progress=round(task.progress, 4),
                        paused=paused, pause_reason=reason, result=self._reason,
                        events=tuple(f"{t:.2f}: {text}" for t, text in self._events))


# ------------------------------------------------------------------------------------------ registry
class TaskParams(BaseModel):
    """Base of every task's parameters (unknown keys are refused)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


@dataclass(frozen=True, slots=True)
class TaskInfo:
    """What the registry lists (REST ``GET /tasks``, the dashboard's Tasks panel)."""

    name: str
    description: str
    params_schema: dict[str, Any] = field(default_factory=dict)  # JSON schema of the parameters


@dataclass(frozen=True, slots=True)
class TaskEntry:
    info: TaskInfo
    params_model: type[TaskParams]
    factory: Callable[[Any, TaskContext], Task]  # (validated params, context) -> Task; raises TaskParamError
    startable_in: frozenset[SupervisorState]


class TaskRegistry:
    """name -> task (the thesis's "dictionary of tasks"). ``default_registry()`` has the built-in ones."""

    def __init__(self) -> None:
        self._entries: dict[str, TaskEntry] = {}

    def register(self, name: str, description: str, params_model: type[TaskParams],
                 factory: Callable[[Any, TaskContext], Task],
                 startable_in: frozenset[SupervisorState] = frozenset({SupervisorState.ARMED,
                                                                       SupervisorState.FLYING})) -> None:
        if name in self._entries:
            raise ValueError(f"task {name!r} is already registered")
        info = TaskInfo(name, description, params_model.model_json_schema())
        self._entries[name] = TaskEntry(info, params_model, factory, startable_in)

    def list(self) -> list[TaskInfo]:
        return [e.info for e in self._entries.values()]

    def names(self) -> _list[str]:
        return _list(self._entries)

    def create(self, name: str, params: dict[str, Any], ctx: TaskContext) -> Task:
        """Validate and build. ``TaskParamError`` (422): unknown task / bad parameters / unreachable target;
        ``TaskRefused`` (409): the vehicle is not in a state the task can start from."""
        entry = self._entries.get(name)
        if entry is None:
            raise TaskParamError("name", f"unknown task {name!r}; known: {', '.join(self._entries) or 'none'}")
        if not isinstance(params, dict):
            raise TaskParamError("params", "params must be a JSON object")
        try:
            p = entry.params_model.model_validate(params)
        except ValidationError as exc:
            err = exc.errors()[0]
            loc = ".".join(str(x) for x in err.get("loc", ())) or "params"
            raise TaskParamError(loc, f"{loc}: {err.get('msg', 'invalid')}") from exc
        task = entry.factory(p, ctx)  # geometry checks (fence, reach) raise TaskParamError
        if ctx.state not in entry.startable_in:
            allowed = ", ".join(sorted(s.value for s in entry.startable_in))
            raise TaskRefused(f"{name} can start only when the vehicle is {allowed}; it is {ctx.state.value}")
        return task


def inside_fence(p: Vec3, fence: Geofence, margin_m: float = 0.0) -> bool:
    return all(fence.lower_m[i] + margin_m <= p[i] <= fence.upper_m[i] - margin_m for i in range(3))
