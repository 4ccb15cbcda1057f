"""`flypend-sim`'s MAVLink side against other senders and junk: what it binds, whom it
obeys, and how fast it answers after a burst of garbage."""

from __future__ import annotations

import os
import random
import socket
import subprocess
import sys
import time

import psutil
import pytest
from test_sim_harness import Client, free_udp_port, start_sim

from gcs.station.sim_launcher import sim_command
from gcs.station.sim_launcher import start_sim as launch_sim
from vehicle_sim.sim_options import SimOptions

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink2

# Each test here runs flypend-sim in real time over loopback sockets.
pytestmark = pytest.mark.realtime

MAV_CMD_REQUEST_MESSAGE = 512
# A COMMAND_LONG sent after 5,000 garbage datagrams is answered within this (s), the
# command resent every RESEND_S as a station does. Measured: 0.07-0.35 s on the first send.
ANSWER_AFTER_BURST_S = 1.5
RESEND_S = 0.5


def _frame(msg, sysid=255, compid=190) -> bytes:
    return bytes(msg.pack(mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)))


def _param_set(name: bytes, value: float, sysid: int) -> bytes:
    msg = mavlink2.MAVLink_param_set_message(1, 1, name, value, mavlink2.MAV_PARAM_TYPE_REAL32)
    return _frame(msg, sysid=sysid)


def _sim_address(client: Client) -> tuple[str, int]:
    return next(iter(client.conn.clients))


def _wind_x(client: Client) -> float:
    client.mav.param_request_read_send(1, 1, b"SIM_WIND_X", -1)
    msg = client.wait_for(
        "PARAM_VALUE",
        timeout_s=5.0,
        pred=lambda m: m.param_id.rstrip("\x00") == "SIM_WIND_X",
    )
    assert msg is not None, "no PARAM_VALUE for SIM_WIND_X"
    return msg.param_value


def test_the_sim_launchers_simulator_binds_loopback_only():
    """What `flypend-gcs --sim` starts: every socket of the child on 127.0.0.1."""
    with (
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as link,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as mocap,
    ):
        link.bind(("127.0.0.1", 0))
        mocap.bind(("127.0.0.1", 0))
        cmd = sim_command(mavlink_port=link.getsockname()[1], mocap_port=mocap.getsockname()[1])
        sim = launch_sim(cmd, None)
        try:
            assert "station_sysid=255" in sim.ready_line  # it obeys the station's id only
            link.settimeout(10.0)
            link.recvfrom(4096)  # the vehicle speaks: its sockets are all open now
            conns = psutil.Process(sim.proc.pid).net_connections(kind="inet")
            udp = [c for c in conns if c.type == socket.SOCK_DGRAM]
            assert len(udp) == 2, conns  # the MAVLink link and the mocap stream
            assert all(c.laddr.ip == "127.0.0.1" for c in conns), conns
            # The MAVLink socket is connected to the station's: the kernel delivers
            # nothing else to it.
            assert any(c.raddr and c.raddr.port == link.getsockname()[1] for c in udp), udp
            listening = subprocess.run(
                ["ss", "-H", "-lunp"], capture_output=True, text=True, timeout=10
            ).stdout
            mine = [line for line in listening.splitlines() if f"pid={sim.proc.pid}," in line]
            assert all("127.0.0.1:" in line for line in mine), mine
        finally:
            assert sim.stop() == 0


def test_parameters_are_taken_only_from_the_station():
    """PARAM_SET SIM_WIND_X: from another address (never delivered) and from the
    station's address with another sysid (ignored, counted), then from the station."""
    sim = start_sim("--station-sysid", "255", mocap=False)
    client = sim.clients[0]
    try:
        address = _sim_address(client)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
            stranger.bind(("127.0.0.1", 0))
            for _ in range(5):
                stranger.sendto(_param_set(b"SIM_WIND_X", 5.0, sysid=255), address)
        for _ in range(5):
            client.conn.write(_param_set(b"SIM_WIND_X", 6.0, sysid=42))
        client.pump(0.5)
        assert _wind_x(client) == 0.0
        client.conn.write(_param_set(b"SIM_WIND_X", 2.5, sysid=255))
        client.pump(0.3)
        assert _wind_x(client) == 2.5
    finally:
        summary = sim.stop_and_summary()
    assert summary["not_from_station"] == 5
    assert summary["other_senders"] == 0  # the stranger's datagrams never reached it


def test_a_listening_link_answers_only_its_first_station():
    port = free_udp_port()
    sim = start_sim(n_clients=0, mocap=False, extra_mavlink=[f"udpin:127.0.0.1:{port}"])
    try:
        with (
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as station,
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger,
        ):
            station.bind(("127.0.0.1", 0))
            stranger.bind(("127.0.0.1", 0))
            hb = _frame(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            station.sendto(hb, ("127.0.0.1", port))
            station.settimeout(5.0)
            station.recvfrom(4096)  # telemetry comes to the station
            stranger.sendto(_param_set(b"SIM_WIND_X", 4.0, sysid=255), ("127.0.0.1", port))
            stranger.settimeout(1.0)
            with pytest.raises(TimeoutError):
                stranger.recvfrom(4096)  # no PARAM_VALUE, no telemetry to the stranger
    finally:
        summary = sim.stop_and_summary()
    assert summary["other_senders"] == 1


def _garbage(rng: random.Random, hb: bytes) -> list[bytes]:
    out = []
    for i in range(5000):
        kind = i % 4
        if kind == 0:
            out.append(rng.randbytes(rng.randint(1, 300)))
        elif kind == 1:
            out.append(b"\xfd\xff")
        elif kind == 2:
            out.append(hb[: rng.randint(1, len(hb) - 1)])
        else:
            flipped = bytearray(hb)
            flipped[rng.randrange(len(flipped))] ^= 1 << rng.randrange(8)
            out.append(bytes(flipped))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_command_is_answered_soon_after_a_burst_of_5000_garbage_datagrams(seed):
    sim = start_sim(mocap=False)
    client = sim.clients[0]
    try:
        hb = _frame(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        for datagram in _garbage(random.Random(seed), hb):
            client.conn.write(datagram)  # from the station's own address: read, not filtered
        t_end = time.monotonic()
        state = {"next": t_end}

        def resend() -> None:
            if time.monotonic() >= state["next"]:
                client.mav.command_long_send(1, 1, MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0)
                state["next"] += RESEND_S

        ack = client.wait_for(
            "COMMAND_ACK",
            timeout_s=10.0,
            pred=lambda m: m.command == MAV_CMD_REQUEST_MESSAGE,
            every=resend,
        )
        answer_s = time.monotonic() - t_end
        assert ack is not None
        assert answer_s < ANSWER_AFTER_BURST_S, answer_s
    finally:
        summary = sim.stop_and_summary()
    assert summary["bad_data"] >= 1250 and summary["truncated"] >= 2500


def test_a_port_out_of_range_is_one_line_before_ready():
    proc = subprocess.run(
        [sys.executable, "-m", "vehicle_sim.cli", "--mavlink", "udpout:127.0.0.1:99999"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "ready" not in proc.stdout
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "99999" in lines[0] and "65535" in lines[0], proc.stderr


def test_station_sysid_is_checked():
    with pytest.raises(ValueError, match="station_sysid must be an integer 1-255"):
        SimOptions(station_sysid=0)
