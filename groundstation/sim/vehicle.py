"""The fake vehicle: physics + ArduCopter emulation + mocap stream + sockets, in real time or lockstep.

``SimVehicle`` owns a physics model (``groundstation.sim.physics.QuadArmPhysics`` by default), an
``ArduCopterSim`` and a ``MocapStreamer``, and the two UDP sockets:

* MAVLink: bound to ``config.mavlink_bind``; replies go to every address a valid MAVLink packet came
  from (like a SITL UDP port), plus the optional ``config.gcs_targets`` (``udpout``-style).
* Mocap: MCP1 datagrams to ``config.mocap.target``.

Time is simulated, on an integer grid of physics steps (1 kHz): the autopilot runs every
``autopilot_period_steps``, mocap frames are captured every 1/rate and sent ``latency`` later.

* Real time: each chunk is paced to the wall clock on a monotonic deadline schedule (the mocap send
  deadlines end with a short spin, so the stream's period jitter stays well under 2 ms); MAVLink is
  read while waiting. If the host falls more than ``max_lag_s`` behind, the schedule is re-based
  (counted in ``stats().overruns``) instead of bursting.
* Lockstep (docs/architecture.md §Lockstep): after sending the frame captured at ``t_k`` the loop
  blocks until a TIMESYNC with ``tc1 = 0`` and ``ts1 >= t_k`` (ns) arrives from SYSID_MYGCS. Every
  packet that arrived before it is applied, in order, from ``t_k`` on. A dropped frame (configured
  dropouts) is not waited for: the GCS never saw it. The wait polls the socket with a short timeout
  and checks the stop flag, so ``stop()`` always ends it; it is counted in ``stats().lockstep_blocked_s``. The
  GCS's commands and its ack often arrive with a gap (the vehicle then blocks twice in a frame); whatever the
  gap, the same datagrams are applied before the ack (tests/test_sim_lockstep_wait.py).

Run it in a thread (``start``/``stop``/``join``) or in the foreground (``run``), e.g. from
``groundstation sim``.
"""

from __future__ import annotations

import inspect
import math
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.cpu_latency import MAX_CPU_LATENCY_US, CpuLatencyHold
from groundstation.sim.autopilot import ArduCopterSim
from groundstation.sim.config import PhysicsConfig
from groundstation.sim.disturbances import learned_hover_demand
from groundstation.sim.interface import BodyPose, FlightInputs, PhysicsState, ServoInputs
from groundstation.sim.mavlink_fast import NOT_HOT, RC_OVERRIDE_ID, decode_datagram
from groundstation.sim.mavlink_jit import HOT_FIELDS
from groundstation.sim.mocap_stream import CapturedFrame, MocapStreamConfig, MocapStreamer

T = TypeVar("T")
MAX_PEERS = 8
RECV_BYTES = 65535
SPIN_S = 0.0015  # final busy-wait before a mocap deadline
_RC_OVERRIDE_ID = RC_OVERRIDE_ID
# a datagram's hot fields, flat (mavlink_fast.hot_fields): compiled where numba is (mavlink_jit), else in CPython
_HOT_FIELDS: Callable[[bytes], tuple[int, ...]] = HOT_FIELDS


class PhysicsModel(Protocol):
    """What the vehicle needs of the physics (``QuadArmPhysics`` implements it)."""

    dt_s: float

    def step(self, flight: FlightInputs, servo: ServoInputs, n_steps: int = 1) -> int | None: ...
    def state(self) -> PhysicsState: ...
    def mocap_bodies(self) -> list[BodyPose]: ...
    def clear_crash(self) -> None: ...  # the autopilot rebooted (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)


