"""The ground station's MAVLink link to the vehicle (`specs/mavlink.md`).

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
import errno
import io
import math
import os
import re
import socket
import stat
import struct
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported, or signing breaks

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from gcs import signing
from motion_capture import frames

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190
HEARTBEAT_PERIOD_S = 1.0
LINK_LOST_AFTER_S = 3.0
# A set-point stream with a gap longer than this counts as broken (PX4 wants > 2 Hz).
SETPOINT_STREAM_GAP_S = 0.5
DEFAULT_SERIAL_BAUD = 115200  # pymavlink's default

# SET_ATTITUDE_TARGET type_mask: ignore the three body rates -> attitude + thrust.
ATTITUDE_THRUST_TYPE_MASK = 7

AUTOPILOT_NAMES = {
    mavlink2.MAV_AUTOPILOT_PX4: "px4",
    mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot",
}
# Heartbeats of these MAV_TYPEs never come from the vehicle we fly.
_NOT_A_VEHICLE_TYPES = frozenset(
    {
        mavlink2.MAV_TYPE_GCS,
        mavlink2.MAV_TYPE_GIMBAL,
        mavlink2.MAV_TYPE_ADSB,
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_TYPE_CAMERA,
        mavlink2.MAV_TYPE_ANTENNA_TRACKER,
    }
)

PX4_MAIN_MODE_OFFBOARD = 6
ARDUCOPTER_MODE_GUIDED_NOGPS = 20
ARDUCOPTER_MODE_LAND = 9
# ArduPilot GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate.
GUID_OPTIONS_THRUST_BIT = 8
PX4_FORCE_ARM_MAGIC = 21196
ARDUPILOT_FORCE_ARM_MAGIC = 2989

MAV_RESULT_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
MAV_RESULT_TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
MAV_RESULT_IN_PROGRESS = mavlink2.MAV_RESULT_IN_PROGRESS

LANDED_STATE_NAMES = {0: "undefined", 1: "on_ground", 2: "in_air", 3: "takeoff", 4: "landing"}

_INT_PARAM_TYPES = frozenset(
    {
        mavlink2.MAV_PARAM_TYPE_UINT8,
        mavlink2.MAV_PARAM_TYPE_INT8,
        mavlink2.MAV_PARAM_TYPE_UINT16,
        mavlink2.MAV_PARAM_TYPE_INT16,
        mavlink2.MAV_PARAM_TYPE_UINT32,
        mavlink2.MAV_PARAM_TYPE_INT32,
    }
)
_NAN21 = [math.nan] + [0.0] * 20


class LinkError(Exception):
    """A link that cannot be opened; `str(err)` is one line meant for the user."""


class AttitudeCommandLike(Protocol):
    """What `send_attitude_target` reads from `gcs.control.types.AttitudeCommand`."""

    t_s: float
    quat_wxyz: Any
    thrust_norm: float
    thrust_norm_level: float


# --- Connection strings ------------------------------------------------------------------

_NET_SCHEMES = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
_LISTENING_SCHEMES = ("udpin", "udp", "tcpin")
_CONN_HELP = (
    "expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
    "or a serial device such as /dev/ttyUSB0:921600"
)
_SERIAL_RE = re.compile(r"^(?P<dev>.+?)(?:[:,](?P<baud>\d+))?$")


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string: a network endpoint or a serial device."""

    kind: str  # one of _NET_SCHEMES, or "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def listening(self) -> bool:
        return self.kind in _LISTENING_SCHEMES


def parse_endpoint(conn: str) -> Endpoint:
    """Check a pymavlink connection string; LinkError naming what is wrong."""
    text = conn.strip()
    if not text:
        raise LinkError(f"empty connection string; {_CONN_HELP}")
    scheme, sep, rest = text.partition(":")
    if sep and scheme.lower() in _NET_SCHEMES:
        return _parse_net(text, scheme.lower(), rest)
    if _looks_like_serial(text):
        return _parse_serial(text)
    if sep and re.fullmatch(r"[A-Za-z0-9.\-]+:\d+", text):
        # pymavlink reads a bare HOST:PORT as a listening UDP endpoint.
        return _parse_net(text, "udp", text)
    raise LinkError(f"bad connection string {conn!r}: {_CONN_HELP}")


def _looks_like_serial(text: str) -> bool:
    return text.startswith("/") or re.match(r"^(COM\d+|\\\\\.\\)", text, re.IGNORECASE) is not None


