"""A scripted fake vehicle for the link tests, and the tests of the fake itself.

`FakeVehicle` is a second pymavlink endpoint on loopback (its own MAVLink 2 parser, system
1 / component 1) that plays PX4, ArduPilot or a generic autopilot: heartbeats, COMMAND_ACK
for every command (with a scriptable answer), modes, arming, parameters, and a record of
everything it received. It is pumped from the test's thread with the test's clock, so the
tests are deterministic apart from the loopback sockets themselves.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs.core import frames
from gcs.core.types import AttitudeCommand

AUTOPILOT_IDS = {"px4": 12, "ardupilot": 3, "generic": 0}
PX4_OFFBOARD_CUSTOM_MODE = 6 << 16
PX4_POSCTL_CUSTOM_MODE = 3 << 16


@dataclass
class Received:
    t_s: float
    msg: Any


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class FakeVehicle:
    """A loopback MAVLink vehicle. `conn` is its pymavlink connection string."""

    conn: str
    autopilot: str = "px4"
    system_id: int = 1
    component_id: int = 1
    mav_type: int = mavlink2.MAV_TYPE_QUADROTOR
    signing_key: bytes | None = None
    # Answer for a COMMAND_LONG (command, params, confirmation) -> MAV_RESULT, or None to
    # stay silent. Default: the PX4 behaviour below.
    answer: Callable[[int, tuple[float, ...], int], int | None] | None = None
    heartbeat_period_s: float = 1.0
    offboard_needs_stream_s: float = 1.0
    params: dict[str, tuple[float, int]] = field(default_factory=dict)
    # Parameters the vehicle refuses to change (PARAM_SET answered with the old value).
    read_only_params: frozenset[str] = frozenset()
    silent: bool = False  # sends no heartbeats at all
    telemetry: bool = False  # ATTITUDE and LOCAL_POSITION_NED on every pump
    received: list[Received] = field(default_factory=list)
    armed: bool = False
    custom_mode: int = PX4_POSCTL_CUSTOM_MODE
    landed_state: int = 1

    def __post_init__(self) -> None:
        self._c = mavutil.mavlink_connection(
            self.conn, source_system=self.system_id, source_component=self.component_id
        )
        self._c.first_byte = False
        self.mav = mavlink2.MAVLink(
            self._c, srcSystem=self.system_id, srcComponent=self.component_id
        )
        self.mav.robust_parsing = True
        if self.signing_key is not None:
            self.mav.signing.secret_key = self.signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = 1000
        if self.autopilot == "ardupilot":
            self.params.setdefault("GUID_OPTIONS", (0.0, mavlink2.MAV_PARAM_TYPE_INT32))
            self.custom_mode = 5  # LOITER
        self._next_hb_s: float | None = None
        self._setpoint_times: list[float] = []
        self.bad: list[Any] = []

    @property
    def port(self) -> int:
        return self._c.port.getsockname()[1]

    def close(self) -> None:
        self._c.close()

    # -- what it received ------------------------------------------------------------------

    def of_type(self, mtype: str) -> list[Received]:
        return [r for r in self.received if r.msg.get_type() == mtype]

    def commands(self, command: int | None = None) -> list[Received]:
        return [
            r for r in self.of_type("COMMAND_LONG") if command is None or r.msg.command == command
        ]

    # -- the behaviour -----------------------------------------------------------------------

    def heartbeat(self) -> None:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        self.mav.heartbeat_send(
            self.mav_type,
            AUTOPILOT_IDS[self.autopilot],
            base,
            self.custom_mode,
            mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY,
        )

    def pump(self, now_s: float) -> None:
        for _ in range(1000):
            data = self._c.recv()
            if not data:
                break
            for msg in self.mav.parse_buffer(data) or []:
                self._handle(msg, now_s)
        if not self.silent and (self._next_hb_s is None or now_s >= self._next_hb_s):
            self._next_hb_s = now_s + self.heartbeat_period_s
            self.heartbeat()
            self.mav.extended_sys_state_send(0, self.landed_state)
        if self.telemetry:
            ms = int(now_s * 1000) & 0xFFFFFFFF
            self.mav.attitude_send(ms, 0.01, -0.02, 0.3, 0.0, 0.0, 0.0)
            self.mav.local_position_ned_send(ms, 0.1, -0.2, -0.8, 0.0, 0.0, 0.0)

    def _handle(self, msg: Any, now_s: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.bad.append(msg)
            return
        self.received.append(Received(now_s, msg))
        if mtype == "SET_ATTITUDE_TARGET":
            self._setpoint_times.append(now_s)
        elif mtype == "COMMAND_LONG":
            self._on_command(msg, now_s)
        elif mtype == "PARAM_REQUEST_READ":
            name = msg.param_id
            if name in self.params:
                self._send_param(name)
        elif mtype == "PARAM_SET":
            name = msg.param_id
            if name in self.params and name not in self.read_only_params:
                self.params[name] = (self._decode(msg.param_value, msg.param_type), msg.param_type)
            if name in self.params:
                self._send_param(name)

    def _encode(self, value: float, ptype: int) -> float:
        if self.autopilot == "px4" and ptype == mavlink2.MAV_PARAM_TYPE_INT32:
            import struct

            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    def _decode(self, wire: float, ptype: int) -> float:
        if self.autopilot == "px4" and ptype == mavlink2.MAV_PARAM_TYPE_INT32:
            import struct

            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(wire)

    def _send_param(self, name: str) -> None:
        value, ptype = self.params[name]
        names = sorted(self.params)
        self.mav.param_value_send(
            name.encode(), self._encode(value, ptype), ptype, len(names), names.index(name)
        )

    def streamed_s(self, now_s: float) -> float:
        """How long set-points have been arriving without a gap > 0.5 s."""
        times = self._setpoint_times
        if not times or now_s - times[-1] > 0.5:
            return 0.0
        start = times[-1]
        for t in reversed(times):
            if start - t > 0.5:
                break
            start = t
        return now_s - start

    def _default_answer(self, command: int, params: tuple[float, ...], now_s: float) -> int:
        if command == mavlink2.MAV_CMD_DO_SET_MODE:
            if self.autopilot == "px4" and int(params[1]) == 6:
                if self.streamed_s(now_s) < self.offboard_needs_stream_s:
                    return mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
                self.custom_mode = PX4_OFFBOARD_CUSTOM_MODE
                return mavlink2.MAV_RESULT_ACCEPTED
            if self.autopilot == "ardupilot" and int(params[1]) == 20:
                self.custom_mode = 20
                return mavlink2.MAV_RESULT_ACCEPTED
            return mavlink2.MAV_RESULT_DENIED
        if command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = params[0] == 1.0
            return mavlink2.MAV_RESULT_ACCEPTED
        return mavlink2.MAV_RESULT_UNSUPPORTED

    def _on_command(self, msg: Any, now_s: float) -> None:
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        if self.answer is not None:
            result = self.answer(msg.command, params, msg.confirmation)
            if result is None:
                return
            if result == mavlink2.MAV_RESULT_ACCEPTED:
                self._default_answer(msg.command, params, now_s)  # apply the state change
        else:
            result = self._default_answer(msg.command, params, now_s)
        self.mav.command_ack_send(
            msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        if result == mavlink2.MAV_RESULT_ACCEPTED:
            self.heartbeat()  # report the new mode / arming state at once, like PX4 does


def attitude_command(roll=0.0, pitch=0.0, yaw=0.0, thrust=0.62, level=0.55, t_s=0.0):
    return AttitudeCommand(
        t_s=t_s,
        quat_wxyz=frames.euler_to_quat(roll, pitch, yaw),
        roll_rad=roll,
        pitch_rad=pitch,
        yaw_rad=yaw,
        thrust_norm=thrust,
        thrust_norm_level=level,
    )


def fly(link, vehicle, t0_s, duration_s, dt_s=0.02, *, each=None, until=None) -> float:
    """Alternate link.poll / vehicle.pump on a simulated clock; returns the end time.

    `each(t)` runs every step after the poll (the control loop's work); `until(t)` stops
    early when true.
    """
    t = t0_s
    for _ in range(round(duration_s / dt_s)):
        link.poll(t)
        if each is not None:
            each(t)
        vehicle.pump(t)
        if until is not None and until(t):
            break
        t += dt_s
    return t


# --- tests of the fake itself -----------------------------------------------------------------


def test_fake_vehicle_answers_a_plain_pymavlink_client():
    vehicle = FakeVehicle("udpin:127.0.0.1:0")
    client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle.port}", source_system=250)
    try:
        client.mav.command_long_send(
            1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
        )
        vehicle.pump(0.0)
        ack = client.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
        assert vehicle.armed
    finally:
        client.close()
        vehicle.close()
