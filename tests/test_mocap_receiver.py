"""Receiver counters, and emitter -> loopback -> receiver over IPv4 and IPv6."""

from __future__ import annotations

import math
import select
import socket
import struct
import time

import numpy as np
import pytest

from gcs.core import frames
from motion_capture.emitter import MocapSampler, MocapStream, ViconEmitter
from motion_capture.receiver import (
    MAX_LOST_STEP,
    RELOCK_AFTER_S,
    MocapSource,
    ReceivedFrame,
    StreamTracker,
    ViconReceiver,
)
from motion_capture.vicon_udp import ViconFrame, ViconObject, encode

RAW6 = struct.Struct("<6d")


def frame(n: int) -> bytes:
    return encode(ViconFrame(n, {"quad": ViconObject("quad", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0))}))


def wait_poll(rx: ViconReceiver, timeout_s: float = 2.0) -> ReceivedFrame | None:
    """Poll after waiting (bounded) for the socket to become readable."""
    select.select([rx], [], [], timeout_s)
    return rx.poll()


def moving_poses(k: int) -> dict:
    t = 0.01 * k
    q_b = frames.euler_to_quat(0.3 * math.sin(t), -0.2 * math.cos(0.7 * t), 0.5 * t)
    q_p = frames.euler_to_quat(0.1 * math.cos(t), 0.05, 0.0)
    return {
        "quad": (np.array([math.cos(t), math.sin(t), 0.8 + 0.1 * t]), q_b),
        "pendulum": (np.array([math.cos(t) + 0.02, math.sin(t) - 0.015, 1.26]), q_p),
    }


# --- The pure tracker --------------------------------------------------------------------


def test_gaps_restarts_duplicates_and_wraparound_are_counted():
    tracker = StreamTracker()
    numbers = [10, 11, 14, 14, 15, 3, 4, 2**32 - 2, 2**32 - 1, 0, 2]
    returned = [tracker.accept(frame(n), "127.0.0.1", float(i)) for i, n in enumerate(numbers)]
    c = tracker.counters
    assert c.received == c.decoded == len(numbers)
    assert c.duplicates == 1 and returned[3] is None
    # 15 -> 3 and 4 -> 2**32 - 2 (six back, modulo 2**32) are restarts
    assert c.restarts == 2
    # 11 -> 14: 2 lost; 2**32 - 1 -> 0 wraps without loss; 0 -> 2: 1 lost
    assert c.lost == 2 + 1
    assert [r.frame.frame_number for r in returned if r is not None] == [
        10, 11, 14, 15, 3, 4, 2**32 - 2, 2**32 - 1, 0, 2
    ]  # fmt: skip
    assert returned[-1].t_recv_s == float(len(numbers) - 1)


def test_random_frame_numbers_are_restarts_not_billions_of_losses():
    import random

    rnd = random.Random(3)
    tracker = StreamTracker()
    for i in range(2000):
        tracker.accept(frame(rnd.getrandbits(32)), "127.0.0.1", float(i))
    c = tracker.counters
    assert c.lost <= 10 * MAX_LOST_STEP  # a random step lands within the bound rarely
    assert c.restarts > 1900


def test_one_sender_is_the_stream_and_the_others_are_counted_foreign():
    tracker = StreamTracker(objects=("quad", "pendulum"))
    assert tracker.accept(frame(1), "10.0.0.5", 0.0, 40000) is not None
    assert tracker.sender == ("10.0.0.5", 40000)
    # The same names from another port, or another host: dropped and counted.
    assert tracker.accept(frame(2), "10.0.0.5", 0.01, 40001) is None
    assert tracker.accept(frame(3), "10.0.0.9", 0.02, 40000) is None
    assert tracker.accept(frame(2), "10.0.0.5", 0.03, 40000) is not None
    c = tracker.counters
    assert (c.decoded, c.foreign, c.lost) == (2, 2, 0)
    assert tracker.foreign_senders == [("10.0.0.5", 40001), ("10.0.0.9", 40000)]
    # The stream's sender silent for RELOCK_AFTER_S: the next sender of the objects takes over.
    late = 0.03 + RELOCK_AFTER_S + 0.01
    assert tracker.accept(frame(900), "10.0.0.9", late, 40000) is not None
    assert tracker.sender == ("10.0.0.9", 40000) and c.relocks == 1
    assert tracker.accept(frame(3), "10.0.0.5", late + 0.01, 40000) is None


def test_frames_without_the_objects_pass_before_the_lock_and_do_not_lock():
    other = encode(ViconFrame(1, {"cf1": ViconObject("cf1", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))}))
    tracker = StreamTracker(objects=("quad",))
    assert tracker.accept(other, "10.0.0.7", 0.0, 1) is not None
    assert tracker.sender is None
    assert tracker.accept(frame(5), "10.0.0.5", 0.01, 2) is not None
    assert tracker.accept(other, "10.0.0.7", 0.02, 1) is None  # locked now: foreign


