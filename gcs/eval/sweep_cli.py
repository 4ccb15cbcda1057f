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
DIR/sweep-<sweep>-<UTC time>.json with everything but the per-run rows (`gcs/core/results.py`).
Bad input: one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gcs.core import cli_toolkit
from gcs.core.profiles import parse_latency
from gcs.core.results import check_results_dir, write_result
from gcs.core.scenarios import SCENARIO_NAMES
from gcs.eval import sweeps
from gcs.eval.executor import add_executor_flag
from gcs.eval.flag_values import tau_hat
from gcs.eval.sweep_summary import format_summary
from gcs.station.config import ConfigError, load_config

PROG = "flypend-eval"


def _case(text: str) -> sweeps.ControlCase:
    try:
        return sweeps.parse_case(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _range_ms(text: str) -> tuple[float, float]:
    lo_text, sep, hi_text = text.partition(":")
    try:
        lo, hi = float(lo_text), float(hi_text if sep else lo_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO:HI in ms, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi <= 1000.0):
        raise argparse.ArgumentTypeError(f"expected 0 <= LO <= HI <= 1000 ms, got {text!r}")
    return lo, hi


_number = cli_toolkit.number
_latency = cli_toolkit.checked_by(parse_latency)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--seed", type=cli_toolkit.seed, default=0, help="seed of noise and draws (default 0)"
    )
    p.add_argument("--config", metavar="FILE", help="flypend TOML configuration")
    p.add_argument("--workers", type=cli_toolkit.count, default=None, help="processes (default 2)")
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
    p = cli_toolkit.CliParser(
        prog=PROG, description="Sweeps over the lockstep evaluator and paper-style report."
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=cli_toolkit.CliParser)
    sweep = sub.add_parser("sweep", help="latency, knock impulse or Monte Carlo sweep")
    kinds = sweep.add_subparsers(dest="sweep", required=True, parser_class=cli_toolkit.CliParser)

    lat = kinds.add_parser("latency", help="where each controller stops balancing")
    lat.add_argument(
        "--min-ms", type=_number(0.0, 1000.0), default=0.0, help="first latency (default 0)"
    )
    lat.add_argument(
        "--max-ms", type=_number(0.0, 1000.0), default=150.0, help="last latency (default 150)"
    )
    lat.add_argument(
        "--step-ms", type=_number(0.0, 1000.0, above_low=True), default=10.0, help="(default 10)"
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
        type=tau_hat,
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
        type=_number(0.0, 1.0, above_low=True),
        default=0.02,
        metavar="NS",
        help="first upper bracket of the bisection (doubles while it balances; default 0.02)",
    )
    knock.add_argument(
        "--tol",
        type=_number(0.0, 1.0, above_low=True),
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
    mc.add_argument("-n", "--flights", type=cli_toolkit.count, default=200, help="(default 200)")
    mc.add_argument(
        "--cases", nargs="+", type=_case, default=None, metavar="CASE", help="default adrc lqr"
    )
    mc.add_argument("--scenario", choices=SCENARIO_NAMES, default="hover", help="(default hover)")
    mc.add_argument(
        "--duration",
        type=_number(0.0, 600.0, above_low=True),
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
        type=tau_hat,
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
    rep.add_argument(
        "--seed", type=cli_toolkit.seed, default=0, help="mocap noise seed (default 0)"
    )
    rep.add_argument("--config", metavar="FILE", help="flypend TOML configuration")
    rep.add_argument(
        "--workers", type=cli_toolkit.count, default=None, help="processes (default 2)"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = cli_toolkit.parse_or_exit(build_parser(), PROG, argv)
    try:
        if args.command == "report":
            return _report(args)
        return _sweep(args, argv)
    except (ConfigError, ValueError, OSError) as exc:
        return cli_toolkit.report_usage(PROG, exc)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return cli_toolkit.EXIT_INTERRUPTED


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
        summary = cli_toolkit.clean_json({k: v for k, v in doc.items() if k != "runs"})
        path = write_result(args.results_dir, f"sweep-{name}", summary, [PROG, *argv])
        print(f"results written to {path}", file=sys.stderr)
    if args.json:
        json.dump(cli_toolkit.clean_json(doc), sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_summary(doc))
        if out_dir is not None:
            print(f"wrote {out_dir / (name + '.json')} and {out_dir / (name + '.csv')}")
    return 0


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    path.write_text(json.dumps(cli_toolkit.clean_json(doc), indent=2) + "\n", encoding="utf-8")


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
        return cli_toolkit.report_usage(PROG, exc)
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
