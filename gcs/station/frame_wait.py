"""Waiting for the next mocap frame, optionally awake (`[station] busy_poll_ms`).

A core that slept through the 10 ms between two frames runs the next frame's code
markedly slower; on a virtual machine one kept spinning in between is almost as slow
(`benchmarks.idle_penalty`). Polling awake for the last few milliseconds helps with part
of that: the datagram is read as it lands, on a core that is not halted. `FrameWait`
sleeps in `select` as usual, or, with a busy-poll window, sleeps until that long before
the next expected frame and then polls without sleeping until a socket is readable, for
at most twice the window: a frame that does not come (lost tracking, a stalled sender)
costs one window of spinning, not more.
"""

from __future__ import annotations

import select
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any


@dataclass
class FrameWait:
    frame_period_s: float
    busy_poll_s: float = 0.0
    clock: Callable[[], float] = time.monotonic
    select_fn: Callable[..., Any] = select.select
    polls: int = field(default=0, init=False)  # how many times it polled without sleeping

    def wait(
        self, fds: Sequence[int], now_s: float, wait_s: float, last_frame_s: float | None
    ) -> bool:
        """Until one of `fds` is readable or `wait_s` has passed; True if one is.

        `last_frame_s` is when the last frame arrived (on `clock`), or None before the first.
        """
        spin_s = self.busy_poll_s
        if spin_s <= 0.0 or last_frame_s is None:
            return bool(self.select_fn(fds, [], [], wait_s)[0])
        deadline = now_s + wait_s
        spin_from = last_frame_s + self.frame_period_s - spin_s
        spin_until = min(deadline, spin_from + 2.0 * spin_s)
        now = now_s
        if now < spin_from:
            if self.select_fn(fds, [], [], min(wait_s, spin_from - now))[0]:
                return True
            now = self.clock()
        while now < spin_until:
            self.polls += 1
            if self.select_fn(fds, [], [], 0.0)[0]:
                return True
            now = self.clock()
        if now < deadline:
            return bool(self.select_fn(fds, [], [], deadline - now)[0])
        return False
