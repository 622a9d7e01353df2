"""The production lockstep closed loop: the real ground-station ``Runtime`` (control loop, supervisor, MAVLink
link, MCP1 receiver, command queue, recorder) flying the fake vehicle (``SimVehicle``: MuJoCo physics,
ArduCopter emulation, mocap stream) over loopback sockets, in lockstep (docs/architecture.md §Lockstep).

Used by ``groundstation experiment`` and by the closed-loop tests. Everything runs on one asyncio loop in the
caller's thread (``Runtime.start(own_thread=False)``: the control loop does not get its own thread here), except
the simulator's own thread. Every wait is bounded by simulated time *and* by a
wall-clock ceiling, so a stalled run raises instead of hanging.

**Exact reproducibility.** In lockstep the simulator waits for the ground station's TIMESYNC ack after each
mocap frame, so physics and ground station only depend on what the ground station sends and *when in
simulated time*. Operator commands arrive on the command queue from another coroutine, though, and which
frame they land in would depend on the machine's speed. ``LockstepRig.hold_when(pred)`` removes that: the
ack of the first frame whose published snapshot satisfies ``pred`` is held back (simulated time stands
still, the simulator keeps answering COMMAND_LONGs and parameter requests at that instant), the caller
issues its commands, and ``release()`` sends the ack. Start-up is gated the same way: a linked frame at
``PREFLIGHT_GATE_T_S`` is held, the link's preflight starts there (not when the link comes up: it runs on wall-clock
round trips) and the frame stays held until it has read (and fixed) the vehicle's parameters. With that, the same
seed gives the same flight bit for bit, given two more rules: a command the station sends while simulated time runs
(the loop's disarm after a landing) holds the next frame until its reply is in (``GatedLink._round_trip``), and the
link's socket is read before each mocap frame (``LinkFirstMocap``: the telemetry the simulator sent ahead of a
frame is seen with it, not a readiness-order tick later). The rule for anything added: wall-clock work (a round
trip, a retry) starts and ends while a frame is held.

``LockstepRig`` is an async context manager::

    async with LockstepRig(RigConfig(seed=3, physics=PhysicsConfig(arm_kind=ArmKind.BAR))) as rig:
        await rig.hold_when(lambda s: s.supervisor.state is SupervisorState.READY, max_sim_s=15.0)
        await rig.call(ca.Arm()); await rig.call(ca.Takeoff(2.0, 0.5)); rig.release()
        await rig.run_until(lambda s: s.t_s > 30.0, max_sim_s=40.0)

**The §11.2 lab** (``lab_rig_config``, used by the task tests, the gain-change test and the browser test): a
low table 0.9 m east of the take-off point with target 1 (the brick on it) and target 2 0.5 m apart on it,
the mocap bodies named in the settings, a 50 Hz loop, the arm fitted, ArduCopter's default ACRO (the
thesis's RC override) and ``lab_disturbances()`` (ground-effect thrust gain and turbulence, draughts and
gusts, battery sag, thrust-model mismatch) when asked for.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from groundstation import commands_api as ca
from groundstation.app import Preflight, Runtime
from groundstation.commands_api import Command, CommandOutcome, CommandQueue
from groundstation.estimator import make_estimator
from groundstation.interfaces import (
    CommandReply,
    LinkStatus,
    MocapSource,
    RateThrustCommand,
    VehicleLink,
)
from groundstation.link.mavlink import MavlinkLink
from groundstation.loop import ControlLoop, LockstepClock
from groundstation.messages import MocapFrame, MocapStats
from groundstation.mocap.factory import make_mocap_source
from groundstation.netutil import free_port
from groundstation.recorder import Recorder, connect_traffic
from groundstation.settings import Settings, load_settings
from groundstation.sim.config import (
    DisturbanceConfig,
    GroundEffectConfig,
    LoadConfig,
    PhysicsConfig,
    SceneConfig,
    TableConfig,
    TargetConfig,
    WindConfig,
)
from groundstation.sim.interface import PhysicsState
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig
from groundstation.snapshot import Snapshot, SupervisorState

Predicate = Callable[[Snapshot], bool]
PREFLIGHT_WALL_S = 20.0  # longest the start-up gate waits for the link's preflight (wall clock)
PREFLIGHT_GATE_T_S = 1.1  # simulated s: the earliest frame the preflight gate holds (see _gate_preflight)
ROUND_TRIP_FRAME_WALL_S = 5.0  # longest a command's reply waits for the next frame (GatedLink._round_trip), wall s


class LockstepStalled(TimeoutError):
    """A lockstep run exceeded its wall-clock ceiling (the simulator or the ground station stopped)."""


class SimulatorFailed(RuntimeError):
    """The simulator's thread died; ``__cause__`` is its exception."""


