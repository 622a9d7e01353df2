"""The control loop on its own thread (``app.LoopThread``; docs/runtime.md §Concurrency rule).

The runtime's ticks, command handling, link and mocap callbacks run on the "gs-loop" thread with its own event
loop; the caller's event loop (the REST server's) only submits commands and reads snapshots. A caller whose
event loop is blocked (a slow handler) cannot stop the ticks; shutdown ends the thread; a command that races
the shutdown is refused, never left waiting.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
from async_helpers import run, until
from runtime_doubles import FakeLink, FakeMocap

from groundstation import commands_api as ca
from groundstation.app import LOOP_THREAD_NAME, build_runtime
from groundstation.commands_api import CommandQueue, OutcomeStatus
from groundstation.settings import load_settings
from groundstation.snapshot import SupervisorState


def _settings(tmp_path: Path, **loop: object) -> object:
    return load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 100.0, **loop}})


def test_ticks_commands_and_mocap_run_on_the_loop_thread_not_the_callers(tmp_path: Path) -> None:
    link, mocap = FakeLink(), FakeMocap(rate_hz=100.0)
    rt = build_runtime(_settings(tmp_path), link=link, mocap=mocap)  # type: ignore[arg-type]
    tick_threads: set[str] = set()
    rt.loop.on_tick = lambda _s: tick_threads.add(threading.current_thread().name)
    frame_threads: set[str] = set()
    inner = rt.loop._on_frame  # noqa: SLF001  (wrapped to see which thread the mocap source calls back on)

    def on_frame(frame):  # type: ignore[no-untyped-def]
        frame_threads.add(threading.current_thread().name)
        inner(frame)

    rt.loop._on_frame = on_frame  # type: ignore[method-assign]  # noqa: SLF001
    caller = threading.current_thread().name
    out: dict[str, object] = {}

    async def body() -> None:
        await rt.start()
        try:
            th = rt.loop_thread
            assert th is not None and th.is_alive() and th.name == LOOP_THREAD_NAME
            assert th.event_loop is not asyncio.get_running_loop()
            assert await until(lambda: rt.loop.latest().supervisor.state is SupervisorState.READY, 10.0)
            out["arm"] = await rt.commands.call(ca.Arm())
            seq = rt.loop.latest().seq
            assert await until(lambda: rt.loop.latest().seq > seq + 5, 10.0)
        finally:
            await rt.stop(land_first=True, land_timeout_s=10.0)
        out["alive_after"] = th.is_alive()

    run(body)
    arm = out["arm"]
    assert isinstance(arm, ca.CommandOutcome) and arm.ok, arm
    assert tick_threads == {LOOP_THREAD_NAME} and frame_threads == {LOOP_THREAD_NAME}, (tick_threads, frame_threads)
    assert caller not in tick_threads
    assert out["alive_after"] is False and rt.loop_thread is None
    assert "arm" in link.calls and "disarm" in link.calls and not link.armed  # stop(land_first) disarmed it


def test_a_blocked_caller_event_loop_does_not_stop_the_ticks(tmp_path: Path) -> None:
    """A handler that blocks the server's event loop (here 0.5 s of time.sleep and 0.5 s of pure-Python work):
    with the loop on its own thread the ticks go on meanwhile (on one shared event loop there would be none)."""
    rt = build_runtime(_settings(tmp_path), link=FakeLink(), mocap=FakeMocap(rate_hz=100.0))  # type: ignore[arg-type]
    counts: dict[str, int] = {}

    async def body() -> None:
        await rt.start()
        try:
            assert await until(lambda: rt.loop.latest().seq > 10, 10.0)
            s0 = rt.loop.latest().loop.ticks
            time.sleep(0.5)  # blocks this event loop (the GIL released)
            s1 = rt.loop.latest().loop.ticks
            t_end = time.perf_counter() + 0.5
            x = 0
            while time.perf_counter() < t_end:  # holds the GIL between switch intervals
                x += 1
            s2 = rt.loop.latest().loop.ticks
            counts.update(sleep=s1 - s0, busy=s2 - s1)
        finally:
            await rt.stop(land_first=False)

    run(body)
    print(f"\nticks while the caller's event loop was blocked 0.5 s: sleeping {counts['sleep']}, "
          f"busy {counts['busy']} (nominal 50 each)")
    assert counts["sleep"] > 0 and counts["busy"] > 0, counts


def _policy() -> tuple[int, int]:
    return os.sched_getscheduler(0) & 0xFF, os.sched_getparam(0).sched_priority


def test_realtime_priority_loop_thread_at_n_the_other_threads_one_below(tmp_path: Path) -> None:
    """loop.realtime_priority = 10: the loop thread SCHED_FIFO 10 (set inside it); the caller's thread (the REST
    server's) and every other thread alive at start SCHED_FIFO 9 while the runtime runs (so a GIL holder is not
    preempted by other processes while the loop waits for it); a thread started meanwhile begins normally
    (SCHED_RESET_ON_FORK) and is moved to 9 by the periodic re-check; all restored at stop.
    Run in a fresh thread so that pytest's own thread keeps its policy whatever happens."""
    rt = build_runtime(_settings(tmp_path, realtime_priority=10), link=FakeLink(), mocap=FakeMocap())  # type: ignore[arg-type]
    seen: dict[str, object] = {}

    async def policy_on_loop() -> tuple[int, int]:
        return _policy()

    done = threading.Event()
    other = threading.Thread(target=done.wait, args=(30.0,), name="other")  # e.g. a dashboard thread
    other.start()

    def policy_of(tid: int | None) -> tuple[int, int]:
        assert tid is not None
        return os.sched_getscheduler(tid) & 0xFF, os.sched_getparam(tid).sched_priority

    async def body() -> None:
        seen["caller_before"] = _policy()
        await rt.start()
        try:
            th = rt.loop_thread
            assert th is not None
            seen["loop"] = await th.run(policy_on_loop())
            seen["caller"] = _policy()
            seen["other"] = policy_of(other.native_id)
            child: list[tuple[int, int]] = []
            t = threading.Thread(target=lambda: child.append(_policy()))
            t.start()
            t.join(5.0)
            seen["child"] = child[0]  # at its start: normal (SCHED_RESET_ON_FORK)
            late = threading.Thread(target=done.wait, args=(30.0,), name="late")  # e.g. the recorder's writer
            late.start()
            t_end = time.monotonic() + 10.0  # re-checked every THREAD_BOOST_PERIOD_S on the loop thread
            while rt.realtime and policy_of(late.native_id)[0] != os.SCHED_FIFO and time.monotonic() < t_end:
                await asyncio.sleep(0.05)
            seen["late"] = policy_of(late.native_id)
            seen["realtime"] = rt.realtime
        finally:
            await rt.stop(land_first=False)
        seen["caller_after"] = _policy()
        seen["other_after"] = policy_of(other.native_id)

    t = threading.Thread(target=run, args=(body,))
    t.start()
    t.join(30.0)
    done.set()
    other.join(5.0)
    normal = (os.SCHED_OTHER, 0)
    assert seen["caller_before"] == normal and seen["caller_after"] == normal and seen["child"] == normal, seen
    assert seen["other_after"] == normal, seen
    if seen["realtime"]:
        assert seen["loop"] == (os.SCHED_FIFO, 10), seen
        assert seen["caller"] == (os.SCHED_FIFO, 9) and seen["other"] == (os.SCHED_FIFO, 9), seen
        assert seen["late"] == (os.SCHED_FIFO, 9), seen
    else:  # no CAP_SYS_NICE here: refused with a warning, every thread runs normally
        assert seen["loop"] == normal and seen["caller"] == normal and seen["other"] == normal, seen
    assert not rt.realtime


