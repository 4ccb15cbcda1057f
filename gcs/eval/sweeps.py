"""Sweeps over the lockstep evaluator: latency, knock impulse (against the ideal bound),
Monte Carlo over the vehicle's parameters.

Each sweep returns one JSON-able document (`dict`) with its settings, one row per run
(`"runs"`, the public metric keys plus what was varied) and its summary; `write_csv`
turns the runs into CSV. Runs go through `run_scenario` on a forked process pool
(`progress.parallel_map`), so a sweep is reproducible from its seed whatever the number
of workers.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gcs.config import FlypendConfig
from gcs.core.profiles import LatencyProfile, NoiseProfile, parse_latency
from gcs.eval.find_max import bisect_max
from gcs.eval.ideal_bound import ideal_bound
from gcs.eval.progress import Progress, parallel_map
from gcs.eval.runner import RunSpec, run_scenario
from gcs.metrics import METRIC_KEYS
from gcs.scenarios import Scenario, get_scenario
from vehicle_sim.params import PendulumParams, SimParams, VehicleParams

# --- shared ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ControlCase:
    """A controller and whether its latency compensation is on; `name` as in the CLI."""

    controller: str
    delay_comp: bool = True

    @property
    def name(self) -> str:
        return self.controller if self.delay_comp else f"{self.controller}-nocomp"


CASE_NAMES = ("adrc", "adrc-nocomp", "lqr", "lqr-nocomp")


def parse_case(name: str) -> ControlCase:
    """`adrc`, `adrc-nocomp`, `lqr`, `lqr-nocomp` (ValueError otherwise)."""
    key = name.strip().lower()
    if key not in CASE_NAMES:
        raise ValueError(f"unknown controller case {name!r} (known: {', '.join(CASE_NAMES)})")
    controller, _, suffix = key.partition("-")
    return ControlCase(controller, delay_comp=suffix != "nocomp")


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return _finite(value.item())
    return value


def _row(spec: RunSpec, extra: dict[str, Any]) -> dict[str, Any]:
    result = spec.run()
    return {**extra, **{k: _finite(v) for k, v in result.row().items()}}


@dataclass(frozen=True)
class _Job:
    spec: RunSpec
    extra: dict[str, Any]


def _do_job(job: _Job) -> dict[str, Any]:
    return _row(job.spec, job.extra)


def write_csv(rows: Sequence[dict[str, Any]], path: str | Path | None = None) -> str:
    """The rows as CSV (columns: the union of keys, first-seen order); written to `path`
    when given. Lists and dicts are stored as JSON-ish text."""
    columns: list[str] = []
    for row in rows:
        for key in row:
            if key not in columns:
                columns.append(key)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if row.get(k) is None else row.get(k) for k in columns})
    text = buffer.getvalue()
    if path is not None:
        Path(path).write_text(text, encoding="utf-8")
    return text


# --- latency -----------------------------------------------------------------------------


DEFAULT_LATENCY_CASES = tuple(parse_case(n) for n in CASE_NAMES)


def latency_grid_ms(
    max_ms: float = 150.0, step_ms: float = 10.0, min_ms: float = 0.0
) -> list[float]:
    if not (step_ms > 0.0 and 0.0 <= min_ms <= max_ms <= 1000.0):
        raise ValueError(
            f"need step > 0 and 0 <= min <= max <= 1000 ms, got {min_ms}, {max_ms}, {step_ms}"
        )
    count = math.floor((max_ms - min_ms) / step_ms + 1e-9) + 1
    return [round(min_ms + i * step_ms, 6) for i in range(count)]


PAPER_LATENCY_MS = 40.0


def balanced_band(
    points: Sequence[tuple[float, bool]], reference_ms: float = PAPER_LATENCY_MS
) -> dict[str, Any]:
    """The contiguous run of balanced grid latencies around `reference_ms` (the paper's
    40 ms; the grid point nearest to it when it is not on the grid, or else the balanced
    point nearest to it): its ends, the first failure above it, and every balanced latency.
    `max_balanced_latency_ms` is where the controller stops balancing as latency grows."""
    points = sorted((float(v), bool(ok)) for v, ok in points)
    balanced = [v for v, ok in points if ok]
    out: dict[str, Any] = {
        "max_balanced_latency_ms": None,
        "min_balanced_latency_ms": None,
        "first_unbalanced_above_ms": None,
        "balanced_latencies_ms": balanced,
    }
    if not balanced:
        return out
    values = [v for v, _ in points]
    start = min(range(len(points)), key=lambda i: abs(values[i] - reference_ms))
    if not points[start][1]:
        start = values.index(min(balanced, key=lambda v: abs(v - reference_ms)))
    lo = hi = start
    while lo > 0 and points[lo - 1][1]:
        lo -= 1
    while hi + 1 < len(points) and points[hi + 1][1]:
        hi += 1
    out["min_balanced_latency_ms"] = values[lo]
    out["max_balanced_latency_ms"] = values[hi]
    out["first_unbalanced_above_ms"] = values[hi + 1] if hi + 1 < len(points) else None
    return out


def latency_sweep(
    latencies_ms: Sequence[float],
    *,
    scenarios: Sequence[str] = ("hover", "knock"),
    cases: Sequence[ControlCase] = DEFAULT_LATENCY_CASES,
    seed: int = 0,
    config: FlypendConfig | None = None,
    tau_hat: str | float | None = None,
    knock_impulse_Ns: float | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Every (case, scenario, latency) once; per (case, scenario) the balanced band around
    the paper's 40 ms (`balanced_band`). `knock_impulse_Ns` replaces the knocks' impulse
    (default: the scenario's, 0.01 N·s). `tau_hat`: None keeps the config's τ̂ (what a
    user would have configured: 40 ms), "match" sets τ̂ to each run's latency, a number is
    τ̂ in ms. Latencies are totals split 1 : 3 (mocap : link) like the paper profile."""
    wall_start = time.perf_counter()
    for name in scenarios:
        get_scenario(name)
    jobs = []
    for case in cases:
        for name in scenarios:
            for latency_ms in latencies_ms:
                tau_hat_s = _tau_hat_s(tau_hat, latency_ms)
                options = {
                    "config": config,
                    "delay_comp": case.delay_comp,
                    "tau_hat_s": tau_hat_s,
                    "knock_impulse_Ns": knock_impulse_Ns,
                }
                spec = RunSpec(
                    name, case.controller, parse_latency(f"{latency_ms:g}"), seed, options
                )
                extra = {"case": case.name, "delay_comp": case.delay_comp, "latency_ms": latency_ms}
                jobs.append(_Job(spec, extra))
    bar = Progress(len(jobs), "latency sweep", enabled=progress)
    rows = parallel_map(_do_job, jobs, workers, bar)
    limits = []
    for case in cases:
        for name in scenarios:
            points = [
                (r["latency_ms"], bool(r["balanced"]))
                for r in rows
                if r["case"] == case.name and r["scenario"] == name
            ]
            limits.append(
                {
                    "case": case.name,
                    "controller": case.controller,
                    "delay_comp": case.delay_comp,
                    "scenario": name,
                    **balanced_band(points),
                }
            )
    return {
        "sweep": "latency",
        "settings": {
            "latencies_ms": list(latencies_ms),
            "scenarios": list(scenarios),
            "cases": [c.name for c in cases],
            "seed": seed,
            "tau_hat_ms": tau_hat if tau_hat is not None else _config_tau_hat_ms(config),
            "latency_split": "1:3 mocap:link (paper profile)",
            "knock_impulse_Ns": knock_impulse_Ns,
        },
        "limits": limits,
        "runs": rows,
        "wall_seconds": time.perf_counter() - wall_start,
    }


