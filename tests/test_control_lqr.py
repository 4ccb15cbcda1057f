"""The LQR baseline: gains against python-control, the paper's vehicle-loop gains."""

import control
import numpy as np
import pytest

from gcs.control.config import ControllerConfig, LQRConfig
from gcs.control.lqr import LQRController, lqr_gain, paper_model
from gcs.core import frames
from gcs.core.types import Measurement, RefSample


def test_gains_agree_with_python_control_for_the_papers_q_and_r():
    cfg = LQRConfig()
    A, B = paper_model(0.39, 9.81)
    K_ref, _, _ = control.lqr(A, B, np.diag(cfg.q_diag), np.diag(cfg.r_diag))
    K = lqr_gain(0.39, 9.81, cfg)
    np.testing.assert_allclose(K, np.asarray(K_ref), rtol=1e-8, atol=1e-10)


def test_vehicle_loop_gains_position_one_velocity_near_095_not_19588():
    K = lqr_gain(0.39, 9.81, LQRConfig())
    # u = -K ξ; ξ = [r ṙ s ṡ x ẋ y ẏ]: the x-axis row acts on (x, ẋ) at columns 4, 5
    assert K[0, 4] == pytest.approx(-1.0, abs=1e-9)  # positive feedback on x, gain 1
    assert K[0, 5] == pytest.approx(-0.9485, abs=5e-4)
    assert abs(K[0, 5]) != pytest.approx(1.9588, abs=0.5)
    assert K[0, 0] == pytest.approx(-13.879, abs=1e-3)
    assert K[0, 1] == pytest.approx(-3.111, abs=1e-3)
    # the two axes decouple with the same gains
    np.testing.assert_allclose(K[1, [2, 3, 6, 7]], K[0, [0, 1, 4, 5]])
    A, B = paper_model(0.39, 9.81)
    assert np.max(np.linalg.eigvals(A - B @ K).real) < -1.0


def test_same_measurements_give_the_same_commands():
    def fly(ctrl):
        rng = np.random.default_rng(3)
        out = []
        for k in range(300):
            m = Measurement(
                0.01 * k,
                np.array([0.0, 0.0, 0.8]) + rng.normal(0, 5e-4, 3),
                frames.euler_to_quat(*rng.normal(0, 3e-3, 3)),
                0.02 * np.cos(0.01 * k) + rng.normal(0, 5e-4),
                -0.01 + rng.normal(0, 5e-4),
            )
            cmd = ctrl.update(m, RefSample([0.0, 0.0, 0.8]))
            out.append((*cmd.quat_wxyz, cmd.thrust_norm))
        return np.array(out)

    ctrl = LQRController(ControllerConfig())
    first = fly(ctrl)
    ctrl.reset()
    np.testing.assert_array_equal(first, fly(ctrl))
    np.testing.assert_array_equal(first, fly(LQRController(ControllerConfig())))
    assert np.ptp(first[:, 2]) > 0.01  # it did command something