class RigStepFailed(RuntimeError):
    """An operator step of the rig (``until_ready``, ``arm``, ``take_off``) was refused or did not happen in time;
    the message says which and shows the supervisor's (or the command's) view."""


def deep_merge(base: dict[str, Any], extra: dict[str, Any] | None) -> dict[str, Any]:
    """``base`` updated by ``extra``; nested dicts are merged key by key, anything else replaced."""
    out = dict(base)
    for k, v in (extra or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


@dataclass(frozen=True)
class RigConfig:
    """One lockstep rig. ``settings_overrides`` are merged (nested) over the loopback link/mocap settings."""

    seed: int = 0
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    mocap: MocapStreamConfig = field(default_factory=MocapStreamConfig)  # its target is replaced
    sim_params: tuple[tuple[str, float], ...] = ()  # vehicle parameters at boot, e.g. (("FS_THR_ENABLE", 0.0),)
    settings_overrides: dict[str, Any] = field(default_factory=dict)
    data_dir: Path = Path("/tmp/gs-lockstep")
    wall_limit_s: float = 120.0  # ceiling on every wait of the whole run, s (wall clock)
    gate_preflight: bool = True  # hold the first linked frame until the preflight is done (reproducibility)


def rig_settings(mocap_port: int, mavlink: tuple[str, int], config: RigConfig) -> Settings:
    """Ground-station settings for the loopback rig: udpout to the vehicle, MCP1 in, lockstep clock."""
    base: dict[str, Any] = {
        # lockstep: the fake's clock stops with the station, so its station-death failsafes cannot fire (SITL tests
        # them: tests/test_sitl_flights.py)
        "link": {"url": f"udpout:{mavlink[0]}:{mavlink[1]}", "ack_timeout_s": 2.0, "station_failsafe_required": False},
        "mocap": {"kind": "udp", "address": f"127.0.0.1:{mocap_port}"},
        "loop": {"lockstep": True},
        "data_dir": str(config.data_dir),
    }
    return load_settings(None, deep_merge(base, config.settings_overrides))


class GatedLink:
    """A ``VehicleLink`` that forwards everything to the real link but can hold one lockstep ack.

    ``lockstep_ack(t)`` (called by the loop after the ticks of each frame) checks the armed predicate against
    the loop's latest snapshot; when it holds, the ack is kept back and the waiter is woken. ``release()``
    sends it. While held, simulated time stands still.
    """

    def __init__(self, inner: VehicleLink) -> None:
        self.inner = inner
        self.latest: Callable[[], Snapshot] | None = None  # the loop's ``latest``, set once the loop exists
        self._pred: Predicate | None = None
        self._waiter: asyncio.Future[Snapshot] | None = None
        self._held_t_s: float | None = None
        # set by the rig that gates its start-up (``LockstepRig._gate_preflight``): the link's preflight waits for it,
        # so its parameter traffic and its result (the supervisor's ``ready``) fall at the gate's frame; None: no wait
        self.preflight_go: asyncio.Event | None = None
        self._busy = 0  # commands' round trips outstanding (_round_trip)
        self._busy_held = False  # the held ack is the round trips' (sent when the last one ends)
        self._frame_waiter: asyncio.Future[None] | None = None  # set at the next frame (_frame_after)

    # -- the VehicleLink protocol, forwarded
    async def start(self) -> None:
        await self.inner.start()

    async def stop(self) -> None:
        await self.inner.stop()

    def status(self) -> LinkStatus:
        return self.inner.status()

    def send_command(self, cmd: RateThrustCommand) -> None:
        self.inner.send_command(cmd)

    def release(self) -> None:
        self.inner.release()

    async def arm(self, force: bool = False) -> CommandReply:
        return await self._round_trip(self.inner.arm(force))

    async def disarm(self, force: bool = False) -> CommandReply:
        return await self._round_trip(self.inner.disarm(force))

    async def set_mode(self, mode: str) -> CommandReply:
        return await self._round_trip(self.inner.set_mode(mode))

    async def _round_trip(self, call: Coroutine[Any, Any, CommandReply]) -> CommandReply:
        """A command's round trip (COMMAND_LONG -> COMMAND_ACK) at a fixed simulated instant.

        Sent while simulated time runs (the loop's own disarm after a landing, a task's mode change), the command
        reaches the simulator in the next frame's wait and its ACK comes back beside that frame: which of the two
        the ground station reads first is the order of two sockets' callbacks, so the reply used to take effect
        at that frame or the next one depending on the machine (``thesis-11.2`` ended at 68.971 or 69.000 s).
        Here the first frame that arrives while a round trip is outstanding keeps its ack until the reply is in,
        and a reply read before that frame waits for it: the caller goes on at that frame's time, before its ack
        goes out. Started while a frame is held, the round trip keeps that frame held until it ends.
        """
        clock = getattr(self.inner, "_clock", None)
        t_sent = clock.now_s() if isinstance(clock, LockstepClock) else None
        started_held = self.held
        self._busy += 1
        try:
            reply = await call
            if isinstance(clock, LockstepClock) and t_sent is not None and not started_held:
                await self._frame_after(clock, t_sent)
            return reply
        finally:
            self._busy -= 1
            if not self._busy and self._busy_held:
                self._busy_held = False
                self._open_now()

    async def _frame_after(self, clock: LockstepClock, t_s: float) -> None:
        """Wait (bounded by ``ROUND_TRIP_FRAME_WALL_S`` of wall time) until a frame later than ``t_s`` arrived."""
        wall_end = time.monotonic() + ROUND_TRIP_FRAME_WALL_S
        while clock.now_s() <= t_s + 1e-9 and time.monotonic() < wall_end:
            fut = self._frame_waiter
            if fut is None or fut.done():
                fut = self._frame_waiter = asyncio.get_running_loop().create_future()
            await asyncio.wait({fut}, timeout=0.05)

    async def preflight(self) -> Any:
        """The concrete link's preflight (read, check, fix the parameters), started once ``preflight_go`` is set.

        The preflight runs on wall-clock request/reply round trips; started as soon as the link is up, it ended at a
        simulated time that depended on the machine's speed (before the start-up gate on a fast run, during it on a
        slow one), and with it the frame the supervisor became ``ready`` at and every frame after."""
        go = self.preflight_go
        if go is not None:
            await go.wait()
        return await self.inner.preflight()  # type: ignore[attr-defined]

    def __getattr__(self, name: str) -> Any:  # params, prearm_ok, ... of the concrete link
        return getattr(self.inner, name)

    # -- the gate
    @property
    def held(self) -> bool:
        return self._held_t_s is not None

    def lockstep_ack(self, t_mocap_s: float) -> None:
        fw = self._frame_waiter
        if fw is not None and not fw.done():
            fw.set_result(None)
        if self._held_t_s is not None:  # already holding (a second frame cannot arrive, but be safe)
            self._held_t_s = max(self._held_t_s, t_mocap_s)
            return
        if self._pred is not None and self.latest is not None:
            snap = self.latest()
            if self._pred(snap):
                self._pred = None
                self._held_t_s = t_mocap_s
                if self._waiter is not None and not self._waiter.done():
                    self._waiter.set_result(snap)
                return
        if self._busy:  # a command's round trip is outstanding: this frame waits for its reply (_round_trip)
            self._held_t_s, self._busy_held = t_mocap_s, True
            return
        self._send(t_mocap_s)

    def _send(self, t_mocap_s: float) -> None:
        self.inner.lockstep_ack(t_mocap_s)

    def arm_gate(self, pred: Predicate) -> asyncio.Future[Snapshot]:
        if self._pred is not None or self.held and not self._busy_held:  # (a round trip's hold: sent when it ends)
            raise RuntimeError("a lockstep gate is already armed or held")
        self._waiter = asyncio.get_running_loop().create_future()
        self._pred = pred
        return self._waiter

    def disarm_gate(self) -> None:
        self._pred = None

    def open(self, force: bool = False) -> None:
        """Send the held ack (no-op when nothing is held); while a command's round trip is outstanding, when it ends
        (``force``: now)."""
        if self._busy and self._held_t_s is not None and not force:
            self._busy_held = True
            return
        self._open_now()

    def _open_now(self) -> None:
        t = self._held_t_s
        self._held_t_s = None
        if t is not None:
            self._send(t)


class LockstepRig:
    """The lockstep closed loop (see the module doc). ``log`` gets every published tick snapshot."""

    def __init__(self, config: RigConfig, physics: Any = None) -> None:
        self.config = config
        self.physics_model = physics  # a PhysicsModel to fly instead of QuadArmPhysics(config.physics)
        self.log: list[Snapshot] = []
        self.on_snapshot: Callable[[Snapshot], None] | None = None  # called on every tick, loop thread
        self._wall0 = time.monotonic()

    async def __aenter__(self) -> LockstepRig:
        self._wall0 = time.monotonic()
        cfg = self._effective_config()
        mocap_port = free_port()  # the ground station's mocap receiver
        self.vehicle = SimVehicle(
            SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True, seed=cfg.seed,
                             mocap=replace(cfg.mocap, target=self._mocap_target(mocap_port)),
                             params=cfg.sim_params, signing_key=self._signing_key()),
            physics=self.physics_model, physics_config=cfg.physics if self.physics_model is None else None)
        self.settings = rig_settings(mocap_port, self._link_address(self.vehicle.mavlink_address), cfg)
        self.gate = self._make_gate(MavlinkLink(self.settings.link, LockstepClock()))
        if cfg.gate_preflight:
            self.gate.preflight_go = asyncio.Event()  # the preflight starts at the start-up gate (_gate_preflight)
        self.rt: Runtime = build_lockstep_runtime(self.settings, self.gate)
        self.gate.latest = self.rt.loop.latest
        self.rt.loop.on_tick = self._on_tick
        # the control loop on this (the caller's) event loop, not its own thread: the gate, the commands and the
        # frames then interleave in one order, the same on any machine (bit-for-bit reproducibility)
        await self.rt.start(own_thread=False)
        self.vehicle.start()
        if cfg.gate_preflight:
            await self._gate_preflight()
        return self

    # the wiring, which a subclass may change (groundstation.faults.rig puts proxies in both wires)
    def _effective_config(self) -> RigConfig:
        """The rig's config as flown (a subclass may add settings, e.g. a signing key file)."""
        return self.config

    def _make_gate(self, link: MavlinkLink) -> GatedLink:
        """The gate around the ground station's link (a test may slow its acks or its preflight)."""
        return GatedLink(link)

    def _mocap_target(self, gs_mocap_port: int) -> tuple[str, int]:
        """Where the simulator sends its mocap datagrams: straight to the ground station's receiver."""
        return ("127.0.0.1", gs_mocap_port)

    def _link_address(self, vehicle_address: tuple[str, int]) -> tuple[str, int]:
        """Where the ground station's MAVLink ``udpout`` goes: straight to the simulator."""
        return vehicle_address

    def _signing_key(self) -> bytes | None:
        """The simulator's MAVLink 2 signing key (None: unsigned)."""
        return None

    async def __aexit__(self, *exc: object) -> None:
        try:
            self.gate.disarm_gate()
            self.gate.open(force=True)
            await self.rt.stop(land_first=False)
        finally:
            self.vehicle.stop()
            if not self.vehicle.join(10.0):
                raise LockstepStalled("the simulator thread did not stop within 10 s")

    def _on_tick(self, s: Snapshot) -> None:
        self.log.append(s)
        if self.on_snapshot is not None:
            self.on_snapshot(s)

    async def _gate_preflight(self) -> None:
        """Hold a linked frame at ``PREFLIGHT_GATE_T_S``, start the preflight there (``GatedLink.preflight_go``) and
        keep holding until it passed (parameters read, fixed, thrust model set).

        The preflight runs on wall-clock round trips and retries; started and finished while simulated time
        stands still, the frame at which the supervisor can become ``ready`` (the first tick after the gate) is
        independent of the machine's speed. Merely waiting for it at the gate was not enough: started when the link
        came up, a fast run finished it frames before the gate. A preflight that still fails after
        ``PREFLIGHT_WALL_S`` is released as it is (the supervisor then reports why it is not ready).
        """
        # at a fixed simulated time, not at the linking frame itself: whether the vehicle's first heartbeat is read
        # before or after the mocap frame that arrives with it is the order of two sockets' callbacks (a frame
        # either way), so the linking frame may differ between two runs of one seed; the frame at PREFLIGHT_GATE_T_S
        # does not (when the link is up by then, as it is within the sim's first heartbeats)
        await self.hold_when(lambda s: s.link.connected and s.t_s >= PREFLIGHT_GATE_T_S - 1e-9, max_sim_s=30.0)
        if self.gate.preflight_go is not None:
            self.gate.preflight_go.set()
        t_end = time.monotonic() + PREFLIGHT_WALL_S
        while self.rt.preflight.problems() and time.monotonic() < t_end:
            self._check_wall()
            await asyncio.sleep(0.01)
        # still held: the caller's first step (hold_when, run_until, ...) continues from this frame; releasing
        # here would let a wall-clock-dependent number of frames pass before its gate is armed

    # ------------------------------------------------------------------ reading
    def snap(self) -> Snapshot:
        return self.rt.loop.latest()

    def truth(self) -> PhysicsState | None:
        """The simulator's latest ground truth (its autopilot pass), any thread."""
        return self.vehicle.latest_state

    def sim_call(self, fn: Callable[[Any], Any]) -> Any:
        """Run ``fn(physics)`` on the simulator's thread (while simulated time waits) and return its result."""
        return self.vehicle.call(fn)

    def wall_elapsed_s(self) -> float:
        return time.monotonic() - self._wall0

    # ------------------------------------------------------------------ driving
    async def call(self, cmd: Command, timeout_s: float = 10.0) -> CommandOutcome:
        """Submit one operator command and wait for its outcome (as REST does)."""
        return await self.rt.commands.call(cmd, timeout_s=timeout_s)

    def _check_wall(self) -> None:
        if self.wall_elapsed_s() > self.config.wall_limit_s:
            raise LockstepStalled(f"lockstep run exceeded {self.config.wall_limit_s:g} s of wall time "
                                  f"at t_sim {self.snap().t_s:.2f} s")
        if self.vehicle.error is not None:
            raise SimulatorFailed(f"simulator failed: {self.vehicle.error!r}") from self.vehicle.error

    async def hold_when(self, pred: Predicate, max_sim_s: float) -> Snapshot:
        """Run until the first frame whose snapshot satisfies ``pred`` and hold its ack (time stops there).

        Also holds (and returns that snapshot) when ``max_sim_s`` more simulated seconds have passed; the
        caller checks ``pred`` on the result. A frame still held from a previous call is released first;
        ``release()`` continues without a new gate.
        """
        t_end = self.snap().t_s + max_sim_s
        self.gate.open()
        fut = self.gate.arm_gate(lambda s: pred(s) or s.t_s >= t_end)
        try:
            while not fut.done():
                self._check_wall()
                await asyncio.wait({fut}, timeout=0.05)
        except BaseException:
            self.gate.disarm_gate()
            raise
        return fut.result()

    def release(self) -> None:
        """Let simulated time run on from a ``hold_when``."""
        self.gate.open()

    async def run_until(self, pred: Predicate, max_sim_s: float,
                        on_snapshot: Callable[[Snapshot], None] | None = None) -> bool:
        """Run until ``pred`` holds at a frame or ``max_sim_s`` pass, and hold there (the next step continues).
        ``on_snapshot`` is called on every tick meanwhile (besides ``self.on_snapshot``)."""
        prev = self.on_snapshot
        if on_snapshot is not None:
            def both(s: Snapshot) -> None:
                if prev is not None:
                    prev(s)
                on_snapshot(s)
            self.on_snapshot = both
        try:
            s = await self.hold_when(pred, max_sim_s)
        finally:
            self.on_snapshot = prev
        # held at that frame: the next step continues from it (a release here would let a wall-clock-dependent
        # number of frames pass before the next gate, e.g. a wait_sim's start)
        return pred(s)

    async def until_ready(self, max_sim_s: float = 15.0) -> Snapshot:
        """Run until the supervisor is ``ready`` (held there: the caller's next command lands at that frame).
        Raises ``RigStepFailed`` naming the supervisor's view when it is not within ``max_sim_s``."""
        s = await self.hold_when(lambda s: s.supervisor.state is SupervisorState.READY, max_sim_s)
        if s.supervisor.state is not SupervisorState.READY:
            raise RigStepFailed(f"never ready: {s.supervisor}")
        return s

    async def arm(self) -> None:
        """``until_ready``, then arm (the link selects the backend's mode first) while time is held there, so the
        caller's next commands land at the same frame (``release``/``run_until`` continue); raises when refused."""
        await self.until_ready()
        out = await self.call(ca.Arm())
        if not out.ok:
            raise RigStepFailed(f"arm refused: {out}")

    async def take_off(self, altitude_m: float = 0.9, speed_m_s: float = 0.5, max_sim_s: float = 20.0) -> None:
        """Arm, take off to ``altitude_m`` (CoM, world z) at ``speed_m_s``, and run until the CoM is within
        5 cm of it more than 4 s into the climb; raises when refused or not there within ``max_sim_s``."""
        await self.arm()
        out = await self.call(ca.Takeoff(altitude_m, speed_m_s))
        if not out.ok:
            raise RigStepFailed(f"take-off refused: {out}")
        ok = await self.run_until(lambda s: s.com is not None and abs(s.com.p_m[2] - altitude_m) < 0.05
                                  and s.trajectory.t_s > 4.0, max_sim_s)
        if not ok:
            raise RigStepFailed(f"not at {altitude_m} m after the take-off: {self.snap().trajectory}")

    def load_position(self, name: str = "brick") -> tuple[float, float, float]:
        """Ground truth of a load's centre (physics, on the simulator's thread), world ENU, m."""
        def read(ph: Any) -> tuple[float, float, float]:
            for b in ph.mocap_bodies():
                if b.name == name:
                    return (float(b.p_enu_m[0]), float(b.p_enu_m[1]), float(b.p_enu_m[2]))
            raise KeyError(name)
        result: tuple[float, float, float] = self.vehicle.call(read)
        return result

    async def wait_sim(self, sim_s: float) -> Snapshot:
        """Run ``sim_s`` simulated seconds and hold there (``release()`` continues)."""
        t_end = self.snap().t_s + sim_s
        return await self.hold_when(lambda s: s.t_s >= t_end, sim_s + 1.0)


