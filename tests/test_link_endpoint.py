"""Connection strings: every pymavlink kind opens, bad ones are a one-line LinkError."""

from __future__ import annotations

import os
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from test_link_fake_vehicle import FakeVehicle, fly

from gcs.station.link import DEFAULT_SERIAL_BAUD, Endpoint, LinkError, MavLink, parse_endpoint


@pytest.mark.parametrize(
    ("conn", "expected"),
    [
        ("udpin:0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udpout:127.0.0.1:14550", Endpoint("udpout", "127.0.0.1", 14550)),
        ("udp:127.0.0.1:14550", Endpoint("udp", "127.0.0.1", 14550)),
        ("tcp:localhost:5760", Endpoint("tcp", "localhost", 5760)),
        ("tcpin:0.0.0.0:5760", Endpoint("tcpin", "0.0.0.0", 5760)),
        ("udpbcast:192.168.1.255:14550", Endpoint("udpbcast", "192.168.1.255", 14550)),
        ("127.0.0.1:14550", Endpoint("udp", "127.0.0.1", 14550)),
    ],
)
def test_network_strings_parse(conn, expected):
    assert parse_endpoint(conn) == expected


def test_serial_strings_parse_with_either_separator():
    dev = "/dev/null"  # exists and is a character device, like a serial port
    assert parse_endpoint(f"{dev}:921600") == Endpoint("serial", device=dev, baud=921600)
    assert parse_endpoint(f"{dev},57600") == Endpoint("serial", device=dev, baud=57600)
    assert parse_endpoint(dev) == Endpoint("serial", device=dev, baud=DEFAULT_SERIAL_BAUD)
    assert parse_endpoint("COM3:57600") == Endpoint("serial", device="COM3", baud=57600)


@pytest.mark.parametrize(
    ("conn", "words"),
    [
        ("", "empty connection string"),
        ("bogus", "bad connection string"),
        ("serial:/dev/ttyUSB0", "bad connection string"),
        ("udpout:127.0.0.1", "expected udpout:HOST:PORT"),
        ("udpout:127.0.0.1:abc", "is not a number"),
        ("udpout:127.0.0.1:0", "port must be in 1..65535"),
        ("udpin:0.0.0.0:70000", "port must be in 0..65535"),
        ("udpin:[::1]:14540", "IPv4 only"),
        ("/dev/ttyDOESNOTEXIST:57600", "serial device /dev/ttyDOESNOTEXIST does not exist"),
        ("/dev/ttyDOESNOTEXIST,57600", "serial device /dev/ttyDOESNOTEXIST does not exist"),
        ("udpout:no-such-host.invalid:14550", "cannot open link"),
        ("udpin:203.0.113.7:14550", "cannot open link"),  # not an address of this machine
    ],
)
def test_bad_strings_are_one_line_link_errors(conn, words):
    with pytest.raises(LinkError) as err:
        MavLink(conn)
    message = str(err.value)
    assert words in message
    assert "\n" not in message


def test_udp_port_already_in_use_is_a_link_error():
    first = MavLink("udpin:127.0.0.1:0")
    try:
        port = first.local_address[1]
        with pytest.raises(LinkError, match=f"UDP port {port} is already in use"):
            MavLink(f"udpin:127.0.0.1:{port}")
    finally:
        first.close()


def test_a_regular_file_is_not_a_serial_device(tmp_path):
    path = tmp_path / "notaport"
    path.write_text("")
    with pytest.raises(LinkError, match="is not a serial device"):
        MavLink(f"{path}:57600")


def test_tcp_connection_refused_is_a_link_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed again: nothing listens there
    with pytest.raises(LinkError, match="cannot open link"):
        MavLink(f"tcp:127.0.0.1:{port}")


def test_serial_link_over_a_pty():
    """A pseudo-terminal stands in for a USB serial port; the 'vehicle' writes raw frames."""
    master, slave = os.openpty()
    device = os.ttyname(slave)
    link = MavLink(f"{device}:57600")
    try:
        autopilot = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 1, 3 << 16, 3, 3
        )
        os.write(master, hb.pack(autopilot))
        for i in range(50):
            link.poll(i * 0.01)
            if link.vehicle is not None:
                break
        assert link.vehicle is not None and link.vehicle.autopilot == "px4"
        parser = mavlink2.MAVLink(None)
        data = os.read(master, 4096)
        msgs = parser.parse_buffer(data) or []
        assert msgs and msgs[0].get_type() == "HEARTBEAT"
        assert (msgs[0].get_srcSystem(), msgs[0].get_srcComponent()) == (255, 190)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_tcp_client_link_to_a_listening_vehicle():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    vehicle = FakeVehicle(f"tcpin:127.0.0.1:{port}")
    link = MavLink(f"tcp:127.0.0.1:{port}")
    try:
        fly(link, vehicle, 0.0, 0.5, until=lambda t: link.vehicle is not None)
        assert link.vehicle is not None and link.vehicle.autopilot == "px4"
        arm = link.arm()
        fly(link, vehicle, 0.5, 0.5, until=lambda t: arm.done)
        assert arm.accepted
    finally:
        link.close()
        vehicle.close()


def test_tcp_peer_closing_is_counted_once_and_quiet(capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    vehicle = FakeVehicle(f"tcpin:127.0.0.1:{port}")
    link = MavLink(f"tcp:127.0.0.1:{port}")
    try:
        fly(link, vehicle, 0.0, 0.5, until=lambda t: link.vehicle is not None)
        vehicle.close()
        for i in range(20):
            link.poll(1.0 + i * 0.02)
        assert link.peer_closed and link.counters.link_closed == 1
        assert capsys.readouterr().out == ""
    finally:
        link.close()


def test_tcpin_link_accepts_a_connecting_vehicle():
    link = MavLink("tcpin:127.0.0.1:0")
    port = link.local_address[1]
    vehicle = FakeVehicle(f"tcp:127.0.0.1:{port}")
    try:
        assert not link.can_transmit
        fly(link, vehicle, 0.0, 0.5, until=lambda t: link.vehicle is not None)
        assert link.vehicle is not None and link.can_transmit
    finally:
        link.close()
        vehicle.close()


def test_udpin_listening_link_and_udpout_vehicle_like_the_simulator():
    link = MavLink("udpin:127.0.0.1:0")
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{link.local_address[1]}")
    try:
        fly(link, vehicle, 0.0, 0.2, until=lambda t: link.vehicle is not None)
        assert link.vehicle is not None
    finally:
        link.close()
        vehicle.close()


def test_malformed_bytes_are_counted_not_raised():
    link = MavLink("udpin:127.0.0.1:0")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"\x00\x01garbage", link.local_address)
            frame = bytearray(
                mavlink2.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(
                    mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
                )
            )
            frame[-1] ^= 0xFF  # break the CRC
            s.sendto(bytes(frame), link.local_address)
        link.poll(0.0)
        assert link.counters.bad_data == 2
        assert link.counters.received == 0 and link.vehicle is None
    finally:
        link.close()
