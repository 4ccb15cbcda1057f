"""Host pauses for the lockstep loop: stretches of time in which the station does nothing.

A real-time flight runs on a host that now and then stops a process: a virtual machine
whose vCPU is descheduled, a garbage collection, a laptop's power management. While the
station is paused it reads no frame and writes no set-point, so the vehicle flies on the
last one; when it wakes it reads the newest frame that arrived meanwhile (the receiver
drains the socket) and carries on. A simulator that is paused instead catches up
afterwards with the same stale command, which is the same thing seen from the vehicle.

`HostPauses` is that, seeded: pauses start as a Poisson process of `rate_hz` and last
`min_s` plus an exponential of mean `mean_extra_s`. The defaults are of the order a busy
shared virtual machine shows (a couple of pauses over 15 ms per second, lasting tens of
milliseconds); `python -m benchmarks.host_pauses` measures a machine's own figures, to
replay them here with `flypend-eval --host-pauses HZ`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HostPauses:
    """How often the station's host pauses it, and for how long."""

    rate_hz: float = 1.8
    min_s: float = 0.015
    mean_extra_s: float = 0.025

    def __post_init__(self) -> None:
        for name in ("rate_hz", "min_s", "mean_extra_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"host pauses: {name} must be >= 0, got {value!r}")


class PauseSchedule:
    """The pauses of one run in whole physics steps, drawn lazily from a seeded stream."""

    def __init__(self, pauses: HostPauses, seed: int, dt_s: float) -> None:
        self.pauses = pauses
        self.dt_s = dt_s
        self._rng = np.random.default_rng([seed, 0x9A05E])
        self.count = 0
        self.paused_s = 0.0
        self._start = self._end = 0
        self._draw(0)

    def _draw(self, after_step: int) -> None:
        p = self.pauses
        if p.rate_hz <= 0.0:
            self._start = self._end = math.inf  # type: ignore[assignment]
            return
        gap_s = self._rng.exponential(1.0 / p.rate_hz)
        length_s = p.min_s + (self._rng.exponential(p.mean_extra_s) if p.mean_extra_s else 0.0)
        self._start = after_step + max(1, round(gap_s / self.dt_s))
        self._end = self._start + max(1, round(length_s / self.dt_s))

    def paused(self, step: int) -> bool:
        """True while the station is paused at `step` (a pause is [start, end))."""
        while step >= self._end:
            self.count += 1
            self.paused_s += (self._end - self._start) * self.dt_s
            self._draw(self._end)
        return self._start <= step

    @property
    def resume_step(self) -> int | None:
        """The step the current or next pause ends."""
        return None if math.isinf(self._end) else int(self._end)
