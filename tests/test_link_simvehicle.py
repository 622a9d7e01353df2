"""MavlinkLink + UdpMocapSource against the fake vehicle (groundstation.sim.SimVehicle), real time,
real sockets on loopback: heartbeat, preflight with opt-in fixes, mode, a refused arm with its
STATUSTEXT, arm with the throttle held low, disarm, mocap frames of the vehicle body."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from groundstation.interfaces import CommandResult
from groundstation.link.config import LinkConfig
from groundstation.link.mavlink import MavlinkLink
from groundstation.messages import MocapFrame
from groundstation.mocap.config import MocapConfig
from groundstation.mocap.udp import UdpMocapSource
from groundstation.settings import LOCKSTEP_CAPTURE_RATE_MAX
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig


async def until(pred: Callable[[], bool], timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(0.02)
    return pred()


def test_arm_disarm_the_fake_vehicle_over_real_sockets() -> None:
    async def body() -> None:
        frames: list[MocapFrame] = []
        mocap = UdpMocapSource(MocapConfig(address="127.0.0.1:0"))
        await mocap.start(frames.append)
        addr = mocap.bound_address
        assert addr is not None
        vehicle = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), mocap=MocapStreamConfig(target=addr),
                                              params=(("SIM_RC_FAIL", 1),)))  # no receiver: overrides are the RC
        vehicle.start()
        host, port = vehicle.mavlink_address
        link = MavlinkLink(LinkConfig(url=f"udpout:{host}:{port}", fix_params=True, ack_timeout_s=2.0))
        await link.start()
        try:
            assert await until(lambda: link.status().connected), "no vehicle heartbeat"
            assert await until(lambda: len(frames) > 5), "no mocap frames from the vehicle"
            veh = frames[-1].body(1)
            assert veh is not None and veh.tracked and mocap.stats().rate_hz > 50.0
            report = await link.preflight()
            assert report.ok, report.summary()  # the sim boots with ACRO_TRAINER=2: fixed on opt-in
            assert link.params()["ACRO_TRAINER"] == 0.0
            r = await link.set_mode("ACRO")
            assert r.result is CommandResult.ACCEPTED, r
            r = await link.arm()  # no RC override yet: ArduCopter says why
            assert r.result is not CommandResult.ACCEPTED and "RC not found" in r.detail, r

            async def sticks() -> None:
                # the RC stream goes on, as the loop's does: without a receiver ArduCopter's radio failsafe comes
                # RC_FS_TIMEOUT (the preflight's 0.2 s) after the last override and disarms a vehicle on the ground
                while True:
                    link.send_throttle_low()
                    await asyncio.sleep(0.02)

            rc = asyncio.create_task(sticks())
            try:
                await asyncio.sleep(0.2)
                r = await link.arm()
                assert r.result is CommandResult.ACCEPTED, r
                assert await until(lambda: link.status().armed and link.status().mode == "ACRO")
                r = await link.disarm()
                assert r.result is CommandResult.ACCEPTED, r
                assert await until(lambda: not link.status().armed)
            finally:
                rc.cancel()
            assert link.status().packets_bad == 0
        finally:
            await link.stop()
            await mocap.stop()
            vehicle.stop()
            assert vehicle.join(5.0)

    async def main() -> None:
        await asyncio.wait_for(body(), 60.0)

    asyncio.run(main())


class LockstepClock:
    """The ground station's clock in lockstep: the time of the latest mocap frame."""

    def __init__(self) -> None:
        self.t = 0.0

    def now_s(self) -> float:
        return self.t


def _fly_lockstep(heartbeat_period_s: float, sim_seconds: float) -> tuple[tuple[str, ...], bool, float]:
    """Arm the lockstep fake vehicle on the ground and ack every frame for ``sim_seconds`` of simulated
    time, with the GCS heartbeat on the lockstep clock. Returns (statustexts, still armed, sim time)."""

    async def body() -> tuple[tuple[str, ...], bool, float]:
        clock = LockstepClock()
        link_box: list[MavlinkLink] = []

        def on_frame(f: MocapFrame) -> None:  # the ground station's lockstep duty, per frame
            clock.t = f.t_mocap_s
            if link_box:
                link_box[0].send_throttle_low()
                link_box[0].lockstep_ack(f.t_mocap_s)

        # lockstep: the capture clock is simulated time (as Settings sets it for loop.lockstep)
        mocap = UdpMocapSource(MocapConfig(address="127.0.0.1:0", capture_rate_max=LOCKSTEP_CAPTURE_RATE_MAX))
        await mocap.start(on_frame)
        addr = mocap.bound_address
        assert addr is not None
        vehicle = SimVehicle(SimVehicleConfig(
            mavlink_bind=("127.0.0.1", 0), lockstep=True, mocap=MocapStreamConfig(target=addr),
            params=(("FS_GCS_ENABLE", 1.0), ("FS_GCS_TIMEOUT", 2.0), ("DISARM_DELAY", 0.0),
                    ("ACRO_TRAINER", 0.0))))
        host, port = vehicle.mavlink_address
        # (this vehicle's own GCS failsafe, 2 s, is the subject: not the station-death settings the preflight
        # requires, which would also set the heartbeat to 1/4 of link.gcs_failsafe_timeout_s)
        link = MavlinkLink(LinkConfig(url=f"udpout:{host}:{port}", heartbeat_period_s=heartbeat_period_s,
                                      ack_timeout_s=2.0, station_failsafe_required=False), clock)
        await link.start()
        link_box.append(link)
        link.lockstep_ack(0.0)
        vehicle.start()
        try:
            assert await until(lambda: link.status().connected), "no heartbeat in lockstep"
            report = await link.preflight()  # the vehicle's RC calibration: what "throttle low" means
            assert report.ok, report.summary()
            assert (await link.set_mode("ACRO")).result is CommandResult.ACCEPTED
            r = await link.arm()
            assert r.result is CommandResult.ACCEPTED, r
            t_armed = clock.t
            assert await until(lambda: clock.t >= t_armed + sim_seconds, timeout=60.0), "lockstep stalled"
            return link.status().statustext, link.status().armed, vehicle.t_sim_s
        finally:
            await link.stop()
            await mocap.stop()
            vehicle.stop()
            assert vehicle.join(5.0)

    async def main() -> tuple[tuple[str, ...], bool, float]:
        return await asyncio.wait_for(body(), 90.0)

    return asyncio.run(main())


def test_lockstep_heartbeat_on_simulated_time_keeps_the_gcs_failsafe_quiet() -> None:
    texts, armed, t_sim = _fly_lockstep(heartbeat_period_s=1.0, sim_seconds=6.0)
    assert t_sim >= 6.0
    assert not any("GCS Failsafe" in t for t in texts), texts
    assert armed
    # control: a heartbeat slower than FS_GCS_TIMEOUT (2 s) on the same clock does trip it
    texts, armed, _ = _fly_lockstep(heartbeat_period_s=4.0, sim_seconds=6.0)
    assert any("GCS Failsafe" in t for t in texts), texts
