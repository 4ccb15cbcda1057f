"""Where the simulator's sockets are bound: what it was told, and no wider.

A socket that only sends (`udpout:HOST:PORT`, the mocap stream) is bound by the kernel
on its first send to the wildcard address, so it would receive from every interface. The
simulator instead binds each sending socket to the address the route to its destination
leaves from (loopback for a loopback destination) and, for MAVLink, connects it to the
destination: the kernel then delivers only the station's own datagrams to it.
"""

from __future__ import annotations

import socket
from typing import Any

from pymavlink import mavutil


def source_address_for(host: str, port: int, family: int = socket.AF_INET) -> str:
    """The local IP the kernel sends from to reach (host, port)."""
    with socket.socket(family, socket.SOCK_DGRAM) as probe:
        probe.connect((host, port))  # UDP: picks the route, sends nothing
        return probe.getsockname()[0]


def pin_udpout(conn: Any) -> None:
    """Bind a pymavlink `udpout` link to its route's source address and connect it."""
    if not isinstance(conn, mavutil.mavudp) or conn.udp_server or conn.broadcast:
        return
    host, port = conn.destination_addr
    ip = socket.gethostbyname(host)
    conn.destination_addr = (ip, port)
    conn.resolved_destination_addr = ip  # pymavlink would resolve it again on each write
    conn.port.bind((source_address_for(ip, port), 0))
    conn.port.connect((ip, port))
