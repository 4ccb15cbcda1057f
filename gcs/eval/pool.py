"""Many lockstep runs on a process pool: `run_many` runs anything with a `run()` (a
`gcs.eval.runner.RunSpec`), or any picklable function of each spec.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from vehicle_sim.vehicle import QuadPendulumSim


def _execute(spec: Any) -> Any:
    return spec.run()


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def run_many(
    specs: Sequence[Any],
    workers: int | None = None,
    *,
    fn: Callable[[Any], Any] = _execute,
) -> list[Any]:
    """`fn(spec)` for every spec, in order, on `workers` processes (2 by default).

    The workers are forked after the simulator kernel is compiled in the parent, so each
    starts warm.
    """
    workers = default_workers() if workers is None else max(1, workers)
    if workers == 1 or len(specs) <= 1:
        return [fn(spec) for spec in specs]
    QuadPendulumSim().step(1)  # compile (or load) the numba kernel once, before forking
    context = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=min(workers, len(specs)), mp_context=context) as pool:
        return list(pool.map(fn, specs))
