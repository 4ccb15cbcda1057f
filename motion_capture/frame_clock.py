"""When each mocap frame was taken, on the receiver's clock, from its frame number.

A tracker numbers its camera frames at a fixed rate, so frame n was taken n periods after
frame 0. Its datagram arrives a delay later that never drops below a floor (the
tracker's processing and the network) but often rises above it: jitter, a sender that
stalls and then catches up in a burst, a receiver that reads late. Stamped with arrival
times, a burst of frames 10 ms apart looks like frames 2 ms apart, and every estimator
that differentiates by time stamps sees a jump. `FrameClock` stamps frame n at
`offset + n * period` instead:

- **offset** follows the lower envelope of `arrival - n * period`. A frame that arrives
  before its stamp pulls the offset down to it at once; late frames let it creep up by
  at most `creep` seconds per second, so a 300 ms stall moves the clock by well under a
  millisecond while a small rate error or clock drift is still followed. A stamp is
  never later than its frame's arrival.
- **period** starts at the nominal rate and is refitted to the lower envelope (the
  lower convex hull) of the earliest-arriving frame of each `bucket_s` of arrivals over
  the last `fit_buckets` of them, which late buckets do not tilt. A tracker that
  streams at another rate than configured is stamped right after a second or so; if
  that line runs more than 20 ms ahead of the clock, the clock jumps forward to it.
- **restart**: a frame number that goes backwards, repeats, or jumps more than
  `max_gap_s` starts the clock over from that frame's arrival.

Stamps always increase. The class is pure: arrival times come in, nothing is read from
a clock.
"""

from __future__ import annotations

import math
from collections import deque

_U32 = 0xFFFFFFFF
_HALF_RANGE = 1 << 31
_JUMP_S = 0.02


class FrameClock:
    """Frame number + arrival time -> the time the frame was taken (receiver's clock, s)."""

    def __init__(
        self,
        nominal_period_s: float,
        *,
        creep: float = 0.002,
        bucket_s: float = 0.25,
        fit_buckets: int = 16,
        max_gap_s: float = 5.0,
    ) -> None:
        if not (math.isfinite(nominal_period_s) and nominal_period_s > 0.0):
            raise ValueError(f"nominal_period_s must be positive, got {nominal_period_s!r}")
        if fit_buckets < 3:
            raise ValueError(f"fit_buckets must be at least 3, got {fit_buckets!r}")
        self.nominal_period_s = float(nominal_period_s)
        self.creep = float(creep)
        self.bucket_s = float(bucket_s)
        self.max_gap_s = float(max_gap_s)
        self._fit_points: deque[tuple[int, float]] = deque(maxlen=fit_buckets)
        self.restarts = 0
        self._start(0, 0.0)
        self._last_number: int | None = None

    @property
    def period_s(self) -> float:
        """The current estimate of the time between two frames."""
        return self._period_s

    def _start(self, number: int, t_recv_s: float) -> None:
        self._period_s = self.nominal_period_s
        self._count = 0
        self._offset_s = t_recv_s
        self._last_recv_s = t_recv_s
        self._last_number = number
        self._fit_points.clear()
        self._bucket_end_s = t_recv_s + self.bucket_s
        self._bucket_best: tuple[float, int, float] = (t_recv_s, 0, t_recv_s)

    def stamp(self, frame_number: int, t_recv_s: float) -> float:
        """The time frame `frame_number`, received at `t_recv_s`, was taken."""
        last = self._last_number
        if last is None:
            self._start(frame_number, t_recv_s)
            return t_recv_s
        step = (frame_number - last) & _U32
        if step == 0 or step >= _HALF_RANGE or step * self._period_s > self.max_gap_s:
            self.restarts += 1
            self._start(frame_number, t_recv_s)
            return t_recv_s
        self._last_number = frame_number
        self._count += step
        count = self._count
        late_s = t_recv_s - (self._offset_s + count * self._period_s)
        if late_s < 0.0:
            self._offset_s += late_s
        else:
            self._offset_s += min(late_s, self.creep * (t_recv_s - self._last_recv_s))
        self._last_recv_s = t_recv_s
        self._track_envelope(count, t_recv_s)
        return min(self._offset_s + count * self._period_s, t_recv_s)

    def _track_envelope(self, count: int, t_recv_s: float) -> None:
        if t_recv_s >= self._bucket_end_s:
            _, n, t = self._bucket_best
            self._fit_points.append((n, t))
            self._bucket_end_s = t_recv_s + self.bucket_s
            self._bucket_best = (math.inf, count, t_recv_s)
            if len(self._fit_points) >= 3:
                self._refit(count)
        residual = t_recv_s - count * self._period_s
        if residual < self._bucket_best[0]:
            self._bucket_best = (residual, count, t_recv_s)

    def _refit(self, count: int) -> None:
        # The lower convex hull of the buckets' earliest frames; its edge under their
        # mean frame number is the line that every point lies on or above and that
        # leaves the least area under them (the lower-envelope fit), so buckets a
        # stall or a backlog made late lie above it and do not tilt it.
        hull: list[tuple[int, float]] = []
        for n, t in self._fit_points:
            while len(hull) >= 2:
                (n0, t0), (n1, t1) = hull[-2], hull[-1]
                if (n1 - n0) * (t - t0) - (t1 - t0) * (n - n0) > 0.0:
                    break
                hull.pop()
            hull.append((n, t))
        if len(hull) < 2:
            return
        n_mean = sum(n for n, _ in self._fit_points) / len(self._fit_points)
        k = 0
        while k < len(hull) - 2 and hull[k + 1][0] < n_mean:
            k += 1
        (n0, t0), (n1, t1) = hull[k], hull[k + 1]
        period = (t1 - t0) / (n1 - n0)
        if not period > 0.0:
            return
        stamp = self._offset_s + count * self._period_s
        envelope = t0 + (count - n0) * period
        # Keep this frame's stamp, unless the envelope says the clock has fallen far
        # behind (a wrong nominal rate); small lags are left to the creep.
        if envelope - stamp > _JUMP_S:
            stamp = envelope
        self._period_s = period
        self._offset_s = stamp - count * period
