"""Endpoints as users write them: a MAVLink connection string or a UDP `HOST:PORT`.

Every pymavlink kind is accepted (udpin, udpout, udp, udpbcast, tcp, tcpin, serial device
with baud rate); a string that names none is a `LinkError` of one line.

One `Endpoint` for the station's and the simulator's MAVLink links (`parse_endpoint`), the
Vicon stream's sockets and the simulator's mocap output: what kind of link, the host and
port or the serial device, and once resolved, the socket address to bind or send to.
"""

from __future__ import annotations

import os
import re
import socket
import stat
from dataclasses import dataclass

# pymavlink link kinds that wait for the other side to speak first.
LISTENING_KINDS = ("udpin", "udp", "tcpin")
DEFAULT_SERIAL_BAUD = 115200  # pymavlink's default


@dataclass(frozen=True)
class Endpoint:
    """A parsed endpoint: `kind` is a pymavlink scheme (udpin, udpout, udp, udpbcast, tcp,
    tcpin) or "serial"; `family` and `sockaddr` are set once a UDP address is resolved."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    text: str = ""
    family: int = 0
    sockaddr: tuple = ()

    @property
    def listening(self) -> bool:
        return self.kind in LISTENING_KINDS


class LinkError(Exception):
    """A link that cannot be opened; `str(err)` is one line meant for the user."""


# --- Connection strings ------------------------------------------------------------------

NET_KINDS = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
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
    if sep and scheme.lower() in NET_KINDS:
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


def parse_host_port(text: str) -> tuple[str, int]:
    """("host", port) from `HOST:PORT` or `[IPV6]:PORT`; ValueError with a one-line reason."""
    text = text.strip()
    if text.startswith("["):
        host, sep, rest = text[1:].partition("]")
        if not sep or not rest.startswith(":"):
            raise ValueError(f"bad address {text!r}: write IPv6 as [ADDR]:PORT, e.g. [::1]:51001")
        port_text = rest[1:]
    else:
        host, sep, port_text = text.rpartition(":")
        if not sep:
            raise ValueError(f"bad address {text!r}: expected HOST:PORT, e.g. 0.0.0.0:51001")
        if ":" in host:
            raise ValueError(f"bad address {text!r}: write IPv6 as [ADDR]:PORT, e.g. [::1]:51001")
    if not host:
        raise ValueError(f"bad address {text!r}: the host is missing (e.g. 0.0.0.0:51001)")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"bad address {text!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"bad address {text!r}: port {port} is not in 0..65535")
    return host, port


def resolve_udp(text: str, *, passive: bool = False) -> Endpoint:
    """The first UDP endpoint `text` resolves to (names are looked up once, here)."""
    host, port = parse_host_port(text)
    try:
        infos = socket.getaddrinfo(
            host, port, type=socket.SOCK_DGRAM, flags=socket.AI_PASSIVE if passive else 0
        )
    except (socket.gaierror, UnicodeError) as exc:
        raise ValueError(f"bad address {text!r}: cannot resolve {host!r} ({exc})") from None
    family, _, _, _, sockaddr = infos[0]
    kind = "udpin" if passive else "udpout"
    return Endpoint(kind, sockaddr[0], sockaddr[1], text=text, family=family, sockaddr=sockaddr)
