"""The link against hostile or confused senders: fragments, floods, other systems, the port.

Each test is a loopback UDP exchange on a simulated clock (`fly`), with a second socket as
the other sender.
"""

from __future__ import annotations

import errno
import os
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs.mavlink import signing
from gcs.station.link import OTHER_SENDERS_BURST, OTHER_SENDERS_RATE_HZ, LinkError, MavLink
from gcs.station.link_identity import MAX_NOTICES, RELOCK_AFTER_S
from tests.test_link_fake_vehicle import FakeVehicle, fly
from vehicle_sim.mavlink_datagram import DatagramParser

MAV_CMD_COMPONENT_ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM


def _frame(msg, sysid=1, compid=1) -> bytes:
    return bytes(msg.pack(mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)))


def _heartbeat(sysid=1, compid=1, autopilot=mavlink2.MAV_AUTOPILOT_PX4, armed=False) -> bytes:
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    msg = mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_QUADROTOR, autopilot, base, 3 << 16, 3, 3
    )
    return _frame(msg, sysid, compid)


@pytest.fixture
def other():
    """A second sender on loopback (not the vehicle)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        yield s


@pytest.fixture
def station():
    link = MavLink("udpin:127.0.0.1:0")
    yield link
    link.close()


# --- the parser, datagram by datagram ---------------------------------------------------------


def test_a_fragment_does_not_swallow_the_next_datagram():
    parser = DatagramParser(mavlink2.MAVLink(None))
    hb = _heartbeat()
    first = parser.parse(b"\xfd\xff")
    assert first.truncated and first.messages == []
    second = parser.parse(hb)
    assert [m.get_type() for m in second.messages] == ["HEARTBEAT"]
    assert not second.truncated
    # pymavlink's own stream parser, fed the same two datagrams, waits for 269 bytes.
    stream = mavlink2.MAVLink(None)
    stream.robust_parsing = True
    assert stream.parse_buffer(b"\xfd\xff") is None
    assert stream.parse_buffer(hb) is None


def test_several_frames_in_one_datagram_and_a_truncated_tail():
    parser = DatagramParser(mavlink2.MAVLink(None))
    hb = _heartbeat()
    result = parser.parse(hb + hb + hb[:7])
    assert [m.get_type() for m in result.messages] == ["HEARTBEAT", "HEARTBEAT"]
    assert result.truncated


# --- the station's link ------------------------------------------------------------------------


@pytest.mark.parametrize("signed", [False, True])
def test_two_byte_fragments_at_30_per_s_do_not_make_the_station_deaf(other, signed):
    """The issue's attack: `\\xfd\\xff` at 30/s while the vehicle speaks at 1 Hz."""
    key = bytes(range(32)) if signed else None
    station = MavLink("udpin:127.0.0.1:0", signing_key=key)
    port = station.local_address[1]
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}", signing_key=key)
    if signed:
        vehicle.mav.signing.timestamp = signing.wall_timestamp_10us()
    try:

        def fragments(t):
            other.sendto(b"\xfd\xff", ("127.0.0.1", port))

        fly(station, vehicle, 0.0, 10.0, dt_s=1 / 30, each=fragments)
        assert station.vehicle is not None
        assert station.status.heartbeat_age_s(10.0) < 1.1
        assert not station.status.link_lost
        assert station.counters.truncated >= 200  # each fragment dropped, counted
        heartbeats = station.counters.received - station.counters.foreign
        assert heartbeats >= 10
        assert station.counters.signing_rejects == 0
    finally:
        station.close()
        vehicle.close()


def test_fragments_from_the_vehicles_own_address_are_dropped_one_by_one(station):
    """Even a fragment before every vehicle frame, from the same socket, loses nothing."""
    port = station.local_address[1]
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}")
    try:
        for i in range(20):
            vehicle._c.write(b"\xfd\xff")
            vehicle.heartbeat()
            station.poll(i * 0.1)
        assert station.counters.truncated == 20
        assert station.counters.received == 20
    finally:
        vehicle.close()


