"""The control loop in a process of its own (``loop.process = true``, the default for ``serve`` and ``demo``).

Why: in one process the control loop's thread shares the interpreter's GIL with the REST server, the telemetry
websockets and viser's threads. A tick that falls due while one of them holds the GIL waits for the hand-over
(up to the switch interval, more when the holder is preempted by another process), so under the issue-8 load
(50 REST clients, 20 telemetry websockets, 5 dashboards) the loop's tail latency and jitter grew with the
clients (docs/runtime.md §Process). Here nothing the clients cause runs in the loop's interpreter.

Layout (docs/runtime.md §Process):

* **Child** ("gs-loop" process, ``multiprocessing`` spawn): ``app.build_runtime(settings)`` exactly as in one
  process: MAVLink link, mocap source, estimator, supervisor, controller, recorder, preflight, command queue,
  on the child's one event loop (``Runtime.start(own_thread=False)``), with ``loop.realtime_priority`` for it.
  It ignores SIGINT/SIGTERM: a Ctrl-C reaches the whole process group, and the landing that follows is the
  parent's to order (``StopRequest``). If the parent dies (kill -9), the child sees the socket close and lands
  and disarms the vehicle by itself, then exits; it never leaves a flying vehicle without commands.
* **Parent** (``ProcessRuntime``): what the REST handlers and the dashboard hold, with the surface of
  ``app.Runtime``: ``commands`` (``submit``/``call``/``call_blocking``), ``loop.latest()`` (the newest snapshot),
  ``loop.on_tick``, ``loop.tasks``, ``loop.mocap_config``, ``recorder`` (status from the snapshots; the files).

The wire is one ``AF_UNIX`` ``SOCK_SEQPACKET`` socket pair: each message is one datagram (no partial reads or
writes, EOF when the other side closes). The first byte is the kind: ``S`` a snapshot, msgpack-encoded with
msgspec into the same frozen dataclasses (~6 µs a snapshot where pickle takes ~60-115 µs); ``P`` a control
message (the dataclasses below, pickled: commands and their outcomes are rare). Both sides send with
``MSG_DONTWAIT``: the child never blocks on a slow parent (a snapshot that does not fit is dropped and the
parent counts the gap in ``Snapshot.seq``; a reply waits in an outbox until the socket drains), and the parent
never blocks on a stuck child (the command is refused with the reason).

Concurrency rule (unchanged in spirit): the child's loop owns all vehicle state; the parent only sends typed
commands and reads immutable snapshots. In the parent one reader thread ("gs-loop-rx") receives; it is the
only writer of the parent's latest-snapshot reference and resolves the command futures.
"""

from __future__ import annotations

import asyncio
import atexit
import concurrent.futures
import contextlib
import gc
import itertools
import logging
import multiprocessing
import os
import pickle
import signal
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from groundstation.app import stall_limit_s
from groundstation.commands_api import Command, CommandOutcome, OutcomeStatus, SubmitCalls
from groundstation.mocap.config import MocapConfig
from groundstation.recorder import list_recordings, recording_path
from groundstation.sched import SchedGrant
from groundstation.settings import Settings
from groundstation.snapshot import RecorderStatus, Snapshot

log = logging.getLogger(__name__)

SOCKET_BUFFER_BYTES = 4 << 20  # SO_SNDBUF/SO_RCVBUF asked for (the kernel caps it at net.core.wmem_max)
MAX_MESSAGE_BYTES = 1 << 20  # the receive buffer per datagram; a snapshot is ~3-10 kB
START_TIMEOUT_S = 60.0  # spawn + imports + link/mocap start, s
STOP_MARGIN_S = 20.0  # on top of the landing timeout, before the child is terminated, s
PROCESS_NAME = "gs-loop"


