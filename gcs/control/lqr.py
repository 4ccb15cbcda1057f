"""The Section 4.1 LQR baseline on the linearised model of Eq. 27.

State ξ = [r ṙ s ṡ x ẋ y ẏ], input u = [tan θ, -tan φ] (at yaw 0; in general the
world-frame virtual tilts v = (ẍ, ÿ)/g of `attitude.py`, which equal (tan θ, -tan φ)
for small angles at yaw 0):

    r̈ = (3g/4L) r - ¾g u₁,   ẍ = g u₁,   s̈ = (3g/4L) s - ¾g u₂,   ÿ = g u₂.

K comes from the continuous algebraic Riccati equation (`scipy.linalg.solve_continuous_are`)
with the paper's Q = diag(10,0,10,0,1,0,1,0), R = diag(1,1). With L = 0.39 m and
g = 9.81 m/s² each axis gets K = [-13.88, -3.111, -1, -0.9485] on (r, ṙ, x, ẋ):
the position gain of 1 the paper quotes, but a velocity gain of 0.95, not 1.9588
(docs/control.md, "Where the paper's print is wrong"). The continuous gain is applied
at `lqr.rate_hz` (100 Hz, with the middle-loop rate it stands for).

Velocities are not measured: a steady-state Kalman filter of the same model, ZOH-
discretised at the loop period (white acceleration noise on ṙ and ẋ, measurement
noise on r and x), estimates them. It is fed the applied (post-limit) input; with delay
method "model" it is fed the input sent τ̂ earlier and its estimate is run forward over
τ̂ with the inputs sent since (the same Smith-style predictor as the ADRC), with "td"
it is given the paper's TD-predicted measurements. It observes the same lever-arm
compensated pendulum output r + ¾·d·n_x as the cascade (`PendulumLoopConfig`). The
altitude loop, tilt and tilt-rate limits, yaw handling and switch-on rule are those of
the cascade.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from gcs.control.attitude import (
    AltitudeLoop,
    RateGate,
    hover_tilt,
    limit_tilt,
    limit_tilt_rate,
    measured_virtual_tilt,
    vehicle_command,
    yaw_of,
)
from gcs.control.config import ControllerConfig, LQRConfig
from gcs.control.delay_estimator import DeferredDelayFit, LoopDelayEstimator
from gcs.control.ladrc import LADRCLoop
from gcs.control.predictor import InputHistory
from gcs.control.td import TrackingDifferentiator
from gcs.core import frames
from gcs.core.types import AttitudeCommand, Measurement, RefSample


def paper_model(length_m: float, gravity_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of Eq. 27 over ξ = [r ṙ s ṡ x ẋ y ẏ], u = [tan θ, -tan φ]."""
    a = 0.75 * gravity_m_s2 / length_m
    A = np.zeros((8, 8))
    B = np.zeros((8, 2))
    for axis, (p, q) in enumerate(((0, 4), (2, 6))):
        A[p, p + 1] = 1.0
        A[p + 1, p] = a
        A[q, q + 1] = 1.0
        B[p + 1, axis] = -0.75 * gravity_m_s2
        B[q + 1, axis] = gravity_m_s2
    return A, B


def lqr_gain(length_m: float, gravity_m_s2: float, config: LQRConfig) -> np.ndarray:
    """K (2 x 8) with u = -K ξ minimising ∫ ξᵀQξ + uᵀRu on the Eq. 27 model."""
    A, B = paper_model(length_m, gravity_m_s2)
    Q = np.diag(config.q_diag)
    R = np.diag(config.r_diag)
    P = scipy.linalg.solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


