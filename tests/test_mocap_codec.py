"""Vicon UDP object-stream codec (docs/conventions.md): layout, round trips, rejections."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.core import frames
from motion_capture.vicon_udp import (
    MalformedDatagram,
    ViconFrame,
    ViconObject,
    decode,
    encode,
    object_from_pose,
    quat_from_vicon_xyz,
)

RAW6 = struct.Struct("<6d")


def raw_bits(obj: ViconObject) -> bytes:
    return RAW6.pack(*obj.trans_mm, *obj.rot_rad)


def hand_object_item(
    name: bytes, values: tuple[float, ...], item_id: int = 0, size: int = 72
) -> bytes:
    """An item assembled field by field from the spec's table, independently of the codec."""
    body = name.ljust(24, b"\0") + b"".join(struct.pack("<d", v) for v in values)
    return bytes([item_id]) + size.to_bytes(2, "little") + body


names = st.text(
    alphabet=st.characters(
        whitelist_categories=("L", "M", "N", "P", "S"), whitelist_characters=" "
    ),
    min_size=1,
    max_size=23,
).filter(lambda s: s.isprintable() and len(s.encode("utf-8")) <= 23)
finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
six = st.tuples(finite, finite, finite, finite, finite, finite)


@settings(max_examples=300, deadline=None)
@given(
    frame_number=st.integers(0, 2**32 - 1),
    bodies=st.dictionaries(names, six, max_size=13),
    block=st.sampled_from([None, 256, 512, 1024]),
)
def test_round_trip_is_bit_exact(frame_number, bodies, block):
    objects = {n: ViconObject(n, v[:3], v[3:]) for n, v in bodies.items()}
    frame = ViconFrame(frame_number, objects)
    content = 5 + 75 * len(objects)
    if block is not None and content > block:
        with pytest.raises(ValueError):
            encode(frame, block)
        block = 1024
    data = encode(frame, block)
    assert len(data) == (content if block is None else block)
    back = decode(data)
    assert back.frame_number == frame_number
    assert list(back.objects) == list(objects)
    for name, obj in objects.items():
        assert raw_bits(back.objects[name]) == raw_bits(obj)
    assert encode(back, block) == data


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=1100))
def test_any_bytes_decode_or_raise_malformed(data):
    try:
        frame = decode(data)
    except MalformedDatagram:
        return
    assert isinstance(frame, ViconFrame) and 0 <= frame.frame_number < 2**32


@settings(max_examples=200, deadline=None)
@given(bodies=st.dictionaries(names, six, min_size=1, max_size=13), data=st.data())
def test_any_truncation_into_the_items_is_malformed(bodies, data):
    datagram = encode(ViconFrame(1, {n: ViconObject(n, v[:3], v[3:]) for n, v in bodies.items()}))
    cut = data.draw(st.integers(0, len(datagram) - 1))
    with pytest.raises(MalformedDatagram):
        decode(datagram[:cut])


def test_layout_matches_the_spec_table():
    a = (1.5, -2.25, 800.0, 0.1, -0.2, 0.3)
    b = (-10.0, 20.0, 1260.5, -1.0, 0.5, 3.0)
    frame = ViconFrame(
        0x01020304,
        {"quad": ViconObject("quad", a[:3], a[3:]), "pend": ViconObject("pend", b[:3], b[3:])},
    )
    expected = bytes([4, 3, 2, 1, 2]) + hand_object_item(b"quad", a) + hand_object_item(b"pend", b)
    assert encode(frame) == expected
    padded = encode(frame, 256)
    assert padded[: len(expected)] == expected and padded[len(expected) :] == bytes(
        256 - len(expected)
    )
    # object k starts at byte 5 + 75 k
    assert padded[5 + 75 + 3 : 5 + 75 + 7] == b"pend"


@pytest.mark.parametrize(("block", "fits"), [(256, 3), (512, 6), (1024, 13)])
def test_block_sizes_hold_3_6_13_objects(block, fits):
    def frame(n):
        return ViconFrame(
            1, {f"o{i}": ViconObject(f"o{i}", (i, 0.0, 0.0), (0.0, 0.0, 0.0)) for i in range(n)}
        )

    assert len(encode(frame(fits), block)) == block
    with pytest.raises(ValueError):
        encode(frame(fits + 1), block)


def test_zero_objects_is_a_valid_datagram():
    assert decode(encode(ViconFrame(42, {}), 256)) == ViconFrame(42, {})
    assert decode(bytes([9, 0, 0, 0, 0])).frame_number == 9


def test_long_names_are_cut_to_23_bytes_without_splitting_characters():
    long = "x" * 22 + "é" + "tail"
    back = decode(encode(ViconFrame(1, {long: ViconObject(long, (0, 0, 0), (0, 0, 0))})))
    assert list(back.objects) == ["x" * 22]


