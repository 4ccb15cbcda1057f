"""The delay-compensation ablation through real firmware: the model predictor, the paper's
tracking differentiator and no compensation, at two motion-capture latencies, on
ArduCopter and PX4 in the loop.

    python -m benchmarks.ablation_in_the_loop [--vehicle ardupilot|px4 ...]
        [--method model|td|none ...] [--mocap-latency-ms MS ...] [--json] [--results-dir DIR]

Each cell is one real-time `flypend-gcs --sim --firmware X --mission knock` flight (the
default 0.01 N·s knock after a hover), with `[control.delay] method` set. Its cell says
whether the pendulum was still balanced when the knock came (H) and at the end (K), with
the hover's X RMS and the knock's recovery time. The latency is the motion capture's, added
in flypend-sim (the link and the firmware's own loop add theirs on top, as on a real
vehicle): flypend-sim's `--latency` total is split 1:3 between the mocap and a simulated
link, and with firmware only the mocap part exists, so a mocap latency of L ms is asked as
`--latency 4L`. The lockstep ablation on the bundled model is `python -m
benchmarks.control_robustness --targets --only ablation`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from benchmarks.vehicles_in_the_loop import _firmware_missing, emit, fly, parse_args

VEHICLES = ("ardupilot", "px4")
METHODS = ("model", "td", "none")
MOCAP_LATENCIES_MS = (10.0, 40.0)  # 10 ms: the paper profile's mocap share
KEYS = ("x_rms_mm", "knock_peak_r_mm", "knock_recovery_s", "max_tilt_deg")
# flypend-sim's --latency total is split 1:3 (mocap : link); with firmware only the mocap
# part is simulated
_MOCAP_SHARE = 0.25


def cell(vehicle: str, method: str, mocap_latency_ms: float, folder: Path) -> dict:
    total_ms = mocap_latency_ms / _MOCAP_SHARE
    row = fly(
        vehicle,
        "knock",
        folder,
        config_toml=f'[control.delay]\nmethod = "{method}"\n',
        extra_args=("--latency", f"{total_ms:g}"),
        keys=KEYS,
    )
    events = row.pop("events", {})
    knock_s, fell_s = events.get("knock_s"), events.get("fell_s")
    held = knock_s is not None and (fell_s is None or fell_s > knock_s)
    row["code"] = ("H" if held else "h") + ("K" if row.get("balanced") else "k")
    return row


def measure(vehicles, methods, latencies_ms, echo) -> dict:
    result: dict = {"mocap_latencies_ms": list(latencies_ms), "vehicles": {}}
    for vehicle in vehicles:
        missing = _firmware_missing(vehicle)
        if missing is not None:
            result["vehicles"][vehicle] = {"skipped": missing}
            echo(f"{vehicle}: skipped ({missing})")
            continue
        table: dict = {}
        with tempfile.TemporaryDirectory(prefix=f"flypend-ablation-{vehicle}-") as tmp:
            for method in methods:
                for lat in latencies_ms:
                    folder = Path(tmp) / f"{method}-{lat:g}"
                    row = cell(vehicle, method, lat, folder)
                    table.setdefault(method, {})[f"{lat:g}"] = row
                    echo(f"{vehicle} {method} {lat:g} ms: {json.dumps(row)}")
        result["vehicles"][vehicle] = table
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.ablation_in_the_loop", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--vehicle", action="append", choices=VEHICLES)
    parser.add_argument("--method", action="append", choices=METHODS)
    parser.add_argument("--mocap-latency-ms", action="append", type=float, metavar="MS")
    args = parse_args(parser, argv)
    latencies = tuple(args.mocap_latency_ms or MOCAP_LATENCIES_MS)
    if any(not 0.0 <= lat <= 250.0 for lat in latencies):
        parser.exit(2, f"{parser.prog}: error: --mocap-latency-ms must be in 0..250\n")
    result = measure(
        tuple(args.vehicle or VEHICLES),
        tuple(args.method or METHODS),
        latencies,
        lambda line: print(line, file=sys.stderr),
    )
    return emit(result, "ablation-in-the-loop", "benchmarks.ablation_in_the_loop", argv, args)


if __name__ == "__main__":
    sys.exit(main())
