"""Opening the link: pymavlink connection strings checked and opened, errors in one line.

Every pymavlink kind is accepted (udpin, udpout, udp, udpbcast, tcp, tcpin, serial device
with baud rate); anything that cannot be opened is a `LinkError` whose text the CLI
prints as is.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import re
import socket
import stat

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported, or signing breaks

from pymavlink import mavutil

from gcs.mavlink.endpoint import LISTENING_KINDS, Endpoint

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190
DEFAULT_SERIAL_BAUD = 115200  # pymavlink's default


class LinkError(Exception):
    """A link that cannot be opened; `str(err)` is one line meant for the user."""


# --- Connection strings ------------------------------------------------------------------

_NET_SCHEMES = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
_CONN_HELP = (
    "expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
    "or a serial device such as /dev/ttyUSB0:921600"
)
_SERIAL_RE = re.compile(r"^(?P<dev>.+?)(?:[:,](?P<baud>\d+))?$")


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
    lowest = 0 if scheme in LISTENING_KINDS else 1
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


UDP_RECEIVE_BUFFER_BYTES = 1 << 20


class ExclusiveUdpIn(mavutil.mavudp):
    """pymavlink's listening UDP link, on a socket bound without SO_REUSEADDR.

    pymavlink binds `udpin` sockets with SO_REUSEADDR. On Linux a second socket that sets
    it too can then bind the same port while the station runs, and receive the vehicle's
    datagrams in its place. Bound without it, the port is the station's alone: any later
    bind of it (with or without SO_REUSEADDR, on the same or the wildcard address) fails.
    """

    def __init__(self, host: str, port: int, **ids: int) -> None:
        # As a sender pymavlink makes the socket and leaves it unbound (on POSIX); it is
        # replaced by ours, then the link behaves as pymavlink's udpin in every other way.
        super().__init__(f"{host}:{port}", input=False, **ids)
        self.port.close()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            if exc.errno == errno.EADDRINUSE:
                raise OSError(
                    exc.errno, f"UDP port {port} is already in use (another ground station?)"
                ) from None
            raise
        mavutil.set_close_on_exec(sock.fileno())
        # Room for what arrives during a host pause, junk included (capped by rmem_max).
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)
        sock.setblocking(False)
        self.port = sock
        self.fd = sock.fileno()
        self.udp_server = True


TCP_CONNECT_TIMEOUT_S = 5.0


def _connect_tcp(address: str, ids: dict[str, int]) -> mavutil.mavtcp:
    # pymavlink connects a blocking socket: bound the wait for a vehicle that never answers.
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(TCP_CONNECT_TIMEOUT_S)
    try:
        return mavutil.mavtcp(address, retries=0, reconnect_delay=0.2, **ids)
    finally:
        socket.setdefaulttimeout(previous)


def open_connection(endpoint: Endpoint, conn: str) -> mavutil.mavfile:
    """Open a parsed endpoint as system 255 / component 190; LinkError on failure."""
    ids = {"source_system": GCS_SYSTEM_ID, "source_component": GCS_COMPONENT_ID}
    # pymavlink prints reconnect chatter ("sleeping", "EOF on TCP socket") to stdout.
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            if endpoint.kind == "serial":
                return mavutil.mavserial(endpoint.device, baud=endpoint.baud, **ids)
            # pymavlink resolves UDP hosts lazily and drops send errors: resolve now.
            host = socket.gethostbyname(endpoint.host)
            address = f"{host}:{endpoint.port}"
            if endpoint.kind in ("udpin", "udp"):
                return ExclusiveUdpIn(host, endpoint.port, **ids)
            if endpoint.kind == "tcp":
                return _connect_tcp(address, ids)
            if endpoint.kind == "tcpin":
                return mavutil.mavtcpin(address, **ids)
            return mavutil.mavudp(
                address, input=False, broadcast=endpoint.kind == "udpbcast", **ids
            )
        except Exception as exc:  # socket.gaierror, OSError, serial.SerialException
            reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
            raise LinkError(f"cannot open link {conn!r}: {reason}") from None
