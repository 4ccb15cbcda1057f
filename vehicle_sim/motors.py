"""Rotor model and mixer of the paper's Eq. 11 (speeds in rpm).

Motor 1 sits on +X_B, 2 on +Y_B, 3 on -X_B, 4 on -Y_B; F_i = k_f n_i², M_i = k_m n_i²:

    τ_x = l k_f (n2² - n4²),  τ_y = l k_f (n3² - n1²),
    τ_z = k_m (n1² - n2² + n3² - n4²),  T = k_f Σ n_i².

`allocate` is the exact inverse, with a saturation that keeps roll/pitch authority first,
then collective thrust, then yaw.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import vehicle_sim._jit_cache  # noqa: F401  (before any cached @njit)


@njit(cache=True, inline="always", error_model="numpy")
def allocate(tx, ty, tz, thrust, arm, kf, km, n_min, n_max):
    """Motor speeds (rpm, 4-tuple) for body torques (N m) and collective thrust (N)."""
    u_min = n_min * n_min
    u_max = n_max * n_max
    c = thrust / (4.0 * kf)
    dr = tx / (2.0 * arm * kf)
    dp = ty / (2.0 * arm * kf)
    dy = tz / (4.0 * km)
    # exact inverse of Eq. 11, used whenever it is within the speed limits
    e1 = c - dp + dy
    e2 = c + dr - dy
    e3 = c + dp + dy
    e4 = c - dr - dy
    exact = (min(e1, e2, e3, e4) >= u_min) & (max(e1, e2, e3, e4) <= u_max)
    # otherwise: roll/pitch first (scaled to fit), then the collective, then yaw
    spread = 2.0 * max(abs(dr), abs(dp))
    span = u_max - u_min
    s = span / spread if spread > span else 1.0
    dr *= s
    dp *= s
    big = max(abs(dr), abs(dp))
    c = min(max(c, u_min + big), u_max - big)
    dy_max = min(u_max - (c + abs(dp)), (c - abs(dr)) - u_min)
    dy_min = -min(u_max - (c + abs(dr)), (c - abs(dp)) - u_min)
    dy = min(max(dy, dy_min), dy_max)
    u1 = e1 if exact else c - dp + dy
    u2 = e2 if exact else c + dr - dy
    u3 = e3 if exact else c + dp + dy
    u4 = e4 if exact else c - dr - dy
    # abs(): provably non-negative, so LLVM emits a plain sqrt instruction (vectorisable)
    return (
        math.sqrt(abs(min(max(u1, u_min), u_max))),
        math.sqrt(abs(min(max(u2, u_min), u_max))),
        math.sqrt(abs(min(max(u3, u_min), u_max))),
        math.sqrt(abs(min(max(u4, u_min), u_max))),
    )


@njit(cache=True, error_model="numpy")
def _allocate_array(tx, ty, tz, thrust, arm, kf, km, n_min, n_max, out_rpm):
    rpm = allocate(tx, ty, tz, thrust, arm, kf, km, n_min, n_max)
    for k in range(4):
        out_rpm[k] = rpm[k]


def mix(rpm: np.ndarray, arm_m: float, kf: float, km: float) -> tuple[np.ndarray, float]:
    """Eq. 11 forward: (body torque (3,) in N m, collective thrust in N) from rpm (4,)."""
    u = np.asarray(rpm, dtype=float) ** 2
    torque = np.array(
        [arm_m * kf * (u[1] - u[3]), arm_m * kf * (u[2] - u[0]), km * (u[0] - u[1] + u[2] - u[3])]
    )
    return torque, float(kf * u.sum())


def mixer_matrix(arm_m: float, kf: float, km: float) -> np.ndarray:
    """The 4x4 matrix of Eq. 11 mapping n² to (τ_x, τ_y, τ_z, T)."""
    lk = arm_m * kf
    return np.array(
        [[0.0, lk, 0.0, -lk], [-lk, 0.0, lk, 0.0], [km, -km, km, -km], [kf, kf, kf, kf]]
    )


def inverse_mix(
    torque_Nm: np.ndarray,
    thrust_N: float,
    arm_m: float,
    kf: float,
    km: float,
    n_min_rpm: float = 0.0,
    n_max_rpm: float = math.inf,
) -> np.ndarray:
    """Motor speeds (rpm) for the requested torques and thrust (saturating as `allocate`)."""
    out = np.zeros(4)
    n_max = n_max_rpm if math.isfinite(n_max_rpm) else 1e12
    _allocate_array(
        float(torque_Nm[0]),
        float(torque_Nm[1]),
        float(torque_Nm[2]),
        float(thrust_N),
        arm_m,
        kf,
        km,
        n_min_rpm,
        n_max,
        out,
    )
    return out