def test_a_command_racing_the_shutdown_is_refused_not_left_waiting() -> None:
    """submit() scheduled its put on the control loop's event loop, then the loop closed the queue before
    the put ran: the future resolves REFUSED (it was left in an orphan queue, unanswered, before)."""
    q = CommandQueue()
    aloop = asyncio.new_event_loop()
    try:
        aloop.run_until_complete(_bind(q))
        fut: concurrent.futures.Future[ca.CommandOutcome] = concurrent.futures.Future()

        def submit() -> None:
            fut.set_result(q.submit(ca.Arm()))  # type: ignore[arg-type]

        t = threading.Thread(target=submit)
        t.start()
        t.join(5.0)
        reply = fut.result(1.0)
        assert not reply.done()  # its put waits on the control loop's event loop
        q.close()
        aloop.run_until_complete(asyncio.sleep(0))  # the put runs now
        assert reply.result(1.0).status is OutcomeStatus.REFUSED
    finally:
        aloop.close()


async def _bind(q: CommandQueue) -> None:
    q.bind(asyncio.get_running_loop())


def test_submit_after_stop_is_refused(tmp_path: Path) -> None:
    rt = build_runtime(_settings(tmp_path), link=FakeLink(), mocap=FakeMocap())  # type: ignore[arg-type]

    async def body() -> None:
        await rt.start()
        await rt.stop(land_first=False)

    run(body)
    assert rt.commands.call_blocking(ca.Arm(), timeout_s=1.0).status is OutcomeStatus.REFUSED


