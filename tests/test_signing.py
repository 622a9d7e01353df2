"""MAVLink 2 signing end to end: the ground station's link and the fake vehicle share a key file; every
packet is signed; unsigned packets are refused both ways except RADIO_STATUS; a wrong key is refused.

Real time on loopback (a few seconds): SimVehicle in its thread, MavlinkLink on an asyncio loop.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

import pytest
from async_helpers import run, started, until
from pymavlink.dialects.v20 import ardupilotmega as mav2

from groundstation.interfaces import CommandResult
from groundstation.link.config import LinkConfig
from groundstation.link.mavlink import MavlinkLink
from groundstation.link.signing import (
    LOCKSTEP_EPOCH_10US,
    SigningKeyError,
    allow_unsigned,
    apply_signing,
    load_key,
    parse_key,
    write_key,
)
from groundstation.sim.mocap_stream import MocapStreamConfig
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

WALL_S = 20.0


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_key_file_rules(tmp_path: Path) -> None:
    f = tmp_path / "mav.key"
    key = write_key(f)
    assert len(key) == 32 and load_key(f) == key and (f.stat().st_mode & 0o777) == 0o600
    for bad in ("", "00" * 31, "zz" * 32, "00" * 33):
        with pytest.raises(SigningKeyError):
            parse_key(bad)
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_key(tmp_path / "missing.key")
    assert allow_unsigned(None, mav2.MAVLINK_MSG_ID_RADIO_STATUS)
    assert not allow_unsigned(None, mav2.MAVLINK_MSG_ID_HEARTBEAT)
    assert not allow_unsigned(None, mav2.MAVLINK_MSG_ID_COMMAND_LONG)


def _vehicle(key: bytes | None) -> SimVehicle:
    return SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0), signing_key=key,
                                       mocap=MocapStreamConfig(target=("127.0.0.1", _free_port()))))


def _fly(v: SimVehicle, body: Callable[[], Awaitable[None]]) -> None:
    """Run the vehicle's thread around one bounded test coroutine."""
    v.start()
    try:
        run(body, WALL_S)
    finally:
        v.stop()
        v.join(5.0)


def _raw_sender(key: bytes | None) -> tuple[socket.socket, mav2.MAVLink]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    m = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        m.signing.secret_key = key
        m.signing.link_id = 3
        m.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        m.signing.sign_outgoing = True
    return s, m


def test_signed_link_flies_and_unsigned_or_wrongly_signed_packets_are_refused(tmp_path: Path) -> None:
    key_file = tmp_path / "mav.key"
    key = write_key(key_file)
    v = _vehicle(key)

    async def body() -> None:
        link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{v.mavlink_address[1]}", ack_timeout_s=1.0,
                                      signing_key_file=key_file))
        async with started(link):
            assert await until(lambda: link.status().connected), "signed heartbeats not accepted"
            conn = link._conn  # noqa: SLF001
            assert conn.mav.signing.sign_outgoing and conn.mav.signing.goodsig_count > 0
            # a signed command is obeyed: RC overrides (throttle low) then arm
            link.send_throttle_low()
            await asyncio.sleep(0.3)
            rep = await link.arm(force=True)
            assert rep.result is CommandResult.ACCEPTED, rep
            assert await until(lambda: v.autopilot.armed)
            rep = await link.disarm(force=True)
            assert rep.result is CommandResult.ACCEPTED and await until(lambda: not v.autopilot.armed)

            # unsigned, and signed with the wrong key, from a GCS impostor: refused by the vehicle
            for impostor_key in (None, bytes(32)):
                s, m = _raw_sender(impostor_key)
                bad0, cmds0 = v.stats().mavlink_bad, v.autopilot.counters.commands
                for _ in range(5):
                    s.sendto(m.command_long_encode(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0).pack(m), v.mavlink_address)
                    s.sendto(m.rc_channels_override_encode(1, 1, *([1900] * 8)).pack(m), v.mavlink_address)
                await asyncio.sleep(0.5)
                assert v.stats().mavlink_bad >= bad0 + 10 and v.autopilot.counters.commands == cmds0
                assert not v.autopilot.armed and 1900 not in v.autopilot.rc_pwm_us()
                s.close()

            # towards the ground station: an unsigned heartbeat is refused, an unsigned RADIO_STATUS accepted
            p = mav2.MAVLink(None, srcSystem=0, srcComponent=0)
            p.signing.secret_key = key
            p.signing.allow_unsigned_callback = allow_unsigned
            p.robust_parsing = True
            u = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
            hb = p.parse_buffer(u.heartbeat_encode(2, 3, 0, 0, 4).pack(u)) or []
            assert [x.get_type() for x in hb] == ["BAD_DATA"] and p.signing.reject_count == 1
            rs = p.parse_buffer(u.radio_status_encode(200, 190, 100, 10, 5, 0, 0).pack(u)) or []
            assert [x.get_type() for x in rs] == ["RADIO_STATUS"]
            bad0 = link.status().packets_bad
            link._handle(hb[0])  # noqa: SLF001  (what the reader does with it: counted, not applied)
            assert link.status().packets_bad == bad0 + 1

    _fly(v, body)


