"""Fault injection in lockstep: the real runtime flies the fake vehicle through the fault proxies.

Every test takes off to 1.0 m, hovers, injects one fault on the wire (``groundstation.faults.proxy``), and
checks, on the simulator's ground truth sampled every tick: the vehicle never leaves the geofence box, never
flips (tilt < 90 deg) and is not crashed; it ends as docs/reliability.md's table says (holds, or lands and
disarms); and the event is recorded (snapshot events / supervisor failsafe reason). Bounded in simulated and
wall time (the rig raises ``LockstepStalled``), so nothing hangs.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from groundstation import commands_api as ca
from groundstation.faults.proxy import LinkFault, LinkFaultKind, MocapFault, MocapFaultKind
from groundstation.faults.rig import FaultRig
from groundstation.lockstep_harness import RigConfig
from groundstation.settings import SafetySettings
from groundstation.sim.config import ArmKind, PhysicsConfig
from groundstation.sim.interface import PhysicsState
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.snapshot import Failsafe, Snapshot, SupervisorState

S = SupervisorState
ALT_M = 1.0
_PWM = {"min_us": 1000, "max_us": 2000}
OVERRIDES: dict[str, Any] = {
    "link": {"fix_params": True, "roll_pwm": _PWM, "pitch_pwm": _PWM, "yaw_pwm": _PWM, "throttle_pwm": _PWM},
    "loop": {"rate_hz": 50.0},
}
FENCE = SafetySettings()


def tilt_rad(q: tuple[float, float, float, float]) -> float:
    w, x, y, z = q
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))  # R[2][2] of body FLU -> ENU


@dataclass
class Watch:
    """Ground truth every tick: worst fence excursion and tilt, crash flag."""

    truths: list[PhysicsState] = field(default_factory=list)

    def add(self, st: PhysicsState | None) -> None:
        if st is not None and (not self.truths or st.t_s != self.truths[-1].t_s):
            self.truths.append(st)

    def outside_fence_m(self) -> float:
        worst = 0.0
        lo, hi = FENCE.fence_lower_m, FENCE.fence_upper_m
        for st in self.truths:
            for i in range(3):
                worst = max(worst, lo[i] - st.p_enu_m[i], st.p_enu_m[i] - hi[i])
        return worst

    def max_tilt_rad(self) -> float:
        return max(tilt_rad(st.q_wxyz) for st in self.truths)

    def crashed(self) -> bool:
        return any(st.crashed for st in self.truths)

    def down(self) -> bool:
        """The vehicle ends on the ground: its contact flag, or at rest within 1 cm of its height before take-off
        (the flag is the contact of one physics tick, and a sample may fall on a tick just off contact)."""
        st, rest = self.truths[-1], self.truths[0]
        return st.on_ground or (abs(st.p_enu_m[2] - rest.p_enu_m[2]) < 0.01 and math.hypot(*st.v_enu_m_s) < 0.2)


def rig_config(tmp: Path, seed: int = 1, wall_limit_s: float = 150.0, **over: Any) -> RigConfig:
    """The rig of every fault test; ``over``: extra settings sections."""
    return RigConfig(seed=seed, physics=PhysicsConfig(arm_kind=ArmKind.NONE),
                     mocap=MocapStreamConfig(rate_hz=100.0), settings_overrides={**OVERRIDES, **over},
                     data_dir=tmp, wall_limit_s=wall_limit_s)


async def take_off(rig: FaultRig) -> Snapshot:
    s = await rig.hold_when(lambda s: s.supervisor.state is S.READY, max_sim_s=20.0)
    assert s.supervisor.state is S.READY, s.supervisor
    rig.release()
    assert (await rig.call(ca.RecorderStart("fault"))).ok
    assert (await rig.call(ca.Arm())).ok
    assert (await rig.call(ca.Takeoff(ALT_M, 0.5))).ok
    ok = await rig.run_until(lambda s: s.com is not None and abs(s.com.p_m[2] - ALT_M) < 0.05
                             and s.trajectory.t_s > 4.0, max_sim_s=15.0)
    assert ok, rig.snap().supervisor
    return await rig.wait_sim(1.0)


def fly(tmp: Path, script: Callable[[FaultRig, Watch], Awaitable[Any]], config: RigConfig | None = None
        ) -> tuple[Watch, Any, list[Snapshot]]:
    watch = Watch()

    async def main() -> tuple[Any, list[Snapshot]]:
        async with FaultRig(config or rig_config(tmp)) as rig:
            rig.on_snapshot = lambda _s: watch.add(rig.truth())
            result = await script(rig, watch)
            return result, rig.log

    result, log = asyncio.run(main())
    assert watch.outside_fence_m() <= 0.0, f"left the geofence by {watch.outside_fence_m():.2f} m"
    assert watch.max_tilt_rad() < math.pi / 2, f"flipped: tilt {math.degrees(watch.max_tilt_rad()):.0f} deg"
    assert not watch.crashed()
    return watch, result, log


def events_text(log: list[Snapshot]) -> str:
    return "\n".join(e.text for e in log[-1].events)


def disarmed_on_ground(s: Snapshot) -> bool:
    return not s.link.armed and s.supervisor.state in (S.CONNECTED, S.READY)


async def hover_steady(rig: FaultRig, sim_s: float) -> Snapshot:
    s = await rig.wait_sim(sim_s)
    rig.release()
    return s


# ---------------------------------------------------------------------------------------- mocap dropouts
@pytest.mark.parametrize("duration_s", [0.02, 0.1, 0.5, 2.0])
def test_mocap_dropout(tmp_path: Path, duration_s: float) -> None:
    """Below the 100 ms mocap timeout nothing happens (holds); beyond it the blind failsafe lands."""

    async def script(rig: FaultRig, watch: Watch) -> tuple[float, Snapshot]:
        s0 = await take_off(rig)
        rig.release()
        t0 = s0.t_s
        rig.mocap.inject(MocapFault(MocapFaultKind.DROPOUT, duration_s))
        s = await hover_steady(rig, duration_s + 1.5)
        if duration_s <= FENCE.mocap_timeout_s:
            assert s.supervisor.state is S.FLYING and s.supervisor.failsafe is Failsafe.NONE
            assert s.com is not None and abs(s.com.p_m[2] - ALT_M) < 0.1
        else:
            ok = await rig.run_until(disarmed_on_ground, max_sim_s=20.0)
            assert ok, rig.snap().supervisor
        return rig.snap().t_s - t0, rig.snap()

    watch, (t_end, s), log = fly(tmp_path, script)
    st = watch.truths[-1]
    lost = [x for x in log if x.supervisor.failsafe is Failsafe.MOCAP_LOST]
    if duration_s <= FENCE.mocap_timeout_s:
        assert not lost and not st.on_ground
    else:
        assert lost and st.on_ground and not s.link.armed
        assert "mocap" in events_text(log).lower() or "mocap" in lost[0].supervisor.failsafe_reason.lower()
        print(f"\ndropout {duration_s} s: on the ground and disarmed {t_end:.2f} s after the fault")
    assert s.mocap.frames > 0 and rig_stats_ok(s)


def rig_stats_ok(s: Snapshot) -> bool:
    return s.loop.tick_errors == 0


# ---------------------------------------------------------------------------------------- faults it rides through
def test_benign_wire_faults_in_sequence_hold(tmp_path: Path) -> None:
    """Duplicates, stale frames (< 1 s old), reordering and garbage bytes on the MAVLink link, one after the
    other in one flight: the receiver drops what it must (counted), the vehicle holds its point."""
    faults = [MocapFault(MocapFaultKind.DUPLICATE, 1.0), MocapFault(MocapFaultKind.STALE, 1.0, delay_s=0.3),
              MocapFault(MocapFaultKind.REORDER, 1.0), LinkFault(LinkFaultKind.GARBAGE, 2.0, corrupt_prob=0.5, seed=3)]

    async def script(rig: FaultRig, watch: Watch) -> list[Snapshot]:
        s0 = await take_off(rig)
        rig.release()
        p0 = s0.com.p_m if s0.com else (0.0, 0.0, ALT_M)
        after = []
        for f in faults:
            (rig.mocap if isinstance(f, MocapFault) else rig.link).inject(f)  # type: ignore[attr-defined]
            s = await hover_steady(rig, f.duration_s + 0.5)
            assert s.supervisor.state is S.FLYING and s.supervisor.failsafe is Failsafe.NONE, (f, s.supervisor)
            assert s.com is not None and math.dist(s.com.p_m, p0) < 0.1, (f, s.com.p_m)
            after.append(s)
        assert rig.mocap.stats().duplicated > 50 and rig.mocap.stats().stale_sent > 50
        assert rig.mocap.stats().reordered > 20
        lp = rig.link.stats()
        assert lp.garbage_sent > 20 and lp.corrupted > 10
        return after

    watch, after, log = fly(tmp_path, script)
    dup, stale, reorder, garbage = after
    assert dup.mocap.duplicates > 50  # counted by the receiver's checks (docs/runtime.md), none accepted
    assert stale.mocap.out_of_order > 50
    assert reorder.mocap.out_of_order > stale.mocap.out_of_order
    assert garbage.link.connected
    assert garbage.link.packets_bad > reorder.link.packets_bad + 20  # counted by the link, shown in /state
    print(f"\nreceiver: duplicates {garbage.mocap.duplicates}, out of order {garbage.mocap.out_of_order}; "
          f"link bad packets {garbage.link.packets_bad}")


# ---------------------------------------------------------------------------------------- faults that land
def _lost_then_landed(log: list[Snapshot]) -> Snapshot:
    lost = [x for x in log if x.supervisor.failsafe is Failsafe.MOCAP_LOST]
    assert lost, "no mocap-lost failsafe"
    return lost[0]


@pytest.mark.parametrize("kind", [MocapFaultKind.BODY_LOST, MocapFaultKind.BODY_ID_CHANGED])
def test_vehicle_body_lost_or_renumbered_lands(tmp_path: Path, kind: MocapFaultKind) -> None:
    """The vehicle's rigid body untracked, or arriving under another id: no vehicle pose -> blind landing."""

    async def script(rig: FaultRig, watch: Watch) -> float:
        s0 = await take_off(rig)
        rig.release()
        rig.mocap.inject(MocapFault(kind, 30.0, other_body_id=7))
        ok = await rig.run_until(disarmed_on_ground, max_sim_s=25.0)
        assert ok, rig.snap().supervisor
        return rig.snap().t_s - s0.t_s

    watch, t_land, log = fly(tmp_path, script)
    first = _lost_then_landed(log)
    assert "mocap lost" in first.supervisor.failsafe_reason
    assert watch.down()
    print(f"\n{kind}: down and disarmed {t_land:.2f} s after the fault")


