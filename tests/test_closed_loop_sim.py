"""Closed loop against the fake vehicle in lockstep, through real loopback sockets (MAVLink + MCP1).

The whole ground-station runtime (``build_runtime``: MAVLink link, UDP mocap source, estimator,
supervisor, controller, recorder) flies ``SimVehicle`` (MuJoCo physics + ArduCopter emulation). In
lockstep the simulated time only advances as far as the ground station has answered, so the
results do not depend on the machine's speed; every wait below is bounded in wall-clock time so a
broken piece fails the test instead of hanging it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import select
import socket
import threading
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

from controllers.trajectory import HoldSpec, ThesisSequenceSpec
from groundstation import commands_api as ca
from groundstation.app import Runtime, build_runtime
from groundstation.netutil import free_port as free_udp_port
from groundstation.settings import Settings, load_settings
from groundstation.sim.config import ArmKind, PhysicsConfig
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig
from groundstation.snapshot import Failsafe, Snapshot, SupervisorState

# The thesis's set-up: the ground station selects ACRO before arming (ArduCopter's default ACRO, attitude
# target on) and flies the default gains, heading gain ky = 5 1/s included (FlightGains).
WALL_LIMIT_S = 300.0  # per test: the flights take ~5-40 s of wall time, far more on a loaded shared 2-core machine
S = SupervisorState


_free_port = free_udp_port  # groundstation/netutil.py


def _physics() -> PhysicsConfig:
    return dataclasses.replace(PhysicsConfig(), arm_kind=ArmKind.NONE)


class UdpProxy:
    """GCS <-> vehicle MAVLink relay on loopback whose vehicle->GCS direction can be cut (a dead radio
    downlink). Commands keep flowing up, so the lockstep simulator keeps running."""

    def __init__(self, vehicle: tuple[str, int]) -> None:
        self.vehicle = vehicle
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = int(self.sock.getsockname()[1])
        self.up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.up.bind(("127.0.0.1", 0))
        self.gcs: tuple[str, int] | None = None
        self.downlink_cut = False
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.sock, self.up], [], [], 0.05)
            for s in r:
                data, addr = s.recvfrom(65535)
                if s is self.sock:
                    self.gcs = addr
                    self.up.sendto(data, self.vehicle)
                elif self.gcs is not None and not self.downlink_cut:
                    self.sock.sendto(data, self.gcs)

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        self.sock.close()
        self.up.close()


class Flight:
    """One lockstep flight: the sim thread, the runtime, and a log of every published snapshot."""

    def __init__(self, tmp: Path, proxy: bool = False, rate_hz: float = 35.0) -> None:
        self.mocap_port = _free_port()
        self.sim = SimVehicle(
            SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), lockstep=True,
                             mocap=MocapStreamConfig(rate_hz=100.0, target=("127.0.0.1", self.mocap_port))),
            physics_config=_physics())
        self.proxy = UdpProxy(self.sim.mavlink_address) if proxy else None
        port = self.proxy.port if self.proxy else self.sim.mavlink_address[1]
        pwm = {"min_us": 1000, "max_us": 2000}
        self.settings: Settings = load_settings(None, {
            "link": {"url": f"udpout:127.0.0.1:{port}", "fix_params": True, "roll_pwm": pwm, "pitch_pwm": pwm,
                     "yaw_pwm": pwm, "throttle_pwm": pwm},
            "mocap": {"kind": "udp", "address": f"127.0.0.1:{self.mocap_port}"},
            "loop": {"lockstep": True, "rate_hz": rate_hz},
            "data_dir": str(tmp),
        })
        self.rt: Runtime = build_runtime(self.settings)
        self.log: list[Snapshot] = []
        self.rt.loop.on_tick = self.log.append
        self.t_wall0 = time.monotonic()

    def now(self) -> Snapshot:
        return self.rt.loop.latest()

    async def until(self, cond: Callable[[Snapshot], bool], sim_s: float, what: str) -> Snapshot:
        """Wait (bounded in sim and wall time) until ``cond`` holds; fail with ``what`` otherwise."""
        t_end = self.now().t_s + sim_s
        while time.monotonic() - self.t_wall0 < WALL_LIMIT_S:
            s = self.now()
            if cond(s):
                return s
            if s.t_s > t_end:
                break
            if self.sim.error is not None:
                raise AssertionError(f"simulator died: {self.sim.error!r}")
            await asyncio.sleep(0.01)
        s = self.now()
        raise AssertionError(f"timed out waiting for {what}: state {s.supervisor}, t {s.t_s:.2f} s")

    async def wait_sim(self, sim_s: float) -> Snapshot:
        t_end = self.now().t_s + sim_s
        return await self.until(lambda s: s.t_s >= t_end, sim_s + 1.0, f"{sim_s} s of flight")

    async def call(self, cmd: ca.Command) -> ca.CommandOutcome:
        out = await self.rt.commands.call(cmd, timeout_s=20.0)
        assert out.ok, (cmd, out)
        return out

    async def take_off(self, altitude_m: float) -> None:
        await self.until(lambda s: s.supervisor.state is S.READY, 30.0, "ready (link, mocap, preflight)")
        await self.call(ca.Arm())
        await self.call(ca.Takeoff(altitude_m, 0.5))
        await self.until(lambda s: s.com is not None and abs(s.com.p_m[2] - altitude_m) < 0.05, 30.0, "climb")

    async def land_and_disarm(self) -> Snapshot:
        await self.call(ca.Land(0.3))
        return await self.until(lambda s: s.supervisor.state in (S.READY, S.CONNECTED) and not s.link.armed,
                                40.0, "touchdown and disarm")


def fly(tmp: Path, script: Callable[[Flight], Awaitable[Any]], **kw: Any) -> tuple[Flight, Any]:
    f = Flight(tmp, **kw)

    async def main() -> Any:
        await f.rt.start()
        f.sim.start()
        try:
            return await script(f)
        finally:
            await f.rt.stop(land_first=False)

    try:
        result = asyncio.run(main())
    finally:
        f.sim.stop()
        f.sim.join(10.0)
        if f.proxy:
            f.proxy.close()
    return f, result


def rms_error(log: list[Snapshot], t0: float, t1: float) -> tuple[float, float]:
    """(RMS, max) of ||p - p*|| of the CoM over [t0, t1] (sim time)."""
    errs = [math.dist(s.com.p_m, s.reference.p_m) for s in log
            if t0 <= s.t_s <= t1 and s.com is not None and s.reference is not None]
    assert len(errs) > 10
    return math.sqrt(sum(e * e for e in errs) / len(errs)), max(errs)


def test_takeoff_hover_thesis_sequence_land_disarm(tmp_path: Path) -> None:
    leg = 30.0

    async def script(f: Flight) -> dict[str, float]:
        await f.call(ca.RecorderStart("closed_loop"))
        await f.take_off(2.0)
        await f.wait_sim(5.0)
        await f.call(ca.FlyTrajectory(ThesisSequenceSpec(leg_s=leg, smooth=True, move_s=6.0)))
        t_seq = f.now().t_s
        await f.wait_sim(5 * leg + 3.0)
        end = await f.land_and_disarm()
        await f.call(ca.RecorderStop())
        assert end.supervisor.failsafe is Failsafe.NONE
        return {"t_seq": t_seq}

    f, res = fly(tmp_path, script)
    t_seq = res["t_seq"]
    hover_rms, hover_max = rms_error(f.log, t_seq + 10.0, t_seq + leg)  # first leg, after its 6 s move
    circle_t0 = t_seq + 3 * leg + 3.0  # the circle leg (after its 3 s entry move)
    circle_rms, circle_max = rms_error(f.log, circle_t0, t_seq + 4 * leg)
    print(f"\nclosed loop (lockstep, 35 Hz, IRIS+ no arm): hover RMS {hover_rms * 1e3:.1f} mm (max "
          f"{hover_max * 1e3:.1f}), circle RMS {circle_rms * 1e3:.1f} mm (max {circle_max * 1e3:.1f})")
    assert hover_rms < 0.03 and hover_max < 0.08
    assert circle_rms < 0.10 and circle_max < 0.25
    assert all(s.loop.tick_errors == 0 for s in f.log[-5:])
    st = f.sim.latest_state
    assert st is not None and st.on_ground and not st.crashed
    f.rt.recorder.wait(30.0)
    assert (tmp_path / "closed_loop.summary.json").is_file() and (tmp_path / "closed_loop.png").is_file()


def test_mocap_cut_mid_flight_lands_safely(tmp_path: Path) -> None:
    async def script(f: Flight) -> float:
        await f.take_off(1.5)
        await f.wait_sim(3.0)
        cfg = f.sim.streamer.config

        def cut(ph: Any) -> float:
            f.sim.streamer.config = dataclasses.replace(cfg, body_drop_prob=0.999999)  # body untracked
            return float(ph.time_s)  # simulated time of the cut (lockstep: time is stopped during the call)

        t_cut = await asyncio.to_thread(f.sim.call, cut)
        await f.until(lambda s: s.supervisor.failsafe is Failsafe.MOCAP_LOST, 1.0, "mocap-lost failsafe")
        # the first snapshot with the failsafe (the poll above samples the lockstep flight only every 10 ms of
        # wall time, which may be several hundred ms of simulated time)
        s = next(x for x in list(f.log) if x.t_s >= t_cut and x.supervisor.failsafe is Failsafe.MOCAP_LOST)
        assert s.t_s - t_cut < 0.3 and s.supervisor.state is S.LANDING
        assert all(x.supervisor.failsafe is not Failsafe.MOCAP_LOST for x in list(f.log) if x.t_s < t_cut)
        await f.until(lambda s: not s.link.armed and s.supervisor.state in (S.CONNECTED, S.READY), 20.0,
                      "blind landing and disarm")
        return t_cut

    f, _ = fly(tmp_path, script)
    st = f.sim.latest_state
    assert st is not None and st.on_ground and not st.crashed
    assert math.hypot(st.p_enu_m[0], st.p_enu_m[1]) < 0.5  # came down roughly where it was


def test_link_cut_detected_within_2_s_and_resumes_with_a_hold(tmp_path: Path) -> None:
    async def script(f: Flight) -> tuple[float, float]:
        await f.take_off(1.5)
        await f.wait_sim(2.0)
        assert f.proxy is not None
        t_cut = f.now().t_s
        f.proxy.downlink_cut = True
        await f.until(lambda s: s.supervisor.failsafe is Failsafe.LINK_LOST, 5.0, "link-lost failsafe")
        # the first snapshot with the failsafe, not the poll's (10 ms of wall time may be far more lockstep time);
        # t_cut is read before the cut, so this is an upper bound of the detection time
        s = next(x for x in list(f.log) if x.t_s >= t_cut and x.supervisor.failsafe is Failsafe.LINK_LOST)
        detected = s.t_s - t_cut
        assert not s.link.connected
        await f.wait_sim(1.0)
        f.proxy.downlink_cut = False
        s = await f.until(lambda s: s.link.connected and s.supervisor.failsafe is Failsafe.NONE, 5.0, "link back")
        assert s.supervisor.state is S.FLYING and s.trajectory.name == "hold"
        await f.wait_sim(2.0)
        end = await f.land_and_disarm()
        return detected, end.t_s

    f, (detected, _) = fly(tmp_path, script, proxy=True)
    print(f"\nlink cut detected after {detected:.2f} s (sim time)")
    assert detected <= 2.0


@pytest.mark.parametrize("rate_hz", [0.0])
def test_every_mocap_frame_mode_flies(tmp_path: Path, rate_hz: float) -> None:
    async def script(f: Flight) -> float:
        await f.take_off(1.0)
        await f.wait_sim(3.0)
        s = f.now()
        assert s.loop.rate_hz == 0.0
        rms, _ = rms_error(f.log, s.t_s - 2.0, s.t_s)
        await f.land_and_disarm()
        return rms

    _, rms = fly(tmp_path, script, rate_hz=rate_hz)
    assert rms < 0.03


def heading_step_metrics(log: list[Snapshot], t0: float) -> dict[str, float]:
    """Heading error |wrap(psi - psi*)| (deg) and yaw-rate amplitude (rad/s) windows after a step at ``t0``."""
    def window(a: float, b: float) -> list[Snapshot]:
        return [s for s in log if t0 + a <= s.t_s <= t0 + b and s.vehicle is not None and s.reference is not None]

    def err_deg(s: Snapshot) -> float:
        assert s.vehicle is not None and s.reference is not None
        e = s.vehicle.rpy_rad[2] - s.reference.yaw_rad
        return abs(math.degrees(math.atan2(math.sin(e), math.cos(e))))

    def rate_amp(ss: list[Snapshot]) -> float:
        return max(abs(s.vehicle.omega_b_rad_s[2]) for s in ss if s.vehicle is not None)

    settle = window(10.0, 14.0)
    errs = [err_deg(s) for s in window(0.0, 14.0)]
    return {"err_after_10s_deg": max(err_deg(s) for s in settle),
            "rms_deg": math.sqrt(sum(e * e for e in errs) / len(errs)),
            "rate_amp_4_7": rate_amp(window(4.0, 7.0)), "rate_amp_7_10": rate_amp(window(7.0, 10.0)),
            "rate_amp_10_14": rate_amp(settle), "rate_peak": rate_amp(window(0.0, 4.0))}


def test_heading_step_90_deg_settles_with_ky_5_in_acro(tmp_path: Path) -> None:
    """Hover, then a 90 deg heading step (the reference jumps): ky = 5 1/s [6.1.3] through ArduCopter's default
    ACRO (selected by the arm procedure) settles: < 3 deg after 10 s, the yaw-rate amplitude decaying."""
    async def script(f: Flight) -> float:
        await f.take_off(1.5)
        await f.wait_sim(3.0)
        s = f.now()
        assert s.link.mode == "ACRO" and s.gains.ky == 5.0
        await f.call(ca.FlyTrajectory(HoldSpec(yaw_rad=s.vehicle.rpy_rad[2] + math.pi / 2)))
        t_step = f.now().t_s
        await f.wait_sim(14.5)
        return t_step

    f, t_step = fly(tmp_path, script)
    m = heading_step_metrics(f.log, t_step)
    print("\nheading step 90 deg, ky 5, ACRO: " + ", ".join(f"{k} {v:.3f}" for k, v in m.items()))
    assert m["rate_peak"] > 0.5  # it did turn
    assert m["err_after_10s_deg"] < 3.0
    assert m["rate_amp_10_14"] < m["rate_amp_4_7"] or m["rate_amp_10_14"] < 0.02  # decaying, not ringing
    assert m["rate_amp_10_14"] < 0.1
    st = f.sim.latest_state
    assert st is not None and not st.crashed

