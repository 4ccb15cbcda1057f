"""Many lockstep runs on a process pool: `RunSpec` (the picklable arguments of one
`run_scenario` call) and `run_many`.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

from gcs.scenarios import Scenario
from vehicle_sim.profiles import LatencyProfile
from vehicle_sim.vehicle import QuadPendulumSim


@dataclass(frozen=True)
class RunSpec:
    """Arguments of one `run_scenario` call, picklable for the process pool."""

    scenario: Scenario | str
    controller: str = "adrc"
    latency: LatencyProfile | str = "paper"
    seed: int = 0
    options: dict[str, Any] = field(default_factory=dict)

    def run(self) -> Any:
        """The `RunResult` of this run."""
        from gcs.eval.runner import run_scenario  # the runner re-exports this module

        return run_scenario(self.scenario, self.controller, self.latency, self.seed, **self.options)


def _execute(spec: RunSpec) -> Any:
    return spec.run()


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def run_many(
    specs: Sequence[RunSpec],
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