class LinkFirstMocap:
    """The mocap source, each frame handed on only after the MAVLink datagrams already in the link's socket are read.

    The simulator sends its telemetry (HEARTBEAT, SYS_STATUS, STATUSTEXT) for the steps before a frame ahead of that
    frame's datagram, over loopback, so all of it is in the link's socket when the frame is read. The event loop
    read the two sockets in readiness order, though: a heartbeat could reach the loop before or after the frame it
    preceded, and the tick the link was seen up at (the supervisor's ``connected``, the first RC override, every
    ``link.*`` field of a snapshot) differed by one between two runs of a seed. Reading the link's socket first makes
    the order the simulator's. (The replies to commands the station sends while simulated time runs come *after*
    the frame: ``GatedLink._round_trip`` handles those.)
    """

    def __init__(self, inner: MocapSource, drain: Callable[[], None]) -> None:
        self.inner = inner
        self._drain = drain
        self.name = getattr(inner, "name", "")

    async def start(self, on_frame: Callable[[MocapFrame], None]) -> None:
        drain = self._drain

        def link_first(frame: MocapFrame) -> None:
            drain()
            on_frame(frame)
        await self.inner.start(link_first)

    async def stop(self) -> None:
        await self.inner.stop()

    def stats(self) -> MocapStats:
        return self.inner.stats()

    def __getattr__(self, name: str) -> Any:  # the concrete source's checker, is_stale, ...
        return getattr(self.inner, name)


