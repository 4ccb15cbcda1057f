"""When each mocap frame was taken, from its frame number: the tracker's own clock.

A tracker numbers its camera frames at a fixed rate, so frame n was taken n periods after
frame 0, whenever its datagram arrives. The delay to arrival never drops below a floor
(the tracker's processing and the network) but often rises above it: jitter, a sender
that stalls and then catches up in a burst, a receiver that reads late. Stamped with
arrival times, a burst of frames 10 ms apart looks like frames 2 ms apart, and every
estimator that differentiates by time stamps sees a jump. `FrameClock` stamps frame n at
`offset + n * period` instead:

- **period** is the tracker's nominal one (`[station] mocap_rate_hz`): a tracker's
  camera clock keeps its rate to a few parts per million.
- **offset** is the lower envelope of `arrival - n * period`, so the earliest-arriving
  frame is stamped with its arrival and no stamp is ever later than its frame's
  arrival. Late frames never move it. A sender whose clock stops now and then (the
  bundled simulator slipping the time its host paused it) keeps its own time base:
  the stamps follow the sender, and `lag_s` (arrival minus stamp of the newest frame)
  grows by what it slipped.
- **restart**: a frame number that goes backwards, repeats, or jumps more than
  `max_gap_s` starts the clock over from that frame's arrival.
- **measured_period_s**: the median arrival time per frame over the last 256 frames,
  which pauses and bursts do not move, to catch a `mocap_rate_hz` that is not the
  tracker's rate.

Stamps always increase. The class is pure: arrival times come in, nothing reads a clock.
"""

from __future__ import annotations

import math
import statistics
from collections import deque

_U32 = 0xFFFFFFFF
_HALF_RANGE = 1 << 31


class FrameClock:
    """Frame number + arrival time -> the time the frame was taken (receiver's clock, s)."""

    def __init__(self, nominal_period_s: float, *, max_gap_s: float = 5.0) -> None:
        if not (math.isfinite(nominal_period_s) and nominal_period_s > 0.0):
            raise ValueError(f"nominal_period_s must be positive, got {nominal_period_s!r}")
        self.period_s = float(nominal_period_s)
        self.max_gap_s = float(max_gap_s)
        self.restarts = 0
        self.lag_s = 0.0
        self._last_number: int | None = None
        self._count = 0
        self._offset_s = 0.0
        self._last_recv_s = 0.0
        self._steps_s: deque[float] = deque(maxlen=256)

    def _start(self, number: int, t_recv_s: float) -> float:
        self._last_number = number
        self._count = 0
        self._offset_s = self._last_recv_s = t_recv_s
        self._steps_s.clear()
        self.lag_s = 0.0
        return t_recv_s

    def stamp(self, frame_number: int, t_recv_s: float) -> float:
        """The time frame `frame_number`, received at `t_recv_s`, was taken."""
        last = self._last_number
        if last is None:
            return self._start(frame_number, t_recv_s)
        step = (frame_number - last) & _U32
        if step == 0 or step >= _HALF_RANGE or step * self.period_s > self.max_gap_s:
            self.restarts += 1
            return self._start(frame_number, t_recv_s)
        self._last_number = frame_number
        self._count += step
        self._steps_s.append((t_recv_s - self._last_recv_s) / step)
        self._last_recv_s = t_recv_s
        stamp = self._offset_s + self._count * self.period_s
        if stamp > t_recv_s:
            self._offset_s -= stamp - t_recv_s
            stamp = t_recv_s
        self.lag_s = t_recv_s - stamp
        return stamp

    def would_restart(self, frame_number: int) -> bool:
        """Would this frame number start the clock over (back, repeated, or a jump)?"""
        last = self._last_number
        if last is None:
            return False
        step = (frame_number - last) & _U32
        return step == 0 or step >= _HALF_RANGE or step * self.period_s > self.max_gap_s

    def peek(self, frame_number: int, t_recv_s: float) -> float:
        """The stamp `stamp` would give, without taking the frame into the clock: a frame
        that may be refused (`gcs.station.mocap_gate`) must not move the clock first."""
        last = self._last_number
        if last is None:
            return t_recv_s
        step = (frame_number - last) & _U32
        if step == 0 or step >= _HALF_RANGE or step * self.period_s > self.max_gap_s:
            return t_recv_s
        return min(self._offset_s + (self._count + step) * self.period_s, t_recv_s)

    @property
    def last_number(self) -> int | None:
        return self._last_number

    @property
    def measured_period_s(self) -> float | None:
        """Median arrival time per frame over the last 256 frames; None before 32."""
        if len(self._steps_s) < 32:
            return None
        return statistics.median(self._steps_s)
