"""MAVLink 2 signing: keyed peers talk, unsigned / wrongly signed / replayed packets are dropped."""

from __future__ import annotations

import os

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from test_link_fake_vehicle import FakeVehicle, fly

from gcs.mavlink import signing
from gcs.station.engage import EngageSequence
from gcs.station.link import MavLink, parse_signing_key

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM


def pair(link_key, vehicle_key, **link_kw):
    vehicle = FakeVehicle("udpin:127.0.0.1:0", signing_key=vehicle_key)
    link = MavLink(f"udpout:127.0.0.1:{vehicle.port}", signing_key=link_key, **link_kw)
    return link, vehicle


def test_signed_link_and_keyed_vehicle_engage():
    link, vehicle = pair(KEY, KEY)
    try:
        seq = EngageSequence(link)
        from test_link_fake_vehicle import attitude_command

        cmd = attitude_command()

        def each(t):
            link.send_attitude_target(cmd)
            seq.step(t)

        fly(link, vehicle, 0.0, 4.0, each=each, until=lambda t: seq.done)
        assert seq.engaged, seq.reason
        # The vehicle's parser checked every signature; nothing it received was rejected.
        assert not vehicle.bad
        assert vehicle.received and all(r.msg.get_signed() for r in vehicle.received)
        assert vehicle.mav.signing.goodsig_count == len(vehicle.received)
        assert link.counters.signing_rejects == 0
        assert link.counters.received > 0
    finally:
        link.close()
        vehicle.close()


def test_keyed_vehicle_rejects_what_an_unkeyed_or_wrongly_keyed_gcs_sends():
    for link_key in (None, OTHER_KEY):
        link, vehicle = pair(link_key, KEY)
        vehicle.mav.signing.allow_unsigned_callback = lambda mav, msg_id: False
        try:
            link.poll(0.0)
            link.arm()
            vehicle.pump(0.01)
            assert not vehicle.received
            assert len(vehicle.bad) == 2  # heartbeat and command, both "Invalid signature"
            assert all(b.reason == "Invalid signature" for b in vehicle.bad)
        finally:
            link.close()
            vehicle.close()


def test_link_with_key_drops_unsigned_and_wrongly_signed_vehicles():
    for vehicle_key in (None, OTHER_KEY):
        link, vehicle = pair(KEY, vehicle_key)
        try:
            fly(link, vehicle, 0.0, 1.5)
            assert link.vehicle is None
            assert link.counters.signing_rejects >= 2
            assert link.counters.received == 0 and link.counters.bad_data == 0
        finally:
            link.close()
            vehicle.close()


def test_unsigned_radio_status_is_the_only_exception():
    link, vehicle = pair(KEY, None)
    try:
        link.poll(0.0)
        vehicle.pump(0.0)  # unsigned heartbeat + EXTENDED_SYS_STATE: dropped
        vehicle.mav.radio_status_send(200, 190, 90, 5, 3, 0, 0)
        vehicle.mav.command_ack_send(ARM, 0, 0, 0, 255, 190)  # unsigned command traffic
        link.poll(0.02)
        assert "RADIO_STATUS" in link.messages and link.messages["RADIO_STATUS"].rssi == 200
        assert link.counters.received == 1
        assert link.counters.signing_rejects == 3
        assert link.vehicle is None
    finally:
        link.close()
        vehicle.close()


def test_replayed_signed_packet_is_rejected():
    link, vehicle = pair(KEY, KEY)
    try:
        captured = []
        vehicle.mav.send_callback = lambda msg: captured.append(bytes(msg.get_msgbuf()))
        vehicle.mav.send_callback_args, vehicle.mav.send_callback_kwargs = (), {}
        fly(link, vehicle, 0.0, 0.1)
        assert link.vehicle is not None
        heartbeat = next(b for b in captured if b[7] == 0)  # msg id 0 = HEARTBEAT
        received = link.counters.received
        vehicle._c.write(heartbeat)  # the same bytes again: an old timestamp
        link.poll(0.2)
        assert link.counters.received == received
        assert link.counters.signing_rejects == 1
    finally:
        link.close()
        vehicle.close()


def test_signing_timestamp_persists_and_increases(tmp_path):
    path = tmp_path / "signing.timestamp"
    future = signing.wall_timestamp_10us() + 10**9  # stored value ahead of the wall clock
    signing.save_timestamp(path, future)
    link, vehicle = pair(KEY, KEY, signing_timestamp_path=path)
    try:
        start = link._mav.signing.timestamp
        assert start > future
        fly(link, vehicle, 0.0, 0.5)
        sent_timestamps = []
        for r in vehicle.received:
            buf = r.msg.get_msgbuf()
            sent_timestamps.append(int.from_bytes(buf[-12:-6], "little"))
        assert sent_timestamps == sorted(set(sent_timestamps))
        assert sent_timestamps[0] >= start
    finally:
        link.close()
        vehicle.close()
    stored = signing.load_timestamp(path)
    assert stored >= sent_timestamps[-1]
    link2 = MavLink("udpin:127.0.0.1:0", signing_key=KEY, signing_timestamp_path=path)
    try:
        assert link2._mav.signing.timestamp > stored
    finally:
        link2.close()


def test_new_session_starts_at_the_wall_clock_without_a_stored_timestamp():
    link = MavLink("udpin:127.0.0.1:0", signing_key=KEY)
    try:
        assert abs(link._mav.signing.timestamp - signing.wall_timestamp_10us()) < 100_000
    finally:
        link.close()


# --- --signing-key parsing -----------------------------------------------------------------------


def test_parse_signing_key_hex_and_files(tmp_path):
    hex_key = KEY.hex()
    assert parse_signing_key(hex_key) == KEY
    assert parse_signing_key(hex_key.upper()) == KEY
    text_file = tmp_path / "key.hex"
    text_file.write_text(hex_key + "\n")
    assert parse_signing_key(f"@{text_file}") == KEY
    raw_file = tmp_path / "key.bin"
    raw_file.write_bytes(OTHER_KEY)
    assert parse_signing_key(f"@{raw_file}") == OTHER_KEY


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("abcd", "has 2 bytes"),
        ("zz" * 32, "not hexadecimal"),
        ("@/no/such/key/file", "cannot read signing key file"),
    ],
)
def test_parse_signing_key_errors_are_one_line(text, words):
    with pytest.raises(ValueError) as err:
        parse_signing_key(text)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_bad_key_length_rejected_by_the_link():
    with pytest.raises(ValueError, match="32 bytes"):
        MavLink("udpin:127.0.0.1:0", signing_key=b"short")


def test_binary_key_file_with_garbage_is_rejected(tmp_path):
    path = tmp_path / "key"
    path.write_bytes(os.urandom(7) + b"\xff")
    with pytest.raises(ValueError, match="neither 32 raw bytes nor 64 hex digits"):
        parse_signing_key(f"@{path}")
