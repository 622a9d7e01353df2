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
        vehicle = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), mocap=MocapStreamConfig(target=addr)))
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
            for _ in range(10):
                link.send_throttle_low()
                await asyncio.sleep(0.02)
            r = await link.arm()
            assert r.result is CommandResult.ACCEPTED, r
            assert await until(lambda: link.status().armed and link.status().mode == "ACRO")
            r = await link.disarm()
            assert r.result is CommandResult.ACCEPTED, r
            assert await until(lambda: not link.status().armed)
            assert link.status().packets_bad == 0
        finally:
            await link.stop()
            await mocap.stop()
            vehicle.stop()
            assert vehicle.join(5.0)

    async def main() -> None:
        await asyncio.wait_for(body(), 60.0)

    asyncio.run(main())
