"""ControllerConfig: defaults, validation, the [control] TOML table."""

import dataclasses

import pytest

from gcs.control.config import ControllerConfig, DelayCompensationConfig, PendulumLoopConfig
from gcs.core.config_loader import ConfigError, build


def test_defaults_are_valid_and_tables_override_them():
    cfg = build(
        ControllerConfig,
        {"pendulum": {"omega_c_rad_s": 7}, "delay": {"method": "td", "latency_s": 0.05}},
        "control",
    )
    assert cfg.pendulum.omega_c_rad_s == 7.0
    assert cfg.pendulum.omega_o_rad_s == PendulumLoopConfig().omega_o_rad_s
    assert cfg.delay.method == "td" and cfg.delay.latency_s == 0.05
    assert build(ControllerConfig, None, "control") == ControllerConfig()
    assert ControllerConfig().delay.latency_s == 0.040  # the paper's τ̂


def test_unknown_key_is_an_error_naming_the_dotted_key():
    with pytest.raises(ConfigError, match=r"'control\.pendulum\.omega_cc'"):
        build(ControllerConfig, {"pendulum": {"omega_cc": 6.0}}, "control")
    with pytest.raises(ConfigError, match=r"'control\.gain'"):
        build(ControllerConfig, {"gain": 1.0}, "control")


@pytest.mark.parametrize(
    ("table", "fragment"),
    [
        ({"pendulum": {"omega_o_rad_s": -1}}, "omega_o_rad_s"),
        ({"delay": {"method": "smith"}}, "method"),
        ({"tilt_limit_deg": 95}, "tilt_limit_deg"),
        ({"altitude": {"hover_thrust_norm": 0.99}}, "hover_thrust_norm"),
        ({"position": {"omega_c_rad_s": 10.0}}, "time-scale separation"),
        ({"lqr": {"r_diag": [1.0, 0.0]}}, "r_diag"),
    ],
)
def test_bad_values_are_config_errors_naming_the_field(table, fragment):
    with pytest.raises(ConfigError, match=fragment):
        build(ControllerConfig, table, "control")


def test_frozen_and_horizon():
    cfg = DelayCompensationConfig(latency_s=0.04, actuator_lag_s=0.05)
    assert cfg.horizon_s == pytest.approx(0.09)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.latency_s = 0.1  # type: ignore[misc]
