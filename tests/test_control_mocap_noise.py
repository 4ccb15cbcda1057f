"""The in-flight mocap noise estimate (`gcs.control.mocap_noise`) and the tilt smoothing
it sets (`ControllerConfig.tilt_smoothing_at`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.control.config import ControllerConfig
from gcs.control.mocap_noise import MocapNoise


def _feed(noise: MocapNoise, t_s: np.ndarray, r_m: np.ndarray, s_m: np.ndarray) -> float:
    for t, r, s in zip(t_s, r_m, s_m, strict=True):
        noise.update(float(t), float(r), float(s))
    return noise.sigma_m


def _swaying(seconds: float, sigma_m: float, seed: int = 3):
    """A pendulum swaying ±20 mm at 0.8 Hz under white noise, 100 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 0.01)
    r = 0.02 * np.sin(2 * math.pi * 0.8 * t) + rng.normal(0.0, sigma_m, t.size)
    s = 0.015 * np.cos(2 * math.pi * 0.5 * t) + rng.normal(0.0, sigma_m, t.size)
    return t, r, s


@pytest.mark.parametrize("sigma_mm", [0.3, 0.7, 1.4])
def test_the_estimate_finds_the_noise_under_the_motion(sigma_mm):
    t, r, s = _swaying(20.0, sigma_mm * 1e-3)
    assert _feed(MocapNoise(prior_m=0.0), t, r, s) == pytest.approx(sigma_mm * 1e-3, rel=0.1)


def test_the_prior_holds_until_the_warm_up_is_done():
    t, r, s = _swaying(0.2, 1e-3)
    assert _feed(MocapNoise(prior_m=5e-4), t, r, s) == 5e-4  # 17 samples: 34 differences
    t, r, s = _swaying(0.5, 1e-3)
    assert _feed(MocapNoise(prior_m=5e-4), t, r, s) == pytest.approx(1e-3, rel=0.35)


def test_a_knock_or_a_glitch_barely_moves_the_estimate():
    t, r, s = _swaying(20.0, 5e-4)
    calm = _feed(MocapNoise(prior_m=0.0), t, r, s)
    # the rod's speed jumps by 0.8 m/s at 10 s (about a 0.01 N·s knock)
    kicked = r + np.where(t > 10.0, 0.8 * (t - 10.0) * np.exp(-(t - 10.0) / 0.3), 0.0)
    assert _feed(MocapNoise(prior_m=0.0), t, kicked, s) == pytest.approx(calm, rel=0.05)
    # a marker glitch of 30 mm in one sample every 2 s: its differences, unclipped, would
    # add 0.002 x 0.018 m² each time to a mean square of 5e-6 m²
    glitched = r.copy()
    glitched[150::200] += 0.03
    assert _feed(MocapNoise(prior_m=0.0), t, glitched, s) == pytest.approx(calm, rel=0.1)


def test_lost_frames_restart_the_differences_instead_of_reading_speed():
    t, r, s = _swaying(20.0, 5e-4)
    moving = r + 0.3 * t  # 0.3 m/s: one lost frame would read 3 mm
    keep = np.ones(t.size, dtype=bool)
    keep[np.random.default_rng(1).choice(t.size, 100, replace=False)] = False
    sigma = _feed(MocapNoise(prior_m=0.0), t[keep], moving[keep], s[keep])
    assert sigma == pytest.approx(5e-4, rel=0.1)


def test_the_smoothing_grows_as_the_noise_squared_between_its_bounds():
    config = ControllerConfig(
        tilt_smoothing_s=0.02, tilt_smoothing_noise_mm=0.9, tilt_smoothing_max_s=0.04
    )
    assert config.tilt_smoothing_at(0.7e-3) == 0.02
    assert config.tilt_smoothing_at(1.1e-3) == pytest.approx(0.02 * (1.1 / 0.9) ** 2)
    assert config.tilt_smoothing_at(2.0e-3) == 0.04
    fixed = ControllerConfig(tilt_smoothing_noise_mm=None)
    assert fixed.tilt_smoothing_at(2.0e-3) == fixed.tilt_smoothing_s
    assert ControllerConfig(tilt_smoothing_s=None).tilt_smoothing_at(2.0e-3) is None


def test_bad_smoothing_keys_are_refused():
    with pytest.raises(ValueError, match="tilt_smoothing_noise_mm"):
        ControllerConfig(tilt_smoothing_noise_mm=0.0)
    with pytest.raises(ValueError, match="tilt_smoothing_max_s"):
        ControllerConfig(tilt_smoothing_max_s=-1.0)
