"""The in-flight loop-delay estimate: synthetic delays, no excitation, slew, closed loop."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gcs.control.config import ControllerConfig, DelayCompensationConfig
from gcs.control.delay_estimator import LoopDelayEstimator
from gcs.eval.frame_collector import FrameCollector
from gcs.eval.runner import run_scenario

PERIOD_S = 0.01


def _fly(
    estimator: LoopDelayEstimator,
    delay_s: float,
    seconds: float,
    *,
    command_sigma_rad: float = 0.02,
    noise_rad: float = math.radians(0.2),
    offset_rad: tuple[float, float] = (0.0, 0.0),
    seed: int = 0,
    t0_s: float = 0.0,
) -> list[float]:
    """Commands: a random (low-passed) signal; tilt seen: the command `delay_s` earlier,
    plus noise and a constant offset. Returns the horizon after every sample."""
    rng = np.random.default_rng(seed)
    n = round(seconds / PERIOD_S)
    lag = round(delay_s / PERIOD_S)
    raw = rng.normal(0.0, command_sigma_rad, (n + lag, 2))
    cmd = np.empty_like(raw)
    state = np.zeros(2)
    for i, value in enumerate(raw):
        state += 0.5 * (value - state)
        cmd[i] = state
    out = []
    for i in range(lag, n + lag):
        t = t0_s + (i - lag) * PERIOD_S
        estimator.command(t, *cmd[i])
        seen = cmd[i - lag] + rng.normal(0.0, noise_rad, 2) + offset_rad
        out.append(estimator.observe(t, *seen))
    return out


@pytest.mark.parametrize("delay_s", [0.06, 0.11, 0.17])
def test_finds_a_pure_delay(delay_s):
    est = LoopDelayEstimator(DelayCompensationConfig())
    horizons = _fly(est, delay_s, 6.0, offset_rad=(0.01, -0.02))
    assert horizons[0] == pytest.approx(0.09)
    # commands are held for a period, so every delay in (D - period, D] fits exactly
    assert delay_s - PERIOD_S - 1e-3 <= est.best_s <= delay_s + 1e-3
    assert delay_s - PERIOD_S - 1e-3 <= horizons[-1] <= delay_s + 1e-3


def test_holds_the_configured_horizon_without_excitation():
    est = LoopDelayEstimator(DelayCompensationConfig(latency_s=0.03, actuator_lag_s=0.05))
    horizons = _fly(est, 0.15, 5.0, command_sigma_rad=1e-5, noise_rad=1e-5)
    assert est.best_s is None
    assert horizons == pytest.approx([0.08] * len(horizons))


def test_moves_no_faster_than_its_slew_rate():
    # the steady slew (the start-up's faster one: tests/test_control_delay_startup.py)
    delay = DelayCompensationConfig(estimate_slew=0.02, estimate_startup_s=0.0)
    est = LoopDelayEstimator(delay)
    horizons = np.array(_fly(est, 0.2, 4.0))
    steps = np.abs(np.diff(horizons))
    assert steps.max() <= 0.02 * PERIOD_S + 1e-3  # plus the 1 ms rounding
    assert horizons[-1] > 0.09 + 0.02 * 1.5  # it did move, at about the slew rate
    assert horizons[-1] < 0.09 + 0.02 * 4.0 + 1e-3


def test_config_rejects_a_bad_range():
    with pytest.raises(ValueError, match="horizon_range_s"):
        DelayCompensationConfig(horizon_range_s=(0.2, 0.1))
    with pytest.raises(ValueError, match="estimate_window_s"):
        DelayCompensationConfig(estimate_window_s=0.0)


def _hover(latency: str, estimate: bool):
    base = ControllerConfig()
    config = dataclasses.replace(
        base, delay=dataclasses.replace(base.delay, estimate_horizon=estimate)
    )
    collector = FrameCollector()
    result = run_scenario("hover", "adrc", latency, 0, config=config, telemetry=collector)
    return result, collector.columns()


def test_closed_loop_follows_a_slow_link():
    # 100 ms of transport delay against the configured τ̂ = 40 ms: with the horizon fixed
    # at τ̂ + actuator lag the pendulum falls; measured in flight it balances. (At 80 ms
    # the default tilt smoothing and tilt limit now balance even the fixed horizon.)
    fixed, _ = _hover("100", estimate=False)
    assert not fixed.metrics["balanced"]
    measured, cols = _hover("100", estimate=True)
    assert measured.metrics["balanced"]
    assert measured.metrics["r_mae_mm"] < 15.0  # steady, not a limit cycle (12.8 mm measured)
    horizon = cols["est/loop_delay_s"]
    assert horizon[0] == pytest.approx(0.09)
    # transport 100 ms + the attitude loop's ~50 ms: the horizon settles well above 90 ms
    assert 0.135 <= float(np.median(horizon[-1000:])) <= 0.17  # 0.147 measured


def test_closed_loop_at_the_paper_latency_stays_near_the_configured_horizon():
    _, cols = _hover("paper", estimate=True)
    assert abs(float(np.median(cols["est/loop_delay_s"][-1000:])) - 0.09) <= 0.01


@pytest.mark.parametrize("kind", ["adrc", "lqr"])
def test_the_fit_runs_after_the_command_and_the_caller_cannot_change_the_result(kind, monkeypatch):
    # The evaluator (like the station) runs the fit once the command is out, with
    # `complete_sample`; a caller that never calls it gets it at the next `update`. Both
    # must command exactly the same: fly a closed loop at 80 ms (so the horizon moves)
    # and replay its measurements into a fresh controller without the call.
    import gcs.station.core as core

    make = core.make_controller
    flown = []

    def recording(config: ControllerConfig):
        ctrl = make(config)
        update = ctrl.update

        def record(meas, ref):
            cmd = update(meas, ref)
            flown.append((meas, ref, (*cmd.quat_wxyz, cmd.thrust_norm)))
            return cmd

        ctrl.update = record
        recording.config = config
        return ctrl

    monkeypatch.setattr(core, "make_controller", recording)
    result = run_scenario("hover", kind, "80", 0)
    assert result.metrics["balanced"] and len(flown) > 1000

    replay = make(recording.config)
    horizons = []
    for meas, ref, sent in flown:
        cmd = replay.update(meas, ref)
        assert (*cmd.quat_wxyz, cmd.thrust_norm) == sent
        horizons.append(replay.estimates()["loop_delay_s"])
    assert max(horizons) - min(horizons) > 0.02  # the estimate moved


def test_deferred_commands_and_samples_give_the_same_estimate_bit_for_bit():
    """`defer_command` + `defer` + `flush` (the controllers, after the set-point is out)
    is `command` + `observe` in the same order, including a second command deferred
    before a flush (it is recorded first)."""
    direct = LoopDelayEstimator(DelayCompensationConfig())
    deferred = LoopDelayEstimator(DelayCompensationConfig())
    rng = np.random.default_rng(5)
    cmd = np.zeros(2)
    history: list[np.ndarray] = []
    for i in range(800):
        t = i * PERIOD_S
        cmd = 0.5 * cmd + 0.5 * rng.normal(0.0, 0.02, 2)
        history.append(cmd.copy())
        seen = history[max(0, i - 9)] + rng.normal(0.0, 0.003, 2)
        direct.command(t, *cmd)
        deferred.defer_command(t, *cmd)
        if i % 50 == 7:  # two commands before one flush
            t2 = t + 0.5 * PERIOD_S
            direct.command(t2, *(cmd + 0.001))
            deferred.defer_command(t2, *(cmd + 0.001))
        expected = direct.observe(t, *seen)
        deferred.defer(t, *seen)
        assert deferred.flush() == expected
        assert deferred.best_s == direct.best_s
    assert direct.best_s is not None
    assert deferred.flush() is None
