"""How often this machine pauses a process: can it fly `flypend-gcs --sim` in real time?

    python -m benchmarks.host_pauses [--seconds S] [--processes N] [--threshold-ms MS] [--json]

N processes (default 2: the station and the simulator) each sleep 1 ms at a time for S
seconds and record every wake-up that comes more than MS (default 15) late: the host
stopped them, whatever the reason (a virtual machine's vCPU descheduled, CPU frequency or
power management, another process at a higher priority). Reported per process and for
their union (a pause of either one starves the pendulum loop): pauses per second and
their median, 90th-percentile and longest duration.

The union rate is the `flypend-eval --host-pauses HZ` that replays such a machine in
lockstep (pauses of 15 ms plus an exponential of mean 25 ms), so a lockstep run tells
how a real-time flight on this machine will go. This measures the machine, not flypend's
code, so there is no baseline to divide by; the numbers are absolute.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time

import numpy as np


def _sleeper(seconds: float, threshold_s: float, out) -> None:
    pauses = []
    t_end = time.monotonic() + seconds
    last = time.monotonic()
    while last < t_end:
        time.sleep(0.001)
        now = time.monotonic()
        if now - last > threshold_s:
            pauses.append((last, now))
        last = now
    out.put(pauses)


def _union(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    merged: list[list[float]] = []
    for start, end in sorted(intervals):
        if merged and start <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], end)
        else:
            merged.append([start, end])
    return [(a, b) for a, b in merged]


def summarise(intervals: list[tuple[float, float]], seconds: float) -> dict[str, float | int]:
    """Count, rate and duration statistics (ms) of a list of (start, end) pauses."""
    ms = np.array([b - a for a, b in intervals]) * 1e3
    if not len(ms):
        return {"pauses": 0, "per_s": 0.0, "median_ms": 0.0, "p90_ms": 0.0, "max_ms": 0.0}
    return {
        "pauses": len(ms),
        "per_s": len(ms) / seconds,
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
        "max_ms": float(ms.max()),
    }


def measure(seconds: float, processes: int, threshold_s: float) -> dict:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    workers = [
        ctx.Process(target=_sleeper, args=(seconds, threshold_s, queue)) for _ in range(processes)
    ]
    for w in workers:
        w.start()
    per_process = [queue.get(timeout=seconds + 60.0) for _ in workers]
    for w in workers:
        w.join()
    union = _union([p for pauses in per_process for p in pauses])
    return {
        "seconds": seconds,
        "threshold_ms": threshold_s * 1e3,
        "processes": [summarise(p, seconds) for p in per_process],
        "union": summarise(union, seconds),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.host_pauses", description=__doc__)
    p.add_argument("--seconds", type=float, default=30.0, help="how long to watch (30)")
    p.add_argument("--processes", type=int, default=2, help="sleeping processes (2)")
    p.add_argument("--threshold-ms", type=float, default=15.0, help="a pause is longer (15)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    args = p.parse_args(argv)
    if not (0.5 <= args.seconds <= 3600.0 and 1 <= args.processes <= 16):
        p.error("--seconds must be 0.5-3600 and --processes 1-16")
    if not 1.0 <= args.threshold_ms <= 1000.0:
        p.error("--threshold-ms must be 1-1000")
    result = measure(args.seconds, args.processes, args.threshold_ms / 1e3)
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print(f"pauses longer than {args.threshold_ms:g} ms over {args.seconds:g} s:")
    rows = [(f"process {i + 1}", s) for i, s in enumerate(result["processes"])]
    rows.append(("either (union)", result["union"]))
    for name, s in rows:
        print(
            f"  {name:<15} {s['pauses']:4d} pauses  {s['per_s']:5.2f}/s  median "
            f"{s['median_ms']:5.1f} ms  p90 {s['p90_ms']:5.1f} ms  max {s['max_ms']:6.1f} ms"
        )
    hz = result["union"]["per_s"]
    print(f"replay in lockstep: flypend-eval paper --host-pauses {hz:.1f} --seed N")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