def _parse_net(conn: str, scheme: str, rest: str) -> Endpoint:
    if rest.startswith("["):
        raise LinkError(f"bad connection string {conn!r}: pymavlink links are IPv4 only")
    host, sep, port_text = rest.rpartition(":")
    if not sep or not host or ":" in host:
        raise LinkError(f"bad connection string {conn!r}: expected {scheme}:HOST:PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkError(
            f"bad connection string {conn!r}: port {port_text!r} is not a number"
        ) from None
    lowest = 0 if scheme in _LISTENING_SCHEMES else 1
    if not lowest <= port <= 65535:
        raise LinkError(f"bad connection string {conn!r}: port must be in {lowest}..65535")
    return Endpoint(kind=scheme, host=host, port=port)


def _parse_serial(conn: str) -> Endpoint:
    match = _SERIAL_RE.match(conn)
    assert match is not None  # the pattern matches every non-empty string
    device = match.group("dev")
    baud = int(match.group("baud")) if match.group("baud") else DEFAULT_SERIAL_BAUD
    if baud <= 0:
        raise LinkError(f"bad connection string {conn!r}: baud rate must be positive")
    if device.startswith("/"):
        if not os.path.exists(device):
            raise LinkError(f"serial device {device} does not exist (connection {conn!r})")
        mode = os.stat(device).st_mode
        if not stat.S_ISCHR(mode):
            raise LinkError(f"{device} is not a serial device (connection {conn!r})")
    return Endpoint(kind="serial", device=device, baud=baud)


def _check_udp_port_free(host: str, port: int) -> None:
    # pymavlink binds with SO_REUSEADDR, which on Linux lets a second station bind the same
    # UDP port and silently share (or lose) the vehicle's datagrams; a plain bind detects it.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise OSError(
                    exc.errno, f"UDP port {port} is already in use (another ground station?)"
                ) from None
            raise


def _open(endpoint: Endpoint, conn: str) -> mavutil.mavfile:
    ids = {"source_system": GCS_SYSTEM_ID, "source_component": GCS_COMPONENT_ID}
    # pymavlink prints reconnect chatter ("sleeping", "EOF on TCP socket") to stdout.
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            if endpoint.kind == "serial":
                return mavutil.mavserial(endpoint.device, baud=endpoint.baud, **ids)
            # pymavlink resolves UDP hosts lazily and drops send errors: resolve now.
            host = socket.gethostbyname(endpoint.host)
            address = f"{host}:{endpoint.port}"
            if endpoint.kind in ("udpin", "udp") and endpoint.port != 0:
                _check_udp_port_free(host, endpoint.port)
            if endpoint.kind == "tcp":
                return mavutil.mavtcp(address, retries=0, reconnect_delay=0.2, **ids)
            if endpoint.kind == "tcpin":
                return mavutil.mavtcpin(address, **ids)
            return mavutil.mavudp(
                address,
                input=endpoint.kind in ("udpin", "udp"),
                broadcast=endpoint.kind == "udpbcast",
                **ids,
            )
        except Exception as exc:  # socket.gaierror, OSError, serial.SerialException
            reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
            raise LinkError(f"cannot open link {conn!r}: {reason}") from None


# --- What the link knows about the vehicle -----------------------------------------------


@dataclass(frozen=True)
class VehicleInfo:
    """The vehicle found from its first heartbeat."""

    autopilot: str  # "px4" | "ardupilot" | "generic"
    system_id: int
    component_id: int
    mav_type: int
    autopilot_id: int


@dataclass
class VehicleStatus:
    """Latest state reported by the vehicle; times are the loop's `now_s` at reception."""

    armed: bool = False
    mode: str = "UNKNOWN"
    custom_mode: int = 0
    base_mode: int = 0
    system_status: int = 0
    landed_state: int = 0  # MAV_LANDED_STATE (EXTENDED_SYS_STATE); 0 = undefined
    last_heartbeat_s: float | None = None
    link_lost: bool = False  # a heartbeat was seen, then none for LINK_LOST_AFTER_S

    def heartbeat_age_s(self, now_s: float) -> float:
        if self.last_heartbeat_s is None:
            return math.inf
        return now_s - self.last_heartbeat_s

    @property
    def landed_state_name(self) -> str:
        return LANDED_STATE_NAMES.get(self.landed_state, f"state({self.landed_state})")


