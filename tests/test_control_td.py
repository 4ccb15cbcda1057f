"""Han's fhan and the tracking differentiator (Eq. 24-26)."""

import math

import numpy as np
import pytest

from gcs.control.td import TrackingDifferentiator, fhan


@pytest.mark.parametrize(("step", "r0"), [(1.0, 100.0), (0.05, 300.0), (2.0, 20.0)])
def test_fhan_brings_a_step_to_rest_in_about_two_sqrt_step_over_r0(step, r0):
    h = 0.001
    td = TrackingDifferentiator(r0, h, h)
    td.reset(0.0)
    values, rates = [], []
    for _ in range(int(3.0 * 2.0 * math.sqrt(step / r0) / h) + 10):
        v, dv = td.update(step)
        values.append(v)
        rates.append(dv)
    values = np.array(values)
    rates = np.array(rates)
    at_rest = np.nonzero((np.abs(values - step) < 1e-3 * step) & (np.abs(rates) < 1e-2 * step))[0]
    t_rest = (at_rest[0] + 1) * h
    assert t_rest == pytest.approx(2.0 * math.sqrt(step / r0), rel=0.1)
    assert values.max() <= step * (1 + 1e-3)  # no overshoot
    assert np.abs(np.diff(rates)).max() <= r0 * h * (1 + 1e-9)  # acceleration bounded by r0


def test_fhan_is_odd_and_saturates_at_r0():
    assert fhan(0.3, -0.1, 50.0, 0.01) == pytest.approx(-fhan(-0.3, 0.1, 50.0, 0.01))
    assert abs(fhan(10.0, 0.0, 50.0, 0.01)) == pytest.approx(50.0)
    assert fhan(0.0, 0.0, 50.0, 0.01) == 0.0


def test_td_rate_and_prediction_follow_a_smooth_signal():
    h, tau = 0.01, 0.04
    td = TrackingDifferentiator(300.0, h, h)
    w = 2.0
    td.reset(0.0, 0.05 * w)
    errs_rate, errs_pred, errs_raw = [], [], []
    for k in range(1, 400):
        t = k * h
        td.update(0.05 * math.sin(w * t))
        if t > 1.0:
            errs_rate.append(td.rate - 0.05 * w * math.cos(w * t))
            errs_pred.append(td.predict(tau) - 0.05 * math.sin(w * (t + tau)))
            errs_raw.append(0.05 * math.sin(w * t) - 0.05 * math.sin(w * (t + tau)))
    assert np.max(np.abs(errs_rate)) < 0.01 * 0.05 * w * 10
    # Eq. 26 predicts y(t + τ̂) better than the raw measurement does
    assert np.max(np.abs(errs_pred)) < 0.3 * np.max(np.abs(errs_raw))


def test_a_longer_filter_horizon_h0_adds_lag():
    """h0 filters more but delays ỹ (≈ 2·h0 - h here): the reason τ̂ must cover it."""
    h, w = 0.01, 2.0
    lags = []
    for h0 in (0.01, 0.02, 0.04):
        td = TrackingDifferentiator(300.0, h0, h)
        td.reset(0.0, 0.05 * w)
        worst = 0.0
        for k in range(1, 400):
            t = k * h
            td.update(0.05 * math.sin(w * t))
            if t > 1.0:
                worst = max(worst, abs(td.value - 0.05 * math.sin(w * t)))
        lags.append(worst / (0.05 * w))
    assert lags[0] < lags[1] < lags[2]
    assert lags == pytest.approx([2 * h0 - h for h0 in (0.01, 0.02, 0.04)], rel=0.1)
