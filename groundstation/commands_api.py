"""Typed operator commands and the ONE thread-safe queue into the control loop.

REST handlers (the server's event loop, its own thread) and dashboard callbacks (viser's threads) never
touch loop state: they ``submit`` a command here and may wait for its ``CommandOutcome``. The control loop
drains the queue on its own thread (its own event loop, ``app.LoopThread``) and replies through a
``concurrent.futures.Future``. Submitting is thread-safe (``call_soon_threadsafe`` on the control loop's
event loop) and never blocks; a full queue is refused at once. ``call`` awaits the reply on the caller's
event loop (``asyncio.wrap_future``), ``call_blocking`` waits for it in a foreign thread.

Outcomes:

* ``OutcomeStatus.OK``        done (or started, for long actions such as a landing);
* ``OutcomeStatus.REFUSED``   valid but unsafe or impossible now (REST maps it to 409); state unchanged;
* ``OutcomeStatus.INVALID``   the request breaks a bound (gains, trajectory limits: 422); state unchanged;
* ``OutcomeStatus.FAILED``    the vehicle did not do it (COMMAND_ACK denied, timeout).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from controllers.trajectory import TrajectorySpec
from controllers.types import ControllerConfig, FlightGains


# ------------------------------------------------------------------------------------------ commands
@dataclass(frozen=True, slots=True)
class Arm:
    """Arm with the throttle held low (requires supervisor READY)."""

    force: bool = False


@dataclass(frozen=True, slots=True)
class Disarm:
    """Disarm (refused while flying unless ``force``: use Land)."""

    force: bool = False


@dataclass(frozen=True, slots=True)
class SetMode:
    mode: str  # ArduCopter mode name, e.g. "ACRO", "LAND"


@dataclass(frozen=True, slots=True)
class Takeoff:
    """Take off vertically to ``altitude_m`` (world z, m) and hover there (requires ARMED)."""

    altitude_m: float = 1.0
    speed_m_s: float = 0.5


@dataclass(frozen=True, slots=True)
class Land:
    speed_m_s: float = 0.3


@dataclass(frozen=True, slots=True)
class FlyTrajectory:
    """Replace the reference by ``spec`` built from the current reference (requires FLYING)."""

    spec: TrajectorySpec


@dataclass(frozen=True, slots=True)
class SetGains:
    """New gains (and, with ``config``, the variant/structure in the same step: all or nothing).

    Validated (sigma~ <= 1, [4.2.36] against the active trajectory) before use; allowed in flight: the new
    controller starts from the old one's delta-hat [5.1.10], clipped to the new box.
    """

    gains: FlightGains
    config: ControllerConfig | None = None  # None: keep the current controller structure


@dataclass(frozen=True, slots=True)
class SetControllerConfig:
    config: ControllerConfig


@dataclass(frozen=True, slots=True)
class SetManipulator:
    """Arm joint and gripper; None leaves as is. Updates the CoM model [10.2.2]."""

    arm_angle_rad: float | None = None  # gamma in [0, pi]
    gripper_closed: bool | None = None
    m_load_kg: float | None = None  # grasped load the CoM model should assume, kg


class Attachment(StrEnum):
    """What is fitted under the vehicle, for the CoM model [10.2.2]."""

    NONE = "none"
    ARM = "arm"  # the 1-DOF arm + gripper (§9.4)
    BAR = "bar"  # the fixed test bar (§11.1, [10.2.5])


@dataclass(frozen=True, slots=True)
class SetRobotModel:
    """The CoM model [10.2.2]: vehicle mass, what is attached, the grasped load, CoM-aware vs oblivious
    (§11.1 (c)). None leaves a field as is. Validated with ``controllers.com.validate_model`` (422);
    applied at once while disarmed, refused (409) while armed: in flight the CoM estimate, hence the
    tracking error, would jump. The load alone also changes with ``SetManipulator`` (at any time)."""

    m_vehicle_kg: float | None = None
    attachment: Attachment | None = None
    m_load_kg: float | None = None
    oblivious: bool | None = None


@dataclass(frozen=True, slots=True)
class ResetIntegral:
    """delta-hat [5.1.10] := 0. In flight only while |delta-hat| is small (it carries the hover correction)."""


@dataclass(frozen=True, slots=True)
class ReconnectLink:
    """Close and reopen the MAVLink connection (refused while armed: the vehicle would be without commands)."""


@dataclass(frozen=True, slots=True)
class SetMocapBody:
    """Which mocap rigid body is the vehicle (refused while armed)."""

    vehicle_body_id: int


@dataclass(frozen=True, slots=True)
class SetMocapSource:
    """Switch the mocap source (``MocapConfig.kind`` and ``address``; the bodies stay) without a restart.
    Disarmed only (409 while armed: the estimate would restart mid-flight). The old source is stopped and the
    new one started; if it cannot start (port taken, host unknown, SDK missing) the old one is started again
    and the command is refused with the reason."""

    kind: str  # "udp" | "qualisys" | "motioncapture" (groundstation.mocap.config.MocapKind)
    address: str  # as ``MocapConfig.address`` for that kind


@dataclass(frozen=True, slots=True)
class RecorderStart:
    name: str | None = None  # file stem; None: a timestamp


@dataclass(frozen=True, slots=True)
class RecorderStop:
    pass


@dataclass(frozen=True, slots=True)
class StartTask:
    """Start a registered task (groundstation.tasks) with its parameters (validated against its schema)."""

    name: str
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class PauseTask:
    """Hold position; the task resumes its current phase on ResumeTask."""


@dataclass(frozen=True, slots=True)
class ResumeTask:
    pass


@dataclass(frozen=True, slots=True)
class AbortTask:
    """First: hover in place, land after the abort timeout; a second AbortTask lands at once."""


Command = (Arm | Disarm | SetMode | Takeoff | Land | FlyTrajectory | SetGains | SetControllerConfig
           | SetManipulator | SetMocapBody | SetMocapSource | RecorderStart | RecorderStop | StartTask | PauseTask
           | ResumeTask | AbortTask | SetRobotModel | ResetIntegral | ReconnectLink)


class OutcomeStatus(StrEnum):
    OK = "ok"
    REFUSED = "refused"  # unsafe / not possible now -> HTTP 409
    INVALID = "invalid"  # breaks a bound -> HTTP 422
    FAILED = "failed"  # vehicle said no / timed out -> HTTP 502


@dataclass(frozen=True, slots=True)
class CommandOutcome:
    status: OutcomeStatus
    detail: str = ""  # reason / what was done
    field: str = ""  # for INVALID: the offending field (e.g. "kb", "trajectory")
    supervisor_state: str = ""  # supervisor state right after the command was handled (set by the loop)

    @property
    def ok(self) -> bool:
        return self.status is OutcomeStatus.OK


# ------------------------------------------------------------------------------------------- queue
@dataclass(frozen=True, slots=True)
class PendingCommand:
    command: Command
    reply: concurrent.futures.Future[CommandOutcome]


class SubmitCalls:
    """``call``/``call_blocking`` on top of a ``submit(command) -> Future`` (CommandQueue and its wrappers)."""

    # a cancelled reply future proves the command will not run (the loop takes it in this process); False where
    # the cancel only asks (the loop's own process: its loop may have started the command before the request came)
    withdraw_is_certain = True

    def submit(self, command: Command) -> concurrent.futures.Future[CommandOutcome]:
        raise NotImplementedError

    async def call(self, command: Command, timeout_s: float = 5.0) -> CommandOutcome:
        """Submit and await the outcome (from a coroutine on any event loop). On the timeout the command is
        withdrawn (its future cancelled: the loop drops a command it has not started, so nothing runs after its
        caller was told there was no reply); one already running finishes and shows in the snapshots."""
        fut = self.submit(command)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), timeout_s)
        except TimeoutError:
            return _no_reply(fut, timeout_s, self.withdraw_is_certain)

    def call_blocking(self, command: Command, timeout_s: float = 5.0) -> CommandOutcome:
        """Submit and wait (from a foreign thread, e.g. a viser callback; never from the loop thread); the
        timeout withdraws the command as ``call`` does."""
        fut = self.submit(command)
        try:
            return fut.result(timeout_s)
        except concurrent.futures.TimeoutError:
            return _no_reply(fut, timeout_s, self.withdraw_is_certain)


def _no_reply(fut: concurrent.futures.Future[CommandOutcome], timeout_s: float, certain: bool) -> CommandOutcome:
    """The outcome of a call that timed out: its command withdrawn (``fut`` cancelled) if not started."""
    withdrawn = fut.cancel() or fut.cancelled()  # wrap_future's cancellation may have cancelled it already
    if not withdrawn:
        what = "the command is still running: see /state and the events"
    elif certain:
        what = "the command was withdrawn"
    else:
        what = "the command is withdrawn unless the control loop had started it (then the event 'dropped' is missing)"
    return CommandOutcome(OutcomeStatus.FAILED, f"no reply from the control loop within {timeout_s} s; {what}")


class CommandQueue(SubmitCalls):
    """The one queue into the control loop. ``submit`` from any thread; the loop ``get``s on its own.

    ``bind(loop)`` is called by the control loop when it starts (on its thread). Before that, or
    after ``close``, submissions are refused immediately.
    """

    def __init__(self, maxsize: int = 64) -> None:
        self._maxsize = maxsize
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue: asyncio.Queue[PendingCommand] | None = None
        self._lock = threading.Lock()

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        with self._lock:
            self._loop = loop
            self._queue = asyncio.Queue(self._maxsize)

    def close(self) -> None:
        with self._lock:
            q, self._queue, self._loop = self._queue, None, None
        while q is not None and not q.empty():
            p = q.get_nowait()
            _resolve(p.reply, CommandOutcome(OutcomeStatus.REFUSED, "control loop stopped"))

    def submit(self, command: Command) -> concurrent.futures.Future[CommandOutcome]:
        """Thread-safe, non-blocking. The future resolves with the loop's outcome."""
        fut: concurrent.futures.Future[CommandOutcome] = concurrent.futures.Future()
        with self._lock:
            loop, q = self._loop, self._queue
        if loop is None or q is None or loop.is_closed():
            fut.set_result(CommandOutcome(OutcomeStatus.REFUSED, "control loop is not running"))
            return fut
        pending = PendingCommand(command, fut)

        def put() -> None:
            if self._queue is not q:  # closed (the loop stopped) after submit: nobody would take it
                _resolve(fut, CommandOutcome(OutcomeStatus.REFUSED, "control loop stopped"))
                return
            try:
                q.put_nowait(pending)
            except asyncio.QueueFull:
                _resolve(fut, CommandOutcome(OutcomeStatus.REFUSED, "command queue full; try again"))

        try:
            on_loop_thread = asyncio.get_running_loop() is loop
        except RuntimeError:
            on_loop_thread = False
        if on_loop_thread:
            put()
        else:
            try:
                loop.call_soon_threadsafe(put)
            except RuntimeError:  # loop closed meanwhile
                _resolve(fut, CommandOutcome(OutcomeStatus.REFUSED, "control loop is not running"))
        return fut

    async def get(self) -> PendingCommand:
        """Loop side: the next command (awaits)."""
        q = self._queue
        if q is None:
            raise RuntimeError("CommandQueue.get before bind")
        return await q.get()


def _resolve(fut: concurrent.futures.Future[CommandOutcome], outcome: CommandOutcome) -> None:
    if not fut.done():
        fut.set_result(outcome)



__all__ = [
    "Arm", "Attachment", "Command", "CommandOutcome", "CommandQueue", "Disarm", "FlyTrajectory", "Land",
    "OutcomeStatus",
    "PendingCommand", "RecorderStart", "RecorderStop", "SetControllerConfig", "SetGains", "SetManipulator",
    "SetMocapBody", "SetMocapSource", "SetMode", "Takeoff", "StartTask", "PauseTask", "ResumeTask", "AbortTask",
    "ReconnectLink",
    "ResetIntegral", "SetRobotModel",
]
