"""`flypend-eval tune`: the cascade's bandwidths (or the LQR's weights) for a vehicle.

The objective, lower is better, is evaluated on the lockstep simulator of the described
vehicle (`tune_vehicle.py`), with the same draws and seeds for every candidate (common
random numbers, so two candidates differ only by their gains):

    cost = 100 · (1 − Monte Carlo success) + 100 · (share of the fixed runs that fell)
           + hover error + 0.3 · knock + 0.3 · tracking

- Monte Carlo: `flights` hover flights drawn around the vehicle (±10 % physical
  parameters, ±10 % hover-thrust error, latency uniform in the described range, noise
  0.5-2 × the described one); success = `balanced`;
- hover error, over `hover_seeds` seeds at the described latency and noise: the mean of
  settling time / 2.5 s, max(X, Y maximal error) / 8 mm, max(r, s) / 2 mm (1 at the
  issue's targets);
- knock: the `knock` scenario's (0.01 N·s) peak pendulum excursion / 100 mm, the mean
  of two flights: at the described latency (`knock`) and at the top of the latency
  range (`knock_late`), where the margin runs out first;
- tracking: the tracking RMSE / 50 mm, the mean of `circle` and `circle-fast` (the same
  circle at twice the speed, where clipped references show).

Each of the four extra runs can be left out.

A fall costs 100 through its share and counts as 10 in its own term, so Monte Carlo
success and balancing come first, then hover error, knock margin and tracking.

The optimiser is CMA-ES (the `cma` package, maintained by its author N. Hansen): the
objective is a step function of the gains where a flight falls and noisy in between,
which CMA-ES handles from samples alone, with no gradient and no simplex to collapse on a
plateau; its ask/tell loop evaluates a whole population at once, so every flight of a
generation goes to the pool (or the Dask cluster) in one batch, and it takes a start
point and per-parameter bounds. Parameters are searched as logarithms, within bounds.
The start configuration is evaluated first and is the best until a candidate beats it,
so the result is never worse than the start on the objective.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from gcs.control.config import ControllerConfig
from gcs.core.profiles import NoiseProfile, parse_latency
from gcs.core.scenarios import Scenario, get_scenario
from gcs.eval.executor import ExecutorSpec
from gcs.eval.progress import Progress, parallel_map
from gcs.eval.runner import RunSpec
from gcs.eval.sweep_runs import Job, run_job
from gcs.eval.tune_vehicle import VehicleDescription, actuator_lag_s, flight_draws
from gcs.station.config import FlypendConfig

TARGETS = {"settling_time_s": 2.5, "xy_mae_mm": 8.0, "rs_mae_mm": 2.0}
# the extra runs of a candidate: role -> scenario (knock_late flies at the latency range's top)
EXTRA_SCENARIO = {
    "knock": "knock",
    "knock_late": "knock",
    "circle": "circle",
    "circle-fast": "circle-fast",
}
EXTRAS = tuple(EXTRA_SCENARIO)
FALL_TERM = 10.0


@dataclass(frozen=True)
class Knob:
    """One searched parameter: a dotted key of `[control]`, searched as ln(value)."""

    key: str
    lo: float
    hi: float


ADRC_KNOBS = (
    Knob("pendulum.omega_c_rad_s", 1.0, 30.0),
    Knob("pendulum.omega_o_rad_s", 2.0, 80.0),
    Knob("position.omega_c_rad_s", 0.2, 6.0),
    Knob("position.omega_o_rad_s", 0.5, 30.0),
    Knob("altitude.omega_c_rad_s", 0.3, 10.0),
    Knob("altitude.omega_o_rad_s", 1.0, 60.0),
)
# the LQR's Q over [r ṙ s ṡ x ẋ y ẏ], the two axes alike; R stays (1, 1)
LQR_Q_INDEX = {"lqr.q_r": (0, 2), "lqr.q_r_dot": (1, 3), "lqr.q_x": (4, 6), "lqr.q_x_dot": (5, 7)}
LQR_KNOBS = (
    Knob("lqr.q_r", 1e-2, 1e4),
    Knob("lqr.q_r_dot", 1e-4, 1e3),
    Knob("lqr.q_x", 1e-3, 1e3),
    Knob("lqr.q_x_dot", 1e-4, 1e3),
)
KNOBS = {"adrc": ADRC_KNOBS, "lqr": LQR_KNOBS}


def get_value(control: ControllerConfig, key: str) -> float:
    if key in LQR_Q_INDEX:
        return float(control.lqr.q_diag[LQR_Q_INDEX[key][0]])
    table, name = key.split(".")
    return float(getattr(getattr(control, table), name))


def with_values(control: ControllerConfig, values: dict[str, float]) -> ControllerConfig:
    """`control` with the knobs' values (ValueError when they break its validation)."""
    q = list(control.lqr.q_diag)
    tables: dict[str, dict[str, float]] = {}
    for key, value in values.items():
        if key in LQR_Q_INDEX:
            for i in LQR_Q_INDEX[key]:
                q[i] = float(value)
        else:
            table, name = key.split(".")
            tables.setdefault(table, {})[name] = float(value)
    changes: dict[str, Any] = {
        t: dataclasses.replace(getattr(control, t), **v) for t, v in tables.items()
    }
    changes["lqr"] = dataclasses.replace(control.lqr, q_diag=tuple(q))
    return dataclasses.replace(control, **changes)


