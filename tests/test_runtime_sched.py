"""Runtime scheduling: loop.realtime_priority (SCHED_FIFO for the event loop's thread only), the switch interval,
the loop's own process with the default settings (what the OS granted, in /health), and the runaway guard."""

from __future__ import annotations

import os
import socket
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
from async_helpers import run
from runtime_doubles import FakeLink, FakeMocap, api_client

from groundstation.app import SWITCH_INTERVAL_S, build_runtime, restore_scheduling
from groundstation.sched import LinuxSched
from groundstation.settings import load_settings


def _policy_of_new_thread() -> int:
    out: list[int] = []
    t = threading.Thread(target=lambda: out.append(os.sched_getscheduler(0)))
    t.start()
    t.join(5.0)
    return out[0]


def test_realtime_priority_is_the_calling_thread_only_or_a_clean_refusal() -> None:
    out: list[object] = []

    def body() -> None:  # a fresh thread: whatever happens, pytest's own thread keeps its policy
        before = os.sched_getscheduler(0)
        saved = (before, os.sched_getparam(0).sched_priority)
        try:
            LinuxSched().set_fifo(10)  # the runtime's SCHED_FIFO (sched.apply_scheduling)
        except OSError:  # no CAP_SYS_NICE here: refused, nothing changed
            out.append(("refused", os.sched_getscheduler(0) == before))
            return
        mine = os.sched_getscheduler(0) & 0xFF
        prio = os.sched_getparam(0).sched_priority
        child = _policy_of_new_thread()  # SCHED_RESET_ON_FORK: threads it starts are scheduled normally
        restore_scheduling(saved)
        out.append(("fifo", mine, prio, child, os.sched_getscheduler(0) == before))

    t = threading.Thread(target=body)
    t.start()
    t.join(10.0)
    res = out[0]
    if res[0] == "refused":
        assert res[1] is True
    else:
        assert res == ("fifo", os.SCHED_FIFO, 10, os.SCHED_OTHER, True)


def test_runtime_sets_and_restores_the_switch_interval(tmp_path: Path) -> None:
    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 50.0}})
    rt = build_runtime(settings, link=FakeLink(), mocap=FakeMocap())
    before = sys.getswitchinterval()

    async def body() -> None:
        await rt.start()
        try:
            assert sys.getswitchinterval() == pytest.approx(min(before, SWITCH_INTERVAL_S))
        finally:
            await rt.stop(land_first=False)

    run(body)
    assert sys.getswitchinterval() == pytest.approx(before)


# ------------------------------------------------------------------ the loop's own process, with the defaults
def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _voluntary_switches(pid: int) -> int:
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("voluntary_ctxt_switches:"):
                return int(line.split()[1])
    raise AssertionError("no voluntary_ctxt_switches")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux scheduling")
