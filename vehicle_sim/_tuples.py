"""Fixed-size tuple helpers for the numba kernel (generated; tuples stay in registers)."""

from numba import njit

import vehicle_sim._jit_cache  # noqa: F401  (before any cached @njit)

_JIT = {"cache": True, "error_model": "numpy"}


@njit(inline="always", **_JIT)
def _load23(M, i):
    return (
        M[0, i],
        M[1, i],
        M[2, i],
        M[3, i],
        M[4, i],
        M[5, i],
        M[6, i],
        M[7, i],
        M[8, i],
        M[9, i],
        M[10, i],
        M[11, i],
        M[12, i],
        M[13, i],
        M[14, i],
        M[15, i],
        M[16, i],
        M[17, i],
        M[18, i],
        M[19, i],
        M[20, i],
        M[21, i],
        M[22, i],
    )


@njit(inline="always", **_JIT)
def _load19(M, i):
    return (
        M[0, i],
        M[1, i],
        M[2, i],
        M[3, i],
        M[4, i],
        M[5, i],
        M[6, i],
        M[7, i],
        M[8, i],
        M[9, i],
        M[10, i],
        M[11, i],
        M[12, i],
        M[13, i],
        M[14, i],
        M[15, i],
        M[16, i],
        M[17, i],
        M[18, i],
    )


@njit(inline="always", **_JIT)
def _load10(M, i):
    return (
        M[0, i],
        M[1, i],
        M[2, i],
        M[3, i],
        M[4, i],
        M[5, i],
        M[6, i],
        M[7, i],
        M[8, i],
        M[9, i],
    )


@njit(inline="always", **_JIT)
def _load8(M, i):
    return (M[0, i], M[1, i], M[2, i], M[3, i], M[4, i], M[5, i], M[6, i], M[7, i])


@njit(inline="always", **_JIT)
def _load6(M, i):
    return (M[0, i], M[1, i], M[2, i], M[3, i], M[4, i], M[5, i])


@njit(inline="always", **_JIT)
def _store23(M, i, v):
    M[0, i] = v[0]
    M[1, i] = v[1]
    M[2, i] = v[2]
    M[3, i] = v[3]
    M[4, i] = v[4]
    M[5, i] = v[5]
    M[6, i] = v[6]
    M[7, i] = v[7]
    M[8, i] = v[8]
    M[9, i] = v[9]
    M[10, i] = v[10]
    M[11, i] = v[11]
    M[12, i] = v[12]
    M[13, i] = v[13]
    M[14, i] = v[14]
    M[15, i] = v[15]
    M[16, i] = v[16]
    M[17, i] = v[17]
    M[18, i] = v[18]
    M[19, i] = v[19]
    M[20, i] = v[20]
    M[21, i] = v[21]
    M[22, i] = v[22]


@njit(inline="always", **_JIT)
def _store10(M, i, v):
    M[0, i] = v[0]
    M[1, i] = v[1]
    M[2, i] = v[2]
    M[3, i] = v[3]
    M[4, i] = v[4]
    M[5, i] = v[5]
    M[6, i] = v[6]
    M[7, i] = v[7]
    M[8, i] = v[8]
    M[9, i] = v[9]


@njit(inline="always", **_JIT)
def _store6(M, i, v):
    M[0, i] = v[0]
    M[1, i] = v[1]
    M[2, i] = v[2]
    M[3, i] = v[3]
    M[4, i] = v[4]
    M[5, i] = v[5]


@njit(inline="always", **_JIT)
def _axpy(x, h, k):
    return (
        x[0] + h * k[0],
        x[1] + h * k[1],
        x[2] + h * k[2],
        x[3] + h * k[3],
        x[4] + h * k[4],
        x[5] + h * k[5],
        x[6] + h * k[6],
        x[7] + h * k[7],
        x[8] + h * k[8],
        x[9] + h * k[9],
        x[10] + h * k[10],
        x[11] + h * k[11],
        x[12] + h * k[12],
        x[13] + h * k[13],
        x[14] + h * k[14],
        x[15] + h * k[15],
        x[16] + h * k[16],
        x[17] + h * k[17],
        x[18] + h * k[18],
        x[19] + h * k[19],
        x[20] + h * k[20],
        x[21] + h * k[21],
        x[22] + h * k[22],
    )


@njit(inline="always", **_JIT)
def _rk4_sum(x, h6, k1, k2, k3, k4):
    return (
        x[0] + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
        x[1] + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
        x[2] + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
        x[3] + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
        x[4] + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
        x[5] + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
        x[6] + h6 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
        x[7] + h6 * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]),
        x[8] + h6 * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
        x[9] + h6 * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]),
        x[10] + h6 * (k1[10] + 2.0 * (k2[10] + k3[10]) + k4[10]),
        x[11] + h6 * (k1[11] + 2.0 * (k2[11] + k3[11]) + k4[11]),
        x[12] + h6 * (k1[12] + 2.0 * (k2[12] + k3[12]) + k4[12]),
        x[13] + h6 * (k1[13] + 2.0 * (k2[13] + k3[13]) + k4[13]),
        x[14] + h6 * (k1[14] + 2.0 * (k2[14] + k3[14]) + k4[14]),
        x[15] + h6 * (k1[15] + 2.0 * (k2[15] + k3[15]) + k4[15]),
        x[16] + h6 * (k1[16] + 2.0 * (k2[16] + k3[16]) + k4[16]),
        x[17] + h6 * (k1[17] + 2.0 * (k2[17] + k3[17]) + k4[17]),
        x[18] + h6 * (k1[18] + 2.0 * (k2[18] + k3[18]) + k4[18]),
        x[19] + h6 * (k1[19] + 2.0 * (k2[19] + k3[19]) + k4[19]),
        x[20] + h6 * (k1[20] + 2.0 * (k2[20] + k3[20]) + k4[20]),
        x[21] + h6 * (k1[21] + 2.0 * (k2[21] + k3[21]) + k4[21]),
        x[22] + h6 * (k1[22] + 2.0 * (k2[22] + k3[22]) + k4[22]),
    )


@njit(inline="always", **_JIT)
def _load_params(M):
    """The parameter vector as a tuple (no array, hence no reference counting, in loops)."""
    return (
        M[0],
        M[1],
        M[2],
        M[3],
        M[4],
        M[5],
        M[6],
        M[7],
        M[8],
        M[9],
        M[10],
        M[11],
        M[12],
        M[13],
        M[14],
        M[15],
        M[16],
        M[17],
        M[18],
        M[19],
        M[20],
        M[21],
        M[22],
        M[23],
        M[24],
        M[25],
        M[26],
        M[27],
        M[28],
        M[29],
        M[30],
        M[31],
        M[32],
        M[33],
        M[34],
        M[35],
    )
