"""Rotations and frame conventions shared by every part of flypend (docs/conventions.md, "Frames").

World W: Z up, X forward, Y left. Body B: X forward, Y left, Z up along the thrust.
Quaternions are (w, x, y, z) numpy arrays, Hamilton convention, and rotate body
vectors into the world: v_W = R(q) v_B.

MAVLink uses local NED and body FRD. With N = X_W, E = -Y_W, D = -Z_W and FRD aligned
to B, every conversion is a conjugation with diag(1, -1, -1); this module is the one
place that does it, on both sides of the link.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

_FLIP = np.array([1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with w >= 0 (q and -q are the same rotation)."""
    q = np.asarray(q, dtype=float)
    n = math.sqrt(float(q @ q))
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot normalise quaternion {q!r}")
    q = q / n
    return -q if q[0] < 0.0 else q


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b (apply b first, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix R with v_W = R v_B for a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    return quat_normalize(np.array(q))


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v_W = R(q) v_B."""
    return quat_to_matrix(q) @ np.asarray(v, dtype=float)


def thrust_axis(q: Sequence[float]) -> tuple[float, float, float]:
    """R(q) e_z, the body Z axis in W, in plain floats (the third column of `quat_to_matrix`)."""
    w, x, y, z = q
    return 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)


def quat_from_axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    h = 0.5 * angle_rad
    return np.concatenate(([math.cos(h)], math.sin(h) * axis))


# --- The paper's attitude: R = Rz(yaw) Ry(pitch) Rx(roll) -------------------------------


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Quaternion of R = Rz(yaw) Ry(pitch) Rx(roll) (the paper's Eq. 12 convention)."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    n = math.hypot(w, x, y, z)  # in floats: the station builds one per command
    if not n > 0.0 or not math.isfinite(n):
        raise ValueError(
            f"cannot make a quaternion of roll, pitch, yaw {roll_rad, pitch_rad, yaw_rad}"
        )
    if w < 0.0:
        n = -n
    return np.array((w / n, x / n, y / n, z / n))


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in radians with R(q) = Rz(yaw) Ry(pitch) Rx(roll)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def tilt_rad(q: np.ndarray) -> float:
    """Angle between the body Z axis and the world Z axis."""
    x, y = q[1], q[2]
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


# --- Vicon Tracker's rotation: R = Rx(a) Ry(b) Rz(c) -------------------------------------


def vicon_xyz_to_matrix(rx_rad: float, ry_rad: float, rz_rad: float) -> np.ndarray:
    """R = Rx(rx) Ry(ry) Rz(rz), Vicon Tracker's Euler XYZ (docs/conventions.md)."""
    ca, sa = math.cos(rx_rad), math.sin(rx_rad)
    cb, sb = math.cos(ry_rad), math.sin(ry_rad)
    cc, sc = math.cos(rz_rad), math.sin(rz_rad)
    return np.array(
        [
            [cb * cc, -cb * sc, sb],
            [ca * sc + sa * sb * cc, ca * cc - sa * sb * sc, -sa * cb],
            [sa * sc - ca * sb * cc, sa * cc + ca * sb * sc, ca * cb],
        ]
    )


def matrix_to_vicon_xyz(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of `vicon_xyz_to_matrix` (ry in [-pi/2, pi/2])."""
    sb = max(-1.0, min(1.0, float(R[0, 2])))
    ry = math.asin(sb)
    if abs(sb) < 1.0 - 1e-12:
        rx = math.atan2(-R[1, 2], R[2, 2])
        rz = math.atan2(-R[0, 1], R[0, 0])
    else:  # gimbal lock: put all of the remaining rotation into rx
        rz = 0.0
        rx = math.atan2(R[2, 1], R[1, 1])
    return rx, ry, rz


# --- World/body <-> MAVLink NED/FRD ------------------------------------------------------


def w_to_ned(v: np.ndarray) -> np.ndarray:
    """Position, velocity or body rate (p, q, r): (x, y, z) -> (x, -y, -z). Self-inverse."""
    return np.asarray(v, dtype=float) * _FLIP


ned_to_w = w_to_ned


def quat_w_to_ned(q: np.ndarray) -> np.ndarray:
    """Body->W quaternion to MAVLink's NED->FRD attitude quaternion: (w, x, -y, -z)."""
    return np.array([q[0], q[1], -q[2], -q[3]], dtype=float)


quat_ned_to_w = quat_w_to_ned


def euler_w_to_ned(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in W/B to MAVLink's NED/FRD: (roll, -pitch, -yaw). Self-inverse."""
    return roll_rad, -pitch_rad, -yaw_rad


euler_ned_to_w = euler_w_to_ned


# --- Mocap axis conventions --------------------------------------------------------------

MOCAP_AXES = ("z-up", "y-up")


def mocap_axes_matrix(axes: str) -> np.ndarray:
    """Matrix M with p_W = M p_mocap (and R_W = M R_mocap M^T) for a mocap axis convention.

    "z-up": Vicon's default, identical to W. "y-up": OptiTrack's default,
    (x, y, z)_Yup -> (x, -z, y)_Zup.
    """
    if axes == "z-up":
        return np.eye(3)
    if axes == "y-up":
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    raise ValueError(f"unknown mocap axes {axes!r}; expected one of {', '.join(MOCAP_AXES)}")
