"""The 1 kHz step: autopilot, disturbances, RK4 of `dynamics.derivative`, ground, fall flag.

One numba call advances any number of independent vehicles by any number of steps, so the
single-vehicle simulator and the batch share every line of physics.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from vehicle_sim.autopilot import NA, attitude_control
from vehicle_sim.dynamics import (
    E_CMD,
    E_FP,
    E_FV,
    E_FVD,
    E_PB,
    E_PP,
    NE,
    NX,
    P_COS_FALL,
    P_DT,
    P_GROUND,
    _normalise,
    derivative,
)

# per-vehicle integer modes
M_LANDED, M_FALLEN, M_HOLD, M_ARMED, M_FROZEN, M_STEP = 0, 1, 2, 3, 4, 5
NM = 6

# per-vehicle disturbances: wind (W), pendulum force (W), its point (pendulum frame),
# its [start, end) time, vehicle force (W), its point (B), its [start, end) time
D_WIND, D_FP, D_PP, D_TP0, D_TP1, D_FV, D_PB, D_TV0, D_TV1 = 0, 3, 6, 9, 10, 11, 14, 17, 18
ND = 19

# per-vehicle outputs/memory: last body rates (autopilot D term), rotor commands,
# joint force on the pendulum (W) at the end of the last step
AUX_OMEGA_PREV, AUX_CMD, AUX_FJOINT = 0, 3, 7
NAUX = 10


@njit(cache=True, inline="always")
def _active_fraction(t0, t1, a, b):
    """Fraction of the step [t0, t1) covered by the interval [a, b)."""
    lo = max(t0, a)
    hi = min(t1, b)
    return max(0.0, hi - lo) / (t1 - t0)


@njit(cache=True)
def run(X, P, A, D, M, AUX, n_steps):
    """Advance every vehicle (rows of X) by n_steps steps of P[P_DT]."""
    dt = P[P_DT]
    n_veh = X.shape[0]
    E = np.zeros(NE)
    k1 = np.zeros(NX)
    k2 = np.zeros(NX)
    k3 = np.zeros(NX)
    k4 = np.zeros(NX)
    xt = np.zeros(NX)
    fj = np.zeros(3)
    cmd = np.zeros(4)
    for i in range(n_veh):
        x = X[i]
        a = A[i]
        d = D[i]
        mo = M[i]
        aux = AUX[i]
        for _ in range(n_steps):
            t0 = mo[M_STEP] * dt
            mo[M_STEP] += 1
            if mo[M_FROZEN]:
                continue
            t1 = t0 + dt
            fr_p = _active_fraction(t0, t1, d[D_TP0], d[D_TP1])
            fr_v = _active_fraction(t0, t1, d[D_TV0], d[D_TV1])
            for k in range(3):
                E[E_FVD + k] = d[D_FV + k] * fr_v
                E[E_FV + k] = d[D_WIND + k] + E[E_FVD + k]
                E[E_PB + k] = d[D_PB + k]
                E[E_FP + k] = d[D_FP + k] * fr_p
                E[E_PP + k] = d[D_PP + k]
            if mo[M_ARMED]:
                attitude_control(x, P, a, aux[AUX_OMEGA_PREV : AUX_OMEGA_PREV + 3], cmd)
            else:
                for k in range(4):
                    cmd[k] = 0.0
            for k in range(4):
                E[E_CMD + k] = cmd[k]
                aux[AUX_CMD + k] = cmd[k]
            landed = mo[M_LANDED] != 0
            hold = mo[M_HOLD] != 0
            if landed:
                # lift off as soon as the free vehicle would accelerate upwards
                derivative(x, P, E, False, hold, k1, fj)
                if k1[5] > 0.0:
                    landed = False
                    mo[M_LANDED] = 0
            derivative(x, P, E, landed, hold, k1, fj)
            for k in range(NX):
                xt[k] = x[k] + 0.5 * dt * k1[k]
            derivative(xt, P, E, landed, hold, k2, fj)
            for k in range(NX):
                xt[k] = x[k] + 0.5 * dt * k2[k]
            derivative(xt, P, E, landed, hold, k3, fj)
            for k in range(NX):
                xt[k] = x[k] + dt * k3[k]
            derivative(xt, P, E, landed, hold, k4, fj)
            for k in range(NX):
                x[k] += dt / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])
            _normalise(x, hold)
            for k in range(4):
                if x[19 + k] < 0.0:
                    x[19 + k] = 0.0
            if P[P_GROUND] != 0.0 and not landed and x[2] < 0.0:
                _touch_down(x)
                mo[M_LANDED] = 1
            if x[15] < P[P_COS_FALL]:
                mo[M_FALLEN] = 1
            for k in range(3):
                aux[AUX_FJOINT + k] = fj[k]


@njit(cache=True)
def _touch_down(x):
    """Rest on the ground: z = 0, at rest, level at the current yaw (infinite friction)."""
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    yaw = math.atan2(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
    x[2] = 0.0
    for k in range(3, 6):
        x[k] = 0.0
    x[6] = math.cos(0.5 * yaw)
    x[7] = 0.0
    x[8] = 0.0
    x[9] = math.sin(0.5 * yaw)
    for k in range(10, 13):
        x[k] = 0.0


@njit(cache=True)
def state_derivative(x, P, cmd, D, M, t_s, out_xd, out_force):
    """dx/dt at state x with the loads acting at time t_s and rotor speed commands cmd."""
    E = np.zeros(NE)
    for k in range(3):
        on_v = 1.0 if D[D_TV0] <= t_s < D[D_TV1] else 0.0
        on_p = 1.0 if D[D_TP0] <= t_s < D[D_TP1] else 0.0
        E[E_FVD + k] = D[D_FV + k] * on_v
        E[E_FV + k] = D[D_WIND + k] + E[E_FVD + k]
        E[E_PB + k] = D[D_PB + k]
        E[E_FP + k] = D[D_FP + k] * on_p
        E[E_PP + k] = D[D_PP + k]
    for k in range(4):
        E[E_CMD + k] = cmd[k]
    derivative(x, P, E, M[M_LANDED] != 0, M[M_HOLD] != 0, out_xd, out_force)


__all__ = ["NA", "run", "state_derivative"]
