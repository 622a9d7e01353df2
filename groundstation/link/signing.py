"""MAVLink 2 message signing (docs/reliability.md §Security): the key file and pymavlink's signing state.

The key is a 32-byte secret stored as 64 hexadecimal characters (one line; keep the file mode 0600). The
same key goes to the vehicle (ArduPilot: ``SETUP_SIGNING`` from a GCS over a trusted link; the fake vehicle:
``SimVehicleConfig.signing_key``). With signing on, every outgoing packet is signed and every incoming packet
must carry a valid signature with a fresh timestamp, except RADIO_STATUS (injected unsigned by SiK radios,
as ArduPilot also allows). Refused packets are counted by pymavlink (``signing.reject_count``,
``badsig_count``) and never reach a handler.

**Timestamps** (MAVLink 2 signing: 48 bits of 10 us since 2015-01-01 UTC, strictly increasing per stream; a
receiver refuses one not above the last it saw from that stream). ``ClockedSigning`` makes the next
timestamp ``max(last used + 1, epoch + clock * 1e5)``: it follows a clock yet never repeats or goes back
(pymavlink adds 1 per packet signed). In real time the clock is the wall clock (``time.time``, as the spec
recommends) and, as pymavlink does, a newer timestamp received from the peer raises ours. In **lockstep** the
clock is simulated time from a fixed epoch (``LOCKSTEP_EPOCH_10US``) on both ends and the peer's timestamps
are not followed (when a packet arrives relative to our sends is wall-clock timing), so the timestamps, and
with them the signatures, are the same for a seed. Replays are still refused within a run; across lockstep
runs with the same key they are not (simulated time restarts): use a fresh key per simulated session if that
matters.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav2

KEY_BYTES = 32
UNSIGNED_ALLOWED = frozenset({mav2.MAVLINK_MSG_ID_RADIO_STATUS})
_EPOCH_2015_S = 1420070400  # MAVLink signing timestamps: 10 us units since 2015-01-01 UTC
TICKS_PER_S = 100_000  # 10 us
WALL_EPOCH_10US = -_EPOCH_2015_S * TICKS_PER_S  # + time.time() * 1e5 = now since 2015
LOCKSTEP_EPOCH_10US = 10 * 365 * 86_400 * TICKS_PER_S  # simulated t = 0 is 2025-01-01 (about): fixed, reproducible


class SigningKeyError(ValueError):
    """The key file is missing, unreadable or not 64 hex characters (the message says which)."""


def parse_key(text: str) -> bytes:
    h = text.strip()
    try:
        key = bytes.fromhex(h)
    except ValueError as exc:
        raise SigningKeyError("signing key must be 64 hexadecimal characters (32 bytes)") from exc
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"signing key must be {KEY_BYTES} bytes (64 hex characters), got {len(key)} bytes")
    return key


def load_key(path: Path) -> bytes:
    try:
        text = path.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"cannot read the signing key file {path}: {exc}") from exc
    return parse_key(text)


def write_key(path: Path, key: bytes | None = None) -> bytes:
    """Create a key file (mode 0600) with ``key`` or a fresh random key; returns the key."""
    key = key if key is not None else os.urandom(KEY_BYTES)
    parse_key(key.hex())
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="ascii") as f:
        f.write(key.hex() + "\n")
    return key


def allow_unsigned(_mav: Any, msg_id: int) -> bool:
    """pymavlink's ``allow_unsigned_callback``: only RADIO_STATUS may come unsigned."""
    return msg_id in UNSIGNED_ALLOWED


class ClockedSigning(mav2.MAVLinkSigning):  # type: ignore[misc]
    """pymavlink's signing state whose ``timestamp`` is ``max(last used + 1, epoch + clock() * 1e5)``.

    pymavlink reads ``timestamp`` to sign a packet and writes it back + 1, and raises it to a newer one
    received (``max``); both go through this property, so timestamps stay strictly increasing."""

    def __init__(self, clock_s: Callable[[], float], epoch_10us: int) -> None:
        self._clock_s = clock_s
        self._epoch_10us = epoch_10us
        self._last = 0
        super().__init__()

    @property
    def timestamp(self) -> int:
        return max(self._last, self._epoch_10us + int(self._clock_s() * TICKS_PER_S))

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._last = int(value)


def is_simulated(clock: Any) -> bool:
    """A clock the control loop advances (``advance_to``: ``groundstation.loop.LockstepClock``) is simulated time."""
    return callable(getattr(clock, "advance_to", None))


def apply_signing(mav: Any, key: bytes, link_id: int = 0, clock: Any = None) -> None:
    """Sign everything ``mav`` (a pymavlink ``MAVLink``) sends; refuse unsigned input but RADIO_STATUS.

    ``clock`` (``now_s()``, the link's clock): simulated time (``is_simulated``) gives lockstep timestamps from
    ``LOCKSTEP_EPOCH_10US``; otherwise (or None) the wall clock."""
    parse_key(key.hex())
    simulated = clock is not None and is_simulated(clock)
    s = ClockedSigning(clock.now_s, LOCKSTEP_EPOCH_10US) if simulated else ClockedSigning(time.time, WALL_EPOCH_10US)
    s.secret_key = key
    s.link_id = link_id
    s.sign_outgoing = True
    s.allow_unsigned_callback = allow_unsigned
    mav.signing = s
    if simulated:
        ignore_peer_timestamps(mav)


def ignore_peer_timestamps(mav: Any) -> None:
    """Keep ``mav``'s own signing timestamps on its clock: a verified packet's timestamp no longer raises them
    (pymavlink's ``check_signature`` does; the per-stream replay check is unchanged). For lockstep."""
    check = mav.check_signature
    signing = mav.signing

    def check_keeping_ours(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        ours = signing._last  # noqa: SLF001
        ok = bool(check(msgbuf, src_system, src_component))
        signing._last = ours  # noqa: SLF001
        return ok

    mav.check_signature = check_keeping_ours
