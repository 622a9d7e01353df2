"""The fake vehicle's fast MAVLink 2 path (groundstation.sim.mavlink_fast) against pymavlink itself.

``decode_datagram`` must hand the autopilot exactly what ``parse_buffer`` would (same message objects,
headers, buffers, CRCs; same BAD_DATA on bad input), and ``FramePacker`` must write the bytes ``MAVLink.send``
writes.
"""

from __future__ import annotations

import random
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.sim.mavlink_fast import FramePacker, MavFramer, decode_datagram


class _Sink:
    def __init__(self) -> None:
        self.buf = b""

    def write(self, b: bytes) -> None:
        self.buf += bytes(b)


def _sender(sysid: int = 255, compid: int = 190) -> tuple[Any, _Sink]:
    sink = _Sink()
    return mavlink2.MAVLink(sink, srcSystem=sysid, srcComponent=compid), sink


def _parser() -> Any:
    p = mavlink2.MAVLink(None, srcSystem=0, srcComponent=0)
    p.robust_parsing = True
    return p


def _packet(mav: Any, sink: _Sink, msg: Any) -> bytes:
    sink.buf = b""
    mav.send(msg)
    return sink.buf


def _random_messages(rng: random.Random, mav: Any) -> list[Any]:
    u16 = lambda: rng.choice([0, 65535, 1500, rng.randrange(65536)])  # noqa: E731
    return [
        mav.heartbeat_encode(rng.randrange(30), rng.randrange(20), rng.randrange(256), rng.randrange(2**32),
                             rng.randrange(9)),
        mav.rc_channels_override_encode(rng.randrange(256), rng.randrange(256), *[u16() for _ in range(8)],
                                        *[u16() for _ in range(10)]),
        mav.rc_channels_override_encode(1, 1, 1500, 1500, 1000, 1500, 0, 0, 0, 0),  # trailing zeros trimmed
        mav.timesync_encode(rng.choice([0, rng.randrange(-2**63, 2**63)]), rng.randrange(-2**63, 2**63)),
        mav.command_long_encode(1, 1, rng.randrange(65536), rng.randrange(256), *[rng.uniform(-1e6, 1e6)
                                                                                  for _ in range(7)]),
        mav.set_attitude_target_encode(rng.randrange(2**32), 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.5),
        mav.param_set_encode(1, 1, b"ACRO_TRAINER", 0.0, 2),
    ]


def _same(a: Any, b: Any) -> None:
    assert type(a) is type(b)
    va, vb = vars(a), vars(b)
    assert va.keys() == vb.keys()
    assert {k: v for k, v in va.items() if k != "_header"} == {k: v for k, v in vb.items() if k != "_header"}
    assert a.to_dict() == b.to_dict()
    assert a.get_header().__dict__ == b.get_header().__dict__
    assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert bytes(a.get_payload()) == bytes(b.get_payload())
    assert a.get_crc() == b.get_crc()
    assert a.get_signed() == b.get_signed()
    assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (b.get_srcSystem(), b.get_srcComponent(),
                                                                       b.get_seq())


def test_decode_datagram_gives_pymavlinks_messages() -> None:
    rng = random.Random(7)
    mav, sink = _sender()
    fast_p, ref_p = _parser(), _parser()
    for _ in range(120):
        for msg in _random_messages(rng, mav):
            data = _packet(mav, sink, msg)
            got, want = decode_datagram(fast_p, data), ref_p.parse_buffer(data) or []
            assert len(got) == len(want) == 1
            _same(got[0], want[0])
    assert fast_p.total_packets_received == ref_p.total_packets_received
    assert fast_p.total_bytes_received == ref_p.total_bytes_received


def test_decode_datagram_bad_input_is_what_pymavlink_reports() -> None:
    mav, sink = _sender()
    good = _packet(mav, sink, mav.timesync_encode(0, 123))
    rc = _packet(mav, sink, mav.rc_channels_override_encode(1, 1, 1500, 1500, 1515, 1500, 0, 0, 0, 0))
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    signed_flag = good[:2] + b"\x01" + good[3:]
    cases = [bad_crc, good[:-3], good + b"\x00", signed_flag, b"\x00garbage", b"", good + rc, rc + good,
             b"\xfe" + bytes(20)]
    for data in cases:
        fast_p, ref_p = _parser(), _parser()
        got, want = decode_datagram(fast_p, data), ref_p.parse_buffer(data) or []
        assert [m.get_type() for m in got] == [m.get_type() for m in want], data
        for a, b in zip(got, want, strict=True):
            if a.get_type() != "BAD_DATA":
                _same(a, b)
        # and the parser state carries over identically to the next (good) datagram
        got2, want2 = decode_datagram(fast_p, good), ref_p.parse_buffer(good) or []
        assert [m.get_type() for m in got2] == [m.get_type() for m in want2], data