def build_lockstep_runtime(settings: Settings, link: GatedLink) -> Runtime:
    """``app.build_runtime`` for lockstep with the link given: loop and link share one ``LockstepClock``.

    The link's periodic duties (the GCS heartbeat) must run on the loop's simulated clock, so the clock is
    taken from the link (``GatedLink(MavlinkLink(cfg, LockstepClock()))``) instead of made anew.
    """
    if not settings.loop.lockstep:
        raise ValueError("build_lockstep_runtime needs settings.loop.lockstep = true")
    clock = link.inner._clock  # type: ignore[attr-defined]  # noqa: SLF001  (the clock the link was built with)
    if not isinstance(clock, LockstepClock):
        raise TypeError("the link must be built on a LockstepClock")
    inner_link = link.inner
    drain = getattr(inner_link, "_on_readable", None)  # MavlinkLink's socket reader (non-blocking, all pending)
    mocap: MocapSource = make_mocap_source(settings.mocap)
    if callable(drain):
        mocap = LinkFirstMocap(mocap, drain)
    commands = CommandQueue()
    recorder = Recorder(settings.data_dir)
    connect_traffic(link, recorder)  # the .tlog beside each recording, as app.build_runtime does
    preflight = Preflight(link)
    loop = ControlLoop(settings, link, mocap, make_estimator(settings.estimator), commands,
                       recorder, clock, preflight.problems)
    return Runtime(settings, commands, loop, recorder, link, mocap, preflight)


