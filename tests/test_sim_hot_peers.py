"""``SimVehicle._hot_parsers``: a peer's hot datagrams (RC override, TIMESYNC) skip pymavlink exactly when its parser
holds no partial packet, as ``parser.buf_len() == 0`` per datagram decided before: a first datagram, a datagram that
leaves half a packet in the parser, the packet completed, a parse error, the parser table cleared."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.sim import vehicle as vehicle_mod
from groundstation.sim.mavlink_fast import FramePacker
from groundstation.sim.vehicle import SimVehicle, SimVehicleConfig

PEER = ("127.0.0.1", 40001)


@pytest.fixture
def vehicle() -> Iterator[SimVehicle]:
    v = SimVehicle(SimVehicleConfig(mavlink_bind=("127.0.0.1", 0)))
    try:
        yield v
    finally:
        v.close()


def _rc(seq: int) -> bytes:
    return FramePacker(mavlink2.MAVLink_rc_channels_override_message, 255, 190).pack(
        seq, 1, 1, 1500, 1500, 1000, 1500, 0, 1500, 1000, 0, *(0,) * 10)


def _hot_taken(v: SimVehicle, data: bytes, addr: tuple[str, int] = PEER) -> bool:
    """Apply ``data`` from ``addr``; True if it went the hot way (no pymavlink)."""
    before = v.stats().fast_datagrams
    v._on_datagram(data, addr)  # noqa: SLF001
    return v.stats().fast_datagrams > before


def _is_hot_peer(v: SimVehicle, addr: tuple[str, int] = PEER) -> bool:
    """The rule the dictionary stands for: a parser exists and holds no partial packet."""
    parser = v._parsers.get(addr)  # noqa: SLF001
    hot = parser is not None and parser.buf_len() == 0
    assert (addr in v._hot_parsers) == hot  # noqa: SLF001
    assert not hot or v._hot_parsers[addr] is parser  # noqa: SLF001
    return hot


def test_hot_peers_follow_the_parsers_buffer(vehicle: SimVehicle) -> None:
    v = vehicle
    rc = _rc(0)
    assert not _hot_taken(v, rc)  # a peer's first datagram: pymavlink (it makes the parser)
    assert _is_hot_peer(v)
    assert _hot_taken(v, _rc(1))
    whole = _rc(2)
    assert not _hot_taken(v, whole[:9])  # half a packet: pymavlink keeps it
    assert not _is_hot_peer(v)
    assert not _hot_taken(v, _rc(3))  # a partial packet pending: this one goes through pymavlink too
    _is_hot_peer(v)  # (whatever pymavlink made of the mixture, the dictionary says the same)
    for k in range(4, 8):
        _hot_taken(v, _rc(k))
        _is_hot_peer(v)
    assert _hot_taken(v, _rc(8))  # resynchronised: hot again
    other = ("127.0.0.1", 40002)
    assert not _hot_taken(v, b"\xfd\x01garbage", other)
    _is_hot_peer(v, other)


def test_hot_peers_cleared_with_the_parsers(vehicle: SimVehicle) -> None:
    v = vehicle
    for port in range(4 * vehicle_mod.MAX_PEERS):
        v._on_datagram(_rc(port % 256), ("127.0.0.1", 41000 + port))  # noqa: SLF001
    assert len(v._hot_parsers) == 4 * vehicle_mod.MAX_PEERS  # noqa: SLF001
    assert not _hot_taken(v, _rc(0), PEER)  # a new peer past the limit: the table starts afresh
    assert list(v._hot_parsers) == [PEER]  # noqa: SLF001
    assert not _hot_taken(v, _rc(1), ("127.0.0.1", 41000))  # its parser is gone: pymavlink again
    assert _hot_taken(v, _rc(2), ("127.0.0.1", 41000))
