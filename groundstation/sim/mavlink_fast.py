"""Fast MAVLink 2 framing for the fake vehicle's hot path, byte-for-byte and object-for-object pymavlink's.

In lockstep the vehicle receives an RC override and a TIMESYNC per mocap frame, and pymavlink's parser costs
~20 us per datagram in its byte-wise state machine (``parse_buffer`` -> ``parse_char`` -> ``decode``). A UDP
datagram from a GCS is normally exactly one unsigned MAVLink 2 packet, so:

* ``decode_datagram(parser, data)`` checks that case (complete packet, no signing, a message without arrays
  or strings, the parser holding no partial bytes and no callback) and decodes it the way
  ``MAVLink.decode`` does (same checks, CRC with CRC_EXTRA, the same message object with the same header,
  ``_msgbuf``, ``_payload`` and ``_crc``), updating the parser's byte and packet counters; anything else
  (several packets, MAVLink 1, signed, bad CRC, garbage) goes to ``parser.parse_buffer`` unchanged.
* ``FramePacker`` packs one message type from its field values as ``MAVLink.send`` would (payload in wire
  order, trailing zeros stripped, header, CRC), for a sender that owns its sequence counter.

* ``hot_fields`` splits the per-frame RC_CHANNELS_OVERRIDE and TIMESYNC into their fields with no message object
  at all, for the vehicle's lockstep hot path (the autopilot takes them through ``handle_rc_override`` and
  ``handle_timesync``, the same code ``handle`` runs); one plain function, compiled by numba where it is installed.

``tests/test_sim_mavlink_fast.py`` and ``tests/test_sim_mavlink_jit.py`` check them against pymavlink on random
messages and on bad input (``hot_fields`` compiled and in CPython).
"""

from __future__ import annotations

import operator
import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from controllers.jit import jitable

_V2 = 0xFD
_HDR = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid low 16, high 8
_CRC = struct.Struct("<H")
_x25 = mavlink2.x25crc  # pymavlink's CRC-16/MCRF4XX (fastcrc when installed)
_mcrf4xx = getattr(mavlink2, "mcrf4xx", None)  # fastcrc's function itself, when pymavlink found it


def _crc16(buf: bytearray) -> int:
    """CRC-16/MCRF4XX from 0xFFFF, as ``x25crc(buf).crc``."""
    if _mcrf4xx is not None:
        return int(_mcrf4xx(bytes(buf), 0xFFFF))
    return int(_x25(buf).crc)


def _simple(cls: Any) -> bool:
    """A message type whose decode is a plain field reorder: no arrays, no char fields."""
    return all(n == 1 for n in cls.lengths) and not any(t.startswith("char") for t in cls.fieldtypes)


class _Decoder:
    """What decoding one message type needs, precomputed: its class, wire size, CRC_EXTRA, field order and the
    attributes pymavlink's ``__init__`` sets (copied from a template instance instead of running it)."""

    __slots__ = ("cls", "size", "crc_extra", "unpack", "reorder", "names", "template", "zeros")

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.size = cls.unpacker.size
        self.crc_extra = bytes((cls.crc_extra,))
        self.unpack = cls.unpacker.unpack
        order = list(cls.orders)
        # wire order -> declaration order in one C call (itemgetter of one index returns a bare item)
        self.reorder = operator.itemgetter(*order) if len(order) > 1 else (lambda t: (t[order[0]],))
        self.names = tuple(cls.fieldnames)
        self.template = dict(vars(cls(*([0] * len(cls.fieldnames)))))
        self.zeros = [bytes(k) for k in range(self.size + 1)]  # MAVLink 2 trailing-zero padding


_FAST_TYPES: dict[int, _Decoder] = {}
for _mid, _cls in mavlink2.mavlink_map.items():
    if _simple(_cls):
        _FAST_TYPES[_mid] = _Decoder(_cls)
_new_header = mavlink2.MAVLink_header
NOT_HOT = -1  # hot_fields' msg_id for a datagram that is not a hot packet


def decode_datagram(parser: Any, data: bytes) -> list[Any]:
    """The messages in one datagram, as ``parser.parse_buffer(data) or []`` would return them."""
    n = len(data)
    if (n >= 12 and data[0] == _V2 and data[2] == 0 and n == data[1] + 12 and parser.buf_len() == 0
            and parser.callback is None and parser.signing.secret_key is None):
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        dec = _FAST_TYPES.get(msg_id)
        if dec is not None:
            mlen = data[1]
            crc = _CRC.unpack_from(data, n - 2)[0]
            if crc == _crc16(bytearray(data[1 : n - 2] + dec.crc_extra)):
                size = dec.size
                body = data[10 : 10 + mlen] if mlen >= size else data[10 : 10 + mlen] + dec.zeros[size - mlen]
                values = dec.reorder(dec.unpack(body[:size]))
                cls = dec.cls
                m = object.__new__(cls)
                attrs = dec.template.copy()
                attrs.update(zip(dec.names, values, strict=True))
                msgbuf = bytearray(data)
                attrs["_signed"] = False
                attrs["_msgbuf"] = msgbuf
                attrs["_payload"] = msgbuf[6 : n - 2]  # (sic) what pymavlink's decode stores
                attrs["_crc"] = crc
                attrs["_header"] = _new_header(msg_id, 0, data[3], mlen, data[4], data[5], data[6])
                m.__dict__ = attrs
                parser.total_bytes_received += n
                parser.total_packets_received += 1
                return [m]
    return parser.parse_buffer(data) or []