def for_vehicle(config: FlypendConfig, desc: VehicleDescription) -> FlypendConfig:
    """`config` told about the vehicle: rod, pivot, hover thrust, τ̂, actuator lag."""
    control = config.control
    nominal_lag = control.delay.actuator_lag_s
    control = dataclasses.replace(
        control,
        pendulum_length_m=desc.pendulum_length_m,
        pivot_offset_m=desc.pivot_offset_m,
        altitude=dataclasses.replace(control.altitude, hover_thrust_norm=desc.hover_thrust()),
        delay=dataclasses.replace(
            control.delay,
            latency_s=desc.latency_ms / 1e3,
            actuator_lag_s=actuator_lag_s(desc, nominal_lag),
        ),
    )
    offset = (*config.mocap.pivot_offset_b_m[:2], desc.pivot_offset_m)
    mocap = dataclasses.replace(
        config.mocap, com_length_m=desc.pendulum_length_m, pivot_offset_b_m=offset
    )
    return dataclasses.replace(config, control=control, mocap=mocap)


@dataclass(frozen=True)
class Objective:
    """What every candidate flies (the same for all of them)."""

    vehicle: VehicleDescription = field(default_factory=VehicleDescription)
    flights: int = 12
    hover_seeds: int = 2
    seed: int = 0
    duration_s: float | None = 15.0  # hover and Monte Carlo flights; None: the scenario's 30 s
    extras: tuple[str, ...] = EXTRAS

    def __post_init__(self) -> None:
        if self.flights < 0 or self.hover_seeds < 1:
            raise ValueError("need flights >= 0 and hover_seeds >= 1")
        if self.duration_s is not None and not 3.0 <= self.duration_s <= 600.0:
            raise ValueError(f"hover duration must be in [3, 600] s, got {self.duration_s!r}")
        unknown = set(self.extras) - set(EXTRAS)
        if unknown:
            raise ValueError(f"extra runs are {', '.join(EXTRAS)}, not {sorted(unknown)}")

    def hover(self) -> Scenario:
        scenario = get_scenario("hover")
        if self.duration_s is None:
            return scenario
        return dataclasses.replace(scenario, duration_s=float(self.duration_s))

    def sim_seconds(self) -> float:
        """Simulated seconds one candidate flies (at most: a fall ends a run early)."""
        extras = sum(get_scenario(EXTRA_SCENARIO[name]).duration_s for name in self.extras)
        return (self.hover_seeds + self.flights) * self.hover().duration_s + extras

    def verification_jobs(self, controller: str, config: FlypendConfig, seeds: int) -> list[Job]:
        """The whole `hover` scenario at the vehicle's latency and noise, seeds 0..seeds-1."""
        full = dataclasses.replace(self, duration_s=None, flights=0, hover_seeds=seeds, extras=())
        return full.jobs(controller, config, 0)

    def jobs(self, controller: str, config: FlypendConfig, tag: int) -> list[Job]:
        desc = self.vehicle
        params = desc.simulator()
        noise = NoiseProfile(desc.noise_pos_mm / 1e3, math.radians(desc.noise_rot_deg))
        nominal = parse_latency(f"{desc.latency_ms:g}")
        fixed = {"config": config, "sim_params": params, "noise": noise}
        hover = self.hover()
        out = [
            Job(RunSpec(hover, controller, nominal, s, fixed), {"tag": tag, "role": "hover"})
            for s in range(self.hover_seeds)
        ]
        late = parse_latency(f"{desc.latency_range_ms[1]:g}")
        for role in self.extras:
            latency = late if role == "knock_late" else nominal
            spec = RunSpec(EXTRA_SCENARIO[role], controller, latency, self.seed, fixed)
            out.append(Job(spec, {"tag": tag, "role": role}))
        for draw, drawn in flight_draws(desc, self.flights, self.seed) if self.flights else []:
            options = {
                "config": config,
                "sim_params": drawn,
                "hover_thrust_norm": draw.hover_thrust_estimate_norm,
                "noise": NoiseProfile(draw.pos_sigma_mm / 1e3, math.radians(draw.rot_sigma_deg)),
            }
            latency = parse_latency(f"{draw.latency_ms:.6g}")
            spec = RunSpec(hover, controller, latency, draw.seed, options)
            out.append(Job(spec, {"tag": tag, "role": "mc", **dataclasses.asdict(draw)}))
        return out


