"""Every ablation switch of `[control]` changes the flight, measurably and for its reason.

Each test flies the bundled vehicle in lockstep (`gcs.eval.runner.run_scenario`, the
paper's 40 ms, seed 0) with the default and with the switch flipped; a switch that did
nothing would fly the default's numbers and fail. The runs are deterministic, so the
thresholds leave a wide margin around the measured figures quoted with them.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import numpy as np
import pytest

from gcs.control.cascade import CascadeADRC
from gcs.control.config import ControllerConfig
from gcs.control.protocol import make_controller
from gcs.core.types import Measurement, RefSample
from gcs.eval.montecarlo import draw_flights
from gcs.eval.runner import run_scenario
from vehicle_sim.params import SimParams

DEFAULT = ControllerConfig()


def _with(section: str | None = None, **changes: Any) -> ControllerConfig:
    if section is None:
        return dataclasses.replace(DEFAULT, **changes)
    part = dataclasses.replace(getattr(DEFAULT, section), **changes)
    return dataclasses.replace(DEFAULT, **{section: part})


def _sink_m(result) -> float:
    """How far the flight fell below its altitude reference at worst (m, negative)."""
    a = result.log.array
    return float(np.min(a[:, 3] - a[:, 6]))


@functools.cache
def _fly(
    scenario: str,
    controller: str = "adrc",
    config: ControllerConfig = DEFAULT,
    latency: str = "paper",
):
    return run_scenario(scenario, controller, latency, 0, config=config).metrics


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
    # sqrt(3g/4L)); the flat output x + 4r/3 has none. Hover x rms: 4.2 mm flat,
    # 231 mm with the paper's x.
    flat = _fly("hover")
    vehicle = _fly("hover", config=_with("position", output="vehicle"))
    assert flat["x_rms_mm"] < 10.0
    assert vehicle["x_rms_mm"] > 10.0 * flat["x_rms_mm"]


def test_the_papers_outer_observer_input_leaves_the_lean_unmodelled():
    # Told b_x·r_d (the paper) the outer observer assumes the pendulum follows its
    # reference at once; the lag of the middle loop becomes a disturbance it chases.
    # Hover x rms: 4.2 mm with the measured lean, 392 mm with r_d (without the reference
    # derivatives, which take most of that lag away: 3.0 against 17.8 mm with them).
    lagging = {"pendulum_ref_derivatives": False}
    paper = _fly("hover", config=_with("position", observer_input="pendulum_ref", **lagging))
    assert paper["balanced"]
    assert paper["x_rms_mm"] > 10.0 * _fly("hover", config=_with("position", **lagging))["x_rms_mm"]


def test_the_forward_euler_observer_recovers_from_a_knock_more_slowly():
    # The paper's Eq. 15: poles at 1 - ω_o·h instead of exp(-ω_o·h) and no use of the
    # newest sample, so more phase lag. It shows where latency already eats the phase
    # margin: knock at 60 ms, x rms 3.4 -> 7.6 mm, recovery 4.8 -> 6.1 s (at the paper's
    # 40 ms the two recover alike).
    zoh = _fly("knock", latency="60")
    euler = _fly(
        "knock", config=dataclasses.replace(DEFAULT, eso_discretisation="euler"), latency="60"
    )
    assert zoh["balanced"] and euler["balanced"]
    assert euler["x_rms_mm"] > 1.5 * zoh["x_rms_mm"]
    assert euler["knock_recovery_s"] > zoh["knock_recovery_s"] + 0.4


def test_the_commanded_tilt_as_observer_input_recovers_from_a_knock_more_slowly():
    # After a knock the tilt command is large and rate-limited and the attitude loop lags
    # it by more than its small-signal 50 ms; fed that command instead of the measured
    # tilt, the pendulum observers take the difference for a disturbance.
    # Knock at 60 ms: x rms 3.2 -> 8.3 mm, recovery 4.8 -> 6.7 s. Flown without the tilt
    # smoothing, whose extra lag the commanded-tilt observer also has to absorb (with it:
    # x rms 3.4 -> 5.1 mm).
    raw = dataclasses.replace(DEFAULT, tilt_smoothing_s=None)
    measured = _fly("knock", config=raw, latency="60")
    commanded = _fly(
        "knock",
        config=dataclasses.replace(
            raw, delay=dataclasses.replace(raw.delay, measured_tilt_input=False)
        ),
        latency="60",
    )
    assert commanded["balanced"]
    assert commanded["x_rms_mm"] > 1.4 * measured["x_rms_mm"]
    assert commanded["knock_recovery_s"] > measured["knock_recovery_s"] + 1.0


# --- tuning trade-offs -----------------------------------------------------------------


def test_unbounded_pendulum_ref_derivatives_lose_the_knock():
    # Unbounded, dr_d/dt and d²r_d/dt² from the outer law carry a knock's transients into
    # the middle loop, which then asks for tilts the attitude loop cannot give: the
    # default knock is lost from 50 ms of latency (bounded, the default holds it to
    # 120 ms on this seed). Near a reference they stay small: bounded or not, circle-fast
    # is flown to 30 mm, against 56 mm without them.
    unbounded = _with(
        "position",
        pendulum_ref_derivatives=True,
        pendulum_ref_rate_limit_m_s=None,
        pendulum_ref_acc_limit_m_s2=None,
    )
    without = _with("position", pendulum_ref_derivatives=False)
    assert run_scenario("knock", "adrc", "60", 0).metrics["balanced"]
    assert not run_scenario("knock", "adrc", "60", 0, config=unbounded).metrics["balanced"]
    bounded_mm = _fly("circle-fast")["track_rmse_mm"]
    assert bounded_mm < 0.7 * _fly("circle-fast", config=without)["track_rmse_mm"]
    assert abs(_fly("circle-fast", config=unbounded)["track_rmse_mm"] - bounded_mm) < 5.0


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


def test_the_thrust_headroom_tilt_limit_keeps_altitude_but_not_the_pendulum():
    # A vehicle 20 % heavier (hover thrust 0.72: at the 45° tilt limit the level thrust
    # needs 1.01 of the 0.95 limit) knocked with 0.01 N·s: the fixed tilt limit lets it
    # sink (measured -433 mm, the station's supervisor running in lockstep); lowering the
    # tilt limit to keep the altitude loop's thrust holds it within 0.14 m, but the
    # pendulum falls, which is why the headroom limit is off by default.
    nominal = SimParams()
    vehicle = dataclasses.replace(
        nominal.vehicle, mass_kg=1.2 * nominal.vehicle.mass_kg, motor_max_rpm=nominal.max_rpm
    )
    heavy = dataclasses.replace(nominal, vehicle=vehicle)

    def fly(config: ControllerConfig) -> tuple[dict[str, Any], float]:
        result = run_scenario(
            "knock",
            "adrc",
            "paper",
            0,
            config=config,
            sim_params=heavy,
            hover_thrust_norm=heavy.hover_thrust_norm,
            knock_impulse_Ns=0.01,
        )
        return result.metrics, _sink_m(result)

    fixed, sink_fixed_m = fly(DEFAULT)
    headroom, sink_headroom_m = fly(_with("altitude", tilt_headroom_min_deg=20.0))
    assert sink_fixed_m < -0.4
    assert sink_headroom_m > -0.2
    assert headroom["max_tilt_deg"] < fixed["max_tilt_deg"]


def test_tilt_smoothing_keeps_a_noisy_high_latency_vehicle_from_sinking():
    # Monte Carlo flight 28 (`flypend-eval sweep montecarlo`, seed 0): 77 ms of latency
    # (the station assumes 40), 0.96 mm of mocap noise. Unfiltered, the tilt command
    # chatters, the mixer gives the roll/pitch torques the collective and the vehicle
    # sinks to the floor within 1.3 s; with the 10 ms low-pass it balances. (Measured with
    # the horizon estimate's start-up off: with it, the unfiltered flight is lost at 23 s.)
    draw = draw_flights(29)[28]
    steady_start = _with("delay", estimate_startup_s=0.0)

    def fly(config: ControllerConfig) -> dict[str, Any]:
        return run_scenario(
            "hover", "adrc", draw.latency(), draw.seed, config=config, **draw.run_options()
        ).metrics

    assert fly(steady_start)["balanced"]
    raw = fly(dataclasses.replace(steady_start, tilt_smoothing_s=None))
    assert not raw["balanced"]
    assert raw["sim_seconds"] < 5.0


def test_smoothing_that_follows_the_measured_noise_keeps_a_noisy_vehicle_up():
    # Monte Carlo flight 930 (seed 0): 70 ms of latency, 0.98 mm of mocap noise. At the
    # fixed 20 ms the tilt command's chatter saturates the motors and the mixer takes the
    # collective: at 19-20 s the thrust sits at its 0.95 limit while the vehicle sinks
    # 0.40 m. The station measures 1.4 mm on (r, s) and smooths over 40 ms: 18 mm.
    draw = draw_flights(931)[930]

    def sink_m(config: ControllerConfig) -> float:
        result = run_scenario(
            "hover", "adrc", draw.latency(), draw.seed, config=config, **draw.run_options()
        )
        assert result.metrics["balanced"]
        return _sink_m(result)

    assert sink_m(_with(tilt_smoothing_noise_mm=None)) < -0.3
    assert sink_m(DEFAULT) > -0.1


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


# --- every other key: a scripted run whose commands it changes -------------------------

# Keys whose effect the flights above show, or that choose the controller class
# (`make_controller`, tests/test_eval_runner.py) rather than configure it.
FLOWN = {
    "controller",
    "no_pendulum",
    "auto_engage",
    "yaw_setpoint_rad",
    "eso_discretisation",
    "tilt_rate_limit_rad_s",
    "tilt_smoothing_s",
    "tilt_smoothing_noise_mm",
    "pendulum.lever_compensation",
    "pendulum.model_assisted",
    "position.output",
    "position.observer_input",
    "position.pendulum_ref_derivatives",
    # flown in tests/test_control_ref_derivatives.py
    "position.pendulum_ref_clip_holds_derivatives",
    "position.pendulum_ref_rate_limit_m_s",
    "position.pendulum_ref_acc_limit_m_s2",
    # flown in tests/test_reference_preview.py
    "position.reference_preview",
    "delay.method",
    "delay.measured_tilt_input",
    "delay.estimate_horizon",
    "altitude.tilt_headroom_min_deg",
}

# key -> (changed value, controller, the base it is changed on)
TD = {"delay": {"method": "td"}}
HOVERING = {"no_pendulum": True}
SCRIPTED: dict[str, tuple[Any, str, dict[str, Any]]] = {
    "pendulum_length_m": (0.5, "adrc", {}),
    "pivot_offset_m": (0.0, "adrc", {}),
    "gravity_m_s2": (9.0, "adrc", {}),
    "tilt_limit_deg": (3.0, "adrc", {}),
    "switch_on_window_m": (0.005, "adrc", {}),
    "engage_blend_s": (0.0, "adrc", {}),
    # the script's (r, s) carry 0.7 mm of noise: 0.3 mm asks for the longest smoothing
    "tilt_smoothing_max_s": (0.08, "adrc", {"tilt_smoothing_noise_mm": 0.3}),
    "pendulum.omega_c_rad_s": (8.0, "adrc", {}),
    "pendulum.omega_o_rad_s": (20.0, "adrc", {}),
    "pendulum.rate_hz": (50.0, "adrc", {}),
    "position.omega_c_rad_s": (1.0, "adrc", {}),
    "position.omega_o_rad_s": (6.0, "adrc", {}),
    "position.rate_hz": (25.0, "adrc", {}),
    "position.pendulum_ref_limit_m": (0.005, "adrc", {}),
    "no_pendulum_position.omega_c_rad_s": (1.0, "adrc", HOVERING),
    "no_pendulum_position.omega_o_rad_s": (9.0, "adrc", HOVERING),
    "no_pendulum_position.rate_hz": (25.0, "adrc", HOVERING),
    "altitude.omega_c_rad_s": (3.0, "adrc", {}),
    "altitude.omega_o_rad_s": (15.0, "adrc", {}),
    "altitude.rate_hz": (50.0, "adrc", {}),
    "altitude.hover_thrust_norm": (0.5, "adrc", {}),
    "altitude.thrust_min_norm": (0.55, "adrc", {}),
    "altitude.thrust_max_norm": (0.65, "adrc", {}),
    "delay.latency_s": (0.06, "adrc", {}),
    "delay.actuator_lag_s": (0.02, "adrc", {}),
    "delay.attitude_time_constant_s": (0.2, "adrc", {}),
    # r0·h0² (12 cm at the defaults) is where the TD leaves its linear region
    "delay.td_r0_m_s2": (1.0, "adrc", TD),
    "delay.td_h0_s": (0.05, "adrc", TD),
    "delay.horizon_range_s": ((0.15, 0.25), "adrc", {}),
    "delay.estimate_window_s": (0.1, "adrc", {}),
    # the steady slew: the start-up's has done the moving within the 4 s otherwise
    "delay.estimate_slew": (1.0, "adrc", {"delay": {"estimate_startup_s": 0.0}}),
    "delay.estimate_startup_s": (0.0, "adrc", {}),
    "delay.estimate_startup_window_s": (0.1, "adrc", {}),
    "delay.estimate_startup_slew": (0.05, "adrc", {}),
    "lqr.q_diag": ((10.0, 0.0, 10.0, 0.0, 4.0, 0.0, 4.0, 0.0), "lqr", {}),
    "lqr.r_diag": ((2.0, 2.0), "lqr", {}),
    "lqr.rate_hz": (50.0, "lqr", {}),
    "lqr.process_accel_sigma_m_s2": (3.0, "lqr", {}),
    "lqr.meas_sigma_m": (0.03, "lqr", {}),
}


def _leaf_keys(cls: type, prefix: str = "") -> list[str]:
    keys = []
    for f in dataclasses.fields(cls):
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else None
        if dataclasses.is_dataclass(default):
            keys += _leaf_keys(type(default), f"{prefix}{f.name}.")
        else:
            keys.append(f"{prefix}{f.name}")
    return keys


def _configured(key: str, value: Any, base: dict[str, Any]) -> ControllerConfig:
    changes: dict[str, dict[str, Any]] = {"": {}}
    for name, part in base.items():
        if isinstance(part, dict):
            changes.setdefault(name, {}).update(part)
        else:
            changes[""][name] = part
    section, _, name = key.rpartition(".")
    changes.setdefault(section, {})[name] = value
    config = dataclasses.replace(DEFAULT, **changes.pop(""))
    for section, fields in changes.items():
        part = dataclasses.replace(getattr(config, section), **fields)
        config = dataclasses.replace(config, **{section: part})
    return config


@functools.cache
def _scripted(controller: str, config: ControllerConfig) -> np.ndarray:
    """4 s of mocap at 100 Hz: the measured tilt is the command of 10 samples earlier,
    the pendulum sways inside the switch-on window, and the reference moves in x and z."""
    ctrl = make_controller(dataclasses.replace(config, controller=controller))
    rng = np.random.default_rng(7)
    sent: list[np.ndarray] = [np.array([1.0, 0.0, 0.0, 0.0])] * 10
    out = []
    for k in range(400):
        t = 0.01 * k
        r = 0.012 * math.sin(4.0 * t) + rng.normal(0, 7e-4)
        s = -0.008 * math.cos(3.0 * t) + rng.normal(0, 7e-4)
        pos = [0.1 * math.sin(0.8 * t), -0.05, 0.8 + 0.02 * math.sin(2.0 * t)]
        ref = RefSample(
            [0.3 * math.sin(0.5 * t), 0.0, 0.8 + 0.3 * math.sin(1.5 * t)],
            [0.15 * math.cos(0.5 * t), 0.0, 0.45 * math.cos(1.5 * t)],
            [-0.075 * math.sin(0.5 * t), 0.0, -0.675 * math.sin(1.5 * t)],
        )
        cmd = ctrl.update(Measurement(t, pos, sent[-10], r, s), ref)
        ctrl.complete_sample()
        sent.append(np.asarray(cmd.quat_wxyz, dtype=float))
        out.append([*cmd.quat_wxyz, cmd.thrust_norm])
    return np.array(out)


def test_every_key_is_shown_to_change_something():
    assert sorted(FLOWN | SCRIPTED.keys()) == sorted(_leaf_keys(ControllerConfig))


@pytest.mark.parametrize("key", sorted(SCRIPTED))
def test_the_key_changes_the_commands(key):
    value, controller, base = SCRIPTED[key]
    reference = _scripted(controller, _configured(key, _default_of(DEFAULT, key), base))
    changed = _scripted(controller, _configured(key, value, base))
    assert np.abs(changed - reference).max() > 1e-4


def _default_of(obj: Any, key: str) -> Any:
    for name in key.split("."):
        obj = getattr(obj, name)
    return obj
