"""100,000 corrupted datagrams: the decoder never raises anything but MalformedDatagram,
and the receiver's tracker counts every one as malformed (plain seeded loops, fast)."""

from __future__ import annotations

import random
import struct

from motion_capture.receiver import StreamTracker
from motion_capture.vicon_udp import MalformedDatagram, decode

N_DATAGRAMS = 100_000
OBJECT = struct.Struct("<BH24s6d")
NAN_PATTERNS = [
    b"\x00\x00\x00\x00\x00\x00\xf8\x7f",  # quiet NaN
    b"\x01\x00\x00\x00\x00\x00\xf0\x7f",  # signalling NaN
    b"\x00\x00\x00\x00\x00\x00\xf0\x7f",  # +inf
    b"\x00\x00\x00\x00\x00\x00\xf0\xff",  # -inf
]


def valid_datagram(rnd: random.Random) -> tuple[bytearray, list[int]]:
    """A random valid datagram (1-13 objects, optional padding) and its items' offsets."""
    n = rnd.randint(1, 13)
    parts = [struct.pack("<IB", rnd.getrandbits(32), n)]
    offsets, at = [], 5
    for k in range(n):
        name = f"obj{k}_{rnd.getrandbits(16):x}".encode()
        values = [rnd.uniform(-1e4, 1e4) for _ in range(6)]
        parts.append(OBJECT.pack(0, 72, name, *values))
        offsets.append(at)
        at += 75
    data = bytearray(b"".join(parts))
    if rnd.random() < 0.5:
        data += bytes(max(0, rnd.choice((256, 512, 1024)) - len(data)))
    return data, offsets


def corrupt(rnd: random.Random, data: bytearray, offsets: list[int]) -> bytes:
    """One mutation that makes the datagram malformed by the spec's rules."""
    content_end = offsets[-1] + 75
    kind = rnd.randrange(8)
    item = rnd.choice(offsets)
    if kind == 0:  # truncated inside the items
        return bytes(data[: rnd.randrange(content_end)])
    if kind == 1:  # short garbage
        return rnd.randbytes(rnd.randrange(5))
    if kind == 2:  # an item size running past the end
        remaining = len(data) - (item + 3)
        struct.pack_into("<H", data, item + 1, rnd.randint(remaining + 1, 65535))
    elif kind == 3:  # more items announced than present, no padding
        data = data[:content_end]
        data[4] = rnd.randint(len(offsets) + 1, 255)
    elif kind == 4:  # a NaN or infinite coordinate
        at = item + 27 + 8 * rnd.randrange(6)
        data[at : at + 8] = rnd.choice(NAN_PATTERNS)
    elif kind == 5:  # a name that is not valid text
        data[item + 3] = rnd.choice([0x00, 0x01, 0x1F, 0x7F, 0x80, 0xBF, 0xC0, 0xFF])
        if data[item + 3] >= 0x80:
            data[item + 4] = rnd.choice([0x00, 0x41, 0xFF])  # never a valid continuation
    elif kind == 6:  # an object item shorter than 72 bytes
        struct.pack_into("<H", data, item + 1, rnd.randrange(72))
    else:  # the same name twice
        if len(offsets) == 1:
            data = data[:content_end] + data[item : item + 75]
            data[4] = 2
        else:
            a, b = rnd.sample(offsets, 2)
            data[b + 3 : b + 27] = data[a + 3 : a + 27]
    return bytes(data)


def test_corrupted_datagrams_are_all_counted_as_malformed():
    rnd = random.Random(20261212)
    tracker = StreamTracker()
    for _ in range(N_DATAGRAMS):
        data, offsets = valid_datagram(rnd)
        bad = corrupt(rnd, data, offsets)
        try:
            decode(bad)
        except MalformedDatagram:
            pass
        else:
            raise AssertionError(f"accepted a corrupted datagram: {bad.hex()}")
        assert tracker.accept(bad, "127.0.0.1", 0.0) is None
    c = tracker.counters
    assert (c.received, c.malformed, c.decoded) == (N_DATAGRAMS, N_DATAGRAMS, 0)


def test_random_bytes_never_raise_anything_else():
    rnd = random.Random(7)
    tracker = StreamTracker()
    valid = 0
    for _ in range(N_DATAGRAMS):
        size = rnd.choice((rnd.randrange(8), rnd.randrange(80), rnd.randrange(1100)))
        data = rnd.randbytes(size)
        if rnd.random() < 0.5 and size >= 5:  # plausible headers: few items, object ids
            data = data[:4] + bytes([rnd.randint(1, 3)]) + b"\x00" + data[6:]
        try:
            decode(data)
            valid += 1
        except MalformedDatagram:
            pass
        tracker.accept(data, "127.0.0.1", 0.0)
    c = tracker.counters
    assert c.received == N_DATAGRAMS
    assert c.decoded == valid and c.malformed == N_DATAGRAMS - valid
    assert c.malformed > 0.9 * N_DATAGRAMS
