"""MAVLink 2 message signing on the station's side: the allow-list, the timestamp (the key:
`gcs.mavlink.signing_key`).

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

from gcs.mavlink.signing_key import UNSIGNED_ALLOWED_MSG_IDS

# 2015-01-01T00:00:00Z, the MAVLink signing epoch.
SIGNING_EPOCH_UNIX_S = 1420070400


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
