"""The link's tlog: every frame sent and received, read back by pymavlink's own reader."""

from __future__ import annotations

import itertools
import shutil
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil
from test_link_fake_vehicle import FakeVehicle, attitude_command, fly

from gcs.station.link import MavLink

KEY = bytes(range(32))


def read_tlog(path, key=None):
    log = mavutil.mavlink_connection(str(path))
    if key is not None:  # verify signatures while reading
        log.setup_signing(key, sign_outgoing=False, initial_timestamp=0)
    msgs = []
    while (m := log.recv_match()) is not None:
        msgs.append(m)
    return msgs


def exchange(tlog_path, signing_key=None):
    vehicle = FakeVehicle("udpin:127.0.0.1:0", signing_key=signing_key, telemetry=True)
    link = MavLink(f"udpout:127.0.0.1:{vehicle.port}", signing_key=signing_key, tlog_path=tlog_path)
    try:
        cmd = attitude_command()
        t = fly(link, vehicle, 0.0, 1.2, each=lambda t: link.send_attitude_target(cmd))
        arm = link.arm()
        fly(link, vehicle, t, 0.2, until=lambda t: arm.done)
        assert arm.accepted
    finally:
        link.close()
        vehicle.close()
    return link


@pytest.mark.parametrize("key", [None, KEY], ids=["unsigned", "signed"])
def test_tlog_holds_every_frame_and_pymavlink_reads_it(tmp_path, key):
    path = tmp_path / "run" / "flight.tlog"
    t_start = time.time()
    link = exchange(path, signing_key=key)
    msgs = read_tlog(path, key)
    assert not [m for m in msgs if m.get_type() == "BAD_DATA"]
    assert len(msgs) == link.counters.sent + link.counters.received
    ours = [m for m in msgs if (m.get_srcSystem(), m.get_srcComponent()) == (255, 190)]
    theirs = [m for m in msgs if (m.get_srcSystem(), m.get_srcComponent()) == (1, 1)]
    assert len(ours) == link.counters.sent and len(theirs) == link.counters.received
    sent_types = {m.get_type() for m in ours}
    assert {"HEARTBEAT", "SET_ATTITUDE_TARGET", "COMMAND_LONG"} <= sent_types
    received_types = {m.get_type() for m in theirs}
    assert {"HEARTBEAT", "COMMAND_ACK", "ATTITUDE", "LOCAL_POSITION_NED"} <= received_types
    assert all(bool(m.get_header().incompat_flags & 1) == (key is not None) for m in ours)
    assert all(m.get_signed() == (key is not None) for m in msgs)  # signatures verified
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps)
    assert t_start - 1 <= stamps[0] and stamps[-1] <= time.time() + 1
    setpoint = next(m for m in ours if m.get_type() == "SET_ATTITUDE_TARGET")
    assert setpoint.type_mask == 7 and setpoint.thrust == pytest.approx(0.62, abs=1e-6)


def test_set_points_reach_the_tlog_in_order_without_a_poll(tmp_path):
    """Set-points are written to the tlog after the command path: before the next frame
    of any other kind, at the next poll, or at close, stamped when they were sent."""
    path = tmp_path / "flight.tlog"
    vehicle = FakeVehicle("udpin:127.0.0.1:0")
    link = MavLink(f"udpout:127.0.0.1:{vehicle.port}", tlog_path=path)
    try:
        fly(link, vehicle, 0.0, 1.0, until=lambda t: link.vehicle is not None)
        t_first = time.time()
        for i in range(30):
            assert link.send_attitude_target(attitude_command(roll=0.01 * i))
            if i in (9, 19):  # through pymavlink's own send, between two set-points
                assert link.send_odometry((0.1, 0.2, 0.8), (1.0, 0.0, 0.0, 0.0))
    finally:
        link.close()  # no poll since the last set-point
        vehicle.close()
    msgs = read_tlog(path)
    ours = [m for m in msgs if m.get_srcSystem() == 255 and m.get_type() != "HEARTBEAT"]
    tail = ours[-32:]
    kinds = [m.get_type() for m in tail]
    ten = ["SET_ATTITUDE_TARGET"] * 10
    assert kinds == [*ten, "ODOMETRY", *ten, "ODOMETRY", *ten]  # the last ten: at close
    seqs = [m.get_seq() for m in tail]
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps) and tail[0]._timestamp >= t_first - 1e-3
    assert len(msgs) == link.counters.sent + link.counters.received


def test_mavlogdump_reads_the_tlog(tmp_path):
    path = tmp_path / "flight.tlog"
    link = exchange(path)
    tool = shutil.which("mavlogdump.py")
    cmd = [tool] if tool else [sys.executable, "-m", "pymavlink.tools.mavlogdump"]
    out = subprocess.run(
        [*cmd, "--types", "COMMAND_ACK,COMMAND_LONG", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    lines = [line for line in out.splitlines() if line.strip()]
    assert sum("COMMAND_LONG" in line for line in lines) == 1
    assert sum("COMMAND_ACK" in line for line in lines) == 1
    assert "command : 400" in out and "result : 0" in out
    assert link.counters.sent > 0


def test_tlog_in_an_unwritable_place_is_a_link_error(tmp_path):
    from gcs.station.link import LinkError

    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(LinkError, match="cannot write tlog"):
        MavLink("udpin:127.0.0.1:0", tlog_path=blocker / "flight.tlog")
