"""`FrameWait`: sleeping until the next frame, or polling awake just before it."""

from __future__ import annotations

import socket
import threading
import time

import pytest

from gcs.station.frame_wait import FrameWait


class FakeSelect:
    """A `select.select` on a fake clock: `ready_at` is when the socket becomes readable."""

    def __init__(self, ready_at: float | None) -> None:
        self.t = 0.0
        self.ready_at = ready_at
        self.calls: list[tuple[float, float]] = []  # (time called, timeout)

    def clock(self) -> float:
        return self.t

    def __call__(self, r, w, x, timeout):
        self.calls.append((self.t, timeout))
        if self.ready_at is not None and self.ready_at <= self.t + timeout:
            self.t = max(self.t, self.ready_at)
            return list(r), [], []
        self.t += timeout if timeout > 0.0 else 1e-5  # a poll takes 10 µs
        return [], [], []


def waiter(fake: FakeSelect, busy_poll_s: float) -> FrameWait:
    return FrameWait(0.010, busy_poll_s, clock=fake.clock, select_fn=fake)


def test_without_busy_poll_it_sleeps_once():
    fake = FakeSelect(ready_at=0.0100)
    assert waiter(fake, 0.0).wait([3], 0.0, 0.015, last_frame_s=0.0)
    assert fake.calls == [(0.0, 0.015)]


def test_before_the_first_frame_it_sleeps_once():
    fake = FakeSelect(ready_at=None)
    assert not waiter(fake, 0.002).wait([3], 0.0, 0.015, last_frame_s=None)
    assert fake.calls == [(0.0, 0.015)]


def test_it_sleeps_until_the_window_then_polls_until_the_frame():
    fake = FakeSelect(ready_at=0.0101)
    fake.t = 0.0005
    wait = waiter(fake, 0.002)
    assert wait.wait([3], 0.0005, 0.015, last_frame_s=0.0)
    first, *polls = fake.calls
    assert first == (
        0.0005,
        pytest.approx(0.008 - 0.0005),
    )  # asleep until 2 ms before the frame is due
    assert polls and all(timeout == 0.0 for _, timeout in polls)
    assert len(polls) == wait.polls
    assert polls[0][0] >= 0.008 and polls[-1][0] <= 0.0101 + 2e-5
    assert fake.t == pytest.approx(0.0101, abs=2e-5)


def test_a_frame_that_does_not_come_costs_two_windows_of_polling_at_most():
    fake = FakeSelect(ready_at=None)
    assert not waiter(fake, 0.002).wait([3], 0.0, 0.020, last_frame_s=0.0)
    polls = [t for t, timeout in fake.calls if timeout == 0.0]
    assert polls[0] >= 0.008 and polls[-1] < 0.012
    assert fake.calls[-1][1] > 0.0  # then back to sleep for the rest of the wait
    assert abs(fake.t - 0.020) < 1e-9


def test_the_wait_never_outlasts_its_timeout():
    fake = FakeSelect(ready_at=None)
    assert not waiter(fake, 0.002).wait([3], 0.0, 0.009, last_frame_s=0.0)
    assert fake.t <= 0.009 + 1e-5


def test_a_socket_ready_while_asleep_ends_the_wait_at_once():
    fake = FakeSelect(ready_at=0.003)
    assert waiter(fake, 0.002).wait([3], 0.0, 0.015, last_frame_s=0.0)
    assert fake.calls == [(0.0, 0.008)] and fake.t == 0.003


def test_a_late_or_lost_stream_is_waited_for_asleep():
    fake = FakeSelect(ready_at=None)
    fake.t = 0.5
    assert not waiter(fake, 0.002).wait([3], 0.5, 0.010, last_frame_s=0.0)
    assert fake.calls == [(0.5, pytest.approx(0.010))]


def test_a_real_socket_wakes_the_busy_poll():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        wait = FrameWait(0.010, 0.004)
        t0 = time.monotonic()
        sender = threading.Timer(0.008, tx.sendto, (b"frame", rx.getsockname()))
        sender.start()
        assert wait.wait([rx.fileno()], t0, 1.0, last_frame_s=t0)
        took = time.monotonic() - t0
        assert rx.recv(16) == b"frame"
        assert 0.007 <= took < 0.5
        sender.join()
    finally:
        rx.close()
        tx.close()