@dataclass(frozen=True, slots=True)
class SimVehicleConfig:
    mavlink_bind: tuple[str, int] = ("127.0.0.1", 14555)  # port 0: any free port (see mavlink_address)
    gcs_targets: tuple[tuple[str, int], ...] = ()  # always send telemetry here too (udpout)
    mocap: MocapStreamConfig = field(default_factory=MocapStreamConfig)
    lockstep: bool = False
    seed: int = 0
    autopilot_rate_hz: float = 200.0  # main-loop rate; must divide the physics rate
    params: tuple[tuple[str, float], ...] = ()  # parameter values at boot (a vehicle's param file)
    poll_s: float = 0.05  # lockstep wait poll period (stop-flag latency)
    max_lag_s: float = 0.2  # real time: re-base the schedule when this far behind
    signing_key: bytes | None = None  # MAVLink 2 signing (32 bytes): sign all output, refuse unsigned input
    # while ``run`` runs: a Linux PM QoS request (groundstation/cpu_latency.py) that no CPU idles in a state slower
    # to wake than this, us; None (default) asks nothing. A lockstep vehicle waits on its GCS's ack every frame, and
    # a CPU that halts in that wait comes back late and cache-cold (docs/simulator.md §Speed): opt-in, root only,
    # machine-wide while held, costs power
    cpu_latency_us: int | None = None
    # simulated seconds after boot before ArduCopter's pre-arm checks pass (SITL: ~22 s, its EKF and IMUs settling;
    # ``autopilot.PREARM_DELAY_SITL_S``, what ``groundstation sim`` boots with). 0: a vehicle powered up long ago,
    # what the test harnesses fly; a reboot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN) starts the delay again
    prearm_delay_s: float = 0.0


@dataclass(frozen=True, slots=True)
class SimStats:
    t_sim_s: float
    frames_sent: int
    frames_dropped: int
    mavlink_in: int
    mavlink_bad: int  # datagrams with undecodable bytes / bad CRC
    mavlink_out: int
    lockstep_acks: int
    lockstep_blocked_s: float  # wall time blocked waiting for the GCS (its compute + the IPC round trip)
    overruns: int
    peers: tuple[tuple[str, int], ...]
    fast_datagrams: int = 0  # inbound datagrams decoded by mavlink_fast.hot_fields (no pymavlink message object)
    passes_skipped: int = 0  # silent steady autopilot passes run without a PhysicsState
    passes_from_flags: int = 0  # full STABILIZE/ACRO passes run on the state's flags only


class _Call(Generic[T]):
    """A function to run on the loop thread, and its outcome."""

    def __init__(self, fn: Callable[[Any], T]) -> None:
        self.fn = fn
        self.done = threading.Event()
        self.result: T | None = None
        self.exc: BaseException | None = None


