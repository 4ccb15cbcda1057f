"""Where the mission's knocks go when the vehicle's own link cannot apply them.

The bundled simulator applies MAV_CMD_USER_1 itself. With real firmware in the loop the
firmware ignores it, and the physics (`flypend-sim --hil ... --mavlink URL`) answers it on
a link of its own: `[station] knock_link` (`--knock-link URL`) is the station's end of it,
`udpin:HOST:PORT` or `udpout:HOST:PORT`, e.g. `udpin:127.0.0.1:14600`. The physics heartbeats on
it, so a `udpin` end learns where to send. Knocks are sent once (a late knock is a
different experiment) and their ACK, or its absence, is reported as for the vehicle link.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

from gcs.mavlink.link_endpoint import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from gcs.mavlink.link_records import PendingCommand
from vehicle_sim.mavlink_datagram import DatagramEndpoint

# datagrams read per poll, at most: a flood cannot stall the control loop
MAX_DATAGRAMS_PER_POLL = 32


class KnockLinkError(Exception):
    """The knock link cannot be opened (one line)."""


class KnockLink:
    """COMMAND_LONG out, COMMAND_ACK in, on a UDP link that carries nothing else."""

    def __init__(self, url: str) -> None:
        self.url = url
        try:
            self.endpoint = DatagramEndpoint(url, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
        except (ValueError, OSError) as exc:
            raise KnockLinkError(f"cannot open knock_link {url!r}: {exc}") from None
        self._commands: list[PendingCommand] = []
        self.counters = {"sent": 0, "acked": 0, "timed_out": 0, "bad_data": 0, "ignored": 0}

    @property
    def peer_heard(self) -> bool:
        return self.endpoint.peer is not None

    @property
    def local_address(self) -> tuple[str, int]:
        """Where this end is bound (`udpin:127.0.0.1:0` gets a free port)."""
        return self.endpoint.local_address

    def fileno(self) -> int:
        return self.endpoint.fileno()

    def command_long(
        self, cmd: int, params: Sequence[float] = (), timeout_s: float = 1.0, retries: int = 0
    ) -> PendingCommand:
        """Send once (knocks are never repeated); `poll` times it out."""
        values = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        pending = PendingCommand(command=cmd, params=values, timeout_s=timeout_s, retries=0)
        endpoint = self.endpoint
        if not endpoint.send(endpoint.mav.command_long_encode(0, 0, cmd, 0, *values)):
            # a udpin end knows no peer before its first datagram: nothing to send to
            pending.done = pending.timed_out = True
            self.counters["timed_out"] += 1
            return pending
        self.counters["sent"] += 1
        self._commands.append(pending)
        return pending

    def poll(self, now_s: float | None = None) -> None:
        now_s = time.monotonic() if now_s is None else now_s
        for msg in self.endpoint.receive(MAX_DATAGRAMS_PER_POLL):
            self._take(msg)
        self.counters["bad_data"] = self.endpoint.bad_data
        for pending in list(self._commands):
            if pending.deadline_s is None:
                pending.deadline_s = now_s + pending.timeout_s
            elif now_s >= pending.deadline_s:
                pending.done = pending.timed_out = True
                self.counters["timed_out"] += 1
                self._commands.remove(pending)

    def _take(self, msg: Any) -> None:
        if msg.get_type() != "COMMAND_ACK" or getattr(msg, "target_system", 0) not in (
            0,
            GCS_SYSTEM_ID,
        ):
            self.counters["ignored"] += 1
            return
        pending = next((c for c in self._commands if c.command == msg.command), None)
        if pending is None:
            self.counters["ignored"] += 1
            return
        pending.result = msg.result
        pending.done = True
        self.counters["acked"] += 1
        self._commands.remove(pending)

    def close(self) -> None:
        self.endpoint.close()
