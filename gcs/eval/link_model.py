"""The command link of the lockstep loop: set-points at `rate_hz`, delivered after a latency.

The station computes a command on every mocap frame; the link (the paper's 50 Hz Zigbee
pair) carries at most one per period, the newest, and the vehicle applies it
`latency_steps` physics steps after it was sent.
"""

from __future__ import annotations

from collections import deque

from gcs.control.types import AttitudeCommand


class CommandLink:
    def __init__(self, period_steps: int, latency_steps: int) -> None:
        if period_steps < 1 or latency_steps < 0:
            raise ValueError("period_steps must be >= 1 and latency_steps >= 0")
        self.period_steps = period_steps
        self.latency_steps = latency_steps
        self._next_send_step: int | None = None
        self._in_flight: deque[tuple[int, AttitudeCommand]] = deque()
        self.sent = 0

    def offer(self, step: int, cmd: AttitudeCommand) -> bool:
        """Send `cmd` at `step` if the link is free; True when it was sent."""
        nxt = self._next_send_step
        if nxt is not None and step < nxt:
            return False
        # keep the send grid; re-anchor only after a gap longer than one period
        if nxt is None or step - nxt >= self.period_steps:
            nxt = step
        self._next_send_step = nxt + self.period_steps
        self._in_flight.append((step + self.latency_steps, cmd))
        self.sent += 1
        return True

    def next_delivery_step(self) -> int | None:
        return self._in_flight[0][0] if self._in_flight else None

    def deliveries(self, step: int) -> list[AttitudeCommand]:
        out = []
        queue = self._in_flight
        while queue and queue[0][0] <= step:
            out.append(queue.popleft()[1])
        return out
