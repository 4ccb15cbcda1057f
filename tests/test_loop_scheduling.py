"""The control thread's wait (block, or spin before a frame) and its priority."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time

import pytest

from gcs.loop_scheduling import readable, take_realtime_priority, wait_for_input


class FakeInputs:
    """A clock and a `wait` that records its timeouts; data arrives at `arrival_s`."""

    def __init__(self, now_s: float = 0.0, arrival_s: float | None = None) -> None:
        self.t = now_s
        self.arrival_s = arrival_s
        self.timeouts: list[float] = []

    def clock(self) -> float:
        return self.t

    def wait(self, fds, timeout_s: float) -> bool:
        self.timeouts.append(timeout_s)
        if self.arrival_s is not None and self.t + timeout_s >= self.arrival_s:
            self.t = max(self.t, self.arrival_s)
            return True
        self.t += timeout_s if timeout_s > 0.0 else 1e-5  # a poll takes 10 µs
        return False


def test_without_spin_it_blocks_once_for_the_whole_wait():
    io = FakeInputs()
    wait_for_input([3], 0.0, 0.01, 0.008, 0.0, io.clock, io.wait)
    assert io.timeouts == [0.01]


def test_it_blocks_until_just_before_the_frame_then_polls_until_it_arrives():
    io = FakeInputs(arrival_s=0.0085)
    wait_for_input([3], 0.0, 0.01, 0.008, 0.001, io.clock, io.wait)
    assert io.timeouts[0] == pytest.approx(0.007)
    assert all(t == 0.0 for t in io.timeouts[1:]) and len(io.timeouts) > 10
    assert io.t == pytest.approx(0.0085, abs=2e-5)  # within one poll of the arrival


def test_a_frame_that_does_not_come_ends_the_spin_as_late_as_it_was_early():
    io = FakeInputs()
    wait_for_input([3], 0.0, 0.02, 0.008, 0.001, io.clock, io.wait)
    assert 0.009 <= io.t < 0.0091


def test_a_late_frame_or_a_silent_stream_is_waited_for_blocking():
    io = FakeInputs()
    wait_for_input([3], 0.0095, 0.01, 0.008, 0.001, io.clock, io.wait)
    assert io.timeouts == [0.01]
    io = FakeInputs()
    wait_for_input([3], 0.0, 0.01, None, 0.001, io.clock, io.wait)  # no frame yet
    assert io.timeouts == [0.01]


def test_input_during_the_blocking_part_returns_without_polling():
    io = FakeInputs(arrival_s=0.003)
    wait_for_input([3], 0.0, 0.01, 0.008, 0.001, io.clock, io.wait)
    assert io.timeouts == [pytest.approx(0.007)]


def test_a_real_datagram_wakes_the_spin_on_loopback():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        t0 = time.monotonic()
        tx.sendto(b"x", rx.getsockname())
        wait_for_input([rx.fileno()], t0, 1.0, t0, 0.001, time.monotonic)
        assert readable([rx.fileno()], 0.0)
        assert time.monotonic() - t0 < 0.5
    finally:
        rx.close()
        tx.close()


def test_no_priority_leaves_the_scheduler_alone():
    assert take_realtime_priority(0) is None


def test_realtime_priority_is_taken_by_the_thread_only_or_refused_with_a_reason():
    seen = {}

    def control_thread():
        before = os.sched_getscheduler(0)
        change = take_realtime_priority(10)
        seen["event"] = (change.level, change.text)
        seen["policy"] = os.sched_getscheduler(0)
        child = subprocess.run(
            [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
            capture_output=True,
            text=True,
            timeout=30,
        )
        seen["child_policy"] = int(child.stdout)
        change.restore()
        seen["restored"] = os.sched_getscheduler(0) == before

    thread = threading.Thread(target=control_thread)
    thread.start()
    thread.join(60)
    level, text = seen["event"]
    if level == "info":  # allowed here (root or an rtprio limit)
        assert text == "control thread on SCHED_FIFO priority 10"
        reset_on_fork = getattr(os, "SCHED_RESET_ON_FORK", 0)
        assert seen["policy"] == os.SCHED_FIFO | reset_on_fork
        assert seen["child_policy"] == os.SCHED_OTHER  # the simulator is not real-time
    else:
        assert level == "warn" and "refused" in text
        assert seen["policy"] == os.SCHED_OTHER
    assert seen["restored"]
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the test's own thread untouched