# ------------------------------------------------------------------------------------------ the §11.2 lab
# A compact lab: a low table 0.9 m east of the take-off point, target 1 (with the brick on it) and target 2
# 0.5 m apart on it. The thesis's §11.2 layout is the same, scaled down to keep lockstep runs short.
TABLE_XY_M = (0.9, 0.0)
TABLE_SIZE_M = (0.5, 0.9)
TABLE_H_M = 0.40
TARGET1_M = (0.9, -0.25, TABLE_H_M)
TARGET2_M = (0.9, 0.25, TABLE_H_M)
LOAD_HALF_M = (0.03, 0.05, 0.025)
LOAD_M = (TARGET1_M[0], TARGET1_M[1], TABLE_H_M + LOAD_HALF_M[2])

# mocap ids as the simulator streams them: vehicle 1, targets 10.., loads 20..
LAB_BODIES = ({"id": 1, "name": "vehicle", "role": "vehicle"},
              {"id": 10, "name": "target1", "role": "target"},
              {"id": 11, "name": "target2", "role": "target"},
              {"id": 20, "name": "brick", "role": "load"})
# pure rate control in ACRO; no auto-disarm on the ground (a test may wait there)
LAB_SIM_PARAMS: tuple[tuple[str, float], ...] = (("ACRO_TRAINER", 0.0), ("DISARM_DELAY", 0.0))


