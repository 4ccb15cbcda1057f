"""Take-off from the floor: a thrust ramp, not the loops that the floor would wind up."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.control.cascade import CascadeADRC
from gcs.control.config import ControllerConfig
from gcs.core.types import Measurement, RefSample
from gcs.station.command import CommandChoice, TakeoffThrust
from gcs.station.station_config import StationConfig
from gcs.station.supervisor_types import Output, Phase, Setpoint, SupervisorOutput

HOVER = 0.6


def _fly_on_the_floor(choice: CommandChoice, controller, seconds: float, ref_z_m: float):
    """Frames at 100 Hz with the vehicle held on the floor and the reference above it."""
    out = SupervisorOutput(Phase.TAKEOFF, Output.CONTROL, Setpoint((0.0, 0.0, ref_z_m)))
    ref = RefSample(np.array([0.0, 0.0, ref_z_m]), np.zeros(3))
    cmds = []
    for i in range(int(seconds * 100)):
        t = i * 0.01
        meas = Measurement(t, np.zeros(3), np.array([1.0, 0, 0, 0]), 0.0, 0.0)
        cmds.append(choice.choose(out, meas, ref, t, controller, near_floor=True))
    return cmds


def test_on_the_floor_thrust_ramps_from_hover_to_its_cap_whatever_the_loops_want():
    choice = CommandChoice(HOVER, None, TakeoffThrust(rise_per_s=0.05, max_ratio=1.3))
    # the reference is 0.8 m up for the whole time: the altitude loop would wind up
    cmds = _fly_on_the_floor(choice, CascadeADRC(ControllerConfig()), 8.0, ref_z_m=0.8)
    thrust = np.array([c.thrust_norm for c in cmds])
    assert thrust[0] == pytest.approx(HOVER)
    assert thrust[250] == pytest.approx(HOVER * 1.125, rel=1e-3)  # 2.5 s: ArduCopter spins up
    assert thrust.max() == pytest.approx(HOVER * 1.3)
    assert np.all(np.diff(thrust) >= 0.0)
    assert all(c.roll_rad == 0.0 and c.pitch_rad == 0.0 for c in cmds)


def test_the_ramp_stops_rising_once_the_vehicle_rises_and_goes_on_from_there():
    ramp = TakeoffThrust(rise_per_s=0.1, max_ratio=1.3)
    ratios = [ramp.ratio(i * 0.01, 0.0) for i in range(101)]  # 1 s on the floor
    assert ratios[-1] == pytest.approx(1.1)
    # lifted off: a quarter of the way from the hover thrust to the lift-off thrust
    assert ramp.ratio(1.01, 0.05) == pytest.approx(1.025)
    assert ramp.ratio(1.5, 0.05) == pytest.approx(1.025)
    assert ramp.ratio(1.51, 0.0) == pytest.approx(1.1, abs=2e-3)  # back down: from 1.1 on
    ramp.reset()
    assert ramp.ratio(2.0, 0.0) == 1.0


def test_off_the_floor_the_controller_starts_afresh():
    class Counting(CascadeADRC):
        resets = 0

        def reset(self):
            type(self).resets += 1
            super().reset()

    controller = Counting(ControllerConfig())
    choice = CommandChoice(HOVER, None)
    _fly_on_the_floor(choice, controller, 1.0, ref_z_m=0.8)
    before = Counting.resets
    out = SupervisorOutput(Phase.TAKEOFF, Output.CONTROL, Setpoint((0.0, 0.0, 0.3)))
    meas = Measurement(1.0, np.array([0, 0, 0.16]), np.array([1.0, 0, 0, 0]), 0.0, 0.0)
    ref = RefSample(np.array([0.0, 0.0, 0.3]), np.array([0.0, 0.0, 0.3]))
    cmd = choice.choose(out, meas, ref, 1.0, controller, near_floor=False)
    assert Counting.resets == before + 1
    assert cmd is not None and cmd.thrust_norm != pytest.approx(HOVER * 1.05)


@pytest.mark.parametrize(
    ("key", "value"), [("takeoff_thrust_rise_per_s", 0.0), ("takeoff_thrust_max_ratio", 0.9)]
)
def test_takeoff_thrust_keys_are_checked(key, value):
    with pytest.raises(ValueError, match=key):
        StationConfig(**{key: value})