@dataclass
class LinkCounters:
    sent: int = 0
    received: int = 0
    bad_data: int = 0  # malformed bytes and frames (CRC, length), signing rejects excluded
    signing_rejects: int = 0  # unsigned / badly signed / replayed packets dropped
    unknown: int = 0  # well-framed messages of ids outside the dialect
    foreign: int = 0  # messages from systems other than the vehicle, ignored
    heartbeats_sent: int = 0
    setpoints_sent: int = 0
    invalid_setpoints: int = 0  # non-finite commands, dropped instead of sent
    invalid_odometry: int = 0  # non-finite poses, dropped instead of sent
    command_retries: int = 0
    command_timeouts: int = 0
    param_retries: int = 0
    param_timeouts: int = 0
    link_closed: int = 0  # TCP peer closed the connection


def result_name(result: int | None) -> str:
    if result is None:
        return "NO_ACK"
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry else f"RESULT_{result}"


@dataclass(eq=False)
class PendingCommand:
    """A COMMAND_LONG in flight. `done` once ACKed (any result) or timed out."""

    command: int
    params: tuple[float, ...]
    timeout_s: float
    retries: int
    attempts: int = 1
    deadline_s: float | None = None  # set by the first poll after sending
    done: bool = False
    result: int | None = None  # MAV_RESULT, None until ACKed
    progress: int = 0
    timed_out: bool = False

    @property
    def accepted(self) -> bool:
        return self.done and self.result == MAV_RESULT_ACCEPTED

    @property
    def result_name(self) -> str:
        return "TIMEOUT" if self.timed_out else result_name(self.result)


@dataclass(eq=False)
class PendingParam:
    """A PARAM_SET or PARAM_REQUEST_READ waiting for its PARAM_VALUE."""

    name: str
    requested: float | None  # the value asked for (None for a read)
    param_type: int
    timeout_s: float
    retries: int
    attempts: int = 1
    deadline_s: float | None = None
    done: bool = False
    value: float | None = None
    timed_out: bool = False

    @property
    def accepted(self) -> bool:
        """Read: a value arrived. Set: the vehicle confirmed the requested value."""
        if not self.done or self.value is None:
            return False
        if self.requested is None:
            return True
        return math.isclose(self.value, self.requested, rel_tol=1e-6, abs_tol=1e-6)


