"""MAVLink 2 message signing: the key, the allow-list of unsigned messages, the timestamp.

docs/conventions.md, "Message signing": outgoing packets are signed; incoming unsigned,
wrongly signed or replayed packets are dropped, except an explicit allow-list
(RADIO_STATUS, which radios inject unsigned); the 48-bit timestamp (10 µs units since
2015-01-01) must increase per (link id, system, component), also across restarts, so the
last one is kept in a file.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

SIGNING_KEY_BYTES = 32
# 2015-01-01T00:00:00Z, the MAVLink signing epoch.
SIGNING_EPOCH_UNIX_S = 1420070400
# Messages accepted without a valid signature when a key is set (RADIO_STATUS, id 109).
UNSIGNED_ALLOWED_MSG_IDS = frozenset({109})


def parse_signing_key(text: str) -> bytes:
    """`--signing-key` value -> the 32-byte key; ValueError with a one-line message.

    `HEX`: 64 hexadecimal digits. `@FILE`: a file holding either 64 hex digits (surrounding
    whitespace ignored) or the 32 raw key bytes.
    """
    text = text.strip()
    if text.startswith("@"):
        path = Path(text[1:])
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise ValueError(
                f"cannot read signing key file {path}: {exc.strerror or exc}"
            ) from None
        if len(raw) == SIGNING_KEY_BYTES:
            return raw
        try:
            return _key_from_hex(raw.decode("ascii").strip(), where=f"file {path}")
        except UnicodeDecodeError:
            raise ValueError(
                f"signing key file {path} holds neither 32 raw bytes nor 64 hex digits"
            ) from None
    return _key_from_hex(text, where="--signing-key")


def _key_from_hex(hex_text: str, *, where: str) -> bytes:
    try:
        key = bytes.fromhex(hex_text)
    except ValueError:
        raise ValueError(
            f"signing key in {where} is not hexadecimal (expected 64 hex digits)"
        ) from None
    if len(key) != SIGNING_KEY_BYTES:
        raise ValueError(
            f"signing key in {where} has {len(key)} bytes; MAVLink 2 keys are 32 bytes "
            "(64 hex digits)"
        )
    return key


def validate_key(key: bytes) -> bytes:
    if not isinstance(key, bytes | bytearray) or len(key) != SIGNING_KEY_BYTES:
        raise ValueError(f"signing key must be {SIGNING_KEY_BYTES} bytes")
    return bytes(key)


def wall_timestamp_10us(unix_s: float | None = None) -> int:
    """Signing timestamp of a wall-clock time: 10 µs units since 2015-01-01."""
    unix_s = time.time() if unix_s is None else unix_s
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


def load_timestamp(path: str | os.PathLike | None) -> int:
    """Last signing timestamp saved in `path` (0 if none, unreadable or malformed)."""
    if path is None:
        return 0
    try:
        return max(0, int(Path(path).read_text().strip()))
    except (OSError, ValueError):
        return 0


def save_timestamp(path: str | os.PathLike | None, timestamp: int) -> None:
    """Atomically store the signing timestamp so the next run starts above it."""
    if path is None:
        return
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(f"{int(timestamp)}\n")
    os.replace(tmp, path)


def initial_timestamp(stored: int, unix_s: float | None = None) -> int:
    """First timestamp of a new session: above both the wall clock and the stored value."""
    return max(wall_timestamp_10us(unix_s), stored + 1)


def allow_unsigned(_mav: object, msg_id: int) -> bool:
    """pymavlink's `allow_unsigned_callback`: only the allow-list, never commands."""
    return msg_id in UNSIGNED_ALLOWED_MSG_IDS
