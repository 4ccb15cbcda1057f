"""Bisection for the largest value that keeps a run `balanced`: knock impulse, latency.

Both assume one threshold: balanced below it, not above. The search brackets it (the
upper bound doubles, up to `limit`, while it still balances), then halves the bracket
until it is narrower than `tol`; every run it makes is returned with the answer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from gcs.core.profiles import parse_latency
from gcs.core.scenarios import Scenario, get_scenario
from gcs.eval.runner import Lockstep, RunResult, run_scenario

DEFAULT_IMPULSE_HI_NS = 0.04
DEFAULT_IMPULSE_TOL_NS = 0.0005
DEFAULT_LATENCY_HI_MS = 100.0
DEFAULT_LATENCY_TOL_MS = 2.0


@dataclass
class Bisection:
    """`best`: the largest value that balanced (None if even `lo` did not); `worst`: the
    smallest that did not (None if nothing failed up to the limit)."""

    best: float | None
    worst: float | None
    best_run: Any = None
    evaluations: list[tuple[float, bool]] = field(default_factory=list)
    first_failed_run: Any = None  # the run at `worst`


def bisect_max(
    run: Callable[[float], Any],
    balanced: Callable[[Any], bool],
    lo: float,
    hi: float,
    tol: float,
    limit: float,
) -> Bisection:
    """Largest v in [lo, limit] with balanced(run(v)), to within tol."""
    if not (0.0 <= lo < hi <= limit and tol > 0.0):
        raise ValueError(f"need 0 <= lo < hi <= limit and tol > 0, got {lo}, {hi}, {limit}, {tol}")
    out = Bisection(None, None)

    def probe(value: float) -> bool:
        result = run(value)
        ok = bool(balanced(result))
        out.evaluations.append((value, ok))
        if ok and (out.best is None or value > out.best):
            out.best, out.best_run = value, result
        if not ok and (out.worst is None or value < out.worst):
            out.worst, out.first_failed_run = value, result
        return ok

    if not probe(lo):
        return out
    while probe(hi):
        if hi >= limit:
            return out
        lo, hi = hi, min(2.0 * hi, limit)
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if probe(mid):
            lo = mid
        else:
            hi = mid
    return out


def find_max_impulse(
    scenario: Scenario | str = "knock",
    controller: str = "adrc",
    latency: Any = "paper",
    seed: int = 0,
    *,
    hi_Ns: float = DEFAULT_IMPULSE_HI_NS,
    tol_Ns: float = DEFAULT_IMPULSE_TOL_NS,
    limit_Ns: float = 1.0,
    **options: Any,
) -> Bisection:
    """The largest knock impulse (N·s) after which `scenario` still ends balanced.

    The flight up to the first knock is the same for every impulse: it is flown once and
    each probe continues from a copy of it.
    """
    if isinstance(scenario, str):
        scenario = get_scenario(scenario)
    if not scenario.knocks:
        raise ValueError(f"scenario {scenario.name!r} has no knock to scale")
    for key in ("rrd_path", "telemetry", "knock_impulse_Ns"):
        options.pop(key, None)
    base = Lockstep(scenario, controller, latency, seed, **options)
    base.advance(base.knocks[0][0])
    if base.snapshot() is None:  # the simulator cannot be copied: fly each probe whole
        base = None

    def run(impulse_Ns: float) -> RunResult:
        if base is None:
            return run_scenario(
                scenario.with_knock_impulse(impulse_Ns), controller, latency, seed, **options
            )
        probe = base.snapshot()
        assert probe is not None
        probe.set_knock_impulse(impulse_Ns)
        probe.advance()
        return probe.result()

    return bisect_max(run, lambda r: r.metrics["balanced"], 0.0, hi_Ns, tol_Ns, limit_Ns)


def find_max_latency(
    scenario: Scenario | str = "hover",
    controller: str = "adrc",
    seed: int = 0,
    *,
    tau_hat: str | float | None = None,
    lo_ms: float = 40.0,
    hi_ms: float = DEFAULT_LATENCY_HI_MS,
    tol_ms: float = DEFAULT_LATENCY_TOL_MS,
    limit_ms: float = 400.0,
    **options: Any,
) -> Bisection:
    """The largest total latency (ms, split 1 : 3 like `paper`) that still balances,
    searched upwards from `lo_ms` (the paper's 40 ms: a τ̂ tuned for 40 ms need not
    balance a delay-free loop, so the search does not start at zero).

    `tau_hat`: None keeps the config's τ̂; "match" sets τ̂ to each run's latency; a number
    is τ̂ in milliseconds. `best` is None when `lo_ms` itself does not balance.
    """

    def run(latency_ms: float) -> RunResult:
        tau_hat_s = None
        if tau_hat == "match":
            tau_hat_s = latency_ms / 1e3
        elif tau_hat is not None:
            tau_hat_s = float(tau_hat) / 1e3
        profile = parse_latency(f"{latency_ms:.6g}")
        return run_scenario(scenario, controller, profile, seed, tau_hat_s=tau_hat_s, **options)

    hi_ms = max(hi_ms, lo_ms + 4.0 * tol_ms)
    return bisect_max(run, lambda r: r.metrics["balanced"], lo_ms, hi_ms, tol_ms, limit_ms)
