"""How the control loop is scheduled: what it asks the OS for, what the OS grants, and what it does when refused.

The loop holds its period under load only if the OS runs it the moment a deadline comes (docs/runtime.md
§Scheduling). By default the loop's own process (``loop.process``, the default for ``serve`` and ``demo``) asks for:

1. its CPU: pinned to one CPU (the last one it may use) when there are two or more, and the server's process (REST,
   websockets, dashboard) kept off it (``loop.cpus``);
2. SCHED_FIFO at ``DEFAULT_RT_PRIORITY`` for the loop's thread (``loop.realtime_priority``): granted with
   CAP_SYS_NICE (root, or ``setcap cap_sys_nice+ep`` on the interpreter), or up to the user's RLIMIT_RTPRIO (an
   ``rtprio`` line in /etc/security/limits.conf); refused, the process runs at ``loop.nice`` (−10) where the OS
   allows that (CAP_SYS_NICE or RLIMIT_NICE), else at the nice it has;
3. a PM QoS CPU-latency request (``loop.cpu_latency_us``, 0 µs: no deep CPU idle while it runs; groundstation/
   cpu_latency.py): root or write access to /dev/cpu_dma_latency.

What was refused is said in one line at start-up (a warning) and in ``GET /health`` (``scheduling``), with how to
allow it. A SCHED_FIFO loop sleeps between its ticks; a runaway one (a bug that never sleeps) is demoted to normal
scheduling by ``RunawayGuard`` (RLIMIT_RTTIME: the kernel signals a real-time thread that ran
``RTTIME_SOFT_S`` without blocking, and kills it at ``RTTIME_HARD_S``), so it cannot starve the machine: this
kernel has real-time throttling off (``sched_rt_runtime_us`` = its period).

The decision is ``apply_scheduling(request, os_)``, with every OS call behind ``SchedOS`` (``LinuxSched`` is the
real one; tests/test_sched_decision.py fakes it).
"""

from __future__ import annotations

import contextlib
import logging
import os
import resource
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Protocol

from groundstation.cpu_latency import CPU_LATENCY_DEVICE

log = logging.getLogger(__name__)

DEFAULT_RT_PRIORITY = 10  # SCHED_FIFO priority of the loop (moderate: below the kernel's threaded IRQs at 50)
DEFAULT_NICE = -10  # the loop's process nice when SCHED_FIFO is refused
DEFAULT_CPU_LATENCY_US = 0  # PM QoS request of the loop's process: no deep CPU idle while it runs
RTTIME_SOFT_S = 1.0  # a real-time thread running this long without blocking is a runaway: demoted (SIGXCPU), s
RTTIME_HARD_S = 5.0  # ... and killed by the kernel if the demotion could not run (a C loop holding the GIL), s
CAP_SYS_NICE = 23


@dataclass(frozen=True, slots=True)
class SchedRequest:
    """What the loop asks for (``request_from_settings``): 0/None/() ask nothing of that kind."""

    priority: int = 0  # SCHED_FIFO priority (0: normal scheduling)
    nice: int = 0  # the nice to run at when SCHED_FIFO is not granted (0: leave it)
    cpus: tuple[int, ...] = ()  # the CPUs to pin the calling process to (()): not pinned
    cpu_latency_us: int | None = None  # PM QoS request (None: none)
    setting_names: tuple[str, str, str, str] = ("loop.realtime_priority", "loop.nice", "loop.cpus",
                                                "loop.cpu_latency_us")


@dataclass(frozen=True, slots=True)
class SchedGrant:
    """What the OS granted; ``refused``: one phrase per refusal, each saying how to allow it."""

    policy: str = "other"  # "fifo" or "other"
    priority: int = 0  # SCHED_FIFO priority granted (0 with "other")
    nice: int = 0  # the loop's nice
    cpus: tuple[int, ...] = ()  # the loop's process pinned to these (()): not pinned
    cpu_latency_us: int | None = None  # PM QoS request held (None: none)
    refused: tuple[str, ...] = ()
    revoked: str = ""  # SCHED_FIFO taken back while running (RunawayGuard), why

    @property
    def realtime(self) -> bool:
        return self.policy == "fifo"

    def summary(self) -> str:
        """One line: what runs, then what was refused and how to allow it."""
        sched = f"SCHED_FIFO {self.priority}" if self.realtime else f"normal scheduling, nice {self.nice}"
        cpus = f"pinned to CPU {','.join(map(str, self.cpus))}" if self.cpus else "not pinned"
        lat = (f"PM QoS cpu latency <= {self.cpu_latency_us} us" if self.cpu_latency_us is not None
               else "no PM QoS request")
        line = f"control loop: {sched}, {cpus}, {lat}"
        if self.revoked:
            line += f"; REVOKED: {self.revoked}"
        if self.refused:
            line += "; refused: " + "; ".join(self.refused)
        return line

    def as_dict(self) -> dict[str, Any]:
        return {"policy": self.policy, "priority": self.priority, "nice": self.nice, "cpus": list(self.cpus),
                "cpu_latency_us": self.cpu_latency_us, "refused": list(self.refused), "revoked": self.revoked,
                "summary": self.summary()}


