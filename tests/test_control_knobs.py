"""Every ablation switch of `[control]` changes the flight, measurably and for its reason.

Each test flies the bundled vehicle in lockstep (`gcs.eval.runner.run_scenario`, the
paper's 40 ms, seed 0) with the default and with the switch flipped; a switch that did
nothing would fly the default's numbers and fail. The runs are deterministic, so the
thresholds leave a wide margin around the measured figures quoted with them.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import pytest

from gcs.control.cascade import CascadeADRC
from gcs.control.config import ControllerConfig
from gcs.control.types import Measurement, RefSample
from gcs.eval.runner import run_scenario

DEFAULT = ControllerConfig()


def _with(section: str | None = None, **changes: Any) -> ControllerConfig:
    if section is None:
        return dataclasses.replace(DEFAULT, **changes)
    part = dataclasses.replace(getattr(DEFAULT, section), **changes)
    return dataclasses.replace(DEFAULT, **{section: part})


@functools.cache
def _fly(scenario: str, controller: str = "adrc", config: ControllerConfig = DEFAULT):
    return run_scenario(scenario, controller, "paper", 0, config=config).metrics


# --- the paper's versions of the defaults (docs/control.md, "Why the defaults differ") ---


@pytest.mark.parametrize("controller", ["adrc", "lqr"])
def test_without_lever_compensation_the_pivot_lever_arm_drops_the_pendulum(controller):
    # The paper's Assumption 1 (pivot at the centre of mass) on a vehicle whose pivot sits
    # 7 cm above it: the pendulum feels d·n̈, which reverses sign above sqrt(g/d), and the
    # loops go unstable within a second or two (measured 1.5 s ADRC, 0.8 s LQR).
    assert _fly("hover", controller)["balanced"]
    paper = _fly("hover", controller, _with("pendulum", lever_compensation=False))
    assert not paper["balanced"]
    assert paper["sim_seconds"] < 5.0


@pytest.mark.parametrize("controller", ["adrc", "lqr"])
@pytest.mark.parametrize("method", ["td", "none"])
def test_only_the_model_predictor_holds_the_papers_loop_delay(controller, method):
    # About 100 ms of effective delay (transport, command hold, attitude loop). The
    # paper's TD (Eq. 24-26) extrapolates the measurement over τ̂ but feeds the observers
    # the command of now; "none" predicts nothing. Both fall within 2 s (measured
    # 1.6-1.9 s); the model predictor runs the commands already sent forward and holds.
    assert _fly("hover", controller)["balanced"]
    other = _fly("hover", controller, _with("delay", method=method))
    assert not other["balanced"]
    assert other["sim_seconds"] < 5.0


def test_the_pure_total_disturbance_observer_is_too_slow_at_the_default_bandwidth():
    # Without the known 3g/4L·r term in its model the ESO has to track the pendulum's
    # unstable pole with z3 alone; ω_o = 11 rad/s is not enough (falls after 2.1 s).
    paper = _fly("hover", config=_with("pendulum", model_assisted=False))
    assert not paper["balanced"]
    assert paper["sim_seconds"] < 5.0


def test_the_vehicle_position_output_limit_cycles_where_the_flat_output_holds():
    # x responds to a fast change of r with -(4/3)·r̈ first (a right-half-plane zero at
    # sqrt(3g/4L)); the flat output x + 4r/3 has none. Hover x rms: 5.3 mm flat,
    # 235 mm with the paper's x.
    flat = _fly("hover")
    vehicle = _fly("hover", config=_with("position", output="vehicle"))
    assert flat["x_rms_mm"] < 10.0
    assert vehicle["x_rms_mm"] > 10.0 * flat["x_rms_mm"]


def test_the_papers_outer_observer_input_leaves_the_lean_unmodelled():
    # Told b_x·r_d (the paper) the outer observer assumes the pendulum follows its
    # reference at once; the lag of the middle loop becomes a disturbance it chases.
    # Hover x rms: 5.3 mm with the measured lean, 379 mm with r_d.
    paper = _fly("hover", config=_with("position", observer_input="pendulum_ref"))
    assert paper["balanced"]
    assert paper["x_rms_mm"] > 10.0 * _fly("hover")["x_rms_mm"]


def test_the_forward_euler_observer_recovers_from_a_knock_more_slowly():
    # The paper's Eq. 15: poles at 1 - ω_o·h instead of exp(-ω_o·h) and no use of the
    # newest sample, so more phase lag. Knock: x rms 5.2 -> 10.1 mm, recovery 4.8 -> 5.7 s.
    zoh = _fly("knock")
    euler = _fly("knock", config=_with(eso_discretisation="euler"))
    assert zoh["balanced"] and euler["balanced"]
    assert euler["x_rms_mm"] > 1.5 * zoh["x_rms_mm"]
    assert euler["knock_recovery_s"] > zoh["knock_recovery_s"] + 0.4


def test_the_commanded_tilt_as_observer_input_recovers_from_a_knock_more_slowly():
    # After a knock the tilt command is large and rate-limited and the attitude loop lags
    # it by more than its small-signal 50 ms; fed that command instead of the measured
    # tilt, the pendulum observers take the difference for a disturbance.
    # Knock: x rms 5.2 -> 9.0 mm, recovery 4.8 -> 7.4 s.
    measured = _fly("knock")
    commanded = _fly("knock", config=_with("delay", measured_tilt_input=False))
    assert commanded["balanced"]
    assert commanded["x_rms_mm"] > 1.4 * measured["x_rms_mm"]
    assert commanded["knock_recovery_s"] > measured["knock_recovery_s"] + 1.0


# --- tuning trade-offs -----------------------------------------------------------------


def test_pendulum_ref_derivatives_trade_the_knock_for_fast_tracking():
    # dr_d/dt and d²r_d/dt² from the outer law let the middle loop follow r_d without lag:
    # circle-fast tracking rmse 291 -> 160 mm; but the larger braking lean after the
    # default knock overshoots and the pendulum falls.
    derivatives = _with("position", pendulum_ref_derivatives=True)
    assert (
        _fly("circle-fast", config=derivatives)["track_rmse_mm"]
        < 0.7 * _fly("circle-fast")["track_rmse_mm"]
    )
    assert _fly("knock")["balanced"]
    assert not _fly("knock", config=derivatives)["balanced"]


def test_the_tilt_rate_limit_is_what_survives_the_default_knock():
    # Unlimited, the braking after the knock steps the tilt faster than the attitude
    # loop follows, the predictor's model of it is wrong, and the pendulum falls (20.7 s).
    assert _fly("knock")["balanced"]
    unlimited = _fly("knock", config=_with(tilt_rate_limit_rad_s=None))
    assert not unlimited["balanced"]


# --- lifecycle -------------------------------------------------------------------------


def _upright(ctrl: CascadeADRC, samples: int, t0_s: float = 0.0) -> None:
    for k in range(samples):
        meas = Measurement(t0_s + 0.01 * k, [0, 0, 0.8], [1, 0, 0, 0], 0.0, 0.0)
        ctrl.update(meas, RefSample([0.0, 0.0, 0.8]))


def test_auto_engage_off_waits_for_the_station_to_allow_balancing():
    ctrl = CascadeADRC(_with(auto_engage=False))
    _upright(ctrl, 20)  # upright, inside the switch-on window: still only hovering
    assert not ctrl.balancing
    ctrl.set_balancing(True)
    _upright(ctrl, 1, t0_s=0.2)
    assert ctrl.balancing
    auto = CascadeADRC()
    _upright(auto, 1)
    assert auto.balancing


def test_a_yaw_set_point_is_held_whatever_the_measured_yaw():
    ctrl = CascadeADRC(_with(yaw_setpoint_rad=0.5))
    quat_yaw_1 = [0.8775825618903728, 0.0, 0.0, 0.479425538604203]  # yaw 1 rad
    cmd = ctrl.update(Measurement(0.0, [0, 0, 0.8], quat_yaw_1, 0.0, 0.0), RefSample([0, 0, 0.8]))
    assert cmd.yaw_rad == pytest.approx(0.5)
    free = CascadeADRC()
    cmd = free.update(Measurement(0.0, [0, 0, 0.8], quat_yaw_1, 0.0, 0.0), RefSample([0, 0, 0.8]))
    assert cmd.yaw_rad == pytest.approx(1.0)