def test_start_failure_stops_the_loop_thread(tmp_path: Path) -> None:
    class BadLink(FakeLink):
        async def start(self) -> None:
            raise OSError("port taken")

    rt = build_runtime(_settings(tmp_path), link=BadLink(), mocap=FakeMocap())  # type: ignore[arg-type]
    before = sys.getswitchinterval()

    async def body() -> None:
        with pytest.raises(OSError, match="port taken"):
            await rt.start()

    run(body)
    assert rt.loop_thread is None and sys.getswitchinterval() == pytest.approx(before)
    assert not any(t.name == LOOP_THREAD_NAME and t.is_alive() for t in threading.enumerate())


def test_ctrl_c_lands_and_disarms_a_flying_vehicle_first(tmp_path: Path) -> None:
    """run_server (REST on the main thread's event loop, the control loop on its own): take off over REST, then
    SIGINT; the lifespan's shutdown runs the landing on the loop thread: landed, disarmed, exit code 0."""
    import httpx

    from groundstation.api import run_server

    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 50.0}, "api": {"port": 0}})
    link = FakeLink()
    lines: list[str] = []
    steps: dict[str, object] = {}
    after: list[str] = []  # the states REST served after the Ctrl-C

    def drive(base: str) -> None:
        try:
            with httpx.Client(base_url=base, timeout=10.0) as c:
                t_end = time.monotonic() + 20.0
                while c.get("/state").json()["supervisor"]["state"] != "ready" and time.monotonic() < t_end:
                    time.sleep(0.05)
                steps["arm"] = c.post("/arm", json={}).status_code
                steps["takeoff"] = c.post("/takeoff", json={"altitude_m": 1.0}).status_code
                steps["state"] = c.get("/state").json()["supervisor"]["state"]
                os.kill(os.getpid(), signal.SIGINT)
                # REST stays up while the vehicle lands (issue 18: it closed at once, the dashboard before landing)
                t_end = time.monotonic() + 30.0
                while time.monotonic() < t_end:
                    try:
                        after.append(c.get("/state").json()["supervisor"]["state"])
                    except httpx.HTTPError:
                        break
                    time.sleep(0.05)
        except BaseException:
            os.kill(os.getpid(), signal.SIGINT)
            raise

    def banner(line: str) -> None:
        lines.append(line)
        if line.startswith("REST:"):
            threading.Thread(target=drive, args=(line.split()[1],), daemon=True).start()

    rc = run_server(settings, lambda: build_runtime(settings, link=link, mocap=FakeMocap(rate_hz=100.0)),
                    dashboard=False, banner=banner)
    assert rc == 0, lines
    assert steps == {"arm": 200, "takeoff": 200, "state": "flying"}, steps
    assert any("landing and disarming first" in ln for ln in lines), lines
    assert link.calls.index("arm") < link.calls.index("disarm") and not link.armed, link.calls
    assert link.calls[-1] == "stop" and link.released >= 1
    assert "landing" in after, after  # REST was watched during the landing
    # and the server stopped only once the vehicle was disarmed (the landed -> disarmed steps take < 1 poll)
    assert any("vehicle disarmed: stopping" in ln for ln in lines), lines