# the two hot types' wire layouts, as ``hot_fields`` reads them: (id, CRC_EXTRA, full wire size) and the fields'
# order and formats; checked against pymavlink's dialect here (a changed dialect fails at import, not with silently
# wrong fields)
RC_OVERRIDE_ID, RC_EXTRA, RC_SIZE = 70, 124, 38
TIMESYNC_ID, TS_EXTRA, TS_SIZE = 111, 34, 16
_RC_CLS, _TS_CLS = mavlink2.MAVLink_rc_channels_override_message, mavlink2.MAVLink_timesync_message
if ((_RC_CLS.id, _RC_CLS.crc_extra, _RC_CLS.unpacker.size, _RC_CLS.unpacker.format[:11],
     _RC_CLS.ordered_fieldnames[:10]) != (RC_OVERRIDE_ID, RC_EXTRA, RC_SIZE, "<HHHHHHHHBB",
                                          [f"chan{i}_raw" for i in range(1, 9)] + ["target_system",
                                                                                  "target_component"])
        or (_TS_CLS.id, _TS_CLS.crc_extra, _TS_CLS.unpacker.size, _TS_CLS.unpacker.format[:3],
            _TS_CLS.ordered_fieldnames[:2]) != (TIMESYNC_ID, TS_EXTRA, TS_SIZE, "<qq", ["tc1", "ts1"])):
    raise RuntimeError("pymavlink's RC_CHANNELS_OVERRIDE/TIMESYNC layouts changed: update mavlink_fast.hot_fields")


def _mcrf4xx_table() -> tuple[int, ...]:
    """CRC-16/MCRF4XX (reflected 0x8408, pymavlink's ``x25crc``) one byte at a time: crc' = (crc >> 8) ^ T[(crc ^ b)
    & 0xFF]."""
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x8408 if c & 1 else c >> 1
        table.append(c)
    return tuple(table)


_MCRF4XX = _mcrf4xx_table()
if _crc16(bytearray(b"123456789")) != 0x6F91:  # pragma: no cover - the standard check value of CRC-16/MCRF4XX
    raise RuntimeError("pymavlink's x25crc is not CRC-16/MCRF4XX")


