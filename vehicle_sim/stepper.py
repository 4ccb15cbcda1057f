"""The 1 kHz step: autopilot, disturbances, RK4 of `dynamics.deriv`, ground, fall flag.

One inline, branch-free `_step` is shared by two drivers over the same per-vehicle arrays
(structure of arrays, one column per vehicle):

- `run_single`: each vehicle advanced n steps with its state in registers;
- `run_batch`: all vehicles advanced together one step at a time; LLVM vectorises the
  loop over vehicles (SIMD lanes = vehicles), for Monte Carlo and sweeps.

Both give bit-identical trajectories.

Arrays: X (NX, N) states; A (NA, N) autopilot set-points; D (ND, N) disturbances;
S (NS, N) status; AUX (NAUX, N) autopilot memory and outputs.
"""

from __future__ import annotations

import math

import llvmlite.binding as llvm
from numba import njit

import vehicle_sim._jit_cache  # noqa: F401  (before any cached @njit)
from vehicle_sim._tuples import (
    _axpy,
    _load6,
    _load8,
    _load10,
    _load19,
    _load23,
    _load_params,
    _rk4_sum,
    _store6,
    _store10,
    _store23,
)
from vehicle_sim.autopilot import NA, attitude_control
from vehicle_sim.dynamics import (
    NX,
    P_COS_FALL,
    P_DT,
    P_G,
    P_GROUND,
    P_KF,
    P_M,
    P_REACT,
    deriv,
)

# status (floats): landed, fallen (sticky), pendulum held, armed, frozen, step count
S_LANDED, S_FALLEN, S_HOLD, S_ARMED, S_FROZEN, S_STEP = 0, 1, 2, 3, 4, 5
NS = 6

# disturbances: wind (W), pendulum force (W), its point (pendulum frame), its [start, end)
# time, vehicle force (W), its point (B), its [start, end) time
D_WIND, D_FP, D_PP, D_TP0, D_TP1, D_FV, D_PB, D_TV0, D_TV1 = 0, 3, 6, 9, 10, 11, 14, 17, 18
ND = 19

# aux: body rates of the last sample (autopilot D term), rotor speed commands (rpm),
# joint force on the pendulum (W) at the start of the last step
AUX_OMEGA_PREV, AUX_CMD, AUX_FJOINT = 0, 3, 7
NAUX = 10

_JIT = {"cache": True, "error_model": "numpy"}

# The batch loop touches ~66 rows of per-vehicle arrays; LLVM's default limit on runtime
# alias checks (8) keeps it from vectorising that loop. These options are set only while
# `run_batch` is compiled (`compile_batch_kernel`) and change which loops LLVM vectorises
# and how wide (speed), never results (no fast-math: lanes compute exactly as scalars).
_VECTORISE = (
    "-runtime-memory-check-threshold=4096",
    "-memory-check-merge-threshold=4096",
    "-vectorize-memory-check-threshold=4096",
)
_LLVM_DEFAULTS = (
    "-runtime-memory-check-threshold=8",
    "-memory-check-merge-threshold=100",
    "-vectorize-memory-check-threshold=128",
)
_BATCH_SIGNATURE = (
    "void(f8[:, ::1], f8[::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], f8[:, ::1], i8, i8, i8)"
)


@njit(inline="always", **_JIT)
def _active_fraction(t0, t1, a, b):
    """Fraction of the step [t0, t1) covered by the interval [a, b)."""
    return max(0.0, min(t1, b) - max(t0, a)) / (t1 - t0)


@njit(inline="always", **_JIT)
def _step(x, P, a, d, s, aux):
    """One physics + autopilot step: (new state, new status, new aux) tuples."""
    c1, c2, c3, c4 = attitude_control(x, P, a, (aux[0], aux[1], aux[2]))
    return _step_commanded(x, P, d, s, aux, c1, c2, c3, c4)


