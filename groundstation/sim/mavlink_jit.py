"""The lockstep frame's inbound MAVLink fields in one compiled call: ``HotPacket.flat_fields``, numba ``njit``.

Every lockstep frame the vehicle receives an RC_CHANNELS_OVERRIDE and a TIMESYNC; ``HotPacket.fields`` checks each
(one unsigned MAVLink 2 packet, incompat flags 0, a hot type, the CRC-16/MCRF4XX with CRC_EXTRA) and unpacks its
fields in ~120 CPython bytecodes. ``hot_fields(data)`` does the same checks and reads the same fields from the
datagram's bytes (integer arithmetic only: the CRC as pymavlink's ``x25crc``, the little-endian fields as
``struct``'s ``<8HB`` and ``<qq``, MAVLink 2's truncated trailing zeros read as zeros), and returns
``HotPacket.flat_fields``'s tuple: ``(msg_id, src_system, v0, ..., v8)``, the values chan1_raw..chan8_raw,
target_system of an RC override or tc1, ts1 (then zeros) of a TIMESYNC; ``msg_id`` is ``NOT_HOT`` (-1) for any
other datagram (the caller hands it to pymavlink). ``tests/test_sim_mavlink_jit.py`` compares it with
``HotPacket.flat_fields`` on random packets of both types and of others, truncated payloads, bad CRCs, MAVLink 1,
signed packets and garbage.

The message layouts are compiled into the kernel as literals, checked against pymavlink's dialect at import (a
changed dialect disables the kernel: ``MAVLINK_JIT_AVAILABLE`` False). Unavailable (no numba, ``GS_SIM_NO_JIT``
set): the vehicle uses ``HotPacket.flat_fields``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.sim.jit_ptr import _jit, jit_available
from groundstation.sim.mavlink_fast import NOT_HOT

# (id, CRC_EXTRA, wire size, wire format) of the two hot types, as compiled into the kernel
RC_ID, RC_EXTRA, RC_SIZE = 70, 124, 38
TS_ID, TS_EXTRA, TS_SIZE = 111, 34, 16
_LAYOUTS_OK = (
    (mavlink2.MAVLink_rc_channels_override_message.id, mavlink2.MAVLink_rc_channels_override_message.crc_extra,
     mavlink2.MAVLink_rc_channels_override_message.unpacker.size,
     mavlink2.MAVLink_rc_channels_override_message.unpacker.format[:11]) == (RC_ID, RC_EXTRA, RC_SIZE, "<HHHHHHHHBB")
    and (mavlink2.MAVLink_timesync_message.id, mavlink2.MAVLink_timesync_message.crc_extra,
         mavlink2.MAVLink_timesync_message.unpacker.size,
         mavlink2.MAVLink_timesync_message.unpacker.format[:3]) == (TS_ID, TS_EXTRA, TS_SIZE, "<qq"))
MAVLINK_JIT_AVAILABLE = jit_available() and _LAYOUTS_OK


@_jit
def hot_fields(data: Any) -> tuple[int, int, int, int, int, int, int, int, int, int, int]:
    """``HotPacket.flat_fields(data)`` (see the module docstring). One function, no helpers: numba specialises a
    helper per literal argument, and each specialisation is one more cache entry to load per process."""
    n = len(data)
    if n < 12 or data[0] != 0xFD or data[2] != 0 or n != data[1] + 12:
        return (NOT_HOT, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    msg_id = int(data[7]) | (int(data[8]) << 8) | (int(data[9]) << 16)
    if msg_id == RC_ID:
        extra = RC_EXTRA
    elif msg_id == TS_ID:
        extra = TS_EXTRA
    else:
        return (NOT_HOT, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    crc = 0xFFFF
    for i in range(1, n - 1):  # pymavlink's x25crc over the bytes after the magic, then CRC_EXTRA
        tmp = (int(data[i]) if i < n - 2 else extra) ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    if (int(data[n - 2]) | (int(data[n - 1]) << 8)) != crc:
        return (NOT_HOT, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)  # pymavlink reports it (BAD_DATA)
    p = np.zeros(17, dtype=np.int64)  # the fields' bytes; MAVLink 2's truncated trailing zeros stay zero
    mlen = n - 12
    for i in range(min(mlen, 17 if msg_id == RC_ID else 16)):
        p[i] = data[10 + i]
    src = int(data[5])
    if msg_id == RC_ID:  # <8HB: chan1_raw..chan8_raw, target_system
        return (msg_id, src, p[0] | (p[1] << 8), p[2] | (p[3] << 8), p[4] | (p[5] << 8), p[6] | (p[7] << 8),
                p[8] | (p[9] << 8), p[10] | (p[11] << 8), p[12] | (p[13] << 8), p[14] | (p[15] << 8), p[16])
    tc1 = 0  # <qq: tc1, ts1, two's complement (the top byte's sign bit shifted into place)
    ts1 = 0
    for k in range(7, -1, -1):
        tc1 = (tc1 << 8) | p[k]
        ts1 = (ts1 << 8) | p[8 + k]
    return (msg_id, src, tc1, ts1, 0, 0, 0, 0, 0, 0, 0)
