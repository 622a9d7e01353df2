"""Build the runtime from ``Settings``: link, mocap source, estimator, recorder, command queue, loop.

``build_runtime(settings)`` wires the real pieces (MAVLink link from ``settings.link``, the mocap
source from the factory, the estimator from ``settings.estimator``); tests and benchmarks may pass
their own ``link``/``mocap``. Nothing opens a socket until ``Runtime.start()``. ``Runtime`` is what
the FastAPI lifespan owns (groundstation.api).
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import os
import sys
from dataclasses import dataclass, field

from groundstation.commands_api import CommandQueue
from groundstation.estimator import make_estimator
from groundstation.interfaces import MocapSource, VehicleLink
from groundstation.loop import ControlLoop, LockstepClock, MonotonicClock
from groundstation.recorder import Recorder
from groundstation.settings import Settings

log = logging.getLogger(__name__)

SWITCH_INTERVAL_S = 0.0005  # sys.setswitchinterval while the runtime runs (the interpreter's default: 5 ms)


class Preflight:
    """Reads and checks the vehicle's parameters once the link is up (the link's ``preflight``).

    ``problems()`` is what the supervisor sees: () when the check passed (or the link cannot
    check), else the reasons (parameters not read yet, ACRO_TRAINER on, ...).
    """

    def __init__(self, link: VehicleLink) -> None:
        self._link = link
        self._problems: tuple[str, ...] = ("vehicle parameters not read yet",)
        self._task: asyncio.Task[None] | None = None
        if not hasattr(link, "preflight"):
            self._problems = ()

    def problems(self) -> tuple[str, ...]:
        return self._problems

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


def set_realtime(priority: int) -> tuple[int, int] | None:
    """SCHED_FIFO at ``priority`` for the calling thread (the event loop's: the control loop and the REST
    handlers), with SCHED_RESET_ON_FORK so that every thread or process it starts afterwards (recorder writer,
    executor, viser, the fake vehicle) is scheduled normally. Returns the (policy, priority) to restore, or None
    when ``priority`` is 0, the platform has no SCHED_FIFO, or permission is missing (then a warning: the loop
    runs at normal priority)."""
    if priority <= 0:
        return None
    if not hasattr(os, "SCHED_FIFO"):
        log.warning("loop.realtime_priority=%d: no SCHED_FIFO on this platform; normal scheduling", priority)
        return None
    try:
        before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except OSError as exc:  # EPERM without CAP_SYS_NICE / an RT budget
        log.warning("loop.realtime_priority=%d refused (%s); normal scheduling", priority, exc.strerror or exc)
        return None
    return before


def restore_scheduling(before: tuple[int, int]) -> None:
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, before[0], os.sched_param(before[1]))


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
    _sched_before: tuple[int, int] | None = None  # (policy, priority) before set_realtime, restored at stop

    async def start(self) -> None:
        # Everything imported and built so far lives for the whole run: move it out of the cyclic
        # collector's reach so a full collection never walks it (a multi-ms pause inside a tick).
        gc.collect()
        gc.freeze()
        # Another Python thread (recorder writer, viser's server and scene threads) holding the GIL when a tick
        # falls due keeps it up to the switch interval (5 ms by default): ask for it back after 0.5 ms.
        self._switch_interval_s = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval_s, SWITCH_INTERVAL_S))
        self._sched_before = set_realtime(self.settings.loop.realtime_priority)
        await self.loop.start()
        self.preflight.start()

    async def stop(self, land_first: bool = True, land_timeout_s: float = 60.0) -> None:
        """Land and disarm a flying vehicle first (``land_first``), then stop everything."""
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
        self.recorder.wait(30.0)
        if self._switch_interval_s is not None:
            sys.setswitchinterval(self._switch_interval_s)
            self._switch_interval_s = None
        if self._sched_before is not None:
            restore_scheduling(self._sched_before)
            self._sched_before = None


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
    preflight = Preflight(link)
    loop = ControlLoop(settings, link, mocap, make_estimator(settings.estimator), commands, recorder, clock,
                       preflight.problems, preflight.restart, make_mocap_source)
    return Runtime(settings, commands, loop, recorder, link, mocap, preflight)
