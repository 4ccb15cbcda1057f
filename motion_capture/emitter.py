"""A simulated Vicon Tracker: poses in, object-stream datagrams out.

The pure core, reusable in lockstep with explicit times:

- `MocapSampler` turns named poses into one `ViconFrame` per camera frame with seeded
  position and rotation noise, dropped frames and occluded objects (left out of the
  frame, as Tracker does). The frame number advances on every camera frame, dropped or
  not, so a drop shows as a gap.
- `LatencyQueue` holds items until `t + latency_s`.
- `MocapStream` = sampler + camera rate + latency queue: `capture(t_s, poses)` when
  `due(t_s)`, `release(t_s)` gives the frames whose latency has passed.

The thin shell `ViconEmitter` sends the released frames over UDP (IPv4 or IPv6).
"""

from __future__ import annotations

import math
import socket
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from gcs.core import frames
from gcs.mavlink.endpoint import resolve_udp
from motion_capture.vicon_udp import DEFAULT_PORT, ViconFrame, encode, object_from_pose

Pose = tuple[Sequence[float], Sequence[float]]  # (pos_m, quat_wxyz) in W
T = TypeVar("T")
DEFAULT_RATE_HZ = 100.0


class PoseNoise(Protocol):
    """Per-axis one-sigma noise (`gcs.core.profiles.NoiseProfile` has this shape)."""

    pos_sigma_m: float
    rot_sigma_rad: float


@dataclass(frozen=True)
class MocapNoise:
    """Per-axis one-sigma noise for `MocapSampler` (off by default)."""

    pos_sigma_m: float = 0.0
    rot_sigma_rad: float = 0.0


def poses_from_truth(
    truth: Any, vehicle_object: str = "quad", pendulum_object: str = "pendulum"
) -> dict[str, Pose]:
    """The two bodies Tracker would see in a `vehicle_sim` `GroundTruth`.

    The pendulum body's origin is its centre of mass and its Z axis the rod from pivot to
    tip, which is what both `MocapConfig.pendulum_method`s expect.
    """
    return {
        vehicle_object: (truth.pos_m, truth.quat_wxyz),
        pendulum_object: (truth.pendulum_com_m, truth.pendulum_quat_wxyz),
    }


