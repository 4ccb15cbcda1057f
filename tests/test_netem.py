"""The soak's UDP relay: drop rate, jitter bounds, both directions (loopback, free ports)."""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pytest

from benchmarks.netem import Impairment, UdpRelay

SLACK_S = 0.030  # scheduling noise on a shared 2-core machine


def _socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    return s


def _drain(sock: socket.socket, expected: int, timeout_s: float = 3.0) -> list[tuple[bytes, float]]:
    """Datagrams with their arrival times, until `expected`, `timeout_s`, or 0.3 s quiet."""
    got: list[tuple[bytes, float]] = []
    deadline = time.monotonic() + timeout_s
    last = time.monotonic()
    sock.settimeout(0.05)
    while len(got) < expected and time.monotonic() < deadline:
        try:
            data, _ = sock.recvfrom(2048)
        except TimeoutError:
            if got and time.monotonic() - last > 0.3:
                break
            continue
        last = time.monotonic()
        got.append((data, last))
    return got


def test_drop_rate_and_jitter_bounds_towards_the_server() -> None:
    server, client = _socket(), _socket()
    n = 2000
    imp = Impairment(drop_prob=0.05, jitter_s=0.005)
    with UdpRelay(server.getsockname(), imp, seed=3) as relay:
        target = ("127.0.0.1", relay.port)
        got: list[tuple[bytes, float]] = []
        reader = threading.Thread(target=lambda: got.extend(_drain(server, n, timeout_s=4.0)))
        reader.start()
        for i in range(n):
            client.sendto(struct.pack("<Id", i, time.monotonic()), target)
            if i % 20 == 19:
                time.sleep(0.002)  # stay well inside the socket buffers
        reader.join()
        c = relay.to_server
        # binomial(2000, 0.05): mean 100, sd 9.7
        assert 60 <= c.dropped <= 140
        assert c.received == n
        assert c.forwarded == n - c.dropped
        assert len(got) == c.forwarded
        assert c.min_scheduled_delay_s >= 0.0 and c.max_scheduled_delay_s <= imp.jitter_s
        assert c.max_scheduled_delay_s > 0.8 * imp.jitter_s  # the jitter spans its range
        delays = [t - struct.unpack("<Id", d)[1] for d, t in got]
        assert min(delays) >= 0.0
        # The relay's own schedule is asserted exactly (above). What arrives also carries
        # the sender, relay and reader threads sharing one interpreter, i.e. the host's
        # scheduling, so the arrival statistics get the host's slack: the median of a
        # 0-5 ms uniform jitter (2.5 ms) measured 5.4 ms once on a busy 2-core host.
        assert np.percentile(delays, 95) <= imp.jitter_s + SLACK_S
        assert np.median(delays) <= imp.jitter_s / 2 + SLACK_S
        ids = {struct.unpack("<Id", d)[0] for d, _ in got}
        assert len(ids) == len(got)  # no duplicates


def test_replies_reach_the_client_through_the_relay() -> None:
    server, client = _socket(), _socket()
    with UdpRelay(server.getsockname(), Impairment(0.0, 0.002), seed=1) as relay:
        client.sendto(b"ping", ("127.0.0.1", relay.port))
        data, relay_addr = server.recvfrom(64)
        assert data == b"ping"
        server.sendto(b"pong", relay_addr)
        data, source = client.recvfrom(64)
        assert data == b"pong"
        assert source[1] == relay.port
        time.sleep(0.05)
        assert relay.counters()["to_client"]["forwarded"] == 1


def test_everything_dropped_at_probability_one() -> None:
    server, client = _socket(), _socket()
    with UdpRelay(server.getsockname(), Impairment(1.0, 0.0)) as relay:
        for _ in range(20):
            client.sendto(b"x", ("127.0.0.1", relay.port))
        assert _drain(server, 1, timeout_s=0.3) == []
        time.sleep(0.05)
        assert relay.to_server.dropped == 20


def test_bad_impairment_is_refused() -> None:
    with pytest.raises(ValueError, match="drop_prob"):
        Impairment(drop_prob=1.5)