class SchedOS(Protocol):
    """The OS calls ``apply_scheduling`` makes (``LinuxSched``; a fake in the tests). Each ``set_*`` raises
    ``OSError`` when refused."""

    def has_fifo(self) -> bool: ...
    def cap_sys_nice(self) -> bool: ...
    def rlimit_rtprio(self) -> int: ...
    def rlimit_nice(self) -> int: ...  # RLIMIT_NICE soft: the nice may go down to 20 - this
    def uid_name(self) -> str: ...
    def interpreter(self) -> str: ...
    def set_fifo(self, priority: int) -> None: ...  # the calling thread, SCHED_RESET_ON_FORK
    def get_nice(self) -> int: ...
    def set_nice(self, nice: int) -> None: ...  # every thread of the process
    def allowed_cpus(self) -> tuple[int, ...]: ...
    def pin(self, cpus: tuple[int, ...]) -> None: ...  # every thread of the process
    def request_cpu_latency(self, us: int) -> int: ...  # the request's fd
    def install_runaway_guard(self, guard: RunawayGuard) -> bool: ...
    def boost_threads(self, priority: int, skip: set[int | None]) -> dict[int, tuple[int, int]]: ...


class LinuxSched:
    """``SchedOS`` on this machine."""

    def has_fifo(self) -> bool:
        return hasattr(os, "SCHED_FIFO") and hasattr(os, "sched_setscheduler")

    def cap_sys_nice(self) -> bool:
        try:
            with open("/proc/self/status", encoding="ascii") as f:
                for line in f:
                    if line.startswith("CapEff:"):
                        return bool(int(line.split()[1], 16) >> CAP_SYS_NICE & 1)
        except (OSError, ValueError):
            pass
        return os.geteuid() == 0 if hasattr(os, "geteuid") else False

    def rlimit_rtprio(self) -> int:
        return _soft_limit(getattr(resource, "RLIMIT_RTPRIO", None), 99)

    def rlimit_nice(self) -> int:
        return _soft_limit(getattr(resource, "RLIMIT_NICE", None), 40)

    def uid_name(self) -> str:
        try:
            import pwd

            return pwd.getpwuid(os.geteuid()).pw_name
        except (ImportError, KeyError, OSError):
            return "<user>"

    def interpreter(self) -> str:
        return os.path.realpath(sys.executable)

    def set_fifo(self, priority: int) -> None:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))

    def get_nice(self) -> int:
        return os.getpriority(os.PRIO_PROCESS, 0)

    def set_nice(self, nice: int) -> None:
        for tid in _thread_ids():  # Linux: a nice is per thread
            os.setpriority(os.PRIO_PROCESS, tid, nice)

    def allowed_cpus(self) -> tuple[int, ...]:
        if not hasattr(os, "sched_getaffinity"):
            return ()
        return tuple(sorted(os.sched_getaffinity(0)))

    def pin(self, cpus: tuple[int, ...]) -> None:
        for tid in _thread_ids():
            os.sched_setaffinity(tid, cpus)

    def install_runaway_guard(self, guard: RunawayGuard) -> bool:
        return guard.install()

    def boost_threads(self, priority: int, skip: set[int | None]) -> dict[int, tuple[int, int]]:
        return boost_threads(priority, skip)

    def request_cpu_latency(self, us: int) -> int:
        fd = os.open(CPU_LATENCY_DEVICE, os.O_WRONLY)
        try:
            os.write(fd, int(us).to_bytes(4, sys.byteorder, signed=True))
        except OSError:
            os.close(fd)
            raise
        return fd


