"""SET_ATTITUDE_TARGET packed by `gcs.mavlink.attitude_target` against pymavlink's own pack
and parser."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from test_link_fake_vehicle import FakeVehicle, attitude_command, fly

from gcs.mavlink.attitude_target import pack_attitude_target
from gcs.station.link import MavLink

RNG = np.random.default_rng(82)


class _Sink:
    def write(self, data: bytes) -> None:
        pass


def _pymavlink_frame(seq, src, time_ms, ts, tc, mask, q, thrust) -> bytes:
    mav = mavlink2.MAVLink(_Sink(), srcSystem=src[0], srcComponent=src[1])
    mav.seq = seq
    msg = mavlink2.MAVLink_set_attitude_target_message(
        time_ms, ts, tc, mask, list(q), 0.0, 0.0, 0.0, thrust
    )
    return msg.pack(mav)


def _random_case():
    q = RNG.normal(size=4)
    q /= np.linalg.norm(q)
    thrust = float(RNG.choice([0.0, 1.0, RNG.uniform(0.0, 1.0)]))
    mask = int(RNG.choice([0, 7, int(RNG.integers(0, 256))]))
    return (
        int(RNG.integers(0, 256)),
        (int(RNG.integers(1, 256)), int(RNG.integers(0, 256))),
        int(RNG.choice([0, int(RNG.integers(0, 2**32))])),
        int(RNG.choice([0, int(RNG.integers(1, 256))])),
        int(RNG.choice([0, int(RNG.integers(0, 256))])),
        mask,
        tuple(float(v) for v in q),
        thrust,
    )


def test_the_bytes_equal_pymavlinks_pack():
    for _ in range(2000):
        seq, src, time_ms, ts, tc, mask, q, thrust = _random_case()
        ours = pack_attitude_target(seq, *src, time_ms, ts, tc, mask, q, thrust)
        assert ours == _pymavlink_frame(seq, src, time_ms, ts, tc, mask, q, thrust)


def test_trailing_zero_bytes_are_trimmed_like_pymavlink():
    # mask, ids and thrust zero: the payload ends in zeros that MAVLink 2 drops
    args = (0, 255, 190, 1234, 0, 0, 0, (1.0, 0.0, 0.0, 0.0), 0.0)
    frame = pack_attitude_target(*args)
    assert frame == _pymavlink_frame(0, (255, 190), 1234, 0, 0, 0, (1.0, 0.0, 0.0, 0.0), 0.0)
    assert frame[1] < mavlink2.MAVLink_set_attitude_target_message.unpacker.size


def test_pymavlinks_parser_reads_the_fields():
    parser = mavlink2.MAVLink(_Sink())
    for _ in range(200):
        seq, src, time_ms, ts, tc, mask, q, thrust = _random_case()
        (msg,) = parser.parse_buffer(
            pack_attitude_target(seq, *src, time_ms, ts, tc, mask, q, thrust)
        )
        assert msg.get_type() == "SET_ATTITUDE_TARGET"
        assert (msg.get_seq(), msg.get_srcSystem(), msg.get_srcComponent()) == (seq, *src)
        assert (msg.time_boot_ms, msg.target_system, msg.target_component) == (time_ms, ts, tc)
        assert msg.type_mask == mask
        assert msg.q == pytest.approx(q, abs=1e-7)
        assert msg.thrust == pytest.approx(thrust, abs=1e-7)
    assert parser.total_receive_errors == 0


def test_set_points_and_pymavlinks_messages_share_one_sequence():
    """The vehicle sees consecutive sequence numbers across both send paths."""
    vehicle = FakeVehicle("udpin:127.0.0.1:0")
    link = MavLink(f"udpout:127.0.0.1:{vehicle.port}")
    try:
        t = fly(link, vehicle, 0.0, 1.0, until=lambda t: link.vehicle is not None)
        vehicle.received.clear()
        for i in range(300):  # wraps the 8-bit sequence
            if i % 7 == 0:  # ODOMETRY goes through pymavlink's own send
                assert link.send_odometry((0.1, 0.2, 0.8), (1.0, 0.0, 0.0, 0.0))
            assert link.send_attitude_target(attitude_command(roll=0.01 * i))
            if i % 50 == 49:  # let the vehicle read before its socket buffer fills
                t = fly(link, vehicle, t, 0.02)
        t = fly(link, vehicle, t, 0.2)
        seqs = [r.msg.get_seq() for r in vehicle.received if r.msg.get_srcSystem() == 255]
        assert len(seqs) == 300 + math.ceil(300 / 7)
        assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(seqs))
        assert len(vehicle.of_type("ODOMETRY")) == math.ceil(300 / 7)
        setpoints = vehicle.of_type("SET_ATTITUDE_TARGET")
        assert len(setpoints) == 300 and link.counters.setpoints_sent == 300
    finally:
        link.close()
        vehicle.close()
