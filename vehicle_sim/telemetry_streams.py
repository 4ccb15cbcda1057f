"""The telemetry the simulated vehicle streams: default rates, and each message packed from
the truth (W) in MAVLink's frames (NED, FRD) through `gcs.core.frames`."""

from __future__ import annotations

import os
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

from gcs.core import frames
from vehicle_sim.flight_stack import FlightStack, VehicleState

mavlink = mavutil.mavlink

MAV_TYPE_QUADROTOR = 2

# Default stream rates (Hz) of every link, docs/conventions.md, "MAVLink".
DEFAULT_STREAMS_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
}
# Messages that can also be streamed or requested once.
STREAMABLE = frozenset(DEFAULT_STREAMS_HZ) | {
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
}
MIN_INTERVAL_S = 0.001

# Sensors reported healthy in SYS_STATUS: gyro, accel, mag, baro, angular rate and
# attitude control, motor outputs, AHRS, external (motion-capture) position.
_SENSORS = (
    mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink.MAV_SYS_STATUS_AHRS
    | mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
)
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
)
# flypend's "board": a fixed uid so that clients can tell vehicles apart by their id.
_UID = 0x464C5950454E4400  # "FLYPEND\0"


def _sw_version(major: int, minor: int, patch: int) -> int:
    return (major << 24) | (minor << 16) | (patch << 8) | 255  # 255: FIRMWARE_VERSION_TYPE_OFFICIAL


def send_stream_message(
    mav: Any, msg_id: int, t_s: float, stack: FlightStack, truth: VehicleState
) -> None:
    """Send one stream message `msg_id` about `truth` (W) in MAVLink's NED/FRD frames."""
    ms = round(t_s * 1000) & 0xFFFFFFFF
    if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
        mav.heartbeat_send(
            MAV_TYPE_QUADROTOR,
            stack.autopilot_id,
            stack.base_mode,
            stack.custom_mode,
            stack.system_status,
        )
    elif msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
        mav.sys_status_send(_SENSORS, _SENSORS, _SENSORS, 150, 16200, -1, -1, 0, 0, 0, 0, 0, 0)
    elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
        roll, pitch, yaw = frames.euler_w_to_ned(*frames.quat_to_euler(truth.quat_wxyz))
        p, q, r = frames.w_to_ned(truth.omega_b_rad_s)  # type: ignore[attr-defined]
        mav.attitude_send(ms, roll, pitch, yaw, p, q, r)
    elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
        qw, qx, qy, qz = frames.quat_w_to_ned(truth.quat_wxyz)
        p, q, r = frames.w_to_ned(truth.omega_b_rad_s)  # type: ignore[attr-defined]
        mav.attitude_quaternion_send(ms, qw, qx, qy, qz, p, q, r)
    elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        x, y, z = frames.w_to_ned(truth.pos_m)
        vx, vy, vz = frames.w_to_ned(truth.vel_m_s)
        mav.local_position_ned_send(ms, x, y, z, vx, vy, vz)
    elif msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        mav.extended_sys_state_send(mavlink.MAV_VTOL_STATE_UNDEFINED, stack.landed_state(truth))
    elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET:
        send_attitude_target(mav, ms, stack)
    elif msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        send_autopilot_version(mav, stack)


def send_attitude_target(mav: Any, ms: int, stack: FlightStack) -> None:
    """ATTITUDE_TARGET: the set-point the vehicle flies (nothing before the first)."""
    sp = stack.setpoint
    if sp is None:
        return
    q = frames.quat_w_to_ned(sp.quat_wxyz) if sp.quat_wxyz is not None else [1.0, 0, 0, 0]
    rates = frames.w_to_ned(sp.body_rates_rad_s) if sp.body_rates_rad_s is not None else [0.0] * 3
    mav.attitude_target_send(ms, sp.type_mask, q, rates[0], rates[1], rates[2], sp.thrust)


def send_autopilot_version(mav: Any, stack: FlightStack) -> None:
    """AUTOPILOT_VERSION of the firmware the vehicle stands in for."""
    if stack.name == "ardupilot":
        version = _sw_version(4, 5, 7)
        caps = _CAPABILITIES | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    else:
        version = _sw_version(1, 15, 4)
        caps = _CAPABILITIES | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    mav.autopilot_version_send(caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, _UID)
