"""The MAVLink fuzz campaign in CI: 20,000 malformed and hostile datagrams at the station's
link port during a real-time `--sim` hover flight with the pendulum (`benchmarks.mavlink_fuzz`
has the longer version). The flight stays balanced, exits 0, and every class is counted."""

from __future__ import annotations

import pytest

from benchmarks.mavlink_fuzz import CLASSES, PRE_HEARTBEATS, fly_fuzzed
from gcs.station.link import OTHER_SENDERS_BURST, OTHER_SENDERS_RATE_HZ

pytestmark = pytest.mark.realtime

COUNT = 20_000
DURATION_S = 15.0


def test_20000_malformed_datagrams_during_a_hover_flight(tmp_path):
    flight = fly_fuzzed(tmp_path / "runs", count=COUNT, duration_s=DURATION_S, seed=7)
    assert flight.exit_code == 0, (flight.failsafes, flight.events[-5:])
    assert flight.balanced and flight.mission_completed
    assert not flight.failsafes

    # Every datagram of every class was sent, and every one reached the link's counters.
    assert set(flight.sent) == set(CLASSES), flight.sent
    assert sum(flight.sent.values()) == COUNT
    c = flight.link
    assert flight.pre_heartbeats == PRE_HEARTBEATS
    assert c["other_senders"] == COUNT  # the fuzzer's address is not the vehicle's
    parsed = c["other_senders"] - c["other_senders_dropped"]
    # Parsed at the capped rate (to say who is there), the rest dropped unread.
    mission_s = DURATION_S + 6.0
    assert 0 < parsed <= OTHER_SENDERS_RATE_HZ * mission_s + OTHER_SENDERS_BURST
    # The heartbeats that came before the vehicle's were each counted, none selected it;
    # each class of what was parsed during the flight shows in its own counter.
    assert c["other_vehicle_heartbeats"] > PRE_HEARTBEATS
    assert c["bad_data"] > 0  # random bytes, flipped bits
    assert c["truncated"] > 0  # cut frames, 0xFD fragments
    assert c["foreign"] >= c["other_vehicle_heartbeats"]
    # System 42; random bytes may, rarely, form a valid frame of some other system.
    assert c["other_systems"] >= 1
    assert c["wrong_address"] > 0  # the vehicle's ids from the fuzzer's address: dropped
    assert c["vehicle_relocks"] == 0

    # The user is told.
    assert any("another vehicle on the link: sysid 42" in e for e in flight.events)
    assert any("not its address" in e for e in flight.events)
    # The simulator it flew bound loopback only.
    assert flight.sim_sockets and all(ip == "127.0.0.1" for ip, _ in flight.sim_sockets)
