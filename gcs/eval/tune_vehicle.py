"""The vehicle `flypend-eval tune` tunes for: what a lab measures, turned into a simulator.

A `VehicleDescription` holds what a lab knows about its vehicle: masses, the rod, the
onboard attitude loop's step response (time to 90 % of a 10° step, measured on the real
vehicle or through its firmware in the loop, `python -m benchmarks.firmware_attitude`),
the latency it flies with and the motion capture's noise. `simulator()` makes the
`SimParams` of that vehicle: the bundled model with these masses and this rod, its motors
sized for the paper's 13.1 m/s² of horizontal acceleration, and its attitude loop's
gains scaled (attitude and rate loop together, which keeps their ratio and damping) until
the simulated step reaches 90 % at the measured time. `flight_draws` spreads the Monte
Carlo's physical draws (`montecarlo.draw_flights`) around this vehicle instead of the
bundled one.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from gcs.core.config_loader import ConfigError, build, read_toml
from gcs.core.frames import euler_to_quat, quat_to_euler
from gcs.eval.montecarlo import FlightDraw, MonteCarloRanges, draw_flights
from vehicle_sim.params import AutopilotParams, PendulumParams, SimParams, VehicleParams

STEP_RAD = math.radians(10.0)
GAIN_SCALE_RANGE = (0.1, 1.6)  # beyond ~1.6 the 20 ms rotor lag makes the step ring


@dataclass(frozen=True)
class VehicleDescription:
    """A vehicle to tune for (the `[vehicle]` table of `flypend-eval tune --vehicle FILE`).

    `attitude_t90_s` None keeps the bundled attitude loop (its 10° step reaches 90 % in
    69 ms). `hover_thrust_norm` None: the simulated vehicle's own (0.60 for every mass,
    the motors being sized for the mass). Latency: `latency_ms` is what the station's
    compensation starts from (τ̂) and the hover, knock and circle runs fly; `knock_late`
    flies at the top of `latency_range_ms`, where the Monte Carlo draws uniformly. Noise:
    one mocap sigma per axis; the Monte Carlo draws each in [0.5, 2] × the given one (the
    bundled distribution).
    """

    vehicle_mass_kg: float = 0.55
    pendulum_length_m: float = 0.39
    pendulum_mass_kg: float = 0.0135
    pivot_offset_m: float = 0.07
    attitude_t90_s: float | None = None
    hover_thrust_norm: float | None = None
    latency_ms: float = 40.0
    latency_range_ms: tuple[float, float] = (20.0, 80.0)
    noise_pos_mm: float = 0.5
    noise_rot_deg: float = 0.2

    def __post_init__(self) -> None:
        for name in ("vehicle_mass_kg", "pendulum_length_m", "pendulum_mass_kg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be positive, got {value!r}")
        for name in ("pivot_offset_m", "noise_pos_mm", "noise_rot_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if self.attitude_t90_s is not None and not 0.02 <= self.attitude_t90_s <= 0.5:
            raise ValueError(
                f"attitude_t90_s must be in [0.02, 0.5] s, got {self.attitude_t90_s!r}"
            )
        hover = self.hover_thrust_norm
        if hover is not None and not (math.isfinite(hover) and 0.1 <= hover <= 0.9):
            raise ValueError(f"hover_thrust_norm must be in [0.1, 0.9], got {hover!r}")
        lo, hi = self.latency_range_ms
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi <= 300.0):
            raise ValueError(f"latency_range_ms must be 0 <= lo <= hi <= 300, got {(lo, hi)!r}")
        if not (math.isfinite(self.latency_ms) and 0.0 <= self.latency_ms <= 300.0):
            raise ValueError(f"latency_ms must be in [0, 300], got {self.latency_ms!r}")

    def simulator(self) -> SimParams:
        """The simulated vehicle (the attitude loop fitted to `attitude_t90_s`)."""
        return _simulator(self)

    def hover_thrust(self) -> float:
        """The controller's hover-thrust estimate for this vehicle."""
        if self.hover_thrust_norm is not None:
            return self.hover_thrust_norm
        return self.simulator().hover_thrust_norm

    def ranges(self) -> MonteCarloRanges:
        return MonteCarloRanges(
            latency_ms=self.latency_range_ms,
            pos_sigma_mm=(0.5 * self.noise_pos_mm, 2.0 * self.noise_pos_mm),
            rot_sigma_deg=(0.5 * self.noise_rot_deg, 2.0 * self.noise_rot_deg),
        )


def load_vehicle(path: str | Path, base: VehicleDescription | None = None) -> VehicleDescription:
    """A `VehicleDescription` from the `[vehicle]` table of a TOML file (strict keys)."""
    table = read_toml(path)
    unknown = [k for k in table if k != "vehicle"]
    if unknown or "vehicle" not in table:
        raise ConfigError(f"{path}: expected one [vehicle] table, got {sorted(table) or 'none'}")
    return build(VehicleDescription, table["vehicle"], "vehicle", base=base)


def _scaled_autopilot(scale: float) -> AutopilotParams:
    nominal = AutopilotParams()
    att, rate = nominal.attitude_gain_1_s, nominal.rate_gain_1_s
    return dataclasses.replace(
        nominal,
        attitude_gain_1_s=(scale * att[0], scale * att[1], att[2]),
        rate_gain_1_s=(scale * rate[0], scale * rate[1], rate[2]),
    )


