"""Executor throughput: the local process pool against a local Dask cluster, same run.

    python -m benchmarks.executor_throughput [--flights 1000] [--workers 2] [--duration S]
                                             [--config FILE] [--json] [--results-dir DIR]

Flies the same `flypend-eval sweep montecarlo` (cascade ADRC, `hover`, the bundled
distribution, seed 0) twice: on the forked local pool with `--workers` processes and on
a Dask distributed `LocalCluster` this benchmark starts on loopback with as many
single-threaded worker processes. Both are warmed up first (the simulator kernel compiled
or loaded in every worker) and then timed. Reported: flights per second of each, the
ratio Dask / local, both success rates, whether every per-flight row is identical
(all keys but `wall_seconds`), and every failed flight with its drawn parameters. Needs
Dask distributed (`pip install -e ".[cluster]"`). With 1,000 flights it takes about
twice the time of one 1,000-flight Monte Carlo on the machine.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from typing import Any

from gcs.core.results import check_results_dir, write_result
from gcs.eval.montecarlo import DRAW_KEYS, montecarlo
from gcs.eval.sweep_runs import ControlCase
from gcs.station.config import FlypendConfig, load_config

PROG = "python -m benchmarks.executor_throughput"
ADRC = ControlCase("adrc")


def _comparable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in rows]


def _timed(n: int, duration_s: float | None, **kw: Any) -> tuple[dict[str, Any], float]:
    start = time.perf_counter()
    doc = montecarlo(n, controllers=(ADRC,), duration_s=duration_s, progress=False, **kw)
    return doc, time.perf_counter() - start


def measure(
    flights: int = 1000,
    workers: int = 2,
    duration_s: float | None = None,
    config: FlypendConfig | None = None,
) -> dict:
    from distributed import LocalCluster

    warm = 2 * workers
    local_warm, _ = _timed(warm, 3.0, workers=workers, config=config)
    local, local_s = _timed(flights, duration_s, workers=workers, config=config)
    with LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        silence_logs=logging.CRITICAL,  # the workers' shutdown chatter, not a failure
    ) as cluster:
        executor = "dask://" + cluster.scheduler_address.removeprefix("tcp://")
        dask_warm, _ = _timed(warm, 3.0, executor=executor, config=config)
        remote, dask_s = _timed(flights, duration_s, executor=executor, config=config)
    a, b = _comparable(local["runs"]), _comparable(remote["runs"])
    mismatched = [ra["flight"] for ra, rb in zip(a, b, strict=True) if ra != rb]
    failed = [
        {"flight": r["flight"], "seed": r["seed"], **{k: r[k] for k in DRAW_KEYS}}
        for r in local["runs"]
        if not r["balanced"]
    ]
    return {
        "flights": flights,
        "scenario": local["settings"]["scenario"],
        "duration_s": local["settings"]["duration_s"],
        "workers": workers,
        "local_flights_per_s": flights / local_s,
        "dask_flights_per_s": flights / dask_s,
        "ratio_dask_over_local": local_s / dask_s,
        "local_wall_s": local_s,
        "dask_wall_s": dask_s,
        "local_success_rate": local["summary"][0]["success_rate"],
        "dask_success_rate": remote["summary"][0]["success_rate"],
        "rows_identical": not mismatched and len(a) == len(b),
        "warmup_rows_identical": _comparable(local_warm["runs"]) == _comparable(dask_warm["runs"]),
        "mismatched_flights": mismatched,
        "failed_flights": failed,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    p.add_argument("--flights", type=int, default=1000, help="Monte Carlo flights (default 1000)")
    p.add_argument("--workers", type=int, default=2, help="pool processes = Dask workers")
    p.add_argument("--duration", type=float, default=None, help="flight length in s")
    p.add_argument("--config", metavar="FILE", help="flypend TOML configuration")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--results-dir", metavar="DIR", help="also write a dated result file")
    args = p.parse_args(argv)
    if args.flights < 1 or args.workers < 1:
        print(f"{PROG}: error: --flights and --workers must be at least 1", file=sys.stderr)
        return 2
    try:
        import distributed  # noqa: F401
    except ImportError:
        hint = 'pip install -e ".[cluster]"'
        print(f"{PROG}: error: needs Dask distributed: {hint}", file=sys.stderr)
        return 2
    try:
        if args.results_dir:
            check_results_dir(args.results_dir)
        config = load_config(args.config)
        result = measure(args.flights, args.workers, args.duration, config)
        result["config"] = args.config
        if args.results_dir:
            command = [PROG, *(sys.argv[1:] if argv is None else argv)]
            path = write_result(args.results_dir, "executor_throughput", result, command)
            print(f"results written to {path}", file=sys.stderr)
    except ValueError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key, value in result.items():
            print(f"{key}: {value:.4g}" if isinstance(value, float) else f"{key}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