def lab_disturbances(gust_std_m_s: float = 0.3, mean_wind_m_s: float = 0.2) -> DisturbanceConfig:
    """Ground-effect thrust gain and turbulence (the §11.2 downwash) plus draughts and gusts (lab preset)."""
    lab = DisturbanceConfig.lab()
    return replace(lab, wind=WindConfig(mean_enu_m_s=(mean_wind_m_s, 0.0, 0.0), gust_std_m_s=gust_std_m_s,
                                        gust_tau_s=2.0),
                   ground_effect=GroundEffectConfig(thrust_gain=True, force_std_N=(0.6, 0.6, 1.0),
                                                    torque_std_Nm=0.03))


def lab_physics_config(disturbances: DisturbanceConfig | None = None, with_load: bool = True) -> PhysicsConfig:
    """The fake vehicle (arm fitted, ArduCopter's default ACRO) in the lab scene; the brick on target 1."""
    scene = SceneConfig(table=TableConfig(TABLE_XY_M, TABLE_SIZE_M, TABLE_H_M),
                        targets=(TargetConfig("target1", TARGET1_M), TargetConfig("target2", TARGET2_M)),
                        loads=(LoadConfig("brick", LOAD_M, half_extents_m=LOAD_HALF_M),) if with_load else ())
    return PhysicsConfig(scene=scene, disturbances=disturbances or DisturbanceConfig())


