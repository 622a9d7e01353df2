"""The project's mocap UDP wire format ("MCP1"), version 1. Documented in README.md §Mocap wire format.

One UDP datagram carries one frame, little-endian:

    header (24 bytes)
      magic        4s   b"MCP1"
      version      u8   1
      n_bodies     u8   0..32
      reserved     u16  0
      frame        u32  frame number (wraps at 2**32)
      t_capture_us u64  capture time on the mocap clock, microseconds
      reserved     u32  0
    body (80 bytes each)
      body_id      u16
      flags        u16  bit 0: tracked (0 = lost: pose fields are NaN)
      name         16s  UTF-8, NUL padded
      x, y, z      3 f64  position, world ENU, metres
      qw,qx,qy,qz  4 f64  orientation body->world, unit quaternion, scalar first
      reserved     u32  0
    trailer
      crc32        u32  zlib.crc32 of every preceding byte

``decode`` is the only place in the runtime that parses these bytes; it raises ``WireError`` on
anything malformed. ``encode`` is used by the fake vehicle and by bridges.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

MAGIC = b"MCP1"
VERSION = 1
MAX_BODIES = 32
_HEADER = struct.Struct("<4sBBHIQI")
_BODY = struct.Struct("<HH16s3d4dI")
_CRC = struct.Struct("<I")
HEADER_SIZE = _HEADER.size
BODY_SIZE = _BODY.size
HEADER_FORMAT = _HEADER.format  # struct layouts, for an encoder that packs a fixed body set in one call
BODY_FORMAT = _BODY.format
FLAG_TRACKED = 0x0001


class WireError(ValueError):
    """A datagram that is not a valid MCP1 frame (reason in the message)."""


@dataclass(frozen=True, slots=True)
class WireBody:
    body_id: int
    name: str
    tracked: bool
    p_m: tuple[float, float, float]
    q_wxyz: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class WireFrame:
    frame: int
    t_capture_us: int
    bodies: tuple[WireBody, ...]


def encode(frame: WireFrame) -> bytes:
    if len(frame.bodies) > MAX_BODIES:
        raise WireError(f"too many bodies: {len(frame.bodies)} > {MAX_BODIES}")
    parts = [_HEADER.pack(MAGIC, VERSION, len(frame.bodies), 0, frame.frame & 0xFFFFFFFF,
                          frame.t_capture_us, 0)]
    for b in frame.bodies:
        name = b.name.encode("utf-8")
        if len(name) > 16:
            raise WireError(f"body name longer than 16 bytes: {b.name!r}")
        p = b.p_m if b.tracked else (math.nan,) * 3
        q = b.q_wxyz if b.tracked else (math.nan,) * 4
        parts.append(_BODY.pack(b.body_id, FLAG_TRACKED if b.tracked else 0, name, *p, *q, 0))
    payload = b"".join(parts)
    return payload + _CRC.pack(zlib.crc32(payload))


def decode(data: bytes) -> WireFrame:
    if len(data) < HEADER_SIZE + _CRC.size:
        raise WireError(f"datagram too short: {len(data)} bytes")
    magic, version, n, _r0, frame, t_us, _r1 = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise WireError(f"bad magic {magic!r}")
    if version != VERSION:
        raise WireError(f"unsupported version {version}")
    if n > MAX_BODIES:
        raise WireError(f"n_bodies {n} > {MAX_BODIES}")
    expected = HEADER_SIZE + n * BODY_SIZE + _CRC.size
    if len(data) != expected:
        raise WireError(f"length {len(data)} != {expected} for {n} bodies")
    (crc,) = _CRC.unpack_from(data, expected - _CRC.size)
    if crc != zlib.crc32(data[: expected - _CRC.size]):
        raise WireError("CRC mismatch")
    bodies = []
    unpack_body = _BODY.unpack_from
    isfinite, sqrt, nan4 = math.isfinite, math.sqrt, (math.nan,) * 4
    for off in range(HEADER_SIZE, HEADER_SIZE + n * BODY_SIZE, BODY_SIZE):
        bid, flags, raw_name, x, y, z, qw, qx, qy, qz, _r = unpack_body(data, off)
        try:
            name = raw_name.rstrip(b"\0").decode("utf-8")
        except UnicodeDecodeError as exc:
            raise WireError(f"body {bid}: name is not UTF-8") from exc
        tracked = bool(flags & FLAG_TRACKED)
        if tracked:
            # One check for all seven: a NaN or an inf anywhere makes the sum non-finite.
            if not isfinite(x + y + z + qw + qx + qy + qz):
                raise WireError(f"body {bid}: tracked but non-finite pose")
            qn = sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            if abs(qn - 1.0) > 1e-3:
                raise WireError(f"body {bid}: quaternion norm {qn:.6f} is not 1")
            q = (qw / qn, qx / qn, qy / qn, qz / qn)
        else:
            q = nan4
        bodies.append(WireBody(bid, name, tracked, (x, y, z), q))
    return WireFrame(frame, t_us, tuple(bodies))
