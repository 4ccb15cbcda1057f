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

# --- state layout --------------------------------------------------------------------
NX = 23
X_POS, X_VEL, X_QUAT, X_OMEGA, X_N, X_W, X_RPM = 0, 3, 6, 10, 13, 16, 19

# --- parameter vector layout (see `pack_params`) ---------------------------------------
P_M, P_JX, P_JY, P_JZ, P_ARM, P_KF, P_KM, P_H = 0, 1, 2, 3, 4, 5, 6, 7
P_TAU, P_NMIN, P_NMAX, P_DRAG, P_MP, P_L, P_G, P_DT = 8, 9, 10, 11, 12, 13, 14, 15
P_REACT, P_GROUND, P_COS_FALL, P_TMAX = 16, 17, 18, 19
P_KATT, P_KRATE, P_KD = 20, 23, 26
NP = 29

# --- external loads for one derivative evaluation (constant over a step) -----------------
# total vehicle force in W (wind + disturbance), the disturbance part alone and its point
# of application in B (for its torque), pendulum force in W and its point in the
# pendulum's frame (origin at its centre of mass, Z along the rod), rotor speed commands.
E_FV, E_FVD, E_PB, E_FP, E_PP, E_CMD = 0, 3, 6, 9, 12, 15
NE = 19


@njit(cache=True, inline="always")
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


@njit(cache=True)
def pendulum_point_arm(nx, ny, nz, px, py, pz):
    """World vector from the rod's centre of mass to a point given in the pendulum frame.

    The pendulum frame is the shortest-arc rotation of W taking Z_W onto n (no spin).
    """
    c1 = 1.0 + nz
    if c1 < 1e-9:  # hanging straight down: rotate by pi about X
        return px, -py, -pz
    return (
        (1.0 - nx * nx / c1) * px - nx * ny / c1 * py + nx * pz,
        -nx * ny / c1 * px + (1.0 - ny * ny / c1) * py + ny * pz,
        -nx * px - ny * py + nz * pz,
    )


