"""The paper's three-loop cascade linear ADRC (Section 3), run from mocap time stamps.

- Middle (pendulum) loop, Eq. 13-19, `pendulum.rate_hz` (100 Hz): r̈ = b_r v_x + f_r,
  s̈ = b_s v_y + f_s with b_r = -¾g ζ²/(L² - s²), b_s = -¾g ζ²/(L² - r²) from the
  measured (r, s) every sample. v = (ẍ, ÿ)/g are the world-frame virtual tilts; at yaw 0
  v_x = tan θ and v_y = -tan φ / cos θ, so this is the paper's pair (tan θ, tan φ) with its
  1/cos θ factor moved from b_s into the mapping (`attitude.py`), which also handles yaw.
- Outer (position) loop, Eq. 20-23, `position.rate_hz` (50 Hz): ẍ = b_x r_d + f_x with
  b_x = +g/ζ. Sign: Eq. 4 at r̈ ≈ 0, s = 0 gives ¾(ζ²/L²) ẍ = ¾ r ζ g / L², i.e.
  ẍ = g r / ζ: to accelerate towards +x the pendulum must lean towards +x. The paper's
  printed -g/ζ makes the outer loop positive feedback (`tests/test_control_cascade.py`).
  The reference's velocity, acceleration, jerk and snap feed forward; by default the
  observer tracks the flat output x + 4r/3 instead of x; optionally the derivatives of
  r_d feed the middle loop (`position_loop.OuterAxis`, `PositionLoopConfig`).
- Altitude: an independent LADRC commanding collective thrust (`attitude.AltitudeLoop`).
- Switch-on (Section 4.2): until |r|, |s| < `switch_on_window_m` the vehicle holds
  position without balancing (`no_pendulum_position` loop driving attitude directly);
  then the cascade engages bumplessly (the first command equals the last hover command).
  Balancing turned off (the pendulum fallen or lost) hands back to that loop starting
  level: the catch's last command (up to the tilt limit) is no hover command, and held
  on it the vehicle ran out of the geofence after a lost knock.
- `no_pendulum=True`: only that position loop; the pendulum is ignored.
"""

from __future__ import annotations

import math

from gcs.control.attitude import (
    AltitudeLoop,
    RateGate,
    hover_tilt,
    limit_tilt,
    limit_tilt_rate,
    measured_virtual_tilt,
    smooth_tilt,
    vehicle_command,
    yaw_of,
)
from gcs.control.config import ControllerConfig
from gcs.control.delay_estimator import DeferredDelayFit, LoopDelayEstimator
from gcs.control.ladrc import LADRCLoop
from gcs.control.mocap_noise import MocapNoise
from gcs.control.position_loop import OuterAxis
from gcs.core import frames
from gcs.core.types import AttitudeCommand, Measurement, RefSample

# b_r, b_s, b_x are evaluated with ζ² no smaller than this fraction of L² (a 60° lean).
_MIN_ZETA_SQ_FRACTION = 0.25


class PendulumGains:
    """The adaptive input gains of Eq. 15/17/21 from a measured (r, s).

    `lever_gain` k divides b_x: with lever compensation the outer loop's lean is the
    middle loop's r + ¾·d·n_x, for which ẍ = g/(ζ·k)·lean (`position_loop`).
    """

    def __init__(self, length_m: float, gravity_m_s2: float, lever_gain: float = 1.0) -> None:
        self.length_m = length_m
        self.gravity_m_s2 = gravity_m_s2
        self.lever_gain = lever_gain
        self.update(0.0, 0.0)

    def update(self, r_m: float, s_m: float) -> None:
        L2 = self.length_m**2
        floor = _MIN_ZETA_SQ_FRACTION * L2
        zeta_sq = max(L2 - r_m * r_m - s_m * s_m, floor)
        g = self.gravity_m_s2
        self.b_r = -0.75 * g * zeta_sq / max(L2 - s_m * s_m, floor)
        self.b_s = -0.75 * g * zeta_sq / max(L2 - r_m * r_m, floor)
        self.b_x = g / (math.sqrt(zeta_sq) * self.lever_gain)