def test_junk_of_every_kind_is_counted_and_the_vehicle_still_heard(station, other):
    port = station.local_address[1]
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}")
    hb = _heartbeat(sysid=1)
    flipped = bytearray(hb)
    flipped[12] ^= 0x10  # a payload bit: the CRC fails
    long_len = bytearray(hb)
    long_len[1] = 200  # a length past the datagram's end: truncated
    junk = [os.urandom(40), bytes(flipped), hb[:9], bytes(long_len), b"\xfd"]
    try:
        fly(station, vehicle, 0.0, 0.1, until=lambda t: station.vehicle is not None)
        before = station.counters.bad_data, station.counters.truncated
        for i in range(50):
            for j in junk:
                vehicle._c.write(j)  # from the vehicle's address: parsed, not rate-limited
            vehicle.heartbeat()
            station.poll(0.1 + i * 0.1)
        c = station.counters
        assert c.bad_data - before[0] >= 100  # the random bytes and the flipped frames
        assert c.truncated - before[1] >= 150  # the cut frame, the long length, the lone 0xFD
        assert station.status.last_heartbeat_s == pytest.approx(0.1 + 49 * 0.1)
    finally:
        vehicle.close()


def test_a_flood_from_another_address_is_rate_limited(station, other):
    port = station.local_address[1]
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}")
    try:
        fly(station, vehicle, 0.0, 0.1, until=lambda t: station.vehicle is not None)
        sent = 0
        for i in range(50):  # 5 s of 200 datagrams per 0.1 s: 2,000/s
            for _ in range(200):
                other.sendto(os.urandom(30), ("127.0.0.1", port))
                sent += 1
            vehicle.pump(0.1 + i * 0.1)
            station.poll(0.1 + i * 0.1)
        for k in range(20):  # read what is still queued
            station.poll(5.2 + k * 0.1)
        c = station.counters
        assert c.other_senders == sent
        read = c.other_senders - c.other_senders_dropped
        # The station's clock ran 7.1 s from the lock: the rate's budget plus one burst.
        assert 0 < read <= OTHER_SENDERS_RATE_HZ * 7.1 + OTHER_SENDERS_BURST
        assert c.other_senders_dropped > 0
        assert c.bad_data + c.truncated >= read  # what was read was classified
        assert not station.status.link_lost
        assert station.status.heartbeat_age_s(5.0) < 1.1
    finally:
        vehicle.close()


def test_replies_go_to_the_vehicle_only_once_it_is_known(station, other):
    port = station.local_address[1]
    other.sendto(_heartbeat(sysid=9, autopilot=mavlink2.MAV_AUTOPILOT_INVALID), ("127.0.0.1", port))
    station.poll(0.0)
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}")
    try:
        fly(station, vehicle, 0.1, 0.1, until=lambda t: station.vehicle is not None)
        other.setblocking(False)
        while True:  # what the other sender got before the vehicle was known
            try:
                other.recvfrom(4096)
            except BlockingIOError:
                break
        station.arm()
        fly(station, vehicle, 0.2, 2.2)
        with pytest.raises(BlockingIOError):
            other.recvfrom(4096)
        assert vehicle.commands(MAV_CMD_COMPONENT_ARM_DISARM)
    finally:
        vehicle.close()


# --- identity ----------------------------------------------------------------------------------


def test_a_configured_sysid_ignores_a_vehicle_that_spoke_first(other):
    link = MavLink("udpin:127.0.0.1:0", vehicle_sysid=1)
    port = link.local_address[1]
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}")
    try:
        for _ in range(3):
            other.sendto(_heartbeat(sysid=42), ("127.0.0.1", port))
        link.poll(0.0)
        assert link.vehicle is None
        fly(link, vehicle, 0.0, 0.5, until=lambda t: link.vehicle is not None)
        assert link.vehicle is not None and link.vehicle.system_id == 1
        c = link.counters
        assert c.other_vehicle_heartbeats == 3 and c.other_systems == 1
        assert link.identity.other_vehicle_sysids == {42}
        assert any("sysid 42" in n.text and "vehicle_sysid 1" in n.text for n in link.notices)
    finally:
        link.close()
        vehicle.close()


def test_without_a_configured_sysid_a_second_vehicle_is_reported_not_followed(station, other):
    port = station.local_address[1]
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}")
    try:
        fly(station, vehicle, 0.0, 0.5, until=lambda t: station.vehicle is not None)
        other.sendto(_heartbeat(sysid=42), ("127.0.0.1", port))
        fly(station, vehicle, 0.5, 0.5)
        assert station.vehicle.system_id == 1
        assert station.counters.other_vehicle_heartbeats == 1
        assert [n.text for n in station.notices if "sysid 42" in n.text]
    finally:
        vehicle.close()


