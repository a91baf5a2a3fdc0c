"""MAVLink 2 message signing (optional): key file loading and setup on a pymavlink MAVLink object.

Key file format: exactly 32 raw bytes, or 64 hexadecimal characters (surrounding whitespace and a
trailing newline allowed). Anything else is refused with an InputError. Generate one with
``python -c "import secrets; print(secrets.token_hex(32))" > mavlink.key`` and give the same key
to PX4 (MAV_CMD_SETUP_SIGNING / the ground station) and to this service.

When a key is set, outgoing messages are signed, and incoming unsigned or wrongly signed ones are
rejected by pymavlink (BAD_DATA "Invalid signature"); the codec counts them as ``bad_signature``.
"""

from __future__ import annotations

import string
import time
from pathlib import Path
from typing import Any

from planning.errors import InputError

KEY_LEN = 32
# Signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC (MAVLink 2 spec).
_EPOCH_2015_S = 1420070400


def parse_key(data: bytes, what: str = "signing key") -> bytes:
    """32-byte key from raw bytes or 64 hex characters."""
    if len(data) == KEY_LEN:
        return bytes(data)
    text = data.strip()
    if len(text) == 2 * KEY_LEN and all(chr(c) in string.hexdigits for c in text):
        return bytes.fromhex(text.decode("ascii"))
    raise InputError(f"{what}: expected 32 raw bytes or 64 hex characters, got {len(data)} bytes")


def load_key(path: str | Path) -> bytes:
    """Read a key file (see module doc for the format)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read signing key file {p}: {exc.strerror}") from exc
    return parse_key(data, what=f"signing key file {p}")


def signing_timestamp_now() -> int:
    """Current MAVLink signing timestamp (10 us units since 2015-01-01)."""
    return int((max(time.time(), _EPOCH_2015_S) - _EPOCH_2015_S) * 100_000)


def setup_signing(mav: Any, key: bytes, link_id: int = 0, sign_outgoing: bool = True) -> None:
    """Enable signing on a pymavlink ``MAVLink`` object; unsigned incoming messages are rejected
    (no allow_unsigned_callback)."""
    if len(key) != KEY_LEN:
        raise InputError(f"signing key must be {KEY_LEN} bytes, got {len(key)}")
    mav.signing.secret_key = bytes(key)
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.allow_unsigned_callback = None
    mav.signing.link_id = int(link_id) & 0xFF
    mav.signing.timestamp = signing_timestamp_now()


def refresh_timestamp(mav: Any) -> None:
    """pymavlink only increments the signing timestamp per packet; keep it at least wall-clock time
    so receivers that started later do not reject our stream as stale."""
    now = signing_timestamp_now()
    if mav.signing.timestamp < now:
        mav.signing.timestamp = now
