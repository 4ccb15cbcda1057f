"""Real-time pacing of the 1 kHz simulation against the monotonic clock.

The physics advances in whole steps of `dt_s`. At every pass of the loop the pacer
says how many steps are due so that simulated time catches up with
`speed * (wall time since start)`; the loop runs them in one chunk. Nothing drifts:
the target is recomputed from the start time every pass, never accumulated.

- A pass that starts more than `overrun_lag_s` of wall time behind schedule is an
  *overrun* (counted; the chunk still catches up).
- One pass runs at most `max_pass_s` worth of wall time in steps (so the loop still
  reads its links during a catch-up); the rest stays due for the next passes.
- A backlog larger than `max_catchup_s` of wall time (the process was stopped, the
  machine stalled, or it cannot keep up with `speed`) is not run: it is *slipped*,
  counted, and simulated time then lags wall time by that amount for the rest of the run.

The clock and the sleep function are injected so the pacer itself is tested without
waiting.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

_NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class PacingStats:
    """What the pacer measured so far; lags are wall-clock seconds."""

    steps: int
    sim_s: float
    wall_s: float
    target_s: float
    passes: int
    overruns: int
    max_lag_s: float
    slipped_s: float
    slips: int

    @property
    def error_s(self) -> float:
        """Simulated time minus its target, speed x wall time (negative = behind)."""
        return self.sim_s - self.target_s


class Pacer:
    """Says how many fixed steps are due; sleeps until the next one is."""

    def __init__(
        self,
        dt_s: float = 0.001,
        speed: float = 1.0,
        *,
        overrun_lag_s: float = 0.002,
        max_catchup_s: float = 1.0,
        max_pass_s: float = 0.02,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        if not (speed > 0.0 and speed <= 1000.0):
            raise ValueError(f"speed must be in (0, 1000], got {speed!r}")
        self.dt_s = dt_s
        self.speed = speed
        self._overrun_lag_s = overrun_lag_s
        self._max_catchup_s = max_catchup_s
        self._max_pass_steps = max(1, int(max_pass_s * _NS_PER_S / (dt_s * _NS_PER_S / speed)))
        self._clock_ns = clock_ns
        self._sleep = sleep
        # Wall nanoseconds per simulated step.
        self._step_wall_ns = dt_s * _NS_PER_S / speed
        self._t0_ns: int | None = None
        self._steps = 0
        self._slipped_steps = 0
        self._slips = 0
        self._passes = 0
        self._overruns = 0
        self._max_lag_s = 0.0

    def start(self) -> None:
        self._t0_ns = self._clock_ns()

    @property
    def started(self) -> bool:
        return self._t0_ns is not None

    @property
    def steps(self) -> int:
        """Steps run so far (simulated time = steps * dt_s)."""
        return self._steps

    @property
    def sim_s(self) -> float:
        return self._steps * self.dt_s

    def _target_steps(self, now_ns: int) -> int:
        assert self._t0_ns is not None
        return int((now_ns - self._t0_ns) / self._step_wall_ns)

    def due_steps(self) -> int:
        """Steps to run now to catch up (0 if ahead); counts lag, overruns and slips.

        The caller must run exactly this many steps and report them with `advance`.
        """
        if self._t0_ns is None:
            self.start()
        now_ns = self._clock_ns()
        self._passes += 1
        due = self._target_steps(now_ns) - self._slipped_steps - self._steps
        if due <= 0:
            return 0
        # Lag of this pass: how long ago (wall) the oldest due step was due.
        lag_s = (due - 1) * self._step_wall_ns / _NS_PER_S
        self._max_lag_s = max(self._max_lag_s, lag_s)
        if lag_s > self._overrun_lag_s:
            self._overruns += 1
        max_due = max(1, int(self._max_catchup_s * _NS_PER_S / self._step_wall_ns))
        if due > max_due:
            self._slipped_steps += due - max_due
            self._slips += 1
            due = max_due
        return min(due, self._max_pass_steps)

    def advance(self, n_steps: int) -> None:
        self._steps += n_steps

    def sleep_until_next_step(self, max_sleep_s: float = 0.01) -> None:
        """Sleep until the next step is due (at most `max_sleep_s`)."""
        if self._t0_ns is None:
            self.start()
        assert self._t0_ns is not None
        next_ns = self._t0_ns + (self._steps + self._slipped_steps + 1) * self._step_wall_ns
        wait_s = (next_ns - self._clock_ns()) / _NS_PER_S
        if wait_s > 0.0:
            self._sleep(min(wait_s, max_sleep_s))

    def stats(self) -> PacingStats:
        now_ns = self._clock_ns()
        wall_s = 0.0 if self._t0_ns is None else (now_ns - self._t0_ns) / _NS_PER_S
        return PacingStats(
            steps=self._steps,
            sim_s=self.sim_s,
            wall_s=wall_s,
            target_s=wall_s * self.speed,
            passes=self._passes,
            overruns=self._overruns,
            max_lag_s=self._max_lag_s,
            slipped_s=self._slipped_steps * self.dt_s,
            slips=self._slips,
        )