class SimVehicle:
    """The fake vehicle. ``physics`` defaults to ``QuadArmPhysics(physics_config or PhysicsConfig(), seed)``.

    ``fast_inbound`` (default True): RC_CHANNELS_OVERRIDE and TIMESYNC datagrams from a known peer skip
    pymavlink's message objects (``mavlink_fast.hot_fields``); False sends everything through pymavlink.
    ``compiled_mocap`` (default True): the mocap datagram from the physics' compiled encoder
    (``QuadArmPhysics.mocap_frame``) where it applies, else ``mocap_split`` + ``MocapStreamer.capture_split``.
    ``skip_silent_passes`` (default True): an autopilot pass that would be steady and send nothing
    (``ArduCopterSim.skip_silent_pass``), or a STABILIZE/ACRO pass with no telemetry due
    (``ArduCopterSim.update_from_flags``), runs without a ``PhysicsState``. On or off, the same results (A/B
    tests).

    The autopilot boots with the parameters a tuned vehicle would have for this airframe
    (``boot_params``: MOT_THST_HOVER learned for the carried mass, motor and attitude-controller
    values from the physics config), then ``config.params`` on top.
    """

    fast_inbound = True
    skip_silent_passes = True
    compiled_mocap = True

    def __init__(self, config: SimVehicleConfig, physics: PhysicsModel | None = None,
                 physics_config: PhysicsConfig | None = None) -> None:
        self.config = config
        if config.cpu_latency_us is not None and not 0 <= config.cpu_latency_us <= MAX_CPU_LATENCY_US:
            raise ValueError(f"cpu_latency_us {config.cpu_latency_us} is outside 0..{MAX_CPU_LATENCY_US} us")
        if physics_config is None:
            physics_config = getattr(physics, "config", None)
        if physics is None:
            from groundstation.sim.physics import QuadArmPhysics

            physics_config = physics_config or PhysicsConfig()
            physics = QuadArmPhysics(physics_config, seed=config.seed)
        self.physics = physics
        self.physics_config = physics_config
        self._dt = physics.dt_s
        ratio = 1.0 / (config.autopilot_rate_hz * self._dt)
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"autopilot_rate_hz {config.autopilot_rate_hz} must divide the physics rate")
        self._ap_steps = int(round(ratio))
        self._frame_steps = 1.0 / (config.mocap.rate_hz * self._dt)
        self._latency_steps = int(round(config.mocap.latency_s / self._dt))
        boot = (boot_params(physics_config, getattr(physics, "rotor_max_thrust_N", None))
                if isinstance(physics_config, PhysicsConfig) else ())
        max_thrust = physics_config.motors.max_thrust_N if isinstance(physics_config, PhysicsConfig) else 10.0
        self.autopilot = ArduCopterSim((*boot, *config.params), motor_max_thrust_N=max_thrust,
                                       gcs_timesync_is_ack=config.lockstep, prearm_delay_s=config.prearm_delay_s)
        if config.signing_key is not None:
            sign_mavlink(self.autopilot._mav, config.signing_key, sim_clock_s=self.signing_clock())  # noqa: SLF001
        self.streamer = MocapStreamer(config.mocap, seed=config.seed)
        self._mav_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._mav_sock.bind(config.mavlink_bind)
        self._mav_sock.setblocking(False)
        self._poller: Any = None
        if hasattr(select, "poll"):
            self._poller = select.poll()
            self._poller.register(self._mav_sock, select.POLLIN)
        self._mocap_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._mocap_sock.setblocking(False)
        # the config is frozen: what the per-frame code reads of it, read once
        self._lockstep = config.lockstep
        self._poll_ms = config.poll_s * 1e3  # the lockstep wait's poll timeout
        self._mocap_target = config.mocap.target
        self._signed_link = config.signing_key is not None
        self._parsers: dict[tuple[str, int], Any] = {}
        # the peers whose parser holds no partial packet after its last datagram (pymavlink's buf_len() == 0: only
        # _on_datagram feeds the parsers): those whose hot datagrams skip pymavlink (what _on_hot takes)
        self._hot_parsers: dict[tuple[str, int], Any] = {}
        self._peers: deque[tuple[str, int]] = deque(maxlen=MAX_PEERS)
        # where the autopilot's packets go: the peers, then the udpout targets that are not already a peer, each
        # address once (a GCS that listens on a --gcs port and also talks from it is both: it got every packet
        # twice). The targets are resolved once, so "localhost:14550" and the peer 127.0.0.1:14550 are one address.
        self._gcs_targets = tuple(_resolve_udp(h, p) for h, p in config.gcs_targets)
        self._dests: tuple[tuple[str, int], ...] = tuple(dict.fromkeys(self._gcs_targets))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._step = 0
        self._k = 0  # next capture index
        self._pending: deque[tuple[int, CapturedFrame]] = deque()
        self._acked_ns = -1
        self._mav_in = self._mav_bad = self._mav_out = self._acks = self._overruns = 0  # _mav_in: through pymavlink
        self._fast_in = self._skipped = self._flag_passes = 0
        self._frames_sent = 0
        self._blocked_s = 0.0
        self._wall0: float | None = None
        self.send_times_s: deque[float] = deque(maxlen=100_000)  # perf_counter at each mocap send
        self._closed = False
        self.error: BaseException | None = None
        self._latest_state: PhysicsState | None = None
        self._latest_stale = False
        # silent steady autopilot passes skip the PhysicsState (physics with pass_flags, QuadArmPhysics)
        self._pass_flags: Callable[[], tuple[float, bool, bool]] | None = getattr(physics, "pass_flags", None)
        # lockstep: one physics call through a pass it will skip (QuadArmPhysics.step's probe_steps)
        probe_ok = "probe_steps" in inspect.signature(physics.step).parameters  # a wrapper may not pass it on
        self._time_after: Callable[[int], float] | None = getattr(physics, "time_after_s", None) \
            if self._pass_flags is not None and probe_ok else None
        if self._pass_flags is not None:
            self.autopilot.state_source = physics.state
        self._one_call = self._lockstep and self._time_after is not None  # the lockstep frame's one physics call
        # mocap frames from the vehicle's pose and the other bodies (QuadArmPhysics.mocap_split), else mocap_bodies;
        # only a class of its own (a wrapper that forwards other attributes may change mocap_bodies)
        self._mocap_split: Callable[[], tuple[int, str, Any, Any, tuple[BodyPose, ...]]] | None = \
            physics.mocap_split if hasattr(type(physics), "mocap_split") else None  # type: ignore[attr-defined]
        # ... and, where the physics compiles the datagram itself (QuadArmPhysics.mocap_frame, numba), from that
        self._mocap_frame: Callable[[int, int], bytes | None] | None = \
            physics.mocap_frame if hasattr(type(physics), "mocap_frame") else None  # type: ignore[attr-defined]
        self._calls: deque[_Call[Any]] = deque()
        _HOT_FIELDS(b"")  # load (or compile) the decode kernel now, not at the first datagram of a real-time run
        self.cpu_latency_held = False  # the current or last ``run`` holds the config's PM QoS request (kernel took it)

    # ------------------------------------------------------------------ addresses, stats
    @property
    def mavlink_address(self) -> tuple[str, int]:
        host, port = self._mav_sock.getsockname()[:2]
        return (str(host), int(port))

    @property
    def mocap_target(self) -> tuple[str, int]:
        return self.config.mocap.target

    def signing_clock(self) -> Callable[[], float] | None:
        """The clock MAVLink signing timestamps follow: simulated time in lockstep, None (wall clock) else."""
        return (lambda: self._step * self._dt) if self.config.lockstep else None

    @property
    def t_sim_s(self) -> float:
        return self._step * self._dt

    def stats(self) -> SimStats:
        return SimStats(self.t_sim_s, self._frames_sent, self.streamer.frames_dropped, self._mav_in + self._fast_in,
                        self._mav_bad, self._mav_out, self._acks, self._blocked_s, self._overruns, tuple(self._peers),
                        self._fast_in, self._skipped, self._flag_passes)

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Run the loop in a daemon thread until ``stop()``."""
        if self._thread is not None:
            raise RuntimeError("SimVehicle already started")
        self._thread = threading.Thread(target=self._thread_main, name="sim-vehicle", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()

    def join(self, timeout_s: float = 5.0) -> bool:
        """Wait for the thread; True if it ended. Closes the sockets once it has."""
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                return False
        self.close()
        return True

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._mav_sock.close()
            self._mocap_sock.close()

    def __enter__(self) -> SimVehicle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.join()

    def call(self, fn: Callable[[Any], T], timeout_s: float = 5.0) -> T:
        """Run ``fn(physics)`` on the loop thread between physics steps and return its result.

        The thread-safe way to touch the physics while the vehicle runs (spawn a load, read the
        gripper tip, change disturbances). In lockstep it runs while simulated time is stopped, so
        runs stay deterministic. Without a running thread it runs here and now.
        """
        th = self._thread
        if th is None or not th.is_alive():
            return fn(self.physics)
        c: _Call[T] = _Call(fn)
        self._calls.append(c)
        if not c.done.wait(timeout_s):
            raise TimeoutError("SimVehicle.call: the loop did not run the call in time")
        if c.exc is not None:
            raise c.exc
        return c.result  # type: ignore[return-value]

    def _run_calls(self) -> None:
        while self._calls:
            c = self._calls.popleft()
            try:
                c.result = c.fn(self.physics)
            except Exception as exc:  # handed back to the caller
                c.exc = exc
            c.done.set()

    def _thread_main(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # surfaced to the owner through .error
            self.error = exc
            raise
        finally:
            self._stop.set()
            self._run_calls()  # nobody waits forever on a dead loop

    def run(self, until_s: float | None = None) -> None:
        """Run the loop in this thread until ``stop()`` (or simulated time ``until_s``)."""
        end_step = None if until_s is None else int(round(until_s / self._dt))
        with CpuLatencyHold(self.config.cpu_latency_us, "SimVehicleConfig.cpu_latency_us") as hold:
            self.cpu_latency_held = hold.held
            if self._step == 0 and self._k == 0:
                self._autopilot_tick()
            while not self._stop.is_set():
                if end_step is not None and self._step >= end_step:
                    break
                self._advance_one_event()

    # ------------------------------------------------------------------ the loop
    def _advance_one_event(self) -> None:
        if self._calls:
            self._run_calls()
        step, ap_steps = self._step, self._ap_steps
        next_ap = (step // ap_steps + 1) * ap_steps
        next_cap = int(round(self._k * self._frame_steps))  # the next mocap capture step
        nxt = next_ap if next_ap < next_cap else next_cap
        pending = self._pending
        if pending and pending[0][0] < nxt:
            nxt = pending[0][0]
        n = nxt - step
        if n > 0:
            ap = self.autopilot
            if nxt == next_ap and self._one_call and self.skip_silent_passes:
                time_after = self._time_after
                assert time_after is not None  # _one_call
                # the pass at next_ap will be skipped if the state then is airborne and not crashed: let one physics
                # call run through it to the next event, the physics stopping there if it cannot be sure
                end = next_ap + ap_steps
                if next_cap < end:
                    end = next_cap
                if pending and pending[0][0] < end:
                    end = pending[0][0]
                if end > nxt:
                    t_probe = time_after(n)
                    # the pass at `end` too, when it would be skipped as well: that implies the one at t_probe (the
                    # same state, an earlier time: the RC timeout, the GCS failsafe and the stream schedule only come
                    # due later), so one check covers both; it is skipped below if the flags at `end` allow it
                    t_end = time_after(end - step) if end % ap_steps == 0 else -1.0
                    both = t_end >= 0.0 and ap.would_skip_pass(t_end)
                    if both or ap.would_skip_pass(t_probe):
                        if self.physics.step(ap.flight, ap.servo, end - step, n) > n:  # type: ignore[call-arg, operator]
                            # only the physics ran since would_skip_pass said yes, and it vouches for the flags at
                            # t_probe (airborne, not crashed): skip_silent_pass's own check would repeat the answer
                            self._latest_stale = True
                            self._step = end
                            if both:
                                flags = self._pass_flags
                                assert flags is not None  # _time_after is set only with pass_flags
                                _, crashed, on_ground = flags()
                                if not crashed and not on_ground:
                                    # the pass at t_probe and _autopilot_tick at `end` (skip_silent_pass(t_end, False,
                                    # False), checked above): skip_checked_pass(t_probe) then (t_end) in one call, the
                                    # second sets every field the first does, to the later time
                                    ap.skip_checked_pass(t_end)
                                    self._skipped += 2
                                    self._after_step(next_cap, False)
                                    return
                            ap.skip_checked_pass(t_probe)
                            self._skipped += 1
                        else:
                            self._step = nxt
                        self._after_step(next_cap, True)
                        return
            self.physics.step(ap.flight, ap.servo, n)
            self._step = nxt
            send_due = bool(pending) and pending[0][0] == nxt or (nxt == next_cap and self._latency_steps == 0)
            if not self._lockstep and not send_due:
                # pace to the wall clock; before a mocap send the spin in _send_frame does it, after the
                # autopilot pass and the capture have been computed ahead of the deadline
                self._wait_wall(self._step * self._dt, spin=False)
        self._after_step(next_cap, n > 0)

    def _after_step(self, next_cap: int, stepped: bool) -> None:
        """At the step just reached: the autopilot pass if due, the mocap capture, the sends due."""
        if stepped and self._step % self._ap_steps == 0:
            self._autopilot_tick()
        if self._step == next_cap:
            encode = self._mocap_frame
            cf = self.streamer.capture_encoded(self._step * self._dt, encode) \
                if encode is not None and self.compiled_mocap else None
            if cf is None:
                split = self._mocap_split
                if split is not None:
                    cf = self.streamer.capture_split(self._step * self._dt, *split())
                else:
                    cf = self.streamer.capture(self._step * self._dt, self.physics.mocap_bodies())
            self._k += 1
            if self._latency_steps == 0 and not self._pending:
                self._send_frame(cf)  # due now, nothing queued before it: what the queue would do, without it
                return
            self._pending.append((self._step + self._latency_steps, cf))
        while self._pending and self._pending[0][0] == self._step:
            _, cf = self._pending.popleft()
            self._send_frame(cf)

    def _autopilot_tick(self) -> None:
        flags = self._pass_flags
        if flags is not None and self.skip_silent_passes:
            t_s, crashed, on_ground = flags()
            done = self.autopilot.pass_from_flags(t_s, crashed, on_ground)  # skip_silent_pass, else update_from_flags
            if done == 1:
                self._latest_stale = True  # a steady pass that sends nothing: no PhysicsState built
                self._skipped += 1
                return
            if done:
                self._latest_stale = True  # a full STABILIZE/ACRO pass, no telemetry due: no PhysicsState either
                self._flag_passes += 1
                if self.autopilot._out.packets:  # noqa: SLF001 - _flush's own test, without the call
                    self._flush()
                return
        st = self.physics.state()
        self._latest_state = st
        self._latest_stale = False
        self.autopilot.update(st)
        self._flush()

    @property
    def latest_state(self) -> PhysicsState | None:
        """The physics state at the autopilot's last pass: an immutable snapshot, safe to read from other threads.

        After passes the autopilot skipped (steady, nothing sent: ``ArduCopterSim.skip_silent_pass``) it is read
        from the physics now (``QuadArmPhysics.state`` takes the physics' lock).
        """
        if self._latest_stale:
            return self.physics.state()
        return self._latest_state

    def _send_frame(self, cf: CapturedFrame) -> None:
        payload = cf.payload
        if payload is None:
            return  # a lost frame is not waited for in lockstep (the GCS never saw it); its packets are read at the
            # next wait, never at a wall-clock-dependent moment, so runs stay deterministic
        lockstep = self._lockstep
        if not lockstep:
            self._wait_wall(self._step * self._dt, spin=True)
        try:
            self._mocap_sock.sendto(payload, self._mocap_target)
        except OSError:
            pass  # nobody listening yet / buffer full: a lost datagram, as on a real network
        self.send_times_s.append(time.perf_counter())
        self._frames_sent += 1
        if lockstep:
            self._wait_ack(cf.t_capture_us * 1000)

    # ------------------------------------------------------------------ real time
    def _wait_wall(self, t_sim_s: float, spin: bool) -> None:
        now = time.perf_counter()
        if self._wall0 is None:
            self._wall0 = now - t_sim_s
        deadline = self._wall0 + t_sim_s
        if now - deadline > self.config.max_lag_s:
            self._overruns += 1
            self._wall0 = now - t_sim_s
            return
        guard = SPIN_S if spin else 0.0
        while not self._stop.is_set():
            remaining = deadline - time.perf_counter()
            if remaining <= guard:
                break
            self._poll_mavlink(min(remaining - guard, self.config.poll_s))
        if spin:
            while time.perf_counter() < deadline:
                pass
        else:
            self._poll_mavlink(0.0)

    # ------------------------------------------------------------------ lockstep
    def _wait_ack(self, t_k_ns: int) -> None:
        while self._acked_ns < t_k_ns and not self._stop.is_set():
            if self._poller is not None:
                self._poll_ack(t_k_ns)
            else:
                self._poll_mavlink(self.config.poll_s, until_ack_ns=t_k_ns)
            if self._calls:
                self._run_calls()
        self._acks += 1
        ap = self.autopilot
        if ap._changed_flag:  # noqa: SLF001 - take_inputs_changed(), without the call
            ap._changed_flag = False  # noqa: SLF001
            # commands that arrived before the ack act from t_k on (update is idempotent at equal time)
            self._autopilot_tick()

    def _poll_ack(self, t_k_ns: int) -> None:
        """One lockstep wait: ``_poll_mavlink(poll_s, until_ack_ns=t_k_ns)`` on the registered poll object, without
        the real-time branches: block up to ``poll_s``, apply the datagrams in arrival order, return once the ack is
        in (or nothing more is there: the caller polls again). A hot datagram from a known peer whose parser holds no
        partial packet (``_hot_parsers``) goes straight to ``_on_hot`` (what ``_on_datagram`` does with it, without
        its own call and checks)."""
        pc = time.perf_counter
        t0 = pc()
        r = self._poller.poll(self._poll_ms)
        self._blocked_s += pc() - t0
        if not r:
            return
        recvfrom = self._mav_sock.recvfrom
        hot_parsers = self._hot_parsers if self.fast_inbound and not self._signed_link else {}
        while True:
            try:
                data, addr = recvfrom(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on a UDP socket
            parser = hot_parsers.get(addr)
            if parser is not None:
                hot = _HOT_FIELDS(data)
                if hot[0] != NOT_HOT:
                    self._on_hot(hot, len(data), parser, addr)
                    if self._acked_ns >= t_k_ns:
                        return
                    continue
            self._on_datagram(data, addr, True)
            if self._acked_ns >= t_k_ns:
                return

    # ------------------------------------------------------------------ MAVLink I/O
    def _poll_mavlink(self, timeout_s: float, until_ack_ns: int | None = None) -> None:
        """Read and apply datagrams; returns after ``timeout_s``, or as soon as the lockstep ack is in."""
        first = True
        while True:
            if first and timeout_s > 0:
                t0 = time.perf_counter()
                if self._poller is not None and until_ack_ns is not None:
                    # the lockstep wait (poll_s): a registered poll object costs ~1 us less than select; not for the
                    # real-time waits, poll's timeout is in whole milliseconds
                    r = self._poller.poll(timeout_s * 1e3)
                else:
                    r = select.select([self._mav_sock], [], [], timeout_s)[0]
                if until_ack_ns is not None:
                    self._blocked_s += time.perf_counter() - t0
                if not r:
                    return
            first = False
            try:
                data, addr = self._mav_sock.recvfrom(RECV_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on a UDP socket
            self._on_datagram(data, addr)  # AF_INET: (host str, port int), as the peers are kept
            if until_ack_ns is not None and self._acked_ns >= until_ack_ns:
                return

    def _on_datagram(self, data: bytes, addr: tuple[str, int], not_hot: bool = False) -> None:
        """Apply one datagram; ``not_hot``: the caller found it is not one for ``_on_hot`` (``_poll_ack``)."""
        if not not_hot and self.fast_inbound and not self._signed_link:
            parser = self._hot_parsers.get(addr)
            if parser is not None:
                hot = _HOT_FIELDS(data)  # the per-frame RC override / TIMESYNC: fields only, no message object
                if hot[0] != NOT_HOT:
                    self._on_hot(hot, len(data), parser, addr)
                    return
        parser = self._parsers.get(addr)
        if parser is None:
            if len(self._parsers) >= 4 * MAX_PEERS:
                self._parsers.clear()
                self._hot_parsers.clear()
            parser = mavlink2.MAVLink(None, srcSystem=0, srcComponent=0)
            parser.robust_parsing = True
            if self.config.signing_key is not None:
                parser.signing.secret_key = self.config.signing_key
                parser.signing.allow_unsigned_callback = _unsigned_ok
            self._parsers[addr] = parser
        try:
            msgs = decode_datagram(parser, data)  # parse_buffer's result; one-packet datagrams fast
        except Exception:  # pymavlink raises MAVError (and others) on malformed input
            msgs = None
        if parser.buf_len() == 0:
            self._hot_parsers[addr] = parser
        else:
            self._hot_parsers.pop(addr, None)  # a partial packet: this peer's next datagrams go through pymavlink
        if msgs is None:
            self._mav_bad += 1
            return
        good = False
        bad = False
        gcs = self.autopilot.gcs_sysid
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                bad = True
                continue
            good = True
            self._mav_in += 1
            self.autopilot.handle(m)
            if m.get_type() == "TIMESYNC" and m.tc1 == 0 and m.get_srcSystem() == gcs:
                self._acked_ns = max(self._acked_ns, int(m.ts1))
        if bad or not msgs and data:
            self._mav_bad += 1
        if good and addr not in self._peers:
            self._add_peer(addr)
        self._flush()
        if self.autopilot.reboot_requested:  # after its ACK went out
            self.physics.clear_crash()
            self.autopilot.reboot()
            self._flush()

    def _on_hot(self, hot: tuple[int, ...], n_bytes: int, parser: Any, addr: tuple[str, int]) -> None:
        """What ``_on_datagram`` does for one of the hot messages, through the autopilot's field handlers
        (``hot``: ``mavlink_fast.hot_fields``' tuple)."""
        msg_id, src_system = hot[0], hot[1]
        parser.total_bytes_received += n_bytes  # the counters pymavlink's parser would have kept
        parser.total_packets_received += 1
        self._fast_in += 1  # (stats' mavlink_in counts them too: _mav_in + _fast_in)
        ap = self.autopilot
        if msg_id == _RC_OVERRIDE_ID:  # chan1_raw..chan8_raw, target_system
            ap.handle_rc_override(src_system, hot[10], hot[2:10])
        else:
            tc1, ts1 = hot[2], hot[3]
            ap.handle_timesync(src_system, tc1, ts1)
            if tc1 == 0 and src_system == ap.params.view.gcs_sysid and ts1 > self._acked_ns:  # ap.gcs_sysid
                self._acked_ns = ts1
        if addr not in self._peers:
            self._add_peer(addr)
        if ap._out.packets:  # noqa: SLF001 - _flush's own test, without the call
            self._flush()

    def _add_peer(self, addr: tuple[str, int]) -> None:
        self._peers.append(addr)  # (bounded: the oldest peer goes first)
        self._dests = tuple(dict.fromkeys((*self._peers, *self._gcs_targets)))

    def _flush(self) -> None:
        if not self.autopilot._out.packets:  # noqa: SLF001 - checked without a call (3 per lockstep frame)
            return
        pkts = self.autopilot.drain()
        dests = self._dests
        if not dests:
            return  # nobody to talk to yet (like a serial port with nothing attached)
        for p in pkts:
            for d in dests:
                try:
                    self._mav_sock.sendto(p, d)
                except OSError:
                    pass  # unreachable peer: UDP semantics
            self._mav_out += 1


def _resolve_udp(host: str, port: int) -> tuple[str, int]:
    """An IPv4 UDP address as ``recvfrom`` reports it (a name resolved once; an unresolvable one kept as given)."""
    try:
        return socket.gethostbyname(host), int(port)
    except OSError:
        return host, int(port)


def _unsigned_ok(_mav: Any, msg_id: int) -> bool:
    """Signed link: only RADIO_STATUS may arrive unsigned (as ArduPilot)."""
    return bool(msg_id == mavlink2.MAVLINK_MSG_ID_RADIO_STATUS)


def sign_mavlink(mav: Any, key: bytes, link_id: int = 0, sim_clock_s: Callable[[], float] | None = None) -> None:
    """The vehicle side of MAVLink 2 signing on a pymavlink ``MAVLink`` (ArduPilot after SETUP_SIGNING).

    Timestamps follow the wall clock, or ``sim_clock_s`` (lockstep: simulated seconds, from the fixed epoch
    the ground station uses too, so a signed lockstep run is reproducible); ``link.signing.ClockedSigning``."""
    from groundstation.link.signing import LOCKSTEP_EPOCH_10US, WALL_EPOCH_10US, ClockedSigning

    if len(key) != 32:
        raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
    s = (ClockedSigning(time.time, WALL_EPOCH_10US) if sim_clock_s is None
         else ClockedSigning(sim_clock_s, LOCKSTEP_EPOCH_10US))
    s.secret_key = key
    s.link_id = link_id
    s.sign_outgoing = True
    s.allow_unsigned_callback = _unsigned_ok
    mav.signing = s


def boot_params(cfg: PhysicsConfig, rotor_max_thrust_N: Sequence[float] | None = None) -> tuple[tuple[str, float], ...]:
    """The parameters a tuned ArduCopter on this airframe would have (its param file).

    MOT_THST_HOVER is what MOT_HOVER_LEARN converges to for the carried mass (vehicle + arm or bar,
    no load) on the configured battery (``disturbances.learned_hover_demand``: m g / (4 T_max) of T_max at the full
    pack's voltage, through ArduCopter's voltage compensation MOT_BAT_VOLT_MAX/MIN, with the pack's I R sag at the
    hover current), on the true rotors: the thrust mismatch's curve and ``rotor_max_thrust_N`` (the physics'
    seeded rotors, ``QuadArmPhysics.rotor_max_thrust_N``; None: the mismatch's mean scale), as a vehicle that
    has flown in ALT_HOLD learned it. SERVO6/7_MIN/MAX are the fitted arm servo's calibrated PWM range and the gripper's
    open..closed travel.
    """
    hover = min(max(learned_hover_demand(cfg, cfg.carried_mass_kg(), rotor_max_thrust_N), 0.125), 0.6875)
    rl, mo, arm = cfg.rate_loop, cfg.motors, cfg.arm
    def cd(rad: float) -> float:  # rad -> centidegrees
        return math.degrees(rad) * 100.0
    return (
        ("MOT_THST_HOVER", round(hover, 4)), ("MOT_THST_EXPO", mo.mot_thst_expo), ("MOT_SPIN_MIN", mo.mot_spin_min),
        ("MOT_PWM_MIN", float(mo.mot_pwm_min_us)), ("MOT_PWM_MAX", float(mo.mot_pwm_max_us)),
        ("MOT_BAT_VOLT_MAX", mo.mot_bat_volt_max), ("MOT_BAT_VOLT_MIN", mo.mot_bat_volt_min),
        ("ATC_ANG_RLL_P", rl.angle_p[0]), ("ATC_ANG_PIT_P", rl.angle_p[1]), ("ATC_ANG_YAW_P", rl.angle_p[2]),
        ("ATC_ACCEL_R_MAX", round(cd(rl.accel_max_rad_s2[0]))), ("ATC_ACCEL_P_MAX", round(cd(rl.accel_max_rad_s2[1]))),
        ("ATC_ACCEL_Y_MAX", round(cd(rl.accel_max_rad_s2[2]))),
        # SERVO6/7 limits: the arm servo's calibrated range (0..pi) and the gripper's open..closed travel
        ("SERVO6_MIN", math.floor(min(arm.servo_pwm_at_0_us, arm.servo_pwm_at_pi_us))),
        ("SERVO6_MAX", math.ceil(max(arm.servo_pwm_at_0_us, arm.servo_pwm_at_pi_us))),
        ("SERVO7_MIN", math.floor(min(arm.gripper_pwm_open_us, arm.gripper_pwm_closed_us))),
        ("SERVO7_MAX", math.ceil(max(arm.gripper_pwm_open_us, arm.gripper_pwm_closed_us))),
    )
