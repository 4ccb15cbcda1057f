"""Control robustness: cascade ADRC against the LQR baseline, measured in the same run.

    python -m benchmarks.control_robustness [--flights 20] [--workers N] [--json]
        [--targets | --only SECTION,...] [--seeds 10] [--mc-flights 1000] [--mc-first 0]
        [--config FILE] [--results-dir DIR]

Figures (all lockstep `flypend-eval` runs, `paper` latency profile unless varied):

- `knock_max_impulse_Ns` per controller (bisection to 0.5 mN·s on the `knock` scenario) and
  its ratio to the ideal bound (closed form and the simulated delay-free controller,
  `gcs.eval.ideal_bound`);
- the largest total latency (ms, split 1 : 3, τ̂ left at 40 ms) at which `hover` stays
  balanced (bisection to 2 ms), ADRC with and without compensation and LQR;
- `hover` metrics (settling time, x/r maximal absolute errors) at the paper latency, beside
  the paper's Table II; `step` settling and the recovery from a 0.005 N·s knock, beside the
  paper's simulated comparison;
- a small Monte Carlo (`--flights` per controller over the ranges of
  `flypend-eval sweep montecarlo`): success rates.

Every ratio is ADRC / LQR (for errors and times lower is better, for impulses and
latencies higher is better). `--json` prints one JSON object. About 1-2 minutes on 2 cores.

`--targets` measures the control targets instead (`benchmarks/control_targets.py`: hover
over seeds 0..`--seeds`-1, a `--mc-flights` Monte Carlo with every failure listed, the
0.01 N·s knock at 0..120 ms, the largest knock against the delay-free bound, circle-fast
tracking and the delay-compensation ablation); `--only` picks some of those sections.
A 1,000-flight Monte Carlo is about 35 minutes on 2 cores. `--results-dir DIR` also
writes the document to a dated `control-robustness` (or `control-targets`) result file.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass
from typing import Any

from benchmarks.control_targets import SECTIONS, measure_targets
from gcs.core.results import check_results_dir, write_result
from gcs.eval.find_max import find_max_latency
from gcs.eval.progress import parallel_map
from gcs.eval.runner import run_scenario
from gcs.eval.sweeps import ControlCase, knock_sweep, montecarlo
from gcs.station.config import load_config

LATENCY_TOL_MS = 2.0


# A knock both controllers survive, for the paper's recovery comparison (its 5 N x 10 ms
# knock is beyond any controller with this vehicle's limits: docs/conventions.md).
COMPARISON_KNOCK_NS = 0.005


@dataclass(frozen=True)
class _Job:
    kind: str  # "latency" | "hover" | "step" | "knock"
    case: ControlCase


def _job(job: _Job) -> dict[str, Any]:
    if job.kind == "latency":
        found = find_max_latency(
            "hover", job.case.controller, 0, tol_ms=LATENCY_TOL_MS, delay_comp=job.case.delay_comp
        )
        return {"case": job.case.name, "max_latency_ms": found.best, "runs": len(found.evaluations)}
    impulse = COMPARISON_KNOCK_NS if job.kind == "knock" else None
    result = run_scenario(job.kind, job.case.controller, "paper", 0, knock_impulse_Ns=impulse)
    return {"case": job.case.name, "kind": job.kind, **result.metrics}


def _ratio(a: Any, b: Any) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return float(a) / float(b)


def measure(flights: int = 20, workers: int | None = None) -> dict[str, Any]:
    start = time.perf_counter()
    adrc, nocomp, lqr = ControlCase("adrc"), ControlCase("adrc", False), ControlCase("lqr")
    jobs = [_Job("latency", c) for c in (adrc, nocomp, lqr)]
    jobs += [_Job(kind, c) for kind in ("hover", "step", "knock") for c in (adrc, lqr)]
    done = parallel_map(_job, jobs, workers)
    latency = {r["case"]: r["max_latency_ms"] for r in done[:3]}
    hover = {r["case"]: r for r in done[3:] if r["kind"] == "hover"}
    step = {r["case"]: r for r in done[3:] if r["kind"] == "step"}
    knocked = {r["case"]: r for r in done[3:] if r["kind"] == "knock"}
    knock = knock_sweep(cases=(adrc, lqr), workers=workers, progress=False)
    impulses = {c["case"]: c["knock_max_impulse_Ns"] for c in knock["controllers"]}
    bound = knock["ideal_bound"]
    mc = montecarlo(flights, controllers=(adrc, lqr), workers=workers, progress=False)
    success = {s["case"]: s["success_rate"] for s in mc["summary"]}

    hover_keys = ("settling_time_s", "x_mae_mm", "y_mae_mm", "r_mae_mm", "s_mae_mm")
    return {
        "baseline": "LQR baseline, measured in the same run",
        "knock_max_impulse_Ns": impulses,
        "ideal_bound_Ns": {
            "closed_form": bound["closed_form_Ns"],
            "simulated_delay_free": bound["simulated_Ns"],
            "simulated_at_paper_latency": bound["simulated_at_latency_Ns"],
        },
        "max_balanced_latency_hover_ms": latency,
        "hover_paper_latency": {
            case: {k: hover[case].get(k) for k in ("balanced", *hover_keys)} for case in hover
        },
        "paper_comparison": {
            "note": "paper: Table II experimental hover (mean of 10 flights); simulated knock "
            "recovery ADRC ~5 s vs LQR ~10 s, displacement 10 % vs 40 %; LQR ~10 s to reach "
            f"the step's set point. Ours: lockstep, paper latency, knock {COMPARISON_KNOCK_NS} N·s",
            "paper_hover": {
                "settling_time_s": 7.53,
                "x_mae_mm": 41.31,
                "y_mae_mm": 47.64,
                "r_mae_mm": 27.99,
                "s_mae_mm": 33.76,
            },
            "step_settling_time_s": {c: step[c].get("settling_time_s") for c in step},
            "knock_recovery_s": {c: knocked[c].get("knock_recovery_s") for c in knocked},
            "knock_peak_x_mm": {c: knocked[c].get("knock_peak_x_mm") for c in knocked},
            "knock_balanced": {c: knocked[c].get("balanced") for c in knocked},
        },
        "montecarlo_success_rate": success,
        "montecarlo_flights_per_controller": flights,
        "ratios_adrc_over_lqr": {
            "knock_max_impulse": _ratio(impulses.get("adrc"), impulses.get("lqr")),
            "max_balanced_latency_hover": _ratio(latency.get("adrc"), latency.get("lqr")),
            **{f"hover_{k}": _ratio(hover["adrc"].get(k), hover["lqr"].get(k)) for k in hover_keys},
            "montecarlo_success_rate": _ratio(success.get("adrc"), success.get("lqr")),
            "step_settling_time": _ratio(
                step["adrc"].get("settling_time_s"), step["lqr"].get("settling_time_s")
            ),
            "knock_recovery_time": _ratio(
                knocked["adrc"].get("knock_recovery_s"), knocked["lqr"].get("knock_recovery_s")
            ),
        },
        "ratios_to_ideal": {
            f"{case}_over_closed_form": _ratio(impulses.get(case), bound["closed_form_Ns"])
            for case in ("adrc", "lqr")
        }
        | {
            f"{case}_over_simulated_delay_free": _ratio(impulses.get(case), bound["simulated_Ns"])
            for case in ("adrc", "lqr")
        }
        | {
            f"{case}_over_simulated_at_paper_latency": _ratio(
                impulses.get(case), bound["simulated_at_latency_Ns"]
            )
            for case in ("adrc", "lqr")
        },
        "compensation_gain_latency_ms": (
            None
            if latency.get("adrc") is None or latency.get("adrc-nocomp") is None
            else latency["adrc"] - latency["adrc-nocomp"]
        ),
        "wall_s": time.perf_counter() - start,
    }


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.control_robustness", description=__doc__.split("\n")[0]
    )
    p.add_argument("--flights", type=int, default=20, help="Monte Carlo flights per controller")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--targets", action="store_true", help="measure every control target")
    p.add_argument("--only", default=None, help=f"target sections: {','.join(SECTIONS)}")
    p.add_argument("--seeds", type=int, default=10, help="hover seeds 0..N-1 (targets)")
    p.add_argument("--mc-flights", type=int, default=1000, help="Monte Carlo flights (targets)")
    p.add_argument(
        "--mc-first", type=int, default=0, help="fly Monte Carlo flights FIRST.. only (split runs)"
    )
    p.add_argument("--config", default=None, help="TOML config for every flight (targets)")
    p.add_argument("--results-dir", default=None, help="also write a dated result file here")
    args = p.parse_args(argv)
    if (
        args.flights < 1
        or args.mc_flights < 1
        or args.seeds < 1
        or not (0 <= args.mc_first < args.mc_flights)
    ):
        print("control_robustness: error: counts must be at least 1", file=sys.stderr)
        return 2
    sections = list(SECTIONS) if args.targets else None
    if args.only is not None:
        sections = [s.strip() for s in args.only.split(",") if s.strip()]
        unknown = [s for s in sections if s not in SECTIONS]
        if unknown or not sections:
            print(f"control_robustness: error: unknown section(s) {unknown}", file=sys.stderr)
            return 2
    try:
        if args.results_dir:
            check_results_dir(args.results_dir)
        config = load_config(args.config) if args.config else None
    except (ValueError, OSError) as exc:
        print(f"control_robustness: error: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    if sections is None:
        kind = "control-robustness"
        result = measure(args.flights, args.workers)
    else:
        kind = "control-targets"
        result = measure_targets(
            sections,
            seeds=tuple(range(args.seeds)),
            mc_flights=args.mc_flights,
            mc_first=args.mc_first,
            config=config,
            workers=args.workers,
        )
        result["wall_s"] = time.perf_counter() - start
    if args.results_dir:
        given = sys.argv[1:] if argv is None else list(argv)
        command = ["python", "-m", "benchmarks.control_robustness", *given]
        path = write_result(args.results_dir, kind, result, command)
        print(f"wrote {path}", file=sys.stderr)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    for key, value in result.items():
        if isinstance(value, dict):
            print(f"{key}:")
            for sub, v in value.items():
                print(f"  {sub}: {json.dumps(v) if isinstance(v, dict) else _fmt(v)}")
        else:
            print(f"{key}: {_fmt(value)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