def test_decode_datagram_leaves_a_partial_packet_to_pymavlink() -> None:
    mav, sink = _sender()
    a = _packet(mav, sink, mav.timesync_encode(0, 1))
    b = _packet(mav, sink, mav.timesync_encode(0, 2))
    fast_p, ref_p = _parser(), _parser()
    assert decode_datagram(fast_p, a[:5]) == (ref_p.parse_buffer(a[:5]) or []) == []
    got, want = decode_datagram(fast_p, a[5:] + b), ref_p.parse_buffer(a[5:] + b) or []
    assert [m.ts1 for m in got] == [m.ts1 for m in want] == [1, 2]


def test_frame_packer_writes_pymavlinks_bytes() -> None:
    rng = random.Random(3)
    mav, sink = _sender(255, 190)
    ts = FramePacker(mavlink2.MAVLink_timesync_message, 255, 190)
    rc = FramePacker(mavlink2.MAVLink_rc_channels_override_message, 255, 190)
    for _ in range(300):  # wraps the sequence number
        tc1, ts1 = rng.choice([0, rng.randrange(2**62)]), rng.randrange(2**62)
        seq = mav.seq
        assert ts.pack(seq, tc1, ts1) == _packet(mav, sink, mav.timesync_encode(tc1, ts1))
        ch = [rng.choice([0, 1000, 1500, 2000, 65535]) for _ in range(18)]
        seq = mav.seq
        assert rc.pack(seq, 1, 1, *ch) == _packet(mav, sink, mav.rc_channels_override_encode(1, 1, *ch))


def test_mav_framer_writes_pymavlinks_bytes_and_counts_as_send() -> None:
    # the vehicle's telemetry (ATTITUDE, RC_CHANNELS, SERVO_OUTPUT_RAW) framed without message objects: the same
    # bytes as MAVLink.send, the same sequence numbers and sent counters afterwards
    rng = random.Random(5)
    fast, _ = _sender(1, 1)
    ref, sink = _sender(1, 1)
    att = MavFramer(mavlink2.MAVLink_attitude_message)
    rcs = MavFramer(mavlink2.MAVLink_rc_channels_message)
    srv = MavFramer(mavlink2.MAVLink_servo_output_raw_message)
    assert MavFramer.usable(fast)
    f = lambda: rng.choice([0.0, -0.0, rng.uniform(-4.0, 4.0), 1e-30, float("inf")])  # noqa: E731
    u16 = lambda: rng.choice([0, 65535, 1500, rng.randrange(65536)])  # noqa: E731
    for _ in range(300):  # wraps the sequence number
        t = rng.choice([0, rng.randrange(2**32)])
        a = (t, f(), f(), f(), f(), f(), f())
        assert att.frame(fast, *a) == _packet(ref, sink, ref.attitude_encode(*a))
        c = (t, rng.randrange(19), *[u16() for _ in range(18)], rng.choice([0, 255]))
        assert rcs.frame(fast, *c) == _packet(ref, sink, ref.rc_channels_encode(*c))
        s = (t, rng.randrange(256), *[u16() for _ in range(16)])
        assert srv.frame(fast, *s) == _packet(ref, sink, ref.servo_output_raw_encode(*s))
        z = (0,) * 7
        assert att.frame(fast, *z) == _packet(ref, sink, ref.attitude_encode(*z))  # all-zero payload: one byte
    assert (fast.seq, fast.total_packets_sent, fast.total_bytes_sent) == (ref.seq, ref.total_packets_sent,
                                                                          ref.total_bytes_sent)
    fast.signing.sign_outgoing = True  # a signed link must go through pymavlink
    assert not MavFramer.usable(fast)
    with pytest.raises(ValueError, match="PARAM_SET"):
        MavFramer(mavlink2.MAVLink_param_set_message)


def test_frame_packer_refuses_arrays_and_strings() -> None:
    for cls in (mavlink2.MAVLink_param_set_message, mavlink2.MAVLink_set_attitude_target_message):
        try:
            FramePacker(cls, 1, 1)
        except ValueError as exc:
            assert cls.msgname in str(exc)
        else:
            raise AssertionError(f"{cls.msgname} accepted")
