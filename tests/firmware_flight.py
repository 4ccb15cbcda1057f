"""Flying `flypend-gcs` against real SITL firmware: the shared harness of the firmware tests.

The firmware is found through FLYPEND_ARDUPILOT_SITL / FLYPEND_ARDUPILOT_DEFAULTS /
FLYPEND_PX4_SITL (tests skip, naming the variable, without them). Each one runs in a
temporary working directory on free loopback ports. The station is the real CLI, in a
subprocess, started at the same moment as the firmware; its mocap is the firmware's own
simulated truth (`motion_capture.sitl_truth`), through the project's Vicon codec.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from motion_capture.sitl_truth import SitlTruthMocap, SitlTruthSource
from vehicle_sim import sitl


def ardupilot_build() -> sitl.ArduPilotBuild:
    try:
        return sitl.ArduPilotBuild.from_env()
    except sitl.FirmwareNotFoundError as exc:
        pytest.skip(f"real ArduPilot SITL needed: {exc}")


def px4_build() -> sitl.PX4Build:
    try:
        return sitl.PX4Build.from_env()
    except sitl.FirmwareNotFoundError as exc:
        pytest.skip(f"real PX4 SITL needed: {exc}")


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
    extra_defaults: tuple[Path, ...] = (),
    timeout_s: float = 150.0,
    on_running=None,
) -> FirmwareFlight:
    """Start the firmware and the station together; fly; stop both by PID.

    `on_running(truth_mocap, elapsed_s)` is called about every 0.1 s while the station runs
    (a test can pause the mocap mid-flight).
    """
    workdir = tmp_path / autopilot
    station_port = sitl.free_udp_port()
    mocap_port = sitl.free_udp_port()
    if autopilot == "ardupilot":
        truth_port = sitl.free_udp_port()
        fw = sitl.start_ardupilot(
            ardupilot_build(),
            workdir,
            serial0=f"udpclient:127.0.0.1:{station_port}",
            serial1=f"udpclient:127.0.0.1:{truth_port}",
            extra_defaults=extra_defaults,
        )
        truth_conn = f"udpin:127.0.0.1:{truth_port}"
    else:
        fw = sitl.start_px4(px4_build(), workdir)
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
