"""References: position, velocity and acceleration consistent and bounded."""

import numpy as np
import pytest

from gcs.control.eso import advance
from gcs.control.predictor import InputHistory, propagate
from gcs.core.reference import Circle, Hover, SmoothStep


def _check_derivatives(ref, t0, t1, dt=1e-3):
    ts = np.arange(t0, t1, dt)
    P = np.array([ref.sample(t).pos_m for t in ts])
    V = np.array([ref.sample(t).vel_m_s for t in ts])
    A = np.array([ref.sample(t).acc_m_s2 for t in ts])
    np.testing.assert_allclose(np.gradient(P, ts, axis=0)[1:-1], V[1:-1], atol=5e-4)
    np.testing.assert_allclose(np.gradient(V, ts, axis=0)[1:-1], A[1:-1], atol=5e-4)
    return P, V, A


def test_hover_is_still():
    s = Hover([1.0, 2.0, 0.8]).sample(3.0)
    assert s.pos_m.tolist() == [1.0, 2.0, 0.8]
    assert not s.vel_m_s.any() and not s.acc_m_s2.any()


def test_smooth_step_has_bounded_continuous_derivatives():
    ref = SmoothStep([0, 0, 0.8], [1.0, 0, 0.8], 5.0, 4.0)
    P, V, A = _check_derivatives(ref, 0.0, 12.0)
    assert P[0].tolist() == [0, 0, 0.8] and P[-1] == pytest.approx([1.0, 0, 0.8])
    assert V[:, 0].max() == pytest.approx(2.4609 / 4.0, rel=1e-3)
    assert np.abs(A[:, 0]).max() == pytest.approx(9.372 / 16.0, rel=1e-3)
    assert np.abs(np.diff(A[:, 0])).max() < 0.01  # no acceleration jumps
    # nor snap jumps (a septic blend's snap jumps by 840·|Δ|/T⁴ = 3.3 m/s⁴ at each end)
    snap = np.gradient(np.gradient(A[:, 0], 1e-3), 1e-3)
    assert np.abs(np.diff(snap[2:-2])).max() < 0.05


def test_circle_spins_up_smoothly_then_runs_at_its_radius_and_period():
    ref = Circle([0, 0, 0.8], 1.0, 10.0, 5.0)
    _, _, A = _check_derivatives(ref, 0.0, 40.0)
    assert ref.sample(4.0).pos_m.tolist() == [0, 0, 0.8]
    for t in (16.0, 23.0, 31.0):
        s = ref.sample(t)
        assert np.hypot(*(s.pos_m[:2])) == pytest.approx(1.0)
        assert np.linalg.norm(s.vel_m_s) == pytest.approx(2 * np.pi / 10.0)
        assert np.linalg.norm(s.acc_m_s2) == pytest.approx((2 * np.pi / 10.0) ** 2)
    assert np.abs(np.diff(A, axis=0)).max() < 0.01
    a_max = (2 * np.pi / 3.0) ** 2 * 0.5
    fast = Circle([0, 0, 0.8], 0.5, 3.0, 5.0)
    acc = [np.linalg.norm(fast.sample(t).acc_m_s2) for t in np.arange(0, 40, 0.01)]
    assert max(acc) < 1.6 * a_max


def test_input_history_holds_values_and_averages_intervals():
    hist = InputHistory(keep_s=1.0)
    hist.reset(0.5)
    hist.record(1.0, 2.0)
    hist.record(1.5, -1.0)
    assert hist.value_at(0.9) == 0.5
    assert hist.value_at(1.2) == 2.0
    assert hist.mean(1.0, 2.0) == pytest.approx(0.5)
    segments = hist.segments(0.8, 1.7)
    assert [w for _, w in segments] == [0.5, 2.0, -1.0]
    assert [dt for dt, _ in segments] == pytest.approx([0.2, 0.5, 0.2])


def test_propagate_is_the_exact_model():
    a, f = 18.9, 0.3
    segs = [(0.02, 1.0), (0.03, -2.0)]
    y, v = propagate(0.01, 0.1, f + a * 0.01, a, segs)
    y_ref, v_ref = 0.01, 0.1
    for dt, w in segs:
        y_ref, v_ref = advance(y_ref, v_ref, f + w, a, dt)
    assert (y, v) == pytest.approx((y_ref, v_ref))
    # cross-check advance against a fine Euler integration
    yy, vv = 0.01, 0.1
    for _ in range(20000):
        yy, vv = yy + 1e-6 * vv, vv + 1e-6 * (a * yy + f + 1.0)
    assert advance(0.01, 0.1, f + 1.0, a, 0.02) == pytest.approx((yy, vv), rel=1e-4)
