"""Build the runtime from ``Settings``: link, mocap source, estimator, recorder, command queue, loop.

``build_runtime(settings)`` wires the real pieces (MAVLink link from ``settings.link``, the mocap
source from the factory, the estimator from ``settings.estimator``); tests and benchmarks may pass
their own ``link``/``mocap``. Nothing opens a socket until ``Runtime.start()``. ``Runtime`` is what
the FastAPI lifespan owns (groundstation.api).

``Runtime.start()`` runs the control loop on its own thread (``LoopThread``, "gs-loop") with its own asyncio
event loop: the link, the mocap source, the preflight, the command queue's consumer and every tick live
there, so nothing the REST server's event loop runs (JSON encoding, websockets, fifty clients) can delay a
tick (docs/runtime.md §Concurrency rule). ``start(own_thread=False)`` runs them on the caller's event loop
instead: the lockstep harness does, so that a test's gate and its commands interleave with the frames exactly.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

from groundstation.commands_api import CommandQueue, SubmitCalls
from groundstation.cpu_latency import release_cpu_latency
from groundstation.estimator import make_estimator
from groundstation.interfaces import MocapSource, VehicleLink
from groundstation.loop import ControlLoop, LockstepClock, MonotonicClock
from groundstation.recorder import Recorder, connect_traffic
from groundstation.sched import (
    LinuxSched,
    RunawayGuard,
    SchedGrant,
    SchedOS,
    apply_scheduling,
    request_from_settings,
)
from groundstation.settings import Settings

log = logging.getLogger(__name__)

SWITCH_INTERVAL_S = 0.0001  # sys.setswitchinterval while the runtime runs (the interpreter's default: 5 ms)
LOOP_THREAD_NAME = "gs-loop"
THREAD_BOOST_PERIOD_S = 1.0  # Runtime.boost_other_threads re-run for threads started since, s
_T = TypeVar("_T")


PREARM_WAIT = ("waiting for autopilot pre-arm checks (the vehicle reports them failing in SYS_STATUS; its "
               "STATUSTEXTs say which)",)


class Preflight:
    """Reads and checks the vehicle's parameters once the link is up (the link's ``preflight``).

    ``problems()`` is what the supervisor sees: () when the check passed (or the link cannot
    check), else the reasons (parameters not read yet, ACRO_TRAINER on, ...).
    """

    def __init__(self, link: VehicleLink) -> None:
        self._link = link
        self._problems: tuple[str, ...] = ("vehicle parameters not read yet",)
        self._task: asyncio.Task[None] | None = None
        self._prearm: Callable[[], bool | None] | None = getattr(link, "prearm_ok", None)
        if not hasattr(link, "preflight"):
            self._problems = ()

    def problems(self) -> tuple[str, ...]:
        """The parameter check's errors; once it passed, the autopilot's own pre-arm state (SYS_STATUS): while
        its checks fail, arming would only be refused (ArduCopter: ~24 s after boot)."""
        if self._problems:
            return self._problems
        prearm = self._prearm
        if prearm is not None and prearm() is False:
            return PREARM_WAIT
        return ()

    def start(self) -> None:
        if hasattr(self._link, "preflight"):
            self._task = asyncio.create_task(self._run(), name="gs-preflight")

    def restart(self) -> None:
        """Check again from the start (``ReconnectLink``: the vehicle may have rebooted, or be another one, with
        other parameters); until the new check passes, ``problems()`` holds arming back. Loop thread only."""
        if not hasattr(self._link, "preflight"):
            return
        if self._task is not None:
            self._task.cancel()
        self._problems = ("vehicle parameters not read yet",)
        self._task = asyncio.create_task(self._run(), name="gs-preflight")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task

    async def _run(self) -> None:
        while True:
            if self._link.status().connected:
                try:
                    report = await self._link.preflight()  # type: ignore[attr-defined]
                except Exception as exc:
                    self._problems = (f"preflight failed: {exc!r}",)
                    await asyncio.sleep(2.0)
                    continue
                errors = tuple(f"{i.name}: {i.message}" for i in report.issues if i.severity.value == "error")
                self._problems = errors
                if not errors:
                    return
                await asyncio.sleep(5.0)  # re-check (the operator may fix parameters)
            else:
                await asyncio.sleep(0.2)


def stall_limit_s(settings: Settings) -> float:
    """A loop that published nothing for this long has stalled (``failure()``, ``GET /health`` 503), s: 2 s, or
    3 tick periods at a slow configured rate."""
    rate = settings.loop.rate_hz
    return max(2.0, 3.0 / rate) if rate > 0 else 2.0


def restore_scheduling(before: tuple[int, int]) -> None:
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, before[0], os.sched_param(before[1]))


def restore_threads(saved: dict[int, tuple[int, int]]) -> None:
    """Undo ``boost_threads`` (threads that ended meanwhile are skipped)."""
    for tid, (policy, prio) in saved.items():
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, policy, os.sched_param(prio))


class LoopThread:
    """The control loop's own thread and asyncio event loop.

    ``start()`` returns once the event loop runs; ``run(coro)`` runs a coroutine there and awaits its result
    from the caller's event loop (``run_coroutine_threadsafe`` + ``wrap_future``: cancelling the caller's await
    cancels it there too); ``stop()`` stops the event loop, cancels what is left on it, closes it and joins
    the thread (bounded). A daemon thread: a forced exit (third Ctrl-C) is never held up by it.
    """

    def __init__(self, name: str = LOOP_THREAD_NAME) -> None:
        self.name = name
        self._aloop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self.ident: int | None = None

    @property
    def native_id(self) -> int | None:
        """The OS thread id (for scheduling calls), None before ``start``."""
        return self._thread.native_id if self._thread is not None else None

    @property
    def event_loop(self) -> asyncio.AbstractEventLoop:
        if self._aloop is None:
            raise RuntimeError("LoopThread not started")
        return self._aloop

    def is_alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self, timeout_s: float = 10.0) -> asyncio.AbstractEventLoop:
        self._thread = threading.Thread(target=self._main, name=self.name, daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s) or self._aloop is None:
            raise RuntimeError(f"the control loop thread did not start within {timeout_s} s")
        return self._aloop

    def _main(self) -> None:
        aloop = asyncio.new_event_loop()
        asyncio.set_event_loop(aloop)
        self._aloop = aloop
        self.ident = threading.get_ident()
        aloop.call_soon(self._ready.set)
        try:
            aloop.run_forever()
        finally:
            try:
                pending = [t for t in asyncio.all_tasks(aloop) if not t.done()]
                for t in pending:
                    t.cancel()
                if pending:
                    aloop.run_until_complete(asyncio.wait(pending, timeout=5.0))
                aloop.run_until_complete(aloop.shutdown_asyncgens())
                aloop.run_until_complete(asyncio.sleep(0))  # callbacks submitted meanwhile run (and are refused)
            except Exception:
                log.exception("control loop thread: shutdown")
            finally:
                aloop.close()

    async def run(self, coro: Coroutine[Any, Any, _T]) -> _T:
        """Run ``coro`` on the loop thread; await its result on the caller's event loop."""
        try:
            fut = asyncio.run_coroutine_threadsafe(coro, self.event_loop)
        except RuntimeError:  # the event loop is closed
            coro.close()
            raise
        return await asyncio.wrap_future(fut)

    def stop(self, timeout_s: float = 10.0) -> bool:
        """Stop the event loop and join the thread; False when it did not end within ``timeout_s``."""
        aloop, th = self._aloop, self._thread
        if aloop is not None and not aloop.is_closed():
            with contextlib.suppress(RuntimeError):
                aloop.call_soon_threadsafe(aloop.stop)
        if th is not None and th is not threading.current_thread():
            th.join(timeout_s)
            return not th.is_alive()
        return True


