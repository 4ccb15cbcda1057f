"""The knock an ideal controller survives: the bound the knock-impulse sweep is measured against.

"Ideal" means delay-free, full-state and limited only by the vehicle's actuators. It is
computed two ways, and the sweep reports both:

1. Closed form (the capture region of the linearised pendulum). With the pivot's
   horizontal acceleration a as the input, the rod's tilt φ obeys
   φ̈ = λ²φ - (3/4L)·a, λ = sqrt(3g/4L) (uniform rod, L pivot to centre of mass, Eq. 27).
   Its unstable mode ξ = φ + φ̇/λ obeys ξ̇ = λ(ξ - a/g), so with |a| <= a_max the
   pendulum can be brought back iff |ξ| < a_max/g. A knock J at the centre of mass with
   the (much heavier) vehicle as a fixed pivot gives φ̇0 = 3J/(4 m_p L) (angular impulse
   J·L about the pivot over the rod's 4/3 m_p L²), hence

       J_max = (4 m_p L λ / 3) · (a_max / g)      ≈ 0.041 N·s for Table I, a_max = 13.1 m/s².

   `planar_capture_impulse_Ns` checks it numerically on the planar pendulum (linearised:
   it must agree; nonlinear sin/cos: a little lower).

2. Simulated: bisection (two grid refinements of a batch) on the full nonlinear simulator
   (`vehicle_sim.batch.BatchSim`: the reaction on the vehicle, the onboard attitude loop,
   motor lag and motor speed limits) with `IdealStateFeedback`: truth state at every
   1 kHz physics step, no transport delay, a saturated LQR per axis on
   [r, ṙ, x, ẋ, θ, θ̇, θ̈] (the pendulum, the position and the onboard attitude loop with
   its motor lag, `axis_model`). A knock counts as survived when the pendulum never
   passes 45°, the vehicle stays in the geofence and |r|, |s| are back under 10 mm at
   the end of the horizon. This is one good delay-free design, so a lower estimate of
   the ideal; it comes out well below (1) because the vehicle needs ~120 ms to tilt to
   45° (torque-limited attitude loop) and loses altitude while it leans, which (1)
   ignores. (1) is the upper estimate.

At a transport latency τ. A controller whose measurements and commands take τ to go
round cannot answer a knock before τ has passed, however good its predictor: the knock
is news. After τ a perfect predictor knows the state exactly, so the ideal controller
at latency τ is the delay-free one *blind for τ* after the knock: the command computed
just before the knock is held for τ, then the same feedback on the truth. While blind the pivot does
not accelerate and ξ̇ = λξ, so ξ grows by e^{λτ} and the closed form becomes
J_max(τ) = J_max·e^{-λτ} (0.84 at 40 ms on Table I's rod); the planar bisection and the
simulated bound are computed blind in the same way. A controller with latency τ is fairly
compared with these; the delay-free figures say what the latency itself costs.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.linalg import solve_continuous_are

from gcs.core.frames import euler_to_quat, quat_to_euler
from gcs.core.geofence import LOWEST_FLIGHT_Z_M, Geofence
from gcs.core.knock import KNOCK_DURATION_S
from gcs.core.metrics import SettlingBands
from vehicle_sim.params import SimParams


def unstable_pole_1_s(com_length_m: float, g_m_s2: float = 9.81) -> float:
    """λ = sqrt(3g / 4L): the inverted rod's unstable pole (rad/s)."""
    return math.sqrt(3.0 * g_m_s2 / (4.0 * com_length_m))


def capture_impulse_Ns(
    pendulum_mass_kg: float,
    com_length_m: float,
    a_max_m_s2: float,
    g_m_s2: float = 9.81,
    latency_s: float = 0.0,
) -> float:
    """J_max = (4 m_p L λ / 3)(a_max / g)·e^{-λτ}: the closed-form bound (module
    docstring, 1) for a controller blind for `latency_s` τ after the knock."""
    lam = unstable_pole_1_s(com_length_m, g_m_s2)
    blind = math.exp(-lam * latency_s)
    return 4.0 * pendulum_mass_kg * com_length_m * lam / 3.0 * (a_max_m_s2 / g_m_s2) * blind


