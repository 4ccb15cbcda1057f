"""The test signal `flypend-mocap emit` streams: a vehicle on a slow circle with a leaning
pendulum, and the warning when it may reach a ground station as if it were the tracker."""

from __future__ import annotations

import errno
import math
import socket

import numpy as np

from gcs.core import frames
from gcs.mavlink.endpoint import resolve_udp
from motion_capture.vicon_udp import DEFAULT_PORT


def test_signal(t_s: float, vehicle: str, pendulum: str) -> dict:
    """A vehicle on a 0.5 m circle (20 s period) at 0.8 m, its pendulum leaning 20 mm."""
    phase = 2.0 * math.pi * t_s / 20.0
    pos = np.array([0.5 * math.cos(phase), 0.5 * math.sin(phase), 0.8])
    q = frames.euler_to_quat(0.05 * math.sin(phase), 0.05 * math.cos(phase), 0.1 * phase)
    pivot = pos + frames.rotate(q, np.array([0.0, 0.0, 0.07]))
    lean = np.array([0.02 * math.cos(3 * phase), -0.015 * math.sin(3 * phase)])
    L = 0.39
    rod = np.array([lean[0], lean[1], math.sqrt(L * L - lean @ lean)]) / L
    axis = np.cross([0.0, 0.0, 1.0], rod)
    q_p = frames.quat_from_axis_angle(axis, math.asin(min(1.0, float(np.linalg.norm(axis)))))
    return {vehicle: (pos, q), pendulum: (pivot + L * rod, q_p)}


DEFAULT_DEST = f"127.0.0.1:{DEFAULT_PORT}"


def dest_warning(dest: str, explicit: bool) -> str | None:
    """A warning when the test signal may reach a ground station as if it were the tracker."""
    try:
        endpoint = resolve_udp(dest)
    except ValueError:
        return None  # ViconEmitter reports the bad address
    in_use = False
    if endpoint.host in ("127.0.0.1", "::1", "localhost"):
        probe = socket.socket(endpoint.family, socket.SOCK_DGRAM)
        try:
            probe.bind(endpoint.sockaddr)
        except OSError as exc:
            in_use = exc.errno == errno.EADDRINUSE
        finally:
            probe.close()
    if in_use:
        return (
            f"warning: {dest} is in use by a listener (a ground station?): it will receive this"
            " test signal unless it already streams from another sender"
        )
    if not explicit:
        return (
            f"warning: no --dest, sending to {dest}, the ground station's default mocap port;"
            " a station started there would take this test signal for its tracker"
        )
    return None
