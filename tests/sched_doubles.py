"""A fake ``groundstation.sched.SchedOS``: the OS's answers given, every call recorded."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class FakeSchedOS:
    cap: bool = False  # CAP_SYS_NICE
    rtprio_limit: int = 0  # RLIMIT_RTPRIO soft
    nice_limit: int = 0  # RLIMIT_NICE soft
    fifo: bool = True  # the platform has SCHED_FIFO
    fifo_error: OSError | None = None  # set_fifo raises this even when allowed (a cgroup without an RT budget)
    pm_qos_error: OSError | None = None  # the PM QoS device refuses
    cpus: tuple[int, ...] = (0, 1)
    nice_now: int = 0
    calls: list[tuple[str, object]] = field(default_factory=list)

    def has_fifo(self) -> bool:
        return self.fifo

    def cap_sys_nice(self) -> bool:
        return self.cap

    def rlimit_rtprio(self) -> int:
        return self.rtprio_limit

    def rlimit_nice(self) -> int:
        return self.nice_limit

    def uid_name(self) -> str:
        return "pilot"

    def interpreter(self) -> str:
        return "/usr/bin/python3.11"

    def set_fifo(self, priority: int) -> None:
        self.calls.append(("set_fifo", priority))
        if self.fifo_error is not None:
            raise self.fifo_error
        if not self.cap and not 0 < priority <= self.rtprio_limit:
            raise PermissionError(1, "Operation not permitted")

    def get_nice(self) -> int:
        return self.nice_now

    def set_nice(self, nice: int) -> None:
        self.calls.append(("set_nice", nice))
        if nice < self.nice_now and not self.cap and nice < 20 - self.nice_limit:
            raise PermissionError(13, "Permission denied")
        self.nice_now = nice

    def allowed_cpus(self) -> tuple[int, ...]:
        return self.cpus

    def pin(self, cpus: tuple[int, ...]) -> None:
        self.calls.append(("pin", cpus))

    def install_runaway_guard(self, guard: object) -> bool:
        self.calls.append(("runaway_guard", guard))
        return True

    def boost_threads(self, priority: int, skip: set[int | None]) -> dict[int, tuple[int, int]]:
        self.calls.append(("boost", priority))
        return {}

    def request_cpu_latency(self, us: int) -> int:
        self.calls.append(("cpu_latency", us))
        if self.pm_qos_error is not None:
            raise self.pm_qos_error
        return 99