def test_body_swap_with_a_load_on_the_floor(tmp_path: Path) -> None:
    """The vehicle's id swapped with a brick's on the floor 0.8 m away: the estimate jumps 1 m down and sideways."""

    async def script(rig: FaultRig, watch: Watch) -> float:
        await rig.hold_when(lambda s: s.link.connected, max_sim_s=5.0)
        await asyncio.to_thread(rig.sim_call, lambda ph: ph.spawn_load("brick", (0.8, 0.0, 0.03)))
        rig.release()
        s0 = await take_off(rig)
        rig.release()
        rig.mocap.inject(MocapFault(MocapFaultKind.BODY_SWAP, 30.0, other_body_id=20))
        ok = await rig.run_until(disarmed_on_ground, max_sim_s=25.0)
        assert ok, rig.snap().supervisor
        return rig.snap().t_s - s0.t_s

    watch, t_land, log = fly(tmp_path, script)
    assert "vehicle pose jumped" in events_text(log)  # the pose guard latched: blind landing
    first = _lost_then_landed(log)
    assert watch.down() and math.hypot(*watch.truths[-1].p_enu_m[:2]) < 0.5
    print(f"\nbody swap: down and disarmed {t_land:.2f} s after the fault (mocap lost at +"
          f"{first.t_s - (t_land and first.t_s):.2f})")


