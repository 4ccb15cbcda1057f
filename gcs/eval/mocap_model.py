"""The motion-capture side of the lockstep loop: truth -> Vicon datagram -> Measurement.

Each camera frame samples both rigid bodies from the simulator's ground truth with the
seeded noise of `motion_capture.emitter.MocapSampler`, goes through the real codec
(`encode` / `decode`, millimetres and Vicon Euler angles) and arrives `latency_steps`
physics steps later, where `motion_capture.pendulum.observe` turns it into what the
controller sees. Time is counted in integer physics steps so that runs are exact and
reproducible; the measurement is stamped with its arrival time, as the station does.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from gcs.control.types import Measurement
from gcs.core.profiles import NoiseProfile
from motion_capture.emitter import MocapSampler, poses_from_truth
from motion_capture.pendulum import MocapConfig, observe
from motion_capture.vicon_udp import decode, encode


@dataclass(frozen=True)
class Arrival:
    """A measurement and the camera exposure it came from (for frame-age telemetry)."""

    measurement: Measurement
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
        """The measurements that reach the station at or before `step`."""
        out = []
        queue = self._in_flight
        while queue and queue[0][0] <= step:
            arrive, captured, datagram = queue.popleft()
            obs = observe(decode(datagram).objects, self.config)
            if obs is None:
                self.frames_lost += 1
                continue
            meas = Measurement(
                arrive * self.dt_s,
                obs.pos_m,
                obs.quat_wxyz,
                obs.r_m,
                obs.s_m,
                pendulum_valid=obs.pendulum_seen,
            )
            out.append(Arrival(meas, captured))
        return out
