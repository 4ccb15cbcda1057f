"""The simulator's motion-capture stream of itself: `GroundTruth` -> Vicon datagrams.

Two bodies, as a Vicon Tracker would see them: the vehicle ("quad": its centre of mass
and attitude) and the pendulum ("pendulum": its centre of mass, Z along the rod). The
camera runs at 100 Hz of simulated time, with the mocap share of the latency profile
and seeded noise; `motion_capture.emitter` does the sampling and the sending.
"""

from __future__ import annotations

import math
import socket
from collections.abc import Callable

from gcs.core.profiles import NoiseProfile
from gcs.mavlink.endpoint import resolve_udp
from motion_capture.emitter import (
    DEFAULT_RATE_HZ,
    MocapSampler,
    MocapStream,
    ViconEmitter,
    poses_from_truth,
)
from vehicle_sim.link_binding import source_address_for


def _source_bind(dest: str) -> str:
    """Bind the sending socket to the address its route leaves from, not the wildcard."""
    target = resolve_udp(dest)
    ip = source_address_for(target.sockaddr[0], target.sockaddr[1], target.family)
    return f"[{ip}]:0" if target.family == socket.AF_INET6 else f"{ip}:0"


class MocapOut:
    """Vicon stream of a simulated vehicle; every time is simulated time (seconds)."""

    def __init__(
        self,
        dest: str,
        *,
        latency_s: float,
        noise: NoiseProfile,
        seed: int,
        rate_hz: float = DEFAULT_RATE_HZ,
        vehicle_object: str = "quad",
        pendulum_object: str = "pendulum",
    ) -> None:
        self.dest = dest
        self._sampler = MocapSampler(noise, seed=seed)
        self._stream = MocapStream(self._sampler, rate_hz=rate_hz, latency_s=latency_s)
        self._emitter = ViconEmitter(dest, self._stream, bind=_source_bind(dest))
        self._names = (vehicle_object, pendulum_object)

    @property
    def latency_s(self) -> float:
        return self._stream.queue.latency_s

    @latency_s.setter
    def latency_s(self, value: float) -> None:
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"mocap latency must be >= 0, got {value!r}")
        self._stream.queue.latency_s = float(value)

    def set_noise(
        self, pos_sigma_m: float | None = None, rot_sigma_rad: float | None = None
    ) -> None:
        for name, value in (("pos_sigma_m", pos_sigma_m), ("rot_sigma_rad", rot_sigma_rad)):
            if value is None:
                continue
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
            setattr(self._sampler, name, float(value))

    @property
    def noise(self) -> NoiseProfile:
        return NoiseProfile(self._sampler.pos_sigma_m, self._sampler.rot_sigma_rad)

    def next_event_s(self) -> float | None:
        """The next capture or release time (None before the first capture)."""
        return self._stream.next_event_s()

    def tick(self, t_s: float, truth: Callable[[], object]) -> None:
        """Capture a frame if one is due at t_s, then send every frame whose latency passed."""
        vehicle, pendulum = self._names
        self._emitter.tick(lambda: poses_from_truth(truth(), vehicle, pendulum), t_s)

    @property
    def frames_sent(self) -> int:
        return self._emitter.sent

    @property
    def send_errors(self) -> int:
        return self._emitter.send_errors

    @property
    def frames_captured(self) -> int:
        return self._sampler.frames_sampled

    def close(self) -> None:
        self._emitter.close()
