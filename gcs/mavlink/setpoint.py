"""The attitude set-point on the wire: SET_ATTITUDE_TARGET, encoded and decoded.

`encode` turns the controller's `AttitudeCommand` (W/B frame) into an `AttitudeTarget`:
the attitude in MAVLink's NED/FRD frames (through `gcs.core.frames`), the thrust
the autopilot expects (`ThrustSemantics`) clamped to 0..1, the type mask that ignores
the body rates. Its `payload` is the message's wire bytes; `decode` parses them back into
the message object a vehicle's MAVLink parser yields, which the vehicle's own decoder
(`vehicle_sim.setpoint.decode_set_attitude_target`) takes from there.

Thrust semantics: PX4 reads SET_ATTITUDE_TARGET's thrust as the collective thrust
along the body z axis (the controller's `thrust_norm`); ArduPilot (GUID_OPTIONS bit 3)
as the thrust that would hold the altitude level (`thrust_norm_level`), and tilts it
itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from gcs.core import frames
from gcs.mavlink.attitude_target import pack_attitude_target, pack_payload

# SET_ATTITUDE_TARGET type_mask: ignore the three body rates -> attitude + thrust.
ATTITUDE_THRUST_TYPE_MASK = 7
_MESSAGE = mavlink2.MAVLink_set_attitude_target_message


class ThrustSemantics(StrEnum):
    TILTED = "tilted"  # PX4 (and the bundled simulator): thrust along the body z axis
    LEVEL = "level"  # ArduPilot: the level-flight thrust, tilted by the autopilot


def thrust_semantics_for(autopilot: str | None) -> ThrustSemantics:
    """The thrust semantics of an autopilot family ("px4", "ardupilot", unknown: PX4's)."""
    return ThrustSemantics.LEVEL if autopilot == "ardupilot" else ThrustSemantics.TILTED


class CommandLike(Protocol):
    """What `encode` reads from `gcs.core.types.AttitudeCommand`."""

    quat_wxyz: Any
    thrust_norm: float
    thrust_norm_level: float


@dataclass(frozen=True)
class AttitudeTarget:
    """One SET_ATTITUDE_TARGET as sent: NED/FRD unit quaternion (w >= 0), thrust 0..1."""

    q_ned: tuple[float, float, float, float]
    thrust: float
    type_mask: int = ATTITUDE_THRUST_TYPE_MASK

    def payload(self, time_boot_ms: int, target_system: int, target_component: int) -> bytes:
        """The message's payload bytes in wire order (before MAVLink 2 trims zeros)."""
        return pack_payload(
            time_boot_ms & 0xFFFFFFFF,
            target_system,
            target_component,
            self.type_mask,
            self.q_ned,
            self.thrust,
        )

    def frame(
        self,
        seq: int,
        src_system: int,
        src_component: int,
        time_boot_ms: int,
        target_system: int,
        target_component: int,
    ) -> bytes:
        """The whole unsigned MAVLink 2 frame."""
        return pack_attitude_target(
            seq,
            src_system,
            src_component,
            time_boot_ms & 0xFFFFFFFF,
            target_system,
            target_component,
            self.type_mask,
            self.q_ned,
            self.thrust,
        )


def encode(cmd: CommandLike, semantics: ThrustSemantics) -> AttitudeTarget | None:
    """The set-point of `cmd`, or None when it is not finite (never sent)."""
    thrust = float(cmd.thrust_norm_level if semantics is ThrustSemantics.LEVEL else cmd.thrust_norm)
    q = cmd.quat_wxyz
    w, x, y, z = (float(v) for v in q)
    norm = math.hypot(w, x, y, z)
    if not (math.isfinite(thrust) and math.isfinite(norm) and norm > 0.0):
        return None
    if w < 0.0:  # the same rotation, with the scalar part an autopilot expects
        norm = -norm
    q_ned = frames.quat_w_to_ned((w / norm, x / norm, y / norm, z / norm))
    return AttitudeTarget(
        (float(q_ned[0]), float(q_ned[1]), float(q_ned[2]), float(q_ned[3])),
        min(1.0, max(0.0, thrust)),
    )


def decode(payload: bytes) -> Any:
    """The pymavlink SET_ATTITUDE_TARGET message a vehicle parses from `payload`: its
    fields as the wire carries them (float32), in pymavlink's message class."""
    if len(payload) != _MESSAGE.unpacker.size:
        raise ValueError(f"not a SET_ATTITUDE_TARGET payload ({len(payload)} bytes)")
    (time_boot_ms, qw, qx, qy, qz, roll, pitch, yaw, thrust, system, component, mask) = (
        _MESSAGE.unpacker.unpack(payload)
    )
    return _MESSAGE(
        time_boot_ms, system, component, mask, [qw, qx, qy, qz], roll, pitch, yaw, thrust
    )