def tilt_limited_accel_m_s2(tilt_limit_deg: float, g_m_s2: float = 9.81) -> float:
    """Horizontal acceleration at a tilt limit while holding altitude: g·tan(tilt)."""
    return g_m_s2 * math.tan(math.radians(tilt_limit_deg))


def planar_capture_impulse_Ns(
    pendulum_mass_kg: float,
    com_length_m: float,
    a_max_m_s2: float,
    *,
    g_m_s2: float = 9.81,
    nonlinear: bool = False,
    actuator_lag_s: float = 0.0,
    latency_s: float = 0.0,
    fall_tilt_deg: float | None = 45.0,
    gain: float = 3.0,
    horizon_s: float = 6.0,
    dt_s: float = 1e-3,
    tol_Ns: float = 1e-4,
) -> float:
    """Numeric check of the closed form: bisection on J for the planar pendulum driven by
    the saturated law a = clip(gain·g·ξ, ±a_max) (which recovers every state of the
    capture region of the linear model), integrated with RK4. `nonlinear` uses
    φ̈ = (3/4L)(g sin φ - a cos φ); `actuator_lag_s` > 0 makes the applied acceleration a
    first-order lag of the commanded one; for the first `latency_s` after the knock the
    command is 0 (blind). Survived: |φ| < `fall_tilt_deg` throughout (None:
    no limit) and |φ| < 1° at the end. With the 45° limit the linear model's answer sits a
    little below the closed form: near the edge of the capture region the rod passes 45°
    on its way back; without it, it is the closed form.
    """
    fall_rad = math.inf if fall_tilt_deg is None else math.radians(fall_tilt_deg)
    lam = unstable_pole_1_s(com_length_m, g_m_s2)
    k = 0.75 / com_length_m
    steps = round(horizon_s / dt_s)
    blind_steps = round(latency_s / dt_s)

    lag = actuator_lag_s
    g = g_m_s2

    def deriv(phi: float, rate: float, a_applied: float, blind: bool) -> tuple[float, float, float]:
        a_cmd = 0.0 if blind else min(max(gain * g * (phi + rate / lam), -a_max_m_s2), a_max_m_s2)
        a = a_applied if lag > 0.0 else a_cmd
        acc = k * (g * math.sin(phi) - a * math.cos(phi)) if nonlinear else k * (g * phi - a)
        return rate, acc, (a_cmd - a_applied) / lag if lag > 0.0 else 0.0

    def survives(impulse_Ns: float) -> bool:
        x0, x1, x2 = 0.0, 3.0 * impulse_Ns / (4.0 * pendulum_mass_kg * com_length_m), 0.0
        h = dt_s
        for step in range(steps):
            b = step < blind_steps
            a0, a1, a2 = deriv(x0, x1, x2, b)
            b0, b1, b2 = deriv(x0 + 0.5 * h * a0, x1 + 0.5 * h * a1, x2 + 0.5 * h * a2, b)
            c0, c1, c2 = deriv(x0 + 0.5 * h * b0, x1 + 0.5 * h * b1, x2 + 0.5 * h * b2, b)
            d0, d1, d2 = deriv(x0 + h * c0, x1 + h * c1, x2 + h * c2, b)
            x0 += h / 6.0 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
            x1 += h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
            x2 += h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
            if abs(x0) > fall_rad:
                return False
        return abs(x0) < math.radians(1.0)

    lo, hi = 0.0, 2.0 * capture_impulse_Ns(pendulum_mass_kg, com_length_m, a_max_m_s2, g_m_s2)
    while hi - lo > tol_Ns:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if survives(mid) else (lo, mid)
    return lo


@dataclass(frozen=True)
class IdealGains:
    """Per-axis state feedback θ_c = -K [r, ṙ, x, ẋ, θ, θ̇, α] (both axes alike)."""

    k: tuple[float, ...]
    altitude_omega_rad_s: float = 2.0


