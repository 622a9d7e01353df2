"""The swappable parts of the runtime, one interface each, chosen by config.

The control loop only ever sees these protocols: it does not know whether it flies the fake
vehicle or a real one, nor which mocap system feeds it.

* ``Clock``: wall-clock monotonic time in real flight; simulated time in lockstep (driven by mocap
  timestamps, see docs/architecture.md §Lockstep).
* ``MocapSource``: yields ``MocapFrame``s (project UDP, Qualisys, motioncapture, ...).
* ``VehicleLink``: the vehicle over MAVLink (the only module importing pymavlink implements it),
  with a ``CommandBackend`` choice (RC override in ACRO, or SET_ATTITUDE_TARGET).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Protocol

from controllers._fastinit import fast_init
from controllers.types import Vec3
from groundstation.messages import MocapFrame, MocapStats


class Clock(Protocol):
    def now_s(self) -> float:
        """Monotonic seconds. In lockstep: the simulated time of the latest mocap frame."""
        ...


class MocapSource(Protocol):
    """A mocap system. ``start`` opens sockets / SDK connections; frames go to ``on_frame``.

    Implementations call ``on_frame`` from the asyncio loop thread (never from a foreign thread:
    an SDK thread must hand frames over with ``loop.call_soon_threadsafe``).
    """

    name: str

    async def start(self, on_frame: Callable[[MocapFrame], None]) -> None: ...
    async def stop(self) -> None: ...
    def stats(self) -> MocapStats: ...


@fast_init
@dataclass(frozen=True, slots=True)
class RateThrustCommand:
    """What the controller asks of the vehicle for one tick.

    Body rates are FLU here; the link converts to FRD at the edge. ``thrust_N`` is the total thrust
    force; the backend maps it to throttle with the settings' thrust model and clamps it.
    ``arm_angle_rad``/``gripper_closed`` None mean "leave as is".
    """

    rates_b_flu_rad_s: Vec3
    thrust_N: float
    arm_angle_rad: float | None = None
    gripper_closed: bool | None = None


class CommandResult(StrEnum):
    ACCEPTED = "accepted"
    DENIED = "denied"
    FAILED = "failed"
    TIMEOUT = "timeout"
    UNSUPPORTED = "unsupported"


@dataclass(frozen=True, slots=True)
class CommandReply:
    result: CommandResult
    detail: str = ""  # reason (ACK result name, STATUSTEXT text, timeout)


@fast_init
@dataclass(frozen=True, slots=True)
class LinkStatus:
    connected: bool = False  # a valid autopilot message within the link-loss timeout, its heartbeat within 3x
    heartbeat_age_s: float = float("inf")
    armed: bool = False
    mode: str = "UNKNOWN"  # ArduCopter mode name, e.g. "ACRO", "LAND"
    system_id: int = 0
    battery_v: float = float("nan")  # NaN: not reported yet
    battery_remaining_pct: float = float("nan")
    last_pwm_us: tuple[int, ...] = ()  # last RC override sent (ch1..ch8), 0 = released
    statustext: tuple[str, ...] = field(default_factory=tuple)  # "SEVERITY: text", most recent last, bounded
    packets_bad: int = 0
    statustext_total: int = 0  # STATUSTEXTs received since the link started (``statustext`` keeps the last ones)
    peer: str = ""  # the autopilot the link is pinned to ("host:port"; "" before one is, or not UDP)
    packets_foreign: int = 0  # datagrams from any other sender: dropped unparsed (docs/reliability.md §Threat model);
    #                           before the pin, also each datagram without a valid autopilot heartbeat
    disarmed_heartbeats: int = 0  # the autopilot's heartbeats saying disarmed since the last one saying armed
    disarmed_for_s: float = 0.0  # since the first of them (0: its last heartbeat said armed), link clock s


class VehicleLink(Protocol):
    async def start(self) -> None: ...
    async def stop(self) -> None: ...
    def status(self) -> LinkStatus: ...
    def send_command(self, cmd: RateThrustCommand) -> None:
        """Non-blocking: encode and send one command now."""
        ...
    def release(self) -> None:
        """Stop overriding (RC channels to 0 = released); the vehicle's own failsafes take over."""
        ...
    async def arm(self, force: bool = False) -> CommandReply: ...
    async def disarm(self, force: bool = False) -> CommandReply: ...
    async def set_mode(self, mode: str) -> CommandReply: ...
    def lockstep_ack(self, t_mocap_s: float) -> None:
        """Lockstep only: tell the simulator every command for frames up to t_mocap_s is sent."""
        ...
