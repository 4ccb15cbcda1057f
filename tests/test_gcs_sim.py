"""End to end: the ground station flies `flypend-sim` in real time over loopback sockets.

Every test starts the simulator as a subprocess on free ports (the station binds port 0
and tells the simulator where to stream). Telemetry is saved to a file or off; the
viewer is never spawned.
"""

from __future__ import annotations

import collections
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gcs.station.config import load_config, with_overrides
from gcs.station.flight import FlightPlan, SimRequest, fly, open_run
from gcs.station.flight_log import read_events
from gcs.station.mission import load_mission
from gcs.station.supervisor import Phase
from motion_capture.receiver import ReceivedFrame
from vehicle_sim.params import SimParams

pytestmark = pytest.mark.realtime

MAV_LANDED_STATE_ON_GROUND = 1


def _config_file(tmp_path: Path, extra: str = "") -> Path:
    path = tmp_path / "flypend.toml"
    path.write_text(f'[station]\nruns_dir = "{tmp_path / "runs"}"\nrerun = "off"\n{extra}')
    return path


def _fly(
    tmp_path,
    mission,
    *,
    duration_s=None,
    extra_args=(),
    wrap_mocap=None,
    on_start=None,
    no_pendulum=False,
):
    config = load_config(_config_file(tmp_path))

    config = with_overrides(
        config,
        station={"hover_thrust_norm": SimParams().hover_thrust_norm},
        control={"no_pendulum": no_pendulum},
    )
    plan = FlightPlan(
        config=config,
        mission=load_mission(str(mission), duration_s),
        run_files=open_run(config.station.runs_dir),
        sim=SimRequest(seed=3, extra_args=tuple(extra_args)),
        echo=None,
        wrap_mocap=wrap_mocap,
        on_start=on_start,
        max_wall_s=120.0,
    )
    return fly(plan), plan.run_files


def _texts(result):
    return [e.text for e in result.events]


def _only_run_folder(tmp_path: Path) -> Path:
    (folder,) = list((tmp_path / "runs").iterdir())
    return folder


def _read_tlog(path: Path) -> dict[str, int]:
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="common")
    counts: dict[str, int] = {}
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    return counts


def _read_rrd(path: Path) -> dict[str, list]:
    from rerun.chunk import RrdReader

    series: dict[str, list] = {}
    for chunk in RrdReader(str(path)).stream():
        if chunk.is_static:
            series.setdefault(chunk.entity_path, [])
            continue
        batch = chunk.to_record_batch()
        names = batch.schema.names
        column = next((n for n in names if n.endswith("Scalars:scalars")), None)
        values = series.setdefault(chunk.entity_path, [])
        if column is not None:
            for row in batch.column(column).to_pylist():
                if row:
                    values.extend(row)
        else:
            values.append(batch.num_rows)
    return series


# --------------------------------------------------------------------------- the paper


