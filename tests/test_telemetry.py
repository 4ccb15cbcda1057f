"""The shared Rerun layout: a saved recording read back with Rerun's own reader."""

from __future__ import annotations

import math
import os
import signal
import socket
import time
from collections import defaultdict

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from gcs.core import frames
from gcs.station.telemetry import (
    TIMELINE,
    Sink,
    Telemetry,
    TelemetryError,
    TelemetryFrame,
    parse_sink,
)


def read_recording(path) -> dict[str, dict[str, list]]:
    """entity path -> column name -> values, chunks concatenated in time order."""
    out: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            column = batch.column(name)
            if pa.types.is_timestamp(column.type):  # log_time: not used here
                continue
            if pa.types.is_duration(column.type):  # nanoseconds -> seconds
                values = [v * 1e-9 for v in column.cast(pa.int64()).to_pylist()]
            else:
                values = column.to_pylist()
            out[chunk.entity_path][name].extend(values)
    for columns in out.values():
        if TIMELINE in columns:
            order = np.argsort([t for t in columns[TIMELINE]], kind="stable")
            for name, values in columns.items():
                if len(values) == len(order):
                    columns[name] = [values[i] for i in order]
    return out


def _frame(k: int) -> TelemetryFrame:
    t = 0.01 * k
    roll = math.radians(2.0) * math.sin(t)
    return TelemetryFrame(
        t_s=t,
        pos_m=(0.001 * k, 0.0, 0.8),
        quat_wxyz=frames.euler_to_quat(roll, 0.0, 0.0),
        r_m=0.002,
        s_m=-0.001 * (k % 7),
        ref_pos_m=(0.0, 0.0, 0.8),
        cmd_roll_rad=roll,
        cmd_pitch_rad=-0.01,
        cmd_yaw_rad=0.0,
        cmd_thrust_norm=0.6,
        roll_rad=roll,
        pitch_rad=-0.01,
        estimates={"f_r": 0.1 * k, "f_x": -0.5},
        true_estimates={"f_r": 0.1 * k + 0.01},
        true_r_m=0.0021,
        true_s_m=None,
        true_disturbance_force_N=(1.0, 0.0, 0.0) if 100 <= k < 101 else (0.0, 0.0, 0.0),
        supervisor_state="hover" if k < 50 else "balance",
        compute_s=1e-4,
        frame_age_s=0.012,
        jitter_s=None,
    )


def test_saved_recording_has_the_layout_and_the_values(tmp_path):
    path = tmp_path / "flight.rrd"
    n = 300
    tel = Telemetry(f"save={path}", "flypend-test")
    for k in range(n):
        tel.log_frame(_frame(k))
    tel.log_event(1.5, "knock", "WARN")
    tel.close()
    assert tel.dropped == 0 and tel.frames_logged == n

    rec = read_recording(path)
    for entity in (
        "/world",
        "/world/vehicle",
        "/world/vehicle/body",
        "/world/pendulum",
        "/world/reference",
        "/world/trail",
        "/pendulum/r_mm/measured",
        "/pendulum/r_mm/true",
        "/pendulum/s_mm/measured",
        "/position/x_m/measured",
        "/position/x_m/reference",
        "/attitude/roll_deg/commanded",
        "/attitude/roll_deg/measured",
        "/attitude/pitch_deg/commanded",
        "/thrust/commanded_norm",
        "/observer/f_r/estimate",
        "/observer/f_r/true",
        "/observer/f_x/estimate",
        "/disturbance/force_N/x",
        "/timing/compute_ms",
        "/timing/frame_age_ms",
        "/supervisor/state",
        "/events",
    ):
        assert entity in rec, entity
    # never known, so never logged (the series style is static)
    assert "Scalars:scalars" not in rec.get("/pendulum/s_mm/true", {})
    assert "/timing/jitter_ms" not in rec

    x = rec["/position/x_m/measured"]
    np.testing.assert_allclose([v[0] for v in x["Scalars:scalars"]], 0.001 * np.arange(n))
    np.testing.assert_allclose(x[TIMELINE], 0.01 * np.arange(n), atol=1e-9)
    s_mm = [v[0] for v in rec["/pendulum/s_mm/measured"]["Scalars:scalars"]]
    np.testing.assert_allclose(s_mm, [-(k % 7) for k in range(n)])
    f_r = [v[0] for v in rec["/observer/f_r/true"]["Scalars:scalars"]]
    np.testing.assert_allclose(f_r, 0.1 * np.arange(n) + 0.01)
    roll = [v[0] for v in rec["/attitude/roll_deg/commanded"]["Scalars:scalars"]]
    np.testing.assert_allclose(roll, 2.0 * np.sin(0.01 * np.arange(n)), atol=1e-9)
    age = [v[0] for v in rec["/timing/frame_age_ms"]["Scalars:scalars"]]
    np.testing.assert_allclose(age, 12.0)

    # the rod goes from the pivot 7 cm above the vehicle to twice the centre-of-mass offset
    strip = np.array(rec["/world/pendulum"]["LineStrips3D:strips"][0][0])
    np.testing.assert_allclose(strip[0], [0.0, 0.0, 0.87], atol=1e-6)
    np.testing.assert_allclose(strip[1] - strip[0], [0.004, 0.0, 2 * math.sqrt(0.39**2 - 4e-6)])

    states = rec["/supervisor/state"]["TextLog:text"]
    assert states == [["hover"], ["balance"]]
    assert rec["/events"]["TextLog:text"] == [["knock"]]
    quat = rec["/world/vehicle"]["Transform3D:quaternion"][10][0]
    expected = frames.euler_to_quat(math.radians(2.0) * math.sin(0.1), 0.0, 0.0)
    np.testing.assert_allclose(quat, expected[[1, 2, 3, 0]], atol=1e-6)


