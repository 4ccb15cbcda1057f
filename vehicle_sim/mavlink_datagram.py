"""pymavlink's parser fed one UDP datagram at a time.

A UDP datagram carries whole MAVLink frames: a frame never continues in the next
datagram. pymavlink's `MAVLink.parse_char` keeps its buffer across calls, as a byte
stream needs, so a datagram ending inside a frame (a two-byte `\\xfd\\xff`, a truncated
or length-corrupted frame) would wait for up to 280 more bytes and swallow the next
datagrams whole: a sender of tiny fragments makes the receiver deaf. `DatagramParser`
runs pymavlink's own parser (framing, CRC, signing) over each datagram, then drops what
is left unfinished, so every datagram is read on its own.

Both the station's link and the simulator's vehicle use it; it lives with the simulator
because the simulator never imports the station.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

# At most this many frames are taken from one datagram (a 64 KiB datagram of minimal
# frames is ~5,000; a real one holds a few): what is past it is dropped as truncated.
MAX_FRAMES_PER_DATAGRAM = 512


@dataclass
class DatagramResult:
    """What one datagram held."""

    messages: list[Any] = field(default_factory=list)  # BAD_DATA items included
    truncated: bool = False  # it ended inside a frame (or held too many): the rest dropped
    parse_errors: int = 0  # exceptions raised by the parser (counted as bad data)


class DatagramParser:
    """Parse datagrams with `mav` (a pymavlink `MAVLink`), resynchronised after each one."""

    def __init__(self, mav: Any) -> None:
        self.mav = mav
        self._idle_expected_length = mav.expected_length

    def parse(self, data: bytes) -> DatagramResult:
        mav = self.mav
        result = DatagramResult()
        messages = result.messages
        try:
            msg = mav.parse_char(data)
            while msg is not None:
                messages.append(msg)
                if len(messages) >= MAX_FRAMES_PER_DATAGRAM:
                    break
                msg = mav.parse_char(b"")
        except Exception:  # robust parsing turns bad frames into BAD_DATA; this is the rest
            result.parse_errors += 1
        if mav.buf_len() > 0:
            result.truncated = True
        self.reset()
        return result

    def reset(self) -> None:
        """Forget any partial frame: the next bytes start a new frame search."""
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = self._idle_expected_length
        mav.have_prefix_error = False


class DatagramEndpoint:
    """One UDP socket speaking MAVLink datagram by datagram: `udpin:HOST:PORT` binds and
    answers whoever spoke last, `udpout:HOST:PORT` sends to that address.

    For the small side links (the knock link); the vehicle links keep pymavlink's
    connections, which also carry serial and TCP.
    """

    def __init__(self, url: str, src_system: int, src_component: int) -> None:
        import socket

        from pymavlink.dialects.v20 import common as mavlink

        scheme, _, rest = url.partition(":")
        host, sep, port_text = rest.rpartition(":")
        if scheme not in ("udpin", "udpout") or not sep or not port_text.isdigit():
            raise ValueError(f"expected udpin:HOST:PORT or udpout:HOST:PORT, got {url!r}")
        host = host.strip("[]")
        address = (host, int(port_text))
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            if scheme == "udpin":
                self.sock.bind(address)
                self.peer: tuple | None = None
            else:
                self.peer = address
            self.sock.setblocking(False)
        except OSError:
            self.sock.close()
            raise
        self.mav = mavlink.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
        self.mav.robust_parsing = True
        self._parser = DatagramParser(mavlink.MAVLink(None))
        self._parser.mav.robust_parsing = True
        self._fixed_peer = scheme == "udpout"
        self.bad_data = 0

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()[:2]

    def fileno(self) -> int:
        return self.sock.fileno()

    def receive(self, max_datagrams: int) -> list[Any]:
        """The messages of up to `max_datagrams` queued datagrams (bad ones counted)."""
        out: list[Any] = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # an ICMP port-unreachable from a udpout peer not up yet
                continue
            result = self._parser.parse(data)
            good = [m for m in result.messages if m.get_type() != "BAD_DATA"]
            bad = len(result.messages) - len(good) + result.parse_errors + int(result.truncated)
            self.bad_data += bad
            if not good and not result.messages and not result.truncated:
                self.bad_data += 1  # nothing MAVLink in it at all
            if good and not self._fixed_peer:
                self.peer = addr
            out.extend(good)
        return out

    def send(self, msg: Any) -> bool:
        """Pack and send one message to the peer; False with no peer yet or on error."""
        if self.peer is None:
            return False
        try:
            self.sock.sendto(msg.pack(self.mav), self.peer)
        except OSError:
            return False
        return True

    def send_bytes(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self.sock.sendto(data, self.peer)
        except OSError:
            return False
        return True

    def close(self) -> None:
        self.sock.close()
