"""Second-order linear ADRC loop: observer + state-error feedback, with delay compensation.

Plant ÿ = f + b·u. Law (the paper's Eq. 16/22 as corrected in docs/control.md):

    u = (k_p (ref - ẑ1) + k_d (ref_dot - ẑ2) + ref_ddot - ẑ3) / b,  k_p = ω_c², k_d = 2ω_c

where ẑ is the observer's state, or the state predicted over the loop delay (method
"model", `predictor.py`), and the observer is fed the measurement (method "model" /
"none") or the paper's TD prediction ŷ = ỹ + τ̂ dỹ/dt (method "td", `td.py`). The
observer always receives the *applied* input acceleration b·u after saturation (`apply`),
so limits do not wind it up. `b` may change every sample (the adaptive b_r, b_s).
"""

from __future__ import annotations

from gcs.control.config import DelayCompensationConfig, Discretisation, LoopBandwidths
from gcs.control.eso import ExtendedStateObserver
from gcs.control.predictor import InputHistory, predict
from gcs.control.td import TrackingDifferentiator


class LADRCLoop:
    """One channel: measured y, input gain b, command u (with optional limits)."""

    def __init__(
        self,
        bandwidths: LoopBandwidths,
        delay: DelayCompensationConfig,
        discretisation: Discretisation = "zoh",
        linear_gain_1_s2: float = 0.0,
        model_stiffness_1_s2: float = 0.0,
        u_limits: tuple[float, float] | None = None,
    ) -> None:
        self.period_s = bandwidths.period_s
        self.kp = bandwidths.omega_c_rad_s**2
        self.kd = 2.0 * bandwidths.omega_c_rad_s
        self.eso = ExtendedStateObserver(
            bandwidths.omega_o_rad_s, self.period_s, discretisation, model_stiffness_1_s2
        )
        self.method = delay.method
        self.latency_s = delay.latency_s
        self.horizon_s = delay.horizon_s if delay.method == "model" else 0.0
        self.attitude_tau_s = delay.attitude_time_constant_s
        self._w_measured_last: float | None = None
        self.linear_gain_1_s2 = float(linear_gain_1_s2)
        self.u_limits = u_limits
        self.td = TrackingDifferentiator(delay.td_r0_m_s2, delay.td_h0_s, self.period_s)
        self.history = InputHistory(keep_s=delay.max_horizon_s + 4.0 * self.period_s)
        self._t_last_s: float | None = None
        self.state = (0.0, 0.0, 0.0)

    @property
    def initialised(self) -> bool:
        return self._t_last_s is not None

    def reset(
        self, t_s: float, y: float, y_dot: float = 0.0, f: float = 0.0, w_hold: float = 0.0
    ) -> None:
        """Start (or restart) the channel at a known state with input w_hold applied."""
        self.eso.reset(y, y_dot, f)
        self.td.reset(y, y_dot)
        self.history.reset(w_hold)
        self._t_last_s = float(t_s)
        self.state = (float(y), float(y_dot), float(f))

    def set_horizon(self, horizon_s: float) -> None:
        """Predict over `horizon_s` from now on (method "model"; the measured loop delay)."""
        if self.method == "model":
            self.horizon_s = min(float(horizon_s), self.history.keep_s - 4.0 * self.period_s)

    def match_output(
        self, u_now: float, b: float, ref: float, ref_dot: float = 0.0, ref_ddot: float = 0.0
    ) -> None:
        """Bumpless engage: shift the disturbance estimate so the law outputs `u_now` now.

        The observer then pulls ẑ3 back to the true disturbance at its own bandwidth,
        so the command moves away from `u_now` smoothly instead of jumping.
        """
        y, v, f = self.state
        f_new = self.kp * (ref - y) + self.kd * (ref_dot - v) + ref_ddot - b * u_now
        self.eso.shift_disturbance(f_new - f)
        self.state = (y, v, f_new)

    def update(
        self, t_s: float, y: float, w_measured: float | None = None
    ) -> tuple[float, float, float]:
        """Feed a measurement taken at `t_s`; returns the state the law acts on: with the
        "model" predictor, (y, ẏ) run forward over the horizon and the total disturbance
        there (its stiffness term a·y at the predicted y).

        `w_measured` (method "model" only): the input acceleration measured together
        with y (the pendulum loops: b times the vehicle's *measured* tilt). The observer
        then uses it instead of the delayed command, so attitude-loop lag and rate limits
        cannot mislead it, and the prediction starts from it: the difference between the
        measured and the modelled input decays with `attitude_time_constant_s`.
        """
        if self._t_last_s is None:
            self.reset(t_s, y)
            self._w_measured_last = w_measured
            return self.state
        dt = t_s - self._t_last_s
        if dt <= 0.0:
            return self.state
        mismatch = 0.0
        if self.method == "model":
            t0, t1 = self._t_last_s - self.horizon_s, t_s - self.horizon_s
            if w_measured is not None and self._w_measured_last is not None:
                w = 0.5 * (self._w_measured_last + w_measured)
                mismatch = w_measured - self.history.value_at(t1)
            else:
                w = self.history.mean(t0, t1)
            self._w_measured_last = w_measured
            self.eso.update(y, w, dt)
        elif self.method == "td":
            self.td.update(y, dt)
            w = self.history.mean(self._t_last_s, t_s)
            self.eso.update(self.td.predict(self.latency_s), w, dt)
        else:
            self.eso.update(y, self.history.mean(self._t_last_s, t_s), dt)
        self._t_last_s = t_s
        z1, z2, z3 = self.eso.state
        if self.method == "model" and self.horizon_s > 0.0:
            z1_now = z1
            z1, z2 = predict(
                self.history,
                t_s - self.horizon_s,
                t_s,
                z1,
                z2,
                z3,
                self.linear_gain_1_s2,
                mismatch,
                self.attitude_tau_s,
            )
            # The law cancels the disturbance the command will meet: its stiffness part
            # a·z1 where the prediction ends, not where the measurement was.
            z3 += self.linear_gain_1_s2 * (z1 - z1_now)
        self.state = (z1, z2, z3)
        return self.state

    def control(self, ref: float, ref_dot: float, b: float, ref_ddot: float = 0.0) -> float:
        """The LADRC law on the current state (unsaturated unless u_limits were given)."""
        y, v, f = self.state
        if self.horizon_s > 0.0:
            # the state was predicted to when the command lands: compare it with the
            # reference of that moment, not of now
            h = self.horizon_s
            ref, ref_dot = ref + h * ref_dot + 0.5 * h * h * ref_ddot, ref_dot + h * ref_ddot
        u = (self.kp * (ref - y) + self.kd * (ref_dot - v) + ref_ddot - f) / b
        if self.u_limits is not None:
            u = min(max(u, self.u_limits[0]), self.u_limits[1])
        return u

    def apply(self, t_s: float, w_applied: float) -> None:
        """Record the input acceleration b·u actually applied from `t_s` on."""
        self.history.record(t_s, w_applied)
