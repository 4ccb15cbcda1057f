"""Sweeps over the lockstep evaluator: latency, knock impulse (against the ideal bound),
Monte Carlo over the vehicle's parameters (`montecarlo.py`).

Each sweep returns one JSON-able document (`dict`) with its settings, one row per run
(`"runs"`, the public metric keys plus what was varied) and its summary; `write_csv`
(`sweep_runs.py`, with the controller cases every sweep takes) turns the runs into CSV.
Runs go through `run_scenario` on a forked process pool (`progress.parallel_map`), or on
a Dask cluster (`executor=`, `executor.py`), so a sweep is reproducible from its seed
whatever the number of workers or machines. This module is the
sweeps' public API: the CLI and the benchmarks use `sweeps.<name>`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from gcs.core.profiles import LatencyProfile, parse_latency
from gcs.core.scenarios import get_scenario
from gcs.eval.executor import ExecutorSpec
from gcs.eval.find_max import bisect_max
from gcs.eval.ideal_bound import ideal_bound
from gcs.eval.montecarlo import (
    FlightDraw,
    MonteCarloRanges,
    distribution,
    draw_flights,
    montecarlo,
)
from gcs.eval.progress import Progress, parallel_map
from gcs.eval.runner import RunSpec, run_scenario
from gcs.eval.sweep_runs import (
    CASE_NAMES,
    ControlCase,
    Job,
    config_tau_hat_ms,
    finite,
    parse_case,
    resolve_tau_hat_s,
    run_job,
    write_csv,
)
from gcs.station.config import FlypendConfig

__all__ = [
    "CASE_NAMES",
    "DEFAULT_LATENCY_CASES",
    "ControlCase",
    "FlightDraw",
    "MonteCarloRanges",
    "balanced_band",
    "distribution",
    "draw_flights",
    "knock_sweep",
    "latency_grid_ms",
    "latency_sweep",
    "montecarlo",
    "parse_case",
    "write_csv",
]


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
    executor: ExecutorSpec | str | None = None,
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
                tau_hat_s = resolve_tau_hat_s(tau_hat, latency_ms)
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
                jobs.append(Job(spec, extra))
    bar = Progress(len(jobs), "latency sweep", enabled=progress)
    rows = parallel_map(run_job, jobs, workers, bar, executor)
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
            "tau_hat_ms": tau_hat if tau_hat is not None else config_tau_hat_ms(config),
            "latency_split": "1:3 mocap:link (paper profile)",
            "knock_impulse_Ns": knock_impulse_Ns,
        },
        "limits": limits,
        "runs": rows,
        "wall_seconds": time.perf_counter() - wall_start,
    }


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
    latency_s: float


def _knock_job(job: _KnockSearch | _BoundJob) -> dict[str, Any]:
    if isinstance(job, _BoundJob):
        start = time.perf_counter()
        bound = ideal_bound(
            simulate=job.simulate, tilt_limit_deg=job.tilt_limit_deg, latency_s=job.latency_s
        ).as_dict()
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
        row.update({k: finite(v) for k, v in result.row().items()})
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
    executor: ExecutorSpec | str | None = None,
) -> dict[str, Any]:
    """The largest knock each case survives (bisection, `find_max.bisect_max`) and its
    ratio to the ideal bound (`ideal_bound.py`) computed in the same run: delay-free, and
    blind for the sweep's transport latency."""
    wall_start = time.perf_counter()
    if not get_scenario(scenario).knocks:
        raise ValueError(f"scenario {scenario!r} has no knock (use knock or paper)")
    profile = parse_latency(latency)
    cfg = config if config is not None else FlypendConfig()
    jobs: list[Any] = [_BoundJob(simulate_bound, cfg.control.tilt_limit_deg, profile.total_s)]
    jobs += [
        _KnockSearch(c, scenario, profile, seed, config, hi_Ns, tol_Ns, limit_Ns) for c in cases
    ]
    bar = Progress(len(jobs), "knock sweep", enabled=progress)
    results = parallel_map(_knock_job, jobs, workers, bar, executor)
    bound, searches = results[0], results[1:]
    rows: list[dict[str, Any]] = []
    summary = []
    for found in searches:
        rows.extend(found.pop("runs"))
        best = found["knock_max_impulse_Ns"]
        found["ratio_to_closed_form"] = None if best is None else best / bound["closed_form_Ns"]
        sim = bound.get("simulated_Ns")
        found["ratio_to_simulated_ideal"] = None if best is None or not sim else best / sim
        late = bound.get("simulated_at_latency_Ns")
        found["ratio_to_simulated_ideal_at_latency"] = (
            None if best is None or not late else best / late
        )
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
