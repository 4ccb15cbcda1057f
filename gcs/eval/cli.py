"""`flypend-eval`: scenarios flown in lockstep, metrics as a table or one JSON document.

    flypend-eval [SCENARIO ...] [--controller adrc|lqr|both] [--latency paper|ideal|MS]
                 [--no-delay-comp] [--tau-hat MS|match] [--knock-impulse NS] [--seed N]
                 [--noise paper|off|MM,DEG] [--host-pauses HZ]
                 [--config FILE] [--json] [--results-dir DIR] [--rrd PATH] [--find-max]
                 [--find-max-latency] [--workers N]

Without scenarios all six named scenarios are flown (docs/conventions.md, "Scenarios").
`--results-dir DIR` also writes the JSON document to a dated result file in DIR
(`gcs/results.py`). Bad input is one line on stderr and exit 2. `flypend-eval sweep ...`
and `flypend-eval report ...` are handed to `gcs/eval/sweep_cli.py`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

from gcs.config import ConfigError, load_config
from gcs.eval.find_max import find_max_impulse, find_max_latency
from gcs.eval.host_pauses import HostPauses
from gcs.eval.runner import CONTROLLERS, RunSpec, run_many
from gcs.results import check_results_dir, write_result
from gcs.scenarios import SCENARIO_NAMES, get_scenario
from gcs.telemetry import TelemetryError
from vehicle_sim.profiles import NOISE_OFF, NOISE_PAPER, NoiseProfile, parse_latency

PROG = "flypend-eval"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"{PROG}: error: {message} (see {PROG} --help)", file=sys.stderr)
        raise SystemExit(2)


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value >= 0.0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return value


def _latency(text: str) -> str:
    try:
        parse_latency(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _tau_hat(text: str) -> str | float:
    if text.strip().lower() == "match":
        return "match"
    value = _non_negative(text)
    if value > 500.0:
        raise argparse.ArgumentTypeError(f"τ̂ must be at most 500 ms, got {text!r}")
    return value


def _noise(text: str) -> str:
    parse_noise(text)
    return text


def parse_noise(text: str) -> NoiseProfile:
    """`paper`, `off`, or `MM,DEG` (one sigma per axis)."""
    key = text.strip().lower()
    if key == "paper":
        return NOISE_PAPER
    if key == "off":
        return NOISE_OFF
    try:
        mm, deg = (float(v) for v in key.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"bad noise {text!r}: expected paper, off or MM,DEG such as 0.5,0.2"
        ) from None
    if not (math.isfinite(mm) and math.isfinite(deg) and mm >= 0.0 and deg >= 0.0):
        raise argparse.ArgumentTypeError(f"bad noise {text!r}: sigmas must be >= 0")
    return NoiseProfile(mm / 1e3, math.radians(deg))


def _host_pauses(text: str) -> float:
    value = _non_negative(text)
    if value > 50.0:
        raise argparse.ArgumentTypeError(f"host pauses must be at most 50 per s, got {text!r}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"seed must be in 0..2^63-1, got {text!r}")
    return value


def _workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"need at least 1 worker, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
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
        type=_latency,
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
        type=_tau_hat,
        default=None,
        metavar="MS|match",
        help="the compensation's latency estimate τ̂ in ms (where the in-flight estimate "
        "starts), or 'match' for the run's latency "
        "(default: control.delay.latency_s of the config, 40 ms)",
    )
    p.add_argument(
        "--knock-impulse",
        type=_non_negative,
        default=None,
        metavar="NS",
        help="impulse of the knocks in N·s (default 0.01)",
    )
    p.add_argument("--seed", type=_seed, default=0, help="mocap noise seed (default 0)")
    p.add_argument(
        "--noise",
        type=_noise,
        default="paper",
        metavar="paper|off|MM,DEG",
        help="mocap noise: paper = 0.5 mm and 0.2° per axis (default), off, or one sigma "
        "in mm and degrees",
    )
    p.add_argument(
        "--host-pauses",
        type=_host_pauses,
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
        type=_workers,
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


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


_TABLE = (
    ("scenario", "scenario", "{}"),
    ("controller", "ctrl", "{}"),
    ("balanced", "balanced", "{}"),
    ("settling_time_s", "settle_s", "{:.2f}"),
    ("x_mae_mm", "x_mae", "{:.1f}"),
    ("y_mae_mm", "y_mae", "{:.1f}"),
    ("r_mae_mm", "r_mae", "{:.1f}"),
    ("s_mae_mm", "s_mae", "{:.1f}"),
    ("track_rmse_mm", "trk_rmse", "{:.1f}"),
    ("track_max_mm", "trk_max", "{:.1f}"),
    ("knock_peak_r_mm", "knk_r", "{:.1f}"),
    ("knock_peak_x_mm", "knk_x", "{:.1f}"),
    ("knock_recovery_s", "knk_rec_s", "{:.2f}"),
    ("max_tilt_deg", "tilt_deg", "{:.1f}"),
    ("sim_seconds", "sim_s", "{:.1f}"),
    ("wall_seconds", "wall_s", "{:.2f}"),
)


def format_table(rows: list[dict[str, Any]]) -> str:
    columns = list(_TABLE)
    for extra, title, fmt in (
        ("knock_max_impulse_Ns", "max_J_Ns", "{:.4f}"),
        ("max_latency_ms", "max_lat_ms", "{:.1f}"),
    ):
        if any(extra in row for row in rows):
            columns.append((extra, title, fmt))
    cells = [[title for _, title, _ in columns]]
    for row in rows:
        line = []
        for key, _, fmt in columns:
            value = row.get(key)
            line.append("-" if value is None else fmt.format(value))
        cells.append(line)
    widths = [max(len(r[i]) for r in cells) for i in range(len(columns))]
    lines = []
    for r in cells:
        pairs = enumerate(zip(r, widths, strict=True))
        parts = [c.rjust(w) if i > 1 else c.ljust(w) for i, (c, w) in pairs]
        lines.append("  ".join(parts).rstrip())
    return "\n".join(lines)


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
    args = build_parser().parse_args(argv)
    try:
        return _main(args, argv)
    except (ConfigError, TelemetryError, ValueError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: one line, unless asked for the traceback
        if os.environ.get("FLYPEND_DEBUG"):
            raise
        print(
            f"{PROG}: internal error: {type(exc).__name__}: {exc} "
            "(FLYPEND_DEBUG=1 shows the traceback)",
            file=sys.stderr,
        )
        return 1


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
    rows = [{k: _clean(v) for k, v in row.items()} for row in results]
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
