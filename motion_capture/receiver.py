"""Receiving the Vicon object stream: a non-blocking UDP socket around a pure stream tracker.

`StreamTracker` is the clock- and socket-free core: it filters by source, decodes,
counts, locks onto one sender, and follows the frame numbers. `ViconReceiver` is the thin
shell that drains a socket into it on each `poll()` and returns the newest frame. Both
never raise on bad data: a malformed datagram is counted (by the rule it broke,
`malformed_<kind>`) and dropped, and the valid ones around it decode.

One sender: the first address (IP and port) whose frame holds one of the wanted objects
(any decodable frame when no names are given) becomes the stream; frames from any other
address are counted as `foreign` and dropped, so a second tracker, a test emitter or a
forger sending the same object names is never merged into the stream. When the locked
sender has been silent for `RELOCK_AFTER_S` (longer than every mocap-loss failsafe), the
next sender of the wanted objects takes over (`relocks`): a tracker restarted on another
port is found again without restarting the station. `source` (`IP` or `IP:PORT`) filters
before that; datagrams it refuses are `filtered`.

Frame numbers are uint32 and compared modulo 2**32: a step forward of 1 < d <=
`MAX_LOST_STEP` counts d - 1 lost frames; a step backwards, or forward by more than
`MAX_LOST_STEP` (random or forged numbers, a tracker restarted at another count) is a
restart (counted, and the stream resyncs to the new numbers); the same number again is a
duplicate (counted and dropped).
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Callable, Collection
from dataclasses import asdict, dataclass
from typing import Protocol, runtime_checkable

from gcs.mavlink.endpoint import Endpoint, resolve_udp
from motion_capture.addresses import SourceFilter
from motion_capture.vicon_udp import (
    DEFAULT_PORT,
    MALFORMED_KINDS,
    MAX_DATAGRAM_BYTES,
    MalformedDatagram,
    ViconFrame,
    decode,
)

DEFAULT_BIND = f"0.0.0.0:{DEFAULT_PORT}"
_HALF_RANGE = 1 << 31
_U32 = 0xFFFFFFFF
# A forward step of more frames than this is a restart, not a loss: 10 s at 100 Hz.
MAX_LOST_STEP = 1000
RELOCK_AFTER_S = 2.0
RCVBUF_BYTES = 1 << 20
RESYNC_S = 0.5
# Distinct foreign senders remembered (for the station's warning), the rest only counted.
MAX_FOREIGN_ADDRESSES = 16


@dataclass
class ReceiverCounters:
    """Datagrams seen so far. received = decoded + malformed + filtered + foreign, and
    malformed = the sum of the malformed_<kind> counters (`vicon_udp.MALFORMED_KINDS`)."""

    received: int = 0
    decoded: int = 0
    malformed: int = 0
    filtered: int = 0
    foreign: int = 0
    lost: int = 0
    restarts: int = 0
    duplicates: int = 0
    unknown_items: int = 0
    socket_errors: int = 0
    relocks: int = 0
    # Valid frames not handed on because a newer one came in the same poll.
    superseded: int = 0
    malformed_short: int = 0
    malformed_overrun: int = 0
    malformed_item_size: int = 0
    malformed_non_finite: int = 0
    malformed_name: int = 0
    malformed_other: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


_MALFORMED_FIELDS = {kind: f"malformed_{kind}" for kind in (*MALFORMED_KINDS, "other")}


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
    """Filters, decodes, counts and locks onto one sender's datagrams, in arrival order.

    `objects`: the object names that make a sender the stream (None: any frame does).
    """

    def __init__(self, source: str | None = None, objects: Collection[str] | None = None) -> None:
        self.counters = ReceiverCounters()
        self._filter = SourceFilter(source) if source is not None else None
        self._objects = frozenset(objects) if objects is not None else None
        self._last_frame: int | None = None
        self.sender: tuple[str, int | None] | None = None
        self._sender_last_s = 0.0
        self.foreign_senders: list[tuple[str, int | None]] = []

    @property
    def last_frame_number(self) -> int | None:
        return self._last_frame

    def accept(
        self,
        data: bytes | memoryview,
        source_host: str,
        t_recv_s: float,
        source_port: int | None = None,
    ) -> ReceivedFrame | None:
        """The frame in one datagram, or None when it is filtered, malformed, from another
        sender than the stream's, or a duplicate."""
        c = self.counters
        c.received += 1
        if self._filter is not None and not self._filter.accepts(source_host, source_port):
            c.filtered += 1
            return None
        try:
            frame = decode(data)
        except MalformedDatagram as exc:
            c.malformed += 1
            name = _MALFORMED_FIELDS.get(exc.kind, "malformed_other")
            setattr(c, name, getattr(c, name) + 1)
            return None
        except Exception:  # a decoder bug must not take the station down either
            c.malformed += 1
            c.malformed_other += 1
            return None
        if source_host.startswith("::ffff:"):  # one sender, whichever socket family saw it
            source_host = source_host[7:]
        address = (source_host, source_port)
        if address != self.sender:
            takes_over = self._takes_over(frame, t_recv_s)
            if takes_over is None:
                # Nothing locked yet and none of the wanted objects: passed on (the station
                # names the objects a stream has when they are not the ones it wants).
                c.decoded += 1
                c.unknown_items += frame.unknown_items
                return ReceivedFrame(frame, t_recv_s)
            if not takes_over:
                c.foreign += 1
                if (
                    address not in self.foreign_senders
                    and len(self.foreign_senders) < MAX_FOREIGN_ADDRESSES
                ):
                    self.foreign_senders.append(address)
                return None
            if self.sender is not None:
                c.relocks += 1
            self.sender = address
            self._last_frame = None
        self._sender_last_s = t_recv_s
        c.decoded += 1
        c.unknown_items += frame.unknown_items
        number = frame.frame_number
        last = self._last_frame
        if last is not None:
            step = (number - last) & _U32
            if step == 0:
                c.duplicates += 1
                return None
            if step <= MAX_LOST_STEP:
                c.lost += step - 1
            else:
                c.restarts += 1
        self._last_frame = number
        return ReceivedFrame(frame, t_recv_s)

    def _takes_over(self, frame: ViconFrame, t_recv_s: float) -> bool | None:
        """A frame from a new address: does its sender become (or replace) the stream?
        None: no sender yet and none of the wanted objects in the frame."""
        if self.sender is not None and t_recv_s - self._sender_last_s < RELOCK_AFTER_S:
            return False
        if self._objects is None or any(name in self._objects for name in frame.objects):
            return True
        return None if self.sender is None else False


