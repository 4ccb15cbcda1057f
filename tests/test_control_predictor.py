"""The fused predictor of the command path against the list-based model it replaces, and
the law acting on its prediction."""

import math
import random

import pytest

from gcs.control.config import DelayCompensationConfig, PendulumLoopConfig
from gcs.control.ladrc import LADRCLoop
from gcs.control.predictor import InputHistory, predict, propagate


def _with_decaying_offset(segments, offset, tau_s):
    """The readable form: offset·exp(-s/τ), its mean over each segment, added to w."""
    if tau_s <= 0.0:
        return segments
    out = []
    s = 0.0
    for dt, w in segments:
        if dt <= 0.0:
            continue
        mean = offset * tau_s * (math.exp(-s / tau_s) - math.exp(-(s + dt) / tau_s)) / dt
        out.append((dt, w + mean))
        s += dt
    return out


def _random_history(rng: random.Random) -> InputHistory:
    hist = InputHistory(keep_s=0.4)
    hist.reset(rng.uniform(-3.0, 3.0))
    t = rng.uniform(0.0, 1.0)
    for _ in range(rng.randrange(0, 40)):
        t += rng.choice((0.01, 0.02, rng.uniform(0.001, 0.03)))
        hist.record(t, rng.uniform(-5.0, 5.0))
    return hist


@pytest.mark.parametrize("seed", range(6))
def test_predict_equals_propagating_the_segments_bit_for_bit(seed):
    rng = random.Random(seed)
    for _ in range(300):
        hist = _random_history(rng)
        t_end = (hist._t[-1] if hist._t else 1.0) + rng.uniform(-0.05, 0.03)
        horizon = rng.choice((0.0, 0.04, 0.055, rng.uniform(0.001, 0.2)))
        t0 = t_end - horizon
        y, v, f = rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-2, 2)
        a = rng.choice((0.0, 18.86, rng.uniform(0.1, 40.0)))
        offset = rng.choice((0.0, rng.uniform(-2.0, 2.0)))
        tau = rng.choice((0.0, -0.01, 0.03, rng.uniform(0.005, 0.1)))
        segments = hist.segments(t0, t_end)
        if offset != 0.0:
            segments = _with_decaying_offset(segments, offset, tau)
        expected = propagate(y, v, f, a, segments)
        assert predict(hist, t0, t_end, y, v, f, a, offset, tau) == expected


@pytest.mark.parametrize("seed", range(3))
def test_mean_equals_the_average_over_the_segments_bit_for_bit(seed):
    rng = random.Random(100 + seed)
    for _ in range(300):
        hist = _random_history(rng)
        t1 = (hist._t[-1] if hist._t else 1.0) + rng.uniform(-0.05, 0.03)
        t0 = t1 - rng.uniform(0.0, 0.1)
        if t1 <= t0:
            assert hist.mean(t0, t1) == hist.value_at(t0)
            continue
        expected = sum(dt * w for dt, w in hist.segments(t0, t1)) / (t1 - t0)
        assert hist.mean(t0, t1) == expected


def test_predict_over_an_empty_interval_returns_the_state():
    hist = InputHistory(keep_s=1.0)
    hist.record(0.5, 2.0)
    assert predict(hist, 1.0, 1.0, 0.3, -0.2, 1.0, 18.0, 0.5, 0.03) == (0.3, -0.2)
    assert predict(hist, 1.0, 0.9, 0.3, -0.2, 1.0, 0.0) == (0.3, -0.2)


def test_the_law_cancels_the_stiffness_where_the_prediction_ends():
    # A pendulum channel ÿ = a·y + w with its input 100 ms late and an exact observer:
    # acting on the predicted state with the disturbance a·y of that state, the law
    # places the predicted state's poles at ω_c exactly, so y follows the critically
    # damped response from where the prediction starts. Cancelling a·y at the measured
    # y instead leaves a·(y_predicted - y) in the loop: 1.9 mm off this response, 10
    # times the 0.2 mm of the exact law (from y0 = 20 mm).
    a, b, h, y0 = 18.86, -8.35, 0.1, 0.02
    cfg = PendulumLoopConfig()
    delay = DelayCompensationConfig(
        latency_s=h, actuator_lag_s=0.0, attitude_time_constant_s=0.0, estimate_horizon=False
    )
    loop = LADRCLoop(cfg, delay, "zoh", a, a)
    loop.reset(0.0, y0, 0.0, a * y0)
    dt, w_c, k = cfg.period_s, cfg.omega_c_rad_s, math.sqrt(a)
    in_flight = [0.0] * round(h / dt)
    y, v = y0, 0.0
    y_h, v_h = y0 * math.cosh(k * h), y0 * k * math.sinh(k * h)  # where the prediction starts
    worst = 0.0
    for step in range(300):
        t = step * dt
        loop.update(t, y)
        u = loop.control(0.0, 0.0, b)
        loop.apply(t, b * u)
        in_flight.append(b * u)
        w = in_flight.pop(0)
        e = y + w / a
        ch, sh = math.cosh(k * dt), math.sinh(k * dt)
        y, v = -w / a + e * ch + v * sh / k, e * k * sh + v * ch
        s = t + dt - h
        if s > 0.0:
            ideal = (y_h + (v_h + w_c * y_h) * s) * math.exp(-w_c * s)
            worst = max(worst, abs(y - ideal))
    assert worst < 0.5e-3
