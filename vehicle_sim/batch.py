"""Many independent vehicles stepped together (Monte Carlo, sweeps, the benchmark).

`BatchSim` holds N vehicles in the kernel's structure-of-arrays layout and advances them
with `stepper.run_batch`, whose loop over vehicles LLVM vectorises (optionally split over
`threads` worker threads); each vehicle's trajectory is bit-identical to a
`QuadPendulumSim` given the same calls.
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from gcs.core.frames import euler_to_quat
from vehicle_sim.autopilot import A_QSP, A_RATE_FF, A_THRUST, NA
from vehicle_sim.dynamics import NX, X_N, X_POS, X_VEL, X_W, pack_params
from vehicle_sim.params import SimParams
from vehicle_sim.stepper import (
    D_FP,
    D_FV,
    D_PB,
    D_PP,
    D_TP0,
    D_TP1,
    D_TV0,
    D_TV1,
    D_WIND,
    NAUX,
    ND,
    NS,
    S_ARMED,
    S_FALLEN,
    S_HOLD,
    S_LANDED,
    S_STEP,
    compile_batch_kernel,
    run_batch,
)
from vehicle_sim.vehicle import initial_state


class BatchSim:
    """N vehicles sharing one `SimParams`; every setter takes per-vehicle arrays."""

    def __init__(self, n_vehicles: int, params: SimParams | None = None, threads: int = 1) -> None:
        if n_vehicles < 1:
            raise ValueError(f"n_vehicles must be at least 1, got {n_vehicles!r}")
        if threads < 1:
            raise ValueError(f"threads must be at least 1, got {threads!r}")
        self.params = params if params is not None else SimParams()
        self.n = int(n_vehicles)
        self._P = pack_params(self.params)
        compile_batch_kernel()
        # contiguous column ranges, a multiple of 8 vehicles each (SIMD width)
        n_chunks = max(1, min(threads, self.n // 64))
        edges = np.linspace(0, self.n, n_chunks + 1) // 8 * 8
        edges[-1] = self.n
        self._ranges = [(int(a), int(b)) for a, b in itertools.pairwise(edges)]
        self._pool = ThreadPoolExecutor(len(self._ranges)) if len(self._ranges) > 1 else None
        self.X = np.zeros((NX, self.n))
        self.A = np.zeros((NA, self.n))
        self.D = np.zeros((ND, self.n))
        self.S = np.zeros((NS, self.n))
        self.AUX = np.zeros((NAUX, self.n))
        self.reset()

    def reset(self, pos_m=None, r_m=None, s_m=None) -> None:
        """All vehicles hovering level at rest; pos_m (N, 3), r_m (N,), s_m (N,) optional."""
        pos = np.tile([0.0, 0.0, 0.8], (self.n, 1)) if pos_m is None else np.asarray(pos_m)
        r = np.full(self.n, 0.02) if r_m is None else np.broadcast_to(r_m, (self.n,))
        s = np.full(self.n, -0.015) if s_m is None else np.broadcast_to(s_m, (self.n,))
        for i in range(self.n):
            self.X[:, i] = initial_state(self.params, pos[i], float(r[i]), float(s[i]))
        self.D[:] = 0.0
        self.D[[D_TP0, D_TP1, D_TV0, D_TV1]] = -1.0
        self.S[:] = 0.0
        self.S[S_ARMED] = 1.0
        self.AUX[:] = 0.0
        self.A[:] = 0.0
        self.A[A_QSP : A_QSP + 4] = euler_to_quat(0.0, 0.0, 0.0)[:, None]
        self.A[A_THRUST] = self.params.hover_thrust_norm

    def set_attitude_targets(self, quat_wxyz, thrust_norm, body_rates_rad_s=None) -> None:
        """quat_wxyz (N, 4) unit quaternions, thrust_norm (N,), body rates (N, 3) or None."""
        q = np.asarray(quat_wxyz, dtype=float).reshape(self.n, 4)
        if not np.all(np.isfinite(q)):
            raise ValueError("quat_wxyz must be finite")
        self.A[A_QSP : A_QSP + 4] = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
        self.A[A_THRUST] = np.clip(np.broadcast_to(thrust_norm, (self.n,)), 0.0, 1.0)
        rates = np.zeros((self.n, 3)) if body_rates_rad_s is None else body_rates_rad_s
        self.A[A_RATE_FF : A_RATE_FF + 3] = np.asarray(rates, dtype=float).reshape(self.n, 3).T

    def apply_impulse(
        self, impulse_Ns, duration_s: float = 0.01, target: str = "pendulum", point_b=None
    ) -> None:
        """Per-vehicle impulses (N, 3) in W from now, as `QuadPendulumSim.apply_impulse`."""
        J = np.asarray(impulse_Ns, dtype=float).reshape(self.n, 3)
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise ValueError(f"duration_s must be positive, got {duration_s!r}")
        point = np.zeros((self.n, 3)) if point_b is None else np.asarray(point_b, dtype=float)
        point = np.broadcast_to(point, (self.n, 3))
        t0 = self.S[S_STEP] * self.params.dt_s
        if target == "pendulum":
            self.D[D_FP : D_FP + 3] = (J / duration_s).T
            self.D[D_PP : D_PP + 3] = point.T
            self.D[D_TP0], self.D[D_TP1] = t0, t0 + duration_s
        elif target == "vehicle":
            self.D[D_FV : D_FV + 3] = (J / duration_s).T
            self.D[D_PB : D_PB + 3] = point.T
            self.D[D_TV0], self.D[D_TV1] = t0, t0 + duration_s
        else:
            raise ValueError(f"target must be 'pendulum' or 'vehicle', got {target!r}")

    def set_wind(self, force_N) -> None:
        self.D[D_WIND : D_WIND + 3] = np.broadcast_to(np.asarray(force_N, float), (self.n, 3)).T

    def hold_pendulum(self, enabled) -> None:
        on = np.broadcast_to(np.asarray(enabled, dtype=bool), (self.n,))
        self.S[S_HOLD] = on
        self.X[X_N : X_N + 3, on] = np.array([[0.0], [0.0], [1.0]])
        self.X[X_W : X_W + 3, on] = 0.0

    def step(self, n: int = 1) -> None:
        if n < 0:
            raise ValueError(f"n must be non-negative, got {n!r}")
        if not n:
            return
        args = (self.X, self._P, self.A, self.D, self.S, self.AUX, int(n))
        if self._pool is None:
            run_batch(*args, 0, self.n)
            return
        for job in [self._pool.submit(run_batch, *args, lo, hi) for lo, hi in self._ranges]:
            job.result()

    def close(self) -> None:
        """Stop the worker threads (if any); stepping continues on the calling thread."""
        if self._pool is not None:
            self._pool.shutdown(wait=False)
            self._pool = None
            self._ranges = [(0, self.n)]

    def __del__(self) -> None:
        if getattr(self, "_pool", None) is not None:
            self._pool.shutdown(wait=False)

    @property
    def t_s(self) -> np.ndarray:
        return self.S[S_STEP] * self.params.dt_s

    @property
    def pos_m(self) -> np.ndarray:
        return self.X[X_POS : X_POS + 3].T.copy()

    @property
    def vel_m_s(self) -> np.ndarray:
        return self.X[X_VEL : X_VEL + 3].T.copy()

    @property
    def rs_m(self) -> np.ndarray:
        """(N, 2) pendulum (r, s)."""
        return self.params.pendulum.com_length_m * self.X[X_N : X_N + 2].T.copy()

    @property
    def rs_dot_m_s(self) -> np.ndarray:
        """(N, 2) pendulum (ṙ, ṡ)."""
        n = self.X[X_N : X_N + 3].T
        w = self.X[X_W : X_W + 3].T
        return self.params.pendulum.com_length_m * np.cross(w, n)[:, :2]

    @property
    def quat_wxyz(self) -> np.ndarray:
        return self.X[6:10].T.copy()

    @property
    def fallen(self) -> np.ndarray:
        return self.S[S_FALLEN] != 0.0

    @property
    def landed(self) -> np.ndarray:
        return self.S[S_LANDED] != 0.0
