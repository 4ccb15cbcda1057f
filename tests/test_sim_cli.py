"""`flypend-sim` command line: flags, `--config`, one-line errors (exit 2), clean
shutdown on SIGINT and SIGTERM with a one-line summary."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest
from test_sim_harness import parse_summary, start_sim

from vehicle_sim.cli import main, options_from_args
from vehicle_sim.sim_options import DEFAULT_MAVLINK, DEFAULT_MOCAP_OUT

# Each test here runs flypend-sim in real time over loopback sockets.
pytestmark = pytest.mark.realtime


def test_defaults_are_the_issue_s():
    o = options_from_args([])
    assert o.mavlink == DEFAULT_MAVLINK == ("udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550")
    assert o.mocap_out == DEFAULT_MOCAP_OUT == "127.0.0.1:51001"
    assert (o.start, o.autopilot, o.latency.name, o.noise_mm, o.seed, o.speed) == (
        "hover",
        "px4",
        "paper",
        0.5,
        0,
        1.0,
    )
    assert o.latency.mocap_s == pytest.approx(0.010) and o.latency.link_s == pytest.approx(0.030)
    assert o.signing_key is None and o.knocks == ()
    assert o.max_catchup_ms == 1000.0


def test_flags_are_parsed():
    o = options_from_args(
        [
            "--mavlink",
            "udpout:127.0.0.1:1",
            "--mavlink",
            "tcp:127.0.0.1:2",
            "--mocap-out",
            "[::1]:5000",
            "--start",
            "ground",
            "--autopilot",
            "ardupilot",
            "--latency",
            "20",
            "--noise-mm",
            "1.0",
            "--seed",
            "7",
            "--knock",
            "3:0.02:z",
            "--knock",
            "1:-0.01",
            "--signing-key",
            "ab" * 32,
            "--speed",
            "2",
            "--max-catchup-ms",
            "5",
        ]
    )
    assert o.mavlink == ("udpout:127.0.0.1:1", "tcp:127.0.0.1:2")
    assert o.mocap_out == "[::1]:5000"
    assert o.latency.mocap_s == pytest.approx(0.005) and o.latency.link_s == pytest.approx(0.015)
    assert o.noise.pos_sigma_m == pytest.approx(0.001)
    assert [(k.t_s, k.impulse_Ns, k.axis_name) for k in o.knocks] == [
        (3.0, 0.02, "z"),
        (1.0, -0.01, "x"),
    ]
    assert o.signing_key == bytes([0xAB]) * 32
    assert (o.start, o.autopilot, o.seed, o.speed) == ("ground", "ardupilot", 7, 2.0)
    assert o.max_catchup_ms == 5.0
    assert options_from_args(["--mavlink", "off", "--mocap-out", "off"]).mavlink == ()


def test_config_file_sets_the_same_knobs_and_flags_win(tmp_path):
    cfg = tmp_path / "sim.toml"
    cfg.write_text(
        'mavlink = ["udpout:127.0.0.1:9"]\nstart = "ground"\nlatency = 60\n'
        'noise_mm = 0\nknock = ["2:0.01:y"]\nseed = 3\nspeed = 0.5\n'
    )
    o = options_from_args(["--config", str(cfg), "--seed", "4"])
    assert o.mavlink == ("udpout:127.0.0.1:9",)
    assert o.start == "ground" and o.latency.name == "60ms" and o.noise_mm == 0.0
    assert o.knocks[0].axis == (0.0, 1.0, 0.0) and o.speed == 0.5
    assert o.seed == 4  # the flag overrides the file


@pytest.mark.parametrize(
    "argv",
    [
        ["--speed", "abc"],
        ["--speed", "0"],
        ["--max-catchup-ms", "0"],
        ["--max-catchup-ms", "nan"],
        ["--latency", "fast"],
        ["--noise-mm", "-1"],
        ["--knock", "1"],
        ["--knock", "1:0.01:w"],
        ["--knock", "-1:0.01"],
        ["--signing-key", "zz"],
        ["--signing-key", "@/no/such/key"],
        ["--mocap-out", "nohostport"],
        ["--start", "air"],
        ["--autopilot", "inav"],
        ["--mavlink", "off", "--mavlink", "udpout:127.0.0.1:1"],
        ["--mavlink", "udpout:127.0.0.1:99999"],
        ["--mavlink", "udpout:127.0.0.1:0"],
        ["--mavlink", "udpin:127.0.0.1:http"],
        ["--mavlink", "tcp::5760"],
        ["--config", "/no/such/file.toml"],
        ["--bogus"],
    ],
)
def test_bad_flags_exit_2_with_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("flypend-sim: error: ")
    assert "Traceback" not in err


def test_config_unknown_key_or_bad_type_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('start = "hover"\nlatancy = 40\n')
    assert main(["--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'latancy'" in err and err.count("\n") == 1
    bad.write_text("speed = 'fast'\n")
    assert main(["--config", str(bad)]) == 2
    assert "speed" in capsys.readouterr().err
    bad.write_text("speed = [\n")
    assert main(["--config", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    bad.write_bytes(b"\x00\xff\xfe binary")
    assert main(["--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "not a TOML text file" in err and err.count("\n") == 1


def test_a_port_out_of_range_fails_before_the_ready_line(capsys):
    assert main(["--mavlink", "udpout:127.0.0.1:99999", "--mocap-out", "off"]) == 2
    captured = capsys.readouterr()
    assert "ready" not in captured.out
    assert captured.err == (
        "flypend-sim: error: --mavlink 'udpout:127.0.0.1:99999': port 99999 is not in 1..65535\n"
    )


def test_unopenable_endpoint_is_one_line_exit_2():
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "vehicle_sim.cli",
            "--mavlink",
            "udpin:999.1.1.1:5",
            "--mocap-out",
            "off",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("flypend-sim: error: cannot open endpoints")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_clean_shutdown_prints_one_summary_line(sig):
    sim = start_sim("--latency", "ideal")
    sim.clients[0].pump(0.5)
    rc, out, err = sim.stop(sig)
    assert rc == 0, err
    assert "Traceback" not in err
    assert sim.ready_line.startswith("flypend-sim ready: ")  # read by start_sim
    lines = out.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("flypend-sim stopped: ")
    summary = parse_summary(lines[0])
    for key in (
        "sim_s",
        "overruns",
        "max_lag_ms",
        "setpoints_rejected",
        "commands",
        "mocap_frames",
    ):
        assert key in summary
    assert summary["sim_s"] >= 0.4
    assert summary["mocap_frames"] >= 40
