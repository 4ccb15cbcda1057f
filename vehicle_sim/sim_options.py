"""What `flypend-sim` can be told (CLI flags and `--config` keys), checked once."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gcs.core.knock import Knock
from gcs.core.profiles import LatencyProfile, NoiseProfile, parse_latency

DEFAULT_MAVLINK = ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550")
DEFAULT_MOCAP_OUT = "127.0.0.1:51001"
STARTS = ("hover", "ground")
AUTOPILOTS = ("px4", "ardupilot")
# The paper's profile: 0.5 mm and 0.2° per axis; --noise-mm scales both together.
PAPER_NOISE = NoiseProfile()
PAPER_NOISE_MM = PAPER_NOISE.pos_sigma_m * 1000.0


@dataclass(frozen=True)
class SimOptions:
    """Everything `flypend-sim` can be told (CLI flags and `--config` keys)."""

    mavlink: tuple[str, ...] = DEFAULT_MAVLINK
    mocap_out: str | None = DEFAULT_MOCAP_OUT
    start: str = "hover"
    autopilot: str = "px4"
    latency: LatencyProfile = field(default_factory=lambda: parse_latency("paper"))
    noise_mm: float = PAPER_NOISE_MM
    seed: int = 0
    knocks: tuple[Knock, ...] = ()
    signing_key: bytes | None = None
    speed: float = 1.0
    # Missed physics run after a host pause, at most (wall ms); the rest is slipped.
    max_catchup_ms: float = 1000.0
    # Take messages only from this MAVLink system id (its station); None: from any.
    station_sysid: int | None = None

    def __post_init__(self) -> None:
        if self.start not in STARTS:
            raise ValueError(f"start must be one of {', '.join(STARTS)}, got {self.start!r}")
        if self.autopilot not in AUTOPILOTS:
            raise ValueError(
                f"autopilot must be one of {', '.join(AUTOPILOTS)}, got {self.autopilot!r}"
            )
        if not (math.isfinite(self.noise_mm) and 0.0 <= self.noise_mm <= 100.0):
            raise ValueError(f"noise must be 0..100 mm, got {self.noise_mm!r}")
        if not (math.isfinite(self.speed) and 0.01 <= self.speed <= 100.0):
            raise ValueError(f"speed must be 0.01..100, got {self.speed!r}")
        if not (math.isfinite(self.max_catchup_ms) and 1.0 <= self.max_catchup_ms <= 10_000.0):
            raise ValueError(f"max_catchup_ms must be 1..10000, got {self.max_catchup_ms!r}")
        if self.station_sysid is not None and (
            isinstance(self.station_sysid, bool)
            or not isinstance(self.station_sysid, int)
            or not 1 <= self.station_sysid <= 255
        ):
            raise ValueError(f"station_sysid must be an integer 1-255, got {self.station_sysid!r}")

    @property
    def noise(self) -> NoiseProfile:
        scale = self.noise_mm / PAPER_NOISE_MM
        return NoiseProfile(PAPER_NOISE.pos_sigma_m * scale, PAPER_NOISE.rot_sigma_rad * scale)