def axis_model(params: SimParams) -> tuple[np.ndarray, np.ndarray]:
    """Linearised x-r-pitch axis with the onboard attitude loop, input the tilt set-point
    θ_c: r̈ = λ²r - (3/4)(gθ + hα), ẍ = gθ (Eq. 27 and the pivot h above the centre of
    mass), θ̈ = α, and α a first-order lag (the motor
    time constant) of the loop's k_rate(k_att(θ_c - θ) - θ̇)."""
    g = params.g_m_s2
    lam2 = unstable_pole_1_s(params.pendulum.com_length_m, g) ** 2
    k_att = params.autopilot.attitude_gain_1_s[1]
    k_rate = params.autopilot.rate_gain_1_s[1]
    tau = params.vehicle.motor_tau_s
    A = np.zeros((7, 7))
    A[0, 1] = 1.0
    # the pivot sits h above the centre of mass: its acceleration is gθ + h·θ̈
    A[1, 0], A[1, 4], A[1, 6] = lam2, -0.75 * g, -0.75 * params.vehicle.pivot_offset_m
    A[2, 3] = 1.0
    A[3, 4] = g
    A[4, 5] = 1.0
    A[5, 6] = 1.0
    A[6, 4], A[6, 5], A[6, 6] = -k_rate * k_att / tau, -k_rate / tau, -1.0 / tau
    B = np.zeros((7, 1))
    B[6, 0] = k_rate * k_att / tau
    return A, B


def ideal_gains(
    params: SimParams,
    q_diag: tuple[float, ...] = (1.0e4, 300.0, 1.0, 3.0, 100.0, 1.0, 0.0),
    r_weight: float = 1.0,
) -> IdealGains:
    """Continuous LQR on `axis_model` (the y-s-roll axis is the same with s, y, -φ)."""
    A, B = axis_model(params)
    P = solve_continuous_are(A, B, np.diag(q_diag), np.array([[r_weight]]))
    K = (B.T @ P / r_weight).ravel()
    return IdealGains(tuple(float(v) for v in K))


class IdealStateFeedback:
    """The delay-free full-state controller on a `BatchSim` (N vehicles, truth feedback).

    Its state includes the vehicle's attitude and rates (truth) and the angular
    acceleration of the attitude loop (integrated here from the known loop model). The
    tilt set-point is limited to `tilt_limit_deg` (45°: at atan(a_max/g) ≈ 53°, the
    level-flight tilt of the thrust limit, the torque-limited attitude loop overshoots to
    60-70° and the vehicle sinks into the floor sooner; 45° survived the largest knocks
    of the limits tried, 30-53°). The weights were chosen the same way, for damping
    (>= 0.45 on the linear model) and the largest knock survived.

    While `blind` is set it holds its last tilt and thrust command (its attitude-loop
    model still follows them): a knock it has not yet been told of.
    """

    def __init__(
        self, params: SimParams, gains: IdealGains | None = None, tilt_limit_deg: float = 45.0
    ) -> None:
        self.params = params
        self.gains = gains if gains is not None else ideal_gains(params)
        g = params.g_m_s2
        level_tilt = math.atan(params.vehicle.max_horizontal_accel_m_s2 / g)
        self.tilt_max_rad = min(math.radians(tilt_limit_deg), level_tilt)
        self.hover_pos_m = np.array([0.0, 0.0, 0.8])
        self.blind = False
        self._alpha: np.ndarray | None = None  # (N, 2) modelled pitch, -roll accelerations
        self._held: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def commands(self, sim: Any) -> tuple[np.ndarray, np.ndarray]:
        """(quat_wxyz (N, 4), thrust_norm (N,)) from the batch's current truth."""
        from vehicle_sim.dynamics import X_OMEGA

        p = self.params
        dt = p.dt_s
        ap = p.autopilot
        if self._alpha is None:
            self._alpha = np.zeros((sim.n, 2))
        pos = sim.pos_m - self.hover_pos_m
        vel = sim.vel_m_s
        rs = sim.rs_m
        rs_dot = sim.rs_dot_m_s
        euler = np.array([quat_to_euler(q) for q in sim.quat_wxyz])  # roll, pitch, yaw
        omega = sim.X[X_OMEGA : X_OMEGA + 3].T
        # per axis: (pendulum, position, tilt, tilt rate) with the pitch sign convention
        tilt = np.column_stack([euler[:, 1], -euler[:, 0]])
        rate = np.column_stack([omega[:, 1], -omega[:, 0]])
        k = np.asarray(self.gains.k)
        held = self._held if self.blind else None
        cmd = np.empty((sim.n, 2)) if held is None else held[0]
        for axis in range(2):
            state = np.column_stack(
                [
                    rs[:, axis],
                    rs_dot[:, axis],
                    pos[:, axis],
                    vel[:, axis],
                    tilt[:, axis],
                    rate[:, axis],
                    self._alpha[:, axis],
                ]
            )
            if held is None:
                cmd[:, axis] = np.clip(-state @ k, -self.tilt_max_rad, self.tilt_max_rad)
            k_att, k_rate = ap.attitude_gain_1_s[1 - axis], ap.rate_gain_1_s[1 - axis]
            alpha_cmd = k_rate * (k_att * (cmd[:, axis] - tilt[:, axis]) - rate[:, axis])
            self._alpha[:, axis] += dt / p.vehicle.motor_tau_s * (alpha_cmd - self._alpha[:, axis])
        if held is not None:
            return held[1], held[2]
        pitch, roll = cmd[:, 0], -cmd[:, 1]
        w = self.gains.altitude_omega_rad_s
        a_z = -(w**2) * pos[:, 2] - 2.0 * w * vel[:, 2]
        thrust_N = p.total_mass_kg * (p.g_m_s2 + a_z) / (np.cos(roll) * np.cos(pitch))
        quats = np.array(
            [euler_to_quat(float(r), float(q), 0.0) for r, q in zip(roll, pitch, strict=True)]
        )
        thrust = np.clip(thrust_N / p.max_thrust_N, 0.0, 1.0)
        self._held = (cmd, quats, thrust)
        return quats, thrust


