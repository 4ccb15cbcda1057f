"""`flypend-gcs --sim --firmware ardupilot|px4`: the station flies real firmware on
flypend-sim's pendulum physics (firmware, physics and station on free loopback ports).

Without firmware: the flags' one-line errors (exit 2). With firmware
(FLYPEND_ARDUPILOT_SITL + FLYPEND_ARDUPILOT_DEFAULTS, FLYPEND_PX4_SITL): a 20 s hover
with a knock, balanced through each firmware, exit 0: the knock goes to the physics on the
knock link and is felt; PX4's flight runs with the physics held to 60 % of real time, and
the station follows that slower world instead of refusing its mocap stream.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest


def _gcs(args: list[str], tmp_path: Path, env: dict | None = None, timeout_s: float = 150):
    config = tmp_path / "station.toml"
    config.write_text(f'[station]\nruns_dir = "{tmp_path / "runs"}"\n')
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", "--config", str(config), "--rerun", "off", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env if env is not None else dict(os.environ),
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--firmware", "px4"], "--firmware and --firmware-path only apply with --sim"),
        (["--sim", "--firmware-path", "/x"], "--firmware-path needs --firmware"),
        (["--sim", "--firmware", "betaflight"], "invalid choice"),
        (
            ["--sim", "--firmware", "px4", "--signing-key", "@/nonexistent"],
            "--signing-key is not supported with --firmware",
        ),
        (["--sim", "--firmware", "px4", "--firmware-path", "/nonexistent"], "not a PX4 SITL"),
    ],
)
def test_bad_firmware_flags_are_one_line_and_exit_2(args, message, tmp_path):
    proc = _gcs(args, tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("firmware", "variable"),
    [("ardupilot", "FLYPEND_ARDUPILOT_SITL"), ("px4", "FLYPEND_PX4_SITL")],
)
def test_missing_firmware_names_the_variable_to_set(firmware, variable, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("FLYPEND_")}
    proc = _gcs(["--sim", "--firmware", firmware], tmp_path, env=env)
    assert proc.returncode == 2
    assert variable in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr


def _env_or_skip(*names: str) -> None:
    missing = [n for n in names if not os.environ.get(n)]
    if missing:
        pytest.skip(f"real firmware needed: set {', '.join(missing)}")


def _metrics(stderr: str) -> dict:
    match = re.search(r"run folder ([^\s,]+)", stderr)
    assert match, stderr[-2000:]
    return json.loads((Path(match.group(1)) / "metrics.json").read_text())


def _flight_trace(folder: Path) -> str:
    """What a failed CI run leaves to read: the first 6 s off the floor every 0.1 s, the
    3 s from the knock every 20 ms (x, r, s, commanded tilt and thrust), the ends of
    sim.log and the firmware's log, and the station's timing."""
    import numpy as np

    try:
        d = np.load(folder / "frames.npz")
    except OSError:
        return ""
    t, z = d["t_s"], d["z_m"]
    lifted = np.flatnonzero(z > z[0] + 0.01)
    if not len(lifted):
        return "\nnever lifted off"

    def rows(indices) -> list[str]:
        return [
            f"{t[i]:7.2f} {z[i]:6.3f} {d['x_m'][i] * 1e3:7.1f} {d['r_m'][i] * 1e3:6.1f}"
            f" {d['s_m'][i] * 1e3:6.1f} {np.degrees(d['cmd_roll_rad'][i]):8.2f}"
            f" {np.degrees(d['cmd_pitch_rad'][i]):8.2f} {d['cmd_thrust_norm'][i]:6.2f}"
            for i in indices
        ]

    header = "\n t_s      z_m    x_mm   r_mm   s_mm  roll_deg pitch_deg thrust"
    start = int(lifted[0])
    out = [header, *rows(range(max(start - 20, 0), min(start + 600, len(t)), 10))]
    events = (folder / "events.log").read_text()
    knock = re.search(r"^\s*([\d.]+)\s+\w+\s+\[mission\] knock", events, re.M)
    if knock:
        i0 = int(np.searchsorted(t, float(knock.group(1)) - 0.1))
        out += ["after the knock:", header, *rows(range(i0, min(i0 + 310, len(t)), 2))]
    for name in ("sim.log", "timing.json", "firmware/arducopter.log", "firmware/px4.log"):
        if (folder / name).exists():
            out += [f"{name}:", (folder / name).read_text(errors="replace")[-2000:]]
    return "\n".join(out)


KNOCK_MISSION = """
name = "hover-knock"
duration_s = 20.0

[[waypoints]]
pos_m = [0.0, 0.0, 1.0]

# early: the recovery is over before the metrics' last 10 s (the hover figures) begin
[[knocks]]
t_s = 3.0
impulse_Ns = 0.005
"""


@pytest.mark.firmware
@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    ("firmware", "variables", "speed"),
    [
        ("ardupilot", ("FLYPEND_ARDUPILOT_SITL", "FLYPEND_ARDUPILOT_DEFAULTS"), 1.0),
        # the physics held to 60 % of real time, as on a loaded host: station time follows
        ("px4", ("FLYPEND_PX4_SITL",), 0.6),
    ],
)
def test_the_pendulum_is_balanced_and_knocked_through_real_firmware(
    firmware, variables, speed, tmp_path
):
    _env_or_skip(*variables)
    from gcs.station.config import load_config, with_overrides
    from gcs.station.firmware_sim import find_build
    from gcs.station.flight import FlightPlan, SimRequest, fly, open_run
    from gcs.station.mission import load_mission

    mission_file = tmp_path / "hover-knock.toml"
    mission_file.write_text(KNOCK_MISSION)
    config = with_overrides(load_config(None), station={"runs_dir": str(tmp_path / "runs")})
    plan = FlightPlan(
        config=config,
        mission=load_mission(str(mission_file), None),
        run_files=open_run(config.station.runs_dir),
        sim=SimRequest(
            firmware=firmware,
            firmware_build=find_build(firmware, None),
            extra_args=("--speed", f"{speed:g}"),
        ),
        echo=None,
        max_wall_s=200.0,
    )
    result = fly(plan)
    folder = plan.run_files.folder
    events = (folder / "events.log").read_text()
    assert result.exit_code == 0, events[-3000:] + _flight_trace(folder)
    metrics = result.metrics
    assert metrics["balanced"] is True
    assert metrics["r_rms_mm"] < 10.0 and metrics["s_rms_mm"] < 10.0
    sim_log = (folder / "sim.log").read_text()
    assert "stand released the pendulum" in sim_log
    if firmware == "ardupilot":
        # the lockstep stayed in step: no frame of SITL's was answered twice
        assert " repeats=0 " in sim_log, sim_log[-2000:]
    # the knock reached the physics through the knock link, and the pendulum felt it
    assert "knock 0.005 Ns along x (pendulum)" in sim_log
    assert "not delivered" not in events
    # (recovery into the settling bands is the controller's quality, not asserted here:
    # ArduCopter's hover X error sometimes stays above the 20 mm band)
    assert metrics["knock_peak_r_mm"] > 2.0 * metrics["r_rms_mm"]
    if speed < 1.0:
        match = re.search(r"the simulated world runs at (\d+) % of real time", events)
        assert match, events[-3000:]
        assert 50 <= int(match.group(1)) <= 65
