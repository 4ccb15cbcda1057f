"""Run flypend's benchmarks and gather their figures into one report.

    python -m benchmarks [NAME ...] [--json] [--results-dir DIR]

Each benchmark is its own module (`python -m benchmarks.NAME --json` prints one JSON
object); this runner starts each in a fresh interpreter, one after another, so that no
benchmark's JIT warm-up, threads or sockets disturb the next, and prints a table or, with
--json, one JSON document `{"benchmarks": {NAME: {...}}, "failed": {NAME: reason}}`.
`--results-dir DIR` also writes that document to a dated result file in DIR
(`benchmarks-<UTC time>.json`, see `gcs/core/results.py`); the docs quote the newest one.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from gcs.core.results import check_results_dir, write_result

BENCHMARKS = ("sim_speed", "mocap_decode", "gcs_latency", "idle_penalty", "control_robustness")
TIMEOUT_S = 300.0


def run_one(name: str) -> tuple[dict | None, str | None, float]:
    t0 = time.monotonic()
    try:
        proc = subprocess.run(
            [sys.executable, "-m", f"benchmarks.{name}", "--json"],
            capture_output=True,
            text=True,
            timeout=TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        return None, f"timed out after {TIMEOUT_S:.0f} s", time.monotonic() - t0
    elapsed = time.monotonic() - t0
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        return None, f"exit {proc.returncode}: {tail}", elapsed
    try:
        return json.loads(proc.stdout), None, elapsed
    except json.JSONDecodeError as exc:
        return None, f"did not print one JSON document: {exc}", elapsed


def _flatten(prefix: str, value: object, rows: list[tuple[str, str]]) -> None:
    if isinstance(value, dict):
        for key, sub in value.items():
            _flatten(f"{prefix}.{key}" if prefix else str(key), sub, rows)
    elif isinstance(value, float):
        rows.append((prefix, f"{value:.4g}"))
    else:
        rows.append((prefix, json.dumps(value) if not isinstance(value, str) else value))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks", description=__doc__.split("\n")[0]
    )
    parser.add_argument("names", nargs="*", metavar="NAME", help=f"any of {', '.join(BENCHMARKS)}")
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    parser.add_argument(
        "--results-dir",
        metavar="DIR",
        help="also write the JSON document to DIR/benchmarks-<UTC time>.json",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    argv_used = list(sys.argv[1:] if argv is None else argv)
    unknown = [n for n in args.names if n not in BENCHMARKS]
    if unknown:
        parser.exit(2, f"unknown benchmark {unknown[0]!r}; known: {', '.join(BENCHMARKS)}\n")
    names = args.names or list(BENCHMARKS)
    if args.results_dir:
        try:
            check_results_dir(args.results_dir)
        except ValueError as exc:
            parser.exit(2, f"{parser.prog}: error: {exc}\n")
    results: dict[str, dict] = {}
    failed: dict[str, str] = {}
    for name in names:
        if not args.json:
            print(f"running {name} ...", file=sys.stderr, flush=True)
        data, error, elapsed = run_one(name)
        if data is None:
            failed[name] = error or "unknown error"
        else:
            data.setdefault("benchmark_wall_s", round(elapsed, 2))
            results[name] = data
    document = {"benchmarks": results, "failed": failed}
    if args.results_dir:
        command = ["python", "-m", "benchmarks", *argv_used]
        path = write_result(args.results_dir, "benchmarks", document, command)
        print(f"results written to {path}", file=sys.stderr)
    if args.json:
        print(json.dumps(document, indent=2))
    else:
        for name, data in results.items():
            rows: list[tuple[str, str]] = []
            _flatten("", data, rows)
            print(f"\n== {name}")
            width = max(len(k) for k, _ in rows)
            for key, value in rows:
                print(f"  {key:<{width}}  {value}")
        for name, error in failed.items():
            print(f"\n== {name}: FAILED ({error})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
