"""UDP endpoints as users write them: `HOST:PORT`, `[IPV6]:PORT`, and source filters."""

from __future__ import annotations

import ipaddress
import socket
from dataclasses import dataclass


@dataclass(frozen=True)
class Endpoint:
    """A resolved UDP endpoint: address family and the socket address to bind or send to."""

    family: int
    sockaddr: tuple
    text: str

    @property
    def host(self) -> str:
        return self.sockaddr[0]

    @property
    def port(self) -> int:
        return self.sockaddr[1]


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
    return Endpoint(family, sockaddr, text)


def parse_source(text: str) -> tuple[str, int | None]:
    """(IP, port or None) of a sender: `IP`, `IP:PORT`, `[IPV6]`, `[IPV6]:PORT` or bare IPv6."""
    text = text.strip()
    if text.startswith("[") and "]:" in text:
        host, port = parse_host_port(text)
        return host, port
    if text.count(":") == 1:
        host, port = parse_host_port(text)
        return host, port
    return text.strip("[]"), None


class SourceFilter:
    """Accepts datagrams from one IP address (IPv4 also in its IPv4-mapped IPv6 form), and
    from one port of it when the source is written `IP:PORT` (`parse_source`)."""

    def __init__(self, source: str) -> None:
        try:
            host, self.port = parse_source(source)
        except ValueError as exc:
            raise ValueError(f"bad source {source!r}: {exc}") from None
        try:
            self.address = ipaddress.ip_address(host)
        except ValueError:
            raise ValueError(f"bad source {source!r}: expected an IP address or IP:PORT") from None
        self._fast = {str(self.address)}
        if isinstance(self.address, ipaddress.IPv4Address):
            self._fast.add(f"::ffff:{self.address}")
        elif self.address.ipv4_mapped is not None:
            self._fast.add(str(self.address.ipv4_mapped))

    def accepts(self, host: str, port: int | None = None) -> bool:
        if self.port is not None and port is not None and port != self.port:
            return False
        if host in self._fast:
            return True
        try:
            other = ipaddress.ip_address(host.split("%", 1)[0])
        except ValueError:
            return False
        if isinstance(other, ipaddress.IPv6Address) and other.ipv4_mapped is not None:
            other = other.ipv4_mapped
        mine = self.address
        if isinstance(mine, ipaddress.IPv6Address) and mine.ipv4_mapped is not None:
            mine = mine.ipv4_mapped
        return other == mine