@njit(inline="always", **_JIT)
def _step_commanded(x, P, d, s, aux, c1, c2, c3, c4):
    """One physics step with the rotor speed commands c1..c4 (rpm) given."""
    dt = P[P_DT]
    landed, fallen, hold, armed, frozen, step = s
    t0 = step * dt
    t1 = t0 + dt
    fr_p = _active_fraction(t0, t1, d[D_TP0], d[D_TP1])
    fr_v = _active_fraction(t0, t1, d[D_TV0], d[D_TV1])

    c1 *= armed
    c2 *= armed
    c3 *= armed
    c4 *= armed

    fvx = d[D_FV] * fr_v
    fvy = d[D_FV + 1] * fr_v
    fvz = d[D_FV + 2] * fr_v
    e = (
        d[D_WIND] + fvx,
        d[D_WIND + 1] + fvy,
        d[D_WIND + 2] + fvz,
        fvx,
        fvy,
        fvz,
        d[D_PB],
        d[D_PB + 1],
        d[D_PB + 2],
        d[D_FP] * fr_p,
        d[D_FP + 1] * fr_p,
        d[D_FP + 2] * fr_p,
        d[D_PP],
        d[D_PP + 1],
        d[D_PP + 2],
        c1,
        c2,
        c3,
        c4,
    )

    # lift off when the vehicle, resting level, would accelerate upwards (with the joint
    # force of the last step: at the threshold the free and the resting force coincide)
    thrust = P[P_KF] * (x[19] * x[19] + x[20] * x[20] + x[21] * x[21] + x[22] * x[22])
    up = thrust + e[2] - P[P_M] * P[P_G] - P[P_REACT] * aux[AUX_FJOINT + 2]
    landed = 0.0 if (landed != 0.0 and up > 0.0) else landed

    h = dt
    k1, f1 = deriv(x, P, e, landed, hold)
    k2, _ = deriv(_axpy(x, 0.5 * h, k1), P, e, landed, hold)
    k3, _ = deriv(_axpy(x, 0.5 * h, k2), P, e, landed, hold)
    k4, _ = deriv(_axpy(x, h, k3), P, e, landed, hold)
    y = _rk4_sum(x, h / 6.0, k1, k2, k3, k4)

    # unit quaternion, unit n, w ⊥ n
    q0, q1, q2, q3 = y[6], y[7], y[8], y[9]
    iq = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    q0 *= iq
    q1 *= iq
    q2 *= iq
    q3 *= iq
    nx, ny, nz = y[13], y[14], y[15]
    inn = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
    swing = 1.0 - hold
    nx = swing * nx * inn
    ny = swing * ny * inn
    nz = swing * nz * inn + hold
    ox, oy, oz = y[16], y[17], y[18]
    wn = ox * nx + oy * ny + oz * nz
    ox = swing * (ox - wn * nx)
    oy = swing * (oy - wn * ny)
    oz = swing * (oz - wn * nz)

    # touch-down: rest on z = 0, stopped (no sliding), level at the current heading
    touch = P[P_GROUND] != 0.0 and landed == 0.0 and y[2] < 0.0
    keep = 0.0 if touch else 1.0
    tw = math.sqrt(q0 * q0 + q3 * q3)
    tw_ok = tw > 1e-9
    q0 = (q0 / tw if tw_ok else 1.0) if touch else q0
    q3 = (q3 / tw if tw_ok else 0.0) if touch else q3
    q1 *= keep
    q2 *= keep
    landed = 1.0 if touch else landed
    fallen = 1.0 if nz < P[P_COS_FALL] else fallen

    xn = (
        y[0],
        y[1],
        y[2] * keep,
        y[3] * keep,
        y[4] * keep,
        y[5] * keep,
        q0,
        q1,
        q2,
        q3,
        y[10] * keep,
        y[11] * keep,
        y[12] * keep,
        nx,
        ny,
        nz,
        ox,
        oy,
        oz,
        max(y[19], 0.0),
        max(y[20], 0.0),
        max(y[21], 0.0),
        max(y[22], 0.0),
    )
    if frozen != 0.0:
        return x, (s[0], s[1], s[2], s[3], s[4], step + 1.0), aux
    return (
        xn,
        (landed, fallen, hold, armed, frozen, step + 1.0),
        (x[10], x[11], x[12], c1, c2, c3, c4, f1[0], f1[1], f1[2]),
    )


@njit(**_JIT)
def _advance(X, P, A, D, S, AUX, i, n_steps):
    """Advance vehicle (column) i by n_steps with its state in registers."""
    p = _load_params(P)
    x = _load23(X, i)
    a = _load8(A, i)
    d = _load19(D, i)
    s = _load6(S, i)
    aux = _load10(AUX, i)
    for _ in range(n_steps):
        x, s, aux = _step(x, p, a, d, s, aux)
    _store23(X, i, x)
    _store6(S, i, s)
    _store10(AUX, i, aux)


@njit(**_JIT)
def run_single(X, P, A, D, S, AUX, n_steps):
    """Advance every vehicle (column) by n_steps, one vehicle after the other."""
    for i in range(X.shape[1]):
        _advance(X, P, A, D, S, AUX, i, n_steps)


@njit(**_JIT)
def run_single_commanded(X, P, C, D, S, AUX, n_steps):
    """Advance every vehicle (column) by n_steps with its rotor speed commands C (4, N) in
    rpm held: the motors are driven from outside (firmware in the loop), no onboard loop."""
    p = _load_params(P)
    for i in range(X.shape[1]):
        x = _load23(X, i)
        d = _load19(D, i)
        s = _load6(S, i)
        aux = _load10(AUX, i)
        c1, c2, c3, c4 = C[0, i], C[1, i], C[2, i], C[3, i]
        for _ in range(n_steps):
            x, s, aux = _step_commanded(x, p, d, s, aux, c1, c2, c3, c4)
        _store23(X, i, x)
        _store6(S, i, s)
        _store10(AUX, i, aux)


@njit(nogil=True, **_JIT)
def run_batch(X, P, A, D, S, AUX, n_steps, lo, hi):
    """Advance vehicles (columns) lo..hi-1 by n_steps, all of them one step at a time.

    The inner loop over vehicles is vectorised by LLVM (SIMD lanes = vehicles); the GIL is
    released, so disjoint column ranges can run on several threads.
    """
    p = _load_params(P)
    # this loop shape (non-negative start, count from zero) is what LLVM vectorises
    lo = max(lo, 0)
    hi = min(hi, X.shape[1])
    for _ in range(n_steps):
        for k in range(hi - lo):
            i = lo + k
            x, s, aux = _step(
                _load23(X, i), p, _load8(A, i), _load19(D, i), _load6(S, i), _load10(AUX, i)
            )
            _store23(X, i, x)
            _store6(S, i, s)
            _store10(AUX, i, aux)


def compile_batch_kernel() -> None:
    """Load or compile `run_batch` for C-contiguous arrays with the vectoriser options."""
    if run_batch.signatures:
        return
    avx512 = "+avx512f" in llvm.get_host_cpu_features().flatten()
    width = ("-force-vector-width=8",) if avx512 else ()
    try:
        for opt in _VECTORISE + width:
            llvm.set_option("flypend", opt)
        run_batch.compile(_BATCH_SIGNATURE)
    finally:
        for opt in _LLVM_DEFAULTS + (("-force-vector-width=0",) if avx512 else ()):
            llvm.set_option("flypend", opt)


__all__ = ["NA", "NX", "compile_batch_kernel", "run_batch", "run_single", "run_single_commanded"]
