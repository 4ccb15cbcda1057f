"""The link's commands and parameters: COMMAND_LONG with ACK, retry and timeout, the
autopilots' mode and arming commands, PARAM_REQUEST_READ / PARAM_SET with PX4's bytewise
integer encoding. `LinkCommands` is the half of `gcs.station.link.MavLink` that keeps what is in
flight; `MavLink.poll` advances it (`_advance_pending`).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from gcs.mavlink.link_endpoint import GCS_COMPONENT_ID, GCS_SYSTEM_ID
from gcs.mavlink.link_records import LinkCounters, PendingCommand, PendingParam, VehicleStatus

PX4_MAIN_MODE_OFFBOARD = 6
ARDUCOPTER_MODE_GUIDED_NOGPS = 20
ARDUCOPTER_MODE_LAND = 9
# ArduPilot GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate.
GUID_OPTIONS_THRUST_BIT = 8
PX4_FORCE_ARM_MAGIC = 21196
ARDUPILOT_FORCE_ARM_MAGIC = 2989
FORCE_DISARM_MAGIC = 21196  # ArduPilot and PX4

MAV_RESULT_TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
MAV_RESULT_IN_PROGRESS = mavlink2.MAV_RESULT_IN_PROGRESS

# struct codes of integer parameter types, for PX4's bytewise encoding into the float.
_INT_PARAM_CODES = {
    mavlink2.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink2.MAV_PARAM_TYPE_INT8: "<b",
    mavlink2.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink2.MAV_PARAM_TYPE_INT16: "<h",
    mavlink2.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink2.MAV_PARAM_TYPE_INT32: "<i",
}


class LinkCommands:
    """Commands and parameter operations in flight (mixed into `gcs.station.link.MavLink`)."""

    counters: LinkCounters
    status: VehicleStatus
    params: dict[str, float]
    param_types: dict[str, int]
    _mav: Any
    _commands: list[PendingCommand]
    _param_ops: dict[str, PendingParam]

    def _target(self) -> tuple[int, int]:
        raise NotImplementedError

    @property
    def vehicle(self) -> Any:
        raise NotImplementedError

    # -- commands -------------------------------------------------------------------------

    def command_long(
        self,
        cmd: int,
        params: Sequence[float] = (),
        timeout_s: float = 1.0,
        retries: int = 3,
    ) -> PendingCommand:
        """Send COMMAND_LONG now; `poll` retries it (confirmation 1, 2...) until ACKed."""
        values = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        if len(values) != 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 params, got {len(params)}")
        pending = PendingCommand(command=cmd, params=values, timeout_s=timeout_s, retries=retries)
        self._commands.append(pending)
        self._send_command(pending, confirmation=0)
        return pending

    def _send_command(self, pending: PendingCommand, confirmation: int) -> None:
        ts, tc = self._target()
        self._mav.command_long_send(ts, tc, pending.command, confirmation & 0xFF, *pending.params)

    def _on_command_ack(self, msg: Any, now_s: float) -> None:
        if msg.target_system not in (0, GCS_SYSTEM_ID) or msg.target_component not in (
            0,
            GCS_COMPONENT_ID,
        ):
            return  # the answer to another ground station's command
        pending = next((c for c in self._commands if c.command == msg.command), None)
        if pending is None:
            return
        if msg.result == MAV_RESULT_IN_PROGRESS:
            pending.progress = msg.progress
            pending.deadline_s = now_s + pending.timeout_s
            return
        pending.result = msg.result
        pending.done = True
        self._commands.remove(pending)

    def arm(self, force: bool = False) -> PendingCommand:
        return self.command_long(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, self._force_magic() if force else 0.0)
        )

    def disarm(self, force: bool = False) -> PendingCommand:
        # ArduPilot's force-disarm value is not its force-arm one (GCS.h:
        # magic_force_disarm_value); PX4 takes 21196 for both
        return self.command_long(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
            (0.0, float(FORCE_DISARM_MAGIC) if force else 0.0),
        )

    def _force_magic(self) -> float:
        if self.vehicle is not None and self.vehicle.autopilot == "ardupilot":
            return float(ARDUPILOT_FORCE_ARM_MAGIC)
        return float(PX4_FORCE_ARM_MAGIC)

    def set_mode(self, custom_mode: int, custom_sub_mode: int = 0) -> PendingCommand:
        """MAV_CMD_DO_SET_MODE with base mode CUSTOM_MODE_ENABLED."""
        return self.command_long(
            mavlink2.MAV_CMD_DO_SET_MODE,
            (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, custom_sub_mode),
        )

    def set_mode_offboard(self) -> PendingCommand:
        """PX4 OFFBOARD: DO_SET_MODE param1 1, param2 6."""
        return self.set_mode(PX4_MAIN_MODE_OFFBOARD)

    def set_mode_guided_nogps(self) -> PendingCommand:
        """ArduCopter GUIDED_NOGPS: DO_SET_MODE param1 1, param2 20."""
        return self.set_mode(ARDUCOPTER_MODE_GUIDED_NOGPS)

    def land(self) -> PendingCommand:
        """Hand the landing to the autopilot: PX4 NAV_LAND (21), ArduCopter LAND mode."""
        if self.vehicle is not None and self.vehicle.autopilot == "ardupilot":
            return self.set_mode(ARDUCOPTER_MODE_LAND)
        nan = math.nan
        return self.command_long(mavlink2.MAV_CMD_NAV_LAND, (0, 0, 0, nan, nan, nan, nan))

    def set_message_interval(self, msg_id: int, rate_hz: float) -> PendingCommand:
        """Ask the vehicle to stream a message (MAV_CMD_SET_MESSAGE_INTERVAL); 0 Hz stops it."""
        interval_us = -1.0 if rate_hz <= 0.0 else 1.0e6 / rate_hz
        return self.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us))

    @property
    def in_offboard(self) -> bool:
        return self.status.custom_mode >> 16 & 0xFF == PX4_MAIN_MODE_OFFBOARD

    # -- parameters -----------------------------------------------------------------------

    def request_param(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> PendingParam:
        """PARAM_REQUEST_READ; done when the matching PARAM_VALUE arrives."""
        pending = PendingParam(
            name=name,
            requested=None,
            param_type=self.param_types.get(name, mavlink2.MAV_PARAM_TYPE_REAL32),
            timeout_s=timeout_s,
            retries=retries,
        )
        self._start_param_op(pending)
        return pending

    def set_param(
        self,
        name: str,
        value: float,
        param_type: int | None = None,
        timeout_s: float = 1.0,
        retries: int = 3,
    ) -> PendingParam:
        """PARAM_SET; done when PARAM_VALUE echoes it (`accepted` if the value matches).

        `param_type` defaults to the type the vehicle reported for this name (read it first
        for integer parameters), else REAL32.
        """
        if param_type is None:
            param_type = self.param_types.get(name, mavlink2.MAV_PARAM_TYPE_REAL32)
        pending = PendingParam(
            name=name,
            requested=float(value),
            param_type=param_type,
            timeout_s=timeout_s,
            retries=retries,
        )
        self._start_param_op(pending)
        return pending

    def _start_param_op(self, pending: PendingParam) -> None:
        if len(pending.name.encode("ascii")) > 16:
            raise ValueError(f"parameter name {pending.name!r} is longer than 16 characters")
        previous = self._param_ops.get(pending.name)
        if previous is not None:
            previous.done = True
        self._param_ops[pending.name] = pending
        self._send_param_op(pending)

    def _send_param_op(self, pending: PendingParam) -> None:
        ts, tc = self._target()
        name = pending.name.encode("ascii")
        if pending.requested is None:
            self._mav.param_request_read_send(ts, tc, name, -1)
        else:
            wire = self._encode_param(pending.requested, pending.param_type)
            self._mav.param_set_send(ts, tc, name, wire, pending.param_type)

    def _bytewise_params(self) -> bool:
        # PX4 puts integer parameters bit-for-bit into the float; ArduPilot casts them.
        return self.vehicle is None or self.vehicle.autopilot != "ardupilot"

    def _encode_param(self, value: float, param_type: int) -> float:
        code = _INT_PARAM_CODES.get(param_type)
        if code is None or not self._bytewise_params():
            return float(value)
        return struct.unpack("<f", struct.pack(code, int(value)).ljust(4, b"\0"))[0]

    def _decode_param(self, wire: float, param_type: int) -> float:
        code = _INT_PARAM_CODES.get(param_type)
        if code is None or not self._bytewise_params():
            return float(wire)
        raw = struct.pack("<f", wire)
        return float(struct.unpack(code, raw[: struct.calcsize(code)])[0])

    def _on_param_value(self, msg: Any, now_s: float) -> None:
        name = msg.param_id
        if isinstance(name, bytes | bytearray):
            name = name.decode("ascii", "replace")
        name = name.rstrip("\x00")
        value = self._decode_param(msg.param_value, msg.param_type)
        self.params[name] = value
        self.param_types[name] = msg.param_type
        pending = self._param_ops.pop(name, None)
        if pending is not None:
            pending.value = value
            pending.done = True

    # -- retries and timeouts ---------------------------------------------------------------

    def _advance_pending(self, now_s: float) -> None:
        for pending in list(self._commands):
            if pending.deadline_s is None:
                pending.deadline_s = now_s + pending.timeout_s
            elif now_s >= pending.deadline_s:
                if pending.attempts <= pending.retries:
                    self._send_command(pending, confirmation=pending.attempts)
                    pending.attempts += 1
                    pending.deadline_s = now_s + pending.timeout_s
                    self.counters.command_retries += 1
                else:
                    pending.done = True
                    pending.timed_out = True
                    self.counters.command_timeouts += 1
                    self._commands.remove(pending)
        for name, op in list(self._param_ops.items()):
            if op.deadline_s is None:
                op.deadline_s = now_s + op.timeout_s
            elif now_s >= op.deadline_s:
                if op.attempts <= op.retries:
                    self._send_param_op(op)
                    op.attempts += 1
                    op.deadline_s = now_s + op.timeout_s
                    self.counters.param_retries += 1
                else:
                    op.done = True
                    op.timed_out = True
                    self.counters.param_timeouts += 1
                    del self._param_ops[name]
