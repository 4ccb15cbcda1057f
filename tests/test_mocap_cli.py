"""`flypend-mocap listen` / `emit` over loopback, and its one-line usage errors."""

from __future__ import annotations

import contextlib
import json
import math
import select
import socket
import subprocess
import sys

import numpy as np
import pytest

from gcs.core import frames
from motion_capture.cli import main
from motion_capture.emitter import MocapStream, ViconEmitter
from motion_capture.receiver import ViconReceiver

TIMEOUT_S = 20.0


def free_udp_port(family: int = socket.AF_INET, host: str = "127.0.0.1") -> int:
    with socket.socket(family, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def start_listener(*args: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "motion_capture.cli", "listen", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    ready, _, _ = select.select([proc.stderr], [], [], TIMEOUT_S)
    assert ready, "listener did not start"
    assert proc.stderr.readline().startswith("listening on")
    return proc


def poses(k: int) -> dict:
    q = frames.euler_to_quat(0.01 * k, -0.02 * k, 0.03 * k)
    return {
        "quad": (np.array([0.1 * k, -0.2, 0.8]), q),
        "pendulum": (np.array([0.1 * k + 0.02, -0.215, 1.26]), frames.euler_to_quat(0.05, 0, 0)),
    }


def stream_until_exit(proc: subprocess.Popen, dest: str, n_max: int) -> list[dict]:
    """Send frames k = 0.. (one every 10 ms of fake time) until the listener exits."""
    sent = []
    with ViconEmitter(dest, MocapStream(rate_hz=100.0)) as tx:
        for k in range(n_max):
            if proc.poll() is not None:
                break
            frame = tx.tick(lambda k=k: poses(k), now_s=0.01 * k)
            sent.append(frame)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=0.02)
    return sent


@pytest.mark.parametrize(
    ("bind_host", "family"), [("127.0.0.1", socket.AF_INET), ("[::1]", socket.AF_INET6)]
)
def test_listen_json_prints_exactly_the_issue_shape(bind_host, family):
    port = free_udp_port(family, bind_host.strip("[]"))
    bind = f"{bind_host}:{port}"
    proc = start_listener("--bind", bind, "--count", "5", "--json")
    try:
        sent = stream_until_exit(proc, bind, 200)
        out, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    lines = out.splitlines()
    assert len(lines) == 5
    for k, line in enumerate(lines):
        record = json.loads(line)
        assert set(record) == {"frame", "t_recv", "objects"}
        assert record["frame"] == sent[k].frame_number == k
        assert isinstance(record["t_recv"], float)
        assert set(record["objects"]) == {"quad", "pendulum"}
        for name, obj in record["objects"].items():
            assert set(obj) == {"pos_m", "quat_wxyz"}
            pos, q = poses(k)[name]
            assert obj["pos_m"] == pytest.approx(list(pos), abs=1e-12)
            assert abs(float(np.dot(obj["quat_wxyz"], q))) == pytest.approx(1.0, abs=1e-12)
    assert [json.loads(x)["t_recv"] for x in lines] == sorted(
        json.loads(x)["t_recv"] for x in lines
    )
    assert "received 5" in err and "decoded 5" in err and "lost 0" in err


def test_listen_human_output_shows_objects_rate_and_counters():
    port = free_udp_port()
    bind = f"127.0.0.1:{port}"
    proc = start_listener("--bind", bind, "--count", "3", "--source", "127.0.0.1")
    try:
        stream_until_exit(proc, bind, 200)
        out, err = proc.communicate(timeout=TIMEOUT_S)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    frame_lines = [line for line in out.splitlines() if line.startswith("frame")]
    assert len(frame_lines) == 3 and frame_lines[0].split()[1] == "0"
    assert " Hz " in frame_lines[2] and "lost 0" in frame_lines[2]
    assert out.count("  quad  ") == 3 and out.count("  pendulum  ") == 3
    assert "pos_m (+0.1000, -0.2000, +0.8000)" in out
    assert out.splitlines()[-1].startswith("3 frames shown; received 3  decoded 3")


def test_emit_streams_to_a_receiver():
    with ViconReceiver("127.0.0.1:0") as rx:
        proc = subprocess.run(
            [sys.executable, "-m", "motion_capture.cli", "emit", "--dest",
             f"127.0.0.1:{rx.address[1]}", "--count", "20", "--rate", "400", "--noise", "paper",
             "--vehicle-object", "cf1"],
            capture_output=True, text=True, timeout=TIMEOUT_S,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.startswith("20 frames, 20 sent")
        last = None
        for _ in range(100):
            got = rx.poll()
            last = got or last
            if rx.counters.decoded == 20:
                break
            select.select([rx], [], [], 0.1)
        c = rx.counters
        assert (c.decoded, c.lost, c.malformed) == (20, 0, 0)
        assert set(last.frame.objects) == {"cf1", "pendulum"}
        z = last.frame.objects["pendulum"].pos_m[2] - last.frame.objects["cf1"].pos_m[2]
        assert z == pytest.approx(0.07 + math.sqrt(0.39**2 - 0.02**2), abs=0.02)


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["sniff"],
        ["listen", "--bogus"],
        ["listen", "--count", "0"],
        ["listen", "--count", "many"],
        ["listen", "--bind", "nonsense"],
        ["listen", "--bind", "::1:51001"],
        ["listen", "--bind", "127.0.0.1:70000"],
        ["listen", "--source", "not-an-ip"],
        ["listen", "--host", "10.0.0.2"],
        ["listen", "--system", "mock", "--source", "127.0.0.1"],
        ["listen", "--system", "mock", "--option", "no-equals-sign"],
        ["listen", "--system", "no-such-system"],
        ["emit", "--drop", "2"],
        ["emit", "--rate", "0"],
        ["emit", "--dest", "[::1]:5", "--bind", "127.0.0.1:0"],
    ],
)
def test_bad_flags_are_one_line_and_exit_2(argv, capsys):
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("flypend-mocap: error: ")


def test_emit_says_when_it_defaults_to_the_station_s_port_or_the_port_is_taken(capsys):
    assert main(["emit", "--count", "1", "--rate", "1000"]) == 0
    err = capsys.readouterr().err
    # (or, when something on this machine listens there, that it is in use)
    assert "warning: no --dest, sending to 127.0.0.1:51001" in err or (
        "warning: 127.0.0.1:51001 is in use" in err
    )
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as station:
        station.bind(("127.0.0.1", 0))
        dest = f"127.0.0.1:{station.getsockname()[1]}"
        assert main(["emit", "--count", "1", "--rate", "1000", "--dest", dest]) == 0
    err = capsys.readouterr().err
    assert f"warning: {dest} is in use by a listener" in err


def test_a_port_in_use_is_one_line_and_exit_2(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        assert main(["listen", "--bind", f"127.0.0.1:{busy.getsockname()[1]}"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "cannot listen on" in err[0]
