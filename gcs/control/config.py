"""Controller configuration: every gain in bandwidth terms, every rate, limit and delay.

Frozen dataclasses validated in `__post_init__` (a `ValueError` naming the field). The
`[control]` table of the TOML config maps onto `ControllerConfig` through
`gcs.core.config_loader.build(ControllerConfig, table, "control")`; unknown keys are a
`ConfigError` naming the dotted key. The defaults are the tuned values; why they differ
from the paper is in docs/control.md, "Why the defaults differ from the paper".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

Discretisation = Literal["zoh", "euler"]
DelayMethod = Literal["model", "td", "none"]
ControllerKind = Literal["adrc", "lqr"]
OuterObserverInput = Literal["pendulum", "pendulum_ref"]
OuterOutput = Literal["flat", "vehicle"]


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")


def _non_negative(name: str, value: float) -> None:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be >= 0 and finite, got {value!r}")


@dataclass(frozen=True)
class LoopBandwidths:
    """A second-order LADRC loop: controller bandwidth ω_c, observer bandwidth ω_o, rate.

    k_p = ω_c², k_d = 2ω_c; observer poles all at -ω_o (s-plane), z = exp(-ω_o h).
    """

    omega_c_rad_s: float
    omega_o_rad_s: float
    rate_hz: float

    def __post_init__(self) -> None:
        _positive("omega_c_rad_s", self.omega_c_rad_s)
        _positive("omega_o_rad_s", self.omega_o_rad_s)
        _positive("rate_hz", self.rate_hz)
        if self.rate_hz > 1000.0:
            raise ValueError(f"rate_hz must be <= 1000, got {self.rate_hz!r}")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class PendulumLoopConfig(LoopBandwidths):
    """Middle loop (Eq. 13-19): (r, s) -> tan(pitch), tan(roll).

    `lever_compensation`: the pivot sits `pivot_offset_m` above the vehicle's centre of
    mass, so a change of attitude moves it by d·Δn (n = R e_z) before the vehicle itself
    moves; the pendulum feels the pivot's acceleration g·n + d·n̈, whose d·n̈ part
    reverses sign above sqrt(g/d) ≈ 12 rad/s and makes any fast pendulum loop unstable.
    With lever compensation the observers track y = r + ¾·d·n_x (and s + ¾·d·n_y) from the
    *measured* attitude, for which the linearised Eq. 4 gives ÿ = (3g/4L)·r - ¾·ẍ: the
    d·n̈ term cancels exactly and the observer sees the paper's plant again (input gain
    b_r·(1 + (3g/4L)·d/g) to first order). The paper's Assumption 1 (pivot at the centre
    of mass) is `lever_compensation = false`.

    `model_assisted`: the observers carry the known 3g/4L·r term of Eq. 27 in their model
    (`ExtendedStateObserver(stiffness_1_s2=...)`), so z3 only has to hold what the
    model does not know and a lower ω_o (less noise through the predictor) suffices;
    false is the paper's pure total-disturbance ESO. Either way z3 reported in
    telemetry is the total f_r of Eq. 13.
    """

    omega_c_rad_s: float = 6.0
    omega_o_rad_s: float = 11.0
    rate_hz: float = 100.0
    lever_compensation: bool = True
    model_assisted: bool = True


@dataclass(frozen=True)
class PositionLoopConfig(LoopBandwidths):
    """Outer loop (Eq. 20-23): (x, y) -> pendulum references (r_d, s_d), b_x = +g/ζ.

    `output` is what the outer observer tracks: "vehicle" is the paper's x; "flat" is
    x + (4/3)·r, the flat output of the vehicle-and-rod pair: from the linearised Eq. 4,
    d²/dt²(x + 4r/3) = (g/L)·r exactly, so the outer plant is a clean double integrator
    in r, without the right-half-plane zero at sqrt(3g/4L) that x has (x responds to a
    fast change of r with -(4/3)·r̈ first). At rest r = 0 and the two coincide.
    `observer_input` is what the outer observer is told drives it: "pendulum_ref" is
    the paper's b_x·r_d, "pendulum" is b_x·r with the measured lean (exact for "flat").
    `pendulum_ref_derivatives` feeds dr_d/dt and d²r_d/dt² (from the outer law and the
    observers' states) to the middle loop's ref_dot/ref_ddot terms, so the middle loop
    follows r_d without lag and the two loops' poles stay where each was placed.
    Without a preview the reference enters the law with its velocity, acceleration, and
    its jerk and snap (finite differences of its acceleration at the outer rate), which
    complete the flat output's reference to first order (Ḟ_d = v + (4/3)(L/g)·j,
    F̈_d = a + (4/3)(L/g)·snap), and the first two derivatives of F̈_d (by the same
    differences) over b_x feed the middle loop as dr_d/dt and d²r_d/dt², so a circle's
    rotating lean is not lagged.
    `pendulum_ref_rate_limit_m_s` and `pendulum_ref_acc_limit_m_s2` bound the feedback
    part of those derivatives (None: unbounded). Near hover and on a circle they are a
    few cm/s and cm/s²; a knock makes them ten times larger, and following them asks
    for tilts the attitude loop cannot give at 100 ms of latency (the pendulum is lost or
    the vehicle sinks). Bounded, the middle loop follows small moves of r_d without lag
    and large ones as without the derivatives.
    `reference_preview`: with a reference known in advance (a mission; the sample's
    `preview`), the flat output's reference is the stable inversion of the whole
    trajectory (`gcs.core.reference.flat_target`) instead of the first-order
    x + (4/3)(L/g)·a of the sample alone: the vehicle flies the reference's radius on
    a fast circle and starts leaning before a step, so that it does not lag it.
    `pendulum_ref_clip_holds_derivatives`: while r_d is clipped to
    `pendulum_ref_limit_m` it is not moving, so the middle loop is given zero rate and
    acceleration for it instead of the unclipped law's.
    """

    omega_c_rad_s: float = 1.8
    omega_o_rad_s: float = 4.0
    rate_hz: float = 50.0
    # A larger limit lets the braking after a knock ask for a lean the pendulum loop
    # overshoots past the station's 30° fall limit at high latency.
    pendulum_ref_limit_m: float = 0.10
    output: OuterOutput = "flat"
    observer_input: OuterObserverInput = "pendulum"
    pendulum_ref_derivatives: bool = True
    pendulum_ref_clip_holds_derivatives: bool = True
    # Chosen with tilt_smoothing_s = 0.02 and the 52° tilt limit (docs/control.md): 0.04
    # settles the hover of ten seeds within 2.3 s and keeps the 0.01 N·s knock to 120 ms
    # of latency; wider bounds, or none, lose that knock from 50-100 ms and settle later,
    # and fly circle-fast alike (the feedback part stays inside the bounds there).
    pendulum_ref_rate_limit_m_s: float | None = 0.04
    pendulum_ref_acc_limit_m_s2: float | None = 0.04
    reference_preview: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        _positive("pendulum_ref_limit_m", self.pendulum_ref_limit_m)
        for name in ("pendulum_ref_rate_limit_m_s", "pendulum_ref_acc_limit_m_s2"):
            if getattr(self, name) is not None:
                _positive(name, getattr(self, name))
        if self.output not in ("flat", "vehicle"):
            raise ValueError(f"output {self.output!r}: expected 'flat' or 'vehicle'")
        if self.observer_input not in ("pendulum", "pendulum_ref"):
            raise ValueError(
                f"observer_input {self.observer_input!r}: expected 'pendulum' or 'pendulum_ref'"
            )


@dataclass(frozen=True)
class NoPendulumLoopConfig(LoopBandwidths):
    """Position loop that drives attitude directly (no pendulum, or before engaging)."""

    omega_c_rad_s: float = 1.5
    omega_o_rad_s: float = 6.0
    rate_hz: float = 50.0


@dataclass(frozen=True)
class AltitudeLoopConfig(LoopBandwidths):
    """Independent LADRC on z commanding collective thrust (b0 = g / hover_thrust_norm).

    `tilt_headroom_min_deg`: the cascade's tilt limit is lowered to acos(demand /
    thrust_max_norm), the tilt at which the level thrust the altitude loop asks for still
    fits under the thrust limit, so a large tilt cannot take the thrust that holds
    altitude; never below this floor (the pendulum needs tilt to stay up). None: the
    fixed `tilt_limit_deg` only.
    """

    omega_c_rad_s: float = 2.0
    omega_o_rad_s: float = 10.0
    rate_hz: float = 100.0
    hover_thrust_norm: float = 0.6
    thrust_min_norm: float = 0.05
    thrust_max_norm: float = 0.95
    # Lower the tilt limit to keep the thrust the altitude loop asks for, never below this
    # floor (deg); None: the fixed tilt_limit_deg only.
    tilt_headroom_min_deg: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("hover_thrust_norm", "thrust_min_norm", "thrust_max_norm"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 1.0):
                raise ValueError(f"{name} must be in (0, 1], got {value!r}")
        floor = self.tilt_headroom_min_deg
        if floor is not None and not (math.isfinite(floor) and 0.0 < floor < 80.0):
            raise ValueError(f"tilt_headroom_min_deg must be in (0, 80), got {floor!r}")
        if not self.thrust_min_norm < self.hover_thrust_norm < self.thrust_max_norm:
            raise ValueError(
                "need thrust_min_norm < hover_thrust_norm < thrust_max_norm, got "
                f"{self.thrust_min_norm} / {self.hover_thrust_norm} / {self.thrust_max_norm}"
            )


@dataclass(frozen=True)
class DelayCompensationConfig:
    """Latency compensation (Section 3.3 and beyond).

    method "td": the paper's Eq. 24-26, a tracking differentiator on each measured channel
    and the prediction y + τ̂·dy/dt fed to the observers. "model": a Smith-style
    predictor, the observers see the raw measurement with the command delayed by τ̂ and
    the control law acts on the model run forward over τ̂ with the commands already sent.
    "none": raw measurements, no prediction.

    `latency_s` is τ̂, the transport delay estimate (camera to vehicle, Section 3.3's
    40 ms). `actuator_lag_s` is the extra effective delay of the command hold and the
    onboard attitude loop (its step response reaches half way ~50 ms after a command
    lands); only the "model" predictor uses it, its horizon is latency_s + actuator_lag_s.

    `measured_tilt_input` ("model" only): the pendulum observers are fed b times the
    vehicle's tilt *measured* by the mocap with the same sample as (r, s), instead of the
    command sent τ̂ + lag earlier; the prediction then starts from that measured tilt,
    its difference from the modelled one decaying with `attitude_time_constant_s`
    (large, rate-limited attitude moves lag more than the small-signal 50 ms).

    `estimate_horizon` ("model" only): the horizon starts at latency_s + actuator_lag_s
    and is then measured in flight (`delay_estimator.LoopDelayEstimator`): the delay
    from a tilt command sent to that tilt seen in the mocap, which is exactly what the
    predictor runs over, searched in `horizon_range_s` over the last
    `estimate_window_s`, moving at most `estimate_slew` seconds per second.
    """

    @property
    def horizon_s(self) -> float:
        """Initial (or fixed) prediction horizon of the "model" method."""
        return self.latency_s + self.actuator_lag_s

    @property
    def horizon_measured(self) -> bool:
        """True when the loops' horizon follows the in-flight estimate."""
        return self.method == "model" and self.estimate_horizon

    @property
    def max_horizon_s(self) -> float:
        """The longest horizon the loops may be asked to predict over."""
        if self.horizon_measured:
            return max(self.horizon_s, self.horizon_range_s[1])
        return self.horizon_s

    method: DelayMethod = "model"
    latency_s: float = 0.040
    actuator_lag_s: float = 0.050
    attitude_time_constant_s: float = 0.05
    measured_tilt_input: bool = True
    td_r0_m_s2: float = 300.0
    td_h0_s: float = 0.02
    estimate_horizon: bool = True
    horizon_range_s: tuple[float, float] = (0.04, 0.25)
    estimate_window_s: float = 0.5
    estimate_slew: float = 0.2
    # Start-up of the horizon estimate: for its first `estimate_startup_s` of data the fit
    # runs over `estimate_startup_window_s` and moves at `estimate_startup_slew` s/s, so the
    # horizon has reached the measured loop delay before the catch of the starting lean is
    # over; 0 s: the steady window and slew from the start.
    estimate_startup_s: float = 2.0
    estimate_startup_window_s: float = 0.25
    estimate_startup_slew: float = 1.0

    def __post_init__(self) -> None:
        lo, hi = self.horizon_range_s
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi <= 0.5):
            raise ValueError(
                f"horizon_range_s must be 0 < lo < hi <= 0.5, got {self.horizon_range_s!r}"
            )
        _positive("estimate_window_s", self.estimate_window_s)
        _positive("estimate_slew", self.estimate_slew)
        _non_negative("estimate_startup_s", self.estimate_startup_s)
        _positive("estimate_startup_window_s", self.estimate_startup_window_s)
        _positive("estimate_startup_slew", self.estimate_startup_slew)
        if self.method not in ("model", "td", "none"):
            raise ValueError(f"method {self.method!r}: expected 'model', 'td' or 'none'")
        _non_negative("latency_s", self.latency_s)
        if self.latency_s > 0.5:
            raise ValueError(f"latency_s must be <= 0.5, got {self.latency_s!r}")
        _non_negative("actuator_lag_s", self.actuator_lag_s)
        if self.actuator_lag_s > 0.5:
            raise ValueError(f"actuator_lag_s must be <= 0.5, got {self.actuator_lag_s!r}")
        _non_negative("attitude_time_constant_s", self.attitude_time_constant_s)
        _positive("td_r0_m_s2", self.td_r0_m_s2)
        _positive("td_h0_s", self.td_h0_s)