class RuntimeHandle(Protocol):
    """What the FastAPI lifespan, REST and the dashboard hold: ``Runtime`` (the loop on a thread of this
    process) or ``loop_process.ProcessRuntime`` (the loop in a process of its own; ``loop.process``)."""

    settings: Settings
    extras: list[object]

    @property
    def commands(self) -> SubmitCalls: ...
    @property
    def loop(self) -> Any: ...  # latest(), on_tick, tasks, mocap_config
    @property
    def recorder(self) -> Any: ...  # status(), list(), path_of(), wait()
    @property
    def realtime(self) -> bool: ...
    @property
    def scheduling(self) -> SchedGrant | None: ...  # what the OS granted the loop (None: not started)
    async def start(self, own_thread: bool = True) -> None: ...
    async def stop(self, land_first: bool = True, land_timeout_s: float = 60.0) -> None: ...
    def boost_other_threads(self) -> int: ...
    def failure(self) -> str: ...


@dataclass
class Runtime:
    settings: Settings
    commands: CommandQueue
    loop: ControlLoop
    recorder: Recorder
    link: VehicleLink
    mocap: MocapSource
    preflight: Preflight
    extras: list[object] = field(default_factory=list)  # e.g. the dashboard handle
    _switch_interval_s: float | None = None  # the interpreter's, restored at stop
    _sched_before: tuple[int, int] | None = None  # (policy, priority) before SCHED_FIFO, restored at stop
    _thread: LoopThread | None = None  # the control loop's thread (None: it runs on the caller's event loop)
    _boosted: dict[int, tuple[int, int]] = field(default_factory=dict)  # native thread id -> policy before
    _boost_lock: threading.Lock = field(default_factory=threading.Lock)
    _boost_task: asyncio.Task[None] | None = None
    _loop_tid: int | None = None  # native id of the thread the control loop runs on (its own, or the caller's)
    _dma_fd: int | None = None  # the open /dev/cpu_dma_latency request (loop.cpu_latency_us), None without one
    own_process: bool = False  # the loop's own process (loop_process.child_main): "auto" scheduling asks for real time
    sched_os: SchedOS = field(default_factory=LinuxSched)  # the OS calls of the scheduling set-up (a fake in tests)
    on_scheduling: Any = None  # called with the new SchedGrant when the runaway guard revokes real time
    _grant: SchedGrant | None = None  # what the OS granted at start (None: not started)
    _runaway: RunawayGuard | None = None

    @property
    def loop_thread(self) -> LoopThread | None:
        """The control loop's own thread while it runs (``start()``), None with ``own_thread=False``."""
        return self._thread

    def failure(self) -> str:
        """"" while the control loop runs (or was never started); else why it does not: its thread died, or (real
        clock) it has published no snapshot for longer than ``stall_limit_s`` (it publishes one a
        tick, and at least every 0.1 s without mocap)."""
        th = self._thread
        if th is not None and not th.is_alive():
            return "the control loop thread died"
        if self._loop_tid is not None and not self.settings.loop.lockstep:
            s = self.loop.latest()
            quiet_s = time.monotonic() - s.t_s
            if s.seq > 0 and quiet_s > stall_limit_s(self.settings):
                return f"the control loop has published nothing for {quiet_s:.1f} s (stalled)"
        return ""

    @property
    def realtime(self) -> bool:
        """True while the control loop's thread runs SCHED_FIFO (``loop.realtime_priority`` granted)."""
        return self._grant is not None and self._grant.realtime and self._loop_tid is not None

    @property
    def scheduling(self) -> SchedGrant | None:
        """What the OS granted the loop at start (policy, priority, nice, CPUs, PM QoS; what was refused and how
        to allow it); None before ``start``."""
        return self._grant

    async def start(self, own_thread: bool = True) -> None:
        """Start the control loop (link, mocap, ticks, command consumer, preflight): on its own thread with
        its own event loop (default), or on the caller's event loop (``own_thread=False``: lockstep harness)."""
        # Everything imported and built so far lives for the whole run: move it out of the cyclic
        # collector's reach so a full collection never walks it (a multi-ms pause inside a tick).
        gc.collect()
        gc.freeze()
        # Another Python thread (the REST server, recorder writer, viser's server and scene threads) holding the
        # GIL when a tick falls due keeps it up to the switch interval (5 ms by default): ask for it back sooner.
        self._switch_interval_s = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval_s, SWITCH_INTERVAL_S))
        if not own_thread:
            await self._start_here()
            return
        th = LoopThread()
        try:
            th.start()
            self._thread = th
            await th.run(self._start_here())
        except BaseException:
            self._thread = None
            th.stop(5.0)
            self._restore_switch_interval()
            raise
        self.boost_other_threads()

    def boost_other_threads(self) -> int:
        """With ``loop.realtime_priority = N`` (N > 1) granted to the loop thread: every other Python thread of the
        process that runs now (the REST server's, the dashboard's, ...) gets SCHED_FIFO N-1 until ``stop``.

        Why: the threads share the GIL. A thread at normal priority holding it can be preempted by the machine's
        other processes while the loop thread waits for it (priority inversion through the GIL: measured, the
        loop thread alone at SCHED_FIFO had a loaded p99 jitter of 4-8 ms, docs/runtime.md §Real-time priority).
        At N-1 a holder runs on until it hands the GIL over (within the switch interval) and the loop, at N,
        still preempts it. Called at ``start``, by the lifespan once the dashboard's threads exist, and every
        ``THREAD_BOOST_PERIOD_S`` on the loop thread for threads started since (recorder writer, worker threads);
        processes started from them run normally (SCHED_RESET_ON_FORK). Returns how many were changed."""
        prio = self._grant.priority if self._grant is not None else 0
        if self._loop_tid is None or not self.realtime or prio <= 1:
            return 0
        with self._boost_lock:
            got = self.sched_os.boost_threads(prio - 1, skip={self._loop_tid, *self._boosted})
            self._boosted.update(got)
        return len(got)

    async def _reboost(self) -> None:
        while True:
            await asyncio.sleep(THREAD_BOOST_PERIOD_S)
            self.boost_other_threads()

    async def _start_here(self) -> None:
        """On the control loop's event loop (its thread): real-time priority for this thread only, then start."""
        os_ = self.sched_os
        req = request_from_settings(self.settings.loop, self.own_process, os_.allowed_cpus())
        if req.priority > 0 and hasattr(os, "sched_getscheduler"):
            with contextlib.suppress(OSError):
                self._sched_before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        grant, self._dma_fd = apply_scheduling(req, os_)
        if not grant.realtime:
            self._sched_before = None
        self._grant = grant
        (log.warning if grant.refused else log.info)("%s", grant.summary())
        if grant.realtime and self.own_process:
            self._runaway = RunawayGuard(nice=min(0, req.nice), on_revoked=self._revoked)
            os_.install_runaway_guard(self._runaway)
        self.loop.set_scheduling(grant.cpu_latency_us is not None)
        self._loop_tid = threading.get_native_id()
        await self.loop.start()
        self.preflight.start()
        if self.realtime and grant.priority > 1:
            self.boost_other_threads()  # own_thread=False in a process of its own (loop_process): its recorder thread
            self._boost_task = asyncio.create_task(self._reboost(), name="gs-thread-priorities")

    def _revoked(self, why: str) -> None:
        """``RunawayGuard``: the process is back at normal scheduling (the loop's thread, signal handler)."""
        if self._grant is not None:
            try:
                nice = self.sched_os.get_nice()  # what the guard could set
            except OSError:
                nice = self._grant.nice
            self._grant = SchedGrant("other", 0, nice, self._grant.cpus, self._grant.cpu_latency_us,
                                     self._grant.refused, why)
            self._sched_before = None
            if self.on_scheduling is not None:
                self.on_scheduling(self._grant)

    async def stop(self, land_first: bool = True, land_timeout_s: float = 60.0) -> None:
        """Land and disarm a flying vehicle first (``land_first``), then stop everything (and the loop thread)."""
        th = self._thread
        try:
            if th is None:
                await self._stop_here(land_first, land_timeout_s)
            elif th.is_alive():
                await th.run(self._stop_here(land_first, land_timeout_s))
        finally:
            if th is not None:
                self._thread = None
                if not th.stop(10.0):
                    log.error("the control loop thread did not stop within 10 s")
            self.recorder.wait(30.0)
            self._restore_switch_interval()
            restore_threads(self._boosted)
            self._boosted = {}
            self._loop_tid = None

    async def _stop_here(self, land_first: bool, land_timeout_s: float) -> None:
        """On the control loop's event loop: land/disarm, stop the recorder, preflight, loop; normal scheduling."""
        if self._boost_task is not None:
            self._boost_task.cancel()
            self._boost_task = None
        try:
            if land_first:
                try:
                    ok = await self.loop.shutdown_safely(land_timeout_s)
                    if not ok:
                        log.error("shutdown: vehicle still armed after %.0f s; releasing the link", land_timeout_s)
                except Exception:
                    log.exception("shutdown landing failed")
            if self.recorder.status().recording:
                self.recorder.stop()
            await self.preflight.stop()
            await self.loop.stop()
        finally:
            if self._sched_before is not None:
                restore_scheduling(self._sched_before)
                self._sched_before = None
            release_cpu_latency(self._dma_fd)  # the PM QoS request ends with its file
            self._dma_fd = None

    def _restore_switch_interval(self) -> None:
        if self._switch_interval_s is not None:
            sys.setswitchinterval(self._switch_interval_s)
            self._switch_interval_s = None


def build_runtime(settings: Settings, link: VehicleLink | None = None, mocap: MocapSource | None = None) -> Runtime:
    clock: MonotonicClock | LockstepClock = LockstepClock() if settings.loop.lockstep else MonotonicClock()
    if link is None:
        from groundstation.link.mavlink import MavlinkLink

        link = MavlinkLink(settings.link, clock)
    from groundstation.mocap.factory import make_mocap_source

    if mocap is None:
        mocap = make_mocap_source(settings.mocap)
    commands = CommandQueue()
    recorder = Recorder(settings.data_dir)
    connect_traffic(link, recorder)  # the MAVLink traffic goes to each recording's .tlog (groundstation/logs/tlog.py)
    preflight = Preflight(link)
    loop = ControlLoop(settings, link, mocap, make_estimator(settings.estimator), commands, recorder, clock,
                       preflight.problems, preflight.restart, make_mocap_source)
    return Runtime(settings, commands, loop, recorder, link, mocap, preflight)
