"""One MAVLink link of the simulated vehicle: its connection, its stream schedule, and
reading it without blocking.

A UDP link is read datagram by datagram (`vehicle_sim.mavlink_datagram`): a partial frame
in one datagram never swallows the next, so junk cannot delay a command by more than the
time it takes to read it. A listening UDP link answers the first sender of a valid frame
only (the station); a `udpout` link is pinned to its station (`vehicle_sim.link_binding`).
"""

from __future__ import annotations

import socket
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil

from vehicle_sim.link_binding import pin_udpout
from vehicle_sim.mavlink_datagram import DatagramParser

MAX_MESSAGES_PER_POLL = 500
MAX_DATAGRAMS_PER_POLL = 256
UDP_MAX_DATAGRAM_BYTES = 65535
UDP_RECEIVE_BUFFER_BYTES = 4 << 20


@dataclass
class Link:
    """One pymavlink connection and its own stream schedule."""

    url: str
    conn: Any
    intervals_s: dict[int, float | None] = field(default_factory=dict)
    next_due_s: dict[int, float] = field(default_factory=dict)
    received: int = 0
    bad_data: int = 0
    parser: DatagramParser | None = None  # UDP links: parsed datagram by datagram
    peer: tuple[Any, ...] | None = None  # a listening UDP link's station, once it spoke

    @classmethod
    def around(cls, url: str, conn: Any) -> Link:
        """The link of an open connection; a UDP one pinned and read datagram by datagram."""
        link = cls(url, conn)
        if isinstance(conn, mavutil.mavudp):
            try:
                pin_udpout(conn)
            except Exception:  # unresolvable host, port out of range
                conn.close()
                raise
            link.parser = DatagramParser(conn.mav)
            # Room for a burst (the kernel caps it at net.core.rmem_max).
            conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER_BYTES)
        return link

    def read(self, counters: Counter[str]) -> list[Any]:
        """Every message waiting, in order, without blocking; junk counted in `counters`."""
        if self.parser is not None:
            return self._read_datagrams(counters)
        out = []
        for _ in range(MAX_MESSAGES_PER_POLL):
            try:
                msg = self.conn.recv_msg()
            except Exception:  # a broken link must not stop the vehicle
                counters["link_errors"] += 1
                break
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                self.bad_data += 1
                counters["bad_data"] += 1
                continue
            self.received += 1
            out.append(msg)
        return out

    def _read_datagrams(self, counters: Counter[str]) -> list[Any]:
        conn = self.conn
        sock = conn.port
        parse = self.parser.parse  # type: ignore[union-attr]
        out = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, address = sock.recvfrom(UDP_MAX_DATAGRAM_BYTES)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                break  # nothing pending, or the station not listening (yet, or any more)
            except OSError:
                counters["link_errors"] += 1
                break
            if conn.udp_server and self.peer is not None and address != self.peer:
                counters["other_senders"] += 1
                continue
            result = parse(data)
            if result.truncated:
                counters["truncated"] += 1
            bad = result.parse_errors
            for msg in result.messages:
                if msg.get_type() == "BAD_DATA":
                    bad += 1
                    continue
                self.received += 1
                out.append(msg)
                if conn.udp_server and self.peer is None:
                    self.peer = address  # the station: the only one this link answers
                    conn.clients = {address}
                    conn.clients_last_alive = {address: 0.0}
            if bad:
                self.bad_data += bad
                counters["bad_data"] += bad
        return out

    def set_interval(self, msg_id: int, interval_s: float | None, t_s: float) -> None:
        self.intervals_s[msg_id] = interval_s
        if interval_s is not None:
            self.next_due_s[msg_id] = t_s
        else:
            self.next_due_s.pop(msg_id, None)


@dataclass
class ReceivedMessage:
    """A MAVLink message and the link it came in on, held for the link latency."""

    link: Link
    msg: Any
