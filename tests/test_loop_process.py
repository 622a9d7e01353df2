"""The control loop in its own process (``groundstation.loop_process``, ``loop.process``; docs/runtime.md §Process).

* the wire: snapshots of a real lockstep flight survive the msgpack codec field for field (NaN included), a
  field msgpack cannot carry falls back to pickle, control messages round-trip, an unknown kind is refused;
* settings cross to the child unchanged (secrets included);
* ``ProcessRuntime`` flies the fake vehicle (a child process, real time, real sockets) exactly as ``serve`` does:
  ready, record, arm, take off, hover; a command's effect is in ``latest()`` when its reply arrives; only tick
  snapshots reach ``on_tick``; a bad command gets its 422-kind outcome; ``stop`` lands, disarms, and the child
  exits 0 with the recording written;
* the child stopped (SIGSTOP): ``/health`` says 503 "stalled", and ok again once it runs; the child killed:
  ``/health`` says 503 with the exit code and every command is refused with it at once, nothing hangs.

Parent death (kill -9 of ``serve``'s main process: the loop process lands the vehicle itself) is
tests/test_faults.py::test_server_process_killed_mid_flight_the_loop_process_lands_and_exits.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import math
import multiprocessing
import os
import signal
import socket
import time
from pathlib import Path
from typing import Any

import pytest

from groundstation import commands_api as ca
from groundstation.loop_process import (
    CommandReply,
    CommandRequest,
    ProcessRuntime,
    SnapshotMsg,
    decode,
    encode_control,
    encode_snapshot,
    make_runtime,
    portable_settings,
    settings_from_portable,
)
from groundstation.settings import Settings, load_settings
from groundstation.snapshot import Snapshot, SupervisorState


def _same(a: Any, b: Any, path: str = "s") -> list[str]:
    """Field-for-field equality (types too), NaN equal to NaN; the differing paths."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        if type(a) is not type(b):
            return [f"{path}: {type(a).__name__} != {type(b).__name__}"]
        out: list[str] = []
        for f in dataclasses.fields(a):
            out += _same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
        return out
    if isinstance(a, tuple | list):
        if type(a) is not type(b) or len(a) != len(b):
            return [f"{path}: {a!r:.60} != {b!r:.60}"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _same(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and math.isnan(a):
        return [] if isinstance(b, float) and math.isnan(b) else [f"{path}: nan != {b!r}"]
    if type(a) is not type(b) or a != b:
        return [f"{path}: {a!r:.60} != {b!r:.60}"]
    return []


def test_snapshots_of_a_real_flight_survive_the_wire(tmp_path: Path) -> None:
    from groundstation.lockstep_harness import LockstepRig, lab_rig_config

    seen: list[Snapshot] = []

    async def fly() -> None:
        async with LockstepRig(dataclasses.replace(lab_rig_config(seed=4), data_dir=tmp_path)) as rig:
            rig.on_snapshot = seen.append
            await rig.hold_when(lambda s: s.supervisor.state is SupervisorState.READY, max_sim_s=15.0)
            assert (await rig.call(ca.RecorderStart("wire"))).ok
            assert (await rig.call(ca.Arm())).ok
            assert (await rig.call(ca.Takeoff(1.0, 0.5))).ok
            assert (await rig.call(ca.SetManipulator(arm_angle_rad=0.4, gripper_closed=True))).ok
            rig.release()
            await rig.run_until(lambda s: s.t_s > 9.0, max_sim_s=20.0)
            await rig.hold_when(lambda s: True, max_sim_s=1.0)
            assert (await rig.call(ca.Land())).ok
            rig.release()
            await rig.run_until(lambda s: s.t_s > 11.0, max_sim_s=5.0)

    asyncio.run(fly())
    states = {s.supervisor.state for s in seen}
    assert {SupervisorState.READY, SupervisorState.FLYING, SupervisorState.LANDING} <= states
    checked = 0
    for s in seen[::7] + seen[-3:]:
        for tick in (True, False):
            data = encode_snapshot(s, tick)
            assert data[:1] == b"S"  # msgpack, not the pickle fallback
            msg = decode(data)
            assert isinstance(msg, SnapshotMsg) and msg.tick is tick
            assert _same(s, msg.snapshot) == []
            checked += 1
    rich = [s for s in seen if s.vehicle is not None and s.control is not None and s.events and s.bodies]
    assert rich and checked > 100
    assert any(s.recorder.recording for s in seen) and any(s.trajectory.name for s in seen)


def test_a_field_msgpack_cannot_carry_falls_back_to_pickle_and_kinds_are_checked() -> None:
    s = dataclasses.replace(Snapshot(seq=7), m_total_kg=complex(1.0, 2.0))  # type: ignore[arg-type]
    data = encode_snapshot(s, True)
    assert data[:2] == b"KT"
    msg = decode(data)
    assert isinstance(msg, SnapshotMsg) and _same(s, msg.snapshot) == [] and msg.tick
    req = decode(encode_control(CommandRequest(3, ca.Takeoff(1.5, 0.4))))
    assert req == CommandRequest(3, ca.Takeoff(1.5, 0.4))
    out = ca.CommandOutcome(ca.OutcomeStatus.INVALID, "kb out of bounds", "kb")
    rep = decode(encode_control(CommandReply(3, out, load_settings().mocap)))
    assert isinstance(rep, CommandReply) and rep.outcome == out
    with pytest.raises(ValueError, match="unknown message kind"):
        decode(b"Zx\x00")


def test_settings_cross_to_the_child_unchanged(tmp_path: Path) -> None:
    s = load_settings(None, {"loop": {"rate_hz": 120.0, "realtime_priority": 7},
                             "vehicle": {"arm": {"length_m": 0.3, "m_arm_kg": 0.25}}, "data_dir": str(tmp_path),
                             "api": {"security": {"token": "x" * 24}}, "mocap": {"kind": "udp",
                                                                                   "address": "127.0.0.1:9"}})
    back = settings_from_portable(portable_settings(s))
    assert type(back) is Settings
    assert back.model_dump() == s.model_dump()
    assert back.api.security.token is not None and back.api.security.token.get_secret_value() == "x" * 24


def test_make_runtime_follows_loop_process(tmp_path: Path) -> None:
    from groundstation.app import Runtime

    assert isinstance(make_runtime(load_settings(None, {"data_dir": str(tmp_path)})), ProcessRuntime)
    thread = make_runtime(load_settings(None, {"data_dir": str(tmp_path), "loop": {"process": False},
                                               "mocap": {"kind": "udp", "address": "127.0.0.1:9"}}))
    assert isinstance(thread, Runtime)


# ------------------------------------------------------------------------------------ real time, real sockets
def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Vehicle:
    """The demo's fake vehicle (real time) in a child process, and settings that fly it."""

    def __init__(self, tmp: Path) -> None:
        from groundstation.commands.demo import run_fake_vehicle

        mport, vport = _free_udp_port(), _free_udp_port()
        ctx = multiprocessing.get_context("spawn")
        self._stop = ctx.Event()
        self.proc = ctx.Process(target=run_fake_vehicle, args=(vport, mport, 100.0, 0, "none", self._stop),
                                daemon=True)
        self.proc.start()
        pwm = {"min_us": 1000, "max_us": 2000}
        self.settings = load_settings(None, {
            "link": {"url": f"udpout:127.0.0.1:{vport}", "fix_params": True, "roll_pwm": pwm, "pitch_pwm": pwm,
                     "yaw_pwm": pwm, "throttle_pwm": pwm},
            "mocap": {"kind": "udp", "address": f"127.0.0.1:{mport}"}, "loop": {"rate_hz": 50.0},
            "data_dir": str(tmp)})

    def close(self) -> None:
        self._stop.set()
        self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.kill()


async def _wait(pred: Any, timeout_s: float, what: str, rt: ProcessRuntime) -> None:
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}: {rt.loop.latest().supervisor}")
        await asyncio.sleep(0.05)


def _all_threads_affinity(cpus: set[int]) -> None:
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError):
            os.sched_setaffinity(int(tid), cpus)