@jitable
def hot_fields(data: bytes) -> tuple[int, int, int, int, int, int, int, int, int, int, int]:
    """The per-frame inbound messages of a lockstep flight, decoded to their fields without a message object.

    ``(msg_id, src_system, v0, ..., v8)`` when ``data`` is exactly one unsigned MAVLink 2 packet (incompat flags 0)
    of a hot type with a good CRC (CRC_EXTRA included): RC_CHANNELS_OVERRIDE gives chan1_raw..chan8_raw,
    target_system; TIMESYNC gives tc1, ts1, then zeros; MAVLink 2's truncated trailing zeros read as zeros. Any other
    datagram (another type, a bad CRC, MAVLink 1, signed, several packets, garbage) gives ``msg_id`` ``NOT_HOT`` and
    zeros: the caller hands it to pymavlink (``decode_datagram``), which reports it.

    One function (``controllers.jit``): numba compiles it for the vehicle where it is installed (``mavlink_jit``),
    CPython runs it where not (``GS_SIM_NO_JIT``); integer arithmetic only (the CRC by ``_MCRF4XX``, the fields'
    little-endian bytes as ``struct``'s ``<8HB`` and ``<qq``). ``+ 0`` makes a byte an int64 when compiled.
    """
    n = len(data)
    if n < 12 or data[0] != 0xFD or data[2] != 0 or n != data[1] + 12:
        return (NOT_HOT, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    msg_id = data[7] + 256 * data[8] + 65536 * data[9]  # (sums, not shifts: int64 compiled, as the tuple's others)
    if msg_id == RC_OVERRIDE_ID:
        extra = RC_EXTRA
    elif msg_id == TIMESYNC_ID:
        extra = TS_EXTRA
    else:
        return (NOT_HOT, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    crc = 0xFFFF
    for i in range(1, n - 2):  # over the bytes after the magic, then CRC_EXTRA
        crc = (crc >> 8) ^ _MCRF4XX[(crc ^ data[i]) & 0xFF]
    crc = (crc >> 8) ^ _MCRF4XX[(crc ^ extra) & 0xFF]
    if data[n - 2] + 256 * data[n - 1] != crc:
        return (NOT_HOT, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    src = data[5] + 0
    end = n - 2  # the payload is data[10:end]; past it, MAVLink 2's truncated zeros (_u8)
    if msg_id == RC_OVERRIDE_ID:  # <8HB: chan1_raw..chan8_raw, target_system
        return (msg_id, src, _u16(data, 10, end), _u16(data, 12, end), _u16(data, 14, end), _u16(data, 16, end),
                _u16(data, 18, end), _u16(data, 20, end), _u16(data, 22, end), _u16(data, 24, end),
                _u8(data, 26, end))
    return (msg_id, src, _i64(data, 10, end), _i64(data, 18, end), 0, 0, 0, 0, 0, 0, 0)  # <qq: tc1, ts1


@jitable
def _u8(data: bytes, i: int, end: int) -> int:
    """``data[i]``, or 0 at or past ``end`` (MAVLink 2's truncated trailing zeros); ``+ 0``: an int64 compiled."""
    return data[i] + 0 if i < end else 0


@jitable
def _u16(data: bytes, i: int, end: int) -> int:
    """The little-endian uint16 at ``data[i]`` (zeros past ``end``, as ``_u8``)."""
    if i + 1 < end:
        return data[i] + 256 * data[i + 1]
    return data[i] + 0 if i < end else 0


@jitable
def _i64(data: bytes, i: int, end: int) -> int:
    """The little-endian two's-complement int64 at ``data[i]`` (``_u8``'s zeros past ``end``): the top byte signed."""
    v = _u8(data, i + 7, end)
    v = v - 256 if v > 127 else v
    whole = i + 7 < end  # (then no byte is past it: read them in place)
    for k in range(6, -1, -1):
        v = v * 256 + (data[i + k] if whole else _u8(data, i + k, end))
    return v


class MavFramer:
    """``mav.send(mav.<type>_encode(*fields))``'s bytes for one simple message type, without the message object.

    ``frame(mav, *fields)`` (declaration order) returns the packet pymavlink's ``MAVLink.send`` would write for
    ``mav`` (its system, component and next sequence number; MAVLink 2, unsigned) and advances ``mav``'s sequence
    and sent counters as ``send`` does. Only for a link that neither signs nor has a send callback
    (``usable(mav)``); the caller sends through pymavlink otherwise. ~1/3 of pymavlink's cost (no message object,
    fastcrc's CRC in one call).
    """

    def __init__(self, cls: Any) -> None:
        if not _simple(cls):
            raise ValueError(f"{cls.msgname}: arrays/strings are not supported by MavFramer/FramePacker")
        self._pack = cls.unpacker.pack
        order = [cls.fieldnames.index(name) for name in cls.ordered_fieldnames]
        self._reorder = operator.itemgetter(*order) if len(order) > 1 else (lambda t: (t[order[0]],))
        self._crc_extra = bytes((cls.crc_extra,))
        self._id_lo, self._id_hi = cls.id & 0xFFFF, cls.id >> 16

    @staticmethod
    def usable(mav: Any) -> bool:
        return _mcrf4xx is not None and not mav.signing.sign_outgoing and mav.send_callback is None

    def packet(self, seq: int, src_system: int, src_component: int, *fields: Any) -> bytes:
        """The unsigned MAVLink 2 packet of these field values (declaration order) from this system and component
        with sequence number ``seq`` (0..255), as ``MAVLink.send`` writes it."""
        payload = self._pack(*self._reorder(fields))
        body = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 trailing-zero truncation (at least one byte)
        head = _HDR.pack(_V2, len(body), 0, 0, seq, src_system, src_component, self._id_lo, self._id_hi)
        data = head[1:] + body + self._crc_extra
        crc = _mcrf4xx(data, 0xFFFF) if _mcrf4xx is not None else _crc16(bytearray(data))  # (no fastcrc: pymavlink's)
        buf: bytes = head + body + _CRC.pack(crc)
        return buf

    def frame(self, mav: Any, *fields: Any) -> bytes:
        buf = self.packet(mav.seq, mav.srcSystem, mav.srcComponent, *fields)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return buf


class FramePacker:
    """Packs one MAVLink 2 message type from its field values (declaration order), unsigned.

    ``pack(seq, *fields)`` returns the bytes ``MAVLink.send`` would write for the same message, system,
    component and sequence number (``MavFramer.packet``: for a sender that owns its sequence counter).
    """

    def __init__(self, cls: Any, src_system: int, src_component: int) -> None:
        self._framer = MavFramer(cls)
        self._sys = src_system
        self._comp = src_component

    def pack(self, seq: int, *fields: Any) -> bytes:
        return self._framer.packet(seq & 0xFF, self._sys, self._comp, *fields)
