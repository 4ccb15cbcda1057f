"""Receiving the Vicon object stream: a non-blocking UDP socket around a pure stream tracker.

`StreamTracker` is the clock- and socket-free core: it filters by source, decodes,
counts, and follows the frame numbers. `ViconReceiver` is the thin shell that drains a
socket into it on each `poll()` and returns the newest frame. Both never raise on bad
data: a malformed datagram is counted and dropped, and the valid ones around it decode.

Frame numbers are uint32 and compared modulo 2**32: a step forward of d < 2**31 counts
d - 1 lost frames; a step backwards is a restart (counted, and the stream resyncs to the
new numbers); the same number again is a duplicate (counted and dropped).
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Protocol, runtime_checkable

from motion_capture.addresses import Endpoint, SourceFilter, resolve_udp
from motion_capture.vicon_udp import (
    DEFAULT_PORT,
    MAX_DATAGRAM_BYTES,
    MalformedDatagram,
    ViconFrame,
    decode,
)

DEFAULT_BIND = f"0.0.0.0:{DEFAULT_PORT}"
_HALF_RANGE = 1 << 31
_U32 = 0xFFFFFFFF


@dataclass
class ReceiverCounters:
    """Datagrams seen so far. received = decoded + malformed + filtered."""

    received: int = 0
    decoded: int = 0
    malformed: int = 0
    filtered: int = 0
    lost: int = 0
    restarts: int = 0
    duplicates: int = 0
    unknown_items: int = 0
    socket_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True, slots=True)
class ReceivedFrame:
    """A decoded frame and when it arrived (monotonic clock, seconds)."""

    frame: ViconFrame
    t_recv_s: float


@runtime_checkable
class MocapSource(Protocol):
    """What the ground station reads poses from: the Vicon receiver or another backend."""

    @property
    def counters(self) -> ReceiverCounters: ...

    def poll(self) -> ReceivedFrame | None:
        """The newest frame since the last poll, or None; never blocks, never raises on data."""
        ...

    def close(self) -> None: ...


class StreamTracker:
    """Filters, decodes and counts datagrams of one stream, in arrival order."""

    def __init__(self, source: str | None = None) -> None:
        self.counters = ReceiverCounters()
        self._filter = SourceFilter(source) if source is not None else None
        self._last_frame: int | None = None

    @property
    def last_frame_number(self) -> int | None:
        return self._last_frame

    def accept(
        self, data: bytes | memoryview, source_host: str, t_recv_s: float
    ) -> ReceivedFrame | None:
        """The frame in one datagram, or None when it is filtered, malformed or a duplicate."""
        c = self.counters
        c.received += 1
        if self._filter is not None and not self._filter.accepts(source_host):
            c.filtered += 1
            return None
        try:
            frame = decode(data)
        except MalformedDatagram:
            c.malformed += 1
            return None
        except Exception:  # a decoder bug must not take the station down either
            c.malformed += 1
            return None
        c.decoded += 1
        c.unknown_items += frame.unknown_items
        number = frame.frame_number
        last = self._last_frame
        if last is not None:
            step = (number - last) & _U32
            if step == 0:
                c.duplicates += 1
                return None
            if step < _HALF_RANGE:
                c.lost += step - 1
            else:
                c.restarts += 1
        self._last_frame = number
        return ReceivedFrame(frame, t_recv_s)


class ViconReceiver:
    """UDP receiver of the object stream (IPv4 or IPv6), polled without blocking.

    `bind` is `HOST:PORT` or `[IPV6]:PORT` (port 0 picks a free port, see `address`);
    `source`, when given, is the one IP address whose datagrams are accepted.
    Raises ValueError for a bad address and OSError when the socket cannot be bound.
    """

    def __init__(
        self,
        bind: str = DEFAULT_BIND,
        source: str | None = None,
        *,
        max_datagrams_per_poll: int = 10_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._tracker = StreamTracker(source)
        endpoint = resolve_udp(bind, passive=True)
        sock = socket.socket(endpoint.family, socket.SOCK_DGRAM)
        try:
            if endpoint.family == socket.AF_INET6 and endpoint.host in ("::", "::0"):
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0)
            sock.bind(endpoint.sockaddr)
            sock.setblocking(False)
        except OSError:
            sock.close()
            raise
        self._sock = sock
        self._endpoint = endpoint
        self._buffer = bytearray(MAX_DATAGRAM_BYTES)
        self._view = memoryview(self._buffer)
        self._max_per_poll = max_datagrams_per_poll
        self._clock = clock

    @property
    def counters(self) -> ReceiverCounters:
        return self._tracker.counters

    @property
    def address(self) -> tuple:
        """The bound socket address (host, port[, flow, scope])."""
        return self._sock.getsockname()

    @property
    def family(self) -> int:
        return self._endpoint.family

    @property
    def endpoint(self) -> Endpoint:
        return self._endpoint

    def fileno(self) -> int:
        return self._sock.fileno()

    def poll(self) -> ReceivedFrame | None:
        """Drain the socket; the newest valid frame received since the last poll, or None."""
        newest = None
        recv_into = self._sock.recvfrom_into
        view = self._view
        accept = self._tracker.accept
        clock = self._clock
        for _ in range(self._max_per_poll):
            try:
                size, addr = recv_into(self._buffer)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._tracker.counters.socket_errors += 1
                break
            got = accept(view[:size], addr[0], clock())
            if got is not None:
                newest = got
        return newest

    def close(self) -> None:
        self._view.release()
        self._sock.close()

    def __enter__(self) -> ViconReceiver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