@pytest.mark.realtime_flight
def test_cli_sim_paper_flies_balanced_and_records(tmp_path):
    rrd = tmp_path / "paper.rrd"
    cfg = _config_file(tmp_path)
    args = ["--sim", "--mission", "paper", "--rerun", f"save={rrd}", "--config", str(cfg)]
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", *args],
        capture_output=True,
        text=True,
        timeout=150,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    assert re.search(r"^\s+balanced\s+true$", proc.stdout, re.M), proc.stdout
    for key in ("settling_time_s", "x_mae_mm", "knock_peak_r_mm", "knock_recovery_s"):
        assert re.search(rf"^\s+{key}\s+\S+$", proc.stdout, re.M), key
    folder = _only_run_folder(tmp_path)
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["balanced"] is True
    assert metrics["sim_seconds"] == pytest.approx(35.0, abs=0.1)
    assert metrics["knock_peak_r_mm"] > 2.0  # the knock arrived and moved the pendulum

    events = [text for _, _, _, text in read_events(folder / "events.log")]
    for needle in ("preflight -> arming", "-> mission", "knock 0.01", "mission -> land",
                   "land -> disarm", "disarm -> done"):  # fmt: skip
        assert any(needle in e for e in events), needle

    tlog = _read_tlog(folder / "flight.tlog")
    assert tlog.get("SET_ATTITUDE_TARGET", 0) > 40 * 35 * 0.9  # ~50 Hz over the mission
    assert tlog.get("HEARTBEAT", 0) > 40  # ours at 1 Hz and the vehicle's

    series = _read_rrd(rrd)
    for entity in (
        "/world/vehicle",
        "/world/pendulum",
        "/world/reference",
        "/pendulum/r_mm/measured",
        "/pendulum/s_mm/measured",
        "/position/x_m/measured",
        "/position/x_m/reference",
        "/attitude/roll_deg/commanded",
        "/attitude/roll_deg/measured",
        "/thrust/commanded_norm",
        "/observer/r_z3/estimate",
        "/supervisor/state",
        "/events",
        "/timing/compute_ms",
        "/timing/frame_age_ms",
    ):
        assert entity in series, entity
    x_ref = np.array(series["/position/x_m/reference"])
    # The step to (1, 0, 0.8) is in the recording. The series also carries the set-points of
    # the phases around the mission, some taken from measured positions, so check the
    # step's value rather than the series maximum.
    assert np.isclose(x_ref, 1.0, atol=1e-6).any()
    assert x_ref.max() < 1.05
    assert np.array(series["/position/x_m/measured"]).max() > 0.9
    frames = np.load(folder / "frames.npz")
    assert len(frames["t_s"]) > 3000 and np.isfinite(frames["compute_s"]).all()
    r_mm = np.abs(np.array(series["/pendulum/r_mm/measured"]))
    assert 0 < np.median(r_mm) < 30.0
    compute_ms = np.array(series["/timing/compute_ms"])
    assert len(compute_ms) > 3000 and np.median(compute_ms) < 2.0


@pytest.mark.realtime_flight
def test_ardupilot_path_flies_hover_balanced(tmp_path):
    result, files = _fly(
        tmp_path, "hover", duration_s=12.0, extra_args=["--autopilot", "ardupilot"]
    )
    texts = _texts(result) + [line[3] for line in read_events(files.events)]
    assert any("GUID_OPTIONS" in t for t in texts)
    assert any("GUIDED_NOGPS accepted" in t for t in texts)
    assert result.exit_code == 0, result.failsafes
    assert result.metrics["balanced"] is True
    assert result.phase is Phase.DONE and not result.vehicle_armed


def test_no_pendulum_takes_off_from_the_ground_flies_and_lands(tmp_path):
    result, _ = _fly(
        tmp_path, "hover", duration_s=4.0, extra_args=["--start", "ground"], no_pendulum=True
    )
    texts = _texts(result)
    phases = [t.split(":")[0] for t in texts if " -> " in t]
    assert phases == [
        "preflight -> arming",
        "arming -> takeoff",
        "takeoff -> mission",
        "mission -> land",
        "land -> disarm",
        "disarm -> done",
    ]
    assert result.exit_code == 0 and result.mission_completed
    z = result.log.pos_m[:, 2]
    assert np.all(np.abs(z - 0.8) < 0.1)  # held the take-off height through the mission
    assert result.vehicle_landed_state == MAV_LANDED_STATE_ON_GROUND
    assert not result.vehicle_armed


def test_busy_poll_flies_polling_awake_before_the_frames(tmp_path):
    stations = []
    config = with_overrides(
        load_config(_config_file(tmp_path, "busy_poll_ms = 4\n")),
        station={"hover_thrust_norm": SimParams().hover_thrust_norm},
        control={"no_pendulum": True},
    )
    plan = FlightPlan(
        config=config,
        mission=load_mission("hover", 3.0),
        run_files=open_run(config.station.runs_dir),
        sim=SimRequest(seed=3),
        echo=None,
        on_start=lambda station, _sim: stations.append(station),
        max_wall_s=120.0,
    )
    result = fly(plan)
    assert result.exit_code == 0 and result.mission_completed
    logged = [text for _, _, _, text in read_events(plan.run_files.events)]
    assert "busy_poll_ms 4: polling awake before each frame" in logged
    frames = len(result.frames.array())
    assert stations[0]._frame_wait.polls > 10 * frames  # it polled, many times per frame


class _WrappedMocap:
    """The real receiver behind a test's `poll()`."""

    def __init__(self, inner):
        self.inner = inner

    @property
    def counters(self):
        return self.inner.counters

    def fileno(self):
        return self.inner.fileno()

    def close(self):
        self.inner.close()


