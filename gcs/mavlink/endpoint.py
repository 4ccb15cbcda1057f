"""Endpoints as users write them: a MAVLink connection string or a UDP `HOST:PORT`.

One `Endpoint` for the station's MAVLink link (`gcs.link_endpoint.parse_endpoint`), the
Vicon stream's sockets and the simulator's mocap output: what kind of link, the host and
port or the serial device, and once resolved, the socket address to bind or send to.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass

# pymavlink link kinds that wait for the other side to speak first.
LISTENING_KINDS = ("udpin", "udp", "tcpin")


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