class ViconReceiver:
    """UDP receiver of the object stream (IPv4 or IPv6), polled without blocking.

    `bind` is `HOST:PORT` or `[IPV6]:PORT` (port 0 picks a free port, see `address`);
    `source`, when given, is the one IP address (or `IP:PORT`) whose datagrams are
    accepted; `objects`, the names whose first sender becomes the stream (`StreamTracker`).
    Raises ValueError for a bad address and OSError when the socket cannot be bound.
    """

    def __init__(
        self,
        bind: str = DEFAULT_BIND,
        source: str | None = None,
        *,
        objects: Collection[str] | None = None,
        max_datagrams_per_poll: int = 10_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._tracker = StreamTracker(source, objects)
        endpoint = resolve_udp(bind, passive=True)
        sock = socket.socket(endpoint.family, socket.SOCK_DGRAM)
        try:
            if endpoint.family == socket.AF_INET6 and endpoint.host in ("::", "::0"):
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0)
            # Room for bursts (a loop that stalls a moment, a flood of junk around the
            # stream) before the kernel drops datagrams; the kernel may grant less.
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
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
        self._last_number: int | None = None  # of the frame `poll` handed on last
        self._last_in_sequence_s = 0.0
        self._clock = clock

    @property
    def counters(self) -> ReceiverCounters:
        return self._tracker.counters

    @property
    def tracker(self) -> StreamTracker:
        return self._tracker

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
        """Drain the socket; the newest valid frame received since the last poll that
        continues the numbering of the frame handed on before (or, when none does, the
        newest valid one), or None."""
        newest = None
        recv_into = self._sock.recvfrom_into
        view = self._view
        accept = self._tracker.accept
        clock = self._clock
        in_sequence = None
        last = self._last_number
        valid = 0
        for _ in range(self._max_per_poll):
            try:
                size, addr = recv_into(self._buffer)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._tracker.counters.socket_errors += 1
                break
            got = accept(view[:size], addr[0], clock(), addr[1])
            if got is not None:
                newest = got
                valid += 1
                if last is not None and 0 < (got.frame.frame_number - last) & _U32 <= (
                    MAX_LOST_STEP
                ):
                    in_sequence = got
        if valid > 1:
            self._tracker.counters.superseded += valid - 1
        # The newest frame that continues the numbering handed on before: a frame with a
        # stray number (corrupted, forged) cannot displace the stream's own in a poll.
        # The numbering follows a frame out of sequence only once nothing in sequence has
        # come for RESYNC_S (a tracker that restarted), never one stray frame.
        if in_sequence is not None:
            self._last_number = in_sequence.frame.frame_number
            self._last_in_sequence_s = in_sequence.t_recv_s
            return in_sequence
        if newest is not None and (
            last is None or newest.t_recv_s - self._last_in_sequence_s > RESYNC_S
        ):
            self._last_number = newest.frame.frame_number
            self._last_in_sequence_s = newest.t_recv_s
        return newest

    def close(self) -> None:
        self._view.release()
        self._sock.close()

    def __enter__(self) -> ViconReceiver:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
