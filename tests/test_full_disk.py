"""A full disk never reaches the control loop: writes fail, the flight goes on and lands,
and the summary and the exit status (3) say exactly which run files are incomplete.

The writers one by one with injected failures (fast), then real-time `--sim` flights whose
writes fail for real: at the start of the flight and mid-mission (a file-size limit,
RLIMIT_FSIZE, makes the kernel refuse every write past it: EFBIG), at the end (the run
files written after landing fail with ENOSPC, injected), and with the run folder on a
small tmpfs (root only: ENOSPC from a real full file system).
"""

from __future__ import annotations

import errno
import io
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from gcs.core.frame_store import FrameStore
from gcs.station.flight_log import EventLog, atomic_write, write_json


class FullDiskFile(io.RawIOBase):
    """A writable file that takes `room` bytes and then fails like a full disk."""

    def __init__(self, room: int = 0) -> None:
        self.room = room
        self.data = bytearray()

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        if len(b) > self.room:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.room -= len(b)
        self.data += bytes(b)
        return len(b)


# --------------------------------------------------------------------- the writers


def test_event_log_on_a_full_disk_warns_once_and_keeps_echoing(tmp_path):
    echo = io.StringIO()
    log = EventLog(tmp_path / "events.log", echo=echo)
    log.write(0.0, "info", "preflight", "first")
    log._fh = io.TextIOWrapper(io.BufferedWriter(FullDiskFile(0)), encoding="utf-8")
    for i in range(5):
        log.write(1.0 + i, "info", "mission", f"line {i}")  # never raises
    log.close()
    assert log.write_error is not None and "No space left" in log.write_error
    assert log.lines_lost == 5
    printed = echo.getvalue()
    assert printed.count("cannot write") == 1 and printed.count("line ") == 5
    assert (tmp_path / "events.log").read_text().splitlines()[0].endswith("first")


def test_frame_store_keeps_the_rows_in_memory_when_the_spill_fails(tmp_path):
    store = FrameStore(("a", "b"), spill_path=tmp_path / "x.spill", block_rows=4)
    for i in range(4):
        store.append((i, -i))
    assert store.spilled_rows == 4
    store._spill_fh = io.BufferedWriter(FullDiskFile(8))  # room for one value, not a block
    for i in range(4, 30):
        store.append((i, -i))  # never raises
    assert store.write_error is not None
    a = store.array()
    assert a[:, 0].tolist() == list(range(30)) and a[:, 1].tolist() == [-i for i in range(30)]
    store.load_spill(delete=False)
    assert (tmp_path / "x.spill").exists()  # what was spilled stays
    assert len(store) == 30


def test_atomic_write_leaves_nothing_behind_when_the_disk_fills(tmp_path, monkeypatch):
    import gcs.station.flight_log as flight_log

    target = tmp_path / "metrics.json"
    write_json(target, {"balanced": True})
    before = target.read_bytes()

    def full_open(path, mode="r", *args, **kwargs):
        return io.BufferedWriter(FullDiskFile(10))

    monkeypatch.setattr(flight_log, "open", full_open, raising=False)
    with pytest.raises(OSError, match="No space left"):
        write_json(target, {"balanced": False, "padding": "x" * 100})
    assert target.read_bytes() == before  # the old file is untouched, never half-new
    assert not list(tmp_path.glob("*.partial"))
    with pytest.raises(OSError), atomic_write(tmp_path / "new.npz") as fh:
        fh.write(b"y" * 100)
    assert not (tmp_path / "new.npz").exists()


def test_tlog_write_error_stops_the_tlog_not_the_link(tmp_path):
    from gcs.station.link import MavLink

    link = MavLink("udpin:127.0.0.1:0", tlog_path=tmp_path / "flight.tlog")
    try:
        link._tlog = io.BufferedWriter(FullDiskFile(0), buffer_size=16)
        now = time.monotonic()
        for k in range(5):
            link.poll(now + 1.1 * k)  # a heartbeat each time: writes and flushes the tlog
        assert link.tlog_error is not None and "No space left" in link.tlog_error
        assert link.counters.heartbeats_sent == 5
    finally:
        link.close()


# --------------------------------------------------------------------- the flights

pytest_flights = pytest.mark.realtime


def _config(tmp_path: Path, runs: Path, rerun: str = "off") -> Path:
    cfg = tmp_path / "flypend.toml"
    cfg.write_text(f'[station]\nruns_dir = "{runs}"\nrerun = "{rerun}"\n')
    return cfg


def _fly_cli(
    tmp_path: Path,
    runs: Path,
    *,
    file_size_limit: int | None = None,
    duration=6.0,
    rerun: str = "off",
):
    def limit() -> None:
        if file_size_limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, file_size_limit))

    cmd = [sys.executable, "-m", "gcs.cli", "--sim", "--mission", "hover"]
    cmd += ["--duration", str(duration), "--config", str(_config(tmp_path, runs, rerun))]
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=120, preexec_fn=limit, cwd=tmp_path
    )


def _incomplete_listed(stdout: str) -> dict[str, str]:
    lines = stdout.split("INCOMPLETE run files", 1)[1].splitlines()[1:]
    out = {}
    for line in lines:
        m = re.match(r"^  (\S+)\s+(.*)$", line)
        if not m:
            break
        out[m.group(1)] = m.group(2)
    return out