def test_frozen_pose(tmp_path: Path) -> None:
    """The same pose repeated with fresh timestamps for 3 s."""

    async def script(rig: FaultRig, watch: Watch) -> float:
        s0 = await take_off(rig)
        rig.release()
        rig.mocap.inject(MocapFault(MocapFaultKind.FROZEN, 3.0))
        ok = await rig.run_until(disarmed_on_ground, max_sim_s=25.0)
        assert ok, rig.snap().supervisor
        return rig.snap().t_s - s0.t_s

    watch, t_land, log = fly(tmp_path, script)
    assert "vehicle pose frozen" in events_text(log)
    _lost_then_landed(log)
    assert watch.down()
    print(f"\nfrozen pose: down and disarmed {t_land:.2f} s after the fault")


def test_a_rounded_pose_repeated_at_rest_does_not_fail_the_take_off(tmp_path: Path) -> None:
    """Issue 14 (1): a mocap that repeats the identical pose while the vehicle sits (here: rounded to 0.1 mm and
    1e-4, as a rounded or filtered SDK stream; SITL) for 8 s, then a take-off. Before: the first airborne frame was
    "frozen for 8 s", mocap_lost fired just after take-off and a blind landing followed. The rounding lasts through
    the lift-off (11 s from the start of the fault), not through the hover: the noise-free simulated hover can hold
    still within 0.1 mm long enough to repeat a rounded pose for 0.1 s in the air, which no flying vehicle does, and
    there the frozen check rightly flags it."""

    async def script(rig: FaultRig, watch: Watch) -> list[Snapshot]:
        await rig.hold_when(lambda s: s.supervisor.state is S.READY, max_sim_s=20.0)
        rig.mocap.inject(MocapFault(MocapFaultKind.ROUNDED, 11.0, quantum_m=1e-4))
        rig.release()
        await rig.wait_sim(8.0)
        rig.release()
        assert (await rig.call(ca.Arm())).ok
        assert (await rig.call(ca.Takeoff(ALT_M, 0.5))).ok
        ok = await rig.run_until(lambda s: s.com is not None and abs(s.com.p_m[2] - ALT_M) < 0.05
                                 and s.trajectory.t_s > 4.0, max_sim_s=15.0)
        assert ok, rig.snap().supervisor
        await rig.wait_sim(2.0)
        rig.release()
        return rig.log

    watch, log, _ = fly(tmp_path, script)
    assert not [x for x in log if x.supervisor.failsafe is not Failsafe.NONE], events_text(log)
    assert "frozen" not in events_text(log)
    assert log[-1].supervisor.state is S.FLYING and abs(watch.truths[-1].p_enu_m[2] - ALT_M) < 0.1


