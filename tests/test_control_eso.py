"""The extended state observer: pole placement, convergence rate, discretisation stability."""

import math

import numpy as np
import pytest
import scipy.linalg

from gcs.control.eso import ExtendedStateObserver, advance, current_observer_gains


def _error_matrix(omega_o: float, h: float, a: float = 0.0) -> np.ndarray:
    """(I - L C) Φ of the current observer (its estimation-error dynamics)."""
    eso = ExtendedStateObserver(omega_o, h, "zoh", stiffness_1_s2=a)
    A = np.array([[0.0, 1.0, 0.0], [a, 0.0, 1.0], [0.0, 0.0, 0.0]])
    Phi = scipy.linalg.expm(A * h)
    L = np.array(eso.gains).reshape(3, 1)
    C = np.array([[1.0, 0.0, 0.0]])
    return (np.eye(3) - L @ C) @ Phi


@pytest.mark.parametrize("omega_h", [0.05, 0.3, 1.0, 2.5, 5.0])
@pytest.mark.parametrize("a", [0.0, 18.9])
def test_zoh_observer_poles_sit_at_exp_minus_omega_h(omega_h, a):
    h = 0.01
    M = _error_matrix(omega_h / h, h, a)
    beta = math.exp(-omega_h)
    # characteristic polynomial (z - β)³: compare coefficients, robust for a triple root
    np.testing.assert_allclose(np.poly(M), np.poly([beta, beta, beta]), atol=1e-9)


def test_closed_form_gains_match_ackermann():
    h, w = 0.01, 24.0
    numeric = ExtendedStateObserver(w, h, "zoh", stiffness_1_s2=1e-9).gains
    np.testing.assert_allclose(numeric, current_observer_gains(w, h), rtol=1e-5)


def _disturbance_error(omega_o: float, h: float, t_end: float, d: float = 2.0):
    """ESO on ÿ = d + w (unknown constant d, known w), started with zero state error
    except the disturbance. Returns times and the error z3 - d."""
    eso = ExtendedStateObserver(omega_o, h)
    eso.reset(0.0, 0.0, 0.0)
    y, v = 0.0, 0.0
    ts, errs = [], []
    for k in range(1, round(t_end / h) + 1):
        w = 0.5 * math.sin(3.0 * (k - 1) * h)  # known input held over the step
        y, v = advance(y, v, d + w, 0.0, h)
        eso.update(y, w)
        ts.append(k * h)
        errs.append(eso.z3 - d)
    return np.array(ts), np.array(errs)


@pytest.mark.parametrize("omega_o", [10.0, 20.0, 40.0])
def test_disturbance_estimate_converges_as_its_bandwidth_predicts(omega_o):
    # the continuous bandwidth-parameterised ESO (triple pole at -ω) started with the whole
    # disturbance d unknown: E3(s)/d = (s² + 3ωs + 3ω²)/(s + ω)³, i.e.
    # e3(t) = d e^{-ωt} (1 + ωt + ω²t²/2): the t²e^{-ωt} envelope
    h, d = 0.0005, 2.0
    ts, errs = _disturbance_error(omega_o, h, 12.0 / omega_o, d)
    wt = omega_o * ts
    predicted = -d * np.exp(-wt) * (1.0 + wt + 0.5 * wt**2)
    assert np.max(np.abs(errs - predicted)) < 0.01 * d
    assert abs(errs[-1]) < 1e-3 * d


def test_settling_time_scales_with_one_over_omega_o():
    h = 0.0005
    settle = {}
    for w in (10.0, 20.0, 40.0):
        ts, errs = _disturbance_error(w, h, 2.0)
        outside = np.nonzero(np.abs(errs) > 0.01 * 2.0)[0]
        settle[w] = ts[outside[-1] + 1]
    assert settle[10.0] / settle[20.0] == pytest.approx(2.0, rel=0.1)
    assert settle[20.0] / settle[40.0] == pytest.approx(2.0, rel=0.1)
    # the envelope e^{-ωt}(1 + ωt + ω²t²/2) falls below 1 % at ωt ≈ 8.4
    assert settle[20.0] * 20.0 == pytest.approx(8.4, rel=0.1)


def test_model_assisted_observer_tracks_an_unstable_plant():
    a, h, d = 18.9, 0.01, 0.3
    eso = ExtendedStateObserver(12.0, h, stiffness_1_s2=a)
    eso.reset(0.02)
    y, v = 0.02, 0.0
    for _ in range(200):
        w = -7.0 * (y + 0.2 * v) - d  # a stabilising known input
        y, v = advance(y, v, d + w, a, h)
        eso.update(y, w)
    assert eso.total_disturbance == pytest.approx(a * y + d, abs=1e-3)
    assert eso.z2 == pytest.approx(v, abs=1e-3)


def _closed_loop_peak(discretisation: str, omega_o: float, h: float, steps: int = 400) -> float:
    """LADRC (ω_c = 6) on an exactly discretised double integrator; peak |y| from y0=0.01."""
    kp, kd = 36.0, 12.0
    eso = ExtendedStateObserver(omega_o, h, discretisation)
    eso.reset(0.01)
    y, v, u = 0.01, 0.0, 0.0
    peak = 0.0
    for _ in range(steps):
        y, v = advance(y, v, u, 0.0, h)
        eso.update(y, u)
        z1, z2, z3 = eso.state
        u = -kp * z1 - kd * z2 - z3
        peak = max(peak, abs(y))
        if not math.isfinite(y) or peak > 1e6:
            break
    return peak if math.isfinite(peak) else float("inf")


def test_zoh_stays_stable_where_forward_euler_does_not():
    h = 0.01
    for omega_h in (0.5, 0.8):
        assert _closed_loop_peak("euler", omega_h / h, h) < 0.05
    for omega_h in (1.2, 2.0, 3.0):
        assert _closed_loop_peak("euler", omega_h / h, h) > 1.0  # diverged
        assert _closed_loop_peak("zoh", omega_h / h, h) < 0.05