@dataclass(frozen=True)
class LQRConfig:
    """The Section 4.1 baseline: Q over [r ṙ s ṡ x ẋ y ẏ], R over [tan θ, -tan φ].

    The continuous-time gain (scipy's CARE) is applied at `rate_hz`; velocities come
    from a steady-state Kalman filter of the Eq. 27 model (process noise: white
    acceleration `process_accel_sigma_m_s2` on every velocity; measurement noise
    `meas_sigma_m` on r, s, x, y).
    """

    q_diag: tuple[float, float, float, float, float, float, float, float] = (
        10.0, 0.0, 10.0, 0.0, 1.0, 0.0, 1.0, 0.0,
    )  # fmt: skip
    r_diag: tuple[float, float] = (1.0, 1.0)
    rate_hz: float = 100.0
    process_accel_sigma_m_s2: float = 0.3
    meas_sigma_m: float = 0.003

    def __post_init__(self) -> None:
        if len(self.q_diag) != 8 or any(not (math.isfinite(q) and q >= 0) for q in self.q_diag):
            raise ValueError(f"q_diag must be 8 numbers >= 0, got {self.q_diag!r}")
        if len(self.r_diag) != 2 or any(not (math.isfinite(r) and r > 0) for r in self.r_diag):
            raise ValueError(f"r_diag must be 2 positive numbers, got {self.r_diag!r}")
        _positive("rate_hz", self.rate_hz)
        _positive("process_accel_sigma_m_s2", self.process_accel_sigma_m_s2)
        _positive("meas_sigma_m", self.meas_sigma_m)


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the ground station's control laws need (the `[control]` TOML table)."""

    controller: ControllerKind = "adrc"
    pendulum_length_m: float = 0.39
    pivot_offset_m: float = 0.07
    gravity_m_s2: float = 9.81
    # After a knock the vehicle must out-accelerate the falling rod: at 45° it leans at
    # the limit ~0.4 s, gains ~4 m/s and stops just beyond the 3 m geofence. 52° is
    # about where the 0.95 thrust limit still holds the bundled vehicle's altitude
    # (acos(0.6 / 0.95) ≈ 51°) and shortens the catch (docs/control.md, "Knocks").
    tilt_limit_deg: float = 52.0
    tilt_rate_limit_rad_s: float | None = 8.0
    # Mocap noise through the observers makes the tilt command chatter from sample to
    # sample; the onboard attitude loop turns each jump into a torque spike and the mixer,
    # which keeps roll and pitch first, takes it from the collective thrust (the vehicle
    # sinks). A first-order low-pass of this time constant on the cascade's tilt command
    # (before the rate limit); None: unfiltered. 20 ms: with the reference derivatives fed
    # to the middle loop, 10 ms let 8 of 200 Monte Carlo flights sink (docs/control.md).
    tilt_smoothing_s: float | None = 0.02
    # The chatter grows with the mocap noise: above this noise (one sigma of the
    # pendulum's (r, s) as the station measures it in flight, `mocap_noise.py`) the
    # smoothing's time constant grows as the noise squared (the same command noise), up
    # to `tilt_smoothing_max_s`. None: `tilt_smoothing_s` whatever the noise.
    tilt_smoothing_noise_mm: float | None = 0.9
    tilt_smoothing_max_s: float = 0.04
    yaw_setpoint_rad: float | None = None
    switch_on_window_m: float = 0.03
    engage_blend_s: float = 0.1
    auto_engage: bool = True
    no_pendulum: bool = False
    eso_discretisation: Discretisation = "zoh"
    pendulum: PendulumLoopConfig = field(default_factory=PendulumLoopConfig)
    position: PositionLoopConfig = field(default_factory=PositionLoopConfig)
    no_pendulum_position: NoPendulumLoopConfig = field(default_factory=NoPendulumLoopConfig)
    altitude: AltitudeLoopConfig = field(default_factory=AltitudeLoopConfig)
    delay: DelayCompensationConfig = field(default_factory=DelayCompensationConfig)
    lqr: LQRConfig = field(default_factory=LQRConfig)

    def tilt_smoothing_at(self, noise_m: float) -> float | None:
        """The tilt command's smoothing time constant (s) at a measured mocap noise
        (one sigma, m)."""
        base = self.tilt_smoothing_s
        ref_mm = self.tilt_smoothing_noise_mm
        if base is None or ref_mm is None:
            return base
        scaled = base * (1e3 * noise_m / ref_mm) ** 2
        return min(max(scaled, base), max(self.tilt_smoothing_max_s, base))

    def __post_init__(self) -> None:
        if self.controller not in ("adrc", "lqr"):
            raise ValueError(f"controller {self.controller!r}: expected 'adrc' or 'lqr'")
        if self.eso_discretisation not in ("zoh", "euler"):
            raise ValueError(
                f"eso_discretisation {self.eso_discretisation!r}: expected 'zoh' or 'euler'"
            )
        _positive("pendulum_length_m", self.pendulum_length_m)
        _non_negative("pivot_offset_m", self.pivot_offset_m)
        _positive("gravity_m_s2", self.gravity_m_s2)
        if not (math.isfinite(self.tilt_limit_deg) and 0.0 < self.tilt_limit_deg < 80.0):
            raise ValueError(f"tilt_limit_deg must be in (0, 80), got {self.tilt_limit_deg!r}")
        if self.tilt_rate_limit_rad_s is not None:
            _positive("tilt_rate_limit_rad_s", self.tilt_rate_limit_rad_s)
        if self.tilt_smoothing_s is not None:
            _positive("tilt_smoothing_s", self.tilt_smoothing_s)
        if self.tilt_smoothing_noise_mm is not None:
            _positive("tilt_smoothing_noise_mm", self.tilt_smoothing_noise_mm)
        _positive("tilt_smoothing_max_s", self.tilt_smoothing_max_s)
        if self.yaw_setpoint_rad is not None and not math.isfinite(self.yaw_setpoint_rad):
            raise ValueError(f"yaw_setpoint_rad must be finite, got {self.yaw_setpoint_rad!r}")
        _positive("switch_on_window_m", self.switch_on_window_m)
        _non_negative("engage_blend_s", self.engage_blend_s)
        if self.switch_on_window_m >= self.pendulum_length_m:
            raise ValueError("switch_on_window_m must be smaller than pendulum_length_m")
        if self.pendulum.omega_c_rad_s <= self.position.omega_c_rad_s:
            raise ValueError(
                "pendulum.omega_c_rad_s must exceed position.omega_c_rad_s "
                "(the cascade needs time-scale separation)"
            )

    @property
    def tilt_limit_rad(self) -> float:
        return math.radians(self.tilt_limit_deg)