@dataclass(frozen=True)
class StatusText:
    t_s: float
    severity: int
    text: str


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
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        key = signing.validate_key(signing_key) if signing_key is not None else None
        self.endpoint = parse_endpoint(conn)
        self.conn_str = conn
        self._clock = clock
        self._t0_s = clock()
        self._conn = _open(self.endpoint, conn)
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

        self.counters = LinkCounters()
        self.vehicle: VehicleInfo | None = None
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
        }

    # -- properties -----------------------------------------------------------------------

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
        if self.vehicle is not None and self.vehicle.autopilot == "ardupilot":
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
                self._mav.buf, self._mav.buf_index = bytearray(), 0
                self.counters.bad_data += 1
                continue
            if msgs:
                for msg in msgs:
                    self._dispatch(msg, now_s)
                n_read += len(msgs)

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
            self._tlog.flush()

    def _dispatch(self, msg: Any, now_s: float) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if msg.reason == "Invalid signature":
                self.counters.signing_rejects += 1
            else:
                self.counters.bad_data += 1
            return
        self.counters.received += 1
        if self._tlog is not None:
            self._write_tlog(msg.get_msgbuf())
        if msg.get_msgId() < 0:  # MAVLink_unknown
            self.counters.unknown += 1
            return
        if mtype == "RADIO_STATUS":  # from the radio (its own ids), not the vehicle
            self.messages[mtype] = msg
            return
        vehicle = self.vehicle
        if vehicle is not None:
            if msg.get_srcSystem() != vehicle.system_id:
                self.counters.foreign += 1
                return
            if mtype == "HEARTBEAT" and msg.get_srcComponent() != vehicle.component_id:
                return  # a camera, gimbal or companion on the vehicle
        elif mtype != "HEARTBEAT":
            return
        handler = self._handlers.get(mtype)
        if handler is not None:
            handler(msg, now_s)
            if self.vehicle is None:
                return  # not a vehicle heartbeat
        self.messages[mtype] = msg
        listeners = self._listeners.get(mtype)
        if listeners:
            for callback in listeners:
                callback(msg)

    def _on_heartbeat(self, msg: Any, now_s: float) -> None:
        if self.vehicle is None:
            if not _is_vehicle_heartbeat(msg):
                return
            self.vehicle = VehicleInfo(
                autopilot=AUTOPILOT_NAMES.get(msg.autopilot, "generic"),
                system_id=msg.get_srcSystem(),
                component_id=msg.get_srcComponent(),
                mav_type=msg.type,
                autopilot_id=msg.autopilot,
            )
        st = self.status
        st.last_heartbeat_s = now_s
        st.link_lost = False
        st.base_mode = msg.base_mode
        st.custom_mode = msg.custom_mode
        st.system_status = msg.system_status
        st.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        st.mode = mavutil.mode_string_v10(msg)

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
        usec = int(time.time() * 1.0e6) & ~3
        self._tlog.write(struct.pack(">Q", usec) + bytes(frame))

    def _target(self) -> tuple[int, int]:
        if self.vehicle is None:
            return 1, 1  # PX4's and ArduPilot's default ids
        return self.vehicle.system_id, self.vehicle.component_id

    def send_attitude_target(self, cmd: AttitudeCommandLike) -> bool:
        """SET_ATTITUDE_TARGET (mask 7): attitude in NED/FRD and the autopilot's thrust.

        Returns False (and counts `invalid_setpoints`) for a non-finite command, which is
        dropped rather than sent.
        """
        thrust = float(getattr(cmd, self.thrust_field))
        q = np.asarray(cmd.quat_wxyz, dtype=float)
        norm2 = float(q @ q)
        if not (math.isfinite(thrust) and math.isfinite(norm2) and norm2 > 0.0):
            self.counters.invalid_setpoints += 1
            return False
        q_ned = frames.quat_w_to_ned(frames.quat_normalize(q))
        thrust = min(1.0, max(0.0, thrust))
        ts, tc = self._target()
        self._mav.set_attitude_target_send(
            self.time_boot_ms(),
            ts,
            tc,
            ATTITUDE_THRUST_TYPE_MASK,
            [float(q_ned[0]), float(q_ned[1]), float(q_ned[2]), float(q_ned[3])],
            0.0,
            0.0,
            0.0,
            thrust,
        )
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
        """Forward a mocap pose (W/B) as ODOMETRY in LOCAL_FRD for the vehicle's estimator.

        W has an arbitrary heading, so after the NED flip it is an earth-fixed FRD frame;
        velocity (if given) is in the same frame, otherwise NaN (unknown). A non-finite
        pose is dropped (False, counted in `invalid_odometry`).
        """
        p = frames.w_to_ned(pos_m)
        q_w = np.asarray(quat_wxyz, dtype=float)
        norm2 = float(q_w @ q_w)
        if not (np.isfinite(p).all() and math.isfinite(norm2) and norm2 > 0.0):
            self.counters.invalid_odometry += 1
            return False
        q = frames.quat_w_to_ned(frames.quat_normalize(q_w))
        v = frames.w_to_ned(vel_m_s) if vel_m_s is not None else np.full(3, math.nan)
        usec = int((self._clock() - self._t0_s) * 1.0e6)
        self._mav.odometry_send(
            usec,
            mavlink2.MAV_FRAME_LOCAL_FRD,
            mavlink2.MAV_FRAME_LOCAL_FRD,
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
        if param_type in _INT_PARAM_TYPES and self._bytewise_params():
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return float(value)

    def _decode_param(self, wire: float, param_type: int) -> float:
        if param_type in _INT_PARAM_TYPES and self._bytewise_params():
            return float(struct.unpack("<i", struct.pack("<f", wire))[0])
        return float(wire)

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
            self._tlog.close()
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


def _is_vehicle_heartbeat(msg: Any) -> bool:
    """An autopilot's heartbeat (not a GCS, gimbal, camera... nor system 0)."""
    if msg.get_srcSystem() == 0 or msg.get_srcComponent() != mavlink2.MAV_COMP_ID_AUTOPILOT1:
        return False
    if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
        return False
    return msg.type not in _NOT_A_VEHICLE_TYPES


parse_signing_key = signing.parse_signing_key


def __getattr__(name: str) -> Any:
    # EngageSequence lives in gcs.engage (which imports this module); re-export it lazily.
    if name in ("EngageSequence", "EngageState"):
        from gcs import engage

        return getattr(engage, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