def lab_settings_overrides(gains: dict[str, Any] | None = None,
                           extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Ground-station settings of the lab (over ``rig_settings``' loopback base): the bodies, a 50 Hz loop, the
    arm fitted (so ``link.thrust.hover_mass_kg`` defaults to m_q + m_l, what the vehicle learned its hover
    throttle with), a fence around the lab; the thesis's §11.1 gains (the settings' defaults) unless ``gains``
    overrides some; ``extra`` merged last."""
    over: dict[str, Any] = {
        "mocap": {"bodies": [dict(b) for b in LAB_BODIES]},
        "loop": {"rate_hz": 50.0},
        "vehicle": {"arm": {}},
        "safety": {"fence_lower_m": [-1.0, -1.5, -0.5], "fence_upper_m": [2.0, 1.5, 2.5]},
    }
    if gains:
        over["gains"] = dict(gains)
    return deep_merge(over, extra)


def lab_rig_config(seed: int = 0, disturbances: DisturbanceConfig | None = None, with_load: bool = True,
                   gains: dict[str, Any] | None = None, settings_extra: dict[str, Any] | None = None,
                   wall_limit_s: float = 120.0, data_dir: Path = Path("/tmp/gs-lockstep-lab"),
                   sim_params: tuple[tuple[str, float], ...] = ()) -> RigConfig:
    """One seeded lockstep rig in the lab (100 Hz mocap without noise; ``lab_disturbances()`` when given)."""
    return RigConfig(seed=seed, physics=lab_physics_config(disturbances, with_load),
                     sim_params=LAB_SIM_PARAMS + sim_params,
                     settings_overrides=lab_settings_overrides(gains, settings_extra), data_dir=data_dir,
                     wall_limit_s=wall_limit_s)


def lab_settings(mocap_port: int, mavlink: tuple[str, int], data_dir: Path,
                 extra: dict[str, Any] | None = None, gains: dict[str, Any] | None = None) -> Settings:
    """The lab's ground-station settings for a rig built by hand (e.g. the browser test's runtime thread)."""
    return rig_settings(mocap_port, mavlink, RigConfig(settings_overrides=lab_settings_overrides(gains, extra),
                                                       data_dir=data_dir))
