"""`flypend-eval`: scenarios flown in lockstep, metrics as a table or one JSON document.

    flypend-eval [SCENARIO ...] [--controller adrc|lqr|both] [--latency paper|ideal|MS]
                 [--no-delay-comp] [--tau-hat MS|match] [--knock-impulse NS] [--seed N]
                 [--noise paper|off|MM,DEG] [--host-pauses HZ]
                 [--config FILE] [--json] [--results-dir DIR] [--rrd PATH] [--find-max]
                 [--find-max-latency] [--workers N]

Without scenarios all six named scenarios are flown (docs/conventions.md, "Scenarios").
`--results-dir DIR` also writes the JSON document to a dated result file in DIR
(`gcs/core/results.py`). Bad input is one line on stderr and exit 2. `flypend-eval sweep ...`
and `flypend-eval report ...` are handed to `gcs/eval/sweep_cli.py`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gcs.core import cli_toolkit
from gcs.core.profiles import parse_latency
from gcs.core.results import check_results_dir, write_result
from gcs.core.scenarios import SCENARIO_NAMES, get_scenario
from gcs.eval.find_max import find_max_impulse, find_max_latency
from gcs.eval.flag_values import parse_noise, tau_hat
from gcs.eval.host_pauses import HostPauses
from gcs.eval.metrics_table import format_table
from gcs.eval.runner import CONTROLLERS, RunSpec, run_many
from gcs.station.config import ConfigError, load_config
from gcs.station.telemetry import TelemetryError

PROG = "flypend-eval"


def build_parser() -> argparse.ArgumentParser:
    p = cli_toolkit.CliParser(
        prog=PROG,
        description=(
            "Fly scenarios in lockstep (simulator, mocap, controller and link in one process, "
            "far faster than real time) and print their metrics."
        ),
        epilog=f"Also: {PROG} sweep latency|knock|montecarlo ... and {PROG} report ... "
        f"(see {PROG} sweep --help).",
    )
    p.add_argument(
        "scenarios",
        nargs="*",
        metavar="SCENARIO",
        help=f"scenarios to fly (default: all of {', '.join(SCENARIO_NAMES)})",
    )
    p.add_argument(
        "--controller",
        choices=(*CONTROLLERS, "both"),
        default="adrc",
        help="cascade ADRC, the LQR baseline, or both (default: adrc)",
    )
    p.add_argument(
        "--latency",
        type=cli_toolkit.checked_by(parse_latency),
        default="paper",
        metavar="paper|ideal|MS",
        help="paper = 10 ms mocap + 30 ms link; ideal = none; MS = total ms split 1:3 "
        "(default: paper)",
    )
    p.add_argument(
        "--no-delay-comp",
        action="store_true",
        help="turn the latency compensation off (control.delay.method = none)",
    )
    p.add_argument(
        "--tau-hat",
        type=tau_hat,
        default=None,
        metavar="MS|match",
        help="the compensation's latency estimate τ̂ in ms (where the in-flight estimate "
        "starts), or 'match' for the run's latency "
        "(default: control.delay.latency_s of the config, 40 ms)",
    )
    p.add_argument(
        "--knock-impulse",
        type=cli_toolkit.non_negative,
        default=None,
        metavar="NS",
        help="impulse of the knocks in N·s (default 0.01)",
    )
    p.add_argument("--seed", type=cli_toolkit.seed, default=0, help="mocap noise seed (default 0)")
    p.add_argument(
        "--noise",
        type=cli_toolkit.checked_by(parse_noise),
        default="paper",
        metavar="paper|off|MM,DEG",
        help="mocap noise: paper = 0.5 mm and 0.2° per axis (default), off, or one sigma "
        "in mm and degrees",
    )
    p.add_argument(
        "--host-pauses",
        type=cli_toolkit.number(0.0, 50.0),
        default=0.0,
        metavar="HZ",
        help="pause the station this often per second, 15 ms + an exponential of mean "
        "25 ms each, as a busy virtual machine does (default 0: never)",
    )
    p.add_argument("--config", metavar="FILE", help="flypend TOML configuration")
    p.add_argument("--json", action="store_true", help="print one JSON document instead")
    p.add_argument(
        "--results-dir",
        metavar="DIR",
        help="also write the JSON document to a dated result file DIR/eval-<UTC time>.json",
    )
    p.add_argument(
        "--rrd",
        metavar="PATH",
        help="write a Rerun recording; with several runs one file per run, "
        "PATH's stem + -SCENARIO-CONTROLLER",
    )
    p.add_argument(
        "--find-max",
        action="store_true",
        help="bisect the largest knock impulse that stays balanced (knock_max_impulse_Ns)",
    )
    p.add_argument(
        "--find-max-latency",
        action="store_true",
        help="bisect the largest total latency in ms that stays balanced (max_latency_ms), "
        "upwards from --latency",
    )
    p.add_argument(
        "--workers",
        type=cli_toolkit.count,
        default=None,
        help="processes to run on (default: 2, or 1 on a 1-core machine)",
    )
    return p


@dataclass(frozen=True)
class _Job:
    """One row of the output: a run, or a bisection around runs."""

    kind: str  # "run" | "impulse" | "latency"
    spec: RunSpec
    tau_hat: str | float | None = None


def _do_job(job: _Job) -> dict[str, Any]:
    spec = job.spec
    if job.kind == "run":
        return spec.run().row()
    options = dict(spec.options)
    if job.kind == "impulse":
        options.pop("knock_impulse_Ns", None)
        found = find_max_impulse(spec.scenario, spec.controller, spec.latency, spec.seed, **options)
        key = "knock_max_impulse_Ns"
    else:
        options.pop("tau_hat_s", None)
        lo_ms = 1e3 * parse_latency(spec.latency).total_s
        found = find_max_latency(
            spec.scenario, spec.controller, spec.seed, tau_hat=job.tau_hat, lo_ms=lo_ms, **options
        )
        key = "max_latency_ms"
    # the metrics of the run at the answer; if even the start failed, of that run
    run = found.best_run if found.best_run is not None else found.first_failed_run
    row = run.row()
    row[key] = found.best
    row["bisection_runs"] = len(found.evaluations)
    row["bisection_probes"] = [[value, ok] for value, ok in found.evaluations]
    return row


def _rrd_paths(base: str, pairs: list[tuple[str, str]]) -> list[str]:
    if len(pairs) == 1:
        return [base]
    path = Path(base)
    suffix = path.suffix or ".rrd"
    return [str(path.with_name(f"{path.stem}-{s}-{c}{suffix}")) for s, c in pairs]


def _check_writable(path: str) -> None:
    parent = Path(path).resolve().parent
    if parent.exists():
        if not parent.is_dir() or not os.access(parent, os.W_OK):
            raise TelemetryError(f"cannot write recording {path}: {parent} is not writable")
    else:
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise TelemetryError(f"cannot write recording {path}: {exc.strerror}") from None


SUBCOMMANDS = ("sweep", "report")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "tune":  # gcs/eval/tune_cli.py
        from gcs.eval.tune_cli import main as tune_main

        return tune_main(argv)
    if argv and argv[0] in SUBCOMMANDS:
        # sweeps and paper-style figures: gcs/eval/sweep_cli.py
        from gcs.eval.sweep_cli import main as sweep_main

        return sweep_main(argv)
    args = cli_toolkit.parse_or_exit(build_parser(), PROG, argv)
    try:
        return _main(args, argv)
    except (ConfigError, TelemetryError, ValueError) as exc:
        return cli_toolkit.report_usage(PROG, exc)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return cli_toolkit.EXIT_INTERRUPTED
    except Exception as exc:  # a bug: one line, unless asked for the traceback
        return cli_toolkit.report_internal_error(PROG, exc)


def _main(args: argparse.Namespace, argv: list[str]) -> int:
    names = args.scenarios or list(SCENARIO_NAMES)
    if args.results_dir:
        check_results_dir(args.results_dir)
    for name in names:
        get_scenario(name)  # ValueError naming the known scenarios
    if args.find_max and args.find_max_latency:
        raise ValueError("choose one of --find-max and --find-max-latency")
    if args.find_max:
        without = [n for n in names if not get_scenario(n).knocks]
        if without:
            raise ValueError(
                f"--find-max needs scenarios with a knock (knock, paper), not {', '.join(without)}"
            )
    if args.rrd and (args.find_max or args.find_max_latency):
        raise ValueError("--rrd records single runs; it cannot be combined with --find-max*")
    config = load_config(args.config)
    controllers = list(CONTROLLERS) if args.controller == "both" else [args.controller]
    pairs = [(n, c) for n in names for c in controllers]
    rrd_paths = _rrd_paths(args.rrd, pairs) if args.rrd else [None] * len(pairs)
    for path in rrd_paths:
        if path is not None:
            _check_writable(path)

    tau_hat_s = None
    if isinstance(args.tau_hat, float):
        tau_hat_s = args.tau_hat / 1e3
    elif args.tau_hat == "match":
        tau_hat_s = parse_latency(args.latency).total_s
    kind = "impulse" if args.find_max else "latency" if args.find_max_latency else "run"
    jobs = []
    for (name, ctrl), rrd in zip(pairs, rrd_paths, strict=True):
        options: dict[str, Any] = {
            "config": config,
            "delay_comp": not args.no_delay_comp,
            "tau_hat_s": tau_hat_s,
            "knock_impulse_Ns": args.knock_impulse,
            "noise": parse_noise(args.noise),
            "host_pauses": HostPauses(args.host_pauses) if args.host_pauses > 0 else None,
            "rrd_path": rrd,
        }
        jobs.append(_Job(kind, RunSpec(name, ctrl, args.latency, args.seed, options), args.tau_hat))

    start = time.perf_counter()
    results = run_many(jobs, args.workers, fn=_do_job)
    rows = [cli_toolkit.clean_json(row) for row in results]
    wall = time.perf_counter() - start
    if args.json or args.results_dir:
        document = {
            "runs": rows,
            "settings": {
                "latency": args.latency,
                "latency_ms": 1e3 * parse_latency(args.latency).total_s,
                "delay_comp": not args.no_delay_comp,
                "tau_hat_ms": "match"
                if args.tau_hat == "match" and kind == "latency"
                else 1e3 * (tau_hat_s if tau_hat_s is not None else config.control.delay.latency_s),
                "delay_method": "none" if args.no_delay_comp else config.control.delay.method,
                "knock_impulse_Ns": args.knock_impulse,
                "noise": args.noise,
                "host_pauses_hz": args.host_pauses,
                "seed": args.seed,
                "config": args.config,
            },
            "wall_seconds": wall,
        }
    if args.results_dir:
        path = write_result(args.results_dir, "eval", document, [PROG, *argv])
        print(f"results written to {path}", file=sys.stderr)
    if args.json:
        json.dump(document, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_table(rows))
        comp = "off" if args.no_delay_comp else "on"
        pauses = f"host pauses {args.host_pauses:g}/s, " if args.host_pauses else ""
        print(
            f"\nlatency {args.latency}, compensation {comp}, noise {args.noise}, "
            f"{pauses}seed {args.seed}; "
            f"{len(rows)} rows in {wall:.1f} s wall"
        )
        for path in rrd_paths:
            if path is not None:
                print(f"recording: {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
