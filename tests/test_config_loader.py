"""Strict TOML -> dataclass loading: defaults, overrides, and errors that name the dotted key."""

from dataclasses import dataclass, field
from typing import Literal

import pytest

from gcs.core.config_loader import ConfigError, build, read_toml


@dataclass(frozen=True)
class Inner:
    omega_c: float = 6.0
    enabled: bool = True
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.07)

    def __post_init__(self):
        if not self.omega_c > 0:
            raise ValueError(f"omega_c must be positive, got {self.omega_c}")


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    mode: Literal["com", "axis"] = "com"
    rate_hz: int = 100
    inner: Inner = field(default_factory=Inner)


def test_defaults_and_overrides():
    cfg = build(Outer, {"rate_hz": 50, "inner": {"omega_c": 3, "offset_m": [0, 0, 0.1]}})
    assert cfg.rate_hz == 50
    assert cfg.inner.omega_c == 3.0 and isinstance(cfg.inner.omega_c, float)
    assert cfg.inner.offset_m == (0.0, 0.0, 0.1)
    assert cfg.inner.enabled is True
    assert build(Outer, None) == Outer()


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"inner": {"omega_cc": 1.0}}, "unknown config key 'inner.omega_cc'"),
        ({"rate_hz": 1.5}, "rate_hz: expected an integer"),
        ({"inner": {"omega_c": "fast"}}, "inner.omega_c: expected a number"),
        ({"inner": {"omega_c": -1.0}}, "omega_c must be positive"),
        ({"mode": "tip"}, "mode: 'tip' is not one of"),
        ({"inner": {"offset_m": [1, 2]}}, "expected 3 values"),
        ({"inner": {"enabled": 1}}, "expected true or false"),
        ({"inner": 3}, "expected a table"),
    ],
)
def test_errors_name_the_key(table, message):
    with pytest.raises(ConfigError, match=message):
        build(Outer, table)


def test_read_toml_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        read_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = [1,\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        read_toml(bad)
    good = tmp_path / "good.toml"
    good.write_text("[inner]\nomega_c = 2.5\n")
    assert build(Outer, read_toml(good)).inner.omega_c == 2.5
