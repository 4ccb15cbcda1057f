"""Onboard attitude controller, run every physics step (1 kHz) like the vehicle's autopilot.

Quaternion attitude error -> body-rate set-point (P, plus optional feed-forward rates)
-> angular-acceleration command (P on the rate error, optional D on the measured rate)
-> torque (J α + ω × Jω) -> `motors.allocate` with collective thrust = thrust_norm · T_max
(PX4 semantics: thrust along Z_B, no tilt compensation).
"""

from __future__ import annotations

from numba import njit

import vehicle_sim._jit_cache  # noqa: F401  (before any cached @njit)
from vehicle_sim.dynamics import (
    P_ARM,
    P_JX,
    P_JY,
    P_JZ,
    P_KATT,
    P_KD,
    P_KF,
    P_KM,
    P_KRATE,
    P_NMAX,
    P_NMIN,
    P_TMAX,
)
from vehicle_sim.motors import allocate

# autopilot set-point layout: q_sp (w, x, y, z), thrust_norm, body-rate feed-forward (3)
A_QSP, A_THRUST, A_RATE_FF = 0, 4, 5
NA = 8


@njit(cache=True, inline="always", error_model="numpy")
def attitude_control(x, P, a, omega_prev):
    """Rotor speed commands (rpm, 4-tuple) for state tuple x and set-point tuple a.

    omega_prev: the body rates of the previous sample (for the optional D term).
    """
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    s0, s1, s2, s3 = a[0], a[1], a[2], a[3]
    # q_err = conj(q) ⊗ q_sp (rotation from the body to the set-point, in B)
    e0 = q0 * s0 + q1 * s1 + q2 * s2 + q3 * s3
    e1 = q0 * s1 - q1 * s0 - q2 * s3 + q3 * s2
    e2 = q0 * s2 + q1 * s3 - q2 * s0 - q3 * s1
    e3 = q0 * s3 - q1 * s2 + q2 * s1 - q3 * s0
    sgn = 2.0 if e0 >= 0.0 else -2.0
    wx, wy, wz = x[10], x[11], x[12]
    rx = P[P_KATT] * sgn * e1 + a[5]
    ry = P[P_KATT + 1] * sgn * e2 + a[6]
    rz = P[P_KATT + 2] * sgn * e3 + a[7]
    jx, jy, jz = P[P_JX], P[P_JY], P[P_JZ]
    ax = P[P_KRATE] * (rx - wx) - P[P_KD] * (wx - omega_prev[0])
    ay = P[P_KRATE + 1] * (ry - wy) - P[P_KD + 1] * (wy - omega_prev[1])
    az = P[P_KRATE + 2] * (rz - wz) - P[P_KD + 2] * (wz - omega_prev[2])
    tx = jx * ax + (wy * jz * wz - wz * jy * wy)
    ty = jy * ay + (wz * jx * wx - wx * jz * wz)
    tz = jz * az + (wx * jy * wy - wy * jx * wx)
    thrust = min(max(a[4], 0.0), 1.0) * P[P_TMAX]
    return allocate(tx, ty, tz, thrust, P[P_ARM], P[P_KF], P[P_KM], P[P_NMIN], P[P_NMAX])
