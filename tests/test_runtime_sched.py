"""Runtime scheduling: loop.realtime_priority (SCHED_FIFO for the event loop's thread only) and the switch interval."""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path

import pytest
from async_helpers import run
from runtime_doubles import FakeLink, FakeMocap

from groundstation.app import SWITCH_INTERVAL_S, build_runtime, restore_scheduling, set_realtime
from groundstation.settings import load_settings


def _policy_of_new_thread() -> int:
    out: list[int] = []
    t = threading.Thread(target=lambda: out.append(os.sched_getscheduler(0)))
    t.start()
    t.join(5.0)
    return out[0]


def test_priority_zero_leaves_scheduling_alone() -> None:
    before = os.sched_getscheduler(0)
    assert set_realtime(0) is None and os.sched_getscheduler(0) == before


def test_realtime_priority_is_the_calling_thread_only_or_a_clean_refusal() -> None:
    out: list[object] = []

    def body() -> None:  # a fresh thread: whatever happens, pytest's own thread keeps its policy
        before = os.sched_getscheduler(0)
        saved = set_realtime(10)
        if saved is None:  # no CAP_SYS_NICE here: refused with a warning, nothing changed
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