class CascadeADRC(DeferredDelayFit):
    """Cascade LADRC: `update(meas, ref) -> AttitudeCommand` once per mocap sample."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = config if config is not None else ControllerConfig()
        self.reset()

    # --- lifecycle -------------------------------------------------------------------

    def reset(self) -> None:
        c = self.config
        disc = c.eso_discretisation
        pendulum_pole_1_s2 = 0.75 * c.gravity_m_s2 / c.pendulum_length_m
        stiffness = pendulum_pole_1_s2 if c.pendulum.model_assisted else 0.0
        lever = c.pivot_offset_m if c.pendulum.lever_compensation else 0.0
        self._lever_gain = 1.0 + pendulum_pole_1_s2 * lever / c.gravity_m_s2
        self._r = LADRCLoop(c.pendulum, c.delay, disc, pendulum_pole_1_s2, stiffness)
        self._s = LADRCLoop(c.pendulum, c.delay, disc, pendulum_pole_1_s2, stiffness)
        self._x = OuterAxis(c, self._lever_gain)
        self._y = OuterAxis(c, self._lever_gain)
        self._xh = LADRCLoop(c.no_pendulum_position, c.delay, disc)
        self._yh = LADRCLoop(c.no_pendulum_position, c.delay, disc)
        self._alt = AltitudeLoop(c.altitude, c.delay, disc, c.gravity_m_s2)
        self._delay_estimator = LoopDelayEstimator(c.delay) if c.delay.horizon_measured else None
        self._middle_gate = RateGate(c.pendulum.rate_hz)
        self._outer_gate = RateGate(c.position.rate_hz)
        self._hover_gate = RateGate(c.no_pendulum_position.rate_hz)
        self._gains = PendulumGains(c.pendulum_length_m, c.gravity_m_s2, self._lever_gain)
        self._requested = c.auto_engage and not c.no_pendulum
        self._balancing = False
        self._yaw_setpoint_rad: float | None = c.yaw_setpoint_rad
        self._t_last_s: float | None = None
        self._t_middle_s: float | None = None
        self._v = (0.0, 0.0)
        self._pendulum_ref_m = (0.0, 0.0)
        self._engaged_at: tuple[float, tuple[float, float]] = (0.0, (0.0, 0.0))
        self._last_cmd: AttitudeCommand | None = None
        self._hover_pending: tuple[float, float, float] | None = None
        self._noise = MocapNoise(prior_m=0.0)  # the base smoothing until measured

    @property
    def balancing(self) -> bool:
        """True while the pendulum loops are engaged (after the switch-on rule)."""
        return self._balancing

    def set_balancing(self, enabled: bool) -> None:
        """Request balancing (engages once |r|, |s| < window) or drop back to hovering."""
        if self.config.no_pendulum:
            enabled = False
        self._requested = bool(enabled)
        if not enabled and self._balancing:
            self._run_pending_hover()
            self._disengage()

    # --- the step ----------------------------------------------------------------------

    def update(self, meas: Measurement, ref: RefSample) -> AttitudeCommand:
        self.complete_sample()
        t = float(meas.t_s)
        if self._last_cmd is not None and self._t_last_s is not None and t <= self._t_last_s:
            return self._last_cmd
        c = self.config
        x, y, z = meas.pos_m.tolist()
        quat = meas.quat_wxyz.tolist()
        yaw_m = yaw_of(quat)
        r, s = float(meas.r_m), float(meas.s_m)
        pendulum_ok = (
            not c.no_pendulum and meas.pendulum_valid and math.isfinite(r) and math.isfinite(s)
        )
        n_x, n_y, n_z = frames.thrust_axis(quat)
        if pendulum_ok and c.pendulum.lever_compensation:
            lever = 0.75 * c.pivot_offset_m
            r_obs, s_obs = r + lever * n_x, s + lever * n_y
        else:
            r_obs, s_obs = r, s
        # the measured virtual tilt (ẍ, ÿ)/g of level flight
        tilt_x, tilt_y = measured_virtual_tilt(n_x, n_y, n_z)
        first = self._t_last_s is None
        self._t_last_s = t
        if self._yaw_setpoint_rad is None:
            self._yaw_setpoint_rad = yaw_m
        if first:
            self._xh.reset(t, x)
            self._yh.reset(t, y)
        if pendulum_ok:
            self._gains.update(r, s)
            if not self._r.initialised:
                self._r.reset(t, r_obs)
                self._s.reset(t, s_obs)
        gains = self._gains
        b_r, b_s = gains.b_r * self._lever_gain, gains.b_s * self._lever_gain

        if (
            not self._balancing
            and self._requested
            and pendulum_ok
            and abs(r) < c.switch_on_window_m
            and abs(s) < c.switch_on_window_m
        ):
            self._engage(t, r_obs, s_obs)

        if self._hover_gate.due(t):
            if self._balancing:
                # kept warm for a bumpless switch back, not needed for this command
                self._hover_pending = (t, x, y)
            else:
                self._xh.update(t, x)
                self._yh.update(t, y)
                limit = self._alt.tilt_limit_rad(c.tilt_limit_rad)
                self._v = hover_tilt(ref, (self._xh, self._yh), c, limit)

        # A frame without the pendulum (occluded, or refused by the station's plausibility
        # gate) holds the outer loop: its observers take (r, s) and a NaN would stay in them.
        if self._balancing and pendulum_ok and self._outer_gate.due(t):
            self._outer_step(t, x, y, r_obs, s_obs, ref)

        middle_due = self._middle_gate.due(t) if pendulum_ok else False
        if self._delay_estimator is not None and (middle_due or not pendulum_ok):
            self._delay_estimator.defer(t, tilt_x, tilt_y)

        if middle_due:
            self._noise.update(t, r, s)
            measured = c.delay.method == "model" and c.delay.measured_tilt_input
            self._r.update(t, r_obs, b_r * tilt_x if measured else None)
            self._s.update(t, s_obs, b_s * tilt_y if measured else None)
            if self._balancing:
                r_d, r_d_rate, r_d_acc = self._x.reference_at(t)
                s_d, s_d_rate, s_d_acc = self._y.reference_at(t)
                self._pendulum_ref_m = (r_d, s_d)
                u_r = self._r.control(r_d, r_d_rate, b_r, r_d_acc)
                u_s = self._s.control(s_d, s_d_rate, b_s, s_d_acc)
                v = limit_tilt(u_r, u_s, self._alt.tilt_limit_rad(c.tilt_limit_rad))
                v = self._blend(t, v)
                smoothing_s = c.tilt_smoothing_at(self._noise.sigma_m)
                if smoothing_s is not None and self._t_middle_s is not None:
                    v = smooth_tilt(v, self._v, t - self._t_middle_s, smoothing_s)
                if c.tilt_rate_limit_rad_s is not None and self._t_middle_s is not None:
                    step = c.tilt_rate_limit_rad_s * (t - self._t_middle_s)
                    v = limit_tilt_rate(v, self._v, step)
                self._v = v
            self._t_middle_s = t
            if self._balancing and c.position.observer_input == "pendulum":
                self._x.loop.apply(t, gains.b_x * r_obs)
                self._y.loop.apply(t, gains.b_x * s_obs)

        v_x, v_y = self._v
        if self._delay_estimator is not None:
            self._delay_estimator.defer_command(t, v_x, v_y)
        if pendulum_ok:
            self._r.apply(t, b_r * v_x)
            self._s.apply(t, b_s * v_y)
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

    def complete_sample(self) -> None:
        """The sample's work the command does not wait for: the hover loops' observer
        update while balancing, then the loop-delay fit (`DeferredDelayFit`)."""
        self._run_pending_hover()
        super().complete_sample()

    def _run_pending_hover(self) -> None:
        # Bit for bit what running it in `update` gave: the inputs applied since (at the
        # same time stamp) are not inside the intervals the update reads.
        pending = self._hover_pending
        if pending is not None:
            self._hover_pending = None
            t, x, y = pending
            self._xh.update(t, x)
            self._yh.update(t, y)

    def _set_horizon(self, horizon_s: float) -> None:
        if horizon_s == self._r.horizon_s:
            return
        # the loops driven by the tilt command; the outer loops (fed the measured lean)
        # keep no horizon and the altitude loop (thrust) the configured one
        for loop in (self._r, self._s, self._xh, self._yh):
            loop.set_horizon(horizon_s)

    def _outer_step(self, t: float, x: float, y: float, r: float, s: float, ref: RefSample):
        c = self.config
        gains = self._gains
        # the lean's rate at this sample, as the outer states are (the middle loop's
        # `state` is predicted over the loop delay)
        r_rate = self._r.eso.state[1]
        s_rate = self._s.eso.state[1]
        flat_x = flat_y = None
        if ref.preview is not None and c.position.reference_preview and self._x.lean_gain_s2:
            flat = ref.preview.flat_target(self._x.lean_gain_s2)
            flat_x, flat_y = flat.axis(0), flat.axis(1)
        r_d = self._x.step(t, x, r, r_rate, *ref.axis(0), gains.b_x, flat_x)
        s_d = self._y.step(t, y, s, s_rate, *ref.axis(1), gains.b_x, flat_y)
        limit = c.position.pendulum_ref_limit_m
        clipped = math.hypot(r_d, s_d) > limit
        r_d, s_d = _limit_norm(r_d, s_d, limit)
        # A clipped reference does not move with the law's derivatives: following them
        # would drive the pendulum past the clipped lean (lost knocks).
        hold = clipped and c.position.pendulum_ref_clip_holds_derivatives
        for axis, ref_m in ((self._x, r_d), (self._y, s_d)):
            axis.ref_m = ref_m
            if hold:
                axis.ref_rate_m_s = axis.ref_acc_m_s2 = 0.0
            else:
                axis.ref_rate_m_s = axis.ff_rate_m_s + axis.fb_rate_m_s
                axis.ref_acc_m_s2 = axis.ff_acc_m_s2 + axis.fb_acc_m_s2
        if c.position.observer_input == "pendulum_ref":
            self._x.loop.apply(t, gains.b_x * r_d)
            self._y.loop.apply(t, gains.b_x * s_d)

    # --- switching ---------------------------------------------------------------------

    def _engage(self, t: float, r: float, s: float) -> None:
        """Start the cascade from the hover loop's state.

        The outer observers start from the hover loop's position and velocity with no
        disturbance; the pendulum observers have been running all along. The command is
        blended from the hover command to the cascade's (`_blend`). (Shifting the
        observers' disturbance estimates to match the outputs instead would inject a
        fictitious force that the predictor then extrapolates: the vehicle first leans
        the wrong way.)
        """
        c = self.config
        gains = self._gains
        for outer, hover, lean in ((self._x, self._xh, r), (self._y, self._yh, s)):
            pos, vel, _ = hover.state
            outer.reset(t, pos, vel, lean)
            w = gains.b_x * lean if c.position.observer_input == "pendulum" else 0.0
            outer.loop.apply(t, w)
        self._pendulum_ref_m = (0.0, 0.0)
        self._engaged_at = (t, self._v)
        self._outer_gate.reset()
        self._middle_gate.reset()
        self._balancing = True

    def _blend(self, t: float, v_law: tuple[float, float]) -> tuple[float, float]:
        """Bumpless engage: ramp from the hover command held at engage to the cascade's
        command over `engage_blend_s` (the observers, warm from the hover, are fed the
        blended command actually applied)."""
        t0, v0 = self._engaged_at
        blend = self.config.engage_blend_s
        if blend <= 0.0 or t - t0 >= blend:
            return v_law
        beta = (t - t0) / blend
        return (
            (1.0 - beta) * v0[0] + beta * v_law[0],
            (1.0 - beta) * v0[1] + beta * v_law[1],
        )

    def _disengage(self) -> None:
        g = self.config.gravity_m_s2
        self._xh.match_output(0.0, g, self._xh.state[0])
        self._yh.match_output(0.0, g, self._yh.state[0])
        self._balancing = False

    # --- telemetry ---------------------------------------------------------------------

    def estimates(self) -> dict[str, float]:
        """Observer states (z1 output, z2 its rate, z3 total disturbance) of every loop,
        the pendulum references and the adaptive gains."""
        out: dict[str, float] = {}
        for name, loop in (
            ("r", self._r),
            ("s", self._s),
            ("x", self._x.loop if self._balancing else self._xh),
            ("y", self._y.loop if self._balancing else self._yh),
        ):
            z1, z2, z3 = loop.eso.state
            out[f"{name}_z1"], out[f"{name}_z2"], out[f"{name}_z3"] = z1, z2, z3
        out.update(self._alt.estimates())
        out["r_ref_m"], out["s_ref_m"] = self._pendulum_ref_m
        out["b_r"], out["b_s"], out["b_x"] = self._gains.b_r, self._gains.b_s, self._gains.b_x
        out["balancing"] = 1.0 if self._balancing else 0.0
        out["loop_delay_s"] = self._r.horizon_s
        out["mocap_noise_m"] = self._noise.sigma_m
        return out


def _limit_norm(a: float, b: float, limit: float) -> tuple[float, float]:
    n = math.hypot(a, b)
    if n > limit:
        return a * limit / n, b * limit / n
    return a, b
