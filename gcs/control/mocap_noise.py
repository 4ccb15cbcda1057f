"""The motion-capture noise on the pendulum's (r, s), measured in flight.

The third difference y[k] - 3 y[k-1] + 3 y[k-2] - y[k-3] of evenly spaced samples
cancels any quadratic motion and leaves white measurement noise of one sigma σ with a
variance of 20 σ². A vehicle's jerk contributes jerk · dt³: 50 m/s³ at 100 Hz is 0.05 mm,
far below the noise, so the mean square of the third differences measures σ. A knock is
an impulse, a few samples of large differences; each is clipped to a few sigmas of the
running estimate before it is averaged, so a knock barely moves it.
"""

from __future__ import annotations

import math
from collections import deque

_VARIANCE_GAIN = 20.0  # 1 + 9 + 9 + 1
_CLIP_SIGMAS = 3.0
_SPACING_TOLERANCE = 0.25


class MocapNoise:
    """A running estimate of the per-axis noise sigma (m) of (r, s).

    It reports `prior_m` until `warmup` differences have arrived, then their plain mean
    square; from there each new difference moves the mean square with a time constant
    of `window_s`. Samples whose spacing differs from the previous one by more than a
    quarter restart the difference chain (a lost frame would otherwise turn velocity
    into a difference).
    """

    def __init__(self, prior_m: float, window_s: float = 5.0, warmup: int = 50) -> None:
        self.prior_m = prior_m
        self.window_s = window_s
        self.warmup = warmup
        self._mean_square = 0.0
        self._count = 0
        self._recent: deque[tuple[float, float, float]] = deque(maxlen=4)  # (t_s, r_m, s_m)

    @property
    def sigma_m(self) -> float:
        if self._count < self.warmup:
            return self.prior_m
        return math.sqrt(self._mean_square / _VARIANCE_GAIN)

    def update(self, t_s: float, r_m: float, s_m: float) -> float:
        """Add one sample; returns the estimate (m)."""
        recent = self._recent
        if recent:
            dt = t_s - recent[-1][0]
            if dt <= 0.0:
                return self.sigma_m
            if len(recent) >= 2:
                last = recent[-1][0] - recent[-2][0]
                if abs(dt - last) > _SPACING_TOLERANCE * last:
                    recent.clear()
        recent.append((t_s, r_m, s_m))
        if len(recent) < 4:
            return self.sigma_m
        warm = self._count >= self.warmup
        alpha = min(1.0, dt / self.window_s) if warm else 0.0
        clip = _CLIP_SIGMAS * _CLIP_SIGMAS * self._mean_square if warm else math.inf
        for axis in (1, 2):
            y0, y1, y2, y3 = (sample[axis] for sample in recent)
            d3 = y3 - 3.0 * y2 + 3.0 * y1 - y0
            self._count += 1
            a = alpha if warm else 1.0 / self._count
            self._mean_square += a * (min(d3 * d3, clip) - self._mean_square)
        return self.sigma_m