def simulate_ideal_knocks(
    impulses_Ns: np.ndarray,
    params: SimParams | None = None,
    *,
    settle_s: float = 0.5,
    horizon_s: float = 8.0,
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0),
    controller: IdealStateFeedback | None = None,
    latency_s: float = 0.0,
) -> np.ndarray:
    """Survived (bool per impulse): knock at `settle_s` on the balanced, resting pendulum,
    then `horizon_s` of `IdealStateFeedback` at every physics step, blind for the first
    `latency_s` of it."""
    from vehicle_sim.batch import BatchSim

    params = params if params is not None else SimParams()
    impulses = np.asarray(impulses_Ns, dtype=float).ravel()
    sim = BatchSim(len(impulses), params)
    sim.reset(r_m=np.zeros(len(impulses)), s_m=np.zeros(len(impulses)))
    ctrl = controller if controller is not None else IdealStateFeedback(params)
    fence = Geofence()
    outside = np.zeros(len(impulses), dtype=bool)
    settle_steps = round(settle_s / params.dt_s)
    seen_step = settle_steps + round(latency_s / params.dt_s)
    total_steps = settle_steps + round(horizon_s / params.dt_s)
    direction = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    for step in range(total_steps):
        if step == settle_steps:
            sim.apply_impulse(impulses[:, None] * direction[None, :], KNOCK_DURATION_S)
        ctrl.blind = settle_steps <= step < seen_step
        sim.set_attitude_targets(*ctrl.commands(sim))
        sim.step(1)
        pos = sim.pos_m
        outside |= ~fence.contains_rows(pos, z_min_m=LOWEST_FLIGHT_Z_M)
    settled = (np.abs(sim.rs_m) <= SettlingBands().pendulum_m).all(axis=1)
    return ~sim.fallen & ~outside & settled