def keep_off_cpus(cpus: tuple[int, ...]) -> dict[int, set[int]]:
    """Every thread of this process off ``cpus`` (the control loop's), when other CPUs are left; threads started
    later inherit it from their creator. Returns {thread id: its CPUs before} for ``restore_affinity`` (empty:
    unchanged)."""
    if not cpus or not hasattr(os, "sched_setaffinity"):
        return {}
    allowed = set(os.sched_getaffinity(0)) - set(cpus)
    if not allowed:
        return {}
    before: dict[int, set[int]] = {}
    for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else ["0"]:
        with contextlib.suppress(OSError):
            was = set(os.sched_getaffinity(int(tid)))
            os.sched_setaffinity(int(tid), allowed & was or allowed)
            before[int(tid)] = was
    return before


def restore_affinity(before: dict[int, set[int]]) -> None:
    """Undo ``keep_off_cpus`` for the threads still alive (threads started since get the main thread's CPUs)."""
    main = before.get(threading.main_thread().native_id or -1)
    tids = [int(t) for t in os.listdir("/proc/self/task")] if before and os.path.isdir("/proc/self/task") else []
    for tid in tids:
        cpus = before.get(tid, main)
        if cpus:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(tid, cpus)


# --------------------------------------------------------------------------------------- wire messages
@dataclass(frozen=True, slots=True)
class CommandRequest:
    """Parent -> child: one operator command; ``req_id`` pairs it with its ``CommandReply``."""

    req_id: int
    command: Command


@dataclass(frozen=True, slots=True)
class CancelRequest:
    """Parent -> child: the caller of ``req_id`` stopped waiting (its REST call timed out): drop the command if
    the loop has not started it (``ControlLoop`` skips a command whose reply future was cancelled)."""

    req_id: int


@dataclass(frozen=True, slots=True)
class StopRequest:
    """Parent -> child: land and disarm first when ``land_first`` (waiting up to ``land_timeout_s``, s), stop."""

    land_first: bool
    land_timeout_s: float


@dataclass(frozen=True, slots=True)
class Started:
    """Child -> parent: the runtime runs. ``realtime``: SCHED_FIFO granted to the child's loop; ``scheduling``:
    everything granted (and refused)."""

    realtime: bool
    mocap_config: MocapConfig
    pid: int
    scheduling: SchedGrant | None = None


@dataclass(frozen=True, slots=True)
class SchedulingChanged:
    """Child -> parent: the runaway guard took real time back (``sched.RunawayGuard``)."""

    scheduling: SchedGrant


@dataclass(frozen=True, slots=True)
class StartFailed:
    """Child -> parent: ``build_runtime``/``start`` raised; ``error`` is the exception's repr."""

    error: str


@dataclass(frozen=True, slots=True)
class CommandReply:
    req_id: int
    outcome: CommandOutcome
    mocap_config: MocapConfig  # the source in use after the command (SetMocapSource changes it)


@dataclass(frozen=True, slots=True)
class Stopped:
    """Child -> parent, last message: ``disarmed`` False when the landing did not end disarmed in time."""

    disarmed: bool
    snapshots_dropped: int  # snapshots the main process was too slow to take (its views only; the recording has all)


# --------------------------------------------------------------------------------------------- codec
_SNAP_ENCODER = msgspec.msgpack.Encoder()
_SNAP_DECODER = msgspec.msgpack.Decoder(Snapshot)


@dataclass(frozen=True, slots=True)
class SnapshotMsg:
    """A decoded snapshot datagram. ``tick``: published by a tick (``ControlLoop.on_tick``'s), else after a
    command (its effect, shown at once)."""

    snapshot: Snapshot
    tick: bool


def encode_snapshot(s: Snapshot, tick: bool = True) -> bytes:
    """msgpack (msgspec) into the same dataclasses; pickle if a field ever holds what msgpack cannot carry."""
    flag = b"T" if tick else b"C"
    try:
        return b"S" + flag + _SNAP_ENCODER.encode(s)
    except (TypeError, ValueError, OverflowError):
        return b"K" + flag + pickle.dumps(s, protocol=pickle.HIGHEST_PROTOCOL)


def encode_control(msg: object) -> bytes:
    return b"P-" + pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)