def test_process_runtime_flies_the_fake_vehicle_and_lands_before_it_stops(tmp_path: Path) -> None:
    """The flight above, pinned (``loop.cpus``, on a machine with 2+ CPUs): the child (every thread of it) on the
    last CPU, every thread of this process off it."""
    import psutil

    veh = _Vehicle(tmp_path)
    ticks: list[Snapshot] = []
    n_cpu = len(os.sched_getaffinity(0))
    before = set(os.sched_getaffinity(0))
    pin = (max(before),) if n_cpu >= 2 else ()
    settings = veh.settings.model_copy(update={"loop": veh.settings.loop.model_copy(update={"cpus": pin})})

    async def fly() -> dict[str, Any]:
        rt = ProcessRuntime(settings)
        await rt.start()
        try:
            assert rt.pid is not None and rt.pid != os.getpid() and rt.failure() == ""
            if pin:
                assert set(psutil.Process(rt.pid).cpu_affinity()) == set(pin)  # the child and its threads
                tids = os.listdir("/proc/self/task")
                assert all(set(os.sched_getaffinity(int(t))) == before - set(pin) for t in tids)
            await _wait(lambda: rt.loop.latest().supervisor.state is SupervisorState.READY, 30.0, "ready", rt)
            assert (await rt.commands.call(ca.RecorderStart("proc"))).ok
            out = await rt.commands.call(ca.Arm(), timeout_s=10.0)
            assert out.ok, out
            assert rt.loop.latest().supervisor.state is SupervisorState.ARMED  # the effect came before the reply
            bad = await rt.commands.call(ca.StartTask("no_such_task", {}))
            assert bad.status is ca.OutcomeStatus.INVALID and "no_such_task" in bad.detail
            assert (await rt.commands.call(ca.Takeoff(1.0, 0.5), timeout_s=10.0)).ok
            rt.loop.on_tick = ticks.append
            await asyncio.sleep(7.0)
            rt.loop.on_tick = None
            s = rt.loop.latest()
            hover = {"state": s.supervisor.state, "z": s.com.p_m[2] if s.com else math.nan,
                     "tick_us": s.loop.tick_us_last,
                     # the arm's mode change reached the take-off's first ticks (no stale link status: no warning)
                     "mode_warnings": [e.text for e in s.events if "vehicle switched" in e.text]}
        finally:
            await rt.stop(land_first=True, land_timeout_s=30.0)
        after = await rt.commands.call(ca.Arm())
        return {"hover": hover, "exit": rt.exit_code, "stop_reply": rt._stop_reply, "after": after,
                "files": rt.recorder.list()}

    try:
        res = asyncio.run(asyncio.wait_for(fly(), 120.0))
    finally:
        veh.close()
        _all_threads_affinity(before)  # this test process runs on
    assert res["hover"]["state"] is SupervisorState.FLYING and abs(res["hover"]["z"] - 1.0) < 0.1, res["hover"]
    assert res["hover"]["mode_warnings"] == [], res["hover"]
    assert res["exit"] == 0 and res["stop_reply"] is not None and res["stop_reply"].disarmed
    assert res["after"].status is ca.OutcomeStatus.REFUSED and "stopped" in res["after"].detail
    seqs = [s.seq for s in ticks]
    assert len(ticks) > 7.0 * 50 * 0.8 and seqs == sorted(set(seqs))  # every tick, in order, no repeats
    periods = sorted(b.t_s - a.t_s for a, b in zip(ticks, ticks[1:], strict=False))
    assert abs(periods[len(periods) // 2] - 0.02) < 0.002  # 50 Hz, timed in the child
    csv = tmp_path / "proc.csv"
    assert csv in res["files"] and sum(1 for _ in csv.open()) > 300  # recorded in the child, every tick
    print(f"\nprocess runtime: hover z {res['hover']['z']:.3f} m, {len(ticks)} tick snapshots in 7 s, "
          f"last tick {res['hover']['tick_us']:.0f} us")


def test_a_dead_loop_process_is_reported_and_commands_are_refused(tmp_path: Path) -> None:
    from runtime_doubles import api_client

    from groundstation.api import create_app

    veh = _Vehicle(tmp_path)
    holder: dict[str, ProcessRuntime] = {}

    def make() -> ProcessRuntime:
        holder["rt"] = ProcessRuntime(veh.settings)
        return holder["rt"]

    try:
        with api_client(create_app(make)) as client:
            assert client.get("/health").json()["status"] == "ok"
            rt = holder["rt"]
            assert rt.pid is not None
            os.kill(rt.pid, signal.SIGSTOP)  # a hung loop process: alive, silent
            try:
                t_end = time.monotonic() + 10.0
                r = client.get("/health")
                while r.status_code != 503 and time.monotonic() < t_end:
                    time.sleep(0.1)
                    r = client.get("/health")
                assert r.status_code == 503 and "stalled" in r.json()["detail"], r.text
                st = client.get("/state")  # never the last snapshot as if it were now (issue 16)
                assert st.status_code == 503 and st.json()["status"] == "stale", st.text
                assert "stalled" in st.json()["detail"] and "supervisor" in st.json()["last_snapshot"]
            finally:
                os.kill(rt.pid, signal.SIGCONT)
            t_end = time.monotonic() + 10.0
            while client.get("/health").status_code != 200 and time.monotonic() < t_end:
                time.sleep(0.1)
            assert client.get("/health").json()["status"] == "ok"  # it answers again: healthy again
            os.kill(rt.pid, signal.SIGKILL)
            t_end = time.monotonic() + 10.0
            r = client.get("/health")
            while r.status_code != 503 and time.monotonic() < t_end:
                time.sleep(0.05)
                r = client.get("/health")
            assert r.status_code == 503, r.text
            assert "exited unexpectedly" in r.json()["detail"] and "-9" in r.json()["detail"]
            st = client.get("/state")  # was 200 with the dead loop's "flying, armed" (issue 16)
            assert st.status_code == 503 and "exited unexpectedly" in st.json()["detail"], st.text
            with client.websocket_connect("/telemetry?rate_hz=20") as ws:  # /telemetry says so too, and closes
                assert json.loads(ws.receive_text())["status"] == "stale"
            t0 = time.monotonic()
            r = client.post("/arm", json={})
            assert r.status_code == 409 and "exited unexpectedly" in r.json()["detail"]
            assert time.monotonic() - t0 < 2.0  # refused at once, not after a timeout
    finally:
        veh.close()


def test_the_child_never_blocks_on_a_slow_parent_and_never_loses_a_reply() -> None:
    """The parent stops reading: snapshots beyond the socket's room are dropped and counted (the tick goes on at
    once), a reply is kept in order in the outbox and arrives once the parent reads again; EOF reaches the
    child's request queue as None (the parent is gone)."""
    from groundstation.loop_process import _ChildBridge

    async def run() -> tuple[int, list[object], object, float]:
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        child.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 16384)
        parent.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16384)
        bridge = _ChildBridge(child, asyncio.get_running_loop())
        snap = Snapshot(seq=1, events=())
        t0 = time.perf_counter()
        for i in range(2000):  # the parent reads nothing meanwhile
            bridge.send_snapshot(dataclasses.replace(snap, seq=i + 1))
        worst = time.perf_counter() - t0
        out = ca.CommandOutcome(ca.OutcomeStatus.OK, "armed")
        bridge.send_control(CommandReply(41, out, load_settings().mocap))
        bridge.send_control(CommandReply(42, out, load_settings().mocap))
        bridge.send_snapshot(snap)  # behind queued replies: dropped, the replies keep their order
        got: list[object] = []
        parent.setblocking(False)
        t_end = time.monotonic() + 5.0
        while len([m for m in got if isinstance(m, CommandReply)]) < 2 and time.monotonic() < t_end:
            try:
                got.append(decode(parent.recv(1 << 20)))
            except BlockingIOError:
                await asyncio.sleep(0.01)
        parent.close()
        req = await asyncio.wait_for(bridge.requests.get(), 5.0)
        dropped = bridge.snapshots_dropped
        bridge.close()
        return dropped, got, req, worst

    dropped, got, req, worst = asyncio.run(run())
    snaps = [m for m in got if isinstance(m, SnapshotMsg)]
    replies = [m.req_id for m in got if isinstance(m, CommandReply)]
    assert replies == [41, 42]
    assert dropped > 0 and len(snaps) + dropped == 2001  # every snapshot either delivered or counted
    assert [m.snapshot.seq for m in snaps] == sorted(m.snapshot.seq for m in snaps)
    assert req is None  # the parent closed its end
    print(f"\n{len(snaps)} snapshots delivered, {dropped} dropped while the parent did not read; "
          f"2000 sends in {worst * 1e3:.1f} ms")


