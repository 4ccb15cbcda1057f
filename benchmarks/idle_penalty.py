"""How much slower the controller runs after its core idled: the machine's share of latency.

    python -m benchmarks.idle_penalty [--json] [--samples N] [--gaps-ms 2,9]
                                      [--controller adrc|lqr]

In flight the station sleeps about 9 ms between two mocap frames (`benchmarks.gcs_latency`).
On some machines, virtual machines above all, code runs several times slower right after
such a gap than back to back: the caches and branch predictors hold other work's state by
then. This benchmark tells that apart from flypend's own code. It records the controller's
inputs in a lockstep `hover` (no simulator process, no sockets, no telemetry), then replays
them into a fresh controller of the same kind, whose commands must equal the recorded ones
bit for bit, in three ways:

- back to back ("hot"): the baseline;
- each update after a gap of G ms spent spinning (the core kept busy, nothing else run);
- each update after a gap of G ms asleep in `select`, as the station waits for a frame.

It reports the median and 90th-percentile update time of each and the median's ratio to
the hot median of the same run. The first fifth of the updates is not timed (the
observers settle). The ratio is a property of the machine: the same update
costs the same work in all three.
"""

from __future__ import annotations

import argparse
import json
import select
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

DEFAULT_SAMPLES = 1000
DEFAULT_GAPS_MS = (2.0, 9.0)


class _RecordingController:
    """Passes every call to the controller; keeps each update's inputs and command."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.calls: list[tuple[Any, Any, Any]] = []

    def update(self, meas: Any, ref: Any) -> Any:
        cmd = self._inner.update(meas, ref)
        self.calls.append((meas, ref, cmd))
        return cmd

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


@dataclass
class Recording:
    """The controller's configuration and its first updates in a lockstep hover."""

    controller: str
    config: Any  # gcs.control.config.ControllerConfig
    calls: list[tuple[Any, Any, Any]]  # (measurement, reference, command)


def record_inputs(controller: str, samples: int) -> Recording:
    """The first `samples` updates of a lockstep `hover` flown by `controller`."""
    from gcs.eval.runner import Lockstep

    run = Lockstep("hover", controller)
    recording = _RecordingController(run.ctrl)
    run.ctrl = recording
    run.advance()
    if len(recording.calls) < samples:
        raise ValueError(f"the hover gave {len(recording.calls)} updates, fewer than {samples}")
    return Recording(controller, run.control, recording.calls[:samples])


def _same_command(a: Any, b: Any) -> bool:
    return bool(
        np.array_equal(a.quat_wxyz, b.quat_wxyz)
        and a.thrust_norm == b.thrust_norm
        and a.thrust_norm_level == b.thrust_norm_level
    )


def replay(recording: Recording, before_each: Callable[[], None] | None = None) -> np.ndarray:
    """Seconds per update of a fresh controller fed the recording; raises RuntimeError if
    any command differs from the recorded one."""
    from gcs.control.protocol import make_controller

    ctrl = make_controller(recording.config)
    calls = recording.calls
    clock = time.perf_counter
    times = np.empty(len(calls))
    commands = []
    for k, (meas, ref, _) in enumerate(calls):
        if before_each is not None:
            before_each()
        t0 = clock()
        cmd = ctrl.update(meas, ref)
        times[k] = clock() - t0
        ctrl.complete_sample()
        commands.append(cmd)
    for k, (cmd, (_, _, recorded)) in enumerate(zip(commands, calls, strict=True)):
        if not _same_command(cmd, recorded):
            raise RuntimeError(f"replayed update {k} gave another command than the lockstep")
    return times


def spin(gap_s: float) -> Callable[[], None]:
    def before_each() -> None:
        end = time.perf_counter() + gap_s
        while time.perf_counter() < end:
            pass

    return before_each


def sleep(gap_s: float) -> Callable[[], None]:
    def before_each() -> None:
        select.select([], [], [], gap_s)

    return before_each


def _first_timed(samples: int) -> int:
    """Index of the first timed update: the first fifth is left out (the observers settle)."""
    return samples // 5


def _stats(times_s: np.ndarray, hot_median_us: float | None = None) -> dict[str, float]:
    """Median and p90 (µs) of the timed updates, and the median over `hot_median_us`."""
    timed_us = times_s[_first_timed(len(times_s)) :] * 1e6
    median = float(np.median(timed_us))
    ratio = 1.0 if hot_median_us is None else median / hot_median_us
    return {"median_us": median, "p90_us": float(np.percentile(timed_us, 90)), "ratio": ratio}


def measure(
    controller: str = "adrc",
    samples: int = DEFAULT_SAMPLES,
    gaps_ms: Sequence[float] = DEFAULT_GAPS_MS,
) -> dict:
    recording = record_inputs(controller, samples)
    hot = _stats(replay(recording))
    after: dict[str, dict[str, dict[str, float]]] = {}
    for gap_ms in gaps_ms:
        gap_s = gap_ms * 1e-3
        after[f"{gap_ms:g}ms"] = {
            name: _stats(replay(recording, make(gap_s)), hot["median_us"])
            for name, make in (("spin", spin), ("sleep", sleep))
        }
    return {
        "controller": controller,
        "samples": samples,
        "timed_samples": samples - _first_timed(samples),
        "hot": hot,
        "after_gap": after,
    }


def _gaps(text: str) -> list[float]:
    try:
        gaps = [float(part) for part in text.split(",") if part.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None
    if not gaps or any(not (0.0 < g <= 100.0) for g in gaps):
        raise argparse.ArgumentTypeError(f"gaps must be in (0, 100] ms, got {text!r}")
    return gaps


def _samples(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 50 <= value <= 5000:
        raise argparse.ArgumentTypeError(f"must be between 50 and 5000, got {value}")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.idle_penalty",
        description="Controller update time hot, and after the core spun or slept for a gap.",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--samples", type=_samples, default=DEFAULT_SAMPLES)
    parser.add_argument(
        "--gaps-ms", type=_gaps, default=list(DEFAULT_GAPS_MS), help="e.g. 2,9 (default)"
    )
    parser.add_argument("--controller", choices=("adrc", "lqr"), default="adrc")
    args = parser.parse_args(argv)
    result = measure(args.controller, args.samples, args.gaps_ms)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    hot = result["hot"]
    print(
        f"{args.controller} update, {result['timed_samples']} timed of {args.samples}"
        f" replayed (commands identical to the lockstep's)"
    )
    print(f"  hot (back to back)      median {hot['median_us']:7.1f} us  p90 {hot['p90_us']:7.1f}")
    for gap, row in result["after_gap"].items():
        for name in ("spin", "sleep"):
            s = row[name]
            label = f"after {gap[:-2]} ms {'spinning' if name == 'spin' else 'asleep'}"
            print(
                f"  {label:23} median {s['median_us']:7.1f} us  p90 {s['p90_us']:7.1f}"
                f"  {s['ratio']:5.2f}x hot"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
