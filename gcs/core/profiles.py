"""Latency and noise profiles and the common start state of docs/conventions.md, "Scenarios".

Shared by `flypend-eval`, `flypend-sim` and `flypend-gcs --sim` so that a name such as
`--latency paper` means the same thing everywhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# The paper's 40 ms split: 10 ms camera-to-station, 30 ms station-to-vehicle.
_PAPER_MOCAP_SHARE = 0.25


@dataclass(frozen=True)
class LatencyProfile:
    """Transport delays: camera exposure -> station (mocap_s), station -> vehicle (link_s)."""

    mocap_s: float
    link_s: float
    name: str = "custom"

    @property
    def total_s(self) -> float:
        return self.mocap_s + self.link_s


LATENCY_PROFILES = {
    "paper": LatencyProfile(0.010, 0.030, "paper"),
    "ideal": LatencyProfile(0.0, 0.0, "ideal"),
}


def parse_latency(text: str) -> LatencyProfile:
    """`paper`, `ideal`, or a total in milliseconds split like the paper's (1 : 3).

    Raises ValueError with a one-line message for anything else.
    """
    key = text.strip().lower()
    if key in LATENCY_PROFILES:
        return LATENCY_PROFILES[key]
    try:
        total_ms = float(key)
    except ValueError:
        raise ValueError(
            f"bad latency {text!r}: expected 'paper', 'ideal' or milliseconds such as 40"
        ) from None
    if not math.isfinite(total_ms) or total_ms < 0.0 or total_ms > 1000.0:
        raise ValueError(f"bad latency {text!r}: milliseconds must be in 0..1000")
    total_s = total_ms / 1000.0
    return LatencyProfile(
        _PAPER_MOCAP_SHARE * total_s, (1 - _PAPER_MOCAP_SHARE) * total_s, f"{total_ms:g}ms"
    )


@dataclass(frozen=True)
class NoiseProfile:
    """Motion-capture noise, per axis, one sigma."""

    pos_sigma_m: float = 0.0005
    rot_sigma_rad: float = math.radians(0.2)


NOISE_PAPER = NoiseProfile()
NOISE_OFF = NoiseProfile(0.0, 0.0)


@dataclass(frozen=True)
class StartState:
    """Hovering start of every scenario: position (m) and pendulum (r, s) offset (m)."""

    pos_m: tuple[float, float, float] = (0.0, 0.0, 0.8)
    r_m: float = 0.020
    s_m: float = -0.015


START_HOVER = StartState()
