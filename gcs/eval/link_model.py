"""The command link of the lockstep loop: encoded set-points delivered after a latency.

The station core (`gcs.station.core`) decides when a set-point goes out (its rate gate);
the link carries the SET_ATTITUDE_TARGET payload bytes, and the vehicle applies each
`latency_steps` physics steps after it was sent.
"""

from __future__ import annotations

from collections import deque


class CommandLink:
    def __init__(self, latency_steps: int) -> None:
        if latency_steps < 0:
            raise ValueError("latency_steps must be >= 0")
        self.latency_steps = latency_steps
        self._in_flight: deque[tuple[int, bytes]] = deque()
        self.sent = 0

    def send(self, step: int, payload: bytes) -> None:
        """`payload` leaves the station at `step`."""
        self._in_flight.append((step + self.latency_steps, payload))
        self.sent += 1

    def next_delivery_step(self) -> int | None:
        return self._in_flight[0][0] if self._in_flight else None

    def deliveries(self, step: int) -> list[bytes]:
        out = []
        queue = self._in_flight
        while queue and queue[0][0] <= step:
            out.append(queue.popleft()[1])
        return out
