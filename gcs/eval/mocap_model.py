"""The motion-capture side of the lockstep loop: truth -> Vicon datagram -> decoded frame.

Each camera frame samples both rigid bodies from the simulator's ground truth with the
seeded noise of `motion_capture.emitter.MocapSampler`, goes through the real codec
(`encode` / `decode`, millimetres and Vicon Euler angles) and arrives `latency_steps`
physics steps later, as the decoded frame the station core (`gcs.station.core`) takes.
Time is counted in integer physics steps so that runs are exact and reproducible.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from gcs.core.profiles import NoiseProfile
from motion_capture.emitter import MocapSampler, poses_from_truth
from motion_capture.pendulum import MocapConfig
from motion_capture.vicon_udp import ViconFrame, decode, encode


@dataclass(frozen=True)
class Arrival:
    """A decoded frame, when it arrived and the camera exposure it came from."""

    frame: ViconFrame
    arrived_step: int
    captured_step: int


class MocapModel:
    """Camera frames every `period_steps`, delivered `latency_steps` later."""

    def __init__(
        self,
        config: MocapConfig,
        noise: NoiseProfile,
        *,
        period_steps: int,
        latency_steps: int,
        dt_s: float,
        seed: int,
        drop_prob: float = 0.0,
        occlusion_prob: float = 0.0,
    ) -> None:
        if period_steps < 1 or latency_steps < 0:
            raise ValueError("period_steps must be >= 1 and latency_steps >= 0")
        self.config = config
        self.period_steps = period_steps
        self.latency_steps = latency_steps
        self.dt_s = dt_s
        self.sampler = MocapSampler(noise, drop_prob, occlusion_prob, seed)
        self.next_capture_step = 0
        self._in_flight: deque[tuple[int, int, bytes]] = deque()
        self.frames_lost = 0  # vehicle not in the frame (dropped or occluded)

    def capture(self, step: int, truth: object) -> None:
        """Expose one camera frame of the true poses at `step`."""
        cfg = self.config
        frame = self.sampler.sample(
            poses_from_truth(truth, cfg.vehicle_object, cfg.pendulum_object)
        )
        self.next_capture_step = step + self.period_steps
        if frame is not None:
            self._in_flight.append((step + self.latency_steps, step, encode(frame)))

    def next_arrival_step(self) -> int | None:
        return self._in_flight[0][0] if self._in_flight else None

    def arrivals(self, step: int) -> list[Arrival]:
        """The frames that reach the station at or before `step`."""
        out = []
        queue = self._in_flight
        while queue and queue[0][0] <= step:
            arrive, captured, datagram = queue.popleft()
            frame = decode(datagram)
            if self.config.vehicle_object not in frame.objects:
                self.frames_lost += 1
            out.append(Arrival(frame, arrive, captured))
        return out
