"""The numba kernel's derivative against an independent numpy Newton-Euler formulation.

The kernel eliminates the unknowns by hand into a 3x3 system for the joint force; here the
full 12x12 system for [a_vehicle (W), α_vehicle (B), ẇ_pendulum (W), F_joint (W)] is written
term by term from the free-body diagrams and solved with numpy.
"""

import numpy as np
import pytest

from gcs.core.frames import quat_mul, quat_normalize, quat_to_matrix
from vehicle_sim.dynamics import (
    E_CMD,
    E_FP,
    E_FV,
    E_FVD,
    E_PB,
    E_PP,
    NE,
    NX,
    derivative,
    pack_params,
)
from vehicle_sim.params import SimParams, VehicleParams
from vehicle_sim.vehicle import pendulum_frame_matrix


def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def reference_derivative(p: SimParams, x, wind_N, fv_N, point_b, fp_N, point_p, cmd_rpm):
    v = p.vehicle
    m, mp, L, g = v.mass_kg, p.pendulum.mass_kg, p.pendulum.com_length_m, p.g_m_s2
    J = np.diag([v.Jxx_kg_m2, v.Jyy_kg_m2, v.Jzz_kg_m2])
    Ip = p.pendulum.inertia_com_kg_m2
    d = np.array([0.0, 0.0, v.pivot_offset_m])
    gvec = np.array([0.0, 0.0, -g])
    vel, q, om, n, w, rpm = x[3:6], x[6:10], x[10:13], x[13:16], x[16:19], x[19:23]
    R = quat_to_matrix(q)

    u = rpm**2
    l, kf, km = v.arm_m, v.kf_N_per_rpm2, v.km_Nm_per_rpm2
    thrust = kf * u.sum()
    tau = np.array(
        [l * kf * (u[1] - u[3]), l * kf * (u[2] - u[0]), km * (u[0] - u[1] + u[2] - u[3])]
    )
    tau = tau + np.cross(point_b, R.T @ fv_N)
    f_ext = m * gvec + R @ [0.0, 0.0, thrust] + wind_N + fv_N - v.drag_N_s_m * vel
    arm_p = pendulum_frame_matrix(n) @ point_p
    tau_p = np.cross(arm_p, fp_N)
    tau_p = tau_p - (tau_p @ n) * n

    c = 1.0 if p.reaction_enabled else 0.0
    A = np.zeros((12, 12))
    b = np.zeros(12)
    I3 = np.eye(3)
    # vehicle, Newton (W): m a = f_ext - c F
    A[0:3, 0:3] = m * I3
    A[0:3, 9:12] = c * I3
    b[0:3] = f_ext
    # vehicle, Euler (B): J α = τ - ω × Jω + c d × (-Rᵀ F)
    A[3:6, 3:6] = J
    A[3:6, 9:12] = c * skew(d) @ R.T
    b[3:6] = tau - np.cross(om, J @ om)
    # pendulum, Euler about its centre of mass (W): I_p ẇ = (-L n) × F + τ_p
    A[6:9, 6:9] = Ip * I3
    A[6:9, 9:12] = L * skew(n)
    b[6:9] = tau_p
    # pendulum, Newton (W): m_p c̈ = m_p g + F + F_p with
    # c̈ = a + R(α × d + ω × (ω × d)) + L(ẇ × n + w × (w × n))
    A[9:12, 0:3] = mp * I3
    A[9:12, 3:6] = -mp * R @ skew(d)
    A[9:12, 6:9] = -mp * L * skew(n)
    A[9:12, 9:12] = -I3
    b[9:12] = (
        mp * gvec
        + fp_N
        - mp * R @ np.cross(om, np.cross(om, d))
        - mp * L * np.cross(w, np.cross(w, n))
    )
    z = np.linalg.solve(A, b)
    xd = np.zeros(NX)
    xd[0:3] = vel
    xd[3:6] = z[0:3]
    xd[6:10] = 0.5 * quat_mul(q, np.concatenate(([0.0], om)))
    xd[10:13] = z[3:6]
    xd[13:16] = np.cross(w, n)
    xd[16:19] = z[6:9]
    xd[19:23] = (cmd_rpm - rpm) / v.motor_tau_s
    return xd, z[9:12]


def random_case(rng):
    x = np.zeros(NX)
    x[0:3] = rng.uniform(-2, 2, 3)
    x[3:6] = rng.uniform(-3, 3, 3)
    x[6:10] = quat_normalize(rng.normal(size=4))
    x[10:13] = rng.uniform(-6, 6, 3)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    w = rng.uniform(-5, 5, 3)
    x[13:16] = n
    x[16:19] = w - (w @ n) * n
    x[19:23] = rng.uniform(2000, 6200, 4)
    loads = {
        "wind_N": rng.uniform(-1, 1, 3),
        "fv_N": rng.uniform(-2, 2, 3),
        "point_b": rng.uniform(-0.2, 0.2, 3),
        "fp_N": rng.uniform(-2, 2, 3),
        "point_p": rng.uniform(-0.4, 0.4, 3),
        "cmd_rpm": rng.uniform(0, 6250, 4),
    }
    return x, loads


@pytest.mark.parametrize("reaction", [True, False])
def test_kernel_derivative_matches_the_newton_euler_reference(reaction):
    p = SimParams(vehicle=VehicleParams(drag_N_s_m=0.07), reaction_enabled=reaction)
    P = pack_params(p)
    rng = np.random.default_rng(11)
    for _ in range(300):
        x, ld = random_case(rng)
        E = np.zeros(NE)
        E[E_FV : E_FV + 3] = ld["wind_N"] + ld["fv_N"]
        E[E_FVD : E_FVD + 3] = ld["fv_N"]
        E[E_PB : E_PB + 3] = ld["point_b"]
        E[E_FP : E_FP + 3] = ld["fp_N"]
        E[E_PP : E_PP + 3] = ld["point_p"]
        E[E_CMD : E_CMD + 4] = ld["cmd_rpm"]
        xd = np.zeros(NX)
        f = np.zeros(3)
        derivative(x, P, E, False, False, xd, f)
        want, f_want = reference_derivative(p, x, **ld)
        for lo, hi in ((3, 6), (10, 13), (13, 16), (16, 19), (19, 23)):
            scale = np.linalg.norm(want[lo:hi]) + 1e-12
            assert np.linalg.norm(xd[lo:hi] - want[lo:hi]) <= 1e-9 * scale, (lo, xd, want)
        np.testing.assert_allclose(xd[6:10], want[6:10], rtol=0, atol=1e-12)
        assert np.linalg.norm(f - f_want) <= 1e-9 * np.linalg.norm(f_want)
