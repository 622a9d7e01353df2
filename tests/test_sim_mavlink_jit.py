"""The hot-packet decode (``groundstation.sim.mavlink_fast.hot_fields``): one function, compiled by numba (the
vehicle's, ``mavlink_jit.HOT_FIELDS``) and run by CPython (``GS_SIM_NO_JIT``), each way pymavlink's own decode.

RC_CHANNELS_OVERRIDE and TIMESYNC packets with random values (MAVLink 2's truncated trailing zeros included, every
field zero up to all at their maximum) give pymavlink's fields and source system; other message types, flipped bits
(bad CRC, a wrong length, a wrong magic), MAVLink 1, signed packets, short and random bytes give ``NOT_HOT`` (the
vehicle hands them to pymavlink) both ways. With ``GS_SIM_NO_JIT=1`` the vehicle runs the function in CPython.
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from controllers.jit import njit, numba_installed
from groundstation.sim.mavlink_fast import NOT_HOT, RC_OVERRIDE_ID, TIMESYNC_ID, FramePacker, hot_fields
from groundstation.sim.vehicle import sign_mavlink

needs_numba = pytest.mark.skipif(not numba_installed(), reason="numba not installed: one way only")
_PARSER = mavlink2.MAVLink(None)
_PARSER.robust_parsing = True
RC = FramePacker(mavlink2.MAVLink_rc_channels_override_message, 255, 190)
TS = FramePacker(mavlink2.MAVLink_timesync_message, 255, 190)


def _rc_packet(rng: random.Random, seq: int) -> bytes:
    kind = rng.random()
    # declaration order: target_system, target_component, chan1_raw .. chan18_raw
    if kind < 0.1:
        fields = [0] * 20  # all zero: the payload truncated to one byte
    elif kind < 0.2:
        fields = [255, 255] + [65535] * 18
    else:
        fields = [rng.randrange(256), rng.randrange(256)] + [rng.choice((0, 65535, rng.randrange(800, 2200),
                                                                        rng.randrange(65536))) for _ in range(18)]
        if rng.random() < 0.5:
            fields[10:] = [0] * 10  # chan9..18 zero: truncated trailing zeros, the fields still whole
        if rng.random() < 0.3:
            cut = 2 + rng.randrange(9)
            fields[cut:] = [0] * (20 - cut)  # trailing zeros into chan1..8 (with no target on the wire after them):
            fields[0] = fields[1] = 0  # the payload is cut inside the fields, which read as the truncated zeros
    return RC.pack(seq, *fields)


def _ts_packet(rng: random.Random, seq: int) -> bytes:
    def value() -> int:
        return rng.choice((0, -1, 2**63 - 1, -(2**63), rng.randrange(-(2**63), 2**63), rng.randrange(256),
                           rng.randrange(2**40) * 1000))

    return TS.pack(seq, value(), value())


def _mutated(rng: random.Random, data: bytes) -> bytes:
    b = bytearray(data)
    kind = rng.randrange(5)
    if kind == 0:
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)  # a flipped bit anywhere (CRC, length, magic, id, ...)
    elif kind == 1:
        b = b[: rng.randrange(len(b))]  # cut short
    elif kind == 2:
        b += bytes((rng.randrange(256),))  # longer than the header says
    elif kind == 3:
        b[2] = 1  # incompat flags: signed
    else:
        b[7] = rng.randrange(256)  # another message id (its CRC_EXTRA differs: a bad CRC)
    return bytes(b)


class _Sink:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, b: bytes) -> None:
        self.buf += bytes(b)


def _other_packets() -> list[bytes]:
    sink = _Sink()
    mav = mavlink2.MAVLink(sink, srcSystem=255, srcComponent=190)
    out = []

    def send(msg: Any, **kw: Any) -> None:
        sink.buf = b""
        mav.send(msg, **kw)
        out.append(sink.buf)

    send(mav.heartbeat_encode(6, 8, 0, 0, 0))
    send(mav.param_set_encode(1, 1, b"ACRO_TRAINER", 0.0, mavlink2.MAV_PARAM_TYPE_INT8))
    send(mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    send(mav.timesync_encode(0, 5), force_mavlink1=True)
    send(mav.rc_channels_override_encode(1, 1, 1500, 1500, 1500, 1500, 0, 0, 0, 0), force_mavlink1=True)
    signer = mavlink2.MAVLink(sink, srcSystem=255, srcComponent=190)
    sign_mavlink(signer, bytes(range(32)))
    sink.buf = b""
    signer.send(signer.timesync_encode(0, 5))
    out.append(sink.buf)
    sink.buf = b""
    signer.send(signer.rc_channels_override_encode(1, 1, 1500, 1500, 1500, 1500, 0, 0, 0, 0))
    out.append(sink.buf)
    return out


def _pymavlink(data: bytes) -> tuple[int, ...]:
    """What ``hot_fields`` must give, from pymavlink's decode: one hot message, unsigned MAVLink 2, whole datagram."""
    _PARSER.buf = bytearray()  # (a fresh parse: nothing held from the last datagram)
    _PARSER.buf_index = 0
    _PARSER.expected_length = mavlink2.HEADER_LEN_V1 + 2
    try:
        msgs = _PARSER.parse_buffer(data) or []
    except mavlink2.MAVError:
        msgs = []
    if len(msgs) != 1 or _PARSER.buf_len() != 0:
        return (NOT_HOT,) + (0,) * 10
    m = msgs[0]
    if m.get_type() == "BAD_DATA" or m._signed or m.get_msgId() not in (RC_OVERRIDE_ID, TIMESYNC_ID) \
            or data[0] != 0xFD or len(data) != data[1] + 12:
        return (NOT_HOT,) + (0,) * 10
    if m.get_msgId() == RC_OVERRIDE_ID:
        return (RC_OVERRIDE_ID, m.get_srcSystem(), *(getattr(m, f"chan{i}_raw") for i in range(1, 9)), m.target_system)
    return (TIMESYNC_ID, m.get_srcSystem(), m.tc1, m.ts1, *(0,) * 7)


