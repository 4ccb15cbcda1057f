"""From two tracked rigid bodies to what the controller needs: vehicle pose, pivot, (r, s).

Conventions (`specs/frames.md`), after the mocap axes are mapped into W:

- the vehicle body's origin is its centre of mass and its axes are B (X forward, Z up);
- the pivot is `pos + R_B · pivot_offset_b_m` (7 cm up along Z_B by default);
- method "com": the pendulum body's origin is its centre of mass, so
  (r, s) = (p_pendulum - pivot)_xy;
- method "axis": the pendulum body's +Z axis points along the rod from the pivot to the
  tip (the simulator's `pendulum_quat_wxyz` convention), and the centre of mass is
  `com_length_m` along it: (r, s) = com_length_m · (Z_P)_xy. Only the rod direction is
  used, so markers may sit anywhere on the rod.

Axes "z-up" (Vicon) is W itself; "y-up" (OptiTrack's default) maps positions with
p_W = M p and rotations with R_W = M R M^T (`frames.mocap_axes_matrix`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from motion_capture import frames
from motion_capture.vicon_udp import ViconObject

PENDULUM_METHODS = ("com", "axis")


@dataclass(frozen=True)
class MocapConfig:
    """Which objects to use and how to read the pendulum from them."""

    vehicle_object: str = "quad"
    pendulum_object: str = "pendulum"
    pivot_offset_b_m: tuple[float, float, float] = (0.0, 0.0, 0.07)
    pendulum_method: str = "com"
    com_length_m: float = 0.39
    axes: str = "z-up"

    def __post_init__(self) -> None:
        if not self.vehicle_object:
            raise ValueError("vehicle_object must be a non-empty object name")
        if not self.pendulum_object:
            raise ValueError("pendulum_object must be a non-empty object name")
        if self.vehicle_object == self.pendulum_object:
            raise ValueError("vehicle_object and pendulum_object must differ")
        offset = tuple(float(v) for v in self.pivot_offset_b_m)
        if len(offset) != 3 or not all(math.isfinite(v) for v in offset):
            raise ValueError(
                f"pivot_offset_b_m must be 3 finite numbers, got {self.pivot_offset_b_m!r}"
            )
        object.__setattr__(self, "pivot_offset_b_m", offset)
        if self.pendulum_method not in PENDULUM_METHODS:
            expected = ", ".join(PENDULUM_METHODS)
            raise ValueError(
                f"pendulum_method {self.pendulum_method!r}: expected one of {expected}"
            )
        if not (math.isfinite(self.com_length_m) and self.com_length_m > 0.0):
            raise ValueError(f"com_length_m must be positive, got {self.com_length_m!r}")
        if self.axes not in frames.MOCAP_AXES:
            raise ValueError(f"axes {self.axes!r}: expected one of {', '.join(frames.MOCAP_AXES)}")


@dataclass(frozen=True)
class MocapObservation:
    """Vehicle pose, pivot and pendulum offset in W (metres, quaternion body -> W).

    `observe` returns None when the vehicle is not in the frame, so `vehicle_seen` is
    always True here; when the pendulum is not in the frame, `pendulum_seen` is False
    and r_m, s_m are NaN.
    """

    pos_m: np.ndarray
    quat_wxyz: np.ndarray
    pivot_m: np.ndarray
    r_m: float
    s_m: float
    pendulum_seen: bool
    vehicle_seen: bool = True


def _position_in_world(obj: ViconObject, M: np.ndarray | None) -> np.ndarray:
    p = obj.pos_m
    return p if M is None else M @ p


def _rotation_in_world(q_wxyz: np.ndarray, M: np.ndarray | None) -> np.ndarray:
    R = frames.quat_to_matrix(q_wxyz)
    return R if M is None else M @ R @ M.T


def observe(
    frame_objects: Mapping[str, ViconObject], config: MocapConfig
) -> MocapObservation | None:
    """The observation in one frame's objects, or None when the vehicle is not tracked."""
    vehicle = frame_objects.get(config.vehicle_object)
    if vehicle is None:
        return None
    M = None if config.axes == "z-up" else frames.mocap_axes_matrix(config.axes)
    pos_m = _position_in_world(vehicle, M)
    q_b = vehicle.quat_wxyz
    R_b = _rotation_in_world(q_b, M)
    quat = frames.matrix_to_quat(R_b) if M is not None else frames.quat_normalize(q_b)
    pivot_m = pos_m + R_b @ np.asarray(config.pivot_offset_b_m)
    pendulum = frame_objects.get(config.pendulum_object)
    if pendulum is None:
        return MocapObservation(pos_m, quat, pivot_m, math.nan, math.nan, pendulum_seen=False)
    if config.pendulum_method == "com":
        offset = _position_in_world(pendulum, M) - pivot_m
        r_m, s_m = float(offset[0]), float(offset[1])
    else:
        R_p = _rotation_in_world(pendulum.quat_wxyz, M)
        r_m = config.com_length_m * float(R_p[0, 2])
        s_m = config.com_length_m * float(R_p[1, 2])
    return MocapObservation(pos_m, quat, pivot_m, r_m, s_m, pendulum_seen=True)
