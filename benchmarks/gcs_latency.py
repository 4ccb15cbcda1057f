"""Ground-station loop latency: per-frame compute time with telemetry on, over a real flight.

    python -m benchmarks.gcs_latency [--json] [--duration S] [--controller adrc|lqr]
                                     [--realtime] [--busy-poll MS]

Flies `flypend-gcs`'s own loop (`gcs.station.flight.fly`, the code path of `flypend-gcs --sim`)
against `flypend-sim` in real time on loopback for a `hover` mission of `--duration`
seconds (default 60), with Rerun telemetry saved to a temporary file (the telemetry
worker process running as in a real flight). Per mocap frame it reports:

- compute time: datagram received (the receiver's time stamp) -> command ready, and for
  the frames that send one, -> SET_ATTITUDE_TARGET written to the socket;
- frame age when a set-point is written (time since the newest datagram);
- arrival jitter (|inter-arrival time - 10 ms|), which is the simulator's and the OS's.

`--realtime` puts the control thread on SCHED_FIFO (`station.realtime_priority`);
`--busy-poll MS` sets `station.busy_poll_ms` (polling awake before each expected frame).

Targets: median compute <= 0.3 ms, p99 <= 1 ms. Two cores are shared with the
simulator and whatever else runs, so the tail is noisy; run it on a quiet machine.
`benchmarks.idle_penalty` measures how much slower this machine runs the controller
after the ~9 ms the station waits between two frames than back to back.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_MEDIAN_MS = 0.3
TARGET_P99_MS = 1.0


def measure(
    duration_s: float,
    controller: str,
    *,
    realtime_priority: int = 0,
    busy_poll_ms: float | None = None,
) -> dict:
    from gcs.station.config import FlypendConfig, with_overrides
    from gcs.station.flight import FlightPlan, SimRequest, fly, open_run
    from gcs.station.flight_log import FRAME_COLUMNS, read_events
    from gcs.station.mission import load_mission
    from vehicle_sim.params import SimParams

    with tempfile.TemporaryDirectory(prefix="flypend-gcs-latency-") as tmp:
        config = with_overrides(
            FlypendConfig(),
            station={
                "runs_dir": str(Path(tmp) / "runs"),
                "hover_thrust_norm": SimParams().hover_thrust_norm,
                "realtime_priority": realtime_priority,
                **({} if busy_poll_ms is None else {"busy_poll_ms": busy_poll_ms}),
            },
            control={"controller": controller},
        )
        files = open_run(config.station.runs_dir)
        plan = FlightPlan(
            config=config,
            mission=load_mission("hover", duration_s),
            run_files=files,
            telemetry_sink=f"save={files.rrd}",
            sim=SimRequest(seed=0),
            echo=None,
            max_wall_s=duration_s + 60.0,
        )
        t0 = time.monotonic()
        result = fly(plan)
        wall_s = time.monotonic() - t0
        rrd_bytes = files.rrd.stat().st_size if files.rrd.exists() else 0
        priority_event = next(
            (
                text
                for _, _, _, text in read_events(files.events)
                if text.startswith(("realtime_priority", "control thread on SCHED_FIFO"))
            ),
            None,
        )

    a = result.frames.array()
    col = {name: a[:, i] for i, name in enumerate(FRAME_COLUMNS)}
    mission_start = next(
        (e.t_s for e in result.events if e.text.startswith("wait_balance -> mission")), 0.0
    )
    flying = col["t_s"] >= mission_start
    compute_ms = col["compute_s"][flying] * 1e3
    sent = (col["sent"] > 0.5) & flying
    sent_ms = col["compute_s"][sent] * 1e3
    age_ms = np.asarray(result.setpoint_ages_s) * 1e3
    jitter_ms = col["jitter_s"][flying] * 1e3
    jitter_ms = jitter_ms[np.isfinite(jitter_ms)]

    def stats(values: np.ndarray) -> dict:
        if values.size == 0:
            return {"median_ms": None, "p99_ms": None, "max_ms": None}
        return {
            "median_ms": round(float(np.median(values)), 4),
            "p99_ms": round(float(np.percentile(values, 99)), 4),
            "max_ms": round(float(np.max(values)), 4),
        }

    compute = stats(compute_ms)
    out = {
        "controller": controller,
        "realtime_priority": config.station.realtime_priority,
        "busy_poll_ms": config.station.busy_poll_ms,
        "priority_event": priority_event,
        "mission_s": duration_s,
        "flown_s": round(float(result.log.sim_seconds or 0.0), 2),
        "completed": bool(result.mission_completed),
        "exit_code": result.exit_code,
        "frames": int(np.count_nonzero(flying)),
        "setpoints": int(np.count_nonzero(sent)),
        "setpoint_rate_hz": round(
            float(np.count_nonzero(sent) / max(1e-9, np.ptp(col["t_s"][sent]))), 2
        )
        if np.count_nonzero(sent) > 1
        else None,
        "compute": compute,
        "compute_with_send": stats(sent_ms),
        "frame_age": stats(age_ms),
        "jitter": stats(jitter_ms),
        "telemetry_rrd_bytes": rrd_bytes,
        "wall_s": round(wall_s, 1),
        "meets_target": compute["median_ms"] is not None
        and compute["median_ms"] <= TARGET_MEDIAN_MS
        and compute["p99_ms"] <= TARGET_P99_MS,
        "target": {"median_ms": TARGET_MEDIAN_MS, "p99_ms": TARGET_P99_MS},
    }
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.gcs_latency", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--duration", type=float, default=60.0, metavar="S")
    parser.add_argument("--controller", choices=("adrc", "lqr"), default="adrc")
    parser.add_argument(
        "--realtime",
        action="store_true",
        help="station.realtime_priority = 10: the control thread on SCHED_FIFO (needs privilege)",
    )
    parser.add_argument(
        "--busy-poll",
        type=float,
        metavar="MS",
        help="station.busy_poll_ms for this run (default: the configuration's default)",
    )
    args = parser.parse_args(argv)
    if not args.duration > 0:
        parser.error("--duration must be positive")
    if args.busy_poll is not None:
        from gcs.station.config import ConfigError, FlypendConfig, with_overrides

        try:  # the configuration's own rule, not a copy of it
            with_overrides(FlypendConfig(), station={"busy_poll_ms": args.busy_poll})
        except ConfigError as exc:
            parser.error(f"--busy-poll: {exc}")
    data = measure(
        args.duration,
        args.controller,
        realtime_priority=10 if args.realtime else 0,
        busy_poll_ms=args.busy_poll,
    )
    if args.json:
        print(json.dumps(data))
        return 0
    print(f"flypend-gcs loop latency, {args.controller}, hover {args.duration:g} s on loopback")
    print(f"  realtime_priority {data['realtime_priority']}, busy_poll_ms {data['busy_poll_ms']:g}"
          + (f" ({data['priority_event']})" if data["priority_event"] else ""))  # fmt: skip
    print(f"  flown {data['flown_s']} s, completed {data['completed']}, {data['frames']} frames, "
          f"{data['setpoints']} set-points ({data['setpoint_rate_hz']} Hz)")  # fmt: skip
    print(f"  {'':28} {'median':>9} {'p99':>9} {'max':>9}   (ms)")
    for key, label in (
        ("compute", "compute (recv -> command)"),
        ("compute_with_send", "compute, frames that send"),
        ("frame_age", "frame age at send"),
        ("jitter", "arrival jitter"),
    ):
        s = data[key]
        cells = [
            f"{s[k]:9.3f}" if s[k] is not None else f"{'-':>9}"
            for k in ("median_ms", "p99_ms", "max_ms")
        ]
        print(f"  {label:<28} {' '.join(cells)}")
    verdict = "meets" if data["meets_target"] else "MISSES"
    print(f"  target median <= {TARGET_MEDIAN_MS} ms, p99 <= {TARGET_P99_MS} ms: {verdict}")
    if not data["meets_target"]:
        print("  (how much of it is this machine: python -m benchmarks.idle_penalty)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
