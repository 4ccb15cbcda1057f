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
import math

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
        ts, ws = self._t, self._w
        i = bisect.bisect_right(ts, t0_s)
        w = ws[i - 1] if i > 0 else self._initial
        t = t0_s
        total = 0.0
        n = len(ts)
        while i < n and ts[i] < t1_s:  # the walk of `segments`, without the list
            total += (ts[i] - t) * w
            t, w = ts[i], ws[i]
            i += 1
        total += (t1_s - t) * w
        return total / (t1_s - t0_s)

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


def predict(
    history: InputHistory,
    t0_s: float,
    t1_s: float,
    y: float,
    v: float,
    f: float,
    a: float,
    offset: float = 0.0,
    tau_s: float = 0.0,
) -> tuple[float, float]:
    """`propagate` over `history.segments(t0_s, t1_s)`, with `offset`·exp(-s/τ) added to
    the inputs (its mean over each segment, s from t0_s) when both are non-zero.

    The same arithmetic in the same order as building those lists and walking them, so
    the result is bit for bit the same; this is the station's hot path (every loop,
    every sample), where the lists and the calls per segment cost more than the model.
    """
    if t1_s <= t0_s:
        return y, v
    ts, ws = history._t, history._w
    i = bisect.bisect_right(ts, t0_s)
    w = ws[i - 1] if i > 0 else history._initial
    n = len(ts)
    t = t0_s
    y0 = y
    decay = offset != 0.0 and tau_s > 0.0
    s = 0.0
    exp_s = 1.0  # exp(-s / tau) at s = 0
    if a != 0.0:
        k = math.sqrt(a)
    while True:
        last = not (i < n and ts[i] < t1_s)
        dt = (t1_s if last else ts[i]) - t
        w_seg = w
        if decay:
            if dt <= 0.0:
                w_seg = None
            else:
                exp_next = math.exp(-(s + dt) / tau_s)
                w_seg = w + offset * tau_s * (exp_s - exp_next) / dt
                s += dt
                exp_s = exp_next
        if w_seg is not None:
            c = f + w_seg - a * y0
            if a == 0.0:
                y, v = y + v * dt + 0.5 * c * dt * dt, v + c * dt
            else:
                y_eq = -c / a
                e = y - y_eq
                kt = k * dt
                ch, sh = math.cosh(kt), math.sinh(kt)
                y, v = y_eq + e * ch + v * sh / k, e * k * sh + v * ch
        if last:
            return y, v
        t, w = ts[i], ws[i]
        i += 1
