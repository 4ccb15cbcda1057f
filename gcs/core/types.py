"""The values that cross the boundary of the control laws (`docs/ARCHITECTURE.md`).

All in the controller's world frame W (Z up, X forward, Y left), SI units.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from gcs.core.reference import Preview


def _vec3(value: object, name: str) -> np.ndarray:
    if type(value) is np.ndarray and value.shape == (3,) and value.dtype == np.float64:
        return value  # the usual case, once per frame and field: skip the conversions
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got shape {arr.shape}")
    return arr


@dataclass(frozen=True)
class Measurement:
    """One motion-capture sample as the station sees it.

    `t_s` is the station time stamp the loops are scheduled by; `r_m`, `s_m` are the
    pendulum's centre of mass relative to the pivot in W (NaN or `pendulum_valid=False`
    when the pendulum was not seen).
    """

    t_s: float
    pos_m: np.ndarray
    quat_wxyz: np.ndarray
    r_m: float
    s_m: float
    pendulum_valid: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_m", _vec3(self.pos_m, "pos_m"))
        q = self.quat_wxyz
        if not (type(q) is np.ndarray and q.shape == (4,) and q.dtype == np.float64):
            q = np.asarray(q, dtype=float).reshape(-1)
            if q.shape != (4,):
                raise ValueError(f"quat_wxyz must have 4 components, got shape {q.shape}")
            object.__setattr__(self, "quat_wxyz", q)


@dataclass(frozen=True)
class AttitudeCommand:
    """What the onboard attitude loop is asked to track (W/B frame).

    `thrust_norm` is the normalised collective thrust along Z_B already divided by
    cos(roll)·cos(pitch) (PX4, the bundled simulator); `thrust_norm_level` is the same
    command before that division (ArduPilot with GUID_OPTIONS bit 3 applies its own boost).
    """

    t_s: float
    quat_wxyz: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    thrust_norm: float
    thrust_norm_level: float


@dataclass(frozen=True)
class RefSample:
    """Reference position and its first two time derivatives in W.

    `preview` (`gcs.core.reference.Preview`): the reference's past and future around this
    sample, when it is known in advance (a mission); None for set-points.
    """

    pos_m: np.ndarray
    vel_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acc_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    preview: Preview | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos_m", _vec3(self.pos_m, "pos_m"))
        object.__setattr__(self, "vel_m_s", _vec3(self.vel_m_s, "vel_m_s"))
        object.__setattr__(self, "acc_m_s2", _vec3(self.acc_m_s2, "acc_m_s2"))

    def axis(self, k: int) -> tuple[float, float, float]:
        """(position, velocity, acceleration) along axis k (0 = X, 1 = Y, 2 = Z) as floats."""
        return float(self.pos_m[k]), float(self.vel_m_s[k]), float(self.acc_m_s2[k])
