"""Fuzzing the mocap parsers with hypothesis: MCP1 ``wire.decode``, the UDP receiver, the QTM and
libmotioncapture conversions. Any input gives a valid frame/pose or a typed refusal (``WireError`` /
untracked), never another exception, never a non-unit quaternion or a non-finite tracked pose.
"""

from __future__ import annotations

import math
import struct
import zlib
from types import SimpleNamespace

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from groundstation.mocap.config import MocapConfig, UpAxis
from groundstation.mocap.motioncapture_source import pose_from_rigid_body
from groundstation.mocap.qualisys import pose_from_qtm
from groundstation.mocap.udp import UdpMocapSource
from groundstation.mocap.wire import BODY_SIZE, HEADER_SIZE, WireBody, WireError, WireFrame, decode, encode

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
finite = st.floats(-1e3, 1e3, allow_nan=False)
anyfloat = st.floats(allow_nan=True, allow_infinity=True)


def _check_frame(f: WireFrame) -> None:
    for b in f.bodies:
        if b.tracked:
            assert all(math.isfinite(v) for v in (*b.p_m, *b.q_wxyz))
            assert abs(math.sqrt(sum(c * c for c in b.q_wxyz)) - 1.0) < 1e-9


@FUZZ
@given(st.binary(max_size=3000))
def test_decode_arbitrary_bytes(data: bytes) -> None:
    try:
        f = decode(data)
    except WireError:
        return
    _check_frame(f)


@st.composite
def frames(draw: st.DrawFn) -> WireFrame:
    n = draw(st.integers(0, 5))
    bodies = []
    for _ in range(n):
        tracked = draw(st.booleans())
        q = draw(st.tuples(finite, finite, finite, finite).filter(lambda q: sum(c * c for c in q) > 1e-6))
        qn = math.sqrt(sum(c * c for c in q))
        bodies.append(WireBody(draw(st.integers(0, 65535)), draw(st.text(max_size=4)), tracked,
                               draw(st.tuples(finite, finite, finite)), tuple(c / qn for c in q)))  # type: ignore[arg-type]
    return WireFrame(draw(st.integers(0, 2**32 - 1)), draw(st.integers(0, 2**63)), tuple(bodies))


@FUZZ
@given(frames(), st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=4))
def test_decode_mutated_valid_frames(frame: WireFrame, flips: list[tuple[int, int]]) -> None:
    data = bytearray(encode(frame))
    back = decode(bytes(data))
    assert back.frame == frame.frame and back.t_capture_us == frame.t_capture_us
    assert [b.body_id for b in back.bodies] == [b.body_id for b in frame.bodies]
    for pos, val in flips:
        data[pos % len(data)] = val
    try:
        f = decode(bytes(data))
    except WireError:
        return
    _check_frame(f)


@FUZZ
@given(st.integers(0, 40), st.lists(anyfloat, min_size=7, max_size=7), st.integers(0, 3))
def test_decode_crc_valid_but_hostile_payloads(n_declared: int, pose: list[float], flags: int) -> None:
    """A correct CRC over nonsense (a buggy bridge): NaN/inf/denormal poses, bad counts, any flags."""
    body = struct.pack("<HH16s3d4dI", 1, flags, b"vehicle", *pose, 0)
    payload = struct.pack("<4sBBHIQI", b"MCP1", 1, n_declared, 0, 1, 1000, 0) + body
    data = payload + struct.pack("<I", zlib.crc32(payload))
    try:
        f = decode(data)
    except WireError:
        assert n_declared != 1 or (flags & 1 and not _pose_ok(pose))
        return
    assert len(data) == HEADER_SIZE + BODY_SIZE + 4
    _check_frame(f)


def _pose_ok(v: list[float]) -> bool:
    return all(math.isfinite(x) for x in v) and abs(math.sqrt(sum(x * x for x in v[3:])) - 1.0) <= 1e-3


@FUZZ
@given(st.lists(st.binary(max_size=600), max_size=20))
def test_udp_receiver_never_raises_and_counts_garbage(datagrams: list[bytes]) -> None:
    src = UdpMocapSource(MocapConfig(), arrival_clock=iter(range(10_000)).__next__)  # type: ignore[arg-type]
    delivered = []
    src._on_frame = delivered.append  # noqa: SLF001  (the callback start() would install)
    bad = 0
    for d in datagrams:
        try:
            decode(d)
        except WireError:
            bad += 1
        src.handle_datagram(d)
    assert src.stats().bad_packets == bad
    assert len(delivered) <= len(datagrams) - bad


@FUZZ
@given(st.lists(anyfloat, min_size=3, max_size=3), st.lists(anyfloat, min_size=9, max_size=9),
       st.sampled_from(list(UpAxis)))
def test_qtm_conversion(position_mm: list[float], rotation9: list[float], up: UpAxis) -> None:
    tracked, p, q = pose_from_qtm(position_mm, rotation9, up)
    if tracked:
        assert all(math.isfinite(v) for v in (*p, *q))
        assert abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-6
    else:
        assert all(math.isnan(v) for v in (*p, *q))


@FUZZ
@given(st.one_of(st.lists(anyfloat, min_size=3, max_size=3), st.lists(anyfloat, max_size=2), st.none(),
                 st.text(max_size=3)),
       st.one_of(st.tuples(anyfloat, anyfloat, anyfloat, anyfloat), st.none()), st.sampled_from(list(UpAxis)))
def test_motioncapture_conversion(position: object, rot: tuple[float, ...] | None, up: UpAxis) -> None:
    rotation = SimpleNamespace(w=rot[0], x=rot[1], y=rot[2], z=rot[3]) if rot is not None else object()
    tracked, p, q = pose_from_rigid_body(position, rotation, up)
    if tracked:
        assert all(math.isfinite(v) for v in (*p, *q))
        assert abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-6, q