def test_a_forged_ack_from_another_address_does_not_complete_a_command(station, other):
    """Same sysid/compid as the vehicle, other address: dropped, the command stays open."""
    port = station.local_address[1]
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}", answer=lambda cmd, p, conf: None)
    try:
        fly(station, vehicle, 0.0, 0.5, until=lambda t: station.vehicle is not None)
        arm = station.arm()
        ack = mavlink2.MAVLink_command_ack_message(
            MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_RESULT_ACCEPTED, 0, 0, 255, 190
        )
        param = mavlink2.MAVLink_param_value_message(
            b"GUID_OPTIONS", 8.0, mavlink2.MAV_PARAM_TYPE_INT32, 1, 0
        )
        for frame in (_frame(ack), _frame(param), _heartbeat(armed=True)):
            other.sendto(frame, ("127.0.0.1", port))
        fly(station, vehicle, 0.5, 0.5)
        assert not arm.done
        assert "GUID_OPTIONS" not in station.params
        assert not station.status.armed
        assert station.counters.wrong_address == 3
        assert any("not its address" in n.text for n in station.notices)
    finally:
        vehicle.close()


def test_acks_and_params_of_another_component_are_not_the_vehicles(station):
    port = station.local_address[1]
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}", answer=lambda cmd, p, conf: None)
    companion = mavlink2.MAVLink(vehicle._c, srcSystem=1, srcComponent=191)
    try:
        fly(station, vehicle, 0.0, 0.5, until=lambda t: station.vehicle is not None)
        arm = station.arm()
        companion.command_ack_send(
            MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_RESULT_ACCEPTED, 0, 0, 255, 190
        )
        fly(station, vehicle, 0.5, 0.2)
        assert not arm.done and station.counters.other_components == 1
    finally:
        vehicle.close()


def test_the_vehicle_is_followed_to_a_new_address_only_disarmed_and_silent(station):
    port = station.local_address[1]
    first = FakeVehicle(f"udpout:127.0.0.1:{port}")
    fly(station, first, 0.0, 0.5, until=lambda t: station.vehicle is not None)
    old_address = station.identity.address
    first.close()
    moved = FakeVehicle(f"udpout:127.0.0.1:{port}")  # the autopilot restarted, new port
    try:
        moved.heartbeat()
        station.poll(1.0)  # not silent long enough: refused
        assert station.identity.address == old_address
        moved.heartbeat()
        station.poll(RELOCK_AFTER_S + 0.5)
        assert station.identity.address != old_address
        assert station.counters.vehicle_relocks == 1
        assert station.counters.wrong_address == 1
        assert "following it" in station.notices[-1].text
    finally:
        moved.close()


def test_an_armed_vehicle_is_never_followed_to_a_new_address(station):
    port = station.local_address[1]
    first = FakeVehicle(f"udpout:127.0.0.1:{port}")
    first.armed = True
    fly(station, first, 0.0, 0.5, until=lambda t: station.vehicle is not None)
    assert station.status.armed
    old_address = station.identity.address
    first.close()
    moved = FakeVehicle(f"udpout:127.0.0.1:{port}")
    try:
        moved.heartbeat()
        station.poll(RELOCK_AFTER_S + 10.0)
        assert station.identity.address == old_address
        assert station.counters.vehicle_relocks == 0 and station.counters.wrong_address == 1
        assert station.status.link_lost
    finally:
        moved.close()


def test_with_signing_an_unsigned_heartbeat_never_selects_the_vehicle(other):
    key = bytes(range(32))
    link = MavLink("udpin:127.0.0.1:0", signing_key=key)
    port = link.local_address[1]
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}", signing_key=key, system_id=1)
    vehicle.mav.signing.timestamp = signing.wall_timestamp_10us()
    try:
        for _ in range(5):
            other.sendto(_heartbeat(sysid=42), ("127.0.0.1", port))
        link.poll(0.0)
        assert link.vehicle is None and link.counters.signing_rejects == 5
        fly(link, vehicle, 0.0, 0.5, until=lambda t: link.vehicle is not None)
        assert link.vehicle is not None and link.vehicle.system_id == 1
    finally:
        link.close()
        vehicle.close()


def test_vehicle_sysid_is_checked():
    with pytest.raises(ValueError, match="vehicle_sysid must be an integer 1-255"):
        MavLink("udpin:127.0.0.1:0", vehicle_sysid=0)


# --- the port ----------------------------------------------------------------------------------


