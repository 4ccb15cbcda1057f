"""SET_ATTITUDE_TARGET packed straight into MAVLink 2 frame bytes.

The station sends one every 20 ms on its command path. pymavlink builds a message
object, a header object and several intermediate buffers per frame, a noticeable share
of the set-point's cost when the caches are cold after the loop's sleep. This packs the same
bytes from pymavlink's own layout (the message class's struct, id and CRC extra, and
its CRC function), so the two cannot drift apart: `tests/test_link_attitude_target.py`
checks byte equality with pymavlink's `pack` and decodes the frames with its parser.
Signed links keep pymavlink's path (the signature needs its signing state).
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink2

_MESSAGE = mavlink2.MAVLink_set_attitude_target_message
_PAYLOAD = _MESSAGE.unpacker  # the wire order: time, q[4], rates[3], thrust, ids, mask
_CRC_EXTRA = bytes((_MESSAGE.crc_extra,))
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_MAGIC_V2 = 253
# fastcrc's CRC-16/MCRF4XX, what pymavlink's x25crc wraps when fastcrc is installed
_MCRF4XX = getattr(mavlink2, "mcrf4xx", None)


def pack_payload(
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    type_mask: int,
    q: tuple[float, float, float, float],
    thrust: float,
) -> bytes:
    """SET_ATTITUDE_TARGET's payload in wire order (before MAVLink 2 trims zeros)."""
    return _PAYLOAD.pack(
        time_boot_ms, q[0], q[1], q[2], q[3], 0.0, 0.0, 0.0, thrust,
        target_system, target_component, type_mask,
    )  # fmt: skip


def pack_attitude_target(
    seq: int,
    src_system: int,
    src_component: int,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    type_mask: int,
    q: tuple[float, float, float, float],
    thrust: float,
) -> bytes:
    """The unsigned MAVLink 2 frame of SET_ATTITUDE_TARGET (body rates zero)."""
    payload = pack_payload(time_boot_ms, target_system, target_component, type_mask, q, thrust)
    size = len(payload)
    while size > 1 and payload[size - 1] == 0:  # MAVLink 2 trims trailing zero bytes
        size -= 1
    msg_id = _MESSAGE.id
    header = _HEADER.pack(
        _MAGIC_V2, size, 0, 0, seq, src_system, src_component, msg_id & 0xFFFF, msg_id >> 16
    )
    body = header + payload[:size]
    if _MCRF4XX is not None:
        return body + _CRC.pack(_MCRF4XX(body[1:] + _CRC_EXTRA, 0xFFFF))
    crc = mavlink2.x25crc(body[1:])
    crc.accumulate(_CRC_EXTRA)
    return body + _CRC.pack(crc.crc)