def test_stale_frames_older_than_a_second(tmp_path: Path) -> None:
    """Frames from 1.5 s ago replayed after each frame (before: beyond the receiver's restart threshold, each taken
    for a mocap restart and left to the pose guard; now the receiver drops them: a replayed timeline, however
    consistent, does not displace a stream that goes on)."""

    async def script(rig: FaultRig, watch: Watch) -> Snapshot:
        s0 = await take_off(rig)
        rig.release()
        rig.mocap.inject(MocapFault(MocapFaultKind.STALE, 2.0, delay_s=1.5))
        s = await hover_steady(rig, 3.0)
        assert s.com is not None and s0.com is not None and math.dist(s.com.p_m, s0.com.p_m) < 0.1
        assert s.supervisor.state is S.FLYING and s.supervisor.failsafe is Failsafe.NONE
        return s

    watch, s, log = fly(tmp_path, script)
    assert rig_stats_ok(s) and s.mocap.out_of_order > 150 and s.mocap.future == 0  # the receiver dropped them
    assert abs(watch.truths[-1].p_enu_m[2] - ALT_M) < 0.1


# ---------------------------------------------------------------------------------------- the MAVLink link
def test_link_cut_then_restored_holds(tmp_path: Path) -> None:
    """Both directions dead for 2 s (below RC_OVERRIDE_TIME 3 s): detected, shown, then a hold where it is."""

    async def script(rig: FaultRig, watch: Watch) -> tuple[float, Snapshot]:
        s0 = await take_off(rig)
        rig.release()
        rig.link.inject(LinkFault(LinkFaultKind.CUT, 2.0))
        s = await rig.hold_when(lambda s: s.supervisor.failsafe is Failsafe.LINK_LOST, max_sim_s=3.0)
        rig.release()
        assert s.supervisor.failsafe is Failsafe.LINK_LOST
        detected = s.t_s - s0.t_s
        ok = await rig.run_until(lambda s: s.link.connected and s.supervisor.failsafe is Failsafe.NONE, 5.0)
        assert ok
        s = await hover_steady(rig, 2.0)
        assert s.supervisor.state is S.FLYING and s.link.armed
        return detected, s

    watch, (detected, s), log = fly(tmp_path, script)
    assert detected <= 2.0
    assert not watch.truths[-1].on_ground
    print(f"\nlink cut: detected after {detected:.2f} s; after it: {s.supervisor.state}, {s.trajectory.name}")