@njit(cache=True)
def derivative(x, P, E, landed, hold, xd, out_force):
    """xd = dx/dt at state x under loads E; out_force[:] = joint force on the pendulum (W)."""
    m = P[P_M]
    mp = P[P_MP]
    L = P[P_L]
    g = P[P_G]
    h = P[P_H]
    jx = P[P_JX]
    jy = P[P_JY]
    jz = P[P_JZ]
    react = P[P_REACT]
    ip = mp * L * L / 3.0

    vx, vy, vz = x[3], x[4], x[5]
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    nx, ny, nz = x[13], x[14], x[15]
    ox, oy, oz = x[16], x[17], x[18]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _rot(q0, q1, q2, q3)

    itau = 1.0 / P[P_TAU]
    for k in range(4):
        xd[19 + k] = (E[E_CMD + k] - x[19 + k]) * itau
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
    fdx, fdy, fdz = E[E_FVD], E[E_FVD + 1], E[E_FVD + 2]
    fbx = r00 * fdx + r10 * fdy + r20 * fdz
    fby = r01 * fdx + r11 * fdy + r21 * fdz
    fbz = r02 * fdx + r12 * fdy + r22 * fdz
    pbx, pby, pbz = E[E_PB], E[E_PB + 1], E[E_PB + 2]
    tbx += pby * fbz - pbz * fby
    tby += pbz * fbx - pbx * fbz
    tbz += pbx * fby - pby * fbx

    drag = P[P_DRAG]
    fvx = r02 * thrust + E[E_FV] - drag * vx
    fvy = r12 * thrust + E[E_FV + 1] - drag * vy
    fvz = r22 * thrust + E[E_FV + 2] - drag * vz - m * g

    # free angular acceleration (body): J⁻¹ (τ - ω × Jω)
    hx, hy, hz = jx * wx, jy * wy, jz * wz
    a0x = (tbx - (wy * hz - wz * hy)) / jx
    a0y = (tby - (wz * hx - wx * hz)) / jy
    a0z = (tbz - (wx * hy - wy * hx)) / jz

    if landed:
        apx = 0.0
        apy = 0.0
        apz = 0.0
    else:
        # pivot acceleration without the joint force: a + R (α0 × d + ω × (ω × d))
        cx = wy * h  # ω × d
        cy = -wx * h
        ccx = wy * 0.0 - wz * cy  # ω × (ω × d), with (ω × d)_z = 0
        ccy = wz * cx - wx * 0.0
        ccz = wx * cy - wy * cx
        bx = a0y * h + ccx
        by = -a0x * h + ccy
        bz = ccz
        apx = fvx / m + r00 * bx + r01 * by + r02 * bz
        apy = fvy / m + r10 * bx + r11 * by + r12 * bz
        apz = fvz / m + r20 * bx + r21 * by + r22 * bz

    fpx, fpy, fpz = E[E_FP], E[E_FP + 1], E[E_FP + 2]
    if hold:
        kk = 0.0
        tdx = 0.0
        tdy = 0.0
        tdz = 0.0
        cwx = 0.0
        cwy = 0.0
        cwz = 0.0
    else:
        kk = L * L / ip
        ax_, ay_, az_ = pendulum_point_arm(nx, ny, nz, E[E_PP], E[E_PP + 1], E[E_PP + 2])
        tdx = ay_ * fpz - az_ * fpy
        tdy = az_ * fpx - ax_ * fpz
        tdz = ax_ * fpy - ay_ * fpx
        # τ_d ⊥ n only: the rod has no inertia about its axis
        tn = tdx * nx + tdy * ny + tdz * nz
        tdx -= tn * nx
        tdy -= tn * ny
        tdz -= tn * nz
        wn = ox * nx + oy * ny + oz * nz
        ww = ox * ox + oy * oy + oz * oz
        cwx = ox * wn - nx * ww  # w × (w × n)
        cwy = oy * wn - ny * ww
        cwz = oz * wn - nz * ww

    # right-hand side
    li = L / ip
    ntx = ny * tdz - nz * tdy
    nty = nz * tdx - nx * tdz
    ntz = nx * tdy - ny * tdx
    bx = apx - fpx / mp - li * ntx + L * cwx
    by = apy - fpy / mp - li * nty + L * cwy
    bz = apz + g - fpz / mp - li * ntz + L * cwz

    # system matrix (symmetric)
    d0 = 1.0 / mp
    m00 = d0 + kk * (1.0 - nx * nx)
    m11 = d0 + kk * (1.0 - ny * ny)
    m22 = d0 + kk * (1.0 - nz * nz)
    m01 = -kk * nx * ny
    m02 = -kk * nx * nz
    m12 = -kk * ny * nz
    if react != 0.0 and not landed:
        # M_v⁻¹ = I/m + R diag(h²/Jyy, h²/Jxx, 0) Rᵀ
        ex = h * h / jy
        ey = h * h / jx
        im = 1.0 / m
        m00 += im + ex * r00 * r00 + ey * r01 * r01
        m11 += im + ex * r10 * r10 + ey * r11 * r11
        m22 += im + ex * r20 * r20 + ey * r21 * r21
        m01 += ex * r00 * r10 + ey * r01 * r11
        m02 += ex * r00 * r20 + ey * r01 * r21
        m12 += ex * r10 * r20 + ey * r11 * r21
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
    out_force[0] = Fx
    out_force[1] = Fy
    out_force[2] = Fz

    # vehicle
    if landed:
        for k in range(13):
            xd[k] = 0.0
    else:
        if react != 0.0:
            fvx -= Fx
            fvy -= Fy
            fvz -= Fz
            # torque d × (-F_B), d = (0, 0, h)
            Fbx = r00 * Fx + r10 * Fy + r20 * Fz
            Fby = r01 * Fx + r11 * Fy + r21 * Fz
            a0x += h * Fby / jx
            a0y -= h * Fbx / jy
        xd[0] = vx
        xd[1] = vy
        xd[2] = vz
        xd[3] = fvx / m
        xd[4] = fvy / m
        xd[5] = fvz / m
        xd[6] = 0.5 * (-q1 * wx - q2 * wy - q3 * wz)
        xd[7] = 0.5 * (q0 * wx + q2 * wz - q3 * wy)
        xd[8] = 0.5 * (q0 * wy - q1 * wz + q3 * wx)
        xd[9] = 0.5 * (q0 * wz + q1 * wy - q2 * wx)
        xd[10] = a0x
        xd[11] = a0y
        xd[12] = a0z

    # pendulum
    if hold:
        for k in range(13, 19):
            xd[k] = 0.0
    else:
        xd[13] = oy * nz - oz * ny
        xd[14] = oz * nx - ox * nz
        xd[15] = ox * ny - oy * nx
        # I_p ẇ = (-L n) × F + τ_d
        xd[16] = (-L * (ny * Fz - nz * Fy) + tdx) / ip
        xd[17] = (-L * (nz * Fx - nx * Fz) + tdy) / ip
        xd[18] = (-L * (nx * Fy - ny * Fx) + tdz) / ip


@njit(cache=True)
def _normalise(x, hold):
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    s = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    x[6] = q0 * s
    x[7] = q1 * s
    x[8] = q2 * s
    x[9] = q3 * s
    if hold:
        x[13] = 0.0
        x[14] = 0.0
        x[15] = 1.0
        x[16] = 0.0
        x[17] = 0.0
        x[18] = 0.0
        return
    nx, ny, nz = x[13], x[14], x[15]
    s = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
    nx *= s
    ny *= s
    nz *= s
    x[13] = nx
    x[14] = ny
    x[15] = nz
    wn = x[16] * nx + x[17] * ny + x[18] * nz
    x[16] -= wn * nx
    x[17] -= wn * ny
    x[18] -= wn * nz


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
    return P
