"""`flypend-eval tune`: tune the controller for a vehicle and write a `flypend-gcs` config.

    flypend-eval tune [--vehicle FILE] [--mass KG] [--rod-length M] [--rod-mass KG]
                      [--attitude-t90 MS] [--hover-thrust NORM] [--latency MS]
                      [--latency-range LO:HI] [--noise MM,DEG]
                      [--controller adrc|lqr|both] [--config FILE] [--out FILE]
                      [--budget S] [--population N] [--max-generations N] [--flights N]
                      [--hover-seeds N] [--hover-duration S] [--extra-scenarios ...]
                      [--verify-seeds N] [--verify-flights N]
                      [--seed N] [--workers N] [--executor ...]
                      [--quiet] [--json] [--results-dir DIR]

The objective and the optimiser are in `gcs/eval/tune.py`, the vehicle in
`gcs/eval/tune_vehicle.py`. The written file holds every key that differs from the
defaults (the start configuration's own changes included), so `flypend-gcs --config
FILE` and `flypend-eval --config FILE` fly exactly what was tuned. Bad input: one line
on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from gcs.core.results import check_results_dir, write_result
from gcs.eval.executor import add_executor_flag
from gcs.eval.tune import EXTRAS, Objective, meets_targets, tune
from gcs.eval.tune_vehicle import VehicleDescription, load_vehicle
from gcs.station.config import ConfigError, FlypendConfig, load_config

PROG = "flypend-eval"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def _number(low: float, high: float) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (math.isfinite(value) and low <= value <= high):
            raise argparse.ArgumentTypeError(f"expected a number in [{low:g}, {high:g}]")
        return value

    return parse


def _count(low: int) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected at least {low}, got {text!r}")
        return value

    return parse


def _pair(text: str, sep: str, what: str) -> tuple[float, float]:
    a, found, b = text.partition(sep)
    try:
        lo, hi = float(a), float(b if found else a)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo >= 0.0 and hi >= 0.0):
        raise argparse.ArgumentTypeError(f"expected {what} of finite numbers >= 0")
    return lo, hi


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Tune the controller for a vehicle.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    t = sub.add_parser(
        "tune",
        help="tune the cascade's bandwidths or the LQR's weights for a vehicle",
        description="CMA-ES on the lockstep simulator of the described vehicle: Monte Carlo "
        "success first, then hover error, knock margin and tracking; writes a config "
        "that flypend-gcs --config takes.",
    )
    v = t.add_argument_group("the vehicle (flags override --vehicle FILE)")
    v.add_argument("--vehicle", metavar="FILE", help="TOML file with a [vehicle] table")
    v.add_argument("--mass", type=_number(0.05, 20.0), metavar="KG", help="vehicle mass")
    v.add_argument(
        "--rod-length", type=_number(0.05, 3.0), metavar="M", help="pivot to the rod's centre"
    )
    v.add_argument("--rod-mass", type=_number(0.001, 2.0), metavar="KG", help="rod mass")
    v.add_argument(
        "--attitude-t90",
        type=_number(20.0, 500.0),
        metavar="MS",
        help="the onboard attitude loop's time to 90 %% of a 10° step (default: the "
        "simulator's, 69 ms)",
    )
    v.add_argument(
        "--hover-thrust",
        type=_number(0.1, 0.9),
        metavar="NORM",
        help="the vehicle's hover thrust, 0..1 (default: the simulator's)",
    )
    v.add_argument(
        "--latency",
        type=_number(0.0, 300.0),
        metavar="MS",
        help="total latency the station starts its estimate from and the fixed runs fly "
        "(default 40)",
    )
    v.add_argument(
        "--latency-range",
        type=lambda s: _pair(s, ":", "LO:HI in ms"),
        metavar="LO:HI",
        help="the Monte Carlo's latency range in ms (default 20:80)",
    )
    v.add_argument(
        "--noise",
        type=lambda s: _pair(s, ",", "MM,DEG"),
        metavar="MM,DEG",
        help="mocap noise, one sigma per axis (default 0.5,0.2)",
    )
    t.add_argument("--controller", choices=("adrc", "lqr", "both"), default="adrc")
    t.add_argument("--config", metavar="FILE", help="start configuration (default: defaults)")
    t.add_argument("--out", metavar="FILE", default="tuned.toml", help="(default tuned.toml)")
    t.add_argument(
        "--budget",
        type=_number(1.0, 86400.0),
        default=600.0,
        metavar="S",
        help="wall-clock budget in seconds; no generation starts that would not fit (default 600)",
    )
    t.add_argument("--population", type=_count(2), default=6, help="CMA-ES population")
    t.add_argument("--max-generations", type=_count(0), default=None, metavar="N")
    t.add_argument(
        "--flights", type=_count(0), default=12, help="Monte Carlo flights per candidate"
    )
    t.add_argument(
        "--hover-seeds", type=_count(1), default=2, help="hover runs per candidate (seeds 0..N-1)"
    )
    t.add_argument(
        "--verify-seeds",
        type=_count(0),
        default=10,
        metavar="N",
        help="fly the best on the whole 30 s hover over seeds 0..N-1, within the budget "
        "(default 10; 0: skip)",
    )
    t.add_argument(
        "--verify-flights",
        type=_count(0),
        default=0,
        metavar="N",
        help="then fly the best on a Monte Carlo of N whole flights, after the budget "
        "(default 0: skip)",
    )
    t.add_argument(
        "--hover-duration",
        type=_number(3.0, 600.0),
        default=15.0,
        metavar="S",
        help="length of the searched hover and Monte Carlo flights (default 15; the hover "
        "scenario is 30 s, the errors are maxima over the last 10 s)",
    )
    t.add_argument(
        "--extra-scenarios",
        nargs="*",
        choices=EXTRAS,
        default=list(EXTRAS),
        metavar="NAME",
        help="also fly these per candidate: knock, knock_late (the knock at the latency "
        "range's top), circle, circle-fast; none: hover and Monte Carlo only (default: all)",
    )
    t.add_argument("--seed", type=_count(0), default=0, help="draws and CMA-ES (default 0)")
    t.add_argument("--workers", type=_count(1), default=None, help="processes (default 2)")
    add_executor_flag(t)
    t.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    t.add_argument("--json", action="store_true", help="print the whole JSON document")
    t.add_argument("--results-dir", metavar="DIR", help="also write DIR/tune-<UTC time>.json")
    return p


def vehicle_from_args(args: argparse.Namespace) -> VehicleDescription:
    desc = load_vehicle(args.vehicle) if args.vehicle else VehicleDescription()
    changes: dict[str, Any] = {}
    for flag, key, scale in (
        ("mass", "vehicle_mass_kg", 1.0),
        ("rod_length", "pendulum_length_m", 1.0),
        ("rod_mass", "pendulum_mass_kg", 1.0),
        ("attitude_t90", "attitude_t90_s", 1e-3),
        ("hover_thrust", "hover_thrust_norm", 1.0),
        ("latency", "latency_ms", 1.0),
    ):
        if getattr(args, flag) is not None:
            changes[key] = scale * getattr(args, flag)
    if args.latency_range is not None:
        changes["latency_range_ms"] = args.latency_range
    if args.noise is not None:
        changes["noise_pos_mm"], changes["noise_rot_deg"] = args.noise
    return dataclasses.replace(desc, **changes)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value), ensure_ascii=False)


def _diff(obj: Any, default: Any, name: str, out: list[str]) -> None:
    scalars, tables = [], []
    for f in dataclasses.fields(obj):
        value, base = getattr(obj, f.name), getattr(default, f.name)
        if dataclasses.is_dataclass(value):
            tables.append((f.name, value, base))
        elif value != base and value is not None:
            scalars.append(f"{f.name} = {_toml_value(value)}")
    if scalars:
        out += ["", f"[{name}]", *scalars]
    for sub, value, base in tables:
        _diff(value, base, f"{name}.{sub}", out)


def config_toml(config: FlypendConfig, header: Sequence[str] = ()) -> str:
    """The keys of `config` that differ from the defaults, as a config file."""
    out = [f"# {line}" for line in header]
    for section in ("control", "mocap", "station"):
        _diff(getattr(config, section), getattr(FlypendConfig(), section), section, out)
    return "\n".join(out).lstrip("\n") + "\n"


def _check_writable(path: Path) -> None:
    parent = path.resolve().parent
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise ValueError(f"cannot write {path}: {parent} is not a writable folder")


def _merge(results: list[dict[str, Any]]) -> FlypendConfig:
    """One config from the tuned controllers: the better one flies, both are tuned."""
    best = min(results, key=lambda r: r["best"]["score"]["cost"])
    config: FlypendConfig = best["config"]
    control = dataclasses.replace(config.control, controller=best["controller"])
    for r in results:
        if r["controller"] == "lqr":
            control = dataclasses.replace(control, lqr=r["config"].control.lqr)
        else:
            tuned = r["config"].control
            control = dataclasses.replace(
                control, pendulum=tuned.pendulum, position=tuned.position, altitude=tuned.altitude
            )
    return dataclasses.replace(config, control=control)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        return _tune(args, argv)
    except (ConfigError, ValueError, OSError) as exc:
        print(f"{PROG}: error: {exc}".splitlines()[0], file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


def _tune(args: argparse.Namespace, argv: list[str]) -> int:
    if args.results_dir:
        check_results_dir(args.results_dir)
    out = Path(args.out)
    _check_writable(out)
    desc = vehicle_from_args(args)
    start = load_config(args.config)
    objective = Objective(
        desc,
        args.flights,
        args.hover_seeds,
        args.seed,
        args.hover_duration,
        tuple(args.extra_scenarios),
    )
    controllers = ["adrc", "lqr"] if args.controller == "both" else [args.controller]
    results = [
        tune(
            c,
            start,
            objective,
            budget_s=args.budget / len(controllers),
            population=args.population,
            max_generations=args.max_generations,
            verify_seeds=args.verify_seeds,
            verify_flights=args.verify_flights,
            workers=args.workers,
            executor=args.executor,
            progress=not args.quiet,
        )
        for c in controllers
    ]
    config = _merge(results)
    header = [
        f"written by {PROG} {' '.join(argv)}",
        f"vehicle: {json.dumps(dataclasses.asdict(desc))}",
    ]
    text = config_toml(config, header)
    _write_checked(text, out)
    for r in results:
        r.pop("config")
    document = {
        "tune": results,
        "vehicle": dataclasses.asdict(desc),
        "objective": {k: v for k, v in dataclasses.asdict(objective).items() if k != "vehicle"},
        "flies": config.control.controller,
        "meets_targets_on_search_runs": {
            r["controller"]: meets_targets(r["best"]["score"]) for r in results
        },
        "config_path": str(out),
        "config_toml": text,
        "executor": str(args.executor),
    }
    if args.results_dir:
        path = write_result(args.results_dir, "tune", document, [PROG, *argv])
        print(f"results written to {path}", file=sys.stderr)
    if args.json:
        json.dump(document, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(format_summary(document))
    return 0


def _write_checked(text: str, out: Path) -> None:
    """Write the config and load it back, so a file that does not load is never left."""
    out.write_text(text, encoding="utf-8")
    load_config(out)


def _fmt(value: Any) -> str:
    return "-" if value is None else f"{value:.3g}" if isinstance(value, float) else str(value)


def format_summary(doc: dict[str, Any]) -> str:
    lines = []
    for r in doc["tune"]:
        start, best = r["start"], r["best"]
        lines.append(
            f"{r['controller']}: cost {start['score']['cost']:.3f} -> {best['score']['cost']:.3f} "
            f"in {r['generations']} generations, {r['evaluations']} candidates, "
            f"{r['wall_seconds']:.0f} s"
        )
        for key in r["knobs"]:
            lines.append(f"  {key}: {start['values'][key]:.4g} -> {best['values'][key]:.4g}")
        s = best["score"]
        w = s["hover_worst"]
        lines.append(
            f"  best: Monte Carlo {100 * s['montecarlo_success_rate']:.1f} %, hover worst "
            f"settling {_fmt(w['settling_time_s'])} s, X/Y {_fmt(w['xy_mae_mm'])} mm, "
            f"r/s {_fmt(w['rs_mae_mm'])} mm, knock peak r {_fmt(s['knock_peak_r_mm'])} / "
            f"{_fmt(s['knock_late_peak_r_mm'])} mm (late), circle RMSE "
            f"{_fmt(s['circle_track_rmse_mm'])} / {_fmt(s['circle_fast_track_rmse_mm'])} mm "
            "(fast); targets "
            + ("met" if doc["meets_targets_on_search_runs"][r["controller"]] else "not met")
        )
        v = r["verification"]
        if v is not None and "hover_worst" in v:
            w = v["hover_worst"]
            lines.append(
                f"  verified on {v['hover_seeds']} whole hovers: {v['balanced']} balanced, worst "
                f"settling {_fmt(w['settling_time_s'])} s, X/Y {_fmt(w['xy_mae_mm'])} mm, "
                f"r/s {_fmt(w['rs_mae_mm'])} mm; hover targets "
                + ("met" if v.get("meets_hover_targets") else "not met")
            )
        if v is not None and "montecarlo_flights" in v:
            lines.append(
                f"  verified on a {v['montecarlo_flights']}-flight Monte Carlo: "
                f"{100 * v['montecarlo_success_rate']:.1f} % balanced "
                f"({v['montecarlo_wall_s']:.0f} s, after the budget)"
            )
    lines.append(f"wrote {doc['config_path']} (flies {doc['flies']})")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
