"""Codec for Vicon Tracker's UDP object stream, bytes <-> frames (docs/conventions.md).

A datagram is a little-endian uint32 frame number, a uint8 item count, then items, each
a 3-byte header (uint8 id, uint16 payload size) and its payload. Object items (id 0)
carry a NUL-padded 24-byte name, a position in millimetres and Vicon Euler XYZ angles in
radians. `ViconObject` keeps those raw numbers (so encode -> decode is bit-exact) and
converts to metres and a quaternion at this boundary (`pos_m`, `quat_wxyz`, `rotation`).

Decoding rules, all of them raising `MalformedDatagram` (a `ValueError`):

- shorter than the 5-byte header, or an item header / payload running past the end;
- an object item whose payload is shorter than 72 bytes (longer ones are accepted and
  the extra bytes ignored, so the reader keeps walking by the declared size);
- a name that is empty, not UTF-8, or contains control characters; a name twice in one
  datagram (objects are identified by name);
- a NaN or infinite coordinate.

Unknown item ids are not objects: they are skipped by their declared size and counted
in `ViconFrame.unknown_items`; the objects around them still decode. Bytes after the
last item are Tracker's block padding and are ignored, whatever their size.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from gcs.core import frames

DEFAULT_PORT = 51001
BLOCK_SIZES = (256, 512, 1024)
OBJECT_ITEM_ID = 0
NAME_BYTES = 24
MAX_NAME_BYTES = NAME_BYTES - 1
OBJECT_PAYLOAD_BYTES = 72
MAX_ITEMS = 255
# Receive buffers must hold any datagram, padded or not.
MAX_DATAGRAM_BYTES = 65535

_HEADER = struct.Struct("<IB")
_ITEM_HEADER = struct.Struct("<BH")
_OBJECT_PAYLOAD = struct.Struct("<24s6d")
_OBJECT_ITEM = struct.Struct("<BH24s6d")
_HEADER_SIZE = _HEADER.size
_ITEM_HEADER_SIZE = _ITEM_HEADER.size

_header_unpack = _HEADER.unpack_from
_item_header_unpack = _ITEM_HEADER.unpack_from
_payload_unpack = _OBJECT_PAYLOAD.unpack_from


MALFORMED_KINDS = ("short", "overrun", "item_size", "non_finite", "name")


class MalformedDatagram(ValueError):  # noqa: N818 (the contract name)
    """A datagram that does not follow the object-stream layout.

    `kind` says which rule it broke (`MALFORMED_KINDS`): "short" (under the 5-byte header),
    "overrun" (an item header or payload running past the end: truncated datagrams, huge
    declared sizes, more items announced than sent), "item_size" (an object item shorter
    than 72 bytes), "non_finite" (a NaN or infinite coordinate), "name" (an empty, non-UTF-8
    or repeated object name).
    """

    def __init__(self, message: str, kind: str = "other") -> None:
        super().__init__(message)
        self.kind = kind


def quat_from_vicon_xyz(rx_rad: float, ry_rad: float, rz_rad: float) -> tuple[float, ...]:
    """(w, x, y, z), w >= 0, of R = Rx(rx) Ry(ry) Rz(rz) in plain floats (the hot path).

    Equal to `frames.matrix_to_quat(frames.vicon_xyz_to_matrix(...))` (tested); the
    quaternion product qx * qy * qz avoids building a matrix per object.
    """
    ca, sa = math.cos(0.5 * rx_rad), math.sin(0.5 * rx_rad)
    cb, sb = math.cos(0.5 * ry_rad), math.sin(0.5 * ry_rad)
    cc, sc = math.cos(0.5 * rz_rad), math.sin(0.5 * rz_rad)
    pw, px, py, pz = ca * cb, sa * cb, ca * sb, sa * sb
    w = pw * cc - pz * sc
    x = px * cc + py * sc
    y = py * cc - px * sc
    z = pw * sc + pz * cc
    if w < 0.0:
        return (-w, -x, -y, -z)
    return (w, x, y, z)


@dataclass(frozen=True, slots=True)
class ViconObject:
    """One tracked object as Tracker sends it: millimetres and Euler XYZ radians."""

    name: str
    trans_mm: tuple[float, float, float]
    rot_rad: tuple[float, float, float]

    @property
    def pos_m(self) -> np.ndarray:
        x, y, z = self.trans_mm
        return np.array((x * 1e-3, y * 1e-3, z * 1e-3))

    @property
    def quat_wxyz(self) -> np.ndarray:
        return np.array(quat_from_vicon_xyz(*self.rot_rad))

    @property
    def rotation(self) -> np.ndarray:
        """Rotation matrix (body -> Tracker world) R = Rx Ry Rz."""
        return frames.vicon_xyz_to_matrix(*self.rot_rad)


@dataclass(frozen=True, slots=True)
class ViconFrame:
    """One datagram: the frame number and the objects tracked in it, keyed by name."""

    frame_number: int
    objects: dict[str, ViconObject] = field(default_factory=dict)
    unknown_items: int = 0


def object_from_pose(name: str, pos_m: Sequence[float], quat_wxyz: Sequence[float]) -> ViconObject:
    """The object Tracker would send for a body at pos_m (W, metres) with attitude quat_wxyz."""
    q = frames.quat_normalize(np.asarray(quat_wxyz, dtype=float))
    rx, ry, rz = frames.matrix_to_vicon_xyz(frames.quat_to_matrix(q))
    p = np.asarray(pos_m, dtype=float)
    return ViconObject(
        name, (float(p[0]) * 1e3, float(p[1]) * 1e3, float(p[2]) * 1e3), (rx, ry, rz)
    )


def encode_name(name: str) -> bytes:
    """UTF-8, cut to 23 bytes (never inside a character); the struct NUL-pads to 24."""
    raw = name.encode("utf-8")
    if len(raw) > MAX_NAME_BYTES:
        raw = raw[:MAX_NAME_BYTES].decode("utf-8", errors="ignore").encode("utf-8")
    return raw


def encode(frame: ViconFrame, block_size: int | None = None) -> bytes:
    """The datagram of `frame`; padded with zeros to `block_size` bytes when given.

    Raises ValueError when the frame does not fit (more than 255 objects, or more than
    the block holds: 3, 6 or 13 objects for 256, 512 or 1024 bytes), or when a name
    could not be decoded again (empty, not printable, or equal to another once cut).
    """
    objects = frame.objects.values() if isinstance(frame.objects, Mapping) else frame.objects
    objects = list(objects)
    if len(objects) > MAX_ITEMS:
        raise ValueError(f"{len(objects)} objects do not fit one datagram (max {MAX_ITEMS})")
    if not 0 <= frame.frame_number <= 0xFFFFFFFF:
        raise ValueError(f"frame_number {frame.frame_number} is not a uint32")
    parts = [_HEADER.pack(frame.frame_number, len(objects))]
    seen: set[bytes] = set()
    for obj in objects:
        raw_name = encode_name(obj.name)
        if not raw_name or not obj.name.isprintable() or raw_name in seen:
            raise ValueError(
                f"object name {obj.name!r} is empty, not printable, or twice in the frame "
                "(after cutting to 23 bytes)"
            )
        seen.add(raw_name)
        parts.append(
            _OBJECT_ITEM.pack(
                OBJECT_ITEM_ID, OBJECT_PAYLOAD_BYTES, raw_name, *obj.trans_mm, *obj.rot_rad
            )
        )
    data = b"".join(parts)
    if block_size is not None:
        if len(data) > block_size:
            raise ValueError(
                f"{len(objects)} objects need {len(data)} bytes, more than block_size {block_size}"
            )
        data += bytes(block_size - len(data))
    return data


# The same few names arrive in every frame: each raw 24-byte field is checked once.
_NAMES: dict[bytes, str] = {}
_MAX_CACHED_NAMES = 1024


def _decode_name(raw: bytes) -> str:
    end = raw.find(b"\0")
    if end >= 0:
        raw = raw[:end]
    try:
        name = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise MalformedDatagram(f"object name {raw!r} is not UTF-8", "name") from None
    if not name or not name.isprintable():
        raise MalformedDatagram(f"object name {name!r} is empty or not printable", "name")
    return name


def decode(data: bytes | bytearray | memoryview) -> ViconFrame:
    """The frame in one datagram; raises `MalformedDatagram` (see the module rules)."""
    size = len(data)
    if size < _HEADER_SIZE:
        raise MalformedDatagram(
            f"datagram of {size} bytes is shorter than the 5-byte header", "short"
        )
    frame_number, n_items = _header_unpack(data, 0)
    offset = _HEADER_SIZE
    objects: dict[str, ViconObject] = {}
    unknown = 0
    for _ in range(n_items):
        if offset + _ITEM_HEADER_SIZE > size:
            raise MalformedDatagram(
                f"item header at byte {offset} runs past the end ({size})", "overrun"
            )
        item_id, item_size = _item_header_unpack(data, offset)
        payload_at = offset + _ITEM_HEADER_SIZE
        offset = payload_at + item_size
        if offset > size:
            raise MalformedDatagram(
                f"item of {item_size} bytes runs past the end ({size})", "overrun"
            )
        if item_id != OBJECT_ITEM_ID:
            unknown += 1
            continue
        if item_size < OBJECT_PAYLOAD_BYTES:
            raise MalformedDatagram(f"object item of {item_size} bytes, expected 72", "item_size")
        raw_name, tx, ty, tz, rx, ry, rz = _payload_unpack(data, payload_at)
        # x * 0 is 0 for finite x and NaN for NaN or infinity.
        if tx * 0.0 + ty * 0.0 + tz * 0.0 + rx * 0.0 + ry * 0.0 + rz * 0.0 != 0.0:
            raise MalformedDatagram("object with a NaN or infinite coordinate", "non_finite")
        name = _NAMES.get(raw_name)
        if name is None:
            name = _decode_name(raw_name)
            if len(_NAMES) >= _MAX_CACHED_NAMES:
                _NAMES.clear()
            _NAMES[raw_name] = name
        if name in objects:
            raise MalformedDatagram(f"object name {name!r} twice in one datagram", "name")
        objects[name] = ViconObject(name, (tx, ty, tz), (rx, ry, rz))
    return ViconFrame(frame_number, objects, unknown)