@pytest.mark.parametrize("host", ["127.0.0.1", "0.0.0.0"])
@pytest.mark.parametrize("option", ["SO_REUSEADDR", "SO_REUSEPORT", None])
def test_the_link_port_cannot_be_taken_while_the_station_runs(host, option):
    link = MavLink("udpin:127.0.0.1:0")
    try:
        port = link.local_address[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as thief:
            if option is not None:
                thief.setsockopt(socket.SOL_SOCKET, getattr(socket, option), 1)
            with pytest.raises(OSError) as err:
                thief.bind((host, port))
            assert err.value.errno == errno.EADDRINUSE
    finally:
        link.close()


def test_a_port_held_by_a_pymavlink_station_is_refused_not_shared():
    from pymavlink import mavutil

    first = mavutil.mavudp("127.0.0.1:0", input=True)  # SO_REUSEADDR, as pymavlink binds
    try:
        port = first.port.getsockname()[1]
        with pytest.raises(LinkError, match=f"UDP port {port} is already in use"):
            MavLink(f"udpin:127.0.0.1:{port}")
    finally:
        first.close()


def test_a_station_on_the_wildcard_address_keeps_its_port_too():
    link = MavLink("udpin:0.0.0.0:0")
    try:
        port = link.local_address[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as thief:
            thief.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            with pytest.raises(OSError):
                thief.bind(("127.0.0.1", port))
    finally:
        link.close()


# --- streams keep pymavlink's buffer -------------------------------------------------------------


def test_a_serial_frame_split_across_reads_is_still_parsed():
    master, slave = os.openpty()
    link = MavLink(f"{os.ttyname(slave)}:57600")
    try:
        hb = _heartbeat()
        os.write(master, hb[:5])
        link.poll(0.0)
        assert link.vehicle is None
        os.write(master, hb[5:])
        for i in range(50):
            link.poll(0.01 * (i + 1))
            if link.vehicle is not None:
                break
        assert link.vehicle is not None and link.counters.truncated == 0
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_many_other_systems_are_all_counted_and_the_first_ten_named(station, other):
    port = station.local_address[1]
    for sysid in range(100, 130):
        other.sendto(
            _heartbeat(sysid=sysid, autopilot=mavlink2.MAV_AUTOPILOT_INVALID), ("127.0.0.1", port)
        )
    station.poll(0.0)
    assert station.counters.other_systems == 30
    assert len(station.notices) == MAX_NOTICES
    assert station.notices[-1].text.endswith("(further ones are counted, not reported)")


def test_two_autopilots_and_no_configured_sysid_are_never_armed(station, other):
    """A forged heartbeat sent first would be taken for the vehicle: with two autopilots on
    the link and no vehicle_sysid, the engage sequence refuses to guess."""
    from gcs.station.engage import EngageSequence

    port = station.local_address[1]
    other.sendto(_heartbeat(sysid=42), ("127.0.0.1", port))  # the forger speaks first
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}")
    try:
        seq = EngageSequence(station)

        def each(t):
            if int(t * 10) % 5 == 0:
                other.sendto(_heartbeat(sysid=42), ("127.0.0.1", port))
            seq.step(t)

        fly(station, vehicle, 0.0, 3.0, each=each, until=lambda t: seq.done)
        assert seq.failed, seq.history
        assert "more than one autopilot on the link" in seq.reason
        assert "vehicle_sysid" in seq.reason
        assert not vehicle.armed and not vehicle.commands(MAV_CMD_COMPONENT_ARM_DISARM)
    finally:
        vehicle.close()


def _unknown_frame(sysid: int, msgid: int = 0x2A1F00) -> bytes:
    """A MAVLink 2 frame of an id no dialect of ours has (its CRC cannot be checked)."""
    payload = bytes(range(8))
    header = bytes([0xFD, len(payload), 0, 0, 0, sysid, 1]) + msgid.to_bytes(3, "little")
    return header + payload + b"\x00\x00"


def test_the_vehicles_own_dialect_extras_are_normal_traffic_anyone_elses_are_not(station):
    from gcs.station.run_health import anomalies, counters_of

    port = station.local_address[1]
    vehicle = FakeVehicle(f"udpout:127.0.0.1:{port}")
    try:
        fly(station, vehicle, 0.0, 0.1, until=lambda t: station.vehicle is not None)
        for i in range(5):
            vehicle._c.write(_unknown_frame(sysid=1))
            vehicle._c.write(_unknown_frame(sysid=7))
            station.poll(0.2 + i * 0.1)
        c = station.counters
        assert (c.vehicle_dialect_extras, c.unknown) == (5, 5)
        found = anomalies(counters_of(c))
        assert "unknown" in found and "vehicle_dialect_extras" not in found
    finally:
        vehicle.close()