def _tau_hat_s(tau_hat: str | float | None, latency_ms: float) -> float | None:
    if tau_hat == "match":
        return latency_ms / 1e3
    if tau_hat is not None:
        return float(tau_hat) / 1e3
    return None


def _config_tau_hat_ms(config: FlypendConfig | None) -> float:
    cfg = config if config is not None else FlypendConfig()
    return 1e3 * cfg.control.delay.latency_s


# --- knock impulse -----------------------------------------------------------------------


@dataclass(frozen=True)
class _KnockSearch:
    case: ControlCase
    scenario: str
    latency: LatencyProfile
    seed: int
    config: FlypendConfig | None
    hi_Ns: float  # noqa: N815
    tol_Ns: float  # noqa: N815
    limit_Ns: float  # noqa: N815


@dataclass(frozen=True)
class _BoundJob:
    simulate: bool
    tilt_limit_deg: float


def _knock_job(job: _KnockSearch | _BoundJob) -> dict[str, Any]:
    if isinstance(job, _BoundJob):
        start = time.perf_counter()
        bound = ideal_bound(simulate=job.simulate, tilt_limit_deg=job.tilt_limit_deg).as_dict()
        bound["wall_seconds"] = time.perf_counter() - start
        return bound
    base = get_scenario(job.scenario)
    rows: list[dict[str, Any]] = []

    def run(impulse_Ns: float) -> dict[str, Any]:
        result = run_scenario(
            base.with_knock_impulse(impulse_Ns),
            job.case.controller,
            job.latency,
            job.seed,
            config=job.config,
            delay_comp=job.case.delay_comp,
        )
        row = {"case": job.case.name, "impulse_Ns": impulse_Ns}
        row.update({k: _finite(v) for k, v in result.row().items()})
        rows.append(row)
        return row

    found = bisect_max(run, lambda r: r["balanced"], 0.0, job.hi_Ns, job.tol_Ns, job.limit_Ns)
    return {
        "case": job.case.name,
        "controller": job.case.controller,
        "delay_comp": job.case.delay_comp,
        "knock_max_impulse_Ns": found.best,
        "smallest_unbalanced_Ns": found.worst,
        "bisection_runs": len(found.evaluations),
        "runs": rows,
    }