@pytest.mark.parametrize("names", [[""], ["tab\there"], ["a" * 23 + "1", "a" * 23 + "2"]])
def test_encode_refuses_names_the_decoder_would_reject(names):
    objects = {n: ViconObject(n, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for n in names}
    with pytest.raises(ValueError, match="name"):
        encode(ViconFrame(1, objects))


def test_units_are_converted_at_the_boundary():
    rng = np.random.default_rng(7)
    for _ in range(200):
        q = frames.quat_normalize(rng.normal(size=4))
        p = rng.uniform(-5, 5, size=3)
        obj = decode(encode(ViconFrame(1, {"b": object_from_pose("b", p, q)}))).objects["b"]
        assert obj.pos_m == pytest.approx(p, abs=1e-12)
        assert obj.quat_wxyz == pytest.approx(q, abs=1e-9)
        assert obj.rotation == pytest.approx(frames.quat_to_matrix(q), abs=1e-9)
        assert obj.trans_mm == pytest.approx(tuple(1000 * p), abs=1e-9)


def test_fast_quaternion_matches_the_matrix_path():
    rng = np.random.default_rng(11)
    for rx, ry, rz in rng.uniform(-math.pi, math.pi, size=(500, 3)):
        q = np.array(quat_from_vicon_xyz(rx, ry, rz))
        assert q[0] >= 0.0
        assert q == pytest.approx(
            frames.matrix_to_quat(frames.vicon_xyz_to_matrix(rx, ry, rz)), abs=1e-12
        )


# --- Truncated, oversized, unknown items (the spec's robust-receiver list) ---------------


def two_objects(pad: int | None = None) -> bytes:
    a = (100.0, 200.0, 800.0, 0.01, 0.02, 0.03)
    b = (110.0, 190.0, 1260.0, 0.1, 0.0, -0.2)
    return encode(
        ViconFrame(
            5,
            {
                "quad": ViconObject("quad", a[:3], a[3:]),
                "pendulum": ViconObject("pendulum", b[:3], b[3:]),
            },
        ),
        pad,
    )


def test_every_truncation_into_the_items_is_malformed():
    data = two_objects()
    for cut in range(len(data)):
        with pytest.raises(MalformedDatagram):
            decode(data[:cut])
    assert len(decode(data).objects) == 2


def test_padding_of_any_size_is_accepted():
    content = two_objects()
    for total in (len(content) + 1, 256, 1024, 4000, 65000):
        padded = content + bytes(total - len(content))
        assert decode(padded) == decode(content)
    assert decode(content + b"\xff" * 100) == decode(content)


def test_item_size_past_the_end_is_malformed():
    data = bytearray(two_objects(256))
    struct.pack_into("<H", data, 5 + 75 + 1, 256)  # second item claims more than is left
    with pytest.raises(MalformedDatagram):
        decode(bytes(data))


def test_longer_object_items_are_walked_by_their_size():
    a = (1.0, 2.0, 3.0, 0.1, 0.2, 0.3)
    b = (4.0, 5.0, 6.0, 0.4, 0.5, 0.6)
    data = (
        bytes([1, 0, 0, 0, 2])
        + hand_object_item(b"a", a, size=72 + 8)
        + b"EXTRAEXT"
        + hand_object_item(b"b", b)
    )
    frame = decode(data)
    assert frame.objects["a"].trans_mm == a[:3] and frame.objects["b"].rot_rad == b[3:]


def test_short_object_item_is_malformed():
    data = bytes([1, 0, 0, 0, 1]) + hand_object_item(b"a", (1, 2, 3, 4, 5, 6), size=48)
    with pytest.raises(MalformedDatagram):
        decode(data)


def test_unknown_items_are_skipped_and_counted():
    a = (1.0, 2.0, 3.0, 0.1, 0.2, 0.3)
    unknown = bytes([7]) + (10).to_bytes(2, "little") + bytes(range(10))
    empty_unknown = bytes([255, 0, 0])
    data = bytes([3, 0, 0, 0, 3]) + unknown + hand_object_item(b"quad", a) + empty_unknown
    frame = decode(data)
    assert list(frame.objects) == ["quad"] and frame.objects["quad"].rot_rad == a[3:]
    assert frame.unknown_items == 2


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", range(6))
def test_non_finite_numbers_are_malformed(bad, field):
    values = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]
    values[field] = bad
    with pytest.raises(MalformedDatagram):
        decode(bytes([1, 0, 0, 0, 1]) + hand_object_item(b"quad", tuple(values)))


@pytest.mark.parametrize(
    "name", [b"", b"\xff\xfequad", b"qu\x01ad", b"\xc3", b"tab\tname", b"\x00quad"]
)
def test_names_that_are_not_valid_text_are_malformed(name):
    with pytest.raises(MalformedDatagram):
        decode(bytes([1, 0, 0, 0, 1]) + hand_object_item(name, (1, 2, 3, 0, 0, 0)))


def test_bytes_after_the_name_terminator_are_ignored():
    item = hand_object_item(b"quad\0garbage", (1, 2, 3, 0, 0, 0))
    assert list(decode(bytes([1, 0, 0, 0, 1]) + item).objects) == ["quad"]


def test_a_name_twice_is_malformed():
    v = (1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
    with pytest.raises(MalformedDatagram):
        decode(bytes([1, 0, 0, 0, 2]) + hand_object_item(b"q", v) + hand_object_item(b"q", v))


def test_malformed_is_a_value_error():
    assert issubclass(MalformedDatagram, ValueError)


def test_names_are_checked_once_and_a_bad_name_stays_malformed():
    """Decoded names are cached by their raw 24 bytes (bounded); a cached valid name does
    not let a different, invalid field through, and the cache does not grow without end."""
    from motion_capture import vicon_udp

    v = (1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
    for k in range(3 * vicon_udp._MAX_CACHED_NAMES):
        name = f"body{k}".encode()
        assert list(decode(bytes([1, 0, 0, 0, 1]) + hand_object_item(name, v)).objects) == [
            name.decode()
        ]
        assert len(vicon_udp._NAMES) <= vicon_udp._MAX_CACHED_NAMES
    decode(bytes([1, 0, 0, 0, 1]) + hand_object_item(b"quad", v))
    with pytest.raises(MalformedDatagram):
        decode(bytes([1, 0, 0, 0, 1]) + hand_object_item(b"qu\x01ad", v))
    item = hand_object_item(b"quad\0garbage", v)  # another raw field, the same name
    assert list(decode(bytes([1, 0, 0, 0, 1]) + item).objects) == ["quad"]