def decode(data: bytes | memoryview) -> SnapshotMsg | object:
    """One datagram -> a ``SnapshotMsg`` or a control message (``ValueError`` for an unknown kind)."""
    head, body = bytes(data[:2]), memoryview(data)[2:]
    if head[:1] == b"S":
        return SnapshotMsg(_SNAP_DECODER.decode(body), head[1:] == b"T")
    if head[:1] in (b"K", b"P"):
        obj = pickle.loads(body)  # noqa: S301 - our own child process, over a socketpair nobody else holds
        return SnapshotMsg(obj, head[1:] == b"T") if head[:1] == b"K" else obj
    raise ValueError(f"unknown message kind {head!r}")


def _socket_pair() -> tuple[socket.socket, socket.socket]:
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    for s in (a, b):
        for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
            with contextlib.suppress(OSError):
                s.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER_BYTES)
    return a, b


# ---------------------------------------------------------------------------------------------- child
class GcPacer:
    """The cyclic garbage collector of the loop's process, run only right after a tick.

    CPython collects when allocations pass a threshold, wherever that happens: inside a tick, or between a
    deadline and the tick it wakes (a lockstep flight measured here: generation-0 pauses up to 6 ms, generation-1
    1.4 ms typical and 7.5 ms max on the loaded VM). Here automatic collection is off (``gc.disable``) and
    ``after_tick`` runs the collection CPython would have run (same thresholds, same generation choice; a full
    collection without CPython's extra long-lived-objects condition, so at least as often) once the
    tick's command is sent and its snapshot published: the time until the next tick is the loop's idle time.
    Everything built at start-up is frozen already (``Runtime.start``: ``gc.freeze``), so a collection walks only
    what was allocated since. Ticks come at least every 0.1 s (the idle housekeeping), so nothing accumulates.
    """

    def __init__(self) -> None:
        self._thresholds = gc.get_threshold()
        self.collections = [0, 0, 0]
        self.max_ms = [0.0, 0.0, 0.0]
        self._was_enabled = gc.isenabled()
        gc.disable()

    def after_tick(self) -> None:
        c0, c1, c2 = gc.get_count()
        t0, t1, t2 = self._thresholds
        if t0 <= 0 or c0 <= t0:
            return
        gen = 2 if c2 > t2 else 1 if c1 > t1 else 0  # CPython's choice (gc_collect_generations), oldest first
        start = time.perf_counter()
        gc.collect(gen)
        ms = (time.perf_counter() - start) * 1e3
        self.collections[gen] += 1
        if ms > self.max_ms[gen]:
            self.max_ms[gen] = ms

    def summary(self) -> str:
        return ", ".join(f"gen{g} {n}x max {m:.2f} ms" for g, (n, m) in enumerate(zip(self.collections, self.max_ms,
                                                                                       strict=True)))

    def close(self) -> None:
        if self._was_enabled:
            gc.enable()