def step_times_s(params: SimParams, axis: int = 0) -> tuple[float | None, float | None]:
    """(time to 50 %, time to 90 %) of a 10° roll (axis 0) or pitch (1) step, hovering."""
    from vehicle_sim.vehicle import QuadPendulumSim

    sim = QuadPendulumSim(params)
    sim.reset(r_m=0.0, s_m=0.0)
    sim.hold_pendulum(True)
    target = [0.0, 0.0, 0.0]
    target[axis] = STEP_RAD
    sim.set_attitude_target(euler_to_quat(*target), params.hover_thrust_norm)
    y = np.empty(500)
    for k in range(y.size):
        sim.step()
        y[k] = quat_to_euler(sim.truth().quat_wxyz)[axis] / STEP_RAD

    def first(level: float) -> float | None:
        hit = np.nonzero(y >= level)[0]
        return float((hit[0] + 1) * params.dt_s) if hit.size else None

    return first(0.5), first(0.9)


@lru_cache(maxsize=8)
def _simulator(desc: VehicleDescription) -> SimParams:
    vehicle = dataclasses.replace(
        VehicleParams(), mass_kg=desc.vehicle_mass_kg, pivot_offset_m=desc.pivot_offset_m
    )
    pendulum = dataclasses.replace(
        PendulumParams(), mass_kg=desc.pendulum_mass_kg, com_length_m=desc.pendulum_length_m
    )
    params = SimParams(vehicle=vehicle, pendulum=pendulum)
    # fix the motors' speed limit, so that the drawn heavier vehicles have less margin
    vehicle = dataclasses.replace(vehicle, motor_max_rpm=params.max_rpm)
    params = dataclasses.replace(params, vehicle=vehicle)
    if desc.attitude_t90_s is None:
        return params
    return dataclasses.replace(params, autopilot=_scaled_autopilot(_fit_scale(params, desc)))


def _fit_scale(params: SimParams, desc: VehicleDescription) -> float:
    """The gain scale whose simulated step reaches 90 % at `attitude_t90_s` (bisection:
    a slower loop for a smaller scale)."""
    target = desc.attitude_t90_s
    lo, hi = GAIN_SCALE_RANGE

    def t90(scale: float) -> float:
        _, t = step_times_s(dataclasses.replace(params, autopilot=_scaled_autopilot(scale)))
        return math.inf if t is None else t

    if t90(lo) < target or t90(hi) > target:
        raise ValueError(
            f"attitude_t90_s {1e3 * target:g} ms is outside what the simulated attitude loop "
            f"can reproduce ({1e3 * t90(hi):.0f}-{1e3 * t90(lo):.0f} ms)"
        )
    for _ in range(12):
        mid = math.sqrt(lo * hi)
        if t90(mid) > target:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi)


def actuator_lag_s(desc: VehicleDescription, nominal_lag_s: float) -> float:
    """The predictor's actuator lag for this vehicle: the nominal one (tuned on the bundled
    loop) moved by the difference of the two loops' times to 50 %."""
    if desc.attitude_t90_s is None:
        return nominal_lag_s
    t50_nominal, _ = step_times_s(SimParams())
    t50, _ = step_times_s(desc.simulator())
    if t50 is None or t50_nominal is None:
        return nominal_lag_s
    return max(0.0, nominal_lag_s + t50 - t50_nominal)


def flight_draws(desc: VehicleDescription, n: int, seed: int) -> list[tuple[FlightDraw, SimParams]]:
    """`n` Monte Carlo flights around this vehicle: the bundled distribution's draws, each
    physical quantity scaled by this vehicle's value over the bundled one."""
    base = desc.simulator()
    nominal_v, nominal_p = VehicleParams(), PendulumParams()
    out = []
    for d in draw_flights(n, seed, desc.ranges()):
        vehicle = dataclasses.replace(
            base.vehicle,
            mass_kg=base.vehicle.mass_kg * d.vehicle_mass_kg / nominal_v.mass_kg,
            Jxx_kg_m2=base.vehicle.Jxx_kg_m2 * d.Jxx_kg_m2 / nominal_v.Jxx_kg_m2,
            Jyy_kg_m2=base.vehicle.Jyy_kg_m2 * d.Jyy_kg_m2 / nominal_v.Jyy_kg_m2,
            Jzz_kg_m2=base.vehicle.Jzz_kg_m2 * d.Jzz_kg_m2 / nominal_v.Jzz_kg_m2,
        )
        pendulum = dataclasses.replace(
            base.pendulum,
            mass_kg=base.pendulum.mass_kg * d.pendulum_mass_kg / nominal_p.mass_kg,
            com_length_m=base.pendulum.com_length_m * d.pendulum_length_m / nominal_p.com_length_m,
        )
        params = dataclasses.replace(base, vehicle=vehicle, pendulum=pendulum)
        estimate = params.hover_thrust_norm * d.hover_thrust_estimate_norm
        estimate /= d.true_hover_thrust_norm
        drawn = dataclasses.replace(
            d,
            vehicle_mass_kg=vehicle.mass_kg,
            Jxx_kg_m2=vehicle.Jxx_kg_m2,
            Jyy_kg_m2=vehicle.Jyy_kg_m2,
            Jzz_kg_m2=vehicle.Jzz_kg_m2,
            pendulum_length_m=pendulum.com_length_m,
            pendulum_mass_kg=pendulum.mass_kg,
            true_hover_thrust_norm=params.hover_thrust_norm,
            hover_thrust_estimate_norm=estimate,
        )
        out.append((drawn, params))
    return out
