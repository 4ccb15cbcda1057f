"""The ground station's MAVLink link to the vehicle (docs/conventions.md, "MAVLink").

One `MavLink` owns one pymavlink connection. The control loop calls `poll(now_s)` every
frame: it reads whatever is pending without blocking, dispatches by message type, sends
the GCS heartbeat at 1 Hz and advances pending commands (ACK, retry, timeout). Set-points
go out with `send_attitude_target`, the mocap pose (optionally) with `send_odometry`.
Everything sent and received is written to a pymavlink-readable tlog.

Clocks: `poll`, `heartbeat_age_s` and the engage sequences use the loop's `now_s`
(monotonic seconds); message time stamps (`time_boot_ms`, `time_usec`) come from the
link's own clock, seconds since the link was opened.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import struct
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Protocol

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported, or signing breaks

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs import signing
from gcs.link_endpoint import (
    DEFAULT_SERIAL_BAUD,
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    Endpoint,
    LinkError,
    open_connection,
    parse_endpoint,
)
from gcs.link_identity import AUTOPILOT_NAMES, VehicleIdentity  # noqa: F401 (re-export)
from gcs.link_records import (
    LANDED_STATE_NAMES,
    MAV_RESULT_ACCEPTED,
    LinkCounters,
    PendingCommand,
    PendingParam,
    StatusText,
    VehicleInfo,
    VehicleStatus,
    result_name,
)
from gcs.mavlink.setpoint import (
    AttitudeTarget,
    ThrustSemantics,
    thrust_semantics_for,
)
from gcs.mavlink.setpoint import encode as encode_setpoint
from motion_capture import frames
from vehicle_sim.mavlink_datagram import DatagramParser

HEARTBEAT_PERIOD_S = 1.0
LINK_LOST_AFTER_S = 3.0
# A set-point stream with a gap longer than this counts as broken (PX4 wants > 2 Hz).
SETPOINT_STREAM_GAP_S = 0.5


# Datagrams from other addresses than the vehicle's are parsed at most at this rate (per
# second, all such senders together, in bursts of at most OTHER_SENDERS_BURST), enough to
# count and report who they are; the rest are counted and dropped unread. Parsing costs
# 5-80 us a datagram: the cap keeps a flood's share of a poll under ~2 ms.
OTHER_SENDERS_RATE_HZ = 200.0
OTHER_SENDERS_BURST = 20.0
# Datagrams read per poll, at most: a flood cannot stall the loop.
MAX_DATAGRAMS_PER_POLL = 256
UDP_MAX_DATAGRAM_BYTES = 65535

PX4_MAIN_MODE_OFFBOARD = 6
ARDUCOPTER_MODE_GUIDED_NOGPS = 20
ARDUCOPTER_MODE_LAND = 9
# ArduPilot GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate.
GUID_OPTIONS_THRUST_BIT = 8
PX4_FORCE_ARM_MAGIC = 21196
ARDUPILOT_FORCE_ARM_MAGIC = 2989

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
_NAN21 = [math.nan] + [0.0] * 20


class AttitudeCommandLike(Protocol):
    """What `send_attitude_target` reads from `gcs.control.types.AttitudeCommand`."""

    t_s: float
    quat_wxyz: Any
    thrust_norm: float
    thrust_norm_level: float


# --- The link ------------------------------------------------------------------------------


class MavLink:
    """MAVLink 2 link of the ground station (system 255, component 190)."""

    def __init__(
        self,
        conn: str,
        *,
        signing_key: bytes | None = None,
        tlog_path: str | os.PathLike | None = None,
        signing_timestamp_path: str | os.PathLike | None = None,
        signing_link_id: int = 0,
        vehicle_sysid: int | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """`vehicle_sysid`: only a heartbeat of this system id selects the vehicle."""
        key = signing.validate_key(signing_key) if signing_key is not None else None
        self.counters = LinkCounters()
        self.notices: deque[StatusText] = deque(maxlen=50)  # the link's own warnings
        # Called with (now_s, text) for each notice (the station logs them as events).
        self.on_notice: Callable[[float, str], None] | None = None
        self.identity = VehicleIdentity(
            self.counters, required_sysid=vehicle_sysid, notify=self._notice
        )
        self.endpoint = parse_endpoint(conn)
        self.conn_str = conn
        self._clock = clock
        self._t0_s = clock()
        self._conn = open_connection(self.endpoint, conn)
        self._conn.first_byte = False  # we parse ourselves; keep mavutil from swapping parsers
        self._mav = mavlink2.MAVLink(
            self._conn, srcSystem=GCS_SYSTEM_ID, srcComponent=GCS_COMPONENT_ID
        )
        self._mav.robust_parsing = True
        self._mav.send_callback = self._on_sent
        self._mav.send_callback_args = ()
        self._mav.send_callback_kwargs = {}
        if isinstance(self._conn, mavutil.mavtcp):
            self._conn.handle_eof = self._on_tcp_closed
            self._conn.handle_disconnect = self._on_tcp_closed
        self._stream = isinstance(self._conn, mavutil.mavtcp | mavutil.mavtcpin | mavutil.mavserial)
        self._udp: mavutil.mavudp | None = (
            self._conn if isinstance(self._conn, mavutil.mavudp) else None
        )
        self._datagrams = DatagramParser(self._mav)
        self._other_budget = OTHER_SENDERS_BURST
        self._other_budget_s: float | None = None

        self._signing_timestamp_path = signing_timestamp_path
        self.signed = signing_key is not None
        if key is not None:
            self._mav.signing.secret_key = key
            self._mav.signing.sign_outgoing = True
            self._mav.signing.allow_unsigned_callback = signing.allow_unsigned
            self._mav.signing.link_id = signing_link_id
            self._mav.signing.timestamp = signing.initial_timestamp(
                signing.load_timestamp(signing_timestamp_path)
            )

        self._tlog: io.BufferedWriter | None = None
        self.tlog_error: str | None = None  # the first failed tlog write (a full disk)
        self._tlog_setpoints: list[tuple[float, bytes]] = []  # (wall time sent, frame)
        self.tlog_path = Path(tlog_path) if tlog_path is not None else None
        if self.tlog_path is not None:
            try:
                self.tlog_path.parent.mkdir(parents=True, exist_ok=True)
                self._tlog = open(self.tlog_path, "wb")  # noqa: SIM115 (closed in close())
            except OSError as exc:
                self._conn.close()
                raise LinkError(
                    f"cannot write tlog {self.tlog_path}: {exc.strerror or exc}"
                ) from None

        self.status = VehicleStatus()
        self.messages: dict[str, Any] = {}  # latest message of each type from the vehicle
        self.statustexts: deque[StatusText] = deque(maxlen=50)
        self.params: dict[str, float] = {}
        self.param_types: dict[str, int] = {}
        self._listeners: dict[str, list[Callable[[Any], None]]] = {}
        # In flight, oldest first; an ACK answers the oldest command of its id.
        self._commands: list[PendingCommand] = []
        self._param_ops: dict[str, PendingParam] = {}
        self._next_heartbeat_s: float | None = None
        self._setpoints_since_poll = 0
        self._stream_start_s: float | None = None
        self._stream_last_s: float | None = None
        self._closed = False
        self._peer_closed = False
        self._handlers: dict[str, Callable[[Any, float], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_ACK": self._on_command_ack,
            "PARAM_VALUE": self._on_param_value,
            "EXTENDED_SYS_STATE": self._on_extended_sys_state,
            "STATUSTEXT": self._on_statustext,
            "SYS_STATUS": self._on_sys_status,
        }

    # -- properties -----------------------------------------------------------------------

    @property
    def vehicle(self) -> VehicleInfo | None:
        """The vehicle the link is locked onto (None until its first heartbeat)."""
        return self.identity.vehicle

    @vehicle.setter
    def vehicle(self, info: VehicleInfo | None) -> None:
        self.identity.vehicle = info

    @property
    def attitude(self) -> Any | None:
        """Latest ATTITUDE (NED/FRD, as sent) or None."""
        return self.messages.get("ATTITUDE")

    @property
    def local_position(self) -> Any | None:
        """Latest LOCAL_POSITION_NED (NED, as sent) or None."""
        return self.messages.get("LOCAL_POSITION_NED")

    @property
    def can_transmit(self) -> bool:
        """False on a listening UDP link until the vehicle has sent something."""
        if isinstance(self._conn, mavutil.mavudp) and self._conn.udp_server:
            return bool(self._conn.clients)
        if isinstance(self._conn, mavutil.mavtcpin):
            return self._conn.port is not None
        return not self._closed

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port) of a socket link (useful with port 0)."""
        sock = getattr(self._conn, "listen", None) or getattr(self._conn, "port", None)
        try:
            return sock.getsockname()
        except (AttributeError, OSError):
            return None

    @property
    def thrust_field(self) -> str:
        """Which AttitudeCommand field goes into SET_ATTITUDE_TARGET.thrust."""
        if self.thrust_semantics is ThrustSemantics.LEVEL:
            return "thrust_norm_level"
        return "thrust_norm"

    @property
    def ardupilot_thrust_confirmed(self) -> bool:
        """The vehicle reported GUID_OPTIONS with bit 3 (thrust is thrust) set."""
        value = self.params.get("GUID_OPTIONS")
        return value is not None and (int(value) & GUID_OPTIONS_THRUST_BIT) != 0

    def time_boot_ms(self) -> int:
        return int((self._clock() - self._t0_s) * 1000.0) & 0xFFFFFFFF

    def fileno(self) -> int | None:
        return self._conn.fd

    def add_listener(self, msg_type: str, callback: Callable[[Any], None]) -> None:
        """Call `callback(msg)` from `poll` for each message of `msg_type` from the vehicle."""
        self._listeners.setdefault(msg_type, []).append(callback)

    # -- the per-frame poll ---------------------------------------------------------------

    def poll(self, now_s: float) -> int:
        """Read and dispatch everything pending; heartbeat; commands. Returns messages read."""
        if self._closed:
            return 0
        if self._tlog_setpoints:
            self._flush_setpoint_tlog()
        n_read = self._read_datagrams(now_s) if self._udp is not None else self._read_stream(now_s)

        if self._setpoints_since_poll:
            self._setpoints_since_poll = 0
            if self._stream_last_s is None or now_s - self._stream_last_s > SETPOINT_STREAM_GAP_S:
                self._stream_start_s = now_s
            self._stream_last_s = now_s

        if self._next_heartbeat_s is None or now_s >= self._next_heartbeat_s:
            self._heartbeat_tick(now_s)
        last_hb_s = self.status.last_heartbeat_s
        if last_hb_s is not None:
            self.status.link_lost = now_s - last_hb_s > LINK_LOST_AFTER_S
        if self._commands or self._param_ops:
            self._advance_pending(now_s)
        return n_read

    def _read_stream(self, now_s: float) -> int:
        """A byte stream (serial, TCP): frames may span reads, pymavlink keeps the buffer."""
        n_read = 0
        recv = self._conn.recv
        parse = self._mav.parse_buffer
        for _ in range(256):  # bounded: a flood cannot stall the loop
            try:
                data = recv(4096) if self._stream else recv()
            except OSError:
                data = b""
            if not data:
                break
            try:
                msgs = parse(data)
            except Exception:  # robust parsing returns BAD_DATA; anything else is still bad
                self._datagrams.reset()
                self.counters.bad_data += 1
                continue
            if msgs:
                for msg in msgs:
                    self._dispatch(msg, now_s, None)
                n_read += len(msgs)
        return n_read

    def _read_datagrams(self, now_s: float) -> int:
        """UDP: each datagram parsed on its own (`vehicle_sim.mavlink_datagram`), by sender.

        Once the vehicle's address is known, datagrams from other addresses are read at
        most at OTHER_SENDERS_RATE_HZ (to count and report who they are) and otherwise
        dropped unread, so a flood costs a recvfrom each and never reaches the parser.
        """
        udp = self._udp
        sock = udp.port
        counters = self.counters
        parse = self._datagrams.parse
        n_read = 0
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, address = sock.recvfrom(UDP_MAX_DATAGRAM_BYTES)
            except OSError:  # EAGAIN: nothing pending; ECONNREFUSED: no peer listening yet
                break
            counters.datagrams += 1
            vehicle_address = self.identity.address
            if vehicle_address is not None and address != vehicle_address:
                counters.other_senders += 1
                if not self._take_other_budget(now_s):
                    counters.other_senders_dropped += 1
                    continue
            result = parse(data)
            if result.truncated:
                counters.truncated += 1
            counters.bad_data += result.parse_errors
            valid = False
            for msg in result.messages:
                if self._dispatch(msg, now_s, address):
                    valid = True
            n_read += len(result.messages)
            if valid and udp.udp_server and self.identity.address is None:
                udp.clients.add(address)  # replies go to whoever speaks MAVLink, until locked
                udp.clients_last_alive[address] = time.time()
        return n_read

    def _take_other_budget(self, now_s: float) -> bool:
        last = self._other_budget_s
        self._other_budget_s = now_s
        if last is not None and now_s > last:
            self._other_budget = min(
                OTHER_SENDERS_BURST, self._other_budget + (now_s - last) * OTHER_SENDERS_RATE_HZ
            )
        if self._other_budget >= 1.0:
            self._other_budget -= 1.0
            return True
        return False

    def _on_vehicle_address(self, address: tuple[Any, ...] | None) -> None:
        """Send only to the vehicle from now on (pymavlink sends to every sender)."""
        udp = self._udp
        if udp is None or address is None:
            return
        if udp.udp_server:
            udp.clients.clear()
            udp.clients.add(address)
            udp.clients_last_alive = {address: time.time()}
        elif udp.broadcast:
            udp.last_address = address

    def _notice(self, now_s: float, text: str) -> None:
        self.notices.append(StatusText(now_s, mavlink2.MAV_SEVERITY_WARNING, text))
        if self.on_notice is not None:
            self.on_notice(now_s, text)

    def _heartbeat_tick(self, now_s: float) -> None:
        self._next_heartbeat_s = (
            now_s + HEARTBEAT_PERIOD_S
            if self._next_heartbeat_s is None or now_s - self._next_heartbeat_s > HEARTBEAT_PERIOD_S
            else self._next_heartbeat_s + HEARTBEAT_PERIOD_S
        )
        if self.signed:
            # Keep the signing clock near wall time (it otherwise advances one tick a packet).
            sign = self._mav.signing
            sign.timestamp = max(sign.timestamp, signing.wall_timestamp_10us())
        self._mav.heartbeat_send(
            mavlink2.MAV_TYPE_GCS,
            mavlink2.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink2.MAV_STATE_ACTIVE,
        )
        self.counters.heartbeats_sent += 1
        if self._tlog is not None:
            try:
                self._tlog.flush()
            except OSError as exc:
                self._tlog_failed(exc)

    def _dispatch(self, msg: Any, now_s: float, address: tuple[Any, ...] | None) -> bool:
        """Handle one parsed item; True if it was a well-formed message (from anyone)."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if msg.reason == "Invalid signature":
                self.counters.signing_rejects += 1
            else:
                self.counters.bad_data += 1
            return False
        self.counters.received += 1
        if self._tlog is not None:
            self._write_tlog(msg.get_msgbuf())
        if msg.get_msgId() < 0:  # MAVLink_unknown
            self.counters.unknown += 1
            return True
        identity = self.identity
        if mtype == "RADIO_STATUS":  # from the radio (its own ids), not the vehicle
            if address is None or identity.address in (None, address):
                self.messages[mtype] = msg
            return True
        old_address = identity.address
        if not identity.admit(msg, mtype, address, now_s, self.status):
            return True
        if identity.address != old_address:
            self._on_vehicle_address(identity.address)
        handler = self._handlers.get(mtype)
        if handler is not None:
            handler(msg, now_s)
        self.messages[mtype] = msg
        listeners = self._listeners.get(mtype)
        if listeners:
            for callback in listeners:
                callback(msg)
        return True

    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        st = self.status
        st.last_heartbeat_s = now_s
        st.link_lost = False
        st.base_mode = msg.base_mode
        st.custom_mode = msg.custom_mode
        st.system_status = msg.system_status
        st.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        st.mode = mavutil.mode_string_v10(msg)

    def _on_sys_status(self, msg: Any, now_s: float) -> None:
        bit = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
        if msg.onboard_control_sensors_present & bit:
            self.status.prearm_ok = bool(msg.onboard_control_sensors_health & bit)

    def _on_extended_sys_state(self, msg: Any, now_s: float) -> None:
        self.status.landed_state = msg.landed_state

    def _on_statustext(self, msg: Any, now_s: float) -> None:
        text = msg.text
        if isinstance(text, bytes | bytearray):
            text = text.decode("utf-8", "replace")
        self.statustexts.append(StatusText(now_s, msg.severity, text.rstrip("\x00")))

    # -- sending ----------------------------------------------------------------------------

    def _on_sent(self, msg: Any) -> None:
        self.counters.sent += 1
        if self._tlog is not None:
            self._write_tlog(msg.get_msgbuf())

    def _write_tlog(self, frame: bytes | bytearray) -> None:
        if self._tlog_setpoints:
            self._flush_setpoint_tlog()
        usec = int(time.time() * 1.0e6) & ~3
        try:
            self._tlog.write(struct.pack(">Q", usec) + bytes(frame))  # type: ignore[union-attr]
        except (OSError, AttributeError) as exc:  # AttributeError: it failed just before
            self._tlog_failed(exc)

    def _flush_setpoint_tlog(self) -> None:
        """Write the set-points sent since the last tlog write (stamped when sent)."""
        pending, self._tlog_setpoints = self._tlog_setpoints, []
        try:
            write = self._tlog.write  # type: ignore[union-attr]
            for sent_s, frame in pending:
                write(struct.pack(">Q", int(sent_s * 1.0e6) & ~3) + frame)
        except (OSError, AttributeError) as exc:
            self._tlog_failed(exc)

    def _tlog_failed(self, exc: Exception) -> None:
        """A tlog write failed (a full disk): the tlog stops there, the link goes on.
        `tlog_error` tells the station, which warns and reports the file incomplete."""
        if isinstance(exc, OSError) and self.tlog_error is None:
            self.tlog_error = f"{self.tlog_path}: {exc.strerror or exc}"
        tlog, self._tlog = self._tlog, None
        self._tlog_setpoints = []
        if tlog is not None:
            with contextlib.suppress(OSError):
                tlog.close()

    def _target(self) -> tuple[int, int]:
        if self.vehicle is None:
            return 1, 1  # PX4's and ArduPilot's default ids
        return self.vehicle.system_id, self.vehicle.component_id

    @property
    def thrust_semantics(self) -> ThrustSemantics:
        """How the vehicle reads SET_ATTITUDE_TARGET's thrust (PX4's until it is known)."""
        vehicle = self.vehicle
        return thrust_semantics_for(vehicle.autopilot if vehicle is not None else None)

    def send_attitude_target(self, cmd: AttitudeCommandLike) -> bool:
        """`cmd` encoded in the vehicle's thrust semantics, sent (`send_setpoint`).

        Returns False (and counts `invalid_setpoints`) for a non-finite command, which is
        dropped rather than sent.
        """
        target = encode_setpoint(cmd, self.thrust_semantics)
        if target is None:
            self.counters.invalid_setpoints += 1
            return False
        return self.send_setpoint(target)

    def send_setpoint(self, target: AttitudeTarget) -> bool:
        """SET_ATTITUDE_TARGET (mask 7) as encoded by `gcs.mavlink.setpoint`."""
        ts, tc = self._target()
        mav = self._mav
        if self.signed:
            mav.set_attitude_target_send(
                self.time_boot_ms(), ts, tc, target.type_mask, target.q_ned, 0.0, 0.0, 0.0,
                target.thrust,
            )  # fmt: skip
        else:  # the same bytes without pymavlink's per-message objects (`attitude_target.py`)
            frame = target.frame(
                mav.seq, mav.srcSystem, mav.srcComponent, self.time_boot_ms(), ts, tc
            )
            self._conn.write(frame)
            mav.seq = (mav.seq + 1) % 256
            mav.total_packets_sent += 1
            mav.total_bytes_sent += len(frame)
            self.counters.sent += 1
            if self._tlog is not None:  # written at the next poll, off the command path
                self._tlog_setpoints.append((time.time(), frame))
        self.counters.setpoints_sent += 1
        self._setpoints_since_poll += 1
        return True

    def setpoint_stream_s(self, now_s: float) -> float:
        """How long set-points have been streaming without a gap (0 if not streaming)."""
        if self._stream_start_s is None or self._stream_last_s is None:
            return 0.0
        if now_s - self._stream_last_s > SETPOINT_STREAM_GAP_S:
            return 0.0
        return now_s - self._stream_start_s

    def send_odometry(
        self,
        pos_m: Sequence[float],
        quat_wxyz: Sequence[float],
        vel_m_s: Sequence[float] | None = None,
    ) -> bool:
        """Forward a mocap pose (W/B) as ODOMETRY for the vehicle's estimator.

        Pose frame LOCAL_FRD: W has an arbitrary heading, so after the NED flip it is an
        earth-fixed FRD frame. Velocity frame BODY_FRD, the one both PX4 (all versions)
        and ArduPilot accept: the world velocity, if given, is rotated into the body;
        otherwise NaN (unknown). A non-finite pose is dropped (False, counted in
        `invalid_odometry`).
        """
        p = frames.w_to_ned(pos_m)
        q_w = np.asarray(quat_wxyz, dtype=float)
        norm2 = float(q_w @ q_w)
        if not (np.isfinite(p).all() and math.isfinite(norm2) and norm2 > 0.0):
            self.counters.invalid_odometry += 1
            return False
        q_w = frames.quat_normalize(q_w)
        q = frames.quat_w_to_ned(q_w)
        if vel_m_s is None:
            v = np.full(3, math.nan)
        else:  # v_B = R(q)^T v_W, then B -> FRD
            v = frames.w_to_ned(frames.rotate(frames.quat_conj(q_w), vel_m_s))
        usec = int((self._clock() - self._t0_s) * 1.0e6)
        self._mav.odometry_send(
            usec,
            mavlink2.MAV_FRAME_LOCAL_FRD,
            mavlink2.MAV_FRAME_BODY_FRD,
            float(p[0]),
            float(p[1]),
            float(p[2]),
            [float(x) for x in q],
            float(v[0]),
            float(v[1]),
            float(v[2]),
            math.nan,
            math.nan,
            math.nan,
            _NAN21,
            _NAN21,
            0,
            mavlink2.MAV_ESTIMATOR_TYPE_VISION,
        )
        return True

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
        return self.command_long(
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, self._force_magic() if force else 0.0)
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

    # -- shutdown ---------------------------------------------------------------------------

    def _on_tcp_closed(self) -> None:
        # pymavlink calls this on every read once the peer is gone: count the event once.
        if not self._peer_closed:
            self._peer_closed = True
            self.counters.link_closed += 1

    @property
    def peer_closed(self) -> bool:
        """A TCP vehicle closed the connection (no reconnect is attempted)."""
        return self._peer_closed

    def close(self) -> None:
        """Flush and close the tlog, keep the signing timestamp, close the connection."""
        if self._closed:
            return
        self._closed = True
        if self._tlog is not None:
            if self._tlog_setpoints:
                self._flush_setpoint_tlog()
            try:
                if self._tlog is not None:
                    self._tlog.close()
            except OSError as exc:
                self._tlog_failed(exc)
            self._tlog = None
        if self.signed:
            with contextlib.suppress(OSError):
                signing.save_timestamp(self._signing_timestamp_path, self._mav.signing.timestamp)
        with contextlib.suppress(Exception):
            self._conn.close()

    def __enter__(self) -> MavLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


parse_signing_key = signing.parse_signing_key


def __getattr__(name: str) -> Any:
    # EngageSequence lives in gcs.engage (which imports this module); re-export it lazily.
    if name in ("EngageSequence", "EngageState"):
        from gcs import engage

        return getattr(engage, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "DEFAULT_SERIAL_BAUD",
    "GCS_COMPONENT_ID",
    "GCS_SYSTEM_ID",
    "LANDED_STATE_NAMES",
    "MAV_RESULT_ACCEPTED",
    "Endpoint",
    "LinkCounters",
    "LinkError",
    "MavLink",
    "PendingCommand",
    "PendingParam",
    "StatusText",
    "VehicleInfo",
    "VehicleStatus",
    "parse_endpoint",
    "parse_signing_key",
    "result_name",
]