class _ChildBridge:
    """Child side of the socket, on the child's event loop: requests in (``add_reader``), snapshots and
    replies out (``MSG_DONTWAIT``; replies that do not fit wait in ``_outbox``, flushed by ``add_writer``)."""

    def __init__(self, sock: socket.socket, aloop: asyncio.AbstractEventLoop) -> None:
        sock.setblocking(False)
        self._sock = sock
        self._aloop = aloop
        self._outbox: list[bytes] = []
        self._writer_on = False
        self.requests: asyncio.Queue[CommandRequest | StopRequest | None] = asyncio.Queue()  # None: parent gone
        self.on_cancel: Any = None  # called with each CancelRequest's req_id (on the child's event loop)
        self.snapshots_dropped = 0
        self.gc: GcPacer | None = None  # set once the runtime runs (child_main)
        self._closed = False
        aloop.add_reader(sock.fileno(), self._on_readable)

    def _on_readable(self) -> None:
        while True:
            try:
                data = self._sock.recv(MAX_MESSAGE_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                data = b""
            if not data:  # the parent closed its end (exited or was killed)
                self._aloop.remove_reader(self._sock.fileno())
                self.requests.put_nowait(None)
                return
            try:
                msg = decode(data)
            except Exception:
                log.exception("control loop process: undecodable request dropped")
                continue
            if isinstance(msg, CommandRequest | StopRequest):
                self.requests.put_nowait(msg)
            elif isinstance(msg, CancelRequest):
                if self.on_cancel is not None:
                    self.on_cancel(msg.req_id)
            else:
                log.error("control loop process: unexpected request %r dropped", type(msg).__name__)

    def send_snapshot(self, s: Snapshot, tick: bool = True) -> None:
        """Latest-wins: a snapshot that does not fit now is dropped (counted, logged). Never raises: it runs
        inside the tick's publish."""
        if self._closed:
            return
        if self._outbox:  # replies first, in order
            self._dropped()
            return
        try:
            self._sock.send(encode_snapshot(s, tick), socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            self._dropped()
        except Exception:  # the parent is gone (the reader sees the EOF), or a snapshot too big
            self._dropped()

    def on_tick(self, s: Snapshot) -> None:
        self.send_snapshot(s, True)
        if self.gc is not None:
            self.gc.after_tick()

    def _dropped(self) -> None:
        self.snapshots_dropped += 1
        if self.snapshots_dropped == 1 or self.snapshots_dropped % 1000 == 0:
            log.warning("control loop process: %d snapshot(s) not delivered to the main process (it fell behind)",
                        self.snapshots_dropped)

    def send_control(self, msg: object) -> None:
        """Never lost while the parent lives: queued when the socket is full, sent in order."""
        if self._closed:
            return
        self._outbox.append(encode_control(msg))
        self._flush()

    def _flush(self) -> None:
        while self._outbox:
            try:
                self._sock.send(self._outbox[0], socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                if not self._writer_on:
                    self._aloop.add_writer(self._sock.fileno(), self._flush)
                    self._writer_on = True
                return
            except OSError:
                self._outbox.clear()  # the parent is gone
                break
            self._outbox.pop(0)
        if self._writer_on:
            self._aloop.remove_writer(self._sock.fileno())
            self._writer_on = False

    async def drain(self, timeout_s: float = 5.0) -> None:
        t_end = time.monotonic() + timeout_s
        while self._outbox and time.monotonic() < t_end:
            await asyncio.sleep(0.01)

    def close(self) -> None:
        self._closed = True
        with contextlib.suppress(Exception):
            self._aloop.remove_reader(self._sock.fileno())
        if self._writer_on:
            with contextlib.suppress(Exception):
                self._aloop.remove_writer(self._sock.fileno())
        self._sock.close()


def portable_settings(settings: Settings) -> dict[str, Any]:
    """``Settings`` as plain values for the child (``load_settings`` builds a local subclass, which does not
    pickle); ``settings_from_portable`` validates them back into an equal ``Settings`` (no environment or file
    read again: the parent's sources already decided every field). Secrets stay ``SecretStr``."""
    return settings.model_dump(mode="python")


def settings_from_portable(values: dict[str, Any]) -> Settings:
    return Settings.model_validate(values)


def child_main(values: dict[str, Any], sock: socket.socket, log_level: int = logging.INFO) -> None:
    """Entry point of the control loop's process (``multiprocessing`` spawn target)."""
    settings = settings_from_portable(values)
    # Ctrl-C goes to the whole process group and systemd's stop to the whole cgroup: the parent orders the
    # landing (StopRequest); the child must not die before it has flown it.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    if not logging.getLogger().handlers:
        logging.basicConfig(level=log_level, format="%(asctime)s %(levelname)s %(name)s [loop process]: %(message)s")
    with contextlib.suppress(AttributeError, OSError):  # the process's name in ps/top
        import ctypes

        ctypes.CDLL(None).prctl(15, PROCESS_NAME.encode(), 0, 0, 0)  # PR_SET_NAME
    asyncio.run(_child_async(settings, sock))


async def _child_async(settings: Settings, sock: socket.socket) -> None:
    from groundstation.app import build_runtime

    aloop = asyncio.get_running_loop()
    bridge = _ChildBridge(sock, aloop)
    try:
        rt = build_runtime(settings)
        rt.own_process = True  # "auto" scheduling: this process is the loop's (sched.request_from_settings)
        rt.on_scheduling = lambda g: bridge.send_control(SchedulingChanged(g))
        await rt.start(own_thread=False)
    except Exception as exc:
        log.exception("control loop process: start failed")
        bridge.send_control(StartFailed(repr(exc)))
        await bridge.drain()
        bridge.close()
        return
    bridge.gc = GcPacer()
    rt.loop.on_tick = bridge.on_tick
    bridge.send_control(Started(rt.realtime, rt.loop.mocap_config, os.getpid(), rt.scheduling))
    stop = StopRequest(land_first=True, land_timeout_s=60.0)
    pending: set[asyncio.Task[None]] = set()
    replies: dict[int, concurrent.futures.Future[CommandOutcome]] = {}  # req_id -> the child loop's reply future
    # withdrawn before their run_command submitted them (a CancelRequest follows its CommandRequest on the
    # ordered socket, so each entry is consumed by its run_command)
    withdrawn: set[int] = set()

    def cancel(req_id: int) -> None:
        fut = replies.get(req_id)
        if fut is None:
            withdrawn.add(req_id)
        else:
            fut.cancel()  # refused once the loop has started it (then its reply comes as usual)

    bridge.on_cancel = cancel

    async def run_command(req: CommandRequest) -> None:
        try:
            fut = rt.commands.submit(req.command)
            replies[req.req_id] = fut
            if req.req_id in withdrawn:  # its CancelRequest came first: the loop drops it like any withdrawn one
                withdrawn.discard(req.req_id)
                fut.cancel()
            try:
                outcome = await asyncio.wrap_future(fut)  # the loop answers every command it runs
            except asyncio.CancelledError:
                task = asyncio.current_task()
                if task is not None and task.cancelling():  # this task is being cancelled (shutdown)
                    raise
                outcome = CommandOutcome(OutcomeStatus.FAILED, "dropped: the caller stopped waiting before it ran")
            finally:
                replies.pop(req.req_id, None)
        except Exception as exc:  # a command that cannot even be queued: the parent gets the reason
            outcome = CommandOutcome(OutcomeStatus.FAILED, f"internal error: {exc!r}")
        bridge.send_snapshot(rt.loop.latest(), False)  # the command's effect, before its reply (as in one process)
        bridge.send_control(CommandReply(req.req_id, outcome, rt.loop.mocap_config))

    try:
        while True:
            req = await bridge.requests.get()
            if req is None:
                log.error("control loop process: the ground station's main process is gone; landing and disarming")
                break
            if isinstance(req, StopRequest):
                stop = req
                break
            task = aloop.create_task(run_command(req), name=f"gs-remote-command-{req.req_id}")
            pending.add(task)
            task.add_done_callback(pending.discard)
    finally:
        rt.loop.on_tick = None
        disarmed = True
        try:
            if stop.land_first:
                disarmed = await rt.loop.shutdown_safely(stop.land_timeout_s)
            await rt.stop(land_first=False)
        except Exception:
            log.exception("control loop process: stop failed")
            disarmed = False
        for t in list(pending):
            t.cancel()
        log.info("control loop process: garbage collections after ticks: %s; snapshots not delivered: %d",
                 bridge.gc.summary(), bridge.snapshots_dropped)
        bridge.gc.close()
        bridge.send_control(Stopped(disarmed, bridge.snapshots_dropped))
        await bridge.drain()
        bridge.close()


# --------------------------------------------------------------------------------------------- parent
class RemoteCommands(SubmitCalls):
    """``submit`` from any thread of the parent: one ``CommandRequest`` datagram; the future resolves with
    the child's ``CommandReply`` (or with a refusal when the child is not running / not reading)."""

    withdraw_is_certain = False  # a CancelRequest may reach the child after its loop started the command

    def __init__(self, owner: ProcessRuntime) -> None:
        self._owner = owner
        self._ids = itertools.count(1)
        self._pending: dict[int, concurrent.futures.Future[CommandOutcome]] = {}
        self._lock = threading.Lock()

    def submit(self, command: Command) -> concurrent.futures.Future[CommandOutcome]:
        fut: concurrent.futures.Future[CommandOutcome] = concurrent.futures.Future()
        why = self._owner.not_running_reason()
        if why:
            fut.set_result(CommandOutcome(OutcomeStatus.REFUSED, why))
            return fut
        with self._lock:
            req_id = next(self._ids)
            self._pending[req_id] = fut
        # a caller that stops waiting (its timeout) cancels ``fut``: the child then drops the command if its loop
        # has not started it (a take-off must not run minutes after its REST call answered 502)
        fut.add_done_callback(lambda f: self._cancelled(req_id) if f.cancelled() else None)
        try:
            self._owner.send(encode_control(CommandRequest(req_id, command)))
        except (BlockingIOError, InterruptedError):
            self._resolve(req_id, CommandOutcome(OutcomeStatus.REFUSED,
                                                 "the control loop process is not taking commands (busy); try again"))
        except Exception as exc:
            self._resolve(req_id, CommandOutcome(OutcomeStatus.REFUSED, f"control loop process unreachable: {exc}"))
        return fut

    def _cancelled(self, req_id: int) -> None:
        with self._lock:
            self._pending.pop(req_id, None)
        try:
            self._owner.send(encode_control(CancelRequest(req_id)))
        except Exception:  # the child is gone or not reading: nothing will run it either way
            log.warning("could not withdraw command %d from the control loop process", req_id)

    def _resolve(self, req_id: int, outcome: CommandOutcome) -> None:
        with self._lock:
            fut = self._pending.pop(req_id, None)
        if fut is not None and not fut.done():
            fut.set_result(outcome)

    def fail_all(self, reason: str) -> None:
        with self._lock:
            pending, self._pending = self._pending, {}
        for fut in pending.values():
            if not fut.done():
                fut.set_result(CommandOutcome(OutcomeStatus.FAILED, reason))


class RemoteLoop:
    """The parent's view of the child's ``ControlLoop``: ``latest()``, ``on_tick``, ``tasks``, ``mocap_config``."""

    def __init__(self, settings: Settings) -> None:
        from groundstation.tasks import default_registry

        self._snapshot = Snapshot()
        self.on_tick: Any = None  # called (reader thread) with each tick's snapshot, like ControlLoop.on_tick
        self.tasks = default_registry()  # the same code-defined registry the child's loop has
        self._mocap_cfg: MocapConfig = settings.mocap
        self.snapshots = 0  # received

    def latest(self) -> Snapshot:
        return self._snapshot

    @property
    def mocap_config(self) -> MocapConfig:
        return self._mocap_cfg


class RemoteRecorder:
    """The recorder runs in the child (it records every tick there); here: its status, as of the latest
    snapshot, and the files in the data directory (``GET /recorder``, downloads, the dashboard's list)."""

    def __init__(self, loop: RemoteLoop, data_dir: Path) -> None:
        self._loop = loop
        self._dir = Path(data_dir)

    def status(self) -> RecorderStatus:
        return self._loop.latest().recorder

    def list(self) -> list[Path]:
        return list_recordings(self._dir)

    def path_of(self, name: str) -> Path | None:
        return recording_path(self._dir, name)

    def wait(self, timeout_s: float = 30.0) -> None:
        """The child's recorder finishes its files before the child exits (``ProcessRuntime.stop`` joins it)."""


@dataclass
class ProcessRuntime:
    """What the FastAPI lifespan owns in process mode: the child process and the parent's views of it."""

    settings: Settings
    extras: list[object] = field(default_factory=list)
    realtime: bool = False  # SCHED_FIFO granted to the child's loop
    scheduling: SchedGrant | None = None  # everything the OS granted the child's loop (from its Started)
    loop_thread: None = None  # no loop thread in this process
    exit_code: int | None = None
    pid: int | None = None

    def __post_init__(self) -> None:
        self.loop = RemoteLoop(self.settings)
        self.commands = RemoteCommands(self)
        self.recorder = RemoteRecorder(self.loop, self.settings.data_dir)
        self._sock: socket.socket | None = None
        self._proc: Any = None
        self._rx: threading.Thread | None = None
        self._started = threading.Event()
        self._stopped = threading.Event()
        self._start_error = ""
        self._failure = ""
        self._stop_reply: Stopped | None = None
        self._send_lock = threading.Lock()
        self._stopping = False
        self._last_rx_s = time.monotonic()  # the last datagram from the child (monotonic clock), s
        self._affinity_before: dict[int, set[int]] = {}  # this process's threads moved off the loop's CPUs

    # -- lifecycle ---------------------------------------------------------------------------------
    async def start(self, own_thread: bool = True) -> None:
        """Spawn the child and wait until its runtime runs (``RuntimeError`` with the child's reason if not)."""
        ours, theirs = _socket_pair()
        ctx = multiprocessing.get_context("spawn")
        proc = ctx.Process(target=child_main, name=PROCESS_NAME, args=(portable_settings(self.settings), theirs,
                                                                        logging.getLogger().getEffectiveLevel()))
        proc.daemon = False  # it must outlive a killed parent long enough to land the vehicle
        proc.start()
        theirs.close()
        self._sock, self._proc, self.pid = ours, proc, proc.pid
        atexit.register(self._at_exit)
        self._rx = threading.Thread(target=self._receive, name="gs-loop-rx", daemon=True)
        self._rx.start()
        t_end = time.monotonic() + START_TIMEOUT_S
        while not self._started.is_set():
            if self._start_error or self._stopped.is_set() or not proc.is_alive() or time.monotonic() > t_end:
                why = self._start_error or (f"exited with code {proc.exitcode}" if not proc.is_alive()
                                            else f"did not start within {START_TIMEOUT_S:g} s")
                await self._reap(5.0)
                raise RuntimeError(f"the control loop process failed to start: {why}")
            await asyncio.sleep(0.02)
        if self.scheduling is not None and self.scheduling.cpus:  # the web side off the loop's CPUs
            self._affinity_before = keep_off_cpus(self.scheduling.cpus)

    async def stop(self, land_first: bool = True, land_timeout_s: float = 60.0) -> None:
        """Land and disarm first (``land_first``), stop the child's runtime, join it (terminated if it hangs)."""
        self._stopping = True
        proc = self._proc
        if proc is None:
            return
        if proc.is_alive() and not self._stopped.is_set():
            with contextlib.suppress(Exception):
                self.send(encode_control(StopRequest(land_first, land_timeout_s)))
            t_end = time.monotonic() + land_timeout_s + STOP_MARGIN_S
            while proc.is_alive() and not self._stopped.is_set() and time.monotonic() < t_end:
                await asyncio.sleep(0.05)
            if self._stop_reply is not None and not self._stop_reply.disarmed:
                log.error("shutdown: the vehicle was still armed after %.0f s", land_timeout_s)
        await self._reap(10.0)

    def _at_exit(self) -> None:
        """The interpreter exits without ``stop`` (an exception in the server): close the socket, so that the
        child lands and disarms by itself, and wait for it (multiprocessing would join it anyway, for ever)."""
        proc, sock = self._proc, self._sock
        if proc is None or not proc.is_alive():
            return
        log.error("exiting without a stop: the control loop process lands and disarms the vehicle first")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
        proc.join(60.0 + STOP_MARGIN_S)
        if proc.is_alive():
            proc.kill()

    async def _reap(self, timeout_s: float) -> None:
        proc = self._proc
        t_end = time.monotonic() + timeout_s
        while proc is not None and proc.is_alive() and time.monotonic() < t_end:
            await asyncio.sleep(0.05)
        if proc is not None and proc.is_alive():
            log.error("the control loop process did not exit; terminating it")
            proc.kill()
            await asyncio.to_thread(proc.join, 5.0)
        if proc is not None:
            self.exit_code = proc.exitcode
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.shutdown(socket.SHUT_RDWR)
        if self._rx is not None:
            await asyncio.to_thread(self._rx.join, 5.0)
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self.commands.fail_all("control loop process stopped")
        atexit.unregister(self._at_exit)
        restore_affinity(self._affinity_before)
        self._affinity_before = {}

    def boost_other_threads(self) -> int:
        """Nothing to do: no thread of this process shares an interpreter with the loop (``Runtime``'s reason)."""
        return 0

    # -- health --------------------------------------------------------------------------------------
    def not_running_reason(self) -> str:
        """"" while the child runs; else why commands cannot reach it."""
        if self._failure:
            return self._failure
        if self._stopping:
            return "control loop stopped"
        if not self._started.is_set():
            return "control loop is not running"
        return ""

    def failure(self) -> str:
        """"" while healthy; the reason once the child died, or when it has sent no snapshot for longer than
        ``stall_limit_s(settings)`` (it publishes one a tick, and at least every 0.1 s without mocap)."""
        if self._failure:
            return self._failure
        if self._started.is_set() and not self._stopping:
            quiet_s = time.monotonic() - self._last_rx_s
            if quiet_s > stall_limit_s(self.settings):
                return f"the control loop process has sent nothing for {quiet_s:.1f} s (stalled)"
        return ""

    # -- wire ----------------------------------------------------------------------------------------
    def send(self, data: bytes) -> None:
        sock = self._sock
        if sock is None:
            raise ConnectionError("control loop process not started")
        with self._send_lock:
            sock.send(data, socket.MSG_DONTWAIT)

    def _receive(self) -> None:
        """Reader thread: snapshots, replies, start/stop notices; on EOF the child is gone."""
        sock = self._sock
        assert sock is not None
        loop = self.loop
        last_seq = 0
        undecodable = 0
        while True:
            try:
                data = sock.recv(MAX_MESSAGE_BYTES)
            except OSError:
                data = b""
            if not data:
                break
            try:
                msg = decode(data)
            except Exception:
                undecodable += 1
                if undecodable == 1 or undecodable % 1000 == 0:
                    log.exception("control loop process: %d undecodable message(s) dropped", undecodable)
                continue
            self._last_rx_s = time.monotonic()
            if isinstance(msg, SnapshotMsg):
                snap = msg.snapshot
                if snap.seq > last_seq:  # newest only (a command's snapshot can repeat a tick's)
                    last_seq = snap.seq
                    loop._snapshot = snap
                    loop.snapshots += 1
                    hook = loop.on_tick
                    if hook is not None and msg.tick:
                        try:
                            hook(snap)
                        except Exception:
                            log.exception("on_tick hook failed")
            elif isinstance(msg, CommandReply):
                loop._mocap_cfg = msg.mocap_config
                self.commands._resolve(msg.req_id, msg.outcome)
            elif isinstance(msg, Started):
                self.realtime, loop._mocap_cfg, self.scheduling = msg.realtime, msg.mocap_config, msg.scheduling
                self._started.set()
            elif isinstance(msg, SchedulingChanged):
                self.realtime, self.scheduling = msg.scheduling.realtime, msg.scheduling
                log.error("%s", msg.scheduling.summary())
            elif isinstance(msg, StartFailed):
                self._start_error = msg.error
            elif isinstance(msg, Stopped):
                self._stop_reply = msg
                self._stopped.set()
        # EOF: the child exited (or its socket broke)
        proc = self._proc
        if proc is not None:
            proc.join(2.0)
        code = proc.exitcode if proc is not None else None
        if not self._stopping and not self._stopped.is_set():
            self._failure = f"the control loop process exited unexpectedly (exit code {code})"
            log.error("%s", self._failure)
        self._stopped.set()
        self.commands.fail_all(self._failure or "control loop process stopped")


def make_runtime(settings: Settings) -> Any:
    """``ProcessRuntime`` when ``settings.loop.process`` (serve, demo), else the in-process ``app.Runtime``."""
    if settings.loop.process:
        return ProcessRuntime(settings)
    from groundstation.app import build_runtime

    return build_runtime(settings)


__all__ = ["CancelRequest", "CommandReply", "CommandRequest", "ProcessRuntime", "RemoteCommands", "RemoteLoop",
           "RemoteRecorder", "SchedulingChanged", "StartFailed", "Started", "StopRequest", "Stopped", "child_main",
           "decode", "encode_control", "encode_snapshot", "make_runtime"]