def test_vehicle_reboot_mid_flight(tmp_path: Path) -> None:
    """The autopilot reboots at 1 m (link silent 2 s, back disarmed): the vehicle falls; the ground station
    sees the link loss, then a disarmed vehicle, and stops commanding."""

    async def script(rig: FaultRig, watch: Watch) -> Snapshot:
        await take_off(rig)
        rig.release()
        await rig.reboot_vehicle(2.0)
        ok = await rig.run_until(lambda s: s.link.connected and not s.link.armed and s.t_s > 0, max_sim_s=6.0)
        assert ok, rig.snap().supervisor
        s = await hover_steady(rig, 3.0)
        return s

    watch, s, log = fly(tmp_path, script)
    ev = events_text(log)
    assert "no vehicle heartbeat" in ev or any(x.supervisor.failsafe is Failsafe.LINK_LOST for x in log)
    assert "vehicle reports disarmed" in ev and s.supervisor.state in (S.CONNECTED, S.READY)
    assert watch.down() and not s.link.armed
    fall = next(st.t_s for st in watch.truths if st.t_s > log[0].t_s and st.on_ground and st.p_enu_m[2] < 0.3
                and st.t_s > 5.0)
    print(f"\nreboot: fell to the ground at t {fall:.2f} s; {s.supervisor.state}")