def _axis_model(length_m: float, gravity_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """One axis of Eq. 27: [r ṙ x ẋ], input u."""
    a = 0.75 * gravity_m_s2 / length_m
    A = np.array([[0, 1, 0, 0], [a, 0, 0, 0], [0, 0, 0, 1], [0, 0, 0, 0]], dtype=float)
    B = np.array([0.0, -0.75 * gravity_m_s2, 0.0, gravity_m_s2])
    return A, B


class _AxisKalman:
    """Steady-state Kalman filter of one axis ([r ṙ x ẋ], measurements r and x)."""

    def __init__(self, length_m: float, gravity_m_s2: float, period_s: float, cfg: LQRConfig):
        self.A, self.B = _axis_model(length_m, gravity_m_s2)
        self.period_s = period_s
        self._cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        Phi, _ = self.discrete(period_s)
        C = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
        G = np.array([[0.5 * period_s**2, 0], [period_s, 0], [0, 0.5 * period_s**2], [0, period_s]])
        Qw = G @ G.T * cfg.process_accel_sigma_m_s2**2
        Rv = np.eye(2) * cfg.meas_sigma_m**2
        P = scipy.linalg.solve_discrete_are(Phi.T, C.T, Qw, Rv)
        self.gain = P @ C.T @ np.linalg.inv(C @ P @ C.T + Rv)
        self.C = C
        self.state = np.zeros(4)

    def discrete(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        key = round(dt_s, 7)
        hit = self._cache.get(key)
        if hit is None:
            M = np.zeros((5, 5))
            M[:4, :4] = self.A
            M[:4, 4] = self.B
            E = scipy.linalg.expm(M * dt_s)
            hit = (E[:4, :4], E[:4, 4])
            if len(self._cache) < 256:
                self._cache[key] = hit
        return hit

    def update(self, r_m: float, x_m: float, u_mean: float, dt_s: float) -> None:
        Phi, Gam = self.discrete(dt_s)
        prior = Phi @ self.state + Gam * u_mean
        innovation = np.array([r_m, x_m]) - self.C @ prior
        self.state = prior + self.gain @ innovation

    def propagate(self, segments: list[tuple[float, float]]) -> np.ndarray:
        xi = self.state.copy()
        for dt, u in segments:
            if dt > 0.0:
                Phi, Gam = self.discrete(dt)
                xi = Phi @ xi + Gam * u
        return xi


class LQRController(DeferredDelayFit):
    """LQR baseline with the same `update(meas, ref) -> AttitudeCommand` API as the cascade."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config if config is not None else ControllerConfig()
        c = self.config
        self.gain = lqr_gain(c.pendulum_length_m, c.gravity_m_s2, c.lqr)
        # per axis [r ṙ x ẋ] gains of the (decoupled) 2 x 8 K
        self.axis_gain = (self.gain[0, [0, 1, 4, 5]], self.gain[1, [2, 3, 6, 7]])
        self.reset()

    def reset(self) -> None:
        c = self.config
        period = 1.0 / c.lqr.rate_hz
        self._kf = [
            _AxisKalman(c.pendulum_length_m, c.gravity_m_s2, period, c.lqr) for _ in range(2)
        ]
        keep = c.delay.max_horizon_s + 4.0 * period
        self._history = [InputHistory(keep), InputHistory(keep)]
        self._tds = [
            TrackingDifferentiator(c.delay.td_r0_m_s2, c.delay.td_h0_s, period) for _ in range(4)
        ]
        self._xh = LADRCLoop(c.no_pendulum_position, c.delay, c.eso_discretisation)
        self._yh = LADRCLoop(c.no_pendulum_position, c.delay, c.eso_discretisation)
        self._hover_gate = RateGate(c.no_pendulum_position.rate_hz)
        self._gate = RateGate(c.lqr.rate_hz)
        self._alt = AltitudeLoop(c.altitude, c.delay, c.eso_discretisation, c.gravity_m_s2)
        self._delay_estimator = LoopDelayEstimator(c.delay) if c.delay.horizon_measured else None
        self._horizon_s = c.delay.horizon_s
        self._requested = c.auto_engage and not c.no_pendulum
        self._balancing = False
        self._yaw_setpoint_rad: float | None = c.yaw_setpoint_rad
        self._t_last_s: float | None = None
        self._t_filter_s: float | None = None
        self._t_cmd_s: float | None = None
        self._v = (0.0, 0.0)
        self._predicted = [np.zeros(4), np.zeros(4)]
        self._last_cmd: AttitudeCommand | None = None

    @property
    def balancing(self) -> bool:
        return self._balancing

    def set_balancing(self, enabled: bool) -> None:
        if self.config.no_pendulum:
            enabled = False
        self._requested = bool(enabled)
        if not enabled and self._balancing:
            g = self.config.gravity_m_s2
            self._xh.match_output(0.0, g, self._xh.state[0])
            self._yh.match_output(0.0, g, self._yh.state[0])
            self._balancing = False

    def update(self, meas: Measurement, ref: RefSample) -> AttitudeCommand:
        self.complete_sample()
        t = float(meas.t_s)
        if self._last_cmd is not None and self._t_last_s is not None and t <= self._t_last_s:
            return self._last_cmd
        c = self.config
        g, L = c.gravity_m_s2, c.pendulum_length_m
        x, y, z = meas.pos_m.tolist()
        r, s = float(meas.r_m), float(meas.s_m)
        quat = meas.quat_wxyz.tolist()
        yaw_m = yaw_of(quat)
        pendulum_ok = (
            not c.no_pendulum and meas.pendulum_valid and math.isfinite(r) and math.isfinite(s)
        )
        first = self._t_last_s is None
        self._t_last_s = t
        if self._yaw_setpoint_rad is None:
            self._yaw_setpoint_rad = yaw_m
        if first:
            self._xh.reset(t, x)
            self._yh.reset(t, y)
        n_x, n_y, n_z = frames.thrust_axis(quat)
        if pendulum_ok and c.pendulum.lever_compensation:
            # the same lever-arm compensated pendulum output as the cascade (cascade.py)
            r, s = r + 0.75 * c.pivot_offset_m * n_x, s + 0.75 * c.pivot_offset_m * n_y
        if self._delay_estimator is not None:
            tilt_x, tilt_y = measured_virtual_tilt(n_x, n_y, n_z)
            self._delay_estimator.defer(t, tilt_x, tilt_y)
        if pendulum_ok and self._t_filter_s is None:
            for kf, (p, q) in zip(self._kf, ((r, x), (s, y)), strict=True):
                kf.state = np.array([p, 0.0, q, 0.0])
            for td, val in zip(self._tds, (r, x, s, y), strict=True):
                td.reset(val)
            self._t_filter_s = t
            self._gate.due(t)
            for kf, pred in zip(self._kf, self._predicted, strict=True):
                pred[:] = kf.state

        if (
            not self._balancing
            and self._requested
            and pendulum_ok
            and abs(r) < c.switch_on_window_m
            and abs(s) < c.switch_on_window_m
        ):
            self._balancing = True

        if self._hover_gate.due(t):
            self._xh.update(t, x)
            self._yh.update(t, y)
            if not self._balancing:
                self._v = hover_tilt(ref, (self._xh, self._yh), c)

        filter_ready = self._t_filter_s is not None and t > self._t_filter_s
        if pendulum_ok and filter_ready and self._gate.due(t):
            self._filter(t, (r, x, s, y))
            if self._balancing:
                u = []
                pairs = zip(self._predicted, self.axis_gain, strict=True)
                for k, (pred, kgain) in enumerate(pairs):
                    pos, vel, acc = ref.axis(k)
                    u_ff = acc / g
                    target = np.array([L * u_ff, 0.0, pos, vel])
                    u.append(u_ff - float(kgain @ (pred - target)))
                v = limit_tilt(u[0], u[1], c.tilt_limit_rad)
                if c.tilt_rate_limit_rad_s is not None and self._t_cmd_s is not None:
                    v = limit_tilt_rate(v, self._v, c.tilt_rate_limit_rad_s * (t - self._t_cmd_s))
                self._v = v
            self._t_cmd_s = t

        v_x, v_y = self._v
        if self._delay_estimator is not None:
            self._delay_estimator.defer_command(t, v_x, v_y)
        self._history[0].record(t, v_x)
        self._history[1].record(t, v_y)
        cmd = vehicle_command(
            t,
            self._v,
            z,
            ref,
            hover=(self._xh, self._yh),
            altitude=self._alt,
            config=c,
            yaw_measured_rad=yaw_m,
            yaw_setpoint_rad=self._yaw_setpoint_rad,
        )
        self._last_cmd = cmd
        return cmd

    def _set_horizon(self, horizon_s: float) -> None:
        if horizon_s == self._horizon_s:
            return
        self._horizon_s = horizon_s
        # the loops driven by the tilt command; the altitude loop (thrust) keeps its own
        for loop in (self._xh, self._yh):
            loop.set_horizon(horizon_s)

    def _filter(self, t: float, values: tuple[float, float, float, float]) -> None:
        c = self.config
        assert self._t_filter_s is not None
        t_prev = self._t_filter_s
        dt = t - t_prev
        self._t_filter_s = t
        method = c.delay.method
        tau = c.delay.latency_s
        horizon = self._horizon_s
        if method == "td":
            vals = []
            for td, val in zip(self._tds, values, strict=True):
                td.update(val, dt)
                vals.append(td.predict(tau))
            values = (vals[0], vals[1], vals[2], vals[3])
        shift = horizon if method == "model" else 0.0
        for k, (kf, hist) in enumerate(zip(self._kf, self._history, strict=True)):
            u_mean = hist.mean(t_prev - shift, t - shift)
            kf.update(values[2 * k], values[2 * k + 1], u_mean, dt)
            if method == "model" and horizon > 0.0:
                self._predicted[k] = kf.propagate(hist.segments(t - horizon, t))
            else:
                self._predicted[k] = kf.state.copy()

    def estimates(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for axis, (p, q) in enumerate((("r", "x"), ("s", "y"))):
            st = self._kf[axis].state
            out[f"{p}_z1"], out[f"{p}_z2"] = float(st[0]), float(st[1])
            out[f"{q}_z1"], out[f"{q}_z2"] = float(st[2]), float(st[3])
        out.update(self._alt.estimates())
        out["balancing"] = 1.0 if self._balancing else 0.0
        out["loop_delay_s"] = self._horizon_s
        return out
