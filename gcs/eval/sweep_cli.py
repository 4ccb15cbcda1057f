"""`flypend-eval sweep latency|knock|montecarlo [...]` and `flypend-eval report [--out DIR]`.

    flypend-eval sweep latency    [--min-ms 0] [--max-ms 150] [--step-ms 10]
                                  [--scenarios hover knock]
                                  [--cases adrc adrc-nocomp lqr lqr-nocomp]
                                  [--tau-hat MS|match] [--knock-impulse NS]
    flypend-eval sweep knock      [--cases adrc lqr] [--scenario knock] [--latency paper]
                                  [--hi NS] [--tol NS] [--no-simulated-bound]
    flypend-eval sweep montecarlo [-n 200] [--cases adrc lqr] [--scenario hover] [--duration S]
                                  [--latency-ms 20:80] [--tau-hat MS|match]
                                  [--spread 0.10] [--hover-spread 0.10]
    common: [--seed N] [--config FILE] [--workers N] [--quiet]
            [--out DIR] [--json] [--csv PATH] [--results-dir DIR]
    flypend-eval report [--out DIR] [--latency paper|ideal|MS] [--knock-impulse NS]
                        [--seed N] [--config FILE] [--workers N]

A sweep prints a readable summary (or, with `--json`, its whole document) on stdout and a
progress bar on stderr; `--out DIR` also writes DIR/<sweep>.json and DIR/<sweep>.csv (one
row per run), `--csv PATH` the CSV alone, and `--results-dir DIR` a dated result file
DIR/sweep-<sweep>-<UTC time>.json with everything but the per-run rows (`gcs/results.py`).
Bad input: one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from gcs.config import ConfigError, load_config
from gcs.eval import sweeps
from gcs.eval.executor import add_executor_flag
from gcs.results import check_results_dir, write_result
from gcs.scenarios import SCENARIO_NAMES
from vehicle_sim.profiles import parse_latency

PROG = "flypend-eval"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def _number(low: float = 0.0, high: float = math.inf, *, strict: bool = False) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        ok = math.isfinite(value) and (value > low if strict else value >= low) and value <= high
        if not ok:
            bound = ">" if strict else ">="
            raise argparse.ArgumentTypeError(f"expected a number {bound} {low:g} and <= {high:g}")
        return value

    return parse


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected at least 1, got {text!r}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"seed must be in 0..2^63-1, got {text!r}")
    return value


def _case(text: str) -> sweeps.ControlCase:
    try:
        return sweeps.parse_case(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _latency(text: str) -> str:
    try:
        parse_latency(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _range_ms(text: str) -> tuple[float, float]:
    lo_text, sep, hi_text = text.partition(":")
    try:
        lo, hi = float(lo_text), float(hi_text if sep else lo_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO:HI in ms, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi <= 1000.0):
        raise argparse.ArgumentTypeError(f"expected 0 <= LO <= HI <= 1000 ms, got {text!r}")
    return lo, hi


def _tau_hat(text: str) -> str | float:
    if text.strip().lower() == "match":
        return "match"
    return _number(0.0, 500.0)(text)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=_seed, default=0, help="seed of noise and draws (default 0)")
    p.add_argument("--config", metavar="FILE", help="flypend TOML configuration")
    p.add_argument("--workers", type=_count, default=None, help="processes (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    add_executor_flag(p)
    p.add_argument("--out", metavar="DIR", help="write DIR/<sweep>.json and DIR/<sweep>.csv")
    p.add_argument("--json", action="store_true", help="print the whole JSON document")
    p.add_argument("--csv", metavar="PATH", help="write one CSV row per run to PATH")
    p.add_argument(
        "--results-dir",
        metavar="DIR",
        help="write the summary to a dated result file DIR/sweep-<sweep>-<UTC time>.json",
    )


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Sweeps over the lockstep evaluator and paper-style report.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sweep = sub.add_parser("sweep", help="latency, knock impulse or Monte Carlo sweep")
    kinds = sweep.add_subparsers(dest="sweep", required=True, parser_class=_Parser)

    lat = kinds.add_parser("latency", help="where each controller stops balancing")
    lat.add_argument(
        "--min-ms", type=_number(0.0, 1000.0), default=0.0, help="first latency (default 0)"
    )
    lat.add_argument(
        "--max-ms", type=_number(0.0, 1000.0), default=150.0, help="last latency (default 150)"
    )
    lat.add_argument(
        "--step-ms", type=_number(0.0, 1000.0, strict=True), default=10.0, help="(default 10)"
    )
    lat.add_argument(
        "--scenarios",
        nargs="+",
        choices=SCENARIO_NAMES,
        default=["hover", "knock"],
        help="(default hover knock)",
    )
    lat.add_argument(
        "--cases",
        nargs="+",
        type=_case,
        default=list(sweeps.DEFAULT_LATENCY_CASES),
        metavar="CASE",
        help=f"controller cases, of {', '.join(sweeps.CASE_NAMES)} (default all)",
    )
    lat.add_argument(
        "--tau-hat",
        type=_tau_hat,
        default=None,
        metavar="MS|match",
        help="compensation estimate τ̂: ms, or match = each run's latency (default: config, 40)",
    )
    lat.add_argument(
        "--knock-impulse",
        type=_number(0.0, 1.0),
        default=None,
        metavar="NS",
        help="impulse of the knocks in N·s (default 0.01)",
    )
    _common(lat)

    knock = kinds.add_parser("knock", help="largest knock survived, against the ideal bound")
    knock.add_argument(
        "--cases", nargs="+", type=_case, default=None, metavar="CASE", help="default adrc lqr"
    )
    knock.add_argument(
        "--scenario", choices=("knock", "paper"), default="knock", help="(default knock)"
    )
    knock.add_argument(
        "--latency",
        type=_latency,
        default="paper",
        metavar="paper|ideal|MS",
        help="(default paper)",
    )
    knock.add_argument(
        "--hi",
        type=_number(0.0, 1.0, strict=True),
        default=0.02,
        metavar="NS",
        help="first upper bracket of the bisection (doubles while it balances; default 0.02)",
    )
    knock.add_argument(
        "--tol",
        type=_number(0.0, 1.0, strict=True),
        default=0.0005,
        metavar="NS",
        help="bisection resolution (default 0.0005)",
    )
    knock.add_argument(
        "--no-simulated-bound",
        action="store_true",
        help="closed-form bound only (skip the delay-free controller on the simulator)",
    )
    _common(knock)

    mc = kinds.add_parser("montecarlo", help="success rate over drawn vehicles")
    mc.add_argument("-n", "--flights", type=_count, default=200, help="(default 200)")
    mc.add_argument(
        "--cases", nargs="+", type=_case, default=None, metavar="CASE", help="default adrc lqr"
    )
    mc.add_argument("--scenario", choices=SCENARIO_NAMES, default="hover", help="(default hover)")
    mc.add_argument(
        "--duration",
        type=_number(0.0, 600.0, strict=True),
        default=None,
        metavar="S",
        help="flight length (default: the scenario's, 30 s for hover)",
    )
    mc.add_argument(
        "--latency-ms",
        type=_range_ms,
        default=(20.0, 80.0),
        metavar="LO:HI",
        help="total latency, uniform, split 1:3 like the paper profile (default 20:80)",
    )
    mc.add_argument(
        "--tau-hat",
        type=_tau_hat,
        default=None,
        metavar="MS|match",
        help="compensation estimate τ̂: ms, or match = each flight's drawn latency "
        "(default: config, 40)",
    )
    mc.add_argument(
        "--spread",
        type=_number(0.0, 0.49),
        default=0.10,
        help="± relative spread of the physical parameters (default 0.10)",
    )
    mc.add_argument(
        "--hover-spread",
        type=_number(0.0, 0.49),
        default=0.10,
        help="± relative error of the hover-thrust estimate (default 0.10)",
    )
    _common(mc)

    rep = sub.add_parser("report", help="paper-style PNG figures (needs matplotlib)")
    rep.add_argument("--out", metavar="DIR", default="report", help="folder (default ./report)")
    rep.add_argument(
        "--latency",
        type=_latency,
        default="paper",
        metavar="paper|ideal|MS",
        help="(default paper)",
    )
    rep.add_argument(
        "--knock-impulse",
        type=_number(0.0, 1.0),
        default=None,
        metavar="NS",
        help="the paper scenario's knock in N·s (default 0.01)",
    )
    rep.add_argument("--seed", type=_seed, default=0, help="mocap noise seed (default 0)")
    rep.add_argument("--config", metavar="FILE", help="flypend TOML configuration")
    rep.add_argument("--workers", type=_count, default=None, help="processes (default 2)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        if args.command == "report":
            return _report(args)
        return _sweep(args, argv)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"{PROG}: error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


def _sweep(args: argparse.Namespace, argv: list[str]) -> int:
    if args.results_dir:
        check_results_dir(args.results_dir)
    config = load_config(args.config)
    out_dir = Path(args.out) if args.out else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    progress = not args.quiet
    if args.sweep == "latency":
        if args.min_ms > args.max_ms:
            raise ValueError(f"--min-ms {args.min_ms:g} is above --max-ms {args.max_ms:g}")
        doc = sweeps.latency_sweep(
            sweeps.latency_grid_ms(args.max_ms, args.step_ms, args.min_ms),
            scenarios=args.scenarios,
            cases=args.cases,
            seed=args.seed,
            config=config,
            tau_hat=args.tau_hat,
            knock_impulse_Ns=args.knock_impulse,
            workers=args.workers,
            progress=progress,
            executor=args.executor,
        )
    elif args.sweep == "knock":
        doc = sweeps.knock_sweep(
            cases=args.cases or (sweeps.ControlCase("adrc"), sweeps.ControlCase("lqr")),
            scenario=args.scenario,
            latency=args.latency,
            seed=args.seed,
            config=config,
            hi_Ns=args.hi,
            tol_Ns=args.tol,
            simulate_bound=not args.no_simulated_bound,
            workers=args.workers,
            progress=progress,
            executor=args.executor,
        )
    else:
        ranges = sweeps.MonteCarloRanges(
            physical_rel=args.spread,
            hover_thrust_rel=args.hover_spread,
            latency_ms=args.latency_ms,
        )
        doc = sweeps.montecarlo(
            args.flights,
            controllers=args.cases or (sweeps.ControlCase("adrc"), sweeps.ControlCase("lqr")),
            scenario=args.scenario,
            duration_s=args.duration,
            seed=args.seed,
            ranges=ranges,
            config=config,
            tau_hat=args.tau_hat,
            workers=args.workers,
            progress=progress,
            executor=args.executor,
        )
    doc["settings"]["config"] = args.config
    name = doc["sweep"]
    if out_dir is not None:
        _write_json(out_dir / f"{name}.json", doc)
        sweeps.write_csv(doc["runs"], out_dir / f"{name}.csv")
    if args.csv:
        sweeps.write_csv(doc["runs"], args.csv)
    if args.results_dir:
        summary = _clean({k: v for k, v in doc.items() if k != "runs"})
        path = write_result(args.results_dir, f"sweep-{name}", summary, [PROG, *argv])
        print(f"results written to {path}", file=sys.stderr)
    if args.json:
        json.dump(_clean(doc), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_summary(doc))
        if out_dir is not None:
            print(f"wrote {out_dir / (name + '.json')} and {out_dir / (name + '.csv')}")
    return 0


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    path.write_text(json.dumps(_clean(doc), indent=2) + "\n", encoding="utf-8")


def _fmt(value: Any, spec: str = "{:.4g}") -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return spec.format(value)
    return str(value)


def format_summary(doc: dict[str, Any]) -> str:
    """A few readable lines per sweep (the JSON has everything)."""
    lines: list[str] = []
    kind = doc["sweep"]
    if kind == "latency":
        lines.append(
            "balanced latency band around the paper's 40 ms (τ̂ "
            f"{doc['settings']['tau_hat_ms']}): lowest and highest balanced, first failure above"
        )
        lines.append(f"{'case':<12} {'scenario':<10} {'from_ms':>7} {'to_ms':>6} {'fails_at':>8}")
        for row in doc["limits"]:
            lines.append(
                f"{row['case']:<12} {row['scenario']:<10} "
                f"{_fmt(row['min_balanced_latency_ms'], '{:.0f}'):>7} "
                f"{_fmt(row['max_balanced_latency_ms'], '{:.0f}'):>6} "
                f"{_fmt(row['first_unbalanced_above_ms'], '{:.0f}'):>8}"
            )
    elif kind == "knock":
        b = doc["ideal_bound"]
        lines.append(
            f"ideal bound: closed form {b['closed_form_Ns']:.4f} N·s (a_max {b['a_max_m_s2']:g} "
            f"m/s²); planar numeric {b['planar_linear_Ns']:.4f} linear / "
            f"{b['planar_nonlinear_Ns']:.4f} nonlinear; simulated delay-free "
            f"{_fmt(b['simulated_Ns'])} N·s (± {b['simulated_resolution_Ns']:.4f})"
        )
        if b.get("closed_form_at_tilt_limit_Ns") is not None:
            lines.append(
                f"closed form at the controllers' {b['tilt_limit_deg']:g}° tilt limit: "
                f"{b['closed_form_at_tilt_limit_Ns']:.4f} N·s"
            )
        lines.append(f"{'case':<12} {'max_J_Ns':>9} {'/closed':>8} {'/simulated':>10} {'runs':>5}")
        for row in doc["controllers"]:
            lines.append(
                f"{row['case']:<12} {_fmt(row['knock_max_impulse_Ns'], '{:.4f}'):>9} "
                f"{_fmt(row['ratio_to_closed_form'], '{:.2f}'):>8} "
                f"{_fmt(row['ratio_to_simulated_ideal'], '{:.2f}'):>10} "
                f"{row['bisection_runs']:>5}"
            )
    else:
        s = doc["settings"]
        lines.append(
            f"{s['flights']} flights of {s['scenario']} ({s['duration_s']:g} s), "
            f"latency {s['ranges']['latency_ms']} ms, ±{100 * s['ranges']['physical_rel']:.0f} % "
            f"physical, ±{100 * s['ranges']['hover_thrust_rel']:.0f} % hover thrust, "
            f"τ̂ {s['tau_hat_ms']} ms"
        )
        lines.append(
            f"{'case':<12} {'success':>8} {'r_mae p50/p95':>14} {'x_mae p50/p95':>14} "
            f"{'settle p50/p95':>15}"
        )
        for row in doc["summary"]:
            m = row["metrics"]

            def pair(key: str, metrics: dict[str, Any] = m) -> str:
                d = metrics[key]
                return f"{_fmt(d['median'], '{:.1f}')}/{_fmt(d['p95'], '{:.1f}')}"

            rate = row["success_rate"]
            lines.append(
                f"{row['case']:<12} {_fmt(100 * rate if rate is not None else None, '{:.1f}'):>7}% "
                f"{pair('r_mae_mm'):>14} {pair('x_mae_mm'):>14} {pair('settling_time_s'):>15}"
            )
        for row in doc["summary"]:
            split = row.get("draws_balanced_vs_failed", {})
            if not row["failed_flights"] or not split:
                continue
            parts = []
            for key, label, scale in (
                ("latency_ms", "latency ms", 1.0),
                ("hover_error_rel", "hover-thrust error %", 100.0),
                ("pendulum_length_m", "L mm", 1e3),
                ("vehicle_mass_kg", "mass g", 1e3),
                ("pos_sigma_mm", "noise mm", 1.0),
            ):
                d = split[key]
                if d["failed_mean"] is None or d["balanced_mean"] is None:
                    parts.append(f"{label} -")
                    continue
                bad, ok = scale * d["failed_mean"], scale * d["balanced_mean"]
                parts.append(f"{label} {bad:.3g} (balanced {ok:.3g})")
            lines.append(f"  {row['case']} failed flights' means: " + ", ".join(parts))
        for row in doc["summary"]:
            cells = [
                f"{b['from_ms']:.0f}-{b['to_ms']:.0f}: "
                + ("-" if b["success_rate"] is None else f"{100 * b['success_rate']:.0f}%")
                for b in row.get("success_by_latency_ms", [])
            ]
            if cells:
                lines.append(f"  {row['case']} success by latency (ms): " + ", ".join(cells))
    lines.append(f"{len(doc['runs'])} runs in {doc['wall_seconds']:.1f} s wall")
    return "\n".join(lines)


def _report(args: argparse.Namespace) -> int:
    from gcs.eval import report

    config = load_config(args.config)
    try:
        paths = report.write_report(
            Path(args.out),
            latency=args.latency,
            seed=args.seed,
            config=config,
            workers=args.workers,
            knock_impulse_Ns=args.knock_impulse,
        )
    except report.MatplotlibMissingError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