class MocapSampler:
    """Seeded camera frames from poses. Pure: the same seed and poses give the same frames.

    Every call draws the same random numbers whatever the probabilities, so changing
    `drop_prob` or `occlusion_prob` leaves the noise of the kept objects unchanged.
    """

    def __init__(
        self,
        noise: PoseNoise | None = None,
        drop_prob: float = 0.0,
        occlusion_prob: float = 0.0,
        seed: int = 0,
        first_frame_number: int = 0,
    ) -> None:
        pos_sigma = 0.0 if noise is None else float(noise.pos_sigma_m)
        rot_sigma = 0.0 if noise is None else float(noise.rot_sigma_rad)
        for name, value in (("pos_sigma_m", pos_sigma), ("rot_sigma_rad", rot_sigma)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        for name, value in (("drop_prob", drop_prob), ("occlusion_prob", occlusion_prob)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in 0..1, got {value!r}")
        self.pos_sigma_m = pos_sigma
        self.rot_sigma_rad = rot_sigma
        self.drop_prob = float(drop_prob)
        self.occlusion_prob = float(occlusion_prob)
        self._rng = np.random.default_rng(seed)
        self.next_frame_number = first_frame_number & 0xFFFFFFFF
        self.frames_sampled = 0
        self.frames_dropped = 0
        self.objects_occluded = 0

    def sample(self, poses: Mapping[str, Pose]) -> ViconFrame | None:
        """One camera frame of `poses`, or None when the whole frame is dropped."""
        number = self.next_frame_number
        self.next_frame_number = (number + 1) & 0xFFFFFFFF
        self.frames_sampled += 1
        n = len(poses)
        rng = self._rng
        drop_u = rng.random()
        occl_u = rng.random(n)
        noise = rng.standard_normal((n, 6))
        if drop_u < self.drop_prob:
            self.frames_dropped += 1
            return None
        objects = {}
        for k, (name, (pos_m, quat_wxyz)) in enumerate(poses.items()):
            if occl_u[k] < self.occlusion_prob:
                self.objects_occluded += 1
                continue
            pos = np.asarray(pos_m, dtype=float)
            q = np.asarray(quat_wxyz, dtype=float)
            if self.pos_sigma_m > 0.0:
                pos = pos + self.pos_sigma_m * noise[k, :3]
            if self.rot_sigma_rad > 0.0:
                dtheta = self.rot_sigma_rad * noise[k, 3:]
                angle = float(np.linalg.norm(dtheta))
                if angle > 0.0:
                    q = frames.quat_mul(q, frames.quat_from_axis_angle(dtheta, angle))
            objects[name] = object_from_pose(name, pos, q)
        return ViconFrame(number, objects)


class LatencyQueue(Generic[T]):
    """Items released `latency_s` after they were pushed (first in, first out)."""

    def __init__(self, latency_s: float = 0.0) -> None:
        if not (math.isfinite(latency_s) and latency_s >= 0.0):
            raise ValueError(f"latency_s must be >= 0, got {latency_s!r}")
        self.latency_s = float(latency_s)
        self._items: deque[tuple[float, T]] = deque()

    def push(self, t_s: float, item: T) -> None:
        self._items.append((t_s + self.latency_s, item))

    def pop_ready(self, now_s: float) -> list[T]:
        items = self._items
        out = []
        while items and items[0][0] <= now_s:
            out.append(items.popleft()[1])
        return out

    def next_release_s(self) -> float | None:
        return self._items[0][0] if self._items else None

    def __len__(self) -> int:
        return len(self._items)


class MocapStream:
    """Camera frames at `rate_hz`, each delivered `latency_s` after its exposure. Pure."""

    def __init__(
        self,
        sampler: MocapSampler | None = None,
        rate_hz: float = DEFAULT_RATE_HZ,
        latency_s: float = 0.0,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be positive, got {rate_hz!r}")
        self.sampler = sampler if sampler is not None else MocapSampler()
        self.period_s = 1.0 / rate_hz
        self.queue: LatencyQueue[ViconFrame] = LatencyQueue(latency_s)
        self._t0_s: float | None = None
        self._captured = 0

    def next_capture_s(self) -> float | None:
        """When the next camera frame is due (None before the first capture)."""
        if self._t0_s is None:
            return None
        return self._t0_s + self._captured * self.period_s

    def due(self, t_s: float) -> bool:
        nxt = self.next_capture_s()
        # a nanosecond of slack so that t = k * period in floating point still counts
        return nxt is None or t_s >= nxt - 1e-9

    def capture(self, t_s: float, poses: Mapping[str, Pose]) -> ViconFrame | None:
        """Expose one camera frame at t_s and queue it; None when the frame was dropped."""
        nxt = self.next_capture_s()
        if nxt is None or t_s - nxt >= self.period_s:  # first frame, or fell behind: re-anchor
            self._t0_s, self._captured = t_s, 0
        self._captured += 1
        frame = self.sampler.sample(poses)
        if frame is not None:
            self.queue.push(t_s, frame)
        return frame

    def release(self, t_s: float) -> list[ViconFrame]:
        return self.queue.pop_ready(t_s)

    def next_event_s(self) -> float | None:
        times = [t for t in (self.next_capture_s(), self.queue.next_release_s()) if t is not None]
        return min(times) if times else None


class ViconEmitter:
    """Sends a `MocapStream` as Vicon datagrams over UDP to `dest` (`HOST:PORT`, `[V6]:PORT`).

    Call `tick(get_poses)` often (the simulator does it every physics step): it captures
    a frame when one is due and sends every frame whose latency has passed, so the added
    latency is exact to within the tick period. `bind` sets the sending address.
    """

    def __init__(
        self,
        dest: str = f"127.0.0.1:{DEFAULT_PORT}",
        stream: MocapStream | None = None,
        *,
        block_size: int | None = 256,
        bind: str | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream = stream if stream is not None else MocapStream()
        self.block_size = block_size
        self._dest = resolve_udp(dest)
        self._clock = clock
        sock = socket.socket(self._dest.family, socket.SOCK_DGRAM)
        try:
            if bind is not None:
                local = resolve_udp(bind, passive=True)
                if local.family != self._dest.family:
                    raise ValueError(f"bind {bind!r} and dest {dest!r} are of different families")
                sock.bind(local.sockaddr)
            sock.setblocking(False)
        except (OSError, ValueError):
            sock.close()
            raise
        self._sock = sock
        self.sent = 0
        self.send_errors = 0

    @property
    def address(self) -> tuple:
        return self._sock.getsockname()

    def send_frame(self, frame: ViconFrame) -> bool:
        """Send one frame now; False (and counted) when the socket refused it."""
        try:
            self._sock.sendto(encode(frame, self.block_size), self._dest.sockaddr)
        except OSError:
            self.send_errors += 1
            return False
        self.sent += 1
        return True

    def flush(self, now_s: float | None = None) -> int:
        """Send every frame whose latency has passed; returns how many."""
        now = self._clock() if now_s is None else now_s
        released = self.stream.release(now)
        for frame in released:
            self.send_frame(frame)
        return len(released)

    def tick(
        self, get_poses: Callable[[], Mapping[str, Pose]], now_s: float | None = None
    ) -> ViconFrame | None:
        """Capture a frame if one is due (returns it), then send what is ready."""
        now = self._clock() if now_s is None else now_s
        frame = None
        if self.stream.due(now):
            frame = self.stream.capture(now, get_poses())
        self.flush(now)
        return frame

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> ViconEmitter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
