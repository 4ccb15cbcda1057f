"""MAVLink 2 message signing for the simulated vehicle (docs/conventions.md, "Message signing").

With a key, every incoming packet must carry a valid signature: unsigned packets,
packets signed with another key and replayed packets are dropped by pymavlink (they
surface as BAD_DATA) and counted here by message id. Only RADIO_STATUS may arrive
unsigned (what a radio injects); never a command or a set-point.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from gcs.mavlink.signing_key import SIGNING_KEY_BYTES, UNSIGNED_ALLOWED_MSG_IDS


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
    if len(key) != SIGNING_KEY_BYTES:
        raise ValueError(f"signing key must be {SIGNING_KEY_BYTES} bytes, got {len(key)}")
    seen_badsig = [0]

    def allow_unsigned(mav: Any, msg_id: int) -> bool:
        badsig = mav.signing.badsig_count
        signed_but_bad = badsig != seen_badsig[0]
        seen_badsig[0] = badsig
        if msg_id in UNSIGNED_ALLOWED_MSG_IDS and not signed_but_bad:
            return True
        if signed_but_bad:
            counters.bad_signature[msg_id] += 1
        else:
            counters.unsigned[msg_id] += 1
        return False

    conn.setup_signing(
        key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned, link_id=link_id
    )
