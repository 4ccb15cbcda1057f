"""After a lost pendulum the station hovers and lands: its hover loop starts level, not
on the catch's last command, so the vehicle brakes inside the geofence (lockstep)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.core.metrics import FLIGHT_LOG_COLUMNS
from gcs.eval.runner import run_scenario

_T, _X, _Z = 0, FLIGHT_LOG_COLUMNS.index("x_m"), FLIGHT_LOG_COLUMNS.index("z_m")
_ROLL, _PITCH = FLIGHT_LOG_COLUMNS.index("cmd_roll_rad"), FLIGHT_LOG_COLUMNS.index("cmd_pitch_rad")
_LEAN = FLIGHT_LOG_COLUMNS.index("pendulum_tilt_rad")


@pytest.mark.parametrize("controller", ["adrc", "lqr"])
@pytest.mark.parametrize("impulse_Ns", [0.02, 0.03])
def test_after_a_fall_the_hover_starts_level_and_stays_inside_the_geofence(
    controller,
    impulse_Ns,
):
    result = run_scenario(
        "knock", controller, "paper", 0, knock_impulse_Ns=impulse_Ns, stop_early=False
    )
    a = result.log.array
    t = a[:, _T]
    fallen = np.flatnonzero(a[:, _LEAN] > math.radians(30.0))
    assert fallen.size, "the knock was meant to be lost"
    t_fall = t[fallen[0]]
    tilt_deg = np.degrees(np.hypot(a[:, _ROLL], a[:, _PITCH]))
    assert tilt_deg[fallen[0]] > 40.0  # the catch was at its limit when the rod fell
    after = (t > t_fall + 0.1) & (t < t_fall + 1.0)
    # held on the catch's command it was still 47-52° in this window, 23-37° at +0.3-0.6 s
    assert np.max(tilt_deg[after]) < 15.0
    # and ran out to x = 2.3-3.7 m, past the 3 m geofence
    landing = (t > t_fall) & (t < t_fall + 3.0)
    assert np.max(np.abs(a[landing, _X])) < 1.5
    assert result.log.fallen and result.metrics["balanced"] is False