def knock_sweep(
    *,
    cases: Sequence[ControlCase] = (ControlCase("adrc"), ControlCase("lqr")),
    scenario: str = "knock",
    latency: str = "paper",
    seed: int = 0,
    config: FlypendConfig | None = None,
    hi_Ns: float = 0.02,
    tol_Ns: float = 0.0005,
    limit_Ns: float = 0.2,
    simulate_bound: bool = True,
    workers: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """The largest knock each case survives (bisection, `find_max.bisect_max`) and its
    ratio to the ideal bound (`ideal_bound.py`) computed in the same run."""
    wall_start = time.perf_counter()
    if not get_scenario(scenario).knocks:
        raise ValueError(f"scenario {scenario!r} has no knock (use knock or paper)")
    profile = parse_latency(latency)
    cfg = config if config is not None else FlypendConfig()
    jobs: list[Any] = [_BoundJob(simulate_bound, cfg.control.tilt_limit_deg)]
    jobs += [
        _KnockSearch(c, scenario, profile, seed, config, hi_Ns, tol_Ns, limit_Ns) for c in cases
    ]
    bar = Progress(len(jobs), "knock sweep", enabled=progress)
    results = parallel_map(_knock_job, jobs, workers, bar)
    bound, searches = results[0], results[1:]
    rows: list[dict[str, Any]] = []
    summary = []
    for found in searches:
        rows.extend(found.pop("runs"))
        best = found["knock_max_impulse_Ns"]
        found["ratio_to_closed_form"] = None if best is None else best / bound["closed_form_Ns"]
        sim = bound.get("simulated_Ns")
        found["ratio_to_simulated_ideal"] = None if best is None or not sim else best / sim
        summary.append(found)
    return {
        "sweep": "knock",
        "settings": {
            "scenario": scenario,
            "latency": latency,
            "latency_ms": 1e3 * profile.total_s,
            "seed": seed,
            "cases": [c.name for c in cases],
            "bisection": {"hi_Ns": hi_Ns, "tol_Ns": tol_Ns, "limit_Ns": limit_Ns},
        },
        "ideal_bound": bound,
        "controllers": summary,
        "runs": rows,
        "wall_seconds": time.perf_counter() - wall_start,
    }


# --- Monte Carlo -------------------------------------------------------------------------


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
) -> dict[str, Any]:
    """`n_flights` drawn flights, each flown by every controller case (the same draws, so
    the comparison is paired). Success = `balanced`; metric distributions are over the
    balanced flights. `tau_hat`: None keeps the config's τ̂ (40 ms: the station does not
    know the drawn latency), "match" sets it to each flight's latency (a station whose
    latency was measured), a number is τ̂ in ms."""
    wall_start = time.perf_counter()
    scen = _scenario_for(scenario, duration_s)
    draws = draw_flights(n_flights, seed, ranges)
    jobs = []
    for case in controllers:
        for d in draws:
            options = {
                "config": config,
                "delay_comp": case.delay_comp,
                "sim_params": d.sim_params(),
                "hover_thrust_norm": d.hover_thrust_estimate_norm,
                "noise": d.noise(),
                "tau_hat_s": _tau_hat_s(tau_hat, d.latency_ms),
            }
            spec = RunSpec(
                scen, case.controller, parse_latency(f"{d.latency_ms:.6g}"), d.seed, options
            )
            tau_s = options["tau_hat_s"]
            extra = {
                "case": case.name,
                **dataclasses.asdict(d),
                "tau_hat_ms": _config_tau_hat_ms(config) if tau_s is None else 1e3 * tau_s,
            }
            jobs.append(_Job(spec, extra))
    bar = Progress(len(jobs), "monte carlo", enabled=progress)
    rows = parallel_map(_do_job, jobs, workers, bar)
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
            "tau_hat_ms": tau_hat if tau_hat is not None else _config_tau_hat_ms(config),
            "latency_split": "1:3 mocap:link (paper profile)",
        },
        "summary": summary,
        "runs": rows,
        "wall_seconds": time.perf_counter() - wall_start,
    }
