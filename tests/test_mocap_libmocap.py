"""Other mocap systems through libmotioncapture, behind the same `MocapSource` interface."""

from __future__ import annotations

import math
import select
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from gcs.core import frames
from motion_capture.libmocap import (
    LibMotionCaptureSource,
    MocapBackendError,
    load_library,
    mock_rigid_bodies,
)
from motion_capture.pendulum import MocapConfig, observe
from motion_capture.receiver import MocapSource
from motion_capture.sources import open_source

FLOAT32_M = 1e-6  # the library hands poses over as float32


def wait_for_frame(src, timeout_s: float = 5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        select.select([src], [], [], 0.2)
        got = src.poll()
        if got is not None:
            return got
    return None


# --- Without the real library ------------------------------------------------------------


def test_missing_library_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "motioncapture", None)  # makes `import` fail
    with pytest.raises(MocapBackendError, match=r"motioncapture.*pip install"):
        load_library()
    with pytest.raises(MocapBackendError, match="flypend\\[mocap\\]"):
        open_source("optitrack", hostname="10.0.0.2")


class FakeBody:
    def __init__(self, name, pos, quat):
        self.name, self.position = name, np.array(pos, dtype=np.float32)
        self.rotation = type("Q", (), dict(zip("wxyz", quat, strict=True)))()


class FakeMocap:
    """Stands in for the library: a few frames, one body lost, then a dropped connection."""

    def __init__(self, frames_before_failure: int):
        self.left = frames_before_failure
        self.cfg = None
        self.release = threading.Event()

    def connect(self, system, cfg):
        if system != "fake":
            raise RuntimeError("Unknown motion capture type!")
        self.cfg = cfg
        return self

    def waitForNextFrame(self):
        self.release.wait(5.0)
        self.release.clear()
        if self.left == 0:
            raise RuntimeError("connection lost")
        self.left -= 1

    @property
    def rigidBodies(self):
        return {
            "quad": FakeBody("quad", (0.1, 0.2, 0.8), (1.0, 0.0, 0.0, 0.0)),
            "lost": FakeBody("lost", (math.nan, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
        }


def test_thread_hands_over_the_newest_frame_and_reports_a_lost_connection():
    fake = FakeMocap(frames_before_failure=3)
    with LibMotionCaptureSource("fake", "10.1.2.3", {"x": 1}, library=fake) as src:
        assert isinstance(src, MocapSource)
        assert fake.cfg == {"x": "1", "hostname": "10.1.2.3"}
        assert src.poll() is None
        numbers = []
        for _ in range(3):
            fake.release.set()
            got = wait_for_frame(src)
            numbers.append(got.frame.frame_number)
            assert set(got.frame.objects) == {"quad"}  # the NaN body is left out
        assert numbers == [0, 1, 2]
        fake.release.set()
        deadline = time.monotonic() + 5.0
        while src.error is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert src.error == "connection lost"
        c = src.counters
        assert (c.received, c.decoded, c.socket_errors) == (3, 3, 1)
        assert src.poll() is None


def test_unknown_system_is_a_backend_error():
    with pytest.raises(MocapBackendError, match="Unknown motion capture type"):
        LibMotionCaptureSource("nosuch", library=FakeMocap(0))


# --- With the real library's mock system (the optional extra) ----------------------------


def test_library_mock_system_feeds_observe():
    pytest.importorskip("motioncapture", reason="optional extra flypend[mocap] not installed")
    q_b = frames.euler_to_quat(0.2, -0.1, 0.7)
    pivot = np.array([0.3, -0.4, 0.9]) + frames.rotate(q_b, [0.0, 0.0, 0.07])
    rod = np.array([0.05, -0.03, math.sqrt(0.39**2 - 0.05**2 - 0.03**2)])
    bodies = {
        "quad": ((0.3, -0.4, 0.9), q_b),
        "pendulum": (tuple(pivot + rod), (1.0, 0.0, 0.0, 0.0)),
    }
    src = open_source("mock", options={"rigid_bodies": mock_rigid_bodies(bodies)})
    try:
        assert isinstance(src, MocapSource)
        got = wait_for_frame(src)
        assert got is not None and set(got.frame.objects) == {"quad", "pendulum"}
        quad = got.frame.objects["quad"]
        assert quad.pos_m == pytest.approx([0.3, -0.4, 0.9], abs=FLOAT32_M)
        assert abs(float(quad.quat_wxyz @ q_b)) == pytest.approx(1.0, abs=FLOAT32_M)
        obs = observe(got.frame.objects, MocapConfig(pendulum_method="com"))
        assert (obs.r_m, obs.s_m) == pytest.approx((0.05, -0.03), abs=1e-5)
        second = wait_for_frame(src)
        assert second.frame.frame_number > got.frame.frame_number
        assert second.t_recv_s > got.t_recv_s
    finally:
        src.close()
    assert src.counters.decoded >= 2 and src.counters.socket_errors == 0


def test_listen_cli_reads_the_library_mock_system():
    pytest.importorskip("motioncapture", reason="optional extra flypend[mocap] not installed")
    option = "rigid_bodies=" + mock_rigid_bodies({"cf1": ((1.0, 2.0, 0.5), (1.0, 0.0, 0.0, 0.0))})
    proc = subprocess.run(
        [sys.executable, "-m", "motion_capture.cli", "listen", "--system", "mock",
         "--option", option, "--count", "2", "--json"],
        capture_output=True, text=True, timeout=20,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert len(lines) == 2 and '"cf1"' in lines[0] and "2 frames shown" in proc.stderr
