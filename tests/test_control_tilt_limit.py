"""The tilt limit: the knocks a 52° limit catches that the 45° one lets run into the fence.

After a knock the vehicle must out-accelerate the falling rod; at 45° it leans at the
limit for about 0.4 s, gains about 4 m/s and, braking with the pendulum leaned back, stops
just beyond the 3 m geofence. 52° (about where the 0.95 thrust limit still holds the
bundled vehicle's altitude) shortens the catch. Lockstep, seed 0.
"""

from __future__ import annotations

import dataclasses

import pytest

from gcs.control.config import ControllerConfig
from gcs.core.profiles import parse_latency
from gcs.eval.runner import run_scenario

DEFAULT = ControllerConfig()


def _knock(impulse_Ns: float, latency: str, config: ControllerConfig) -> dict:
    lat = latency if latency == "paper" else parse_latency(latency)
    return run_scenario("knock", "adrc", lat, 0, config=config, knock_impulse_Ns=impulse_Ns).metrics


def test_the_default_tilt_limit_is_above_45_degrees():
    assert DEFAULT.tilt_limit_deg == pytest.approx(52.0)


@pytest.mark.parametrize(
    "impulse_Ns, latency",
    [(0.0135, "paper"), (0.01, "110")],
)
def test_a_knock_the_45_degree_limit_loses_is_caught(impulse_Ns, latency):
    caught = _knock(impulse_Ns, latency, DEFAULT)
    assert caught["balanced"]
    assert caught["max_tilt_deg"] > 46.0  # it used the room above 45°
    old = _knock(impulse_Ns, latency, dataclasses.replace(DEFAULT, tilt_limit_deg=45.0))
    assert not old["balanced"]
