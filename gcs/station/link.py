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
import os
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported, or signing breaks

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs.mavlink import signing
from gcs.mavlink.endpoint import DEFAULT_SERIAL_BAUD, Endpoint, LinkError, parse_endpoint
from gcs.mavlink.link_endpoint import GCS_COMPONENT_ID, GCS_SYSTEM_ID, open_connection
from gcs.mavlink.link_records import (
    LANDED_STATE_NAMES,
    MAV_RESULT_ACCEPTED,
    LinkCounters,
    PendingCommand,
    PendingParam,
    VehicleInfo,
    VehicleStatus,
    result_name,
)
from gcs.mavlink.setpoint import (
    ThrustSemantics,
)
from gcs.mavlink.signing_key import parse_signing_key, validate_key
from gcs.mavlink.status_text import StatusText
from gcs.station.link_commands import (  # noqa: F401 (the link's constants, re-exported)
    ARDUCOPTER_MODE_GUIDED_NOGPS,
    ARDUCOPTER_MODE_LAND,
    GUID_OPTIONS_THRUST_BIT,
    MAV_RESULT_IN_PROGRESS,
    MAV_RESULT_TEMPORARILY_REJECTED,
    PX4_MAIN_MODE_OFFBOARD,
    LinkCommands,
)
from gcs.station.link_identity import AUTOPILOT_NAMES, VehicleIdentity  # noqa: F401 (re-export)
from gcs.station.link_reading import (  # noqa: F401 (the link's constants, re-exported)
    HEARTBEAT_PERIOD_S,
    LINK_LOST_AFTER_S,
    MAX_DATAGRAMS_PER_POLL,
    OTHER_SENDERS_BURST,
    OTHER_SENDERS_RATE_HZ,
    SETPOINT_STREAM_GAP_S,
    UDP_MAX_DATAGRAM_BYTES,
    LinkReading,
)
from gcs.station.link_sending import AttitudeCommandLike, LinkSending  # noqa: F401
from vehicle_sim.mavlink_datagram import DatagramParser

# --- The link ------------------------------------------------------------------------------


class MavLink(LinkReading, LinkSending, LinkCommands):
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
        key = validate_key(signing_key) if signing_key is not None else None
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
