"""`flypend-gcs --sim --firmware ardupilot|px4`: the station flies real firmware on
flypend-sim's pendulum physics (firmware, physics and station on free loopback ports).

Without firmware: the flags' one-line errors (exit 2). With firmware
(FLYPEND_ARDUPILOT_SITL + FLYPEND_ARDUPILOT_DEFAULTS, FLYPEND_PX4_SITL): a 20 s hover
mission balanced through each firmware, exit 0, everything stopped afterwards.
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


@pytest.mark.firmware
@pytest.mark.timeout(300)
@pytest.mark.parametrize(
    ("firmware", "variables"),
    [
        # Out of the default run: in some runs ArduCopter's 1 kHz lockstep with the
        # physics keeps running at ~63 % of real time, and the station refuses the 63 Hz
        # mocap stream (docs/hitl.md, "Known problems").
        pytest.param(
            "ardupilot",
            ("FLYPEND_ARDUPILOT_SITL", "FLYPEND_ARDUPILOT_DEFAULTS"),
            marks=pytest.mark.realtime_flight,
        ),
        ("px4", ("FLYPEND_PX4_SITL",)),
    ],
)
def test_the_pendulum_is_balanced_through_real_firmware(firmware, variables, tmp_path):
    _env_or_skip(*variables)
    proc = _gcs(
        ["--sim", "--firmware", firmware, "--mission", "hover", "--duration", "20"], tmp_path
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    metrics = _metrics(proc.stderr)
    assert metrics["balanced"] is True
    assert metrics["r_rms_mm"] < 10.0 and metrics["s_rms_mm"] < 10.0
    assert re.search(r"simulator stopped \(exit 0\), firmware stopped", proc.stderr)
    sim_log = (
        Path(re.search(r"run folder ([^\s,]+)", proc.stderr).group(1)) / "sim.log"
    ).read_text()
    assert "stand released the pendulum" in sim_log
