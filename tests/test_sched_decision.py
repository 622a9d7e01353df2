"""What the loop asks the OS for, given what the OS grants or refuses (``groundstation.sched``; docs/runtime.md
§Scheduling). Every OS call goes through a fake ``SchedOS`` (tests/sched_doubles.py), so each case is the OS's
answer, not this machine's. The real loop process with the defaults: tests/test_runtime_sched.py."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from runtime_doubles import FakeLink, FakeMocap
from sched_doubles import FakeSchedOS

from groundstation.app import build_runtime
from groundstation.sched import SchedGrant, SchedRequest, apply_scheduling, request_from_settings
from groundstation.settings import load_settings


def _request(own_process: bool = True, allowed: tuple[int, ...] = (0, 1), **loop: object) -> SchedRequest:
    return request_from_settings(load_settings(None, {"loop": loop}).loop, own_process, allowed)


def test_the_defaults_ask_for_real_time_in_the_loops_own_process_and_nothing_on_a_thread() -> None:
    assert _request() == SchedRequest(priority=10, nice=-10, cpus=(1,), cpu_latency_us=0)
    assert _request(allowed=(0, 1, 2, 3)).cpus == (3,)  # the last CPU; the server's process keeps off it
    assert _request(allowed=(0,)).cpus == ()  # one CPU: nothing to spare, not pinned
    # on a thread of another process (tests, the lockstep harness, loop.process=false): nothing at all
    assert _request(own_process=False) == SchedRequest(priority=0, nice=0, cpus=(), cpu_latency_us=None)
    explicit = _request(own_process=False, realtime_priority=7, cpu_latency_us=5, cpus=[0])
    assert explicit == SchedRequest(priority=7, nice=0, cpus=(), cpu_latency_us=5)  # CPUs: the own process only
    assert _request(cpus=[0]).cpus == (0,)
    off = _request(realtime_priority=0, cpu_latency_us=None, cpus=[], nice=0)
    assert off == SchedRequest(priority=0, nice=0, cpus=(), cpu_latency_us=None)
    os_ = FakeSchedOS(cap=True)
    grant, fd = apply_scheduling(off, os_)
    assert os_.calls == [] and fd is None and grant == SchedGrant()  # asked nothing, changed nothing


def test_with_cap_sys_nice_everything_is_granted() -> None:
    os_ = FakeSchedOS(cap=True)
    grant, fd = apply_scheduling(_request(), os_)
    assert grant == SchedGrant("fifo", 10, 0, (1,), 0, ())
    assert fd == 99 and os_.calls == [("pin", (1,)), ("set_fifo", 10), ("cpu_latency", 0)]  # nice left alone
    assert grant.summary() == "control loop: SCHED_FIFO 10, pinned to CPU 1, PM QoS cpu latency <= 0 us"


def test_without_privileges_each_refusal_says_how_to_allow_it_and_the_fallback_runs() -> None:
    os_ = FakeSchedOS(pm_qos_error=PermissionError(13, "Permission denied"))
    grant, fd = apply_scheduling(_request(), os_)
    assert fd is None
    assert (grant.policy, grant.priority, grant.nice, grant.cpus, grant.cpu_latency_us) == ("other", 0, 0, (1,), None)
    fifo, nice, pm_qos = grant.refused
    assert "SCHED_FIFO 10" in fifo and "Operation not permitted" in fifo
    assert "'pilot - rtprio 10' in /etc/security/limits.conf" in fifo
    assert "setcap cap_sys_nice+ep /usr/bin/python3.11" in fifo
    assert "nice -10" in nice and "RLIMIT_NICE 0" in nice and "'pilot - nice -10'" in nice and "nice 0" in nice
    assert "cpu_dma_latency" in pm_qos and "Permission denied" in pm_qos and "udev" in pm_qos
    line = grant.summary()
    assert "\n" not in line and line.startswith("control loop: normal scheduling, nice 0, pinned to CPU 1")
    assert ("set_nice", -10) not in os_.calls  # RLIMIT_NICE 0: not even tried


def test_an_rtprio_limit_grants_up_to_itself() -> None:
    low = FakeSchedOS(rtprio_limit=5)
    grant, _ = apply_scheduling(_request(), low)
    assert (grant.policy, grant.priority) == ("fifo", 5) and ("set_fifo", 5) in low.calls
    assert len(grant.refused) == 1 and "RLIMIT_RTPRIO 5" in grant.refused[0]  # the PM QoS fake grants
    high = FakeSchedOS(rtprio_limit=20)
    grant, _ = apply_scheduling(_request(), high)
    assert (grant.policy, grant.priority, grant.refused) == ("fifo", 10, ())


def test_a_refusal_despite_cap_sys_nice_names_the_cgroup_and_nice_is_the_fallback() -> None:
    os_ = FakeSchedOS(cap=True, fifo_error=PermissionError(1, "Operation not permitted"))
    grant, _ = apply_scheduling(_request(), os_)
    assert (grant.policy, grant.nice) == ("other", -10) and ("set_nice", -10) in os_.calls
    assert len(grant.refused) == 1 and "cgroup" in grant.refused[0] and "rt_runtime_us" in grant.refused[0]


@pytest.mark.parametrize("limit, nice, refused", [(30, -10, False), (25, -5, True), (0, 0, True)])
def test_the_nice_fallback_goes_as_low_as_rlimit_nice_allows(limit: int, nice: int, refused: bool) -> None:
    os_ = FakeSchedOS(nice_limit=limit)
    grant, _ = apply_scheduling(_request(), os_)
    assert grant.policy == "other" and grant.nice == nice
    assert any(r.startswith("nice -10") for r in grant.refused) is refused


def test_a_platform_without_fifo_and_cpus_not_allowed_are_refusals_not_errors() -> None:
    os_ = FakeSchedOS(fifo=False, cpus=(0, 2))
    grant, _ = apply_scheduling(SchedRequest(3, 0, (1,), None), os_)
    assert grant.policy == "other" and grant.cpus == ()
    assert any("no SCHED_FIFO" in r for r in grant.refused) and any("not pinned" in r for r in grant.refused)
    assert not any(c[0] in ("pin", "set_fifo") for c in os_.calls)


@pytest.mark.parametrize("os_, guard_s, spin_s", [
    (FakeSchedOS(cap=True), 0.003, 0.0005),  # PM QoS held: the CPUs poll, the sleep to the spin is precise
    (FakeSchedOS(cap=True, pm_qos_error=PermissionError(13, "Permission denied")), 0.0015, 0.001),
    (FakeSchedOS(pm_qos_error=PermissionError(13, "Permission denied")), 0.0015, 0.001),  # nothing granted
], ids=["granted", "pm-qos-refused", "unprivileged"])
def test_the_guard_and_spin_follow_what_was_granted(tmp_path: Path, os_: FakeSchedOS, guard_s: float,
                                                     spin_s: float) -> None:
    """A refused ``loop.cpu_latency_us`` no longer selects the 3 ms guard: the CPUs may halt, and the long guard's
    sleep oversleeps there (docs/runtime.md §The tick). Runs the real ``Runtime`` start as the loop's process does
    (``own_process``), with the OS faked."""
    rt = build_runtime(load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 20.0}}), link=FakeLink(),
                       mocap=FakeMocap())
    rt.own_process, rt.sched_os = True, os_

    async def body() -> tuple[float, float, SchedGrant | None]:
        await rt.start(own_thread=False)
        try:
            return rt.loop._guard_s, rt.loop._spin_s, rt.scheduling
        finally:
            await rt.stop(land_first=False)

    rt_guard, rt_spin, grant = asyncio.run(body())
    assert rt_guard == pytest.approx(guard_s) and rt_spin == pytest.approx(spin_s)
    assert grant is not None and grant.cpus == (1,)
    # real time granted: the runaway guard installed and the loop process's other threads one priority below
    assert [c[0] for c in os_.calls if c[0] in ("runaway_guard", "boost")] == (
        ["runaway_guard", "boost"] if grant.realtime else [])


def test_a_revoked_grant_is_what_the_runtime_reports_and_no_thread_is_boosted_after(tmp_path: Path) -> None:
    """``RunawayGuard`` took real time back (its SIGXCPU handler calls ``Runtime._revoked``; the real signal is in
    tests/test_runtime_sched.py): ``scheduling`` says so and why, ``realtime`` is False, the owner is told (the loop
    process sends it to the server's, for /health), and the periodic re-boost of other threads stops."""
    os_ = FakeSchedOS(cap=True)
    rt = build_runtime(load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 20.0}}), link=FakeLink(),
                       mocap=FakeMocap())
    rt.own_process, rt.sched_os = True, os_
    told: list[SchedGrant] = []
    rt.on_scheduling = told.append

    async def body() -> tuple[bool, bool, int, SchedGrant | None]:
        await rt.start(own_thread=False)
        try:
            before = rt.realtime
            os_.nice_now = -10  # what the guard set
            rt._revoked("ran 1 s without sleeping")
            return before, rt.realtime, rt.boost_other_threads(), rt.scheduling
        finally:
            await rt.stop(land_first=False)

    before, after, boosted, grant = asyncio.run(body())
    assert before and not after and boosted == 0
    assert grant is not None and (grant.policy, grant.nice, grant.revoked) == ("other", -10, "ran 1 s without sleeping")
    assert told == [grant] and "REVOKED: ran 1 s without sleeping" in grant.summary()
