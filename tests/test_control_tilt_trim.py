"""The tilt trim learns an autopilot's attitude-estimate error from the mocap, and only that."""

from __future__ import annotations

import math

import numpy as np

from gcs.control.tilt_trim import TiltTrim
from gcs.core import frames
from gcs.core.types import AttitudeCommand


def command(roll: float, pitch: float, yaw: float = 0.3) -> AttitudeCommand:
    return AttitudeCommand(0.0, frames.euler_to_quat(roll, pitch, yaw), roll, pitch, yaw, 0.6, 0.59)


def fly(trim: TiltTrim, error_rad, seconds: float, airborne: bool = True, wanted=(0.02, -0.01)):
    """An autopilot that flies the sent tilt less its estimate error, one frame late."""
    true = (0.0, 0.0)
    for i in range(int(seconds * 100)):
        t = i * 0.01
        trim.observe(t, frames.euler_to_quat(*true, 0.3), airborne)
        sent = trim.apply(command(*wanted))
        true = (sent.roll_rad - error_rad[0], sent.pitch_rad - error_rad[1]) if airborne else (0, 0)
    return sent, true


def test_trim_converges_to_the_estimate_error_and_the_vehicle_flies_the_command():
    error = (math.radians(2.5), math.radians(-1.0))
    trim = TiltTrim(tau_s=1.0)
    sent, true = fly(trim, error, 8.0)
    np.testing.assert_allclose((trim.roll_rad, trim.pitch_rad), error, atol=1e-3)
    np.testing.assert_allclose(true, (0.02, -0.01), atol=1e-3)
    # The sent command carries the trim in its quaternion as well as its angles.
    np.testing.assert_allclose(
        frames.quat_to_euler(sent.quat_wxyz), (sent.roll_rad, sent.pitch_rad, 0.3), atol=1e-9
    )
    assert sent.thrust_norm == 0.6 and sent.thrust_norm_level == 0.59


def test_trim_learns_nothing_on_the_ground_and_is_bounded():
    trim = TiltTrim(tau_s=1.0)
    fly(trim, (0.3, 0.3), 5.0, airborne=False)
    assert trim.roll_rad == 0.0 and trim.pitch_rad == 0.0
    fly(trim, (0.5, -0.5), 10.0)  # far beyond any estimator's error
    assert trim.roll_rad == trim.max_rad and trim.pitch_rad == -trim.max_rad
    trim.reset()
    assert trim.roll_rad == 0.0 and trim.apply(command(0.1, 0.0)).roll_rad == 0.1