def test_unsigned_gcs_cannot_talk_to_a_signing_vehicle(tmp_path: Path) -> None:
    """A ground station without the key never sees the vehicle (its heartbeats fail) nor commands it."""
    v = _vehicle(write_key(tmp_path / "k"))

    async def body() -> None:
        link = MavlinkLink(LinkConfig(url=f"udpout:127.0.0.1:{v.mavlink_address[1]}", ack_timeout_s=0.3,
                                      command_retries=0))
        async with started(link):
            await asyncio.sleep(1.5)
            # the vehicle refuses its unsigned packets, so it never learns the peer and never answers
            assert not link.status().connected and v.stats().mavlink_bad > 0 and not v.stats().peers
            rep = await link.arm(force=True)
            assert rep.result is CommandResult.TIMEOUT and not v.autopilot.armed

    _fly(v, body)


class _SimClock:
    """A clock the loop advances (``advance_to``): simulated time for ``apply_signing``."""

    def __init__(self) -> None:
        self.t = 0.0

    def now_s(self) -> float:
        return self.t

    def advance_to(self, t_s: float) -> None:
        self.t = max(self.t, t_s)


def _stamp(pkt: bytes) -> int:
    return int.from_bytes(pkt[-12:-6], "little")


def test_signing_timestamps_follow_the_clock_strictly_increasing_and_replays_are_refused() -> None:
    key = bytes(range(32))
    clock = _SimClock()
    gcs = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    apply_signing(gcs, key, clock=clock)
    hb = [gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs) for _ in range(3)]  # three packets at t = 0
    assert [_stamp(p) - LOCKSTEP_EPOCH_10US for p in hb] == [0, 1, 2]
    clock.t = 0.5
    assert _stamp(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)) == LOCKSTEP_EPOCH_10US + 50_000  # 10 us units
    clock.t = 0.2  # a clock going back never takes the timestamp back
    assert _stamp(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)) == LOCKSTEP_EPOCH_10US + 50_001

    vehicle = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    apply_signing(vehicle, key, clock=_SimClock())
    vehicle.robust_parsing = True
    ahead = gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)
    got = vehicle.parse_buffer(ahead) or []
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    # lockstep: the peer's newer timestamp does not raise ours (wall-clock arrival order would leak in)
    assert _stamp(vehicle.heartbeat_encode(2, 3, 0, 0, 4).pack(vehicle)) == LOCKSTEP_EPOCH_10US
    replay = vehicle.parse_buffer(ahead) or []
    assert [m.get_type() for m in replay] == ["BAD_DATA"] and vehicle.signing.reject_count == 1

    wall = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    apply_signing(wall, key)  # real time: the wall clock, and a newer peer timestamp raises ours
    wall.robust_parsing = True
    now = _stamp(wall.heartbeat_encode(2, 3, 0, 0, 4).pack(wall))
    assert abs(now - (time.time() - 1420070400) * 1e5) < 1e5  # within 1 s of the wall clock
    future = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    apply_signing(future, key)
    future.signing.timestamp = now + 10**7  # 100 s ahead
    wall.parse_buffer(future.heartbeat_encode(6, 8, 0, 0, 4).pack(future))
    assert _stamp(wall.heartbeat_encode(2, 3, 0, 0, 4).pack(wall)) >= now + 10**7