def test_ctrl_c_on_the_ground_disarmed_does_not_claim_a_landing(tmp_path: Path) -> None:
    """Issue 18: "landing and disarming first" was printed even with the vehicle disarmed on the ground."""
    from groundstation.api import run_server

    settings = load_settings(None, {"data_dir": str(tmp_path), "loop": {"rate_hz": 50.0}, "api": {"port": 0}})
    link = FakeLink()
    lines: list[str] = []

    def banner(line: str) -> None:
        lines.append(line)
        if line.startswith("REST:"):
            threading.Timer(0.5, lambda: os.kill(os.getpid(), signal.SIGINT)).start()

    rc = run_server(settings, lambda: build_runtime(settings, link=link, mocap=FakeMocap(rate_hz=100.0)),
                    dashboard=False, banner=banner)
    assert rc == 0, lines
    assert not any("landing" in ln for ln in lines), lines
    assert any("stopping (the vehicle is disarmed)" in ln for ln in lines), lines
    assert "arm" not in link.calls and "disarm" not in link.calls


def test_an_exception_in_a_tick_on_the_loop_thread_becomes_a_failsafe(tmp_path: Path) -> None:
    """Flying, the controller raises in every tick (on the loop thread): each such tick is counted, sends the
    safe command (zero rates, hover thrust) and the supervisor lands (controller_error); the loop keeps ticking."""
    from groundstation.snapshot import Failsafe

    link = FakeLink()
    rt = build_runtime(_settings(tmp_path), link=link, mocap=FakeMocap(rate_hz=100.0))  # type: ignore[arg-type]
    out: dict[str, object] = {}

    class Broken:  # the loop's controller, failing in step() (FlightController has slots: wrapped, not patched)
        def __init__(self, inner: object) -> None:
            self._inner = inner

        def step(self, *_a: object, **_k: object) -> object:
            raise RuntimeError("injected controller failure")

        def __getattr__(self, name: str) -> object:
            return getattr(self._inner, name)

    async def body() -> None:
        await rt.start()
        try:
            assert await until(lambda: rt.loop.latest().supervisor.state is SupervisorState.READY, 10.0)
            assert (await rt.commands.call(ca.Arm())).ok
            assert (await rt.commands.call(ca.Takeoff(1.0, 0.5))).ok
            rt.loop._ctrl = Broken(rt.loop._ctrl)  # type: ignore[assignment]  # noqa: SLF001
            assert await until(lambda: rt.loop.latest().supervisor.failsafe is not Failsafe.NONE, 10.0)
            s = rt.loop.latest()
            seq = s.seq
            assert await until(lambda: rt.loop.latest().seq > seq + 5, 10.0)
            out.update(failsafe=s.supervisor.failsafe, reason=s.supervisor.failsafe_reason,
                       errors=rt.loop.latest().loop.tick_errors, state=rt.loop.latest().supervisor.state)
        finally:
            await rt.stop(land_first=False)

    run(body)
    assert out["failsafe"] is Failsafe.CONTROLLER_ERROR and "injected controller failure" in str(out["reason"]), out
    assert isinstance(out["errors"], int) and out["errors"] > 0
    safe = [c for c in link.sent if c.rates_b_flu_rad_s == (0.0, 0.0, 0.0) and c.thrust_N > 0.0]
    assert safe, "no safe command (zero rates, hover thrust) was sent"
