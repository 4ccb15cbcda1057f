"""Opening the link: a parsed connection string (`gcs.mavlink.endpoint.parse_endpoint`)
opened with pymavlink; anything that cannot be opened is a `LinkError` whose text the CLI
prints as is.
"""

from __future__ import annotations

import contextlib
import errno
import io
import os
import socket

os.environ["MAVLINK20"] = "1"  # before pymavlink.mavutil is imported, or signing breaks

from pymavlink import mavutil

from gcs.mavlink.endpoint import Endpoint, LinkError

GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190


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