@dataclass(frozen=True)
class IdealBound:
    """Both bounds (N·s) and how they were found."""

    closed_form_Ns: float  # noqa: N815
    planar_linear_Ns: float  # noqa: N815
    planar_nonlinear_Ns: float  # noqa: N815
    simulated_Ns: float | None  # noqa: N815
    simulated_resolution_Ns: float  # noqa: N815
    a_max_m_s2: float
    unstable_pole_1_s: float
    pendulum_mass_kg: float
    com_length_m: float
    closed_form_at_tilt_limit_Ns: float | None = None  # noqa: N815
    tilt_limit_deg: float | None = None
    latency_s: float = 0.0
    closed_form_at_latency_Ns: float | None = None  # noqa: N815
    simulated_at_latency_Ns: float | None = None  # noqa: N815
    method: str = (
        "closed form (upper estimate): capture region of the linearised rod with |pivot "
        "accel| <= a_max, J_max = (4 m_p L lambda / 3)(a_max / g), checked by bisection on "
        "the planar pendulum (linear and nonlinear, 45 deg fall limit); simulated (lower "
        "estimate): grid bisection on the full nonlinear simulator with a delay-free "
        "saturated full-state LQR (pendulum, position, attitude loop) on truth at 1 kHz "
        "through the onboard attitude loop and the motor limits; at_latency: the same "
        "controllers blind for the transport latency after the knock (the command "
        "before it held), the closed form times exp(-lambda latency)"
    )

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def ideal_max_impulse_Ns(
    params: SimParams | None = None,
    *,
    grid_points: int = 12,
    refinements: int = 3,
    horizon_s: float = 8.0,
    latency_s: float = 0.0,
) -> tuple[float | None, float]:
    """(largest survived impulse, resolution) on the simulator by successive grids: each
    batch spans the current bracket with `grid_points` impulses and keeps the last
    survivor below the first failure. `latency_s`: the controller is blind that long."""
    params = params if params is not None else SimParams()
    closed = capture_impulse_Ns(
        params.pendulum.mass_kg,
        params.pendulum.com_length_m,
        params.vehicle.max_horizontal_accel_m_s2,
        params.g_m_s2,
    )
    lo, hi = 0.0, 1.5 * closed
    best: float | None = None
    step = hi - lo
    for _ in range(refinements):
        grid = np.linspace(lo, hi, grid_points)
        ok = simulate_ideal_knocks(grid, params, horizon_s=horizon_s, latency_s=latency_s)
        failed = np.flatnonzero(~ok)
        first_fail = int(failed[0]) if failed.size else len(grid)
        if first_fail == 0:
            return best, step
        best = float(grid[first_fail - 1])
        step = float(grid[1] - grid[0])
        if first_fail == len(grid):
            break
        lo, hi = best, float(grid[first_fail])
    return best, step


def ideal_bound(
    params: SimParams | None = None,
    *,
    simulate: bool = True,
    tilt_limit_deg: float | None = None,
    latency_s: float = 0.0,
    grid_points: int = 12,
    refinements: int = 3,
) -> IdealBound:
    """Closed form, its planar numeric checks and (unless `simulate` is False) the
    simulated bound, for one set of vehicle parameters; with `latency_s` > 0 also both
    for a controller blind that long after the knock (module docstring)."""
    params = params if params is not None else SimParams()
    m_p, L = params.pendulum.mass_kg, params.pendulum.com_length_m
    g, a_max = params.g_m_s2, params.vehicle.max_horizontal_accel_m_s2
    simulated, resolution = (None, 0.0)
    simulated_late = None
    if simulate:
        simulated, resolution = ideal_max_impulse_Ns(
            params, grid_points=grid_points, refinements=refinements
        )
        if latency_s > 0.0:
            simulated_late, _ = ideal_max_impulse_Ns(
                params, grid_points=grid_points, refinements=refinements, latency_s=latency_s
            )
        else:
            simulated_late = simulated
    at_tilt = None
    if tilt_limit_deg is not None:
        at_tilt = capture_impulse_Ns(
            m_p, L, min(a_max, tilt_limited_accel_m_s2(tilt_limit_deg, g)), g
        )
    return IdealBound(
        closed_form_Ns=capture_impulse_Ns(m_p, L, a_max, g),
        planar_linear_Ns=planar_capture_impulse_Ns(m_p, L, a_max, g_m_s2=g),
        planar_nonlinear_Ns=planar_capture_impulse_Ns(m_p, L, a_max, g_m_s2=g, nonlinear=True),
        simulated_Ns=simulated,
        simulated_resolution_Ns=resolution,
        a_max_m_s2=a_max,
        unstable_pole_1_s=unstable_pole_1_s(L, g),
        pendulum_mass_kg=m_p,
        com_length_m=L,
        closed_form_at_tilt_limit_Ns=at_tilt,
        tilt_limit_deg=tilt_limit_deg,
        latency_s=latency_s,
        closed_form_at_latency_Ns=capture_impulse_Ns(m_p, L, a_max, g, latency_s),
        simulated_at_latency_Ns=simulated_late,
    )
