"""The pendulum reference's derivatives fed to the middle loop, bounded and held while
the reference is clipped (`PositionLoopConfig.pendulum_ref_*`)."""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import pytest

from gcs.control.cascade import CascadeADRC
from gcs.control.config import ControllerConfig, PositionLoopConfig
from gcs.control.position_loop import OuterAxis
from gcs.core.types import Measurement, RefSample
from gcs.eval.runner import run_scenario

DEFAULT = ControllerConfig()


def _position(**changes: Any) -> ControllerConfig:
    return dataclasses.replace(DEFAULT, position=dataclasses.replace(DEFAULT.position, **changes))


RAW = _position(
    pendulum_ref_derivatives=True,
    pendulum_ref_rate_limit_m_s=None,
    pendulum_ref_acc_limit_m_s2=None,
)
UNDERIVED = _position(pendulum_ref_derivatives=False)


@pytest.mark.parametrize("field", ["pendulum_ref_rate_limit_m_s", "pendulum_ref_acc_limit_m_s2"])
def test_a_derivative_bound_must_be_positive(field):
    with pytest.raises(ValueError, match=field):
        PositionLoopConfig(**{field: 0.0})


def _outer_step(config: ControllerConfig, lean_rate_m_s: float) -> OuterAxis:
    axis = OuterAxis(config)
    axis.reset(0.0, 0.0, 0.0, 0.0)
    axis.step(0.02, 0.0, 0.05, lean_rate_m_s, 0.0, 0.0, 0.0, 25.0)
    return axis


def test_the_bounds_hold_the_feedback_derivatives_and_only_them():
    raw = _outer_step(RAW, 0.4)  # a knocked rod: 50 mm of lean moving at 0.4 m/s
    assert abs(raw.fb_rate_m_s) > 0.1 and abs(raw.fb_acc_m_s2) > 1.0
    bounded = _outer_step(
        _position(
            pendulum_ref_derivatives=True,
            pendulum_ref_rate_limit_m_s=0.03,
            pendulum_ref_acc_limit_m_s2=0.05,
        ),
        0.4,
    )
    assert abs(bounded.fb_rate_m_s) == pytest.approx(0.03)
    assert abs(bounded.fb_acc_m_s2) == pytest.approx(0.05)
    assert bounded.ref_m == raw.ref_m  # r_d itself is not touched


def _clipped_cascade(holds: bool) -> CascadeADRC:
    """Balancing upright 2 m from a set point: the outer law asks for far more lean than
    the 0.10 m limit, and the rod starts to move."""
    ctrl = CascadeADRC(
        dataclasses.replace(
            RAW,
            position=dataclasses.replace(RAW.position, pendulum_ref_clip_holds_derivatives=holds),
        )
    )
    far = RefSample([2.0, 0.0, 0.8])
    for k in range(30):
        ctrl.update(Measurement(0.01 * k, [0, 0, 0.8], [1, 0, 0, 0], 0.001 * k, 0.0), far)
        ctrl.complete_sample()
    assert ctrl.balancing
    return ctrl


def test_a_clipped_reference_is_given_to_the_middle_loop_as_standing_still():
    held = _clipped_cascade(True)
    assert math.hypot(held._x.ref_m, held._y.ref_m) == pytest.approx(0.10)
    assert _derivatives(held) == (0.0, 0.0, 0.0, 0.0)
    free = _clipped_cascade(False)
    assert math.hypot(free._x.ref_m, free._y.ref_m) == pytest.approx(0.10)
    assert max(abs(v) for v in _derivatives(free)) > 1e-3


def _derivatives(ctrl: CascadeADRC) -> tuple[float, float, float, float]:
    x, y = ctrl._x, ctrl._y  # the outer axes' references handed to the middle loop
    return (x.ref_rate_m_s, x.ref_acc_m_s2, y.ref_rate_m_s, y.ref_acc_m_s2)


@functools.cache
def _fly(scenario: str, config: ControllerConfig) -> dict[str, Any]:
    return run_scenario(scenario, "adrc", "paper", 0, config=config).metrics


def test_bounded_derivatives_keep_the_knock_and_track_the_fast_circle_better():
    # Raw derivatives lose the default knock at 100 ms of latency; bounded, the knock is
    # balanced there and circle-fast is flown nearer its radius than without derivatives.
    assert not run_scenario("knock", "adrc", "100", 0, config=RAW).metrics["balanced"]
    assert run_scenario("knock", "adrc", "100", 0, config=DEFAULT).metrics["balanced"]
    assert _fly("knock", DEFAULT)["balanced"]
    assert DEFAULT.position.pendulum_ref_derivatives
    bounded = _fly("circle-fast", DEFAULT)
    assert bounded["balanced"]
    assert bounded["track_rmse_mm"] < 0.7 * _fly("circle-fast", UNDERIVED)["track_rmse_mm"]
