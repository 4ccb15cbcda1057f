"""The MAVLink 2 signing key, as `--signing-key` takes it, for the station and the simulator.

`HEX`: 64 hexadecimal digits. `@FILE`: a file holding either 64 hex digits (surrounding
whitespace ignored) or the 32 raw key bytes. A passphrase is not accepted: a key is
exactly 32 bytes, like PX4's and ArduPilot's.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

SIGNING_KEY_BYTES = 32
# Messages accepted without a valid signature when a key is set: RADIO_STATUS (id 109),
# which radios inject unsigned; never a command or a set-point.
UNSIGNED_ALLOWED_MSG_IDS = frozenset({109})


class SigningKeyError(ValueError):
    """A `--signing-key` that is neither 64 hex digits nor a readable @FILE (one line)."""


def parse_signing_key(text: str) -> bytes:
    """`--signing-key` value -> the 32-byte key; SigningKeyError with a one-line message."""
    text = text.strip()
    if text.startswith("@"):
        path = Path(text[1:])
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise SigningKeyError(
                f"cannot read signing key file {path}: {exc.strerror or exc}"
            ) from None
        if len(raw) == SIGNING_KEY_BYTES:
            return raw
        try:
            return _key_from_hex(raw.decode("ascii").strip(), where=f"file {path}")
        except UnicodeDecodeError:
            raise SigningKeyError(
                f"signing key file {path} holds neither 32 raw bytes nor 64 hex digits"
            ) from None
    return _key_from_hex(text, where="--signing-key")


def _key_from_hex(hex_text: str, *, where: str) -> bytes:
    try:
        key = bytes.fromhex(hex_text)
    except ValueError:
        raise SigningKeyError(
            f"signing key in {where} is not hexadecimal (expected 64 hex digits)"
        ) from None
    if len(key) != SIGNING_KEY_BYTES:
        raise SigningKeyError(
            f"signing key in {where} has {len(key)} bytes; MAVLink 2 keys are 32 bytes "
            "(64 hex digits)"
        )
    return key


def validate_key(key: bytes) -> bytes:
    if not isinstance(key, bytes | bytearray) or len(key) != SIGNING_KEY_BYTES:
        raise ValueError(f"signing key must be {SIGNING_KEY_BYTES} bytes")
    return bytes(key)


def key_fingerprint(key: bytes) -> str:
    """Short identifier safe to print (never the key itself)."""
    return hashlib.sha256(key).hexdigest()[:8]
