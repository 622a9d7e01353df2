import math
import struct

import pytest

from groundstation.mocap import wire


def _frame() -> wire.WireFrame:
    return wire.WireFrame(
        frame=42,
        t_capture_us=1_234_567,
        bodies=(
            wire.WireBody(1, "iris", True, (1.0, -2.0, 0.5), (1.0, 0.0, 0.0, 0.0)),
            wire.WireBody(7, "load", False, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        ),
    )


def test_round_trip() -> None:
    f = wire.decode(wire.encode(_frame()))
    assert f.frame == 42 and f.t_capture_us == 1_234_567
    assert f.bodies[0].name == "iris" and f.bodies[0].p_m == (1.0, -2.0, 0.5)
    assert f.bodies[1].tracked is False and all(math.isnan(v) for v in f.bodies[1].q_wxyz)
    assert len(wire.encode(_frame())) == wire.HEADER_SIZE + 2 * wire.BODY_SIZE + 4


@pytest.mark.parametrize(
    "mutate, reason",
    [
        (lambda b: b[:10], "too short"),
        (lambda b: b"XXXX" + b[4:], "magic"),
        (lambda b: b[:30] + bytes([b[30] ^ 0xFF]) + b[31:], "CRC"),
        (lambda b: b + b"\0", "length"),
    ],
)
def test_malformed_is_refused(mutate, reason) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(wire.WireError, match=reason):
        wire.decode(mutate(wire.encode(_frame())))


def test_non_unit_quaternion_refused() -> None:
    good = wire.encode(wire.WireFrame(1, 0, (wire.WireBody(1, "a", True, (0, 0, 0), (1, 0, 0, 0)),)))
    body = bytearray(good[:-4])
    struct.pack_into("<d", body, wire.HEADER_SIZE + 4 + 16 + 24, 2.0)  # qw = 2
    import zlib

    data = bytes(body) + struct.pack("<I", zlib.crc32(bytes(body)))
    with pytest.raises(wire.WireError, match="quaternion norm"):
        wire.decode(data)
