"""`flypend-gcs` against real SITL firmware, no pendulum: hover figures per autopilot.

    python -m benchmarks.firmware_flight [--autopilot ardupilot|px4 ...] [--runs N]
        [--duration S] [--tilt-trim S] [--json] [--results-dir DIR]

The firmware is found through FLYPEND_ARDUPILOT_SITL / FLYPEND_ARDUPILOT_DEFAULTS /
FLYPEND_PX4_SITL. Each one runs in a temporary working directory on free loopback ports,
its own physics (ArduPilot's multicopter model, PX4's SIH). The station is the real CLI,
in a subprocess, started at the same moment as the firmware; its mocap is the firmware's
own simulated truth (`motion_capture.sitl_truth`), through the project's Vicon codec.
The firmware tests (`pytest -m firmware`) fly through the same `fly_firmware`.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from gcs.core.results import check_results_dir, write_result
from motion_capture.sitl_truth import SitlTruthMocap, SitlTruthSource
from vehicle_sim import sitl


@dataclass
class FirmwareFlight:
    exit_code: int
    stdout: str
    stderr: str
    run_dir: Path | None
    metrics: dict | None
    firmware_log: str
    events: str

    def event_lines(self, pattern: str) -> list[str]:
        return [line for line in self.events.splitlines() if re.search(pattern, line)]


def _run_dir(stderr: str) -> Path | None:
    match = re.search(r"run folder ([^\s,]+)", stderr)
    return Path(match.group(1)) if match else None


def fly_firmware(
    autopilot: str,
    tmp_path: Path,
    station_args: list[str],
    *,
    config_toml: str = "",
    firmware_params: dict[str, float] | None = None,
    timeout_s: float = 150.0,
    on_running=None,
) -> FirmwareFlight:
    """Start the firmware and the station together; fly; stop both by PID.

    `on_running(truth_mocap, elapsed_s)` is called about every 0.1 s while the station runs
    (a test can pause the mocap mid-flight).
    """
    workdir = tmp_path / autopilot
    workdir.mkdir(parents=True, exist_ok=True)
    params = firmware_params or {}
    station_port = sitl.free_udp_port()
    mocap_port = sitl.free_udp_port()
    if autopilot == "ardupilot":
        truth_port = sitl.free_udp_port()
        extra = workdir / "test.parm"
        extra.write_text("".join(f"{k} {v:g}\n" for k, v in params.items()))
        fw = sitl.start_ardupilot(
            sitl.ArduPilotBuild.from_env(),
            workdir,
            serial0=f"udpclient:127.0.0.1:{station_port}",
            serial1=f"udpclient:127.0.0.1:{truth_port}",
            extra_defaults=(extra,),
        )
        truth_conn = f"udpin:127.0.0.1:{truth_port}"
    else:
        env = {f"PX4_PARAM_{k}": f"{v:g}" for k, v in params.items()}
        fw = sitl.start_px4(sitl.PX4Build.from_env(), workdir, env=env)
        station_port = fw.ports["offboard"]
        truth_conn = f"udpout:127.0.0.1:{fw.ports['gcs_local']}"
    truth = SitlTruthMocap(SitlTruthSource(truth_conn), ("127.0.0.1", mocap_port)).start()
    config = tmp_path / "station.toml"
    config.write_text(f'[station]\nruns_dir = "{tmp_path / "runs"}"\n{config_toml}')
    argv = [
        sys.executable,
        "-m",
        "gcs.cli",
        "--config",
        str(config),
        "--link",
        f"udpin:127.0.0.1:{station_port}",
        "--mocap",
        f"127.0.0.1:{mocap_port}",
        "--rerun",
        "off",
        *station_args,
    ]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    try:
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < timeout_s:
            if on_running is not None:
                on_running(truth, time.monotonic() - t0)
            time.sleep(0.1)
        if proc.poll() is None:
            proc.kill()
        out, err = proc.communicate(timeout=10)
    finally:
        truth.close()
        fw.stop()
    run_dir = _run_dir(err)
    metrics = None
    events = ""
    if run_dir is not None:
        if (run_dir / "metrics.json").exists():
            metrics = json.loads((run_dir / "metrics.json").read_text())
        if (run_dir / "events.log").exists():
            events = (run_dir / "events.log").read_text()
    return FirmwareFlight(proc.returncode, out, err, run_dir, metrics, fw.log_tail(60), events)


def hover_figures(autopilot: str, duration_s: float, tilt_trim_s: float) -> dict:
    """One no-pendulum hover from a cold start: exit code, X/Y maximal and RMS errors (mm)."""
    with tempfile.TemporaryDirectory(prefix=f"flypend-{autopilot}-") as tmp:
        config = f"tilt_trim_s = {tilt_trim_s:g}\n" if tilt_trim_s > 0 else ""
        flight = fly_firmware(
            autopilot,
            Path(tmp),
            ["--no-pendulum", "--mission", "hover", "--duration", f"{duration_s:g}"],
            config_toml=config,
        )
    m = flight.metrics or {}
    return {
        "exit_code": flight.exit_code,
        **{k: m.get(k) for k in ("x_mae_mm", "y_mae_mm", "x_rms_mm", "y_rms_mm", "sim_seconds")},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.firmware_flight")
    parser.add_argument("--autopilot", nargs="+", choices=("ardupilot", "px4"),
                        default=["ardupilot", "px4"])  # fmt: skip
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--duration", type=float, default=20.0, metavar="S")
    parser.add_argument(
        "--tilt-trim", type=float, default=None, metavar="S",
        help="[station] tilt_trim_s (default: 1 on PX4, off on ArduPilot)",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--results-dir", metavar="DIR", help="also write the report as a dated result file"
    )
    args = parser.parse_args(argv)
    if args.runs < 1 or args.duration <= 0:
        parser.error("--runs and --duration must be positive")
    if args.results_dir:
        try:
            check_results_dir(args.results_dir)
        except ValueError as exc:
            parser.error(str(exc))
    report: dict = {"duration_s": args.duration, "autopilots": {}}
    for autopilot in args.autopilot:
        trim = (
            args.tilt_trim if args.tilt_trim is not None else (1.0 if autopilot == "px4" else 0.0)
        )
        try:
            runs = [hover_figures(autopilot, args.duration, trim) for _ in range(args.runs)]
        except sitl.FirmwareNotFoundError as exc:
            print(f"firmware_flight: {exc}", file=sys.stderr)
            return 2
        worst = [max(r["x_mae_mm"] or 1e9, r["y_mae_mm"] or 1e9) for r in runs]
        report["autopilots"][autopilot] = {
            "tilt_trim_s": trim,
            "runs": runs,
            "flown": sum(r["exit_code"] == 0 for r in runs),
            "worst_xy_mae_mm_median": statistics.median(worst),
            "worst_xy_mae_mm_max": max(worst),
        }
        if not args.json:
            for r in runs:
                print(f"{autopilot}: exit {r['exit_code']}, X/Y maximal error "
                      f"{r['x_mae_mm']} / {r['y_mae_mm']} mm")  # fmt: skip
    if args.results_dir:
        argv_used = sys.argv[1:] if argv is None else list(argv)
        command = ["python", "-m", "benchmarks.firmware_flight", *argv_used]
        path = write_result(args.results_dir, "firmware-flight", report, command)
        print(f"results written to {path}", file=sys.stderr)
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
