"""MAVLink 2 message signing for the simulated vehicle (docs/conventions.md, "Message signing").

With a key, every incoming packet must carry a valid signature: unsigned packets,
packets signed with another key and replayed packets are dropped by pymavlink (they
surface as BAD_DATA) and counted here by message id. Only RADIO_STATUS may arrive
unsigned (what a radio injects); never a command or a set-point.
"""

from __future__ import annotations

import hashlib
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

KEY_BYTES = 32
# Message ids allowed without a signature when signing is on.
_UNSIGNED_ALLOWED = frozenset({109})  # RADIO_STATUS
_HEX_KEY = re.compile(r"^[0-9a-fA-F]{64}$")


class SigningKeyError(ValueError):
    """A `--signing-key` that is neither 64 hex digits nor a readable @FILE."""


def parse_signing_key(text: str) -> bytes:
    """`HEX` (64 hex digits) or `@FILE` (a file holding the hex text or 32 raw bytes).

    A passphrase is not accepted: a key must be exactly 32 bytes, like PX4's.
    """
    text = text.strip()
    if text.startswith("@"):
        path = Path(text[1:])
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise SigningKeyError(
                f"cannot read signing key file {str(path)!r}: {exc.strerror}"
            ) from None
        stripped = data.strip()
        if _HEX_KEY.match(stripped.decode("ascii", errors="replace")):
            return bytes.fromhex(stripped.decode("ascii"))
        if len(data) == KEY_BYTES:
            return data
        raise SigningKeyError(
            f"signing key file {str(path)!r} must hold 64 hex digits or 32 raw bytes"
        )
    if not _HEX_KEY.match(text):
        raise SigningKeyError("signing key must be 64 hex digits (32 bytes) or @FILE")
    return bytes.fromhex(text)


def key_fingerprint(key: bytes) -> str:
    """Short identifier safe to print (never the key itself)."""
    return hashlib.sha256(key).hexdigest()[:8]


@dataclass
class SigningCounters:
    """Packets dropped by signature checks, by cause and message id."""

    unsigned: Counter[int] = field(default_factory=Counter)
    bad_signature: Counter[int] = field(default_factory=Counter)

    def rejected(self, msg_ids: frozenset[int] | None = None) -> int:
        if msg_ids is None:
            return sum(self.unsigned.values()) + sum(self.bad_signature.values())
        return sum(self.unsigned[i] + self.bad_signature[i] for i in msg_ids)


def enable_signing(conn: Any, key: bytes, counters: SigningCounters, link_id: int) -> None:
    """Sign everything `conn` sends and reject and count what arrives unsigned or bad.

    pymavlink asks `allow_unsigned_callback` about every packet whose signature is
    missing or fails (wrong key, replayed timestamp); it has just incremented
    `badsig_count` for the signed ones, which tells the two causes apart.
    """
    if len(key) != KEY_BYTES:
        raise ValueError(f"signing key must be {KEY_BYTES} bytes, got {len(key)}")
    seen_badsig = [0]

    def allow_unsigned(mav: Any, msg_id: int) -> bool:
        badsig = mav.signing.badsig_count
        signed_but_bad = badsig != seen_badsig[0]
        seen_badsig[0] = badsig
        if msg_id in _UNSIGNED_ALLOWED and not signed_but_bad:
            return True
        if signed_but_bad:
            counters.bad_signature[msg_id] += 1
        else:
            counters.unsigned[msg_id] += 1
        return False

    conn.setup_signing(
        key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned, link_id=link_id
    )