# ---------------------------------------------------------------------------------------- real time
class RealTimeFlight:
    """``groundstation serve`` (a subprocess, as in the lab) flying SimVehicle (a thread here) in real time,
    optionally with the mocap stream through a ``MocapFaultProxy`` in real-time mode (datagrams really
    withheld / delayed)."""

    def __init__(self, tmp: Path, mocap_proxy: bool = False, extra_set: tuple[str, ...] = ()) -> None:
        import dataclasses
        import json
        import socket
        import subprocess
        import sys

        from groundstation.faults.proxy import MocapFaultProxy
        from groundstation.netutil import free_port as free_udp_port
        from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

        base = PhysicsConfig(arm_kind=ArmKind.NONE)
        phys = dataclasses.replace(base, rate_loop=dataclasses.replace(base.rate_loop, rate_loop_only=True))
        gs_mocap_port = free_udp_port()
        self.gs_mocap_port = gs_mocap_port
        self.proxy = MocapFaultProxy(("127.0.0.1", gs_mocap_port), lockstep=False) if mocap_proxy else None
        target = self.proxy.address if self.proxy else ("127.0.0.1", gs_mocap_port)
        self.v = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), mocap=MocapStreamConfig(
            rate_hz=100.0, target=target)), physics_config=phys)
        with socket.socket() as sk:
            sk.bind(("127.0.0.1", 0))
            self.rest_port = int(sk.getsockname()[1])
        pwm = json.dumps(_PWM)
        cmd = [sys.executable, "-m", "groundstation.cli", "serve",
               "--mavlink", f"udpout:127.0.0.1:{self.v.mavlink_address[1]}",
               "--mocap", f"udp:127.0.0.1:{gs_mocap_port}",
               "--port", str(self.rest_port), "--no-dashboard", "--set", "link.fix_params=true",
               "--set", f"link.roll_pwm={pwm}", "--set", f"link.pitch_pwm={pwm}", "--set", f"link.yaw_pwm={pwm}",
               "--set", f"link.throttle_pwm={pwm}", "--set", "gains.ky=1.0",
               "--set", f"data_dir={json.dumps(str(tmp))}", *(a for kv in extra_set for a in ("--set", kv))]
        self.watch = Watch()
        self.v.start()
        self._log = open(tmp / "serve.log", "w")  # noqa: SIM115  (closed in close)
        # its own process group: the server's process and its control loop's (loop.process), killed together
        self.gs = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True)

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.rest_port}"

    def take_off(self) -> None:
        import httpx

        from groundstation.faults.load import take_off

        async def fly() -> None:
            async with httpx.AsyncClient() as client:
                await take_off(client, self.base, ALT_M)

        try:
            asyncio.run(asyncio.wait_for(fly(), 75.0))
        except TimeoutError as exc:
            raise AssertionError(f"{exc}; vehicle {self.v.latest_state}") from exc

    def state(self) -> dict[str, Any]:
        import httpx

        return dict(httpx.get(f"{self.base}/state", timeout=5.0).json())

    def loop_pid(self) -> int | None:
        """The control loop's process (a child of ``serve``), None if there is none."""
        import psutil

        with contextlib.suppress(psutil.Error):
            for c in psutil.Process(self.gs.pid).children():
                return int(c.pid)
        return None

    def kill_group(self) -> None:
        """kill -9 the whole ground station: the server's process and the control loop's."""
        import os
        import signal

        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.gs.pid, signal.SIGKILL)

    def close(self) -> None:
        if self.gs.poll() is None:
            self.gs.kill()
            self.gs.wait(10.0)
        self.kill_group()  # a control loop process still there
        self._log.close()
        self.v.stop()
        self.v.join(5.0)
        if self.proxy is not None:
            self.proxy.close()


def test_realtime_mocap_jitter_then_a_real_dropout(tmp_path: Path) -> None:
    """Real time, real datagrams: 2 s of 0-25 ms arrival jitter (reordering included) -> holds; then 500 ms
    with every datagram withheld -> mocap-lost failsafe, blind then closed-loop landing, disarmed."""
    import time

    f = RealTimeFlight(tmp_path, mocap_proxy=True)
    assert f.proxy is not None
    try:
        f.take_off()
        f.proxy.inject(MocapFault(MocapFaultKind.JITTER, 2.0, delay_s=0.025, seed=2))
        t_end = time.monotonic() + 2.5
        while time.monotonic() < t_end:
            f.watch.add(f.v.latest_state)
            time.sleep(0.01)
        s = f.state()
        assert s["supervisor"]["state"] == "flying" and s["supervisor"]["failsafe"] == "none", s["supervisor"]
        assert abs(f.v.latest_state.p_enu_m[2] - ALT_M) < 0.15  # type: ignore[union-attr]
        jitter_stats = f.proxy.stats()
        assert jitter_stats.delayed > 100
        f.proxy.inject(MocapFault(MocapFaultKind.DROPOUT, 0.5))
        t0 = f.v.t_sim_s
        t_down = None
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end:
            f.watch.add(f.v.latest_state)
            st = f.v.latest_state
            if st is not None and st.on_ground and not f.v.autopilot.armed:
                t_down = f.v.t_sim_s
                break
            time.sleep(0.01)
        s = f.state()
        events = " ".join(e["text"] for e in s["events"])
    finally:
        f.close()
    assert t_down is not None, "not landed and disarmed within 30 s"
    assert "mocap lost" in events and f.proxy.stats().withheld > 30
    w = f.watch
    assert w.outside_fence_m() <= 0.0 and w.max_tilt_rad() < math.pi / 2 and not w.crashed()
    print(f"\nreal time: jitter 2 s held ({jitter_stats.delayed} datagrams delayed); dropout 500 ms: down and "
          f"disarmed {t_down - t0:.2f} s after")


