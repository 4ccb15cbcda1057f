"""The paper's metrics on three vehicles: the bundled autopilot model, ArduCopter in the
loop and PX4 in the loop, all on flypend's pendulum physics, flown by the real station.

    python -m benchmarks.vehicles_in_the_loop [--vehicle model|ardupilot|px4 ...]
        [--mission hover|step|knock|paper ...] [--no-attitude] [--json] [--results-dir DIR]

Each flight is the real CLI in a subprocess, `flypend-gcs --sim [--firmware X] --mission
M --rerun off`, in real time: the same station, missions and metrics for every vehicle;
only what is under the physics differs (flypend-sim's attitude-loop model, or the SITL
build with the project's parameter file). The firmware is found through
FLYPEND_ARDUPILOT_SITL / FLYPEND_ARDUPILOT_DEFAULTS / FLYPEND_PX4_SITL; a vehicle whose
firmware is missing is reported as skipped. With the attitude step (default) each
vehicle's 10° roll, pitch and yaw steps are measured too (`benchmarks.firmware_attitude`).
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gcs.core.results import check_results_dir, write_result
from vehicle_sim import sitl

VEHICLES = ("model", "ardupilot", "px4")
MISSIONS = ("hover", "step", "knock", "paper")
# what the table shows of each mission
KEYS = {
    "hover": ("settling_time_s", "x_mae_mm", "y_mae_mm", "r_mae_mm", "s_mae_mm", "max_tilt_deg"),
    "step": ("settling_time_s", "x_mae_mm", "r_mae_mm", "max_tilt_deg"),
    "knock": ("knock_peak_r_mm", "knock_peak_x_mm", "knock_recovery_s", "max_tilt_deg"),
    "paper": ("settling_time_s", "knock_peak_r_mm", "knock_recovery_s", "max_tilt_deg"),
}
FLIGHT_TIMEOUT_S = 300.0


def _firmware_missing(vehicle: str) -> str | None:
    try:
        if vehicle == "ardupilot":
            sitl.ArduPilotBuild.from_env()
        elif vehicle == "px4":
            sitl.PX4Build.from_env()
    except sitl.FirmwareNotFoundError as exc:
        return str(exc)
    return None


def fly(
    vehicle: str,
    mission: str,
    folder: Path,
    *,
    config_toml: str = "",
    extra_args: tuple[str, ...] = (),
    keys: tuple[str, ...] | None = None,
) -> dict:
    """One `flypend-gcs --sim` flight: exit code, wall time and the metrics it wrote.

    `config_toml` is appended to the flight's config file (after its `[station]` table),
    `extra_args` to its command line; `keys` are the metrics kept (default: the table's).
    """
    folder.mkdir(parents=True, exist_ok=True)
    config = folder / "station.toml"
    config.write_text(f'[station]\nruns_dir = "{folder / "runs"}"\n{config_toml}')
    cmd = [sys.executable, "-m", "gcs.cli", "--config", str(config), "--sim"]
    if vehicle != "model":
        cmd += ["--firmware", vehicle]
    cmd += ["--mission", mission, "--rerun", "off", *extra_args]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=FLIGHT_TIMEOUT_S)
    wall_s = time.monotonic() - t0
    out: dict = {"exit_code": proc.returncode, "wall_s": round(wall_s, 1)}
    match = re.search(r"run folder ([^\s,]+)", proc.stderr)
    run_folder = Path(match.group(1)) if match else None
    if run_folder is not None:
        out["events"] = _events(run_folder)
    metrics_file = run_folder / "metrics.json" if run_folder is not None else None
    if metrics_file is not None and metrics_file.is_file():
        metrics = json.loads(metrics_file.read_text())
        out["balanced"] = metrics.get("balanced")
        for key in keys if keys is not None else KEYS[mission]:
            value = metrics.get(key)
            out[key] = round(value, 2) if isinstance(value, float) else value
    else:
        out["error"] = (proc.stderr.strip().splitlines() or ["no output"])[-1]
    return out


def _events(run_folder: Path) -> dict:
    """Station times (s) of the knock and the fall in the flight's events.log, if any."""
    try:
        text = (run_folder / "events.log").read_text()
    except OSError:
        return {}
    found = {}
    for key, pattern in (("knock_s", r"\] knock [\d.]+ N"), ("fell_s", r"\].*pendulum fallen")):
        match = re.search(r"^\s*([\d.]+) \w+\s+\[[^\]]*" + pattern, text, re.M)
        if match:
            found[key] = float(match.group(1))
    return found


def attitude(vehicle: str) -> dict:
    """10° steps: time to 90 % (ms) and overshoot (%) per axis."""
    from benchmarks.attitude_loop import step_response
    from benchmarks.firmware_attitude import AXES, firmware_steps
    from vehicle_sim.params import SimParams

    if vehicle == "model":
        steps = {f"{n}_step": step_response(SimParams(), a) for a, n in enumerate(AXES)}
    else:
        steps = firmware_steps(vehicle)
    out = {}
    for name in AXES:
        s = steps[f"{name}_step"]
        out[f"{name}_t90_ms"] = None if s["t90_s"] is None else round(1e3 * s["t90_s"])
        out[f"{name}_overshoot_pct"] = round(100.0 * s["overshoot"], 1)
    return out


def measure(vehicles, missions, with_attitude: bool, echo) -> dict:
    result: dict = {"vehicles": {}}
    for vehicle in vehicles:
        missing = _firmware_missing(vehicle)
        if missing is not None:
            result["vehicles"][vehicle] = {"skipped": missing}
            echo(f"{vehicle}: skipped ({missing})")
            continue
        row: dict = {}
        with tempfile.TemporaryDirectory(prefix=f"flypend-{vehicle}-") as tmp:
            for mission in missions:
                row[mission] = fly(vehicle, mission, Path(tmp) / mission)
                echo(f"{vehicle} {mission}: {json.dumps(row[mission])}")
        if with_attitude:
            row["attitude"] = attitude(vehicle)
            echo(f"{vehicle} attitude: {json.dumps(row['attitude'])}")
        result["vehicles"][vehicle] = row
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.vehicles_in_the_loop", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--vehicle", action="append", choices=VEHICLES)
    parser.add_argument("--mission", action="append", choices=MISSIONS)
    parser.add_argument("--no-attitude", action="store_true", help="skip the attitude steps")
    args = parse_args(parser, argv)
    vehicles = tuple(args.vehicle or VEHICLES)
    missions = tuple(args.mission or MISSIONS)
    result = measure(
        vehicles, missions, not args.no_attitude, lambda line: print(line, file=sys.stderr)
    )
    return emit(result, "vehicles", "benchmarks.vehicles_in_the_loop", argv, args)


def parse_args(parser: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    """Parse with the output flags (`--json`, `--results-dir`) added and checked."""
    parser.add_argument("--json", action="store_true", help="print one JSON object at the end")
    parser.add_argument("--results-dir", metavar="DIR", help="also write a dated result file")
    args = parser.parse_args(argv)
    if args.results_dir is not None:
        try:
            check_results_dir(args.results_dir)
        except ValueError as exc:
            parser.exit(2, f"{parser.prog}: error: {exc}\n")
    return args


def emit(result: dict, kind: str, module: str, argv: list[str] | None, args) -> int:
    """Write the dated result file (`--results-dir`) and print the JSON (`--json`)."""
    if args.results_dir is not None:
        command = ["python", "-m", module, *(argv or sys.argv[1:])]
        path = write_result(args.results_dir, kind, result, command)
        print(f"wrote {path}", file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
