"""MAVLink 2 signing: with a key, unsigned and wrongly signed (or replayed) set-points
and commands are rejected, counted and never applied; signed ones are accepted."""

from __future__ import annotations

import pytest
from test_sim_harness import MAV_RESULT_ACCEPTED, engage_offboard, mavlink, start_sim

from gcs.mavlink.signing_key import SigningKeyError, parse_signing_key

# Each test here runs flypend-sim in real time over loopback sockets.
pytestmark = pytest.mark.realtime

KEY = bytes(range(32))
WRONG_KEY = bytes(range(1, 33))
N_SETPOINTS = 40
COMMANDS = [(176, (1, 6)), (400, (1,)), (400, (0, 21196)), (mavlink.MAV_CMD_NAV_TAKEOFF, ())]


def _attack(client, stream_fn) -> None:
    """What an intruder sends: set-points and commands (OFFBOARD, arm, disarm...)."""
    for _ in range(N_SETPOINTS):
        client.send_setpoint(thrust=0.9)
        client.pump(0.005, every=stream_fn)
    for command, params in COMMANDS:
        ack = client.command(command, *params, timeout_s=0.3, every=stream_fn)
        assert ack is None  # never answered: the command was dropped


def test_unsigned_and_wrong_key_rejected_signed_accepted(tmp_path):
    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex() + "\n")
    sim = start_sim(
        "--signing-key",
        f"@{key_file}",
        "--latency",
        "ideal",
        n_clients=3,
        signing_keys=[KEY, None, WRONG_KEY],
    )
    signed, unsigned, wrong = sim.clients
    try:
        assert "signing=on" in sim.ready_line and KEY.hex() not in sim.ready_line
        stream = signed.streamer(50.0, thrust=0.6)
        # The intruders act before the vehicle is engaged: nothing they send may engage it.
        _attack(unsigned, stream)
        _attack(wrong, stream)
        hb = signed.wait_for("HEARTBEAT", 2.0, every=stream)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # A replayed signed packet (same signature timestamp twice) is rejected too.
        msg = signed.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.6)
        buf = msg.pack(signed.mav)
        signed.conn.write(buf)
        signed.conn.write(buf)
        stream.state["sent"] += 1  # the first copy is a genuine set-point
        engage_offboard(signed, stream)
        hb = signed.wait_for("HEARTBEAT", 2.0, every=stream)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert signed.command(400, 0, 21196, every=stream).result == MAV_RESULT_ACCEPTED
        # The vehicle signs what it sends: the wrong-key client cannot read any of it.
        wrong.pump(0.5)
        assert wrong.counts["HEARTBEAT"] == 0
        assert unsigned.wait_for("HEARTBEAT", 2.0) is not None  # no key: not checked
        signed.pump(0.2)
        sent_signed = stream.state["sent"]
    finally:
        summary = sim.stop_and_summary()
    n_commands = len(COMMANDS)
    assert summary["rejected_unsigned"] == N_SETPOINTS + n_commands
    assert summary["rejected_bad_signature"] == N_SETPOINTS + n_commands + 1  # + the replay
    assert summary["signing_rejected_setpoints"] == 2 * N_SETPOINTS + 1
    assert summary["signing_rejected_commands"] == 2 * n_commands
    # every signed set-point accepted, not one of the others
    assert summary["setpoints_accepted"] == sent_signed
    assert summary["commands"] == 3  # only the signed client's OFFBOARD, arm, disarm


def test_signing_key_forms():
    assert parse_signing_key(KEY.hex()) == KEY
    assert parse_signing_key(KEY.hex().upper()) == KEY
    for bad in ("", "abc", KEY.hex()[:-1], KEY.hex() + "00", "zz" * 32, "@/no/such/file"):
        with pytest.raises(SigningKeyError):
            parse_signing_key(bad)


def test_signing_key_file_raw_bytes(tmp_path):
    raw = tmp_path / "key.bin"
    raw.write_bytes(KEY)
    assert parse_signing_key(f"@{raw}") == KEY
    short = tmp_path / "short.bin"
    short.write_bytes(KEY[:16])
    with pytest.raises(SigningKeyError):
        parse_signing_key(f"@{short}")