def test_ground_station_killed_mid_flight_the_vehicle_lands_itself(tmp_path: Path) -> None:
    """``groundstation serve`` (a subprocess) flies the fake vehicle (a thread here) in real time; kill -9 it (both
    of its processes: the server's and the control loop's) at 1 m: no more RC overrides, the vehicle's RC failsafe
    (RC_OVERRIDE_TIME) lands it (LAND) and it disarms on touchdown. Bounded: ~2 min of wall time in all."""
    import time

    from groundstation.faults.load import TAKEOFF_RETRIES
    from groundstation.sim.autopilot import Mode

    f = RealTimeFlight(tmp_path)
    v, gs, watch = f.v, f.gs, f.watch
    try:
        f.take_off()
        st = v.latest_state
        assert st is not None and abs(st.p_enu_m[2] - ALT_M) < 0.15 and v.autopilot.armed
        assert f.loop_pid() is not None  # serve runs the loop in its own process (loop.process)
        f.kill_group()  # both of the ground station's processes
        gs.wait(10.0)
        t_kill = v.t_sim_s
        t_land_mode = t_down = None
        wall_end = time.monotonic() + 30.0
        while time.monotonic() < wall_end:
            watch.add(v.latest_state)
            if t_land_mode is None and v.autopilot.mode is Mode.LAND:
                t_land_mode = v.t_sim_s
            if not v.autopilot.armed and v.latest_state is not None and v.latest_state.on_ground:
                t_down = v.t_sim_s
                break
            time.sleep(0.01)
    finally:
        f.close()
    assert t_land_mode is not None, "the vehicle never switched to LAND"
    assert t_down is not None, "the vehicle did not land and disarm within 30 s"
    assert watch.outside_fence_m() <= 0.0 and watch.max_tilt_rad() < math.pi / 2 and not watch.crashed()
    last = watch.truths[-1]  # LAND has no horizontal position control without GPS: it drifts (in the fence)
    print(f"\nkill -9 at 1 m: LAND after {t_land_mode - t_kill:.2f} s, down and disarmed after {t_down - t_kill:.2f} s"
          f" (sim time), drift {math.hypot(last.p_enu_m[0], last.p_enu_m[1]):.2f} m; retries {TAKEOFF_RETRIES}")


def test_server_process_killed_mid_flight_the_loop_process_lands_and_exits(tmp_path: Path) -> None:
    """kill -9 of ``serve``'s main process only (REST gone) at 1 m: its control loop's process (loop.process) sees
    its socket close, lands the vehicle under control (the supervisor's landing, not the vehicle's RC failsafe:
    the RC overrides never stop), disarms on touchdown and exits. The vehicle stays in the fence, never flips."""
    import signal
    import time

    import psutil

    from groundstation.sim.autopilot import Mode

    f = RealTimeFlight(tmp_path)
    v, gs, watch = f.v, f.gs, f.watch
    try:
        f.take_off()
        loop_pid = f.loop_pid()
        assert loop_pid is not None
        child = psutil.Process(loop_pid)
        gs.send_signal(signal.SIGKILL)
        gs.wait(10.0)
        t_kill = v.t_sim_s
        t_down = None
        modes = set()
        wall_end = time.monotonic() + 40.0
        while time.monotonic() < wall_end:
            watch.add(v.latest_state)
            modes.add(v.autopilot.mode)
            if t_down is None and not v.autopilot.armed and v.latest_state is not None and v.latest_state.on_ground:
                t_down = v.t_sim_s
            if t_down is not None and not child.is_running():
                break
            time.sleep(0.01)
        exited = not child.is_running() or child.status() == psutil.STATUS_ZOMBIE
    finally:
        f.close()
    assert t_down is not None, "the vehicle did not land and disarm within 40 s"
    assert Mode.LAND not in modes, "the vehicle's RC failsafe landed it: the loop process stopped commanding"
    assert exited, "the control loop process did not exit after landing"
    assert watch.outside_fence_m() <= 0.0 and watch.max_tilt_rad() < math.pi / 2 and not watch.crashed()
    log_text = (tmp_path / "serve.log").read_text()
    assert "main process is gone" in log_text
    print(f"\nmain process killed at 1 m: the loop process landed it, down and disarmed after {t_down - t_kill:.2f} s")