class _LateMocap(_WrappedMocap):
    """The real receiver, except that once a second one frame is handed over 100 ms late
    (stamped when it is handed over) and the frames meanwhile are lost."""

    def __init__(self, inner):
        super().__init__(inner)
        self.held = None
        self.t0_s = None

    def poll(self):
        got = self.inner.poll()
        now = time.monotonic()
        if got is None:
            return None
        self.t0_s = now if self.t0_s is None else self.t0_s
        if (now - self.t0_s) % 1.0 < 0.1:
            self.held = self.held or got
            return None
        if self.held is not None:
            got, self.held = self.held, None
        return ReceivedFrame(got.frame, now)


def test_late_frames_keep_the_time_they_were_taken(tmp_path):
    result, files = _fly(tmp_path, "hover", duration_s=4.0, wrap_mocap=_LateMocap, no_pendulum=True)
    assert result.exit_code == 0, result.failsafes
    frames = np.load(files.folder / "frames.npz")
    t_s, t_recv_s = frames["t_s"], frames["t_recv_s"]
    assert np.all(t_s <= t_recv_s)
    late = t_recv_s - t_s > 0.05
    assert late.sum() >= 3  # the held frames reached the station late...
    steps = np.diff(t_s[t_s > t_s[0] + 1.0]) / 0.01  # after the clock's first second
    assert np.all(np.abs(steps - np.round(steps)) < 0.1)  # ...but kept their 10 ms spacing
    assert np.all(np.round(steps) >= 1)


class _SlippingMocap(_WrappedMocap):
    """The real receiver, with every frame from the first second on handed over 150 ms
    after it arrived: a sender whose clock stopped for 150 ms (a simulator slipping a
    host pause) and then ran on."""

    def __init__(self, inner):
        super().__init__(inner)
        self.queue = collections.deque()
        self.t0_s = None

    def poll(self):
        got = self.inner.poll()
        now = time.monotonic()
        if got is not None:
            self.t0_s = now if self.t0_s is None else self.t0_s
            delay = 0.15 if now - self.t0_s > 1.0 else 0.0
            self.queue.append((now + delay, got.frame))
        if not self.queue or self.queue[0][0] > now:
            return None
        return ReceivedFrame(self.queue.popleft()[1], now)


def test_a_sender_that_slips_sets_the_station_s_time(tmp_path):
    result, files = _fly(
        tmp_path,
        "hover",
        duration_s=4.0,
        wrap_mocap=_SlippingMocap,
        no_pendulum=True,
        extra_args=["--max-catchup-ms", "1000"],  # the simulator itself catches up
    )
    assert result.exit_code == 0, result.failsafes
    frames = np.load(files.folder / "frames.npz")
    t_s, t_recv_s = frames["t_s"], frames["t_recv_s"]
    lag_s = t_recv_s - t_s
    assert 0.14 <= np.median(lag_s[t_s > t_s[0] + 2.0]) <= 0.3  # the sender's 150 ms, and queueing
    steps = np.diff(t_s[t_s > t_s[0] + 1.0]) / 0.01
    assert np.all(np.abs(steps - np.round(steps)) < 0.1) and np.all(np.round(steps) >= 1)
    slipped = int(np.argmax(lag_s > 0.1))  # the first frame after the slip
    assert t_recv_s[slipped] - t_recv_s[slipped - 1] > 0.1  # it arrived 150 ms late...
    assert t_s[slipped] - t_s[slipped - 1] < 0.035  # ...but is stamped next to the last one
    times = [t for t, *_ in read_events(files.events)]
    assert times == sorted(times)  # station time never goes back
    # The mission clock is the station's: at most the one slip (150 ms) off the world's.
    assert 3.84 <= result.log.t_s[-1] - result.log.t_s[0] <= 4.0


# ---------------------------------------------------------------------------- failsafes


class _StoppableMocap(_WrappedMocap):
    """The real receiver, whose frames stop reaching the station once `stop_when()`."""

    def __init__(self, inner):
        super().__init__(inner)
        self.stop_when = lambda: False
        self.stopped_at_s: float | None = None

    def poll(self):
        got = self.inner.poll()
        if self.stopped_at_s is None and self.stop_when():
            self.stopped_at_s = time.monotonic()
        return None if self.stopped_at_s is not None else got


