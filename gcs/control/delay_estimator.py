"""The loop delay measured in flight: from a tilt command sent to that tilt seen in mocap.

The "model" predictor (`predictor.py`) assumes that the vehicle tilt in a mocap sample
stamped t is the tilt command sent at t - h, h = transport delay + attitude-loop lag, and
runs the model over the last h with the commands sent since. A wrong h (a slower link, a
busier mocap host, another vehicle's attitude loop) costs phase margin, so h is measured:
for every candidate delay d on a grid, the residual m(t) - c(t - d) between the measured
virtual tilt m (n_x/n_z, n_y/n_z) and the command c is tracked with an exponential window,
and the candidate whose residual varies least (its mean, a trim or mocap-axis offset, is
removed) is where the horizon moves to, at a bounded slew rate. The command carries
enough motion in flight (the balancing loop is never still); with too little (variance
below `MIN_COMMAND_VAR_RAD2`) or no clear minimum the estimate is held.
"""

from __future__ import annotations

import math

import numpy as np

from gcs.control.config import DelayCompensationConfig

GRID_STEP_S = 0.005
HISTORY_ROWS = 512  # commands kept before compaction (>= 0.25 s at any rate)
HORIZON_QUANTUM_S = 0.001
# (0.2°)²: below this the command barely moves and every candidate fits alike
MIN_COMMAND_VAR_RAD2 = math.radians(0.2) ** 2
# the best candidate must explain clearly more than the worst one
MIN_CONTRAST = 0.8


class LoopDelayEstimator:
    """`command(t, v)` for every tilt command applied, `observe(t, tilt)` for every mocap
    sample; `horizon_s` is the current estimate (starts at the configured horizon)."""

    def __init__(self, delay: DelayCompensationConfig) -> None:
        lo, hi = delay.horizon_range_s
        self.candidates_s = np.arange(lo, hi + 0.5 * GRID_STEP_S, GRID_STEP_S)
        self.window_s = delay.estimate_window_s
        self.slew = delay.estimate_slew
        self.initial_s = min(max(delay.horizon_s, lo), hi)
        self.reset()

    @property
    def horizon_s(self) -> float:
        """The estimate, on a 1 ms grid (so that the predictors' discretisations repeat)."""
        return round(self._horizon_s / HORIZON_QUANTUM_S) * HORIZON_QUANTUM_S

    def reset(self) -> None:
        self._horizon_s = self.initial_s
        self.best_s: float | None = None
        n = len(self.candidates_s)
        self._mean = np.zeros((2, n))
        self._square = np.zeros((2, n))
        self._cmd_mean = np.zeros(2)
        self._cmd_square = np.zeros(2)
        self._seen_s = 0.0
        self._t_last_s: float | None = None
        self._t = np.zeros(HISTORY_ROWS)
        self._v = np.zeros((HISTORY_ROWS, 2))
        self._n = 0

    def command(self, t_s: float, v_x: float, v_y: float) -> None:
        """Record the tilt command (virtual tilts) applied from `t_s` on."""
        n = self._n
        if n and t_s <= self._t[n - 1]:
            self._v[n - 1] = (v_x, v_y)
            return
        if n == len(self._t):
            # keep the commands the longest candidate delay still reaches back to
            first = max(int(np.searchsorted(self._t, t_s - self.candidates_s[-1])) - 1, 1)
            kept = n - first
            self._t[:kept] = self._t[first:n]
            self._v[:kept] = self._v[first:n]
            n = kept
        self._t[n] = t_s
        self._v[n] = (v_x, v_y)
        self._n = n + 1

    def observe(self, t_s: float, tilt_x: float, tilt_y: float) -> float:
        """Feed the tilt measured in a mocap sample stamped `t_s`; returns `horizon_s`."""
        n = self._n
        if not n or self._t_last_s is None or t_s <= self._t_last_s:
            self._t_last_s = t_s if self._t_last_s is None else max(t_s, self._t_last_s)
            return self.horizon_s
        dt = t_s - self._t_last_s
        self._t_last_s = t_s
        if t_s - self.candidates_s[-1] < self._t[0]:
            return self.horizon_s  # not yet a command history as long as the grid
        idx = np.searchsorted(self._t[:n], t_s - self.candidates_s, side="right") - 1
        sent = self._v[idx]  # (candidates, 2); idx >= 0 by the check above
        measured = np.array([tilt_x, tilt_y])
        residual = measured[:, None] - sent.T  # (2, n)
        a = min(dt / self.window_s, 1.0)
        self._mean += a * (residual - self._mean)
        self._square += a * (residual * residual - self._square)
        now = sent[0]
        self._cmd_mean += a * (now - self._cmd_mean)
        self._cmd_square += a * (now * now - self._cmd_square)
        self._seen_s += dt
        if self._seen_s < self.window_s:
            return self.horizon_s
        spread = (self._square - self._mean**2).sum(axis=0)
        command_var = float((self._cmd_square - self._cmd_mean**2).sum())
        k = int(np.argmin(spread))
        if command_var < MIN_COMMAND_VAR_RAD2 or spread[k] > MIN_CONTRAST * spread.max():
            return self.horizon_s
        self.best_s = _parabolic_minimum(self.candidates_s, spread, k)
        step = self.slew * dt
        self._horizon_s += min(max(self.best_s - self._horizon_s, -step), step)
        return self.horizon_s


def _parabolic_minimum(x: np.ndarray, y: np.ndarray, k: int) -> float:
    """The vertex of the parabola through the grid minimum and its neighbours."""
    if k == 0 or k == len(x) - 1:
        return float(x[k])
    y0, y1, y2 = y[k - 1], y[k], y[k + 1]
    denom = y0 - 2.0 * y1 + y2
    if denom <= 0.0:
        return float(x[k])
    offset = 0.5 * (y0 - y2) / denom
    return float(x[k] + offset * (x[1] - x[0]))
