"""Mocap senders as users write them: `IP`, `IP:PORT`, `[IPV6]:PORT`, and the source filter."""

from __future__ import annotations

import ipaddress

from gcs.mavlink.endpoint import parse_host_port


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
