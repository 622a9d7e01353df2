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

* ``HotPacket`` splits the per-frame RC_CHANNELS_OVERRIDE and TIMESYNC into their fields with no message object
  at all, for the vehicle's lockstep hot path (the autopilot takes them through ``handle_rc_override`` and
  ``handle_timesync``, the same code ``handle`` runs).

``tests/test_sim_mavlink_fast.py`` checks all three against pymavlink on random messages and on bad input.
"""

from __future__ import annotations

import operator
import struct
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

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
NOT_HOT = -1  # HotPacket.flat_fields' msg_id for a datagram that is not a hot packet
_NOT_HOT_FLAT = (NOT_HOT, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)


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


class HotPacket:
    """The per-frame inbound messages of a lockstep flight, decoded to their fields without a message object.

    ``split(data)`` returns ``(msg_id, src_system, src_component, payload)`` when the datagram is exactly one
    unsigned MAVLink 2 packet (incompat flags 0) of a hot type, RC_CHANNELS_OVERRIDE or TIMESYNC, with a good
    CRC (CRC_EXTRA included), the payload zero-padded to the type's full wire size as MAVLink 2 trailing-zero
    truncation requires; else None, and the caller hands the datagram to pymavlink (``decode_datagram``).
    ``rc_override(payload)`` and ``timesync(payload)`` give the fields the autopilot uses (each ~0.3 us, where
    a pymavlink message object costs ~9 us and ``parse_buffer`` ~20 us).
    """

    RC_CHANNELS_OVERRIDE = mavlink2.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE
    TIMESYNC = mavlink2.MAVLINK_MSG_ID_TIMESYNC

    def __init__(self) -> None:
        rc, ts = mavlink2.MAVLink_rc_channels_override_message, mavlink2.MAVLink_timesync_message
        # the wire layouts this relies on (pymavlink's dialect): fail at import, not with silently wrong fields
        if rc.ordered_fieldnames[:10] != [f"chan{i}_raw" for i in range(1, 9)] + ["target_system", "target_component"]:
            raise RuntimeError("RC_CHANNELS_OVERRIDE wire order changed")
        if ts.ordered_fieldnames[:2] != ["tc1", "ts1"]:
            raise RuntimeError("TIMESYNC wire order changed")
        self._types = {cls.id: (cls.unpacker.size, bytes((cls.crc_extra,)), [bytes(k) for k in
                                                                               range(cls.unpacker.size + 1)])
                       for cls in (rc, ts)}
        self._rc = struct.Struct("<8HB")  # chan1_raw..chan8_raw (us), target_system
        self._ts = struct.Struct("<qq")  # tc1, ts1 (ns)
        self.rc_fields = self._rc.unpack_from  # payload -> (chan1_raw, ..., chan8_raw, target_system)
        self.timesync_fields = self._ts.unpack_from  # payload -> (tc1, ts1)
        # fields(): per type the wire size, CRC_EXTRA, the padding, the fields' struct and its size
        self._hot = {cls.id: (size, extra, zeros, st.unpack_from, st.size) for (cls, st) in ((rc, self._rc),
                                                                                          (ts, self._ts))
                     for size, extra, zeros in (self._types[cls.id],)}

    def split(self, data: bytes) -> tuple[int, int, int, bytes] | None:
        n = len(data)
        if n < 12 or data[0] != _V2 or data[2] != 0 or n != data[1] + 12:
            return None
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        t = self._types.get(msg_id)
        if t is None:
            return None
        size, extra, zeros = t
        crc = _mcrf4xx(data[1 : n - 2] + extra, 0xFFFF) if _mcrf4xx is not None else _crc16(
            bytearray(data[1 : n - 2] + extra))
        if data[n - 2] | (data[n - 1] << 8) != crc:
            return None  # pymavlink reports it (BAD_DATA)
        mlen = n - 12
        body = data[10 : 10 + size] if mlen >= size else data[10 : 10 + mlen] + zeros[size - mlen]
        return msg_id, data[5], data[6], body

    def fields(self, data: bytes) -> tuple[int, int, tuple[int, ...]] | None:
        """``(msg_id, src_system, values)`` for the datagrams ``split`` accepts (None for the others), the values
        read straight from the datagram: ``rc_fields(payload)`` (chan1_raw..chan8_raw, target_system) or
        ``timesync_fields(payload)`` (tc1, ts1) of split's payload, without building the payload where the packet
        holds the fields whole (one call per datagram on the vehicle's lockstep path)."""
        n = len(data)
        if n < 12 or data[0] != _V2 or data[2] != 0 or n != data[1] + 12:
            return None
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        t = self._hot.get(msg_id)
        if t is None:
            return None
        size, extra, zeros, unpack, fsize = t
        crc = _mcrf4xx(data[1 : n - 2] + extra, 0xFFFF) if _mcrf4xx is not None else _crc16(
            bytearray(data[1 : n - 2] + extra))
        if data[n - 2] | (data[n - 1] << 8) != crc:
            return None  # pymavlink reports it (BAD_DATA)
        mlen = n - 12
        if mlen >= fsize:  # the fields are all on the wire: read them in place
            return msg_id, data[5], unpack(data, 10)
        return msg_id, data[5], unpack(data[10 : 10 + mlen] + zeros[size - mlen])

    def flat_fields(self, data: bytes) -> tuple[int, ...]:
        """``fields(data)`` as one flat 11-tuple ``(msg_id, src_system, v0, ..., v8)``, the values zero-filled (an RC
        override's nine, a TIMESYNC's two), and ``msg_id`` ``NOT_HOT`` (the rest zeros) where ``fields`` gives None:
        the result of the compiled ``mavlink_jit.hot_fields``."""
        hot = self.fields(data)
        if hot is None:
            return _NOT_HOT_FLAT
        msg_id, src, v = hot
        return (msg_id, src, *v, *(0,) * (9 - len(v)))

    def rc_override(self, payload: bytes) -> tuple[int, tuple[int, ...]]:
        """(target_system, (chan1_raw .. chan8_raw)) of an RC_CHANNELS_OVERRIDE payload from ``split``."""
        v = self._rc.unpack_from(payload)
        return v[8], v[:8]

    def timesync(self, payload: bytes) -> tuple[int, int]:
        """(tc1, ts1) of a TIMESYNC payload from ``split``."""
        tc1, ts1 = self._ts.unpack_from(payload)
        return tc1, ts1


class FramePacker:
    """Packs one MAVLink 2 message type from its field values (declaration order), unsigned.

    ``pack(seq, *fields)`` returns the bytes ``MAVLink.send`` would write for the same message, system,
    component and sequence number.
    """

    def __init__(self, cls: Any, src_system: int, src_component: int) -> None:
        if not _simple(cls):
            raise ValueError(f"{cls.msgname}: arrays/strings are not supported by FramePacker")
        self._struct = cls.unpacker  # the wire layout (pymavlink packs with the same Struct)
        # declaration order -> wire order (fields sorted by size on the wire)
        self._wire_index = [cls.fieldnames.index(name) for name in cls.ordered_fieldnames]
        self._crc_extra = bytes((cls.crc_extra,))
        self._id = cls.id
        self._sys = src_system
        self._comp = src_component

    def pack(self, seq: int, *fields: Any) -> bytes:
        payload = self._struct.pack(*[fields[i] for i in self._wire_index])
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:
            plen -= 1
        buf = bytearray(_HDR.pack(_V2, plen, 0, 0, seq & 0xFF, self._sys, self._comp, self._id & 0xFFFF,
                                  self._id >> 16))
        buf += payload[:plen]
        crc = _x25(buf[1:])
        crc.accumulate(self._crc_extra)
        buf += _CRC.pack(crc.crc)
        return bytes(buf)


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
            raise ValueError(f"{cls.msgname}: arrays/strings are not supported by MavFramer")
        self._pack = cls.unpacker.pack
        order = [cls.fieldnames.index(name) for name in cls.ordered_fieldnames]
        self._reorder = operator.itemgetter(*order) if len(order) > 1 else (lambda t: (t[order[0]],))
        self._crc_extra = bytes((cls.crc_extra,))
        self._id_lo, self._id_hi = cls.id & 0xFFFF, cls.id >> 16

    @staticmethod
    def usable(mav: Any) -> bool:
        return _mcrf4xx is not None and not mav.signing.sign_outgoing and mav.send_callback is None

    def frame(self, mav: Any, *fields: Any) -> bytes:
        payload = self._pack(*self._reorder(fields))
        body = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 trailing-zero truncation (at least one byte)
        head = _HDR.pack(_V2, len(body), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, self._id_lo, self._id_hi)
        data = head[1:] + body + self._crc_extra
        crc = _mcrf4xx(data, 0xFFFF) if _mcrf4xx is not None else _crc16(bytearray(data))  # (no fastcrc: pymavlink's)
        buf: bytes = head + body + _CRC.pack(crc)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)
        return buf
