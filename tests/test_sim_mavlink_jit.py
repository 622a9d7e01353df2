"""The compiled hot-packet decode (``groundstation.sim.mavlink_jit.hot_fields``) is ``HotPacket.flat_fields``.

``flat_fields`` is ``HotPacket.fields`` (itself checked against pymavlink in tests/test_sim_fast_paths.py) as one
flat tuple; the kernel must give the same tuple for RC_CHANNELS_OVERRIDE and TIMESYNC packets with random values
(MAVLink 2's truncated trailing zeros included, every field zero up to all at their maximum), for other message
types, flipped bits (bad CRC, a wrong length, a wrong magic), MAVLink 1, signed packets, short and random bytes.
With ``GS_SIM_NO_JIT=1`` there is no kernel and the vehicle decodes through ``flat_fields``.
"""

from __future__ import annotations

import os
import random
import subprocess
import sys
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.sim import mavlink_jit
from groundstation.sim.mavlink_fast import NOT_HOT, FramePacker, HotPacket
from groundstation.sim.vehicle import sign_mavlink

HOT = HotPacket()
needs_jit = pytest.mark.skipif(not mavlink_jit.MAVLINK_JIT_AVAILABLE, reason="numba unavailable or GS_SIM_NO_JIT set")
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


def test_flat_fields_is_fields_flattened() -> None:
    rng = random.Random(1)
    for k in range(300):
        data = _rc_packet(rng, k) if k % 2 else _ts_packet(rng, k)
        hot = HOT.fields(data)
        assert hot is not None
        msg_id, src, v = hot
        assert HOT.flat_fields(data) == (msg_id, src, *v, *(0,) * (9 - len(v)))
    for data in _other_packets():
        assert HOT.fields(data) is None and HOT.flat_fields(data) == (NOT_HOT,) + (0,) * 10


@needs_jit
@pytest.mark.parametrize("seed", range(4))
def test_kernel_is_flat_fields_on_random_packets(seed: int) -> None:
    rng = random.Random(seed)
    hot = short = 0
    for k in range(3000):
        data = _rc_packet(rng, k & 0xFF) if rng.random() < 0.5 else _ts_packet(rng, k & 0xFF)
        if rng.random() < 0.3:
            data = _mutated(rng, data)
        ref = HOT.flat_fields(data)
        assert mavlink_jit.hot_fields(data) == ref, data.hex()
        hot += ref[0] != NOT_HOT
        short += ref[0] != NOT_HOT and len(data) - 12 < (17 if ref[0] == HOT.RC_CHANNELS_OVERRIDE else 16)
    assert 1500 < hot < 2900 and short > 100  # both outcomes, and payloads cut inside the fields, exercised


@needs_jit
def test_kernel_leaves_everything_else_to_pymavlink() -> None:
    rng = random.Random(7)
    samples = [*_other_packets(), b"", b"\xfd", bytes(11), bytes(12), bytes(rng.randrange(256) for _ in range(40))]
    samples += [bytes(rng.randrange(256) for _ in range(rng.randrange(60))) for _ in range(2000)]
    for data in samples:
        assert mavlink_jit.hot_fields(data) == HOT.flat_fields(data) == (NOT_HOT,) + (0,) * 10, data.hex()


def test_without_jit_the_vehicle_decodes_through_flat_fields() -> None:
    code = ("from groundstation.sim import mavlink_jit, vehicle; from groundstation.sim.mavlink_fast import HotPacket; "
            "print(mavlink_jit.MAVLINK_JIT_AVAILABLE, vehicle._HOT_FIELDS.__func__ is HotPacket.flat_fields)")
    env = {**os.environ, "GS_SIM_NO_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "True"]
