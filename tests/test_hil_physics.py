"""The HIL physics core: the stand, the knocks on the firmware's clock, the real-time cap."""

from __future__ import annotations

import pytest

from gcs.core.knock import Knock
from vehicle_sim.hil.motor_model import ARDUPILOT_CURVE, MotorLayout
from vehicle_sim.hil.physics import HilPhysics, RealTimeCap
from vehicle_sim.params import SimParams


def test_knocks_count_from_the_stand_release_on_simulated_time():
    log: list[str] = []
    physics = HilPhysics(
        SimParams(), MotorLayout(), ARDUPILOT_CURVE, knocks=(Knock(0.2, 0.01, "x"),), log=log.append
    )
    physics.command([1900.0] * 4)
    released_at = None
    for _ in range(3000):
        physics.advance(1)
        if released_at is None and physics.stand_released_at_s is not None:
            released_at = physics.stand_released_at_s
        if physics.knocks_delivered:
            break
    assert released_at is not None and physics.truth().pos_m[2] > 0.3
    assert physics.knocks_delivered == 1
    assert physics.t_s == pytest.approx(released_at + 0.2, abs=1.5e-3)
    assert any(line.startswith("sim: knock 0.01 Ns along x") for line in log)


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.now += s


def test_the_cap_holds_lockstep_to_real_time_and_does_not_make_up_a_pause():
    clock = FakeClock()
    cap = RealTimeCap(1.0, clock=clock, sleep=clock.sleep)
    cap.wait(0.0)
    # a firmware twice as fast as real time is slowed to real time
    for k in range(1, 101):
        clock.now += 0.0005
        cap.wait(k * 0.001)
    assert clock.now - 100.0 == pytest.approx(0.1, abs=0.0025)
    # a 1 s host pause: afterwards no burst to catch up, real time from there on
    clock.now += 1.0
    cap.wait(0.101)
    start = clock.now
    for k in range(2, 102):
        clock.now += 0.0005
        cap.wait(0.1 + k * 0.001)
    assert clock.now - start == pytest.approx(0.1, abs=0.0025)
    assert RealTimeCap(None, clock=clock, sleep=clock.sleep).wait(5.0) is None
