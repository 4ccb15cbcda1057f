"""How the station's control thread is scheduled: its real-time priority.

`take_realtime_priority`: SCHED_FIFO for the calling thread, as a lab station would run
its loop (`chrt -f`), without passing it on to the processes it starts (the simulator of
`--sim`) or to the threads that already run (telemetry).
"""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True)
class PriorityChange:
    """What `take_realtime_priority` did: the event to log, and how to undo it."""

    level: str
    text: str
    previous: tuple[int, int] | None = None  # (policy, priority) before, if changed

    def restore(self) -> None:
        """Put the calling thread back on its previous policy (a no-op if unchanged)."""
        if self.previous is not None:
            policy, priority = self.previous
            os.sched_setscheduler(0, policy, os.sched_param(priority))


def take_realtime_priority(priority: int) -> PriorityChange | None:
    """SCHED_FIFO at `priority` for the calling thread only (0: leave it alone).

    Processes started afterwards (the simulator of `--sim`) get the normal scheduler
    (SCHED_RESET_ON_FORK). Returns what to log and how to undo it, or None.
    """
    if priority == 0:
        return None
    try:
        previous = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
        os.sched_setscheduler(0, policy, os.sched_param(priority))
    except (AttributeError, OSError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        return PriorityChange(
            "warn", f"realtime_priority {priority} refused ({reason}): normal scheduling"
        )
    return PriorityChange("info", f"control thread on SCHED_FIFO priority {priority}", previous)