def test_mocap_stopped_mid_flight_lands_and_disarms(tmp_path):
    holder = {}

    def wrap(receiver):
        holder["mocap"] = _StoppableMocap(receiver)
        return holder["mocap"]

    def on_start(station, _sim):
        log = station.log
        holder["mocap"].stop_when = lambda: len(log) > 0 and log.rows[-1][0] >= 3.0

    result, _ = _fly(tmp_path, "hover", wrap_mocap=wrap, on_start=on_start)
    assert holder["mocap"].stopped_at_s is not None
    assert result.failsafes and "vehicle missing from mocap" in result.failsafes[0]
    assert "mission -> autopilot_land: failsafe" in " ".join(_texts(result))
    assert result.phase is Phase.DONE
    assert "autopilot landed and disarmed" in _texts(result)[-1]
    assert result.vehicle_landed_state == MAV_LANDED_STATE_ON_GROUND
    assert not result.vehicle_armed
    assert result.exit_code == 1


def test_knock_too_large_is_detected_as_a_fall_and_lands(tmp_path):
    mission = tmp_path / "big_knock.toml"
    mission.write_text(
        "duration_s = 12.0\n[[waypoints]]\npos_m = [0.0, 0.0, 0.8]\n"
        "[[knocks]]\nt_s = 3.0\nimpulse_Ns = 0.15\n"
    )
    result, _ = _fly(tmp_path, mission)
    texts = _texts(result)
    assert result.failsafes and "pendulum fallen" in result.failsafes[0]
    assert any(t.startswith("mission -> hover: failsafe: pendulum fallen") for t in texts)
    assert any(t.startswith("hover -> land") for t in texts)
    assert any(t.startswith("land -> disarm: touched down") for t in texts)
    assert result.phase is Phase.DONE and not result.vehicle_armed
    assert result.exit_code == 1
    fall_t = next(e.t_s for e in result.events if "pendulum fallen" in e.text)
    knock_t = next(e.t_s for e in result.events if e.text.startswith("wait_balance -> mission"))
    assert 3.0 < fall_t - knock_t < 5.0  # detected within two seconds of the knock


def _start_cli(tmp_path, *args):
    cfg = _config_file(tmp_path)
    return subprocess.Popen(
        [sys.executable, "-m", "gcs.cli", "--sim", "--config", str(cfg), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for(proc, pattern, timeout_s=30.0) -> re.Match:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line and proc.poll() is not None:
            break
        m = re.search(pattern, line)
        if m:
            return m
    raise AssertionError(f"no line matching {pattern!r}")


def test_sigint_mid_flight_lands_and_completes_the_files(tmp_path):
    rrd = tmp_path / "flight.rrd"
    proc = _start_cli(tmp_path, "--mission", "hover", "--rerun", f"save={rrd}")
    try:
        _wait_for(proc, r"-> mission")
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err
    folder = _only_run_folder(tmp_path)
    events = [text for _, _, _, text in read_events(folder / "events.log")]
    assert "interrupted by the user" in events
    i = events.index("interrupted by the user")
    after = events[i:]
    assert any(t.startswith("mission -> land: interrupted") for t in after)
    assert any(t.startswith("land -> disarm: touched down") for t in after)
    assert any(t.startswith("disarm -> done") for t in after)
    assert _read_tlog(folder / "flight.tlog").get("SET_ATTITUDE_TARGET", 0) > 100
    series = _read_rrd(rrd)
    assert len(series["/position/z_m/measured"]) > 200
    z = np.load(folder / "frames.npz")["z_m"]
    assert np.nanmin(z[-20:]) < 0.1  # on the ground at the end
    assert "flypend-sim stopped" in (folder / "sim.log").read_text()
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["balanced"] is False  # the mission did not finish
    assert 1.5 < metrics["sim_seconds"] < 10.0


def test_simulator_killed_station_exits_1_within_3_s(tmp_path):
    proc = _start_cli(tmp_path, "--mission", "hover")
    try:
        sim_pid = int(_wait_for(proc, r"flypend-sim ready: .* pid=(\d+)").group(1))
        _wait_for(proc, r"-> mission")
        time.sleep(1.0)
        os.kill(sim_pid, signal.SIGKILL)
        t_kill = time.monotonic()
        proc.wait(timeout=20)
        elapsed_s = time.monotonic() - t_kill
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1
    assert "heartbeat lost" in err
    assert elapsed_s < 3.0
