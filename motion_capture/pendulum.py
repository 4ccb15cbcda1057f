"""From two tracked rigid bodies to what the controller needs: vehicle pose, pivot, (r, s).

Conventions (docs/conventions.md, "Frames"), after the mocap axes are mapped into W:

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

from gcs.core import frames
from motion_capture.vicon_udp import ViconObject, quat_from_vicon_xyz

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


# Rotations of the mocap axes into W as quaternions (w, x, y, z): "y-up" is Rx(+90°).
_AXES_QUAT = {"y-up": (math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0)}


def _quat_mul(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _pose_in_world(
    obj: ViconObject, axes: str
) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """Position (m) and unit quaternion (w >= 0) of a tracked object in W, in plain floats.

    This runs for every frame on the station's command path, where numpy's per-call cost
    on 3- and 4-vectors is most of the time (several times more with cold caches).
    """
    tx, ty, tz = obj.trans_mm
    pos = (tx * 1e-3, ty * 1e-3, tz * 1e-3)
    q = quat_from_vicon_xyz(*obj.rot_rad)
    m = _AXES_QUAT.get(axes)
    if m is not None:
        # p_W = M p, R_W = M R M^T: as quaternions q_W = m q m*
        x, y, z = pos
        pos = (x, -z, y)
        q = _quat_mul(_quat_mul(m, q), (m[0], -m[1], -m[2], -m[3]))
    w, x, y, z = q
    n = math.hypot(w, x, y, z)
    if w < 0.0:
        n = -n
    return pos, (w / n, x / n, y / n, z / n)


def observe(
    frame_objects: Mapping[str, ViconObject], config: MocapConfig
) -> MocapObservation | None:
    """The observation in one frame's objects, or None when the vehicle is not tracked."""
    vehicle = frame_objects.get(config.vehicle_object)
    if vehicle is None:
        return None
    (px, py, pz), quat = _pose_in_world(vehicle, config.axes)
    w, x, y, z = quat
    ox, oy, oz = config.pivot_offset_b_m
    # pivot = pos + R(q) offset, the rows of `frames.quat_to_matrix`
    pivot = (
        px + (1 - 2 * (y * y + z * z)) * ox + 2 * (x * y - w * z) * oy + 2 * (x * z + w * y) * oz,
        py + 2 * (x * y + w * z) * ox + (1 - 2 * (x * x + z * z)) * oy + 2 * (y * z - w * x) * oz,
        pz + 2 * (x * z - w * y) * ox + 2 * (y * z + w * x) * oy + (1 - 2 * (x * x + y * y)) * oz,
    )
    pos_m = np.array((px, py, pz))
    quat_wxyz = np.array(quat)
    pivot_m = np.array(pivot)
    pendulum = frame_objects.get(config.pendulum_object)
    if pendulum is None:
        return MocapObservation(pos_m, quat_wxyz, pivot_m, math.nan, math.nan, pendulum_seen=False)
    (cx, cy, _), (w, x, y, z) = _pose_in_world(pendulum, config.axes)
    if config.pendulum_method == "com":
        r_m, s_m = cx - pivot[0], cy - pivot[1]
    else:  # the rod axis Z_P: the third column of R(q_P)
        r_m = config.com_length_m * (2 * (x * z + w * y))
        s_m = config.com_length_m * (2 * (y * z - w * x))
    return MocapObservation(pos_m, quat_wxyz, pivot_m, r_m, s_m, pendulum_seen=True)
