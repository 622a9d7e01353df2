"""The MAVLink link talks to one autopilot (issue 16): the pin, signing beyond loopback, texts, replay state.

Real UDP sockets on loopback play the autopilot and the forgers; the link runs ``udpin`` on an injected clock.
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

import pytest
from async_helpers import run, started, until
from pydantic import ValidationError
from pymavlink.dialects.v20 import ardupilotmega as mav2
from test_attack_mavlink import heartbeat, statustext, sys_status
from test_link_mavlink import ManualClock, free_udp_port

from groundstation.link.config import LinkConfig, exposure
from groundstation.link.mavlink import MavlinkLink
from groundstation.link.signing import apply_signing, write_key
from groundstation.settings import load_settings

KEY = bytes(range(32))


def _sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _addr(s: socket.socket) -> str:
    h, p = s.getsockname()
    return f"{h}:{p}"


# ------------------------------------------------------------------------------------------- signing policy
@pytest.mark.parametrize("url", ["udpin:0.0.0.0:14550", "udpin:192.168.1.5:14550", "udpout:10.0.0.2:14550",
                                 "tcp:192.168.1.20:5760", "tcpin:0.0.0.0:5760", "udpbcast:255.255.255.255:14550"])
def test_beyond_loopback_needs_signing(url: str, tmp_path: Path) -> None:
    with pytest.raises(ValidationError, match=r"refusing MAVLink.*link\.signing_key_file"):
        LinkConfig(url=url)
    key = tmp_path / "k"
    write_key(key, KEY)
    assert LinkConfig(url=url, signing_key_file=key).url == url


@pytest.mark.parametrize("url", ["udpin:127.0.0.1:14550", "udpout:localhost:14550", "tcp:127.0.0.1:5760",
                                 "/dev/ttyUSB0,57600"])
def test_loopback_and_serial_work_unsigned(url: str) -> None:
    assert LinkConfig(url=url).signing_key_file is None and exposure(url) is None


def test_default_is_loopback_and_a_settings_file_beyond_it_is_refused(tmp_path: Path) -> None:
    assert exposure(LinkConfig().url) is None  # before: udpin:0.0.0.0:14550, unsigned
    with pytest.raises(Exception, match="signing_key_file"):
        load_settings(None, {"data_dir": str(tmp_path), "link": {"url": "udpin:0.0.0.0:14550"}})
    with pytest.raises(ValidationError, match="signing_key_file"):
        LinkConfig(url="udpin:127.0.0.1:14550", peer="192.168.1.7:14550")  # a peer beyond loopback
    with pytest.raises(ValidationError, match="peer"):
        LinkConfig(peer="127.0.0.1:99999")


# ------------------------------------------------------------------------------------------- the pin
def _link(port: int, clock: Any, **kw: Any) -> MavlinkLink:
    return MavlinkLink(LinkConfig(url=f"udpin:127.0.0.1:{port}", ack_timeout_s=0.3, **kw), clock)


def test_first_valid_autopilot_is_pinned_and_others_are_foreign() -> None:
    port, clock = free_udp_port(), ManualClock(10.0)
    dest = ("127.0.0.1", port)

    async def body() -> None:
        link = _link(port, clock)
        async with started(link):
            junk, gcs, other_sys, ap, forger = _sock(), _sock(), _sock(), _sock(), _sock()
            junk.sendto(b"\xfd\x09garbage", dest)
            enc = mav2.MAVLink(None, srcSystem=1, srcComponent=190)  # a GCS heartbeat as sysid 1: not an autopilot
            gcs.sendto(enc.heartbeat_encode(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(enc), dest)
            other_sys.sendto(heartbeat(True, sysid=7), dest)  # another vehicle
            assert await until(lambda: link.status().packets_foreign == 3)
            assert not link.status().connected and link.status().peer == ""
            ap.sendto(heartbeat(True) + sys_status(), dest)
            assert await until(lambda: link.status().connected)
            st = link.status()
            assert st.peer == _addr(ap) and st.armed and st.battery_v == pytest.approx(12.15)
            forger.sendto(heartbeat(False), dest)  # a valid autopilot heartbeat, but not the pinned one
            forger.sendto(statustext("FORGED"), dest)
            assert await until(lambda: link.status().packets_foreign == 5)
            st = link.status()
            assert st.armed and st.disarmed_heartbeats == 0 and st.statustext_total == 0
            # the pinned peer's disarmed heartbeats are counted, with their span on the link clock
            ap.sendto(heartbeat(False), dest)
            assert await until(lambda: link.status().disarmed_heartbeats == 1)
            clock.t += 1.0
            ap.sendto(heartbeat(False), dest)
            assert await until(lambda: link.status().disarmed_heartbeats == 2)
            clock.t += 0.5
            assert link.status().disarmed_for_s == pytest.approx(1.5)
            ap.sendto(heartbeat(True), dest)  # one saying armed resets both
            assert await until(lambda: link.status().disarmed_heartbeats == 0)
            assert link.status().disarmed_for_s == 0.0
            for s in (junk, gcs, other_sys, ap, forger):
                s.close()

    run(body)


def test_configured_peer_only() -> None:
    port, clock = free_udp_port(), ManualClock(10.0)
    dest = ("127.0.0.1", port)
    ap, other = _sock(), _sock()

    async def body() -> None:
        link = _link(port, clock, peer=_addr(ap))
        async with started(link):
            assert link.status().peer == _addr(ap)  # pinned from the start: udpin sends there at once
            other.sendto(heartbeat(True), dest)
            assert await until(lambda: link.status().packets_foreign == 1)
            assert not link.status().connected
            ap.sendto(heartbeat(True), dest)
            assert await until(lambda: link.status().connected)
            clock.t += 60.0  # silent for a minute: a configured host:port never moves
            other.sendto(heartbeat(True), dest)
            assert await until(lambda: link.status().packets_foreign == 2)
            assert link.status().peer == _addr(ap)

    run(body)
    ap.close()
    other.close()


def test_the_pin_moves_only_after_the_peer_was_silent() -> None:
    """A rebooted autopilot may come back on another port: after ``repin_after_s`` of silence the next valid
    autopilot takes the pin; before that, it is a forger. Unsigned, never while the last heartbeat said armed."""
    port, clock = free_udp_port(), ManualClock(10.0)
    dest = ("127.0.0.1", port)
    a, b, c = _sock(), _sock(), _sock()

    async def body() -> None:
        link = _link(port, clock, repin_after_s=5.0)
        async with started(link):
            a.sendto(heartbeat(False), dest)
            assert await until(lambda: link.status().peer == _addr(a))
            clock.t += 4.0
            b.sendto(heartbeat(True), dest)
            assert await until(lambda: link.status().packets_foreign == 1)
            assert link.status().peer == _addr(a) and not link.status().armed
            clock.t += 1.5  # a silent 5.5 s
            b.sendto(heartbeat(True), dest)
            assert await until(lambda: link.status().peer == _addr(b))
            assert link.status().armed
            clock.t += 60.0  # b, armed, silent for a minute: unsigned, c cannot take the pin
            c.sendto(heartbeat(False), dest)
            assert await until(lambda: link.status().packets_foreign == 2)
            assert link.status().peer == _addr(b)

    run(body)
    for s in (a, b, c):
        s.close()


def test_statustext_only_from_the_autopilot_component_and_printable() -> None:
    port, clock = free_udp_port(), ManualClock(10.0)
    dest = ("127.0.0.1", port)
    ap = _sock()

    async def body() -> None:
        link = _link(port, clock)
        async with started(link):
            ap.sendto(heartbeat(True), dest)
            assert await until(lambda: link.status().connected)
            enc = mav2.MAVLink(None, srcSystem=1, srcComponent=99)  # another component behind the autopilot
            ap.sendto(enc.statustext_encode(0, b"not the autopilot").pack(enc), dest)
            ap.sendto(statustext("EKF\x1b[2J ok", severity=mav2.MAV_SEVERITY_WARNING), dest)
            assert await until(lambda: link.status().statustext_total == 1)
            assert link.status().statustext == ("WARNING: EKF?[2J ok",)

    run(body)
    ap.close()


# ------------------------------------------------------------------------------------------- signing replay state
def test_a_bad_signature_does_not_move_the_stream_timestamp() -> None:
    """pymavlink stores a signed packet's timestamp before checking its signature: one forged packet with a
    timestamp near 2^48 made every later genuine packet of that stream "old" (the link went silent for good)."""
    rx = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    rx.robust_parsing = True
    apply_signing(rx, KEY)
    tx = mav2.MAVLink(None, srcSystem=1, srcComponent=1)
    apply_signing(tx, KEY)
    genuine = bytes(tx.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
                    .pack(tx))
    assert [m.get_type() for m in rx.parse_buffer(genuine) or []] == ["HEARTBEAT"]
    forged = bytearray(genuine)
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")  # the timestamp field
    forged[-6:] = b"\x00" * 6  # a signature the forger cannot compute
    assert [m.get_type() for m in rx.parse_buffer(bytes(forged)) or []] == ["BAD_DATA"]
    tx.seq += 1
    again = bytes(tx.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0).pack(tx))
    assert [m.get_type() for m in rx.parse_buffer(again) or []] == ["HEARTBEAT"]  # before: BAD_DATA (old stamp)
