"""`--sim`'s launcher: the simulator's command line, and the signing key kept off it."""

from __future__ import annotations

import os
import stat
import sys

from gcs.station.sim_launcher import (
    SIM_MAX_CATCHUP_MS,
    SIM_READY_PREFIX,
    private_key_argument,
    sim_command,
    start_sim,
)
from vehicle_sim.cli import options_from_args

KEY_HEX = "a1" * 32


def test_a_hex_key_goes_through_a_private_file_that_is_gone_afterwards():
    with private_key_argument(KEY_HEX) as argument:
        assert argument.startswith("@") and KEY_HEX not in argument
        path = argument[1:]
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
        with open(path, encoding="ascii") as f:
            assert f.read() == KEY_HEX
    assert not os.path.exists(path)


def test_a_key_file_and_no_key_pass_through():
    with private_key_argument("@/etc/flypend/key") as argument:
        assert argument == "@/etc/flypend/key"
    with private_key_argument(None) as argument:
        assert argument is None


def test_the_child_reads_the_key_but_its_command_line_does_not_hold_it(tmp_path):
    # a stand-in for flypend-sim: reports whether the key is in its argv and in the file
    child = (
        "import sys\n"
        "arg = sys.argv[sys.argv.index('--signing-key') + 1]\n"
        "key = open(arg[1:]).read()\n"
        f"print({SIM_READY_PREFIX!r}, 'argv_has_key=%s' % ({KEY_HEX!r} in ' '.join(sys.argv)),"
        " 'file_key=%s' % key, flush=True)\n"
    )
    with private_key_argument(KEY_HEX) as argument:
        sim = start_sim([sys.executable, "-c", child, "--signing-key", argument], tmp_path / "log")
    try:
        assert "argv_has_key=False" in sim.ready_line
        assert f"file_key={KEY_HEX}" in sim.ready_line
        assert not os.path.exists(argument[1:])
    finally:
        sim.stop()


def test_the_simulator_slips_host_pauses_and_a_flag_can_say_otherwise():
    cmd = sim_command(mavlink_port=1, mocap_port=2)
    assert cmd[cmd.index("--max-catchup-ms") + 1] == f"{SIM_MAX_CATCHUP_MS:g}"
    extra = sim_command(mavlink_port=1, mocap_port=2, extra=["--max-catchup-ms", "1000"])
    assert options_from_args(extra[3:]).max_catchup_ms == 1000.0  # the last one wins
