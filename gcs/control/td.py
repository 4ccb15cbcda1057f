"""Han's tracking differentiator (Eq. 24-25) and the latency prediction of Eq. 26.

The TD tracks a measured signal y with a second-order system whose acceleration is
bounded by r0 (time-optimal "bang-bang" synthesis `fhan`), giving a filtered value ỹ and
its derivative dỹ/dt without differentiating the noise. Eq. 26 then extrapolates over the
estimated latency τ̂: ŷ = ỹ + τ̂·dỹ/dt.
"""

from __future__ import annotations

import math


def _sign(v: float) -> float:
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


def fhan(x1: float, x2: float, r0: float, h0: float) -> float:
    """Han's discrete time-optimal synthesis function (Eq. 25).

    Drives (x1, x2) to the origin with |acceleration| <= r0 in the fewest steps of h0.
    """
    d = r0 * h0
    d0 = h0 * d
    y = x1 + h0 * x2
    if abs(y) > d0:
        a0 = math.sqrt(d * d + 8.0 * r0 * abs(y))
        a = x2 + 0.5 * (a0 - d) * _sign(y)
    else:
        a = x2 + y / h0
    if abs(a) > d:
        return -r0 * _sign(a)
    return -r0 * a / d


class TrackingDifferentiator:
    """Eq. 24: ỹ ← ỹ + h dỹ, dỹ ← dỹ + h fhan(ỹ - y, dỹ, r0, h0).

    `r0` (units of y per s²) bounds the tracked acceleration, `h0` (s) is the filtering
    horizon (h0 >= h; larger filters more), `period_s` the nominal step h.
    """

    def __init__(self, r0: float, h0_s: float, period_s: float) -> None:
        if not (r0 > 0.0 and h0_s > 0.0 and period_s > 0.0):
            raise ValueError("r0, h0_s and period_s must be positive")
        self.r0 = float(r0)
        self.h0_s = float(h0_s)
        self.period_s = float(period_s)
        self.value = 0.0
        self.rate = 0.0

    def reset(self, y: float, y_dot: float = 0.0) -> None:
        self.value, self.rate = float(y), float(y_dot)

    def update(self, y: float, dt_s: float | None = None) -> tuple[float, float]:
        """Track the new sample `y`; returns (ỹ, dỹ/dt)."""
        h = self.period_s if dt_s is None else dt_s
        fh = fhan(self.value - y, self.rate, self.r0, self.h0_s)
        self.value += h * self.rate
        self.rate += h * fh
        return self.value, self.rate

    def predict(self, horizon_s: float) -> float:
        """Eq. 26: ŷ = ỹ + τ̂ dỹ/dt."""
        return self.value + horizon_s * self.rate