_COMPILED: list[object] = []


def _ways() -> list[object]:
    """hot_fields in CPython and, where numba is installed, compiled."""
    if numba_installed() and not _COMPILED:
        _COMPILED.append(njit(hot_fields))
    return [hot_fields, *_COMPILED]


@pytest.mark.parametrize("seed", range(4))
def test_hot_fields_are_pymavlinks_on_random_packets(seed: int) -> None:
    rng = random.Random(seed)
    hot = short = 0
    ways = _ways()
    for k in range(1500):
        data = _rc_packet(rng, k & 0xFF) if rng.random() < 0.5 else _ts_packet(rng, k & 0xFF)
        if rng.random() < 0.3:
            data = _mutated(rng, data)
        ref = _pymavlink(data)
        for way in ways:
            assert way(data) == ref, (way, data.hex())  # type: ignore[operator]
        hot += ref[0] != NOT_HOT
        short += ref[0] != NOT_HOT and len(data) - 12 < (17 if ref[0] == RC_OVERRIDE_ID else 16)
    assert 700 < hot < 1450 and short > 50  # both outcomes, and payloads cut inside the fields, exercised


def test_everything_else_is_left_to_pymavlink() -> None:
    rng = random.Random(7)
    samples = [*_other_packets(), b"", b"\xfd", bytes(11), bytes(12), bytes(rng.randrange(256) for _ in range(40))]
    samples += [bytes(rng.randrange(256) for _ in range(rng.randrange(60))) for _ in range(2000)]
    for way in _ways():
        for data in samples:
            assert way(data) == (NOT_HOT,) + (0,) * 10, (way, data.hex())  # type: ignore[operator]


@needs_numba
def test_compiled_is_cpython_on_random_bytes_near_hot_packets() -> None:
    """Random mutations around valid headers (every length, id and flag byte) both ways, result for result."""
    rng = random.Random(9)
    compiled = _ways()[1]
    for k in range(5000):
        data = bytearray(_rc_packet(rng, k & 0xFF) if k % 2 else _ts_packet(rng, k & 0xFF))
        for _ in range(rng.randrange(4)):
            data[rng.randrange(len(data))] = rng.randrange(256)
        assert compiled(bytes(data)) == hot_fields(bytes(data)), data.hex()  # type: ignore[operator]


def test_the_vehicle_decodes_with_the_compiled_function_unless_disabled() -> None:
    code = ("from groundstation.sim import mavlink_jit, vehicle; "
            "from groundstation.sim.mavlink_fast import hot_fields; "
            "print(mavlink_jit.MAVLINK_JIT_AVAILABLE, vehicle._HOT_FIELDS is hot_fields)")
    for env_extra, expect in (({"GS_SIM_NO_JIT": "1"}, ["False", "True"]),
                              ({}, ["True", "False"] if numba_installed() else ["False", "True"])):
        env = {k: v for k, v in os.environ.items() if k != "GS_SIM_NO_JIT"} | env_extra
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        assert out.stdout.split() == expect
