"""Coupled rigid-body dynamics of the quadrotor and its pendulum, as a numba kernel.

Bodies: the vehicle (6 DOF, diagonal inertia J in B) and a uniform rod of mass m_p whose
centre of mass sits L from a spherical joint; the joint (pivot) is fixed in B at
d = (0, 0, h) from the vehicle's centre of mass. The rod has inertia I_p = m_p L²/3 about
its centre of mass perpendicular to itself and none about its axis (Eq. 1).

The pendulum's state is the unit vector n (pivot -> centre of mass, in W) and its angular
velocity w ⊥ n (in W): no singularity anywhere, (r, s, ζ) = L n. The joint force F (vehicle
on pendulum) is solved every derivative evaluation from the 3x3 SPD system

    (I/m_p + M_v⁻¹ + (L²/I_p)(I - n nᵀ)) F = a_pivot,free - g - F_d/m_p
                                              - (L/I_p) n × τ_d + L w × (w × n)

where M_v⁻¹ = I/m + R diag(h²/J_yy, h²/J_xx, 0) Rᵀ is the vehicle's inverse effective mass
at the pivot, a_pivot,free the pivot's acceleration without the joint force, and F_d, τ_d
the disturbance force on the pendulum and its torque about the centre of mass. -F and
d × (-F) act back on the vehicle (switchable: the paper's Assumption 3 drops them).

State vector (NX = 23): p(3) v(3) q_wxyz(4) ω_B(3) n(3) w(3) rotor speeds rpm(4).

Modes: *landed* (vehicle held at rest on z = 0, pivot fixed), *hold* (the pendulum is
held upright in W by a stand: it translates with the pivot, n = Z_W, w = 0).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

import vehicle_sim._jit_cache  # noqa: F401  (before any cached @njit)
from vehicle_sim._tuples import _load_params

# --- state layout --------------------------------------------------------------------
NX = 23
X_POS, X_VEL, X_QUAT, X_OMEGA, X_N, X_W, X_RPM = 0, 3, 6, 10, 13, 16, 19

# --- parameter vector layout (see `pack_params`) ---------------------------------------
P_M, P_JX, P_JY, P_JZ, P_ARM, P_KF, P_KM, P_H = 0, 1, 2, 3, 4, 5, 6, 7
P_TAU, P_NMIN, P_NMAX, P_DRAG, P_MP, P_L, P_G, P_DT = 8, 9, 10, 11, 12, 13, 14, 15
P_REACT, P_GROUND, P_COS_FALL, P_TMAX = 16, 17, 18, 19
P_KATT, P_KRATE, P_KD = 20, 23, 26
# reciprocals, so that the kernel multiplies instead of dividing
P_IM, P_IMP, P_IJX, P_IJY, P_IJZ, P_ITAU, P_IIP = 29, 30, 31, 32, 33, 34, 35
NP = 36

# --- external loads for one derivative evaluation (constant over a step) -----------------
# total vehicle force in W (wind + disturbance), the disturbance part alone and its point
# of application in B (for its torque), pendulum force in W and its point in the
# pendulum's frame (origin at its centre of mass, Z along the rod), rotor speed commands.
E_FV, E_FVD, E_PB, E_FP, E_PP, E_CMD = 0, 3, 6, 9, 12, 15
NE = 19


_JIT = {"cache": True, "error_model": "numpy"}


@njit(inline="always", **_JIT)
def _rot(q0, q1, q2, q3):
    return (
        1.0 - 2.0 * (q2 * q2 + q3 * q3),
        2.0 * (q1 * q2 - q0 * q3),
        2.0 * (q1 * q3 + q0 * q2),
        2.0 * (q1 * q2 + q0 * q3),
        1.0 - 2.0 * (q1 * q1 + q3 * q3),
        2.0 * (q2 * q3 - q0 * q1),
        2.0 * (q1 * q3 - q0 * q2),
        2.0 * (q2 * q3 + q0 * q1),
        1.0 - 2.0 * (q1 * q1 + q2 * q2),
    )


@njit(inline="always", **_JIT)
def pendulum_point_arm(nx, ny, nz, px, py, pz):
    """World vector from the rod's centre of mass to a point given in the pendulum frame.

    The pendulum frame is the shortest-arc rotation of W taking Z_W onto n (no spin);
    hanging straight down it is a half turn about X.
    """
    down = 1.0 + nz < 1e-9
    ic = 1.0 / (1.0 if down else 1.0 + nz)
    ax = (1.0 - nx * nx * ic) * px - nx * ny * ic * py + nx * pz
    ay = -nx * ny * ic * px + (1.0 - ny * ny * ic) * py + ny * pz
    az = -nx * px - ny * py + nz * pz
    if down:
        return px, -py, -pz
    return ax, ay, az


@njit(inline="always", **_JIT)
def deriv(x, P, e, landed, hold):
    """(dx/dt as a 23-tuple, joint force on the pendulum (W) as a 3-tuple).

    x: state tuple; e: loads tuple (layout E_*); landed, hold: 0.0 or 1.0.
    """
    m = P[P_M]
    L = P[P_L]
    g = P[P_G]
    h = P[P_H]
    jx = P[P_JX]
    jy = P[P_JY]
    jz = P[P_JZ]
    im = P[P_IM]
    imp = P[P_IMP]
    ijx = P[P_IJX]
    ijy = P[P_IJY]
    ijz = P[P_IJZ]
    iip = P[P_IIP]
    free = 1.0 - landed
    swing = 1.0 - hold
    react = P[P_REACT] * free

    vx, vy, vz = x[3], x[4], x[5]
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    nx, ny, nz = x[13], x[14], x[15]
    ox, oy, oz = x[16], x[17], x[18]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rot(q0, q1, q2, q3)

    itau = P[P_ITAU]
    u1 = x[19] * x[19]
    u2 = x[20] * x[20]
    u3 = x[21] * x[21]
    u4 = x[22] * x[22]
    kf = P[P_KF]
    thrust = kf * (u1 + u2 + u3 + u4)
    lkf = P[P_ARM] * kf
    tbx = lkf * (u2 - u4)
    tby = lkf * (u3 - u1)
    tbz = P[P_KM] * (u1 - u2 + u3 - u4)

    # vehicle disturbance torque: point_b × (Rᵀ F)
    fdx, fdy, fdz = e[E_FVD], e[E_FVD + 1], e[E_FVD + 2]
    fbx = r00 * fdx + r10 * fdy + r20 * fdz
    fby = r01 * fdx + r11 * fdy + r21 * fdz
    fbz = r02 * fdx + r12 * fdy + r22 * fdz
    pbx, pby, pbz = e[E_PB], e[E_PB + 1], e[E_PB + 2]
    tbx += pby * fbz - pbz * fby
    tby += pbz * fbx - pbx * fbz
    tbz += pbx * fby - pby * fbx

    drag = P[P_DRAG]
    fvx = r02 * thrust + e[E_FV] - drag * vx
    fvy = r12 * thrust + e[E_FV + 1] - drag * vy
    fvz = r22 * thrust + e[E_FV + 2] - drag * vz - m * g

    # free angular acceleration (body): J⁻¹ (τ - ω × Jω)
    hx, hy, hz = jx * wx, jy * wy, jz * wz
    a0x = (tbx - (wy * hz - wz * hy)) * ijx
    a0y = (tby - (wz * hx - wx * hz)) * ijy
    a0z = (tbz - (wx * hy - wy * hx)) * ijz

    # pivot acceleration without the joint force: a + R (α0 × d + ω × (ω × d)), d = (0,0,h);
    # zero when the vehicle rests on the ground
    cx = wy * h
    cy = -wx * h
    bx = a0y * h - wz * cy
    by = -a0x * h + wz * cx
    bz = wx * cy - wy * cx
    apx = free * (fvx * im + r00 * bx + r01 * by + r02 * bz)
    apy = free * (fvy * im + r10 * bx + r11 * by + r12 * bz)
    apz = free * (fvz * im + r20 * bx + r21 * by + r22 * bz)

    # pendulum disturbance torque about its centre of mass, ⊥ n (no inertia about the axis)
    fpx, fpy, fpz = e[E_FP], e[E_FP + 1], e[E_FP + 2]
    ax_, ay_, az_ = pendulum_point_arm(nx, ny, nz, e[E_PP], e[E_PP + 1], e[E_PP + 2])
    tdx = ay_ * fpz - az_ * fpy
    tdy = az_ * fpx - ax_ * fpz
    tdz = ax_ * fpy - ay_ * fpx
    tn = tdx * nx + tdy * ny + tdz * nz
    tdx = swing * (tdx - tn * nx)
    tdy = swing * (tdy - tn * ny)
    tdz = swing * (tdz - tn * nz)
    wn = ox * nx + oy * ny + oz * nz
    ww = ox * ox + oy * oy + oz * oz
    cwx = swing * (ox * wn - nx * ww)  # w × (w × n)
    cwy = swing * (oy * wn - ny * ww)
    cwz = swing * (oz * wn - nz * ww)

    li = L * iip
    ntx = ny * tdz - nz * tdy
    nty = nz * tdx - nx * tdz
    ntz = nx * tdy - ny * tdx
    bx = apx - fpx * imp - li * ntx + L * cwx
    by = apy - fpy * imp - li * nty + L * cwy
    bz = apz + g - fpz * imp - li * ntz + L * cwz

    # (I/m_p + M_v⁻¹ + (L²/I_p)(I - n nᵀ)) F = b;  M_v⁻¹ = I/m + R diag(h²/Jyy, h²/Jxx, 0) Rᵀ
    kk = swing * L * L * iip
    ex = react * h * h * ijy
    ey = react * h * h * ijx
    d0 = imp + react * im
    m00 = d0 + kk * (1.0 - nx * nx) + ex * r00 * r00 + ey * r01 * r01
    m11 = d0 + kk * (1.0 - ny * ny) + ex * r10 * r10 + ey * r11 * r11
    m22 = d0 + kk * (1.0 - nz * nz) + ex * r20 * r20 + ey * r21 * r21
    m01 = -kk * nx * ny + ex * r00 * r10 + ey * r01 * r11
    m02 = -kk * nx * nz + ex * r00 * r20 + ey * r01 * r21
    m12 = -kk * ny * nz + ex * r10 * r20 + ey * r11 * r21
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    idet = 1.0 / (m00 * c00 + m01 * c01 + m02 * c02)
    Fx = (c00 * bx + c01 * by + c02 * bz) * idet
    Fy = (c01 * bx + c11 * by + c12 * bz) * idet
    Fz = (c02 * bx + c12 * by + c22 * bz) * idet

    # vehicle: -F at the pivot
    ivm = free * im
    Fbx = r00 * Fx + r10 * Fy + r20 * Fz
    Fby = r01 * Fx + r11 * Fy + r21 * Fz
    ax = (fvx - react * Fx) * ivm
    ay = (fvy - react * Fy) * ivm
    az = (fvz - react * Fz) * ivm
    alx = free * (a0x + react * h * Fby * ijx)
    aly = free * (a0y - react * h * Fbx * ijy)
    alz = free * a0z
    hw = 0.5 * free
    # pendulum: ṅ = w × n, I_p ẇ = (-L n) × F + τ_d
    sw = swing * iip
    return (
        free * vx,
        free * vy,
        free * vz,
        ax,
        ay,
        az,
        hw * (-q1 * wx - q2 * wy - q3 * wz),
        hw * (q0 * wx + q2 * wz - q3 * wy),
        hw * (q0 * wy - q1 * wz + q3 * wx),
        hw * (q0 * wz + q1 * wy - q2 * wx),
        alx,
        aly,
        alz,
        swing * (oy * nz - oz * ny),
        swing * (oz * nx - ox * nz),
        swing * (ox * ny - oy * nx),
        sw * (-L * (ny * Fz - nz * Fy) + tdx),
        sw * (-L * (nz * Fx - nx * Fz) + tdy),
        sw * (-L * (nx * Fy - ny * Fx) + tdz),
        (e[E_CMD] - x[19]) * itau,
        (e[E_CMD + 1] - x[20]) * itau,
        (e[E_CMD + 2] - x[21]) * itau,
        (e[E_CMD + 3] - x[22]) * itau,
    ), (Fx, Fy, Fz)


@njit(**_JIT)
def derivative(x, P, E, landed, hold, xd, out_force):
    """Array wrapper of `deriv`: xd[:] = dx/dt, out_force[:] = joint force on the pendulum."""
    xt = (
        x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11],
        x[12], x[13], x[14], x[15], x[16], x[17], x[18], x[19], x[20], x[21], x[22],
    )  # fmt: skip
    et = (
        E[0], E[1], E[2], E[3], E[4], E[5], E[6], E[7], E[8], E[9], E[10], E[11],
        E[12], E[13], E[14], E[15], E[16], E[17], E[18],
    )  # fmt: skip
    d, f = deriv(xt, _load_params(P), et, 1.0 if landed else 0.0, 1.0 if hold else 0.0)
    for k in range(NX):
        xd[k] = d[k]
    for k in range(3):
        out_force[k] = f[k]


def pack_params(params) -> np.ndarray:  # params: SimParams
    """Flatten a `SimParams` into the kernel's parameter vector."""
    v = params.vehicle
    pe = params.pendulum
    ap = params.autopilot
    P = np.zeros(NP)
    P[P_M] = v.mass_kg
    P[P_JX] = v.Jxx_kg_m2
    P[P_JY] = v.Jyy_kg_m2
    P[P_JZ] = v.Jzz_kg_m2
    P[P_ARM] = v.arm_m
    P[P_KF] = v.kf_N_per_rpm2
    P[P_KM] = v.km_Nm_per_rpm2
    P[P_H] = v.pivot_offset_m
    P[P_TAU] = v.motor_tau_s
    P[P_NMIN] = v.motor_min_rpm
    P[P_NMAX] = params.max_rpm
    P[P_DRAG] = v.drag_N_s_m
    P[P_MP] = pe.mass_kg
    P[P_L] = pe.com_length_m
    P[P_G] = params.g_m_s2
    P[P_DT] = params.dt_s
    P[P_REACT] = 1.0 if params.reaction_enabled else 0.0
    P[P_GROUND] = 1.0 if params.ground_enabled else 0.0
    P[P_COS_FALL] = math.cos(pe.fallen_tilt_rad)
    P[P_TMAX] = params.max_thrust_N
    P[P_KATT : P_KATT + 3] = ap.attitude_gain_1_s
    P[P_KRATE : P_KRATE + 3] = ap.rate_gain_1_s
    P[P_KD : P_KD + 3] = ap.rate_d_gain
    P[P_IM] = 1.0 / v.mass_kg
    P[P_IMP] = 1.0 / pe.mass_kg
    P[P_IJX] = 1.0 / v.Jxx_kg_m2
    P[P_IJY] = 1.0 / v.Jyy_kg_m2
    P[P_IJZ] = 1.0 / v.Jzz_kg_m2
    P[P_ITAU] = 1.0 / v.motor_tau_s
    P[P_IIP] = 1.0 / pe.inertia_com_kg_m2
    return P
