"""The loop-delay estimate's start-up: a short window and a fast slew for the first seconds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gcs.control.config import ControllerConfig, DelayCompensationConfig
from gcs.control.delay_estimator import LoopDelayEstimator
from gcs.eval.montecarlo import draw_flights
from gcs.eval.runner import run_scenario

PERIOD_S = 0.01
TRUE_DELAY_S = 0.15  # 110 ms of transport and the attitude loop's lag


def _fly(estimator: LoopDelayEstimator, seconds: float, seed: int = 0) -> np.ndarray:
    """A low-passed random tilt command, seen `TRUE_DELAY_S` later with mocap noise;
    the horizon after every sample."""
    rng = np.random.default_rng(seed)
    n = round(seconds / PERIOD_S)
    lag = round(TRUE_DELAY_S / PERIOD_S)
    raw = rng.normal(0.0, 0.02, (n + lag, 2))
    cmd = np.empty_like(raw)
    state = np.zeros(2)
    for i, value in enumerate(raw):
        state += 0.5 * (value - state)
        cmd[i] = state
    out = []
    for i in range(lag, n + lag):
        t = (i - lag) * PERIOD_S
        estimator.command(t, *cmd[i])
        seen = cmd[i - lag] + rng.normal(0.0, math.radians(0.2), 2)
        out.append(estimator.observe(t, *seen))
    return np.array(out)


def _at(horizons: np.ndarray, t_s: float) -> float:
    return float(horizons[round(t_s / PERIOD_S) - 1])


# The data clock starts once the command history spans the candidate grid (0.25 s).


def test_the_start_up_reaches_the_loop_delay_in_the_first_three_quarters_of_a_second():
    horizons = _fly(LoopDelayEstimator(DelayCompensationConfig()), 3.0)
    assert horizons[0] == pytest.approx(0.09)
    assert abs(_at(horizons, 0.7) - TRUE_DELAY_S) <= 0.011


def test_without_the_start_up_it_still_holds_the_configured_guess_then():
    steady = DelayCompensationConfig(estimate_startup_s=0.0)
    horizons = _fly(LoopDelayEstimator(steady), 3.0)
    # the 0.5 s window is not full before 0.75 s
    assert _at(horizons, 0.7) == pytest.approx(0.09)
    assert abs(_at(horizons, 3.0) - TRUE_DELAY_S) <= 0.011  # it gets there later


def test_after_the_start_up_the_steady_slew_applies():
    delay = DelayCompensationConfig(estimate_startup_s=1.0, estimate_slew=0.02)
    est = LoopDelayEstimator(delay)
    horizons = _fly(est, 4.0)
    after = horizons[round(1.4 / PERIOD_S) :]
    assert np.abs(np.diff(after)).max() <= 0.02 * PERIOD_S + 1e-3  # plus the 1 ms rounding


@pytest.mark.parametrize(
    "key, value",
    [
        ("estimate_startup_s", -1.0),
        ("estimate_startup_window_s", 0.0),
        ("estimate_startup_slew", 0.0),
    ],
)
def test_config_rejects_a_bad_start_up(key, value):
    with pytest.raises(ValueError, match=key):
        DelayCompensationConfig(**{key: value})


def _monte_carlo_flight(index: int, startup_s: float) -> dict:
    """Flight `index` of `flypend-eval sweep montecarlo` (seed 0), ADRC."""
    draw = draw_flights(index + 1)[index]
    # Flown as measured: 10 ms tilt smoothing, no reference derivatives. With the
    # defaults this flight balances without the start-up too, but dips 212 mm (110 mm
    # with it).
    base = ControllerConfig(tilt_smoothing_s=0.01)
    base = dataclasses.replace(
        base, position=dataclasses.replace(base.position, pendulum_ref_derivatives=False)
    )
    config = dataclasses.replace(
        base, delay=dataclasses.replace(base.delay, estimate_startup_s=startup_s)
    )
    result = run_scenario(
        "hover", "adrc", draw.latency(), draw.seed, config=config, **draw.run_options()
    )
    a = result.log.array
    return {**result.metrics, "z_min_error_m": float(np.min(a[:, 3] - a[:, 6]))}


def test_the_start_up_saves_a_noisy_slow_link_flight_of_the_monte_carlo():
    # Flight 85: 73 ms of latency (the station assumes 40), 0.82 mm of mocap noise. With
    # the horizon at its 90 ms guess through the catch of the starting lean, the noisy
    # tilt command takes the collective thrust and the vehicle sinks to the floor
    # (measured -555 mm at 2.6 s); with the start-up it dips 124 mm and balances.
    steady = _monte_carlo_flight(85, 0.0)
    assert not steady["balanced"]
    assert steady["z_min_error_m"] < -0.3
    started = _monte_carlo_flight(85, DelayCompensationConfig().estimate_startup_s)
    assert started["balanced"]
    assert started["z_min_error_m"] > -0.2