def test_a_configured_sender_port_filters_before_the_lock():
    tracker = StreamTracker(source="127.0.0.1:5000")
    assert tracker.accept(frame(1), "127.0.0.1", 0.0, 5001) is None
    assert tracker.accept(frame(2), "127.0.0.1", 0.0, 5000) is not None
    assert tracker.counters.filtered == 1


def test_malformed_datagrams_are_counted_by_the_rule_they_break():
    good = frame(1)
    nan = bytearray(good)
    nan[5 + 3 + 24 : 5 + 3 + 32] = struct.pack("<d", math.nan)
    short_item = bytearray(good)
    short_item[6:8] = struct.pack("<H", 10)
    bad_name = bytearray(good)
    bad_name[8] = 0xFF
    tracker = StreamTracker()
    for data in (b"\x01", good[:40], bytes(nan), bytes(short_item), bytes(bad_name)):
        assert tracker.accept(data, "127.0.0.1", 0.0) is None
    c = tracker.counters
    kinds = (c.malformed_short, c.malformed_overrun, c.malformed_non_finite)
    assert kinds == (1, 1, 1)
    assert (c.malformed_item_size, c.malformed_name, c.malformed) == (1, 1, 5)


def test_malformed_between_valid_datagrams_is_counted_and_skipped():
    tracker = StreamTracker()
    got = [
        tracker.accept(d, "10.0.0.5", 0.0)
        for d in (frame(1), b"\x00\x01", frame(2)[:-1], frame(2), b"", frame(3))
    ]
    assert [g.frame.frame_number if g else None for g in got] == [1, None, None, 2, None, 3]
    c = tracker.counters
    assert (c.received, c.decoded, c.malformed, c.lost) == (6, 3, 3, 0)


def test_source_filter_is_by_address_and_knows_mapped_ipv4():
    tracker = StreamTracker(source="192.168.1.10")
    assert tracker.accept(frame(1), "192.168.1.10", 0.0) is not None
    assert tracker.accept(frame(2), "::ffff:192.168.1.10", 0.0) is not None
    assert tracker.accept(frame(3), "192.168.1.11", 0.0) is None
    assert tracker.accept(b"junk", "192.168.1.11", 0.0) is None
    c = tracker.counters
    assert (c.received, c.decoded, c.filtered, c.malformed) == (4, 2, 2, 0)
    v6 = StreamTracker(source="[fe80::1]")
    assert v6.accept(frame(1), "fe80:0:0::1", 0.0) is not None
    assert v6.accept(frame(2), "fe80::2", 0.0) is None


def test_bad_bind_and_source_are_value_errors():
    for bind in ("nonsense", "127.0.0.1:99999", "::1:5000", "[::1]5000", "127.0.0.1:port"):
        with pytest.raises(ValueError):
            ViconReceiver(bind)
    with pytest.raises(ValueError):
        ViconReceiver("127.0.0.1:0", source="not-an-ip")


# --- Over loopback sockets ---------------------------------------------------------------


def test_receiver_is_a_mocap_source_and_skips_malformed_between_valid():
    with ViconReceiver("127.0.0.1:0") as rx:
        assert isinstance(rx, MocapSource)
        assert rx.poll() is None
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for n in (1, 2, 3):
            tx.sendto(frame(n), rx.address)
        tx.sendto(b"\xff" * 40, rx.address)
        tx.close()
        newest = None
        for _ in range(50):
            if rx.counters.received == 4:
                break
            got = wait_poll(rx, 0.1)
            newest = got or newest
        assert newest is not None and newest.frame.frame_number == 3
        c = rx.counters
        assert (c.received, c.decoded, c.malformed) == (4, 3, 1)


def test_poll_returns_the_newest_of_a_burst():
    with ViconReceiver("127.0.0.1:0") as rx:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for n in range(10, 20):
            tx.sendto(frame(n), rx.address)
        tx.sendto(b"bad", rx.address)
        tx.close()
        # loopback delivers synchronously; one poll drains all eleven
        select.select([rx], [], [], 2.0)
        got = rx.poll()
        assert got is not None and got.frame.frame_number == 19
        assert (rx.counters.decoded, rx.counters.malformed) == (10, 1)
        assert rx.poll() is None


@pytest.mark.parametrize(
    ("bind", "dest_host"), [("127.0.0.1:0", "127.0.0.1"), ("[::1]:0", "[::1]")]
)
def test_emitter_to_receiver_is_exact_with_noise_off(bind, dest_host):
    with ViconReceiver(bind) as rx:
        dest = f"{dest_host}:{rx.address[1]}"
        with ViconEmitter(dest, MocapStream(rate_hz=100.0)) as tx:
            for k in range(200):
                poses = moving_poses(k)
                sent = tx.tick(lambda p=poses: p, now_s=0.01 * k)
                assert sent is not None and sent.frame_number == k
                got = wait_poll(rx)
                assert got is not None and got.frame.frame_number == k
                for name, obj in sent.objects.items():
                    back = got.frame.objects[name]
                    assert RAW6.pack(*back.trans_mm, *back.rot_rad) == RAW6.pack(
                        *obj.trans_mm, *obj.rot_rad
                    )
                    pos, q = poses[name]
                    assert back.pos_m == pytest.approx(pos, abs=1e-12)
                    assert abs(float(back.quat_wxyz @ q)) == pytest.approx(1.0, abs=1e-12)
        c = rx.counters
        assert (c.received, c.decoded, c.lost, c.restarts, c.malformed) == (200, 200, 0, 0, 0)


