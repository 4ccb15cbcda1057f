"""The control targets of `python -m benchmarks.control_robustness --targets`.

Every figure is a lockstep `flypend-eval` flight on the bundled model (`paper` latency
profile unless varied), ADRC beside the LQR where the target compares them:

- `hover_seeds`: hover metrics per seed, and the worst over the seeds per controller;
- `montecarlo`: the `flypend-eval sweep montecarlo` distribution (`MonteCarloRanges`), the
  success rate, sinks (altitude more than `SINK_M` below its reference at any time),
  every failed flight with its drawn parameters and the `DEEPEST_DIPS` deepest balanced
  flights;
- `knock_vs_latency`: the knock of `KNOCK_NS` at total latencies 0..120 ms;
- `largest_knock`: the bisected largest knock and its ratio to the delay-free bound and
  to the bound of the same ideal controller blind for the latency, at 0-80 ms;
- `circle_fast`: the `circle-fast` tracking RMSE;
- `ablation`: delay compensation (model predictor, the paper's TD, none) x latency, the
  hover and the default knock balanced.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.core.profiles import parse_latency
from gcs.eval.montecarlo import FlightDraw, MonteCarloRanges, draw_flights
from gcs.eval.progress import Progress, parallel_map
from gcs.eval.runner import run_scenario
from gcs.eval.sweeps import ControlCase, knock_sweep
from gcs.station.config import FlypendConfig

HOVER_KEYS = ("settling_time_s", "x_mae_mm", "y_mae_mm", "r_mae_mm", "s_mae_mm")
KNOCK_NS = 0.01
KNOCK_LATENCIES_MS = tuple(float(v) for v in range(0, 121, 10))
ABLATION_LATENCIES_MS = (0.0, 20.0, 40.0, 60.0, 80.0, 100.0, 120.0)
LARGEST_KNOCK_LATENCIES = ("ideal", "20", "paper", "60", "80")
SINK_M = 0.2
DEEPEST_DIPS = 5
_Z, _ZR = 3, 6  # FlightLog columns z_m, z_ref_m


@dataclass(frozen=True)
class _Flight:
    scenario: str
    controller: str
    latency_ms: float | None  # None: the paper profile
    seed: int = 0
    knock_Ns: float | None = None  # noqa: N815
    method: str | None = None  # delay.method override (ablation)
    tau_hat_ms: float | None = None
    draw: FlightDraw | None = None
    tag: str = ""


def _config(base: FlypendConfig | None, method: str | None) -> FlypendConfig | None:
    if method is None:
        return base
    cfg = base if base is not None else FlypendConfig()
    delay = dataclasses.replace(cfg.control.delay, method=method)
    return dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, delay=delay))


def _fly(job: tuple[_Flight, FlypendConfig | None]) -> dict[str, Any]:
    f, base = job
    options: dict[str, Any] = {"config": _config(base, f.method)}
    if f.tau_hat_ms is not None:
        options["tau_hat_s"] = f.tau_hat_ms / 1e3
    latency: Any = "paper" if f.latency_ms is None else parse_latency(f"{f.latency_ms:.6g}")
    if f.draw is not None:
        options |= f.draw.run_options()
        latency = f.draw.latency()
    result = run_scenario(
        f.scenario, f.controller, latency, f.seed, knock_impulse_Ns=f.knock_Ns, **options
    )
    a = result.log.array
    row: dict[str, Any] = {"tag": f.tag, "controller": f.controller, "seed": f.seed}
    row.update(result.metrics)
    if len(a):
        dz = a[:, _Z] - a[:, _ZR]
        row["z_min_error_mm"] = 1e3 * float(np.min(dz))
        row["sank"] = bool(np.min(dz) < -SINK_M)
    return row


def _run(jobs: list[_Flight], config: FlypendConfig | None, workers: int | None, label: str):
    bar = Progress(len(jobs), label, enabled=False)
    return parallel_map(_fly, [(j, config) for j in jobs], workers, bar)


def hover_seeds(seeds: Sequence[int], config=None, workers=None) -> dict[str, Any]:
    jobs = [_Flight("hover", c, None, s, tag="hover") for c in ("adrc", "lqr") for s in seeds]
    rows = _run(jobs, config, workers, "hover seeds")
    out: dict[str, Any] = {"seeds": list(seeds), "per_seed": {}, "worst": {}, "mean": {}}
    for c in ("adrc", "lqr"):
        mine = [r for r in rows if r["controller"] == c]
        out["per_seed"][c] = [
            {"seed": r["seed"], "balanced": r["balanced"], **{k: r[k] for k in HOVER_KEYS}}
            for r in mine
        ]
        out["worst"][c] = {k: _worst([r[k] for r in mine]) for k in HOVER_KEYS}
        out["mean"][c] = {k: _mean([r[k] for r in mine]) for k in HOVER_KEYS}
        out["worst"][c]["all_balanced"] = all(r["balanced"] for r in mine)
    targets = {
        "settling_time_s": 2.5,
        "x_mae_mm": 8.0,
        "y_mae_mm": 8.0,
        "r_mae_mm": 2.0,
        "s_mae_mm": 2.0,
    }
    worst_a, worst_l = out["worst"]["adrc"], out["worst"]["lqr"]
    out["targets"] = {
        k: {
            "adrc_worst": worst_a[k],
            "lqr_worst": worst_l[k],
            "target": v,
            "met": worst_a[k] is not None and worst_a[k] <= v and worst_a[k] <= worst_l[k],
        }
        for k, v in targets.items()
    }
    return out


def _worst(values: list[Any]) -> float | None:
    return None if any(v is None for v in values) else max(values)


def _mean(values: list[Any]) -> float | None:
    ok = [v for v in values if v is not None]
    return float(np.mean(ok)) if ok else None


def montecarlo(
    flights: int, controllers=("adrc",), config=None, workers=None, first: int = 0
) -> dict[str, Any]:
    """Flights `first` .. `flights` - 1 of the distribution (a long run can be split over
    processes; flight i depends only on i)."""
    draws = draw_flights(flights, 0, MonteCarloRanges())
    jobs = [
        _Flight("hover", c, None, d.seed, draw=d, tag=str(d.flight))
        for c in controllers
        for d in draws[first:]
    ]
    rows = _run(jobs, config, workers, "monte carlo")
    out: dict[str, Any] = {
        "flights": flights - first,
        "flight_range": [first, flights - 1],
        "ranges": dataclasses.asdict(MonteCarloRanges()),
    }
    for c in controllers:
        mine = [r for r in rows if r["controller"] == c]
        failed = [r for r in mine if not r["balanced"]]

        def listed(r: dict[str, Any]) -> dict[str, Any]:
            return {
                **dataclasses.asdict(draws[int(r["tag"])]),
                "balanced": r["balanced"],
                "sank": r.get("sank"),
                "z_min_error_mm": r.get("z_min_error_mm"),
                "max_tilt_deg": r.get("max_tilt_deg"),
            }

        out[c] = {
            "success_rate": 1.0 - len(failed) / len(mine),
            "failures": len(failed),
            "sinks": sum(1 for r in mine if r.get("sank")),
            "failed_flights": [listed(r) for r in failed],
            # balanced, but more than SINK_M below the reference at some time
            "sank_flights": [listed(r) for r in mine if r["balanced"] and r.get("sank")],
            # how far from a sink the deepest balanced flights came
            "deepest_dips": [
                listed(r)
                for r in sorted(
                    (r for r in mine if r["balanced"] and "z_min_error_mm" in r),
                    key=lambda r: r["z_min_error_mm"],
                )[:DEEPEST_DIPS]
            ],
        }
    return out


def knock_vs_latency(config=None, workers=None) -> dict[str, Any]:
    jobs = [
        _Flight("knock", c, lat, 0, knock_Ns=KNOCK_NS, tag=f"{lat:g}")
        for c in ("adrc", "lqr")
        for lat in KNOCK_LATENCIES_MS
    ]
    rows = _run(jobs, config, workers, "knock vs latency")
    out: dict[str, Any] = {"impulse_Ns": KNOCK_NS, "latencies_ms": list(KNOCK_LATENCIES_MS)}
    for c in ("adrc", "lqr"):
        mine = [r for r in rows if r["controller"] == c]
        out[c] = {r["tag"]: r["balanced"] for r in mine}
        out[f"{c}_all_balanced"] = all(r["balanced"] for r in mine)
        out[f"{c}_recovery_s"] = {r["tag"]: r["knock_recovery_s"] for r in mine}
    return out


def largest_knock(config=None, workers=None) -> dict[str, Any]:
    """At the paper's latency (the top-level keys) and at each of
    `LARGEST_KNOCK_LATENCIES` (`vs_latency`): what the latency costs the controllers and
    the ideal one blind for it."""
    rows = []
    for latency in LARGEST_KNOCK_LATENCIES:
        found = knock_sweep(
            cases=(ControlCase("adrc"), ControlCase("lqr")),
            latency=latency,
            config=config,
            workers=workers,
            progress=False,
        )
        bound = found["ideal_bound"]
        row: dict[str, Any] = {
            "latency": latency,
            "latency_ms": 1e3 * bound["latency_s"],
            "simulated_delay_free_bound_Ns": bound["simulated_Ns"],
            "simulated_bound_at_latency_Ns": bound["simulated_at_latency_Ns"],
        }
        for c in found["controllers"]:
            row[c["case"]] = {
                "knock_max_impulse_Ns": c["knock_max_impulse_Ns"],
                "ratio_to_simulated_delay_free": c["ratio_to_simulated_ideal"],
                "ratio_to_simulated_at_latency": c["ratio_to_simulated_ideal_at_latency"],
            }
        rows.append(row)
    (paper,) = (r for r in rows if r["latency"] == "paper")
    return {**paper, "target_ratio": 0.95, "vs_latency": rows}


def circle_fast(config=None, workers=None) -> dict[str, Any]:
    rows = _run(
        [_Flight("circle-fast", c, None) for c in ("adrc", "lqr")], config, workers, "circle"
    )
    keys = ("balanced", "track_rmse_mm", "track_max_mm", "max_tilt_deg")
    out = {r["controller"]: {k: r[k] for k in keys} for r in rows}
    out["target_rmse_mm"] = 50.0
    return out


ABLATION_METHODS = (
    ("model", "model", None),  # the default: predictor over the measured loop delay
    ("td", "td", None),  # the paper's TD with τ̂ = the config's 40 ms
    ("td-matched", "td", "match"),  # the TD at its best: τ̂ = the flight's latency
    ("none", "none", None),
)


def ablation(config=None, workers=None) -> dict[str, Any]:
    jobs = []
    for name, method, tau in ABLATION_METHODS:
        for lat in ABLATION_LATENCIES_MS:
            tau_ms = lat if tau == "match" else None
            for scen in ("hover", "knock"):
                jobs.append(
                    _Flight(scen, "adrc", lat, 0, method=method, tau_hat_ms=tau_ms, tag=name)
                )
    rows = _run(jobs, config, workers, "ablation")
    table: dict[str, Any] = {}
    for job, row in zip(jobs, rows, strict=True):
        cell = table.setdefault(job.tag, {}).setdefault(f"{job.latency_ms:g}", {})
        cell[f"{job.scenario}_balanced"] = row["balanced"]
        if job.scenario == "hover":
            cell["hover_x_rms_mm"] = row["x_rms_mm"] if row["balanced"] else None
        else:
            cell["knock_recovery_s"] = row["knock_recovery_s"] if row["balanced"] else None
    return {"latencies_ms": list(ABLATION_LATENCIES_MS), "controller": "adrc", "table": table}


SECTIONS = {
    "hover_seeds": None,
    "montecarlo": None,
    "knock_vs_latency": knock_vs_latency,
    "largest_knock": largest_knock,
    "circle_fast": circle_fast,
    "ablation": ablation,
}


def measure_targets(
    sections: Sequence[str],
    *,
    seeds: Sequence[int] = tuple(range(10)),
    mc_flights: int = 1000,
    mc_first: int = 0,
    config: FlypendConfig | None = None,
    workers: int | None = None,
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in sections:
        if name == "hover_seeds":
            out[name] = hover_seeds(seeds, config, workers)
        elif name == "montecarlo":
            out[name] = montecarlo(mc_flights, config=config, workers=workers, first=mc_first)
        else:
            out[name] = SECTIONS[name](config, workers)
    return out
