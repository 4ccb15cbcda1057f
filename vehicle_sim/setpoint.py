"""SET_ATTITUDE_TARGET (id 82) -> a validated attitude set-point in W/B.

The wire message is in MAVLink's frames (quaternion NED -> FRD, body rates FRD); the
set-point is converted to the simulator's frames through `gcs.core.frames` and
checked. A message that fails a check is a `Rejection`: counted and reported by the
caller, never applied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcs.core import frames

MSG_ID = 82
IGNORE_ROLL_RATE = 1
IGNORE_PITCH_RATE = 2
IGNORE_YAW_RATE = 4
IGNORE_THRUST = 64
IGNORE_ATTITUDE = 128
IGNORE_ALL_RATES = IGNORE_ROLL_RATE | IGNORE_PITCH_RATE | IGNORE_YAW_RATE
# ArduPilot's `Quaternion::is_unit_length` tolerance; used for both autopilots.
UNIT_QUAT_TOLERANCE = 1e-3


@dataclass(frozen=True)
class AttitudeSetpoint:
    """What the onboard loop is asked to track (W/B frame, PX4 thrust semantics).

    `quat_wxyz` is None when the attitude is ignored (rates only); `body_rates_rad_s`
    is None when all rates are ignored; ignored single rates are 0.
    """

    type_mask: int
    thrust: float
    quat_wxyz: np.ndarray | None
    body_rates_rad_s: np.ndarray | None
    ignored_rates: int


@dataclass(frozen=True)
class Rejection:
    reason: str


def decode_set_attitude_target(msg: object) -> AttitudeSetpoint | Rejection:
    """Validate and convert one SET_ATTITUDE_TARGET (pymavlink message object)."""
    mask = int(msg.type_mask)  # type: ignore[attr-defined]
    if mask & IGNORE_THRUST:
        return Rejection("thrust ignored (type_mask 64): a set-point must carry thrust")
    thrust = float(msg.thrust)  # type: ignore[attr-defined]
    if not math.isfinite(thrust) or not 0.0 <= thrust <= 1.0:
        return Rejection(f"thrust {thrust:g} outside 0..1")
    quat_w: np.ndarray | None = None
    if not mask & IGNORE_ATTITUDE:
        q_ned = np.array([float(v) for v in msg.q], dtype=float)  # type: ignore[attr-defined]
        if not np.all(np.isfinite(q_ned)):
            return Rejection("quaternion is not finite")
        norm = float(np.sqrt(q_ned @ q_ned))
        if abs(norm - 1.0) > UNIT_QUAT_TOLERANCE:
            return Rejection(f"quaternion norm {norm:.4g} is not 1")
        quat_w = frames.quat_normalize(frames.quat_ned_to_w(q_ned))
    ignored_rates = mask & IGNORE_ALL_RATES
    rates_w: np.ndarray | None = None
    if ignored_rates != IGNORE_ALL_RATES:
        rates_frd = np.array(
            [
                0.0 if mask & IGNORE_ROLL_RATE else float(msg.body_roll_rate),  # type: ignore[attr-defined]
                0.0 if mask & IGNORE_PITCH_RATE else float(msg.body_pitch_rate),  # type: ignore[attr-defined]
                0.0 if mask & IGNORE_YAW_RATE else float(msg.body_yaw_rate),  # type: ignore[attr-defined]
            ]
        )
        if not np.all(np.isfinite(rates_frd)):
            return Rejection("body rates are not finite")
        rates_w = frames.ned_to_w(rates_frd)
    if quat_w is None and rates_w is None:
        return Rejection("attitude and all body rates ignored: nothing to track")
    return AttitudeSetpoint(mask, thrust, quat_w, rates_w, ignored_rates)


def addressed_to(msg: object, system_id: int, component_id: int) -> bool:
    """True for messages to this vehicle: its own ids, or 0 (broadcast)."""
    ts = int(getattr(msg, "target_system", 0))
    tc = int(getattr(msg, "target_component", 0))
    return ts in (0, system_id) and tc in (0, component_id)