def _check_unlisted_files_are_whole(folder: Path, incomplete: dict[str, str]) -> None:
    """What the summary does not call incomplete must be whole."""
    for name in ("metrics.json", "timing.json", "health.json"):
        if name not in incomplete:
            json.loads((folder / name).read_text())
    if "frames.npz" not in incomplete:
        with np.load(folder / "frames.npz") as npz:
            assert npz["t_s"].size > 100
    else:
        assert not (folder / "frames.npz").exists()
    assert not list(folder.glob("*.partial"))


def _landed_normally(stderr: str) -> None:
    assert "internal error" not in stderr and "Traceback" not in stderr
    assert "land -> disarm: touched down" in stderr
    assert "disarm -> done: disarmed" in stderr


@pytest_flights
@pytest.mark.parametrize(
    ("limit_bytes", "phase"),
    [(3_000, r"preflight|arming|wait_balance"), (40_000, r"mission")],
    ids=["at-the-start", "mid-mission"],
)
def test_writes_that_fail_during_the_flight_land_normally_and_are_listed(
    tmp_path, limit_bytes, phase
):
    runs = tmp_path / "runs"
    proc = _fly_cli(tmp_path, runs, file_size_limit=limit_bytes)
    _landed_normally(proc.stderr)
    assert proc.returncode == 3, proc.stdout + proc.stderr[-2000:]
    assert "exit 3" in proc.stdout and re.search(r"^\s+balanced\s+true$", proc.stdout, re.M)
    incomplete = _incomplete_listed(proc.stdout)
    assert "flight.tlog" in incomplete and "cut short" in incomplete["flight.tlog"]
    (folder,) = runs.iterdir()
    warn = re.search(rf"\[({phase})\] cannot write \S*flight.tlog", proc.stderr)
    assert warn, proc.stderr[-3000:]
    assert os.path.getsize(folder / "flight.tlog") <= limit_bytes
    _check_unlisted_files_are_whole(folder, incomplete)
    if "health.json" not in incomplete:
        health = json.loads((folder / "health.json").read_text())
        assert "flight.tlog" in health["incomplete_files"]


@pytest_flights
def test_run_files_that_fail_at_the_end_are_listed_and_not_left_half_written(tmp_path, monkeypatch):
    import gcs.station.flight_log as flight_log
    from gcs.station.config import load_config, with_overrides
    from gcs.station.flight import EXIT_INCOMPLETE_FILES, FlightPlan, SimRequest, fly, open_run
    from gcs.station.mission import load_mission
    from vehicle_sim.params import SimParams

    config = with_overrides(
        load_config(_config(tmp_path, tmp_path / "runs")),
        station={"hover_thrust_norm": SimParams().hover_thrust_norm},
    )
    real_open = open

    def full_after_landing(station, _sim):
        def failing_open(path, mode="r", *args, **kwargs):
            if "w" in mode and str(path).endswith(".partial"):
                return io.BufferedWriter(FullDiskFile(200))
            return real_open(path, mode, *args, **kwargs)

        monkeypatch.setattr(flight_log, "open", failing_open, raising=False)

    plan = FlightPlan(
        config=config,
        mission=load_mission("hover", 5.0),
        run_files=open_run(config.station.runs_dir),
        sim=SimRequest(seed=3),
        echo=None,
        on_start=full_after_landing,
        max_wall_s=90.0,
    )
    result = fly(plan)
    assert result.exit_code == EXIT_INCOMPLETE_FILES
    assert result.metrics is not None and result.metrics["balanced"]
    assert set(result.incomplete_files) == {
        "frames.npz",
        "metrics.json",
        "timing.json",
        "health.json",
    }
    assert all("No space left" in why for why in result.incomplete_files.values())
    folder = plan.run_files.folder
    for name in result.incomplete_files:
        assert not (folder / name).exists(), name
    assert not list(folder.glob("*.partial"))
    events = (folder / "events.log").read_text()
    assert "incomplete run files: frames.npz (not written: No space left on device)" in events
    assert "disarm -> done" in events
    assert len(result.frames) > 300  # the rows are still in the result


def _mount_tmpfs(path: Path, size: str) -> bool:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    path.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
        capture_output=True,
        timeout=10,
    )
    return proc.returncode == 0


@pytest_flights
def test_a_run_folder_on_a_small_tmpfs_that_fills_mid_flight(tmp_path):
    runs = tmp_path / "small"
    if not _mount_tmpfs(runs, "256k"):
        pytest.skip("needs root to mount a small tmpfs")
    try:
        proc = _fly_cli(tmp_path, runs, rerun="save")  # the recording fills the disk too
        _landed_normally(proc.stderr)
        assert proc.returncode == 3, proc.stdout + proc.stderr[-2000:]
        incomplete = _incomplete_listed(proc.stdout)
        assert "flight.tlog" in incomplete and "frames.npz" in incomplete
        # A recording cut short by the full disk is never reported as saved.
        assert "flight.rrd" in incomplete
        assert re.search(r"^recording: \S+flight.rrd is incomplete", proc.stdout, re.M)
        assert "recording: rerun" not in proc.stdout
        assert any("No space left" in why for why in incomplete.values())
        (folder,) = runs.iterdir()
        _check_unlisted_files_are_whole(folder, incomplete)
        if (folder / "frames.npz").exists():
            zipfile.ZipFile(folder / "frames.npz").testzip()
    finally:
        subprocess.run(["umount", "-l", str(runs)], capture_output=True, timeout=10)