def test_gc_runs_only_after_ticks_with_cpythons_thresholds_and_frees_cycles() -> None:
    """``GcPacer``: allocations past the threshold trigger no collection by themselves; ``after_tick`` runs the one
    CPython would have run (generation 0, then 1 every 10th, 2 every 100th at the default thresholds) and frees
    cyclic garbage; ``close`` gives automatic collection back."""
    import gc
    import weakref

    from groundstation.loop_process import GcPacer

    class Node:
        pass

    seen: list[int] = []

    def cb(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            seen.append(info["generation"])

    gc.collect()
    pacer = GcPacer()
    gc.callbacks.append(cb)
    try:
        assert not gc.isenabled()
        t0, t1, t2 = gc.get_threshold()
        a, b = Node(), Node()
        a.peer, b.peer = b, a  # type: ignore[attr-defined]
        ref = weakref.ref(a)
        del a, b
        keep = [Node() for _ in range(5 * t0)]  # far past the generation-0 threshold
        assert seen == [] and ref() is not None  # no collection by itself
        pacer.after_tick()
        assert seen == [0] and ref() is None  # one, the young generation, and the cycle is gone
        for _ in range(3 * t1 * t2):
            keep.append([Node() for _ in range(t0 + 1)])  # net allocations past the threshold each "tick"
            pacer.after_tick()
            if len(keep) > 20:
                del keep[:10]
        n0, n1, n2 = (seen.count(g) for g in (0, 1, 2))
        assert n0 > n1 > n2 >= 1 and n1 >= t2  # older generations at CPython's cadence (about 1 in 10)
        assert pacer.collections[0] + pacer.collections[1] + pacer.collections[2] == len(seen)
        assert "gen0" in pacer.summary()
    finally:
        gc.callbacks.remove(cb)
        pacer.close()
    assert gc.isenabled()


def test_the_servers_modules_do_not_load_numba() -> None:
    """With the loop in a process of its own, the server's process imports the API, the runtime, the loop's module
    and the dashboard but builds no loop or link: numba (~80 MB of RSS) stays out of it."""
    import subprocess
    import sys

    code = ("import sys, groundstation.api, groundstation.app, groundstation.loop, groundstation.loop_process, "
            "groundstation.link.mavlink, web.dashboard; print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "False", out.stdout + out.stderr
