"""How the station's control thread is scheduled: its wait for input, its priority.

`wait_for_input` blocks, or spins just before a frame. A CPU that was idle takes tens of
microseconds to run the frame's code at full speed again (a virtual machine's vCPU even
more: on the 2-core development VM, about 70 µs of the 0.39 ms median compute per
frame). With `spin_s` > 0 the loop blocks only until `spin_s` before the next mocap
frame is due and then polls without sleeping until something is readable or the frame
is `spin_s` late, so the CPU is awake when the datagram lands. That costs up to
2 * `spin_s` of CPU time per frame.

`take_realtime_priority`: SCHED_FIFO for the calling thread, as a lab station would run
its loop (`chrt -f`), without passing it on to the processes it starts.
"""

from __future__ import annotations

import os
import select
from collections.abc import Callable, Sequence
from dataclasses import dataclass

SelectFn = Callable[[Sequence[int], float], bool]


def readable(fds: Sequence[int], timeout_s: float) -> bool:
    """True if one of `fds` is readable within `timeout_s` (0 = just look)."""
    return bool(select.select(fds, [], [], timeout_s)[0])


def wait_for_input(
    fds: Sequence[int],
    now_s: float,
    wait_s: float,
    due_s: float | None,
    spin_s: float,
    clock: Callable[[], float],
    wait: SelectFn = readable,
) -> None:
    """Return when one of `fds` is readable or `wait_s` has passed.

    `due_s`: when the next mocap frame is expected (None: no frame yet). Spinning only
    happens within `spin_s` of it; a late frame or a silent stream is waited for
    blocking, so a lost stream never turns into a busy loop.
    """
    if spin_s <= 0.0 or due_s is None or now_s > due_s + spin_s:
        wait(fds, wait_s)
        return
    block_s = min(wait_s, due_s - spin_s - now_s)
    if block_s > 0.0 and wait(fds, block_s):
        return
    deadline_s = min(now_s + wait_s, due_s + spin_s)
    while not wait(fds, 0.0):
        if clock() >= deadline_s:
            return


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
