"""The scenario table against docs/conventions.md, "Scenarios"."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.core.knock import Knock
from gcs.core.scenarios import SCENARIO_NAMES, SCENARIOS, get_scenario

HOVER = np.array([0.0, 0.0, 0.8])


def test_names_and_lengths_are_the_spec_table():
    expected = {
        "hover": 30.0,
        "step": 30.0,
        "knock": 35.0,
        "paper": 35.0,
        "circle": 40.0,
        "circle-fast": 40.0,
    }
    assert tuple(expected) == SCENARIO_NAMES
    assert {name: s.duration_s for name, s in SCENARIOS.items()} == expected


def test_hover_holds_the_start_position():
    ref = get_scenario("hover").reference
    for t in (0.0, 7.3, 30.0):
        sample = ref.sample(t)
        np.testing.assert_array_equal(sample.pos_m, HOVER)
        np.testing.assert_array_equal(sample.vel_m_s, np.zeros(3))


@pytest.mark.parametrize("name", ["step", "paper"])
def test_step_moves_to_one_metre_at_five_seconds(name):
    scenario = get_scenario(name)
    assert scenario.step_time_s == 5.0
    ref = scenario.reference
    np.testing.assert_allclose(ref.sample(4.99).pos_m, HOVER)
    np.testing.assert_allclose(ref.sample(scenario.duration_s).pos_m, [1.0, 0.0, 0.8])
    # smooth: velocity and acceleration stay bounded and continuous at the start (the
    # 3 s nonic move's peak acceleration is 9.372 / 3² = 1.04 m/s², i.e. 1.04e-3 per ms)
    times = np.arange(0.0, 15.0, 0.001)
    vel = np.array([ref.sample(t).vel_m_s[0] for t in times])
    assert vel.max() < 1.0 and np.max(np.abs(np.diff(vel))) < 1.1e-3


@pytest.mark.parametrize("name", ["knock", "paper"])
def test_knock_is_one_hundredth_newton_second_along_x_at_twenty(name):
    (knock,) = get_scenario(name).knocks
    assert knock == Knock(20.0, 0.01, (1.0, 0.0, 0.0), 0.01)
    assert knock.impulse_vec_Ns == pytest.approx((0.01, 0.0, 0.0))


def test_other_scenarios_have_no_knock():
    for name in ("hover", "step", "circle", "circle-fast"):
        assert get_scenario(name).knocks == ()


@pytest.mark.parametrize(
    ("name", "radius_m", "period_s"), [("circle", 1.0, 10.0), ("circle-fast", 0.5, 3.0)]
)
def test_circles(name, radius_m, period_s):
    scenario = get_scenario(name)
    ref = scenario.reference
    np.testing.assert_allclose(ref.sample(4.9).pos_m, HOVER)
    t0, t1 = scenario.track_window_s
    assert t1 <= scenario.duration_s
    laps = (t1 - t0) / period_s
    assert laps == pytest.approx(round(laps)) and laps >= 1
    assert scenario.duration_s - t1 < period_s  # every full lap is in the window
    for t in np.linspace(t0, t1, 17):
        p = ref.sample(t).pos_m
        assert math.hypot(p[0], p[1]) == pytest.approx(radius_m)
        assert p[2] == pytest.approx(0.8)
        np.testing.assert_allclose(ref.sample(t + period_s).pos_m, p, atol=1e-9)
    speed = np.linalg.norm(ref.sample(t0 + 0.3).vel_m_s)
    assert speed == pytest.approx(2 * math.pi * radius_m / period_s)


def test_knock_impulse_override_and_errors():
    assert get_scenario("knock", knock_impulse_Ns=0.025).knocks[0].impulse_Ns == 0.025
    assert get_scenario("knock").knocks[0].impulse_Ns == 0.01  # the table is not changed
    assert get_scenario("hover", knock_impulse_Ns=0.05).knocks == ()
    with pytest.raises(ValueError, match=r"unknown scenario 'hovr'.*hover"):
        get_scenario("hovr")
    with pytest.raises(ValueError, match="impulse"):
        get_scenario("knock", knock_impulse_Ns=-1.0)