def score(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The objective's terms and `cost` from one candidate's rows (see the module doc)."""
    by = {role: [r for r in rows if r["role"] == role] for role in ("hover", "mc", *EXTRAS)}
    fixed = by["hover"] + [r for role in EXTRAS for r in by[role]]
    fell = sum(1 for r in fixed if not r["balanced"])
    mc = by["mc"]
    success = sum(1 for r in mc if r["balanced"]) / len(mc) if mc else 1.0

    def hover_term(r: dict[str, Any]) -> float:
        if not r["balanced"]:
            return FALL_TERM
        settle = r["settling_time_s"]
        settle = r["sim_seconds"] if settle is None else settle
        xy = max(r["x_mae_mm"], r["y_mae_mm"])
        rs = max(r["r_mae_mm"], r["s_mae_mm"])
        t = TARGETS
        return (settle / t["settling_time_s"] + xy / t["xy_mae_mm"] + rs / t["rs_mae_mm"]) / 3.0

    def mean_term(roles: Sequence[str], key: str, scale: float) -> float:
        terms = [
            FALL_TERM if not r["balanced"] or r.get(key) is None else min(FALL_TERM, r[key] / scale)
            for role in roles
            for r in by[role]
        ]
        return float(np.mean(terms)) if terms else 0.0

    def first(role: str, key: str) -> float | None:
        return by[role][0].get(key) if by[role] else None

    hover = float(np.mean([hover_term(r) for r in by["hover"]])) if by["hover"] else 0.0
    knock = mean_term(("knock", "knock_late"), "knock_peak_r_mm", 100.0)
    tracking = mean_term(("circle", "circle-fast"), "track_rmse_mm", 50.0)
    cost = (
        100.0 * (1.0 - success) + 100.0 * fell / len(fixed) + hover + 0.3 * knock + 0.3 * tracking
    )
    worst = {
        "settling_time_s": _worst(by["hover"], ("settling_time_s",)),
        "xy_mae_mm": _worst(by["hover"], ("x_mae_mm", "y_mae_mm")),
        "rs_mae_mm": _worst(by["hover"], ("r_mae_mm", "s_mae_mm")),
    }
    return {
        "cost": cost,
        "montecarlo_success_rate": success,
        "montecarlo_failed_flights": [r["flight"] for r in mc if not r["balanced"]],
        "fixed_runs_fallen": fell,
        "hover_term": hover,
        "knock_term": knock,
        "tracking_term": tracking,
        "hover_worst": worst,
        "knock_peak_r_mm": first("knock", "knock_peak_r_mm"),
        "knock_late_peak_r_mm": first("knock_late", "knock_peak_r_mm"),
        "circle_track_rmse_mm": first("circle", "track_rmse_mm"),
        "circle_fast_track_rmse_mm": first("circle-fast", "track_rmse_mm"),
    }


def _worst(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> float | None:
    values = [r.get(k) for r in rows for k in keys]
    if not rows or any(v is None for v in values) or not all(r["balanced"] for r in rows):
        return None
    return float(max(values))


def _hover_ok(worst: dict[str, float | None]) -> bool:
    return all(worst[k] is not None and worst[k] <= v for k, v in TARGETS.items())


def meets_targets(s: dict[str, Any], mc_target: float = 0.995) -> bool:
    """The issue's hover and Monte Carlo figures, on a candidate's own runs."""
    return (
        _hover_ok(s["hover_worst"])
        and s["montecarlo_success_rate"] >= mc_target
        and s["fixed_runs_fallen"] == 0
    )


def _mark(tag: int, rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in rows if r["tag"] == tag]


def tune(
    controller: str,
    start: FlypendConfig,
    objective: Objective,
    *,
    budget_s: float = 600.0,
    population: int = 6,
    max_generations: int | None = None,
    verify_seeds: int = 10,
    verify_flights: int = 0,
    sigma0: float = 0.5,
    workers: int | None = None,
    executor: ExecutorSpec | str | None = None,
    progress: bool = True,
    clock: Callable[[], float] = time.perf_counter,
) -> dict[str, Any]:
    """CMA-ES over `KNOBS[controller]` from `start` (told about the vehicle first); stops
    before a generation that would not fit in `budget_s` (with the verification) or after
    `max_generations`. The best is then verified on the whole `hover` scenario (30 s) over
    seeds 0..verify_seeds-1, within the budget, and, after the budget, on a Monte Carlo of
    `verify_flights` whole (30 s) flights."""
    import cma

    if controller not in KNOBS:
        raise ValueError(f"unknown controller {controller!r} (known: {', '.join(KNOBS)})")
    if population < 2:
        raise ValueError(f"population must be at least 2, got {population!r}")
    t0 = clock()
    knobs = KNOBS[controller]
    base = for_vehicle(start, objective.vehicle)
    x0 = [math.log(min(max(get_value(base.control, k.key), k.lo), k.hi)) for k in knobs]

    def configs(xs: Sequence[Sequence[float]]) -> list[FlypendConfig | None]:
        out: list[FlypendConfig | None] = []
        for x in xs:
            values = _values(knobs, x)
            try:
                out.append(dataclasses.replace(base, control=with_values(base.control, values)))
            except ValueError:  # e.g. a pendulum loop slower than the position loop
                out.append(None)
        return out

    def evaluate(xs: Sequence[Sequence[float]], label: str) -> list[dict[str, Any] | None]:
        cfgs = configs(xs)
        jobs = [
            j for i, c in enumerate(cfgs) if c is not None for j in objective.jobs(controller, c, i)
        ]
        bar = Progress(len(jobs), label, enabled=progress)
        rows = parallel_map(run_job, jobs, workers, bar, executor)
        return [None if c is None else score(_mark(i, rows)) for i, c in enumerate(cfgs)]

    start_x = list(x0)
    start_score = evaluate([x0], f"tune {controller}: start")[0]
    assert start_score is not None, "the start configuration is valid"
    best = {"x": start_x, "score": start_score, "generation": 0}
    history = [{"generation": 0, "best_cost": start_score["cost"], "costs": [start_score["cost"]],
                "wall_s": clock() - t0}]  # fmt: skip
    es = cma.CMAEvolutionStrategy(
        x0,
        sigma0,
        {
            "popsize": population,
            "bounds": [[math.log(k.lo) for k in knobs], [math.log(k.hi) for k in knobs]],
            "seed": objective.seed + 1,  # 0 would mean a time-based seed
            "verbose": -9,
        },
    )
    generation = 0
    start_s = clock() - t0
    next_s = population * start_s  # a generation flies `population` candidates
    verify_sim_s = verify_seeds * get_scenario("hover").duration_s
    verify_s = start_s * verify_sim_s / objective.sim_seconds()
    while max_generations is None or generation < max_generations:
        if clock() - t0 + next_s + verify_s > budget_s:
            break
        generation += 1
        gen_start = clock()
        xs = es.ask()
        scores = evaluate(
            xs, f"tune {controller}: gen {generation} (best {best['score']['cost']:.3g})"
        )
        costs = [1e6 if s is None else s["cost"] for s in scores]
        es.tell(xs, costs)
        for x, s in zip(xs, scores, strict=True):
            if s is not None and s["cost"] < best["score"]["cost"]:
                best = {"x": [float(v) for v in x], "score": s, "generation": generation}
        next_s = clock() - gen_start
        history.append({"generation": generation, "best_cost": best["score"]["cost"],
                        "costs": costs, "wall_s": clock() - t0})  # fmt: skip
    best_config = configs([best["x"]])[0]
    assert best_config is not None
    verification = None
    if verify_seeds:
        jobs = objective.verification_jobs(controller, best_config, verify_seeds)
        bar = Progress(len(jobs), f"tune {controller}: verify", enabled=progress)
        rows = parallel_map(run_job, jobs, workers, bar, executor)
        checked = score(rows)
        verification = {
            "hover_seeds": verify_seeds,
            "hover_duration_s": get_scenario("hover").duration_s,
            "balanced": sum(1 for r in rows if r["balanced"]),
            "hover_worst": checked["hover_worst"],
            "meets_hover_targets": _hover_ok(checked["hover_worst"])
            and checked["fixed_runs_fallen"] == 0,
        }
    if verify_flights:
        mc_start = clock()
        full = dataclasses.replace(objective, duration_s=None, flights=verify_flights, extras=())
        jobs = [j for j in full.jobs(controller, best_config, 0) if j.extra["role"] == "mc"]
        bar = Progress(len(jobs), f"tune {controller}: verify Monte Carlo", enabled=progress)
        rows = parallel_map(run_job, jobs, workers, bar, executor)
        keep = ("flight", "seed", "vehicle_mass_kg", "pendulum_length_m", "pendulum_mass_kg",
                "hover_thrust_estimate_norm", "true_hover_thrust_norm", "latency_ms",
                "pos_sigma_mm", "rot_sigma_deg")  # fmt: skip
        verification = (verification or {}) | {
            "montecarlo_flights": verify_flights,
            "montecarlo_success_rate": sum(1 for r in rows if r["balanced"]) / len(rows),
            "montecarlo_failed": [{k: r[k] for k in keep} for r in rows if not r["balanced"]],
            "montecarlo_wall_s": clock() - mc_start,
        }
    return {
        "controller": controller,
        "knobs": [k.key for k in knobs],
        "start": {"values": _values(knobs, start_x), "score": start_score},
        "best": {
            "values": _values(knobs, best["x"]),
            "score": best["score"],
            "generation": best["generation"],
        },
        "generations": generation,
        "evaluations": 1 + generation * population,
        "history": history,
        "verification": verification,
        "config": best_config,
        "wall_seconds": clock() - t0,
    }


def _values(knobs: Sequence[Knob], x: Sequence[float]) -> dict[str, float]:
    """The knobs' values, to 12 digits (the start's round numbers stay round)."""
    return {k.key: float(f"{math.exp(v):.12g}") for k, v in zip(knobs, x, strict=True)}
