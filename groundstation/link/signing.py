"""MAVLink 2 message signing (docs/reliability.md §Security): the key file and pymavlink's signing state.

The key is a 32-byte secret stored as 64 hexadecimal characters (one line; keep the file mode 0600). The
same key goes to the vehicle (ArduPilot: ``SETUP_SIGNING`` from a GCS over a trusted link; the fake vehicle:
``SimVehicleConfig.signing_key``). With signing on, every outgoing packet is signed and every incoming packet
must carry a valid signature with a fresh timestamp, except RADIO_STATUS (injected unsigned by SiK radios,
as ArduPilot also allows). Refused packets are counted by pymavlink (``signing.reject_count``,
``badsig_count``) and never reach a handler.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mav2

KEY_BYTES = 32
UNSIGNED_ALLOWED = frozenset({mav2.MAVLINK_MSG_ID_RADIO_STATUS})
_EPOCH_2015_S = 1420070400  # MAVLink signing timestamps: 10 us units since 2015-01-01 UTC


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


def apply_signing(mav: Any, key: bytes, link_id: int = 0) -> None:
    """Sign everything ``mav`` (a pymavlink ``MAVLink``) sends; refuse unsigned input but RADIO_STATUS."""
    parse_key(key.hex())
    s = mav.signing
    s.secret_key = key
    s.link_id = link_id
    s.timestamp = int((time.time() - _EPOCH_2015_S) * 1e5)
    s.sign_outgoing = True
    s.allow_unsigned_callback = allow_unsigned