def boost_threads(priority: int, skip: set[int | None]) -> dict[int, tuple[int, int]]:
    """SCHED_FIFO ``priority`` (| SCHED_RESET_ON_FORK) for every live Python thread of this process whose native id
    is not in ``skip`` and that is not real-time already; returns {native id: (policy, priority) before}. A thread
    that ended meanwhile, or a refusal (no CAP_SYS_NICE), is skipped."""
    saved: dict[int, tuple[int, int]] = {}
    if not hasattr(os, "SCHED_FIFO"):
        return saved
    for t in threading.enumerate():
        tid = t.native_id
        if tid is None or tid in skip or tid in saved:
            continue
        try:
            before = (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
            if before[0] & 0xFF in (os.SCHED_FIFO, os.SCHED_RR):
                continue
            os.sched_setscheduler(tid, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
        except OSError:
            continue
        saved[tid] = before
    return saved


def _soft_limit(which: int | None, infinite_as: int) -> int:
    if which is None:
        return 0
    try:
        soft = resource.getrlimit(which)[0]
    except (OSError, ValueError):
        return 0
    return infinite_as if soft == resource.RLIM_INFINITY else int(soft)


def _thread_ids() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def auto_cpus(allowed: tuple[int, ...]) -> tuple[int, ...]:
    """The loop's CPU when nothing is configured: the last one this process may use, when there are 2+ (one is
    then left to the server's process); () with one CPU (nothing to spare)."""
    return (max(allowed),) if len(allowed) >= 2 else ()


def request_from_settings(loop: Any, own_process: bool, allowed: tuple[int, ...]) -> SchedRequest:
    """``LoopSettings`` -> what to ask for. ``"auto"`` (the defaults) means the real-time set-up in the loop's
    own process (``own_process``) and nothing on a thread of another process (there every thread of the process
    would need the priority too: docs/runtime.md §Real-time priority; tests and the lockstep harness run so)."""
    prio = loop.realtime_priority
    prio = (DEFAULT_RT_PRIORITY if own_process else 0) if prio == "auto" else int(prio)
    lat = loop.cpu_latency_us
    lat = (DEFAULT_CPU_LATENCY_US if own_process else None) if lat == "auto" else lat
    cpus = loop.cpus
    if cpus == "auto":
        cpus = auto_cpus(allowed) if own_process else ()
    elif not own_process:
        cpus = ()  # explicit CPUs pin the loop's own process only (ProcessRuntime keeps the server off them)
    nice = loop.nice if own_process else 0
    return SchedRequest(prio, nice, tuple(cpus), lat)


def apply_scheduling(req: SchedRequest, os_: SchedOS) -> tuple[SchedGrant, int | None]:
    """Ask the OS for ``req`` (on the loop's thread, before it starts other threads); return what was granted
    and the PM QoS request's fd (None: none held; ``release_cpu_latency`` ends it). Never raises for a refusal."""
    n_prio, n_nice, n_cpus, n_lat = req.setting_names
    refused: list[str] = []
    g = SchedGrant(nice=_safe(os_.get_nice, 0))
    if req.cpus:
        allowed = os_.allowed_cpus()
        cpus = tuple(c for c in req.cpus if not allowed or c in allowed)
        try:
            if not cpus:
                raise OSError(f"none of CPUs {list(req.cpus)} is allowed to this process (allowed: {list(allowed)})")
            os_.pin(cpus)
            g = replace(g, cpus=cpus)
        except OSError as exc:
            refused.append(f"{n_cpus}={list(req.cpus)} ({_why(exc)}): not pinned")
    fifo = False
    if req.priority > 0:
        if not os_.has_fifo():
            refused.append(f"{n_prio}={req.priority}: no SCHED_FIFO on this platform")
        else:
            cap, limit = os_.cap_sys_nice(), os_.rlimit_rtprio()
            prio = req.priority if cap or limit <= 0 else min(req.priority, limit)
            try:
                os_.set_fifo(prio)
                fifo = True
                g = replace(g, policy="fifo", priority=prio)
                if prio < req.priority:
                    refused.append(f"{n_prio}={req.priority} above the RLIMIT_RTPRIO {limit}: SCHED_FIFO {prio} "
                                   f"(raise the rtprio limit in /etc/security/limits.conf for more)")
            except OSError as exc:
                if cap:
                    how = ("the process has CAP_SYS_NICE, so its cgroup has no real-time budget (cpu.rt_runtime_us; "
                           "under systemd: CPUSchedulingPolicy=fifo in the unit)")
                else:
                    how = (f"allow it with an rtprio limit ('{os_.uid_name()} - rtprio {req.priority}' in "
                           f"/etc/security/limits.conf, then log in again) or 'sudo setcap cap_sys_nice+ep "
                           f"{os_.interpreter()}'")
                refused.append(f"SCHED_FIFO {req.priority} ({n_prio}) refused ({_why(exc)}): {how}")
    if not fifo and req.nice < 0 and req.nice < g.nice:
        floor = -20 if os_.cap_sys_nice() else 20 - os_.rlimit_nice()
        want = max(req.nice, floor)
        why = f"RLIMIT_NICE {os_.rlimit_nice()}"
        if want < g.nice:
            try:
                os_.set_nice(want)
                g = replace(g, nice=want)
            except OSError as exc:
                why = _why(exc)
        if g.nice > req.nice:
            refused.append(f"nice {req.nice} ({n_nice}) refused ({why}): running at nice {g.nice}; allow it with "
                           f"'{os_.uid_name()} - nice {req.nice}' in /etc/security/limits.conf or CAP_SYS_NICE")
    fd: int | None = None
    if req.cpu_latency_us is not None:
        try:
            fd = os_.request_cpu_latency(req.cpu_latency_us)
            g = replace(g, cpu_latency_us=req.cpu_latency_us)
        except OSError as exc:
            refused.append(f"PM QoS {n_lat}={req.cpu_latency_us} refused ({CPU_LATENCY_DEVICE}: {_why(exc)}): needs "
                           f"root or write access to it (a udev rule: KERNEL==\"cpu_dma_latency\", GROUP=\"<group>\", "
                           f"MODE=\"0660\"); CPUs idle as the system decides")
    return replace(g, refused=tuple(refused)), fd


def _safe(fn: Callable[[], int], default: int) -> int:
    try:
        return fn()
    except OSError:
        return default


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


@dataclass
class RunawayGuard:
    """A SCHED_FIFO loop that never sleeps starves its CPU (real-time throttling is off on this kernel). With
    RLIMIT_RTTIME the kernel sends SIGXCPU to a real-time thread that ran ``soft_s`` without blocking (the loop
    blocks every tick, and between its ticks), and SIGKILL at ``hard_s``. The SIGXCPU handler (the process's
    main thread, the loop's) puts every thread of the process back to normal scheduling at ``nice`` and calls
    ``on_revoked`` with the reason; the loop then runs on, normally scheduled. ``install`` only from the main
    thread. A C-level runaway holding the GIL cannot run the handler: the kernel kills the process at ``hard_s``
    (the parent then reports it and the vehicle's RC-override timeout lands it)."""

    soft_s: float = RTTIME_SOFT_S
    hard_s: float = RTTIME_HARD_S
    nice: int = 0
    on_revoked: Callable[[str], None] | None = None
    revoked: str = ""

    def install(self) -> bool:
        which = getattr(resource, "RLIMIT_RTTIME", None)
        if which is None or threading.current_thread() is not threading.main_thread():
            return False
        signal.signal(signal.SIGXCPU, self._on_sigxcpu)
        try:
            resource.setrlimit(which, (int(self.soft_s * 1e6), int(self.hard_s * 1e6)))
        except (OSError, ValueError) as exc:
            signal.signal(signal.SIGXCPU, signal.SIG_DFL)
            log.warning("RLIMIT_RTTIME refused (%s): no runaway guard for the real-time loop", exc)
            return False
        return True

    def _on_sigxcpu(self, signum: int, frame: object) -> None:
        if self.revoked:
            return
        self.revoked = (f"a real-time thread of the loop's process ran {self.soft_s:g} s without sleeping "
                        f"(RLIMIT_RTTIME): every thread back to normal scheduling")
        for tid in _thread_ids():
            with contextlib.suppress(OSError):
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, tid, self.nice)
        log.error("control loop: %s", self.revoked)
        if self.on_revoked is not None:
            try:
                self.on_revoked(self.revoked)
            except Exception:
                log.exception("runaway guard: on_revoked failed")


__all__ = ["DEFAULT_CPU_LATENCY_US", "DEFAULT_NICE", "DEFAULT_RT_PRIORITY", "LinuxSched", "RunawayGuard",
           "SchedGrant", "SchedOS", "SchedRequest", "apply_scheduling", "auto_cpus", "boost_threads",
           "request_from_settings"]
