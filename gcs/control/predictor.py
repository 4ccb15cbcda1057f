"""Smith-style prediction over the loop delay with the commands already sent.

The loop delay τ̂ runs from the camera exposure to the command acting on the vehicle
(mocap transport + station + link + hold + attitude-loop lag). A measurement time-stamped
t shows the plant as it was before the last τ̂ of commands took effect. So:

- the observer is fed, over each sample interval, the input that was *sent* τ̂ earlier
  (`InputHistory.value_at(t - τ̂)`): it then sees a delay-free plant and can use its full
  bandwidth;
- the control law acts on the observer's state run forward over τ̂ with the inputs sent
  in the last τ̂ (`predict`), i.e. on the state at the moment the new command lands.

The forward model of a channel is ÿ = f + a·(y - y₀) + w: the observer's constant
disturbance f, the known destabilising linear term a (3g/4L for the pendulum, 0 for
positions) about the estimate y₀, and the recorded input acceleration w.
"""

from __future__ import annotations

import bisect

from gcs.control.eso import advance


class InputHistory:
    """Input accelerations w sent at time stamps t (zero-order hold between them)."""

    def __init__(self, keep_s: float) -> None:
        self.keep_s = float(keep_s)
        self._t: list[float] = []
        self._w: list[float] = []
        self._initial = 0.0

    def reset(self, w_hold: float = 0.0) -> None:
        self._t.clear()
        self._w.clear()
        self._initial = float(w_hold)

    def record(self, t_s: float, w: float) -> None:
        if self._t and t_s <= self._t[-1]:
            self._t[-1] = max(self._t[-1], t_s)
            self._w[-1] = float(w)
        else:
            self._t.append(float(t_s))
            self._w.append(float(w))
        cut = bisect.bisect_left(self._t, t_s - self.keep_s) - 1
        if cut > 0:
            del self._t[:cut]
            del self._w[:cut]

    def value_at(self, t_s: float) -> float:
        i = bisect.bisect_right(self._t, t_s) - 1
        if i < 0:
            return self._initial
        return self._w[i]

    def mean(self, t0_s: float, t1_s: float) -> float:
        """Time average of w over [t0, t1] (the value at t0 if the interval is empty)."""
        if t1_s <= t0_s:
            return self.value_at(t0_s)
        return sum(dt * w for dt, w in self.segments(t0_s, t1_s)) / (t1_s - t0_s)

    def segments(self, t0_s: float, t1_s: float) -> list[tuple[float, float]]:
        """[(duration_s, w), ...] covering [t0, t1] in order."""
        if t1_s <= t0_s:
            return []
        out = []
        t = t0_s
        i = bisect.bisect_right(self._t, t0_s)
        w = self.value_at(t0_s)
        while i < len(self._t) and self._t[i] < t1_s:
            out.append((self._t[i] - t, w))
            t, w = self._t[i], self._w[i]
            i += 1
        out.append((t1_s - t, w))
        return out


def propagate(
    y: float, v: float, f: float, a: float, segments: list[tuple[float, float]]
) -> tuple[float, float]:
    """Run ÿ = f + a (y - y₀) + w exactly over the (duration, w) segments from (y₀, v)."""
    y0 = y
    for dt, w in segments:
        y, v = advance(y, v, f + w - a * y0, a, dt)
    return y, v