def test_drops_and_occlusions_are_counted():
    sampler = MocapSampler(drop_prob=0.2, occlusion_prob=0.15, seed=5)
    seen_missing = 0
    sent_frames = []
    with (
        ViconReceiver("127.0.0.1:0") as rx,
        ViconEmitter(f"127.0.0.1:{rx.address[1]}", MocapStream(sampler)) as tx,
    ):
        for k in range(600):
            sent = tx.tick(lambda k=k: moving_poses(k), now_s=0.01 * k)
            sent_frames.append(sent)
            if sent is None:
                continue
            got = wait_poll(rx)
            assert got is not None and got.frame.frame_number == k
            assert set(got.frame.objects) == set(sent.objects)
            seen_missing += 2 - len(got.frame.objects)
        kept = [i for i, f in enumerate(sent_frames) if f is not None]
        expected_lost = (kept[-1] - kept[0] + 1) - len(kept)
        assert sampler.frames_dropped == sent_frames.count(None) > 60
        assert rx.counters.lost == expected_lost
        assert rx.counters.decoded == len(kept)
        assert seen_missing == sampler.objects_occluded > 60


def test_a_sender_from_another_address_is_filtered():
    with ViconReceiver("127.0.0.1:0", source="127.0.0.2") as rx:
        dest = f"127.0.0.1:{rx.address[1]}"
        with (
            ViconEmitter(dest, bind="127.0.0.2:0") as good,
            ViconEmitter(dest, bind="127.0.0.1:0") as bad,
        ):
            for k in range(20):
                bad.send_frame(ViconFrame(1000 + k, {}))
                good.send_frame(ViconFrame(k, {}))
                got = wait_poll(rx)
                assert got is not None and got.frame.frame_number == k
        c = rx.counters
        assert (c.received, c.decoded, c.filtered, c.lost, c.restarts) == (40, 20, 20, 0, 0)


def test_added_latency_follows_the_injected_clock():
    now = [0.0]
    with (
        ViconReceiver("127.0.0.1:0") as rx,
        ViconEmitter(
            f"127.0.0.1:{rx.address[1]}",
            MocapStream(rate_hz=100.0, latency_s=0.035),
            clock=lambda: now[0],
        ) as tx,
    ):
        arrivals = {}
        for step in range(1000):  # 1 kHz ticks for one second
            now[0] = step * 1e-3
            before = tx.sent
            tx.tick(lambda: moving_poses(0))
            if tx.sent > before:
                got = wait_poll(rx)
                arrivals[got.frame.frame_number] = now[0]
        assert len(arrivals) == 100 - 3  # the last 3.5 frames are still in flight
        for number, t_sent in arrivals.items():
            assert t_sent == pytest.approx(0.01 * number + 0.035, abs=1.01e-3)


def test_dual_stack_bind_accepts_ipv4_and_filters_by_its_mapped_address():
    with ViconReceiver("[::]:0", source="127.0.0.1") as rx:
        port = rx.address[1]
        with ViconEmitter(f"127.0.0.1:{port}") as v4, ViconEmitter(f"[::1]:{port}") as v6:
            v6.send_frame(ViconFrame(99, {}))
            v4.send_frame(ViconFrame(7, {}))
            got = None
            for _ in range(20):
                got = wait_poll(rx, 0.1) or got
                if rx.counters.received == 2:
                    break
        assert got is not None and got.frame.frame_number == 7
        assert (rx.counters.decoded, rx.counters.filtered) == (1, 1)


def test_a_stray_frame_number_cannot_displace_the_stream_s_frame_in_a_poll():
    """Genuine frame n+1 and then a forged frame with a random number in the same poll:
    the genuine one is handed on; a real restart is followed once the old numbering has
    been silent for RESYNC_S."""
    from motion_capture.receiver import RESYNC_S

    with ViconReceiver("127.0.0.1:0") as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        dest = rx.address[:2]
        tx.sendto(frame(100), dest)
        assert wait_poll(rx).frame.frame_number == 100
        for n in range(101, 111):
            tx.sendto(frame(n), dest)
            tx.sendto(frame(3_000_000_000 + n), dest)
            select.select([rx], [], [], 1.0)
            time.sleep(0.005)
            assert rx.poll().frame.frame_number == n
        assert rx.counters.superseded >= 10
        # The tracker restarts at 7: handed on (newest), and followed after RESYNC_S.
        tx.sendto(frame(7), dest)
        assert wait_poll(rx).frame.frame_number == 7
        time.sleep(RESYNC_S + 0.05)
        tx.sendto(frame(8), dest)
        assert wait_poll(rx).frame.frame_number == 8
        tx.sendto(frame(9), dest)
        tx.sendto(frame(3_000_000_200), dest)  # a stray number after the new numbering
        select.select([rx], [], [], 1.0)
        time.sleep(0.005)
        assert rx.poll().frame.frame_number == 9