def test_off_sink_logs_nothing_and_costs_nothing():
    tel = Telemetry("off")
    assert not tel.enabled
    tel.log_frame(_frame(0))
    tel.log_event(0.0, "x")
    tel.close()
    tel.close()
    assert tel.frames_logged == 0


def test_sink_parsing():
    assert parse_sink("save=/tmp/a.rrd") == Sink("save", "/tmp/a.rrd")
    assert parse_sink("connect") == Sink("connect", None)
    assert parse_sink("connect=rerun+http://127.0.0.1:9000/proxy").target.endswith("/proxy")
    assert parse_sink("serve=127.0.0.1:9100") == Sink("serve", "127.0.0.1:9100")
    assert parse_sink("serve") == Sink("serve", None)
    assert parse_sink("OFF") == Sink("off", None)
    for bad in ("save", "save=", "spawn=1", "serve=host:notaport", "serve=99999", "viewer"):
        with pytest.raises(TelemetryError):
            parse_sink(bad)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_serve_listens_on_loopback_and_stops_on_close(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))  # the rerun CLI writes its settings there
    port = _free_port()
    tel = Telemetry(f"serve=127.0.0.1:{port}")
    try:
        assert tel.url == (f"http://127.0.0.1:{port + 1}/?url=rerun+http://127.0.0.1:{port}/proxy")
        deadline = time.monotonic() + 10.0
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "the web server never listened"
                time.sleep(0.1)
        for k in range(20):
            tel.log_frame(_frame(k))
    finally:
        tel.close()
    assert tel.frames_logged == 20 and tel.dropped == 0
    deadline = time.monotonic() + 10.0
    while True:  # the worker stopped the web server before it exited
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
        except OSError:
            break
        assert time.monotonic() < deadline, "the web server still listens after close"
        time.sleep(0.1)


# --- the worker process -------------------------------------------------------------------


def test_a_stopped_worker_costs_frames_not_time(tmp_path, monkeypatch):
    """A viewer or worker that stalls: the control path never blocks; the overflow is
    dropped and counted, and what was queued still reaches the recording."""
    monkeypatch.setattr("gcs.station.telemetry.MAX_PENDING_BYTES", 200_000)
    path = tmp_path / "stall.rrd"
    tel = Telemetry(f"save={path}")
    n = 2000
    os.kill(tel._proc.pid, signal.SIGSTOP)
    try:
        t0 = time.perf_counter()
        slowest = 0.0
        for k in range(n):
            t = time.perf_counter()
            tel.log_frame(_frame(k))
            slowest = max(slowest, time.perf_counter() - t)
        elapsed = time.perf_counter() - t0
    finally:
        os.kill(tel._proc.pid, signal.SIGCONT)
    tel.close()
    assert tel.dropped > 0, "the pipe and the pending buffer cannot hold 2000 frames"
    assert tel.frames_logged + tel.dropped == n
    assert tel.frames_logged > 100
    assert slowest < 0.05 and elapsed < 2.0  # no write waited for the stopped worker
    entities = read_recording(path)
    assert len(entities["/pendulum/r_mm/measured"][TIMELINE]) == tel.frames_logged


def test_a_dead_worker_does_not_take_the_caller_down(tmp_path):
    tel = Telemetry(f"save={tmp_path / 'dead.rrd'}")
    tel._proc.kill()
    tel._proc.wait()
    for k in range(200):
        tel.log_frame(_frame(k))
    tel.log_event(1.0, "after the worker died")
    tel.close()
    assert tel.last_error is not None


def test_a_sink_the_worker_cannot_open_is_a_telemetry_error(tmp_path):
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    with pytest.raises(TelemetryError, match="not-a-dir"):
        Telemetry(f"save={blocker / 'flight.rrd'}")


def test_the_worker_ignores_ctrl_c_meant_for_the_station(tmp_path):
    """Ctrl-C reaches the terminal's process group; the worker has its own session, and
    ignores SIGINT as well, so the station decides when the recording ends."""
    path = tmp_path / "sigint.rrd"
    tel = Telemetry(f"save={path}")
    assert os.getpgid(tel._proc.pid) != os.getpgid(0)
    os.kill(tel._proc.pid, signal.SIGINT)
    for k in range(50):
        tel.log_frame(_frame(k))
    tel.close()
    assert tel.frames_logged == 50 and tel.last_error is None
