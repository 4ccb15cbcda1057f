"""A lossy, jittery UDP relay on loopback (a tiny `tc netem` for one pair of sockets).

    client ──> [listen socket] ── drop p, delay d + U(0, jitter) ──> server
    client <── [listen socket] <── drop p, delay d + U(0, jitter) ── [upstream socket] <── server

The client is whoever sends to the listen port first (the simulator's `udpout` MAVLink
link, or its Vicon stream); its address is learnt from its datagrams. The relay forwards
to `server` from its own upstream socket, so the server's replies come back to the relay
and go on to the client, impaired the same way. Each datagram is dropped with probability
`drop_prob`, otherwise delivered after `delay_s` plus a uniform random jitter in
[0, `jitter_s`] (so datagrams can overtake each other, as with netem's jitter). Seeded.

Run alone: `python -m benchmarks.netem --listen 14600 --to 127.0.0.1:14540 --drop 0.01
--jitter-ms 5`.
"""

from __future__ import annotations

import argparse
import heapq
import random
import selectors
import socket
import sys
import threading
import time
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Impairment:
    """What happens to each datagram (both directions alike)."""

    drop_prob: float = 0.01
    jitter_s: float = 0.005
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.drop_prob <= 1.0:
            raise ValueError(f"drop_prob must be in 0..1, got {self.drop_prob!r}")
        if not (0.0 <= self.jitter_s <= 10.0 and 0.0 <= self.delay_s <= 10.0):
            raise ValueError("jitter_s and delay_s must be in 0..10 s")


@dataclass
class DirectionCounters:
    received: int = 0
    dropped: int = 0
    forwarded: int = 0
    max_scheduled_delay_s: float = 0.0
    min_scheduled_delay_s: float = float("inf")

    def as_dict(self) -> dict[str, float | int]:
        return {
            "received": self.received,
            "dropped": self.dropped,
            "forwarded": self.forwarded,
            "drop_rate": self.dropped / self.received if self.received else 0.0,
            "max_scheduled_delay_ms": 1e3 * self.max_scheduled_delay_s if self.forwarded else 0.0,
        }


@dataclass(order=True)
class _Pending:
    due_s: float
    seq: int
    upstream: bool = field(compare=False)
    data: bytes = field(compare=False)


class UdpRelay:
    """The relay, on a daemon thread: `start()`, `stop()`, or use it as a context manager."""

    def __init__(
        self,
        server: tuple[str, int],
        impairment: Impairment = Impairment(),
        *,
        listen: tuple[str, int] = ("127.0.0.1", 0),
        seed: int = 0,
    ) -> None:
        self.server = server
        self.impairment = impairment
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._listen.bind(listen)
        self._upstream = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._upstream.bind((listen[0], 0))
        for s in (self._listen, self._upstream):
            s.setblocking(False)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.client: tuple[str, int] | None = None
        self.to_server = DirectionCounters()
        self.to_client = DirectionCounters()
        self._rng = random.Random(seed)
        self._queue: list[_Pending] = []
        self._seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        """The port clients send to."""
        return self._listen.getsockname()[1]

    def start(self) -> UdpRelay:
        self._thread = threading.Thread(target=self._run, name="udp-relay", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._listen.close()
        self._upstream.close()

    def __enter__(self) -> UdpRelay:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def counters(self) -> dict[str, dict[str, float | int]]:
        return {"to_server": self.to_server.as_dict(), "to_client": self.to_client.as_dict()}

    def _schedule(self, data: bytes, upstream: bool, now_s: float) -> None:
        counters = self.to_server if upstream else self.to_client
        counters.received += 1
        imp = self.impairment
        if self._rng.random() < imp.drop_prob:
            counters.dropped += 1
            return
        delay = imp.delay_s + self._rng.uniform(0.0, imp.jitter_s)
        counters.max_scheduled_delay_s = max(counters.max_scheduled_delay_s, delay)
        counters.min_scheduled_delay_s = min(counters.min_scheduled_delay_s, delay)
        self._seq += 1
        heapq.heappush(self._queue, _Pending(now_s + delay, self._seq, upstream, data))

    def _deliver_due(self, now_s: float) -> None:
        while self._queue and self._queue[0].due_s <= now_s:
            item = heapq.heappop(self._queue)
            try:
                if item.upstream:
                    self._upstream.sendto(item.data, self.server)
                    self.to_server.forwarded += 1
                elif self.client is not None:
                    self._listen.sendto(item.data, self.client)
                    self.to_client.forwarded += 1
            except OSError:
                pass  # the far end is not listening (yet): the datagram is lost, like UDP

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._listen, selectors.EVENT_READ, True)
        sel.register(self._upstream, selectors.EVENT_READ, False)
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                timeout = 0.05
                if self._queue:
                    timeout = min(timeout, max(0.0, self._queue[0].due_s - now))
                for key, _ in sel.select(timeout):
                    sock: socket.socket = key.fileobj  # type: ignore[assignment]
                    while True:
                        try:
                            data, addr = sock.recvfrom(65536)
                        except (BlockingIOError, InterruptedError):
                            break
                        except OSError:
                            break
                        if key.data:
                            self.client = addr
                        self._schedule(data, bool(key.data), time.monotonic())
                self._deliver_due(time.monotonic())
        finally:
            sel.close()


def _hostport(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return (host or "127.0.0.1", int(port))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.netem", description=__doc__)
    p.add_argument("--listen", type=int, default=0, help="port clients send to (default: free)")
    p.add_argument("--to", type=_hostport, required=True, metavar="HOST:PORT")
    p.add_argument("--drop", type=float, default=0.01, help="drop probability (default 0.01)")
    p.add_argument("--jitter-ms", type=float, default=5.0, help="uniform jitter (default 5)")
    p.add_argument("--delay-ms", type=float, default=0.0, help="fixed extra delay (default 0)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        imp = Impairment(args.drop, args.jitter_ms / 1e3, args.delay_ms / 1e3)
        relay = UdpRelay(args.to, imp, listen=("127.0.0.1", args.listen), seed=args.seed)
    except (ValueError, OSError) as exc:
        print(f"netem: error: {exc}", file=sys.stderr)
        return 2
    print(f"netem: 127.0.0.1:{relay.port} -> {args.to[0]}:{args.to[1]}", flush=True)
    relay.start()
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        relay.stop()
        print(f"netem: {relay.counters()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
