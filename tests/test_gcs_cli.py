"""`flypend-gcs` usage errors: one line on stderr, exit 2, no traceback."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time

import pytest

from gcs.cli import build_parser, resolve_rerun
from motion_capture.vicon_udp import ViconFrame, encode, object_from_pose


def _gcs(args, tmp_path, timeout=30.0, **kw):
    cfg = tmp_path / "cfg.toml"
    if not cfg.exists():
        _config(tmp_path)
    return subprocess.run(
        [sys.executable, "-m", "gcs.cli", "--config", str(cfg), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        **kw,
    )


def _one_line_usage_error(proc, pattern):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert re.search(pattern, lines[0]), lines[0]


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (["--link", "bogus:1:2"], r"link|connection"),
        (["--link", "/dev/ttyNOPE9:57600"], r"/dev/ttyNOPE9"),
        (["--mocap", "nohost"], r"bad address"),
        (["--latency", "paper"], r"--latency and --seed only apply with --sim"),
        (["--sim", "--latency", "fast"], r"latency"),
        (["--sim", "--link", "udpin:0.0.0.0:14540"], r"--sim picks its own"),
        (["--mission", "loop-the-loop"], r"unknown mission 'loop-the-loop'.*paper"),
        (["--duration", "-3"], r"--duration"),
        (["--controller", "pid"], r"invalid choice"),
        (["--rerun", "sometimes"], r"rerun 'sometimes'"),
        (["--signing-key", "abc"], r"signing key"),
        (["--vehicle-object", "quad", "--pendulum-object", "quad"], r"must differ"),
        (["--vehicle-sysid", "0"], r"vehicle_sysid must be an integer 1-255, got 0"),
        (["--vehicle-sysid", "256"], r"vehicle_sysid must be an integer 1-255, got 256"),
        (["--vehicle-sysid", "one"], r"--vehicle-sysid: invalid int value"),
        (["--sim", "--vehicle-sysid", "7"], r"--sim flies system 1; vehicle_sysid is 7"),
    ],
)
def test_bad_flags_are_one_line_and_exit_2(tmp_path, args, pattern):
    _one_line_usage_error(_gcs(args, tmp_path), pattern)
    runs = tmp_path / "runs"
    assert not runs.exists() or not any(runs.iterdir())  # no empty run folder left behind


def test_bad_config_key_names_the_key(tmp_path):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[station]\nlink_rate = 20\n")
    _one_line_usage_error(_gcs([], tmp_path), r"unknown config key 'station.link_rate'")


def test_binary_config_file_names_the_file(tmp_path):
    cfg = tmp_path / "cfg.toml"
    cfg.write_bytes(b"\x00\xff\xfe binary")
    proc = _gcs([], tmp_path)
    _one_line_usage_error(proc, r"not a TOML text file")
    assert str(cfg) in proc.stderr


def test_missing_config_file(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "gcs.cli", "--config", str(tmp_path / "nope.toml")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    _one_line_usage_error(proc, r"cannot read config")


def _two_bodies(vehicle, pendulum):
    return {
        vehicle: object_from_pose(vehicle, (0, 0, 0.8), (1, 0, 0, 0)),
        pendulum: object_from_pose(pendulum, (0, 0, 1.2), (1, 0, 0, 0)),
    }


def _stream_to_station(tmp_path, objects, period_s):
    """Run the station on loopback, feed it Vicon frames every `period_s` until it exits
    (at most 600 frames); its exit code and stderr."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gcs.cli",
            "--config",
            str(_config(tmp_path)),
            "--link",
            "udpin:127.0.0.1:0",
            "--mocap",
            "127.0.0.1:0",
        ],
        stderr=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        port = None
        deadline = time.monotonic() + 20
        while port is None and time.monotonic() < deadline:
            line = proc.stderr.readline()
            m = re.search(r"mocap on 127\.0\.0\.1:(\d+)", line)
            if m:
                port = int(m.group(1))
        assert port is not None
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            for i in range(600):
                if proc.poll() is not None:
                    break
                sock.sendto(encode(ViconFrame(i + 1, objects)), ("127.0.0.1", port))
                time.sleep(period_s)
        rest = proc.communicate(timeout=20)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, rest


@pytest.mark.realtime
def test_object_names_missing_from_the_stream_lists_what_is_there(tmp_path):
    """A stream with other objects: exit 2 naming the objects that are in it."""
    code, rest = _stream_to_station(tmp_path, _two_bodies("cf1", "rod"), 0.01)
    assert code == 2
    error = [ln for ln in rest.splitlines() if "error" in ln]
    assert len(error) == 1 and "Traceback" not in rest
    assert "'quad' and 'pendulum' not in the mocap stream (it has: cf1, rod)" in error[0]


def test_a_stream_faster_than_mocap_rate_hz_is_refused(tmp_path):
    """The frame clock counts time in frames: a 200 Hz stream against the default 100 Hz
    would run the station's time twice too fast, so it is exit 2 with both rates."""
    code, rest = _stream_to_station(tmp_path, _two_bodies("quad", "pendulum"), 0.005)
    assert code == 2
    error = [ln for ln in rest.splitlines() if "error" in ln]
    assert len(error) == 1 and "Traceback" not in rest
    m = re.search(r"frames arrive at (\d+) Hz but \[station\] mocap_rate_hz is 100", error[0])
    assert m and 150 <= int(m.group(1)) <= 210, error[0]


def _config(tmp_path):
    cfg = tmp_path / "cfg.toml"
    cfg.write_text(f'[station]\nruns_dir = "{tmp_path / "runs"}"\nrerun = "off"\n')
    return cfg


def test_help_lists_every_flag():
    text = build_parser().format_help()
    for flag in (
        "--link",
        "--mocap",
        "--mocap-source",
        "--vehicle-sysid",
        "--vehicle-object",
        "--pendulum-object",
        "--controller",
        "--mission",
        "--config",
        "--rerun",
        "--signing-key",
        "--duration",
        "--no-pendulum",
        "--sim",
        "--latency",
        "--seed",
    ):
        assert flag in text


def test_rerun_default_spawns_only_with_a_display(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert resolve_rerun("auto", "runs/x/flight.rrd") == "save=runs/x/flight.rrd"
    monkeypatch.setenv("DISPLAY", ":0")
    assert resolve_rerun("auto", "runs/x/flight.rrd") == "spawn"
    assert resolve_rerun("save", "r.rrd") == "save=r.rrd"
    assert resolve_rerun("save=/tmp/a.rrd", "r.rrd") == "save=/tmp/a.rrd"
    assert resolve_rerun("off", "r.rrd") == "off"
    assert os.environ["DISPLAY"] == ":0"
