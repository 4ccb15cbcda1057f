"""Monte Carlo over the vehicle: physical parameters, hover-thrust error, latency, noise.

Every flight is drawn from `MonteCarloRanges` (flight i depends only on the seed and i)
and flown by every controller case, so the comparison is paired; the summary gives the
success rate, the metric distributions over the balanced flights, where the failures
cluster in the drawn parameters and the success rate by latency.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.core.metrics import METRIC_KEYS
from gcs.core.profiles import LatencyProfile, NoiseProfile, parse_latency
from gcs.core.scenarios import Scenario, get_scenario
from gcs.eval.executor import ExecutorSpec, as_executor
from gcs.eval.progress import Progress, parallel_map
from gcs.eval.runner import RunSpec
from gcs.eval.sweep_runs import ControlCase, Job, config_tau_hat_ms, resolve_tau_hat_s, run_job
from gcs.station.config import FlypendConfig
from vehicle_sim.params import PendulumParams, SimParams, VehicleParams


@dataclass(frozen=True)
class MonteCarloRanges:
    """What each flight draws (uniformly, independently).

    - physical parameters: vehicle mass, Jxx, Jyy, Jzz, pendulum length and mass, each
      nominal × U(1 - physical_rel, 1 + physical_rel); the motors stay the nominal ones
      (`motor_max_rpm` fixed), so a heavier vehicle has less thrust margin;
    - the controller's hover-thrust estimate: the drawn vehicle's true hover thrust ×
      U(1 - hover_thrust_rel, 1 + hover_thrust_rel);
    - latency: total U(latency_ms) split 1 : 3 (mocap : link) like the `paper` profile,
      with the compensation's τ̂ left at the paper profile's 40 ms by default (the
      controller does not know the drawn latency; `montecarlo(tau_hat="match")` gives it
      each flight's latency instead);
    - noise: mocap position σ U(pos_sigma_mm), rotation σ U(rot_sigma_deg).

    The station's configuration (pendulum length for the controller and the mocap) stays
    nominal: only the simulated vehicle changes.
    """

    physical_rel: float = 0.10
    hover_thrust_rel: float = 0.10
    latency_ms: tuple[float, float] = (20.0, 80.0)
    pos_sigma_mm: tuple[float, float] = (0.25, 1.0)
    rot_sigma_deg: tuple[float, float] = (0.1, 0.4)

    def __post_init__(self) -> None:
        for name in ("physical_rel", "hover_thrust_rel"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value < 0.5):
                raise ValueError(f"{name} must be in [0, 0.5), got {value!r}")
        for name in ("latency_ms", "pos_sigma_mm", "rot_sigma_deg"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
                raise ValueError(f"{name} must be 0 <= lo <= hi, got {(lo, hi)!r}")


@dataclass(frozen=True)
class FlightDraw:
    """One Monte Carlo flight's vehicle, latency and noise."""

    flight: int
    seed: int
    vehicle_mass_kg: float
    Jxx_kg_m2: float
    Jyy_kg_m2: float
    Jzz_kg_m2: float
    pendulum_length_m: float
    pendulum_mass_kg: float
    true_hover_thrust_norm: float
    hover_thrust_estimate_norm: float
    latency_ms: float
    pos_sigma_mm: float
    rot_sigma_deg: float

    def sim_params(self) -> SimParams:
        nominal = SimParams()
        vehicle = dataclasses.replace(
            nominal.vehicle,
            mass_kg=self.vehicle_mass_kg,
            Jxx_kg_m2=self.Jxx_kg_m2,
            Jyy_kg_m2=self.Jyy_kg_m2,
            Jzz_kg_m2=self.Jzz_kg_m2,
            motor_max_rpm=nominal.max_rpm,
        )
        pendulum = dataclasses.replace(
            nominal.pendulum, mass_kg=self.pendulum_mass_kg, com_length_m=self.pendulum_length_m
        )
        return dataclasses.replace(nominal, vehicle=vehicle, pendulum=pendulum)

    def noise(self) -> NoiseProfile:
        return NoiseProfile(self.pos_sigma_mm / 1e3, math.radians(self.rot_sigma_deg))

    def latency(self) -> LatencyProfile:
        """The drawn total latency, split like the paper's."""
        return parse_latency(f"{self.latency_ms:.6g}")

    def run_options(self) -> dict[str, Any]:
        """The `run_scenario` options that fly this draw: its vehicle, the controller's
        hover-thrust estimate and its mocap noise."""
        return {
            "sim_params": self.sim_params(),
            "hover_thrust_norm": self.hover_thrust_estimate_norm,
            "noise": self.noise(),
        }


def draw_flights(
    n: int, seed: int = 0, ranges: MonteCarloRanges = MonteCarloRanges()
) -> list[FlightDraw]:
    """`n` flights drawn from `ranges`; flight i depends only on (seed, i)."""
    if n < 1:
        raise ValueError(f"need at least one flight, got {n!r}")
    nominal_vehicle, nominal_pendulum = VehicleParams(), PendulumParams()
    nominal_rpm = SimParams().max_rpm
    draws = []
    for i in range(n):
        rng = np.random.default_rng([seed, i])

        def spread(value: float, rel: float, rng: np.random.Generator = rng) -> float:
            return float(value * rng.uniform(1.0 - rel, 1.0 + rel))

        rel = ranges.physical_rel
        mass = spread(nominal_vehicle.mass_kg, rel)
        jxx = spread(nominal_vehicle.Jxx_kg_m2, rel)
        jyy = spread(nominal_vehicle.Jyy_kg_m2, rel)
        jzz = spread(nominal_vehicle.Jzz_kg_m2, rel)
        length = spread(nominal_pendulum.com_length_m, rel)
        p_mass = spread(nominal_pendulum.mass_kg, rel)
        params = SimParams(
            vehicle=dataclasses.replace(nominal_vehicle, mass_kg=mass, motor_max_rpm=nominal_rpm),
            pendulum=dataclasses.replace(nominal_pendulum, mass_kg=p_mass),
        )
        true_hover = params.hover_thrust_norm
        draws.append(
            FlightDraw(
                flight=i,
                seed=int(rng.integers(0, 2**31 - 1)),
                vehicle_mass_kg=mass,
                Jxx_kg_m2=jxx,
                Jyy_kg_m2=jyy,
                Jzz_kg_m2=jzz,
                pendulum_length_m=length,
                pendulum_mass_kg=p_mass,
                true_hover_thrust_norm=true_hover,
                hover_thrust_estimate_norm=spread(true_hover, ranges.hover_thrust_rel),
                latency_ms=float(rng.uniform(*ranges.latency_ms)),
                pos_sigma_mm=float(rng.uniform(*ranges.pos_sigma_mm)),
                rot_sigma_deg=float(rng.uniform(*ranges.rot_sigma_deg)),
            )
        )
    return draws


SUMMARY_KEYS = tuple(k for k in METRIC_KEYS if k not in ("balanced", "sim_seconds", "wall_seconds"))


def distribution(values: Sequence[float | None]) -> dict[str, float | int | None]:
    """median, p5, p95, mean and count of the finite values (None when there are none)."""
    finite = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if not finite.size:
        return {"n": 0, "median": None, "p5": None, "p95": None, "mean": None}
    return {
        "n": int(finite.size),
        "median": float(np.median(finite)),
        "p5": float(np.percentile(finite, 5)),
        "p95": float(np.percentile(finite, 95)),
        "mean": float(np.mean(finite)),
    }


DRAW_KEYS = (
    "vehicle_mass_kg",
    "Jxx_kg_m2",
    "Jyy_kg_m2",
    "Jzz_kg_m2",
    "pendulum_length_m",
    "pendulum_mass_kg",
    "true_hover_thrust_norm",
    "hover_thrust_estimate_norm",
    "latency_ms",
    "pos_sigma_mm",
    "rot_sigma_deg",
)


def _draw_split(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    """Mean of each drawn quantity over the balanced and over the failed flights (which
    parameters the failures cluster in)."""
    out = {}
    for key in (*DRAW_KEYS, "hover_error_rel"):
        ok, bad = [], []
        for r in rows:
            if key == "hover_error_rel":
                value = r["hover_thrust_estimate_norm"] / r["true_hover_thrust_norm"] - 1.0
            else:
                value = r[key]
            (ok if r["balanced"] else bad).append(value)
        out[key] = {
            "balanced_mean": float(np.mean(ok)) if ok else None,
            "failed_mean": float(np.mean(bad)) if bad else None,
        }
    return out


def _success_by_latency(
    rows: Sequence[dict[str, Any]], latency_range_ms: tuple[float, float], bins: int = 6
) -> list[dict[str, Any]]:
    """Success rate per latency bin (equal bins over the drawn range)."""
    lo, hi = latency_range_ms
    if hi <= lo:
        return [{"from_ms": lo, "to_ms": hi, "flights": len(rows),
                 "success_rate": _rate(rows)}]  # fmt: skip
    edges = np.linspace(lo, hi, bins + 1)
    out = []
    for i in range(bins):
        last = i == bins - 1
        mine = [
            r
            for r in rows
            if edges[i] <= r["latency_ms"] < edges[i + 1] or (last and r["latency_ms"] == hi)
        ]
        out.append(
            {
                "from_ms": float(edges[i]),
                "to_ms": float(edges[i + 1]),
                "flights": len(mine),
                "success_rate": _rate(mine),
            }
        )
    return out


def _rate(rows: Sequence[dict[str, Any]]) -> float | None:
    return sum(1 for r in rows if r["balanced"]) / len(rows) if rows else None


def _scenario_for(name: str, duration_s: float | None) -> Scenario:
    scenario = get_scenario(name)
    if duration_s is None:
        return scenario
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError(f"duration must be positive, got {duration_s!r}")
    if any(k.t_s >= duration_s for k in scenario.knocks):
        raise ValueError(f"--duration {duration_s:g} s ends before the knock of {name!r}")
    return dataclasses.replace(scenario, duration_s=float(duration_s))


def montecarlo(
    n_flights: int = 200,
    *,
    controllers: Sequence[ControlCase] = (ControlCase("adrc"), ControlCase("lqr")),
    scenario: str = "hover",
    duration_s: float | None = None,
    seed: int = 0,
    ranges: MonteCarloRanges = MonteCarloRanges(),
    config: FlypendConfig | None = None,
    tau_hat: str | float | None = None,
    workers: int | None = None,
    progress: bool = True,
    executor: ExecutorSpec | str | None = None,
) -> dict[str, Any]:
    """`n_flights` drawn flights, each flown by every controller case (the same draws, so
    the comparison is paired). Success = `balanced`; metric distributions are over the
    balanced flights. `tau_hat`: None keeps the config's τ̂ (40 ms: the station does not
    know the drawn latency), "match" sets it to each flight's latency (a station whose
    latency was measured), a number is τ̂ in ms. `executor`: `local` (the forked pool)
    or `dask://HOST:PORT` (`executor.py`), the same rows either way."""
    wall_start = time.perf_counter()
    scen = _scenario_for(scenario, duration_s)
    draws = draw_flights(n_flights, seed, ranges)
    jobs = []
    for case in controllers:
        for d in draws:
            options = {
                "config": config,
                "delay_comp": case.delay_comp,
                **d.run_options(),
                "tau_hat_s": resolve_tau_hat_s(tau_hat, d.latency_ms),
            }
            spec = RunSpec(scen, case.controller, d.latency(), d.seed, options)
            tau_s = options["tau_hat_s"]
            extra = {
                "case": case.name,
                **dataclasses.asdict(d),
                "tau_hat_ms": config_tau_hat_ms(config) if tau_s is None else 1e3 * tau_s,
            }
            jobs.append(Job(spec, extra))
    bar = Progress(len(jobs), "monte carlo", enabled=progress)
    rows = parallel_map(run_job, jobs, workers, bar, executor)
    summary = []
    for case in controllers:
        mine = [r for r in rows if r["case"] == case.name]
        ok = [r for r in mine if r["balanced"]]
        summary.append(
            {
                "case": case.name,
                "controller": case.controller,
                "delay_comp": case.delay_comp,
                "flights": len(mine),
                "balanced": len(ok),
                "success_rate": len(ok) / len(mine) if mine else None,
                "metrics": {k: distribution([r.get(k) for r in ok]) for k in SUMMARY_KEYS},
                "failed_flights": [r["flight"] for r in mine if not r["balanced"]],
                "draws_balanced_vs_failed": _draw_split(mine),
                "success_by_latency_ms": _success_by_latency(mine, ranges.latency_ms),
            }
        )
    return {
        "sweep": "montecarlo",
        "settings": {
            "flights": n_flights,
            "scenario": scen.name,
            "duration_s": scen.duration_s,
            "seed": seed,
            "cases": [c.name for c in controllers],
            "ranges": dataclasses.asdict(ranges),
            "tau_hat_ms": tau_hat if tau_hat is not None else config_tau_hat_ms(config),
            "latency_split": "1:3 mocap:link (paper profile)",
            "executor": str(as_executor(executor)),
        },
        "summary": summary,
        "runs": rows,
        "wall_seconds": time.perf_counter() - wall_start,
    }
