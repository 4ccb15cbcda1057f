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
    sample; `horizon_s` is the current estimate (starts at the configured horizon).

    A controller that wants the fit off its command path hands the sample over with
    `defer` (and the command with `defer_command`) and runs it with `flush` once the
    command is out; the new horizon then applies from the next sample on.
    """

    def __init__(self, delay: DelayCompensationConfig) -> None:
        lo, hi = delay.horizon_range_s
        self.candidates_s = np.arange(lo, hi + 0.5 * GRID_STEP_S, GRID_STEP_S)
        self.window_s = delay.estimate_window_s
        self.slew = delay.estimate_slew
        self.startup_s = delay.estimate_startup_s
        self.startup_window_s = delay.estimate_startup_window_s
        self.startup_slew = delay.estimate_startup_slew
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
        # exponential-window moments per candidate: rows (mean x, mean y, square x, square y)
        self._moments = np.zeros((4, n))
        self._sample = np.empty((4, n))
        # the same moments of the command itself: (mean x, mean y, square x, square y)
        self._cmd_moments = (0.0, 0.0, 0.0, 0.0)
        self._seen_s = 0.0
        self._t_last_s: float | None = None
        self._t = np.zeros(HISTORY_ROWS)
        self._v = np.zeros((HISTORY_ROWS, 2))
        self._n = 0
        self._deferred: tuple[float, float, float] | None = None
        self._deferred_command: tuple[float, float, float] | None = None

    def defer(self, t_s: float, tilt_x: float, tilt_y: float) -> None:
        """Keep a mocap sample's tilt for `flush` (a later `defer` replaces it)."""
        self._deferred = (t_s, tilt_x, tilt_y)

    def defer_command(self, t_s: float, v_x: float, v_y: float) -> None:
        """`command` at the next `flush`, before the deferred sample is observed."""
        if self._deferred_command is not None:
            self.command(*self._deferred_command)
        self._deferred_command = (t_s, v_x, v_y)

    def flush(self) -> float | None:
        """Record the deferred command, then `observe` the deferred sample; its
        `horizon_s`, or None if no sample was waiting."""
        command = self._deferred_command
        if command is not None:
            self._deferred_command = None
            self.command(*command)
        sample = self._deferred
        if sample is None:
            return None
        self._deferred = None
        return self.observe(*sample)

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
        sent = self._v[idx].T  # (2, candidates); idx >= 0 by the check above
        sample = self._sample
        residual = np.subtract([[tilt_x], [tilt_y]], sent, out=sample[:2])
        np.multiply(residual, residual, out=sample[2:])
        # the start-up: the first flight seconds carry the most command motion (the catch
        # of the starting lean) and the horizon is still the configured guess, so the fit
        # runs over a shorter window and moves faster until `startup_s` of data is in
        starting = self._seen_s < self.startup_s
        window_s = self.startup_window_s if starting else self.window_s
        slew = self.startup_slew if starting else self.slew
        a = min(dt / window_s, 1.0)
        moments = self._moments
        moments += a * (sample - moments)
        c_x, c_y = float(sent[0, 0]), float(sent[1, 0])
        m_x, m_y, q_x, q_y = self._cmd_moments
        m_x += a * (c_x - m_x)
        m_y += a * (c_y - m_y)
        q_x += a * (c_x * c_x - q_x)
        q_y += a * (c_y * c_y - q_y)
        self._cmd_moments = (m_x, m_y, q_x, q_y)
        self._seen_s += dt
        if self._seen_s < window_s:
            return self.horizon_s
        mean = moments[:2]
        spread = (moments[2:] - mean * mean).sum(axis=0)
        command_var = (q_x - m_x * m_x) + (q_y - m_y * m_y)
        k = int(np.argmin(spread))
        if command_var < MIN_COMMAND_VAR_RAD2 or spread[k] > MIN_CONTRAST * spread.max():
            return self.horizon_s
        self.best_s = _parabolic_minimum(self.candidates_s, spread, k)
        step = slew * dt
        self._horizon_s += min(max(self.best_s - self._horizon_s, -step), step)
        return self.horizon_s


class DeferredDelayFit:
    """For a controller that owns `_delay_estimator` (or None) and `_set_horizon`:
    `complete_sample`, which runs the deferred fit off the command path."""

    _delay_estimator: LoopDelayEstimator | None

    def _set_horizon(self, horizon_s: float) -> None:
        raise NotImplementedError

    def complete_sample(self) -> None:
        """The last sample's work that its command does not wait for: the loop-delay fit.

        The new horizon applies from the next sample on. The station calls this once the
        set-point is written; `update` calls it first if nobody did, so the results do
        not depend on the caller.
        """
        if self._delay_estimator is not None:
            horizon_s = self._delay_estimator.flush()
            if horizon_s is not None:
                self._set_horizon(horizon_s)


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
