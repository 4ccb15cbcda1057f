"""A progress bar on stderr and a process-pool map that drives it.

`parallel_map` is `gcs.eval.runner.run_many` with completion reporting: the same fork
context, the simulator kernel compiled once in the parent before forking, results in input
order; only the pool is fed with `submit` so that each finished job ticks the bar. With
`executor` naming a Dask cluster (`executor.py`) the same jobs run there instead.
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, TextIO

from gcs.eval.executor import ExecutorSpec, as_executor, dask_map
from gcs.eval.runner import default_workers


class Progress:
    """`label [#####.....] k/N  elapsed  ETA` redrawn in place on a terminal; on a pipe
    or file one line at every 10 % (so logs stay short). `enabled=False` prints nothing."""

    WIDTH = 28

    def __init__(
        self, total: int, label: str, stream: TextIO | None = None, enabled: bool = True
    ) -> None:
        self.total = max(0, int(total))
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and self.total > 0
        self.done = 0
        self.start_s = time.perf_counter()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_decile = -1

    def advance(self, n: int = 1) -> None:
        self.done = min(self.total, self.done + n)
        if not self.enabled:
            return
        if self._tty:
            self.stream.write("\r" + self.line())
            if self.done == self.total:
                self.stream.write("\n")
        else:
            decile = (10 * self.done) // self.total
            if decile == self._last_decile:
                return
            self._last_decile = decile
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def line(self) -> str:
        elapsed = time.perf_counter() - self.start_s
        frac = self.done / self.total if self.total else 1.0
        filled = round(self.WIDTH * frac)
        bar = "#" * filled + "." * (self.WIDTH - filled)
        eta = elapsed / frac - elapsed if 0.0 < frac < 1.0 else 0.0
        return f"{self.label} [{bar}] {self.done}/{self.total}  {elapsed:5.0f} s elapsed" + (
            f", ~{eta:.0f} s left" if 0.0 < frac < 1.0 else ""
        )


def parallel_map(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    workers: int | None = None,
    progress: Progress | None = None,
    executor: ExecutorSpec | str | None = None,
) -> list[Any]:
    """[fn(item) for item in items] on `workers` forked processes (2 by default), or on
    the Dask cluster `executor` names (`workers` is then the cluster's business)."""
    spec = as_executor(executor)
    if not spec.is_local:
        return dask_map(fn, items, spec, progress)
    workers = default_workers() if workers is None else max(1, workers)
    if workers == 1 or len(items) <= 1:
        out = []
        for item in items:
            out.append(fn(item))
            if progress is not None:
                progress.advance()
        return out
    from vehicle_sim.vehicle import QuadPendulumSim

    QuadPendulumSim().step(1)  # compile (or load) the numba kernel once, before forking
    context = multiprocessing.get_context("fork")
    results: list[Any] = [None] * len(items)
    with ProcessPoolExecutor(max_workers=min(workers, len(items)), mp_context=context) as pool:
        futures = {pool.submit(fn, item): i for i, item in enumerate(items)}
        for future in as_completed(futures):
            results[futures[future]] = future.result()
            if progress is not None:
                progress.advance()
    return results
