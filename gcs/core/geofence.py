"""The geofence: the box in W the vehicle must stay inside while airborne.

One box for both sides: the station's supervisor lands when the vehicle leaves it
(`[station.geofence]`), and the evaluator counts a run as not balanced, and stops it,
when the vehicle leaves it or comes down to the floor (`LOWEST_FLIGHT_Z_M`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# Below this height (m) the vehicle has come down to the floor: a lockstep run that goes
# there is over, inside the fence or not. The station has no such floor: it lands there.
LOWEST_FLIGHT_Z_M = 0.1


def _interval(name: str, bounds: Sequence[float]) -> tuple[float, float]:
    low, high = (float(v) for v in bounds)
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise ValueError(f"{name} must be [low, high] with low < high, got {list(bounds)!r}")
    return (low, high)


@dataclass(frozen=True)
class Geofence:
    """Box in W (metres) the vehicle must stay inside while airborne; leaving it lands."""

    x_m: tuple[float, float] = (-3.0, 3.0)
    y_m: tuple[float, float] = (-3.0, 3.0)
    z_max_m: float = 3.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "x_m", _interval("geofence.x_m", self.x_m))
        object.__setattr__(self, "y_m", _interval("geofence.y_m", self.y_m))
        if not (math.isfinite(self.z_max_m) and self.z_max_m > 0.0):
            raise ValueError(f"geofence.z_max_m must be a positive number, got {self.z_max_m!r}")

    def contains(self, pos_m: Sequence[float], *, z_min_m: float = -math.inf) -> bool:
        """Inside the walls, under the ceiling and not below `z_min_m` (NaN: outside)."""
        x, y, z = (float(v) for v in pos_m[:3])
        return (
            self.x_m[0] <= x <= self.x_m[1]
            and self.y_m[0] <= y <= self.y_m[1]
            and z_min_m <= z <= self.z_max_m
        )

    def contains_rows(self, pos_m: np.ndarray, *, z_min_m: float = -math.inf) -> np.ndarray:
        """`contains` of every row of an (n, 3) array of positions."""
        x, y, z = pos_m[:, 0], pos_m[:, 1], pos_m[:, 2]
        return (
            (self.x_m[0] <= x)
            & (x <= self.x_m[1])
            & (self.y_m[0] <= y)
            & (y <= self.y_m[1])
            & (z_min_m <= z)
            & (z <= self.z_max_m)
        )
