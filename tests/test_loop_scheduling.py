"""The control thread's real-time priority (gcs/station/loop_scheduling.py)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

from gcs.station.loop_scheduling import take_realtime_priority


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