def test_the_loop_process_with_default_settings_gets_what_the_os_allows(tmp_path: Path) -> None:
    """The loop's process started as ``serve`` starts it, every scheduling setting at its default: ``/health`` says
    what was granted, and the OS agrees (the child's policy, priority and CPUs; this process's threads off the
    loop's CPU while it runs, back after). Root or CAP_SYS_NICE (CI): SCHED_FIFO 10 and PM QoS; else the refusals
    name how to allow them. Either way the loop blocks every tick (it never hogs its CPU)."""
    import time

    from groundstation.api import create_app
    from groundstation.loop_process import ProcessRuntime
    from groundstation.sched import LinuxSched

    settings = load_settings(None, {"data_dir": str(tmp_path),
                                    "link": {"url": f"udpout:127.0.0.1:{_free_udp_port()}"},
                                    "mocap": {"kind": "udp", "address": f"127.0.0.1:{_free_udp_port()}"}})
    assert settings.loop.realtime_priority == "auto" and settings.loop.cpu_latency_us == "auto"
    assert settings.loop.cpus == "auto"
    allowed = set(os.sched_getaffinity(0))
    privileged = LinuxSched().cap_sys_nice()
    holder: dict[str, ProcessRuntime] = {}

    def make() -> ProcessRuntime:
        holder["rt"] = ProcessRuntime(settings)
        return holder["rt"]

    with api_client(create_app(make)) as client:
        body = client.get("/health").json()
        rt = holder["rt"]
        assert rt.pid is not None
        pid = rt.pid
        sched = body["scheduling"]
        print(f"\n/health scheduling: {sched['summary']}")
        policy, prio = os.sched_getscheduler(pid) & 0xFF, os.sched_getparam(pid).sched_priority
        child_cpus = set(os.sched_getaffinity(pid))
        mine = {int(t): set(os.sched_getaffinity(int(t))) for t in os.listdir("/proc/self/task")}
        n0 = _voluntary_switches(pid)
        time.sleep(1.0)
        n1 = _voluntary_switches(pid)
        ticks = client.get("/health").json()["ticks"]
    assert rt.scheduling is not None and sched["summary"] == rt.scheduling.summary()
    if len(allowed) >= 2:  # pinned to the last CPU, this process's threads kept off it, and given it back
        assert sched["cpus"] == [max(allowed)] and child_cpus == {max(allowed)}
        assert all(max(allowed) not in cpus for cpus in mine.values())
        assert set(os.sched_getaffinity(0)) == allowed
    if privileged:
        assert (sched["policy"], sched["priority"], sched["cpu_latency_us"]) == ("fifo", 10, 0)
        assert (policy, prio) == (os.SCHED_FIFO, 10)
        assert sched["refused"] == []
    else:
        assert sched["policy"] == "other" and policy == os.SCHED_OTHER
        assert any("rtprio" in r and "setcap cap_sys_nice+ep" in r for r in sched["refused"])
    # it sleeps between ticks: at 35 Hz, a blocking wait (at least) every tick
    assert ticks > 0 and n1 - n0 >= 0.8 * 35, (n0, n1)


def _runaway_child(conn: Any, soft_s: float) -> None:
    """A real-time process that never sleeps (spawned): pinned to one CPU, SCHED_FIFO 10, the runaway guard."""
    import time

    from groundstation.sched import RunawayGuard

    os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except OSError as exc:
        conn.send(("refused", str(exc)))
        return
    seen: list[str] = []
    guard = RunawayGuard(soft_s=soft_s, hard_s=soft_s + 3.0, on_revoked=seen.append)
    assert guard.install()
    t_end = time.monotonic() + 3.0
    n = 0
    while not guard.revoked and time.monotonic() < t_end:  # never blocks: a bug spinning at real-time priority
        n += 1
    conn.send(("done", guard.revoked, seen, os.sched_getscheduler(0) & 0xFF))


@pytest.mark.skipif(not hasattr(os, "SCHED_FIFO"), reason="no SCHED_FIFO")
def test_a_real_time_loop_that_never_sleeps_is_demoted_not_left_to_starve_the_machine() -> None:
    """RLIMIT_RTTIME (``sched.RunawayGuard``): a SCHED_FIFO process that runs 0.1 s without blocking gets SIGXCPU;
    the guard puts it back to normal scheduling, tells its owner why, and the process lives on (its loop keeps
    flying, normally scheduled). Real kernel, real signal; skipped where SCHED_FIFO is not allowed."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_runaway_child, args=(child, 0.1), daemon=True)
    proc.start()
    try:
        assert parent.poll(30.0), "the runaway child reported nothing"
        msg = parent.recv()
    finally:
        proc.join(10.0)
        if proc.is_alive():
            proc.kill()
    if msg[0] == "refused":
        pytest.skip(f"SCHED_FIFO not allowed here: {msg[1]}")
    _, revoked, seen, policy = msg
    assert "RLIMIT_RTTIME" in revoked and seen == [revoked]
    assert policy == os.SCHED_OTHER
    assert proc.exitcode == 0  # demoted, not killed
