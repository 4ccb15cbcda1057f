"""The one configuration file of `flypend-gcs --config FILE` (and `flypend-eval`).

Three tables, each a frozen dataclass with validation:

- `[control]`: `gcs.control.config.ControllerConfig` (the control law, its rates, gains);
- `[mocap]`: `motion_capture.pendulum.MocapConfig` (object names, pivot, axes);
- `[station]`: `gcs.station.station_config.StationConfig` (link, failsafes, geofence, telemetry).

Unknown keys or bad values raise `ConfigError` naming the dotted key (`station.link_rate_hz`).
`docs/example_config.toml` lists every key with its default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gcs.core.config_loader import ConfigError, build, read_toml
from gcs.station.station_config import StationConfig
from motion_capture.pendulum import MocapConfig

try:
    from gcs.control.config import ControllerConfig
except ImportError:  # pragma: no cover - only while gcs/control is being written

    @dataclass(frozen=True)
    class ControllerConfig:  # type: ignore[no-redef]
        """Placeholder until `gcs.control.config` exists: accepts no keys."""


__all__ = ["ConfigError", "ControllerConfig", "FlypendConfig", "load_config"]

SECTIONS = ("control", "mocap", "station")


@dataclass(frozen=True)
class FlypendConfig:
    control: ControllerConfig = field(default_factory=ControllerConfig)
    mocap: MocapConfig = field(default_factory=MocapConfig)
    station: StationConfig = field(default_factory=StationConfig)


def config_from_table(table: dict[str, Any], where: str = "config") -> FlypendConfig:
    for key in table:
        if key not in SECTIONS:
            raise ConfigError(
                f"{where}: unknown section [{key}] (known: {', '.join(f'[{s}]' for s in SECTIONS)})"
            )
    return FlypendConfig(
        control=build(ControllerConfig, table.get("control"), "control"),
        mocap=build(MocapConfig, table.get("mocap"), "mocap"),
        station=build(StationConfig, table.get("station"), "station"),
    )


def load_config(path: str | Path | None = None) -> FlypendConfig:
    """The defaults, overridden by the TOML file at `path` when given."""
    if path is None:
        return FlypendConfig()
    return config_from_table(read_toml(path), str(path))


def with_overrides(config: FlypendConfig, **sections: dict[str, Any]) -> FlypendConfig:
    """A copy with some fields of some sections replaced (CLI flags), validated again.

    `with_overrides(cfg, station={"link": "tcp:..."}, mocap={"vehicle_object": "cf1"})`.
    """
    changes = {}
    for name, values in sections.items():
        if name not in SECTIONS:
            raise ValueError(f"unknown section {name!r}")
        if values:
            try:
                changes[name] = dataclasses.replace(getattr(config, name), **values)
            except (ValueError, TypeError) as exc:
                raise ConfigError(f"{name}: {exc}") from None
    return dataclasses.replace(config, **changes)
